//! The recording: header (info, tracks, attachments, tags) read at open, then clusters walked
//! block by block and grouped into captures.

use crate::RecordError;
use crate::ebml::{self, Header, Src, id, vint_in};
use holorig_core::camera::DeviceCalibration;
pub use holorig_k4a_calibration::ColorFormat;
use holorig_k4a_calibration::{ColorResolution, DepthMode, RawCalibration};
use std::io::{Read, Seek};
use std::path::Path;

/// What a track carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackKind {
    /// Colour camera frames.
    Color,
    /// Depth frames (b16g, millimetres).
    Depth,
    /// Infrared frames (b16g).
    Ir,
    /// IMU samples (`S_K4A/IMU`).
    Imu,
    /// A track this reader ignores.
    Other,
}

impl TrackKind {
    /// The track's K4A name (COLOR, DEPTH, IR, IMU).
    pub fn name(self) -> &'static str {
        match self {
            Self::Color => "COLOR",
            Self::Depth => "DEPTH",
            Self::Ir => "IR",
            Self::Imu => "IMU",
            Self::Other => "OTHER",
        }
    }
}

/// The colour format's name in a recording's `K4A_COLOR_MODE` tag (the SDK writes `BGRA`, not
/// `BGRA32`).
pub fn color_mode_name(format: ColorFormat) -> &'static str {
    match format {
        ColorFormat::Bgra32 => "BGRA",
        other => other.sdk_name(),
    }
}

/// One track of the recording.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackInfo {
    /// Matroska track number (what blocks refer to).
    pub number: u64,
    /// Matroska track UID (what tags refer to).
    pub uid: u64,
    /// The track's name (COLOR, DEPTH, IR, IMU in K4A recordings).
    pub name: String,
    /// What it carries.
    pub kind: TrackKind,
    /// The codec ID, e.g. `V_MS/VFW/FOURCC`.
    pub codec: String,
    /// The FourCC of a video track's BITMAPINFOHEADER, e.g. `MJPG`, `b16g`.
    pub fourcc: Option<[u8; 4]>,
    /// Frame width in pixels (video tracks).
    pub width: u32,
    /// Frame height in pixels (video tracks).
    pub height: u32,
    /// Nominal frame period, nanoseconds (Matroska's DefaultDuration).
    pub frame_period_ns: Option<u64>,
}

/// What the header of a recording says.
#[derive(Clone, Debug, Default)]
pub struct RecordingInfo {
    /// Matroska's TimestampScale: nanoseconds per block timestamp tick (1000 in K4A files).
    pub timestamp_scale_ns: u64,
    /// The tracks, in file order.
    pub tracks: Vec<TrackInfo>,
    /// Every tag as (name, value), in file order.
    pub tags: Vec<(String, String)>,
    /// Attachments as (file name, bytes).
    pub attachments: Vec<(String, Vec<u8>)>,
    /// K4A_DEVICE_SERIAL_NUMBER (empty when absent).
    pub serial: String,
    /// K4A_DEPTH_MODE, or from the depth track's size.
    pub depth_mode: Option<DepthMode>,
    /// The colour track's format.
    pub color_format: Option<ColorFormat>,
    /// K4A_COLOR_MODE's resolution, or from the colour track's size.
    pub color_resolution: Option<ColorResolution>,
    /// K4A_START_OFFSET_NS: device timestamp of block time 0, nanoseconds.
    pub start_offset_ns: u64,
    /// Byte offset of the first Cluster (the segment's end when there is none).
    pub first_cluster: u64,
}

