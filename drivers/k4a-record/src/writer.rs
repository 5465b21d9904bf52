//! A pure-Rust writer of Azure Kinect recordings in k4arecorder's layout, over any
//! `Write + Seek`: EBML header, then one Segment holding SeekHead, Info, Tracks (COLOR, DEPTH,
//! IR as `V_MS/VFW/FOURCC` with a 40-byte BITMAPINFOHEADER), the `calibration.json`
//! attachment, the `K4A_*` tags, one Cluster per capture and the Cues.
//!
//! Block times are device timestamps minus `K4A_START_OFFSET_NS`, in microsecond ticks
//! (TimestampScale 1000 ns), as libk4arecord's playback reads them back. The Segment's size is
//! written as "unknown" first and patched by [`RecordingWriter::finish`], so a recording cut short
//! by a crash still reads up to its last whole cluster.

use crate::RecordError;
use crate::ebml::id;
use crate::recording::{ColorFormat, mode_size};
use holorig_core::capture::Capture;
use holorig_k4a_calibration::{ColorResolution, DepthMode, SyncRole};
use std::io::{Seek, SeekFrom, Write};
use std::path::Path;

const MUXING_APP: u32 = 0x4D80;
const WRITING_APP: u32 = 0x5741;
const DURATION: u32 = 0x4489;
const FLAG_LACING: u32 = 0x9C;
const FILE_MIME_TYPE: u32 = 0x4660;
const TARGET_TYPE: u32 = 0x63CA;
const CUE_POINT: u32 = 0xBB;
const CUE_TIME: u32 = 0xB3;
const CUE_TRACK_POSITIONS: u32 = 0xB7;
const CUE_TRACK: u32 = 0xF7;
const CUE_CLUSTER_POSITION: u32 = 0xF1;

/// The Matroska track numbers this writer gives the K4A tracks.
const COLOR_TRACK: u8 = 1;
const DEPTH_TRACK: u8 = 2;
const IR_TRACK: u8 = 3;

/// The K4A_WIRED_SYNC_MODE tag's value of a sync role.
fn sync_tag(role: SyncRole) -> &'static str {
    match role {
        SyncRole::Standalone => "STANDALONE",
        SyncRole::Master => "MASTER",
        SyncRole::Subordinate => "SUBORDINATE",
    }
}

/// What a recording holds, written into its header.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingHeader {
    /// The device's serial number (K4A_DEVICE_SERIAL_NUMBER; omitted when empty).
    pub serial: String,
    /// Depth mode; `None`: no depth track (and no IR track).
    pub depth_mode: Option<DepthMode>,
    /// Colour format and resolution; `None`: no colour track.
    pub color: Option<(ColorFormat, ColorResolution)>,
    /// Whether an IR track is written (needs a depth mode).
    pub ir: bool,
    /// Frames per second: 5, 15 or 30 (each track's DefaultDuration is one period).
    pub fps: u32,
    /// Wired sync role.
    pub sync: SyncRole,
    /// Depth capture delay after the colour capture, microseconds (K4A_DEPTH_DELAY_NS).
    pub depth_delay_off_color_us: i32,
    /// A subordinate's delay after the master, microseconds (K4A_SUBORDINATE_DELAY_NS,
    /// written for subordinates only).
    pub subordinate_delay_off_master_us: u32,
    /// Device timestamp of block time 0, microseconds (K4A_START_OFFSET_NS); no image may be
    /// older.
    pub start_offset_us: u64,
    /// The device's raw calibration JSON, attached as `calibration.json` (`None`: no attachment).
    pub calibration_json: Option<Vec<u8>>,
}

impl Default for RecordingHeader {
    /// NFOV unbinned depth with IR, 720p BGRA colour, 30 fps, standalone, no calibration.
    fn default() -> Self {
        Self {
            serial: String::new(),
            depth_mode: Some(DepthMode::NfovUnbinned),
            color: Some((ColorFormat::Bgra32, ColorResolution::R720p)),
            ir: true,
            fps: 30,
            sync: SyncRole::Standalone,
            depth_delay_off_color_us: 0,
            subordinate_delay_off_master_us: 0,
            start_offset_us: 0,
            calibration_json: None,
        }
    }
}

/// One image to write: its bytes as the track stores them (colour) or its pixels (depth, IR),
/// and its device timestamp in microseconds.
#[derive(Clone, Copy, Debug)]
pub struct Image<'a, T> {
    /// Colour: the stored bytes (BGRA rows, one JPEG, NV12 or YUY2); depth and IR: the pixels.
    pub data: &'a [T],
    /// Device timestamp, microseconds.
    pub device_timestamp_us: u64,
}

/// The images of one capture; any may be absent.
#[derive(Clone, Copy, Debug, Default)]
pub struct Frames<'a> {
    /// Colour image (the header's format).
    pub color: Option<Image<'a, u8>>,
    /// Depth, millimetres.
    pub depth: Option<Image<'a, u16>>,
    /// Infrared intensities.
    pub ir: Option<Image<'a, u16>>,
}

/// A track this writer writes.
#[derive(Clone, Copy, Debug)]
struct Track {
    number: u8,
    name: &'static str,
    uid: u64,
    width: u32,
    height: u32,
    fourcc: [u8; 4],
    bit_count: u16,
    /// Bytes per frame when fixed (all but MJPG).
    frame_bytes: Option<usize>,
    /// Last block time written, ticks (monotonicity check).
    last_ticks: Option<u64>,
}

/// A block planned for the current capture.
#[derive(Clone, Copy)]
struct Planned {
    slot: usize,
    ticks: u64,
    len: usize,
}

/// Writes one recording; call [`finish`](Self::finish) to complete it.
pub struct RecordingWriter<W: Write + Seek> {
    out: Sink<W>,
    /// Byte offset of the Segment's payload (what SeekHead and Cues positions count from).
    segment_data: u64,
    /// Byte offset of the Segment's size field.
    segment_size_at: u64,
    seek_head_at: u64,
    /// The top-level elements the SeekHead points at, with their offsets once known.
    seek_entries: Vec<(u32, u64)>,
    duration_at: u64,
    /// COLOR, DEPTH, IR (absent ones `None`).
    tracks: [Option<Track>; 3],
    start_offset_us: u64,
    frame_period_us: u64,
    /// (cluster time in ticks, cluster position from the Segment's payload).
    cues: Vec<(u64, u64)>,
    /// Big-endian depth or IR pixels, reused from frame to frame.
    be: Vec<u8>,
    captures: u64,
    max_ticks: u64,
}

impl RecordingWriter<std::io::BufWriter<std::fs::File>> {
    /// Create (or truncate) the recording at `path` and write its header.
    pub fn create_file(path: &Path, header: &RecordingHeader) -> Result<Self, RecordError> {
        let f =
            std::fs::File::create(path).map_err(|source| RecordError::Io { offset: 0, source })?;
        Self::create(std::io::BufWriter::with_capacity(1 << 20, f), header)
    }
}