impl RecordingInfo {
    /// The value of tag `name`, if present.
    pub fn tag(&self, name: &str) -> Option<&str> {
        self.tags
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The track of `kind`, if present.
    pub fn track(&self, kind: TrackKind) -> Option<&TrackInfo> {
        self.tracks.iter().find(|t| t.kind == kind)
    }

    /// The calibration attachment's text (named by K4A_CALIBRATION_FILE, else `calibration.json`).
    pub fn calibration_json(&self) -> Option<&[u8]> {
        let want = self
            .tag("K4A_CALIBRATION_FILE")
            .unwrap_or("calibration.json");
        self.attachments
            .iter()
            .find(|(n, _)| n == want)
            .map(|(_, b)| b.as_slice())
    }
}

/// One IMU sample as k4arecord stores it (little-endian, 40 bytes).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImuSample {
    /// Accelerometer device timestamp, nanoseconds.
    pub acc_timestamp_ns: u64,
    /// Acceleration, metres per second squared (x, y, z of the IMU's frame).
    pub acc_mps2: [f32; 3],
    /// Gyroscope device timestamp, nanoseconds.
    pub gyro_timestamp_ns: u64,
    /// Angular velocity, radians per second.
    pub gyro_radps: [f32; 3],
}

const IMU_SAMPLE_BYTES: usize = 40;

impl ImuSample {
    fn parse(b: &[u8]) -> Self {
        let u = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
        let f = |i: usize| f32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"));
        Self {
            acc_timestamp_ns: u(0),
            acc_mps2: [f(8), f(12), f(16)],
            gyro_timestamp_ns: u(20),
            gyro_radps: [f(28), f(32), f(36)],
        }
    }
}

/// One image of a capture, still as stored (MJPG bytes, big-endian b16g, ...).
#[derive(Clone, Debug, Default)]
pub struct RawFrame {
    /// Whether this capture has the image.
    pub present: bool,
    /// Device timestamp, microseconds (block time + K4A_START_OFFSET_NS).
    pub device_timestamp_us: u64,
    /// Byte offset of the payload in the file.
    pub offset: u64,
    /// Payload length in bytes.
    pub len: usize,
    /// The payload (empty when read without payloads); its capacity is reused.
    pub data: Vec<u8>,
}

/// The blocks of one capture, as stored; buffers are reused from capture to capture.
#[derive(Clone, Debug, Default)]
pub struct RawCapture {
    /// Colour image.
    pub color: RawFrame,
    /// Depth image.
    pub depth: RawFrame,
    /// IR image.
    pub ir: RawFrame,
    /// IMU samples read since the previous capture.
    pub imu: Vec<ImuSample>,
}

impl RawCapture {
    fn clear(&mut self) {
        self.color.present = false;
        self.depth.present = false;
        self.ir.present = false;
        self.imu.clear();
    }

    fn has_image(&self) -> bool {
        self.color.present || self.depth.present || self.ir.present
    }

    /// The capture's device timestamp, microseconds: the depth image's, else IR's, else colour's.
    pub fn device_timestamp_us(&self) -> Option<u64> {
        [&self.depth, &self.ir, &self.color]
            .into_iter()
            .find(|f| f.present)
            .map(|f| f.device_timestamp_us)
    }
}

/// A block located but not yet assigned to a capture.
#[derive(Clone, Copy, Debug)]
struct BlockRef {
    kind: TrackKind,
    element: u32,
    /// Block time, nanoseconds from the recording's start.
    time_ns: u64,
    /// Payload: the frame, or all laced frames back to back.
    offset: u64,
    len: u64,
}

/// Where the cluster walk stands.
#[derive(Clone, Copy, Debug)]
struct Walk {
    /// Next element to read.
    pos: u64,
    /// The cluster being walked: its end and its timestamp (ticks).
    cluster: Option<(u64, u64)>,
    /// The BlockGroup being walked: its end.
    group: Option<u64>,
}

/// An open recording.
pub struct Recording<R> {
    src: Src<R>,
    info: RecordingInfo,
    segment_end: u64,
    walk: Walk,
    pending: Option<BlockRef>,
    deferred: Option<RecordError>,
    failed: bool,
    /// Half the nominal frame period: blocks closer than this to a capture's first join it.
    tolerance_ns: u64,
    scratch: Vec<u8>,
    imu_total: u64,
}

impl Recording<std::io::BufReader<std::fs::File>> {
    /// Open the recording at `path`.
    pub fn open_file(path: &Path) -> Result<Self, RecordError> {
        let f =
            std::fs::File::open(path).map_err(|source| RecordError::Io { offset: 0, source })?;
        Self::open(std::io::BufReader::with_capacity(1 << 16, f))
    }
}

impl<R: Read + Seek> Recording<R> {
    /// Read the header of the recording in `reader` (EBML header, Segment, Info, Tracks,
    /// Attachments, Tags up to the first Cluster).
    pub fn open(reader: R) -> Result<Self, RecordError> {
        let mut src = Src::new(reader)?;
        let len = src.len();
        let mut magic = [0u8; 4];
        src.read_at(0, &mut magic, len, id::EBML)?;
        if magic != [0x1A, 0x45, 0xDF, 0xA3] {
            return Err(RecordError::Unsupported(
                "not an EBML/Matroska file (no EBML header at byte 0)".into(),
            ));
        }
        let ebml_h = src.header(0, len)?;
        if ebml_h.id != id::EBML {
            return Err(RecordError::Unsupported(
                "not an EBML/Matroska file (no EBML header at byte 0)".into(),
            ));
        }
        let mut pos = ebml_h.data;
        while pos < ebml_h.end {
            let h = src.header(pos, ebml_h.end)?;
            if h.id == id::DOC_TYPE {
                let t = src.string(&h)?;
                if t != "matroska" && t != "webm" {
                    return Err(RecordError::Unsupported(format!("EBML DocType {t:?}")));
                }
            }
            pos = h.end;
        }
        let seg = src.header(ebml_h.end, len)?;
        if seg.id != id::SEGMENT {
            return Err(RecordError::corrupt(
                seg.offset,
                "Segment",
                format!("expected a Segment, found ID {:#x}", seg.id),
            ));
        }
        let mut info = RecordingInfo {
            timestamp_scale_ns: 1_000_000,
            first_cluster: seg.end,
            ..Default::default()
        };
        let mut tag_targets: Vec<(Option<u64>, String, String)> = Vec::new();
        let mut seeks = Vec::new();
        let mut pos = seg.data;
        while pos < seg.end {
            let h = src.header(pos, seg.end)?;
            match h.id {
                id::SEEK_HEAD => read_seek_head(&mut src, &h, seg.data, &mut seeks)?,
                id::INFO => read_info(&mut src, &h, &mut info)?,
                id::TRACKS => read_tracks(&mut src, &h, &mut info)?,
                id::ATTACHMENTS => read_attachments(&mut src, &h, &mut info)?,
                id::TAGS => read_tags(&mut src, &h, &mut tag_targets)?,
                id::CLUSTER => {
                    info.first_cluster = h.offset;
                    break;
                }
                _ => {}
            }
            pos = h.end;
        }
        // Remuxers (mkvmerge, ffmpeg) put Tags and Attachments after the clusters and list
        // them in the SeekHead. Such trailing elements are read when they are whole; in a
        // recording cut short they are gone, and its frames must still play, so a missing or
        // damaged one is skipped rather than refused.
        for &(el, at) in &seeks {
            if at < info.first_cluster || at >= seg.end {
                continue;
            }
            let Ok(h) = src.header(at, seg.end) else {
                continue;
            };
            if h.id != el {
                continue;
            }
            match el {
                id::TAGS => {
                    let mut more = Vec::new();
                    if read_tags(&mut src, &h, &mut more).is_ok() {
                        tag_targets.append(&mut more);
                    }
                }
                id::ATTACHMENTS => {
                    let mut more = RecordingInfo::default();
                    if read_attachments(&mut src, &h, &mut more).is_ok() {
                        info.attachments.append(&mut more.attachments);
                    }
                }
                _ => {}
            }
        }
        info.tags = tag_targets
            .iter()
            .map(|(_, n, v)| (n.clone(), v.clone()))
            .collect();
        finish_info(&mut info)?;
        let tolerance_ns = info
            .tracks
            .iter()
            .filter(|t| matches!(t.kind, TrackKind::Color | TrackKind::Depth | TrackKind::Ir))
            .filter_map(|t| t.frame_period_ns)
            .min()
            .unwrap_or(33_333_333)
            / 2;
        Ok(Self {
            src,
            segment_end: seg.end,
            walk: Walk {
                pos: info.first_cluster,
                cluster: None,
                group: None,
            },
            info,
            pending: None,
            deferred: None,
            failed: false,
            tolerance_ns,
            scratch: Vec::new(),
            imu_total: 0,
        })
    }