impl<W: Write + Seek> RecordingWriter<W> {
    /// Write the header of a recording described by `header` into `writer` (at its start).
    pub fn create(writer: W, header: &RecordingHeader) -> Result<Self, RecordError> {
        let tracks = plan_tracks(header)?;
        let mut out = Sink { w: writer, pos: 0 };
        let mut b = Vec::with_capacity(4096);

        // EBML header.
        master(&mut b, id::EBML, |b| {
            uint(b, 0x4286, 1); // EBMLVersion
            uint(b, 0x42F7, 1); // EBMLReadVersion
            uint(b, 0x42F2, 4); // EBMLMaxIDLength
            uint(b, 0x42F3, 8); // EBMLMaxSizeLength
            string(b, id::DOC_TYPE, "matroska");
            uint(b, 0x4287, 2); // DocTypeVersion
            uint(b, 0x4285, 2); // DocTypeReadVersion
        });
        put_id(&mut b, id::SEGMENT);
        let segment_size_at = b.len() as u64;
        // Unknown size until finish: a crashed writer leaves a readable file.
        b.extend_from_slice(&[0x01, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]);
        let segment_data = b.len() as u64;

        let mut seek_entries = vec![(id::INFO, 0), (id::TRACKS, 0)];
        if header.calibration_json.is_some() {
            seek_entries.push((id::ATTACHMENTS, 0));
        }
        seek_entries.push((id::TAGS, 0));
        seek_entries.push((id::CUES, 0));
        let seek_head_at = b.len() as u64;
        seek_head(&mut b, &seek_entries);

        let period_ns = 1_000_000_000 / u64::from(header.fps);
        seek_entries[0].1 = b.len() as u64 - segment_data;
        master(&mut b, id::INFO, |b| {
            uint(b, id::TIMESTAMP_SCALE, 1000);
            string(b, MUXING_APP, "holorig");
            string(
                b,
                WRITING_APP,
                concat!("holorig-k4a-record-", env!("CARGO_PKG_VERSION")),
            );
            // Last in Info, patched by finish.
            put_id(b, DURATION);
            put_size(b, 8);
            b.extend_from_slice(&0f64.to_be_bytes());
        });
        let duration_at = b.len() as u64 - 8;

        seek_entries[1].1 = b.len() as u64 - segment_data;
        master(&mut b, id::TRACKS, |b| {
            for t in tracks.iter().flatten() {
                track_entry(b, t, period_ns);
            }
        });

        let attachment_uid = uid_for(&header.serial, 0x0A77_AC11);
        if let Some(json) = &header.calibration_json {
            seek_entries[2].1 = b.len() as u64 - segment_data;
            master(&mut b, id::ATTACHMENTS, |b| {
                master(b, id::ATTACHED_FILE, |b| {
                    string(b, id::FILE_NAME, "calibration.json");
                    string(b, FILE_MIME_TYPE, "application/octet-stream");
                    binary(b, id::FILE_DATA, json);
                    uint(b, id::FILE_UID, attachment_uid);
                });
            });
        }

        let tags_index = seek_entries.len() - 2;
        seek_entries[tags_index].1 = b.len() as u64 - segment_data;
        master(&mut b, id::TAGS, |b| {
            write_tags(b, header, &tracks, attachment_uid);
        });

        out.write(&b)?;
        Ok(Self {
            out,
            segment_data,
            segment_size_at,
            seek_head_at,
            seek_entries,
            duration_at,
            tracks,
            start_offset_us: header.start_offset_us,
            frame_period_us: period_ns / 1000,
            cues: Vec::with_capacity(1024),
            be: Vec::new(),
            captures: 0,
            max_ticks: 0,
        })
    }

    /// The stream written to (what has reached it so far).
    pub fn get_ref(&self) -> &W {
        &self.out.w
    }

    /// Captures written so far.
    pub fn captures_written(&self) -> u64 {
        self.captures
    }

    /// Write a capture of the pipeline's type: BGRA colour (when the header records BGRA
    /// colour), depth (when it has pixels and the header a depth mode) and IR (when the header
    /// has an IR track), all at the capture's device timestamp.
    pub fn write_capture(&mut self, capture: &Capture) -> Result<(), RecordError> {
        let t = capture.device_timestamp_us;
        let image = |data| Image {
            data,
            device_timestamp_us: t,
        };
        let frames = Frames {
            color: self.tracks[0]
                .filter(|tr| tr.fourcc == *b"BGRA")
                .and(capture.color.as_ref())
                .map(|c| image(c.bgra.as_slice())),
            depth: self.tracks[1]
                .filter(|_| !capture.depth.data_mm.is_empty())
                .map(|_| Image {
                    data: capture.depth.data_mm.as_slice(),
                    device_timestamp_us: t,
                }),
            ir: self.tracks[2].and(capture.ir.as_ref()).map(|ir| Image {
                data: ir.data.as_slice(),
                device_timestamp_us: t,
            }),
        };
        self.write_frames(&frames)
    }