    /// What the header says.
    pub fn info(&self) -> &RecordingInfo {
        &self.info
    }

    /// The stream's length in bytes.
    pub fn file_len(&self) -> u64 {
        self.src.len()
    }

    /// IMU samples read so far.
    pub fn imu_samples_read(&self) -> u64 {
        self.imu_total
    }

    /// The calibration of the recorded depth mode and colour resolution (720P when there is no
    /// colour track), parsed from the attachment.
    pub fn calibration(&self) -> Result<DeviceCalibration, RecordError> {
        let raw = self
            .info
            .calibration_json()
            .ok_or(RecordError::NoCalibration)?;
        let text = String::from_utf8_lossy(raw);
        let raw = RawCalibration::parse(&text, "the recording's calibration.json")?;
        Ok(raw.device_calibration(
            self.info.depth_mode.unwrap_or_default(),
            self.info.color_resolution.unwrap_or_default(),
        ))
    }

    /// Back to the first capture.
    pub fn rewind(&mut self) {
        self.walk = Walk {
            pos: self.info.first_cluster,
            cluster: None,
            group: None,
        };
        self.pending = None;
        self.deferred = None;
        self.failed = false;
        self.imu_total = 0;
    }

    /// Read the next capture into `out` (reusing its buffers), with payloads when
    /// `with_payloads` (else only offsets, lengths and timestamps). `Ok(false)` at the end.
    /// After an error, the captures before it have been delivered; later calls repeat nothing
    /// and return `Ok(false)`.
    pub fn next_raw(
        &mut self,
        out: &mut RawCapture,
        with_payloads: bool,
    ) -> Result<bool, RecordError> {
        out.clear();
        if let Some(e) = self.deferred.take() {
            self.failed = true;
            return Err(e);
        }
        if self.failed {
            return Ok(false);
        }
        let mut first_ns = 0u64;
        loop {
            let block = match self.pending.take() {
                Some(b) => b,
                None => match self.next_block() {
                    Ok(Some(b)) => b,
                    Ok(None) => break,
                    Err(e) => {
                        if out.has_image() {
                            self.deferred = Some(e);
                            return Ok(true);
                        }
                        self.failed = true;
                        return Err(e);
                    }
                },
            };
            let r = match block.kind {
                TrackKind::Imu => self.read_imu(&block, out),
                TrackKind::Other => Ok(()),
                kind => {
                    let slot = match kind {
                        TrackKind::Color => &out.color,
                        TrackKind::Depth => &out.depth,
                        _ => &out.ir,
                    };
                    if out.has_image()
                        && (slot.present || block.time_ns.abs_diff(first_ns) > self.tolerance_ns)
                    {
                        self.pending = Some(block);
                        break;
                    }
                    if !out.has_image() {
                        first_ns = block.time_ns;
                    }
                    self.take_frame(&block, out, with_payloads)
                }
            };
            if let Err(e) = r {
                if out.has_image() {
                    self.deferred = Some(e);
                    return Ok(true);
                }
                self.failed = true;
                return Err(e);
            }
        }
        Ok(out.has_image())
    }

    fn take_frame(
        &mut self,
        b: &BlockRef,
        out: &mut RawCapture,
        with_payloads: bool,
    ) -> Result<(), RecordError> {
        let device_ns = b
            .time_ns
            .checked_add(self.info.start_offset_ns)
            .ok_or_else(|| {
                RecordError::corrupt(b.offset, ebml::name(b.element), "timestamp overflow".into())
            })?;
        let frame = match b.kind {
            TrackKind::Color => &mut out.color,
            TrackKind::Depth => &mut out.depth,
            _ => &mut out.ir,
        };
        frame.present = true;
        frame.device_timestamp_us = device_ns / 1000;
        frame.offset = b.offset;
        frame.len = b.len as usize;
        frame.data.clear();
        if with_payloads {
            frame.data.resize(b.len as usize, 0);
            if let Err(e) = self
                .src
                .read_at(b.offset, &mut frame.data, b.offset + b.len, b.element)
            {
                frame.present = false;
                return Err(e);
            }
        }
        Ok(())
    }

    fn read_imu(&mut self, b: &BlockRef, out: &mut RawCapture) -> Result<(), RecordError> {
        let total = b.len as usize;
        // Laced IMU blocks hold whole samples back to back; the lace sizes are not needed.
        if !total.is_multiple_of(IMU_SAMPLE_BYTES) {
            return Err(RecordError::corrupt(
                b.offset,
                ebml::name(b.element),
                format!("IMU payload of {total} bytes is not a multiple of {IMU_SAMPLE_BYTES}"),
            ));
        }
        let mut buf = std::mem::take(&mut self.scratch);
        buf.clear();
        buf.resize(total, 0);
        let r = self
            .src
            .read_at(b.offset, &mut buf, b.offset + b.len, b.element);
        if r.is_ok() {
            for s in buf.chunks_exact(IMU_SAMPLE_BYTES) {
                out.imu.push(ImuSample::parse(s));
            }
            self.imu_total += (total / IMU_SAMPLE_BYTES) as u64;
        }
        self.scratch = buf;
        r
    }

    /// The next block of a known track, walking clusters and block groups.
    fn next_block(&mut self) -> Result<Option<BlockRef>, RecordError> {
        loop {
            if let Some(gend) = self.walk.group {
                if self.walk.pos >= gend {
                    self.walk.group = None;
                    continue;
                }
                let h = self.src.header(self.walk.pos, gend)?;
                self.walk.pos = h.end;
                if h.id == id::BLOCK
                    && let Some(b) = self.block(&h)?
                {
                    return Ok(Some(b));
                }
                continue;
            }
            if let Some((cend, _)) = self.walk.cluster {
                if self.walk.pos >= cend {
                    self.walk.cluster = None;
                    continue;
                }
                let h = self.src.header(self.walk.pos, cend)?;
                if ebml::is_top_level(h.id) {
                    // The end of a cluster of unknown size.
                    self.walk.cluster = None;
                    continue;
                }
                match h.id {
                    id::TIMESTAMP => {
                        let t = self.src.uint(&h)?;
                        self.walk.cluster = Some((cend, t));
                        self.walk.pos = h.end;
                    }
                    id::SIMPLE_BLOCK => {
                        self.walk.pos = h.end;
                        if let Some(b) = self.block(&h)? {
                            return Ok(Some(b));
                        }
                    }
                    id::BLOCK_GROUP => {
                        self.walk.pos = h.data;
                        self.walk.group = Some(h.end);
                    }
                    _ => self.walk.pos = h.end,
                }
                continue;
            }
            if self.walk.pos >= self.segment_end {
                return Ok(None);
            }
            let h = self.src.header(self.walk.pos, self.segment_end)?;
            if h.id == id::CLUSTER {
                self.walk.pos = h.data;
                self.walk.cluster = Some((h.end, 0));
            } else {
                self.walk.pos = h.end;
            }
        }
    }