    /// Write the images of one capture as one cluster (two when their timestamps are more than
    /// 32.767 ms apart, the reach of a block's 16-bit relative time).
    pub fn write_frames(&mut self, frames: &Frames<'_>) -> Result<(), RecordError> {
        let index = self.captures;
        let mut plan: [Option<Planned>; 3] = [None; 3];
        let lens = [
            frames.color.map(|i| (i.data.len(), i.device_timestamp_us)),
            frames
                .depth
                .map(|i| (2 * i.data.len(), i.device_timestamp_us)),
            frames.ir.map(|i| (2 * i.data.len(), i.device_timestamp_us)),
        ];
        for (slot, l) in lens.into_iter().enumerate() {
            let Some((len, ts)) = l else { continue };
            let name = ["COLOR", "DEPTH", "IR"][slot];
            let Some(track) = self.tracks[slot] else {
                return Err(RecordError::Frame {
                    track: name,
                    index,
                    reason: "the recording has no such track".into(),
                });
            };
            if let Some(want) = track.frame_bytes
                && len != want
            {
                return Err(RecordError::Frame {
                    track: name,
                    index,
                    reason: format!(
                        "{len} bytes, expected {want} for {}x{}",
                        track.width, track.height
                    ),
                });
            }
            if len == 0 {
                return Err(RecordError::Frame {
                    track: name,
                    index,
                    reason: "empty image".into(),
                });
            }
            let ticks = ts
                .checked_sub(self.start_offset_us)
                .ok_or_else(|| RecordError::Frame {
                    track: name,
                    index,
                    reason: format!(
                        "device timestamp {ts} us is before the recording's start offset {} us",
                        self.start_offset_us
                    ),
                })?;
            if let Some(last) = track.last_ticks
                && ticks <= last
            {
                return Err(RecordError::Frame {
                    track: name,
                    index,
                    reason: format!(
                        "device timestamp {ts} us does not follow the previous one ({} us)",
                        last + self.start_offset_us
                    ),
                });
            }
            plan[slot] = Some(Planned { slot, ticks, len });
        }
        let mut sorted = [None; 3];
        let mut n = 0;
        for p in plan.iter().flatten() {
            sorted[n] = Some(*p);
            n += 1;
        }
        let sorted = &mut sorted[..n];
        sorted.sort_by_key(|p| p.map(|p| p.ticks));
        if sorted.is_empty() {
            return Err(RecordError::Frame {
                track: "capture",
                index,
                reason: "no image".into(),
            });
        }
        // Split into clusters whose blocks are within i16 ticks of the cluster's time.
        let mut start = 0;
        while start < sorted.len() {
            let t0 = sorted[start].expect("planned").ticks;
            let mut end = start + 1;
            while end < sorted.len() && sorted[end].expect("planned").ticks - t0 <= i16::MAX as u64
            {
                end += 1;
            }
            self.write_cluster(frames, &sorted[start..end], t0)?;
            start = end;
        }
        for p in sorted.iter().flatten() {
            if let Some(t) = self.tracks[p.slot].as_mut() {
                t.last_ticks = Some(p.ticks);
            }
            self.max_ticks = self.max_ticks.max(p.ticks);
        }
        self.captures += 1;
        Ok(())
    }