    /// Parse a (Simple)Block's header; `None` for a track this reader ignores.
    fn block(&mut self, h: &Header) -> Result<Option<BlockRef>, RecordError> {
        ebml::check_whole(h)?;
        let mut head = [0u8; 16];
        let n = (h.len() as usize).min(head.len());
        self.src.read_at(h.data, &mut head[..n], h.end, h.id)?;
        let bad = |reason: &str| RecordError::corrupt(h.offset, ebml::name(h.id), reason.into());
        let mut p = 0usize;
        let track = vint_in(&head[..n], &mut p).ok_or_else(|| bad("bad track number"))?;
        if p + 3 > n {
            return Err(RecordError::Truncated {
                offset: h.data,
                element: ebml::name(h.id),
            });
        }
        let rel = i16::from_be_bytes([head[p], head[p + 1]]);
        let flags = head[p + 2];
        p += 3;
        let Some(kind) = self
            .info
            .tracks
            .iter()
            .find(|t| t.number == track)
            .map(|t| t.kind)
        else {
            return Ok(None);
        };
        let cluster_ts = self.walk.cluster.map_or(0, |c| c.1);
        let ticks = i128::from(cluster_ts) + i128::from(rel);
        if ticks < 0 {
            return Err(bad("negative block timestamp"));
        }
        let time_ns = u64::try_from(ticks * i128::from(self.info.timestamp_scale_ns))
            .map_err(|_| bad("block timestamp overflows"))?;
        let lacing = (flags >> 1) & 3;
        if lacing != 0 && matches!(kind, TrackKind::Color | TrackKind::Depth | TrackKind::Ir) {
            // k4arecorder writes one image per block; a laced image block would be read as one
            // frame made of several, so it is refused here with its place in the file.
            return Err(bad(&format!(
                "laced {} block: the image tracks hold one frame per block",
                kind.name()
            )));
        }
        if lacing != 0 {
            // Laced frames: the payload holds several; lace sizes are only needed to split them,
            // which IMU samples (fixed 40 bytes) do not need, so skip the size fields.
            let count = *head.get(p).ok_or_else(|| bad("missing lace count"))? as u32 + 1;
            p += 1;
            match lacing {
                2 => {} // fixed-size lacing: no size fields
                1 => {
                    // Xiph: sizes as runs of 255-terminated bytes; read them from the file.
                    let mut q = h.data + p as u64;
                    for _ in 0..count - 1 {
                        loop {
                            let mut b = [0u8; 1];
                            self.src.read_at(q, &mut b, h.end, h.id)?;
                            q += 1;
                            if b[0] != 255 {
                                break;
                            }
                        }
                    }
                    p = (q - h.data) as usize;
                }
                _ => {
                    // EBML lacing: a vint, then signed vint differences.
                    let mut buf = [0u8; 8];
                    let mut q = h.data + p as u64;
                    for _ in 0..count - 1 {
                        let m = (h.end - q).min(8) as usize;
                        self.src.read_at(q, &mut buf[..m], h.end, h.id)?;
                        let mut k = 0;
                        vint_in(&buf[..m], &mut k).ok_or_else(|| bad("bad EBML lace size"))?;
                        q += k as u64;
                    }
                    p = (q - h.data) as usize;
                }
            }
        }
        let offset = h.data + p as u64;
        if offset > h.end {
            return Err(RecordError::Truncated {
                offset: h.data,
                element: ebml::name(h.id),
            });
        }
        Ok(Some(BlockRef {
            kind,
            element: h.id,
            time_ns,
            offset,
            len: h.end - offset,
        }))
    }
}

/// Call `f` with each child element of `parent`, in order.
fn each_child<R: Read + Seek>(
    src: &mut Src<R>,
    parent: &Header,
    mut f: impl FnMut(&mut Src<R>, Header) -> Result<(), RecordError>,
) -> Result<(), RecordError> {
    let mut pos = parent.data;
    while pos < parent.end {
        let c = src.header(pos, parent.end)?;
        pos = c.end;
        f(src, c)?;
    }
    Ok(())
}

/// The SeekHead's entries as (element ID, absolute byte offset); positions are relative to the
/// Segment's data, which starts at `segment_data`.
fn read_seek_head<R: Read + Seek>(
    src: &mut Src<R>,
    h: &Header,
    segment_data: u64,
    out: &mut Vec<(u32, u64)>,
) -> Result<(), RecordError> {
    each_child(src, h, |src, seek| {
        if seek.id != id::SEEK {
            return Ok(());
        }
        let (mut el, mut at) = (None, None);
        each_child(src, &seek, |src, c| {
            match c.id {
                id::SEEK_ID if c.len() <= 4 => {
                    let mut b = Vec::new();
                    src.bytes(&c, &mut b)?;
                    el = Some(b.iter().fold(0u32, |a, &x| (a << 8) | u32::from(x)));
                }
                id::SEEK_POSITION => at = Some(src.uint(&c)?),
                _ => {}
            }
            Ok(())
        })?;
        if let (Some(el), Some(at)) = (el, at) {
            out.push((el, segment_data.saturating_add(at)));
        }
        Ok(())
    })
}

fn read_info<R: Read + Seek>(
    src: &mut Src<R>,
    h: &Header,
    info: &mut RecordingInfo,
) -> Result<(), RecordError> {
    each_child(src, h, |src, c| {
        if c.id == id::TIMESTAMP_SCALE {
            let s = src.uint(&c)?;
            if s == 0 {
                return Err(RecordError::corrupt(
                    c.offset,
                    "TimestampScale",
                    "zero".into(),
                ));
            }
            info.timestamp_scale_ns = s;
        }
        Ok(())
    })
}

fn read_tracks<R: Read + Seek>(
    src: &mut Src<R>,
    h: &Header,
    info: &mut RecordingInfo,
) -> Result<(), RecordError> {
    each_child(src, h, |src, e| {
        if e.id != id::TRACK_ENTRY {
            return Ok(());
        }
        let mut t = TrackInfo {
            number: 0,
            uid: 0,
            name: String::new(),
            kind: TrackKind::Other,
            codec: String::new(),
            fourcc: None,
            width: 0,
            height: 0,
            frame_period_ns: None,
        };
        let mut bih = (0u32, 0u32);
        each_child(src, &e, |src, c| {
            match c.id {
                id::TRACK_NUMBER => t.number = src.uint(&c)?,
                id::TRACK_UID => t.uid = src.uint(&c)?,
                id::NAME => t.name = src.string(&c)?,
                id::CODEC_ID => t.codec = src.string(&c)?,
                id::DEFAULT_DURATION => t.frame_period_ns = Some(src.uint(&c)?),
                id::CODEC_PRIVATE => {
                    let mut b = Vec::new();
                    if c.len() <= 4096 {
                        src.bytes(&c, &mut b)?;
                    }
                    // BITMAPINFOHEADER: biSize, biWidth, biHeight, planes, bitcount, compression.
                    if b.len() >= 20 && t.codec == "V_MS/VFW/FOURCC" {
                        let le = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().expect("4"));
                        bih = (le(4), le(8));
                        t.fourcc = Some(b[16..20].try_into().expect("4 bytes"));
                    }
                }
                id::VIDEO => each_child(src, &c, |src, v| {
                    match v.id {
                        id::PIXEL_WIDTH => t.width = src.uint(&v)?.min(1 << 16) as u32,
                        id::PIXEL_HEIGHT => t.height = src.uint(&v)?.min(1 << 16) as u32,
                        _ => {}
                    }
                    Ok(())
                })?,
                _ => {}
            }
            Ok(())
        })?;
        if t.width == 0 || t.height == 0 {
            (t.width, t.height) = (bih.0.min(1 << 16), bih.1.min(1 << 16));
        }
        t.kind = match t.name.as_str() {
            "COLOR" => TrackKind::Color,
            "DEPTH" => TrackKind::Depth,
            "IR" => TrackKind::Ir,
            "IMU" => TrackKind::Imu,
            _ => TrackKind::Other,
        };
        info.tracks.push(t);
        Ok(())
    })
}

fn read_attachments<R: Read + Seek>(
    src: &mut Src<R>,
    h: &Header,
    info: &mut RecordingInfo,
) -> Result<(), RecordError> {
    each_child(src, h, |src, f| {
        if f.id != id::ATTACHED_FILE {
            return Ok(());
        }
        let (mut name, mut data) = (String::new(), Vec::new());
        each_child(src, &f, |src, c| {
            match c.id {
                id::FILE_NAME => name = src.string(&c)?,
                id::FILE_DATA => src.bytes(&c, &mut data)?,
                _ => {}
            }
            Ok(())
        })?;
        info.attachments.push((name, data));
        Ok(())
    })
}