    fn write_cluster(
        &mut self,
        frames: &Frames<'_>,
        blocks: &[Option<Planned>],
        t0: u64,
    ) -> Result<(), RecordError> {
        let block_payload = |len: usize| 1 + 2 + 1 + len as u64;
        let mut size = 1 + 1 + uint_len(t0) as u64;
        for p in blocks.iter().flatten() {
            let s = block_payload(p.len);
            size += 1 + size_len(s) as u64 + s;
        }
        self.cues.push((t0, self.out.pos - self.segment_data));
        let mut head = [0u8; 32];
        let mut h = Cursor::new(&mut head);
        h.id(id::CLUSTER);
        h.size(size);
        h.id(id::TIMESTAMP);
        h.size(uint_len(t0) as u64);
        h.uint(t0);
        let n = h.at;
        self.out.write(&head[..n])?;
        for p in blocks.iter().flatten() {
            let s = block_payload(p.len);
            let mut head = [0u8; 16];
            let mut h = Cursor::new(&mut head);
            h.id(id::SIMPLE_BLOCK);
            h.size(s);
            let track = self.tracks[p.slot].expect("planned tracks exist").number;
            h.put(0x80 | track);
            let rel = (p.ticks - t0) as i16;
            h.put_all(&rel.to_be_bytes());
            h.put(0x80); // keyframe
            let n = h.at;
            self.out.write(&head[..n])?;
            match p.slot {
                0 => self.out.write(frames.color.expect("planned").data)?,
                slot => {
                    let img = if slot == 1 { frames.depth } else { frames.ir };
                    let px = img.expect("planned").data;
                    self.be.clear();
                    self.be.extend(px.iter().flat_map(|v| v.to_be_bytes()));
                    let be = std::mem::take(&mut self.be);
                    let r = self.out.write(&be);
                    self.be = be;
                    r?;
                }
            }
        }
        Ok(())
    }

    /// Write the Cues, patch the Segment's size, the SeekHead and the Duration, flush, and hand
    /// the stream back.
    pub fn finish(mut self) -> Result<W, RecordError> {
        let cues_at = self.out.pos - self.segment_data;
        let mut b = Vec::with_capacity(16 + 24 * self.cues.len());
        master(&mut b, id::CUES, |b| {
            for &(t, pos) in &self.cues {
                master(b, CUE_POINT, |b| {
                    uint(b, CUE_TIME, t);
                    master(b, CUE_TRACK_POSITIONS, |b| {
                        uint(b, CUE_TRACK, u64::from(self.first_track()));
                        uint(b, CUE_CLUSTER_POSITION, pos);
                    });
                });
            }
        });
        self.out.write(&b)?;
        let end = self.out.pos;
        if let Some(e) = self.seek_entries.last_mut() {
            e.1 = cues_at;
        }
        let mut sh = Vec::new();
        seek_head(&mut sh, &self.seek_entries);
        self.out.write_at(self.seek_head_at, &sh)?;
        let duration_ticks = if self.captures == 0 {
            0
        } else {
            self.max_ticks + self.frame_period_us
        };
        self.out
            .write_at(self.duration_at, &(duration_ticks as f64).to_be_bytes())?;
        let mut size = [0u8; 8];
        size[0] = 0x01;
        size[1..].copy_from_slice(&(end - self.segment_data).to_be_bytes()[1..]);
        self.out.write_at(self.segment_size_at, &size)?;
        self.out.seek(end)?;
        self.out.flush()?;
        Ok(self.out.w)
    }

    fn first_track(&self) -> u8 {
        self.tracks
            .iter()
            .flatten()
            .map(|t| t.number)
            .next()
            .unwrap_or(1)
    }
}

/// The tracks of `header`, checked.
fn plan_tracks(header: &RecordingHeader) -> Result<[Option<Track>; 3], RecordError> {
    let bad = |reason: String| Err(RecordError::Header(reason));
    if ![5, 15, 30].contains(&header.fps) {
        return bad(format!(
            "fps {}: the Azure Kinect records 5, 15 or 30",
            header.fps
        ));
    }
    if header.ir && header.depth_mode.is_none() {
        return bad("an IR track needs a depth mode".into());
    }
    if header.depth_mode.is_none() && header.color.is_none() {
        return bad("neither depth nor colour: nothing to record".into());
    }
    if i64::from(header.depth_delay_off_color_us).unsigned_abs() * u64::from(header.fps)
        >= 1_000_000
    {
        return bad(format!(
            "depth delay {} us is not within one frame period",
            header.depth_delay_off_color_us
        ));
    }
    let color = header.color.map(|(fmt, res)| {
        let (w, h) = mode_size::color(res);
        let px = w as usize * h as usize;
        let (fourcc, bits, bytes) = match fmt {
            ColorFormat::Mjpg => (*b"MJPG", 24, None),
            ColorFormat::Nv12 => (*b"NV12", 12, Some(px * 3 / 2)),
            ColorFormat::Yuy2 => (*b"YUY2", 16, Some(px * 2)),
            ColorFormat::Bgra32 => (*b"BGRA", 32, Some(px * 4)),
        };
        Track {
            number: COLOR_TRACK,
            name: "COLOR",
            uid: uid_for(&header.serial, 1),
            width: w,
            height: h,
            fourcc,
            bit_count: bits,
            frame_bytes: bytes,
            last_ticks: None,
        }
    });
    let b16g = |number, name, salt| {
        header.depth_mode.map(|m| {
            let (w, h) = mode_size::depth(m);
            Track {
                number,
                name,
                uid: uid_for(&header.serial, salt),
                width: w,
                height: h,
                fourcc: *b"b16g",
                bit_count: 16,
                frame_bytes: Some(2 * w as usize * h as usize),
                last_ticks: None,
            }
        })
    };
    let depth = b16g(DEPTH_TRACK, "DEPTH", 2);
    let ir = if header.ir {
        b16g(IR_TRACK, "IR", 3)
    } else {
        None
    };
    Ok([color, depth, ir])
}

fn write_tags(b: &mut Vec<u8>, h: &RecordingHeader, tracks: &[Option<Track>; 3], att: u64) {
    let tag = |b: &mut Vec<u8>, target: Option<(&str, u32, u64)>, name: &str, value: &str| {
        master(b, id::TAG, |b| {
            master(b, id::TARGETS, |b| {
                if let Some((kind, el, uid)) = target {
                    string(b, TARGET_TYPE, kind);
                    uint(b, el, uid);
                }
            });
            master(b, id::SIMPLE_TAG, |b| {
                string(b, id::TAG_NAME, name);
                string(b, id::TAG_STRING, value);
            });
        });
    };
    let on_track = |t: &Track| Some(("TRACK", id::TAG_TRACK_UID, t.uid));
    if let (Some(t), Some((fmt, res))) = (&tracks[0], h.color) {
        tag(b, on_track(t), "K4A_COLOR_TRACK", &t.uid.to_string());
        let mode = format!(
            "{}_{}",
            crate::recording::color_mode_name(fmt),
            res.sdk_name()
        );
        tag(b, on_track(t), "K4A_COLOR_MODE", &mode);
    }
    if let (Some(t), Some(m)) = (&tracks[1], h.depth_mode) {
        tag(b, on_track(t), "K4A_DEPTH_TRACK", &t.uid.to_string());
        tag(b, on_track(t), "K4A_DEPTH_MODE", m.sdk_name());
    }
    if let Some(t) = &tracks[2] {
        tag(b, on_track(t), "K4A_IR_TRACK", &t.uid.to_string());
        tag(b, on_track(t), "K4A_IR_MODE", "ACTIVE");
    }
    if tracks[0].is_some() && tracks[1].is_some() {
        let ns = i64::from(h.depth_delay_off_color_us) * 1000;
        tag(b, None, "K4A_DEPTH_DELAY_NS", &ns.to_string());
    }
    tag(b, None, "K4A_WIRED_SYNC_MODE", sync_tag(h.sync));
    if h.sync == SyncRole::Subordinate {
        let ns = u64::from(h.subordinate_delay_off_master_us) * 1000;
        tag(b, None, "K4A_SUBORDINATE_DELAY_NS", &ns.to_string());
    }
    if !h.serial.is_empty() {
        tag(b, None, "K4A_DEVICE_SERIAL_NUMBER", &h.serial);
    }
    if h.calibration_json.is_some() {
        let target = Some(("ATTACHMENT", id::TAG_ATTACHMENT_UID, att));
        tag(b, target, "K4A_CALIBRATION_FILE", "calibration.json");
    }
    let start_ns = h.start_offset_us * 1000;
    tag(b, None, "K4A_START_OFFSET_NS", &start_ns.to_string());
}