fn read_tags<R: Read + Seek>(
    src: &mut Src<R>,
    h: &Header,
    out: &mut Vec<(Option<u64>, String, String)>,
) -> Result<(), RecordError> {
    each_child(src, h, |src, tag| {
        if tag.id != id::TAG {
            return Ok(());
        }
        let mut target = None;
        each_child(src, &tag, |src, c| {
            match c.id {
                id::TARGETS => each_child(src, &c, |src, t| {
                    if t.id == id::TAG_TRACK_UID || t.id == id::TAG_ATTACHMENT_UID {
                        target = Some(src.uint(&t)?);
                    }
                    Ok(())
                })?,
                id::SIMPLE_TAG => {
                    let (mut n, mut v) = (String::new(), String::new());
                    each_child(src, &c, |src, t| {
                        match t.id {
                            id::TAG_NAME => n = src.string(&t)?,
                            id::TAG_STRING => v = src.string(&t)?,
                            _ => {}
                        }
                        Ok(())
                    })?;
                    out.push((target, n, v));
                }
                _ => {}
            }
            Ok(())
        })
    })
}

/// Derive the K4A fields from tags and tracks.
fn finish_info(info: &mut RecordingInfo) -> Result<(), RecordError> {
    info.serial = info
        .tag("K4A_DEVICE_SERIAL_NUMBER")
        .unwrap_or("")
        .to_string();
    if let Some(s) = info.tag("K4A_START_OFFSET_NS") {
        info.start_offset_ns = s.trim().parse().map_err(|_| {
            RecordError::Unsupported(format!("K4A_START_OFFSET_NS {s:?} is not an integer"))
        })?;
    }
    info.depth_mode = info
        .tag("K4A_DEPTH_MODE")
        .and_then(DepthMode::parse)
        .or_else(|| {
            let t = info.track(TrackKind::Depth)?;
            DepthMode::ALL
                .into_iter()
                .find(|m| mode_size::depth(*m) == (t.width, t.height))
        });
    if let Some(t) = info.track(TrackKind::Color).cloned() {
        let mode = info.tag("K4A_COLOR_MODE").unwrap_or("").to_string();
        let fmt_from_tag = mode.split('_').next().unwrap_or("");
        let fourcc = t.fourcc.unwrap_or([0; 4]);
        info.color_format = match (&fourcc, fmt_from_tag) {
            (b"MJPG", _) => Some(ColorFormat::Mjpg),
            (b"NV12", _) => Some(ColorFormat::Nv12),
            (b"YUY2", _) => Some(ColorFormat::Yuy2),
            (_, "BGRA") => Some(ColorFormat::Bgra32),
            (b"BGRA", _) | ([0, 0, 0, 0], _) => Some(ColorFormat::Bgra32),
            _ => {
                return Err(RecordError::Unsupported(format!(
                    "colour FourCC {:?}",
                    String::from_utf8_lossy(&fourcc)
                )));
            }
        };
        let (w, h) = (t.width, t.height);
        info.color_resolution = mode
            .as_str()
            .split_once('_')
            .and_then(|(_, r)| ColorResolution::parse(r))
            .or_else(|| {
                ColorResolution::ALL
                    .into_iter()
                    .find(|r| mode_size::color(*r) == (w, h))
            });
    }
    Ok(())
}

/// Image sizes of the modes (the calibration crate keeps its geometry private).
pub(crate) mod mode_size {
    use holorig_k4a_calibration::{ColorResolution, DepthMode};

    /// Depth (and IR) image width and height, pixels.
    pub(crate) fn depth(m: DepthMode) -> (u32, u32) {
        match m {
            DepthMode::NfovBinned => (320, 288),
            DepthMode::NfovUnbinned => (640, 576),
            DepthMode::WfovBinned => (512, 512),
            DepthMode::WfovUnbinned => (1024, 1024),
        }
    }

    /// Colour image width and height, pixels.
    pub(crate) fn color(r: ColorResolution) -> (u32, u32) {
        match r {
            ColorResolution::R720p => (1280, 720),
            ColorResolution::R1080p => (1920, 1080),
            ColorResolution::R1440p => (2560, 1440),
            ColorResolution::R1536p => (2048, 1536),
            ColorResolution::R2160p => (3840, 2160),
            ColorResolution::R3072p => (4096, 3072),
        }
    }
}