fn track_entry(b: &mut Vec<u8>, t: &Track, period_ns: u64) {
    master(b, id::TRACK_ENTRY, |b| {
        uint(b, id::TRACK_NUMBER, u64::from(t.number));
        uint(b, id::TRACK_UID, t.uid);
        uint(b, id::TRACK_TYPE, 1); // video
        uint(b, FLAG_LACING, 0);
        string(b, id::CODEC_ID, "V_MS/VFW/FOURCC");
        string(b, id::NAME, t.name);
        // BITMAPINFOHEADER, little-endian, 40 bytes.
        let mut bih = [0u8; 40];
        bih[0..4].copy_from_slice(&40u32.to_le_bytes());
        bih[4..8].copy_from_slice(&t.width.to_le_bytes());
        bih[8..12].copy_from_slice(&t.height.to_le_bytes());
        bih[12..14].copy_from_slice(&1u16.to_le_bytes());
        bih[14..16].copy_from_slice(&t.bit_count.to_le_bytes());
        bih[16..20].copy_from_slice(&t.fourcc);
        let image_bytes = t.frame_bytes.unwrap_or(0) as u32;
        bih[20..24].copy_from_slice(&image_bytes.to_le_bytes());
        binary(b, id::CODEC_PRIVATE, &bih);
        uint(b, id::DEFAULT_DURATION, period_ns);
        master(b, id::VIDEO, |b| {
            uint(b, id::PIXEL_WIDTH, u64::from(t.width));
            uint(b, id::PIXEL_HEIGHT, u64::from(t.height));
        });
    });
}

/// The SeekHead with fixed-width (8-byte) positions, so finish can rewrite it in place.
fn seek_head(b: &mut Vec<u8>, entries: &[(u32, u64)]) {
    master(b, id::SEEK_HEAD, |b| {
        for &(el, pos) in entries {
            master(b, id::SEEK, |b| {
                let mut idb = Vec::with_capacity(4);
                put_id(&mut idb, el);
                binary(b, id::SEEK_ID, &idb);
                put_id(b, id::SEEK_POSITION);
                put_size(b, 8);
                b.extend_from_slice(&pos.to_be_bytes());
            });
        }
    });
}

/// A track or attachment UID: non-zero, stable for a serial (FNV-1a of the serial and `salt`),
/// so the same rig writes the same headers.
fn uid_for(serial: &str, salt: u64) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for byte in serial.bytes().chain(salt.to_le_bytes()) {
        h ^= u64::from(byte);
        h = h.wrapping_mul(0x0100_0000_01B3);
    }
    // Positive in an i64 too (some readers keep UIDs signed), never zero.
    (h >> 1).max(1)
}

/// The output stream, tracking the byte offset for errors and positions.
struct Sink<W> {
    w: W,
    pos: u64,
}

impl<W: Write + Seek> Sink<W> {
    fn write(&mut self, b: &[u8]) -> Result<(), RecordError> {
        self.w.write_all(b).map_err(|source| RecordError::Io {
            offset: self.pos,
            source,
        })?;
        self.pos += b.len() as u64;
        Ok(())
    }

    fn seek(&mut self, to: u64) -> Result<(), RecordError> {
        self.w
            .seek(SeekFrom::Start(to))
            .map_err(|source| RecordError::Io { offset: to, source })?;
        self.pos = to;
        Ok(())
    }

    fn write_at(&mut self, at: u64, b: &[u8]) -> Result<(), RecordError> {
        self.seek(at)?;
        self.write(b)
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        self.w.flush().map_err(|source| RecordError::Io {
            offset: self.pos,
            source,
        })
    }
}

/// Writes element headers into a fixed buffer (no allocation per block).
struct Cursor<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn new(buf: &'a mut [u8]) -> Self {
        Self { buf, at: 0 }
    }

    fn put(&mut self, v: u8) {
        self.buf[self.at] = v;
        self.at += 1;
    }

    fn put_all(&mut self, v: &[u8]) {
        self.buf[self.at..self.at + v.len()].copy_from_slice(v);
        self.at += v.len();
    }

    fn id(&mut self, el: u32) {
        let bytes = el.to_be_bytes();
        let skip = (el.leading_zeros() / 8) as usize;
        self.put_all(&bytes[skip..]);
    }

    fn size(&mut self, s: u64) {
        let n = size_len(s);
        let v = s | (1u64 << (7 * n));
        self.put_all(&v.to_be_bytes()[8 - n..]);
    }

    fn uint(&mut self, v: u64) {
        let n = uint_len(v);
        self.put_all(&v.to_be_bytes()[8 - n..]);
    }
}

/// Bytes of the shortest size vint holding `s` (the all-ones value of a length is reserved).
fn size_len(s: u64) -> usize {
    (1..=8).find(|&n| s < (1u64 << (7 * n)) - 1).unwrap_or(8)
}

/// Bytes of the shortest big-endian unsigned integer holding `v` (at least one).
fn uint_len(v: u64) -> usize {
    (8 - (v.leading_zeros() / 8) as usize).max(1)
}

fn put_id(b: &mut Vec<u8>, el: u32) {
    let bytes = el.to_be_bytes();
    let skip = (el.leading_zeros() / 8) as usize;
    b.extend_from_slice(&bytes[skip..]);
}

fn put_size(b: &mut Vec<u8>, s: u64) {
    let n = size_len(s);
    let v = s | (1u64 << (7 * n));
    b.extend_from_slice(&v.to_be_bytes()[8 - n..]);
}

/// A master element: its children are built by `f`, then the header goes in front.
fn master(b: &mut Vec<u8>, el: u32, f: impl FnOnce(&mut Vec<u8>)) {
    let start = b.len();
    f(b);
    let payload = b.len() - start;
    let mut head = Vec::with_capacity(12);
    put_id(&mut head, el);
    put_size(&mut head, payload as u64);
    b.splice(start..start, head);
}

fn uint(b: &mut Vec<u8>, el: u32, v: u64) {
    put_id(b, el);
    let n = uint_len(v);
    put_size(b, n as u64);
    b.extend_from_slice(&v.to_be_bytes()[8 - n..]);
}

fn binary(b: &mut Vec<u8>, el: u32, v: &[u8]) {
    put_id(b, el);
    put_size(b, v.len() as u64);
    b.extend_from_slice(v);
}

fn string(b: &mut Vec<u8>, el: u32, v: &str) {
    binary(b, el, v.as_bytes());
}

/// Writes the captures `next` fills (until it returns `false`) as the recording at `path`; the
/// start offset is the first capture's device timestamp. Returns the captures written; a
/// recording with no capture is refused before the file is created.
pub fn record_file<E: From<RecordError>>(
    path: &Path,
    mut header: RecordingHeader,
    mut next: impl FnMut(&mut Capture) -> Result<bool, E>,
) -> Result<u64, E> {
    let mut cap = Capture::default();
    if !next(&mut cap)? {
        return Err(
            RecordError::Unsupported(format!("{}: no capture to record", path.display())).into(),
        );
    }
    header.start_offset_us = cap.device_timestamp_us;
    let mut w = RecordingWriter::create_file(path, &header)?;
    loop {
        w.write_capture(&cap)?;
        if !next(&mut cap)? {
            break;
        }
    }
    let n = w.captures_written();
    w.finish()?;
    Ok(n)
}
