//! holorig-wire: the fused cloud as it crosses from the fusion host to the CGH hosts.
//!
//! One frame is a 72-byte header and the points in four arrays, all little-endian (the layout,
//! field by field, is in `docs/wire.md`):
//!
//! * positions as three `u16` per point, steps of the header's per-axis scale from its origin
//!   (the cloud's bounding box cut in 65,535 steps: at most half a step off, 19 um over a 2.5 m
//!   box);
//! * normals octahedrally folded into two `i16` (about 1e-4 rad), a reserved code for "unknown";
//! * colours as three `u8` (sRGB, exact) and the camera each point's normal faces (`u8`).
//!
//! 14 bytes a point against 28 for the fused cloud in memory: 1.4 MB for 100k points, 336 Mbit/s
//! at 30 clouds a second. A CRC-32 of the payload in the header makes a torn or corrupted frame
//! an error, never a cloud. Decoding is deterministic, so every host that decodes a frame holds
//! the same points to the bit.

#![warn(missing_docs)]

pub mod feed;

use glam::Vec3;
use holorig_core::cloud::PointCloud;
use rayon::prelude::*;

/// Points per parallel task of encoding and decoding (the caller's rayon pool runs them: run
/// a hot caller inside a pool of its own, whose local queues do not allocate).
const CHUNK: usize = 8192;

/// The first four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"HRCF";
/// The format version this crate writes and reads.
pub const VERSION: u16 = 2;
/// Bytes of the version-2 header.
pub const HEADER_BYTES: usize = 72;
/// Where the checksummed bytes begin: the header's last field and the payload.
const CRC_FROM: usize = 64;
/// Bytes of one point in the payload.
pub const POINT_BYTES: usize = 14;
/// Quantisation steps of a position axis.
const STEPS: f32 = 65_535.0;
/// Octahedral normal components are stored times this.
const NORMAL_SCALE: f32 = 32_767.0;
/// The code of a normal that is unknown (zero in the cloud).
const NO_NORMAL: i16 = i16::MIN;
/// Header flag: the frame's normals are meaningful.
const FLAG_NORMALS: u8 = 1;

/// What a frame says about its cloud besides the points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameMeta {
    /// Sequence number of the capture set.
    pub sequence: u64,
    /// Time of the capture set, microseconds on the rig's time base.
    pub time_us: i64,
    /// Cameras that contributed.
    pub cameras: u8,
    /// Voxel size the fusion used, metres.
    pub voxel_m: f32,
    /// When the capture set's first frame reached the fusion host, microseconds since the Unix
    /// epoch on its wall clock (0: unknown). A CGH host whose clock agrees (the same machine,
    /// or PTP) counts its capture-to-SLM latency from it.
    pub origin_unix_us: i64,
}

/// A decoded frame's header.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Header {
    /// Sequence, time, cameras and voxel size.
    pub meta: FrameMeta,
    /// Points in the frame.
    pub points: u32,
    /// Position of quantisation step 0 on each axis, metres.
    pub origin_m: Vec3,
    /// Metres per quantisation step on each axis (0 where all points share the axis' value).
    pub scale_m: Vec3,
}

impl Header {
    /// The largest distance of a decoded position from the encoded one on each axis, metres
    /// (half a step, plus the f32 rounding of `origin + q * scale`).
    pub fn position_error_m(&self) -> Vec3 {
        let ulp = (self.origin_m.abs() + self.scale_m * STEPS) * f32::EPSILON;
        self.scale_m * 0.5 + ulp * 2.0
    }
}

/// Why a frame could not be written or read. Reading never yields a partial cloud.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WireError {
    /// The frame ends before its header or its points do.
    #[error("frame truncated: {needed} bytes needed, {got} present")]
    Truncated {
        /// Bytes the header says the frame holds (or the header's own length).
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// More bytes than the header's point count accounts for.
    #[error("frame length {got} bytes, but its header's {points} points make {expected}")]
    Length {
        /// Bytes the header accounts for.
        expected: usize,
        /// Bytes given.
        got: usize,
        /// The header's point count.
        points: u32,
    },
    /// Not a holorig cloud frame.
    #[error("not a cloud frame: magic {found:02x?}, expected {MAGIC:02x?} (\"HRCF\")")]
    Magic {
        /// The first four bytes.
        found: [u8; 4],
    },
    /// A version this build cannot read.
    #[error("cloud frame version {found}: this build reads version {VERSION}")]
    Version {
        /// The frame's version.
        found: u16,
    },
    /// The payload's checksum does not match the header's: a torn or corrupted frame.
    #[error("cloud frame {sequence}: payload checksum {found:08x}, header says {expected:08x}")]
    Checksum {
        /// The frame's sequence number.
        sequence: u64,
        /// The header's CRC-32.
        expected: u32,
        /// The payload's.
        found: u32,
    },
    /// A header field that no encoder writes.
    #[error("cloud frame header field `{field}`: {value}")]
    Header {
        /// The field's name (as in `docs/wire.md`).
        field: &'static str,
        /// Its value, as text.
        value: String,
    },
    /// A point that cannot be encoded (non-finite position or normal).
    #[error("point {index}: {field} is not finite")]
    NotFinite {
        /// Index of the point.
        index: usize,
        /// `position` or `normal`.
        field: &'static str,
    },
    /// The cloud's arrays differ in length.
    #[error("{field} holds {len} entries for {points} points")]
    Mismatch {
        /// The array whose length is wrong.
        field: &'static str,
        /// Its length.
        len: usize,
        /// The positions' count.
        points: usize,
    },
    /// More points than a frame can count.
    #[error("{points} points: a frame holds at most {max}", max = u32::MAX)]
    TooMany {
        /// The cloud's points.
        points: usize,
    },
}

/// Bytes of the frame of an `n`-point cloud.
pub fn frame_bytes(n: usize) -> usize {
    HEADER_BYTES + n * POINT_BYTES
}

/// Encodes `cloud` (positions in metres; normals unit length or zero where unknown) and the
/// camera of each point into `out`, replacing its contents: a call with no more points than an
/// earlier one on the same `out` allocates nothing.
pub fn encode(
    meta: &FrameMeta,
    cloud: &PointCloud,
    point_cameras: &[u8],
    out: &mut Vec<u8>,
) -> Result<(), WireError> {
    let n = cloud.len();
    for (field, len) in [
        ("colors", cloud.colors.len()),
        ("normals", cloud.normals.len()),
        ("point_cameras", point_cameras.len()),
    ] {
        if len != n {
            return Err(WireError::Mismatch {
                field,
                len,
                points: n,
            });
        }
    }
    let count = u32::try_from(n).map_err(|_| WireError::TooMany { points: n })?;
    // The box and whether every position is finite, in parallel; the first bad point is
    // looked for only when there is one.
    let bounds = |p: &[Vec3]| {
        p.iter().fold(
            (
                Vec3::splat(f32::INFINITY),
                Vec3::splat(f32::NEG_INFINITY),
                true,
            ),
            |(lo, hi, ok), p| (lo.min(*p), hi.max(*p), ok && p.is_finite()),
        )
    };
    let (mut lo, mut hi, finite) = cloud.positions.par_chunks(CHUNK).map(bounds).reduce(
        || bounds(&[]),
        |(a, b, x), (c, d, y)| (a.min(c), b.max(d), x && y),
    );
    if !finite && let Some(index) = cloud.positions.iter().position(|p| !p.is_finite()) {
        return Err(WireError::NotFinite {
            index,
            field: "position",
        });
    }
    let normals_finite = cloud
        .normals
        .par_chunks(CHUNK)
        .all(|c| c.iter().all(|v| v.is_finite()));
    if !normals_finite && let Some(index) = cloud.normals.iter().position(|v| !v.is_finite()) {
        return Err(WireError::NotFinite {
            index,
            field: "normal",
        });
    }
    if n == 0 {
        (lo, hi) = (Vec3::ZERO, Vec3::ZERO);
    }
    let scale = (hi - lo) / STEPS;
    let inv = Vec3::select(scale.cmpgt(Vec3::ZERO), scale.recip(), Vec3::ZERO);

    out.clear();
    out.resize(frame_bytes(n), 0);
    out[64..72].copy_from_slice(&meta.origin_unix_us.to_le_bytes());
    let (_, payload) = out.split_at_mut(HEADER_BYTES);
    let (pos, rest) = payload.split_at_mut(6 * n);
    let (nrm, rest) = rest.split_at_mut(4 * n);
    let (col, cam) = rest.split_at_mut(3 * n);
    pos.par_chunks_mut(6 * CHUNK)
        .zip(cloud.positions.par_chunks(CHUNK))
        .for_each(|(out, ps)| {
            for (p, q) in ps.iter().zip(out.chunks_exact_mut(6)) {
                // Round to nearest by adding a half and truncating: `f32::round` is a libm
                // call on the baseline x86-64 target, and the saturating cast clamps to
                // 0..=65535.
                let s = (*p - lo) * inv + Vec3::splat(0.5);
                let [x, y, z] = [s.x as u16, s.y as u16, s.z as u16].map(u16::to_le_bytes);
                q.copy_from_slice(&[x[0], x[1], y[0], y[1], z[0], z[1]]);
            }
        });
    let any_normal = nrm
        .par_chunks_mut(4 * CHUNK)
        .zip(cloud.normals.par_chunks(CHUNK))
        .map(|(out, vs)| {
            let mut any = false;
            for (v, q) in vs.iter().zip(out.chunks_exact_mut(4)) {
                let (a, b) = fold_normal(*v);
                any |= a != NO_NORMAL;
                let (a, b) = (a.to_le_bytes(), b.to_le_bytes());
                q.copy_from_slice(&[a[0], a[1], b[0], b[1]]);
            }
            any
        })
        .reduce(|| false, |a, b| a || b);
    for (c, q) in cloud.colors.iter().zip(col.chunks_exact_mut(3)) {
        q.copy_from_slice(c);
    }
    cam.copy_from_slice(point_cameras);
    let crc = crc32fast::hash(&out[CRC_FROM..]);
    let head = &mut out[..HEADER_BYTES];

    head[0..4].copy_from_slice(&MAGIC);
    head[4..6].copy_from_slice(&VERSION.to_le_bytes());
    head[6..8].copy_from_slice(&(HEADER_BYTES as u16).to_le_bytes());
    head[8..16].copy_from_slice(&meta.sequence.to_le_bytes());
    head[16..24].copy_from_slice(&meta.time_us.to_le_bytes());
    head[24..28].copy_from_slice(&count.to_le_bytes());
    head[28] = meta.cameras;
    head[29] = if any_normal { FLAG_NORMALS } else { 0 };
    // 30..32 reserved, zero.
    head[32..36].copy_from_slice(&meta.voxel_m.to_le_bytes());
    for (k, v) in lo
        .to_array()
        .into_iter()
        .chain(scale.to_array())
        .enumerate()
    {
        head[36 + 4 * k..40 + 4 * k].copy_from_slice(&v.to_le_bytes());
    }
    head[60..64].copy_from_slice(&crc.to_le_bytes());
    Ok(())
}

/// Reads a frame's header alone, checking what can be checked without the payload's checksum
/// (magic, version, lengths, finite origin and scale).
pub fn header(frame: &[u8]) -> Result<Header, WireError> {
    if frame.len() < HEADER_BYTES {
        return Err(WireError::Truncated {
            needed: HEADER_BYTES,
            got: frame.len(),
        });
    }
    let u16_at = |at: usize| u16::from_le_bytes([frame[at], frame[at + 1]]);
    let u32_at = |at: usize| u32::from_le_bytes(frame[at..at + 4].try_into().unwrap_or([0; 4]));
    let u64_at = |at: usize| u64::from_le_bytes(frame[at..at + 8].try_into().unwrap_or([0; 8]));
    let f32_at = |at: usize| f32::from_bits(u32_at(at));
    let magic = [frame[0], frame[1], frame[2], frame[3]];
    if magic != MAGIC {
        return Err(WireError::Magic { found: magic });
    }
    let version = u16_at(4);
    if version != VERSION {
        return Err(WireError::Version { found: version });
    }
    let header_len = usize::from(u16_at(6));
    if header_len != HEADER_BYTES {
        return Err(WireError::Header {
            field: "header_bytes",
            value: header_len.to_string(),
        });
    }
    let points = u32_at(24);
    let expected = frame_bytes(points as usize);
    if frame.len() < expected {
        return Err(WireError::Truncated {
            needed: expected,
            got: frame.len(),
        });
    }
    if frame.len() > expected {
        return Err(WireError::Length {
            expected,
            got: frame.len(),
            points,
        });
    }
    let v3 = |at: usize| Vec3::new(f32_at(at), f32_at(at + 4), f32_at(at + 8));
    let (origin_m, scale_m) = (v3(36), v3(48));
    for (field, v) in [("origin_m", origin_m), ("scale_m", scale_m)] {
        if !v.is_finite() || (field == "scale_m" && v.min_element() < 0.0) {
            return Err(WireError::Header {
                field,
                value: format!("{v}"),
            });
        }
    }
    let voxel_m = f32_at(32);
    if !voxel_m.is_finite() || voxel_m < 0.0 {
        return Err(WireError::Header {
            field: "voxel_m",
            value: voxel_m.to_string(),
        });
    }
    Ok(Header {
        meta: FrameMeta {
            sequence: u64_at(8),
            time_us: u64_at(16) as i64,
            cameras: frame[28],
            voxel_m,
            origin_unix_us: u64_at(64) as i64,
        },
        points,
        origin_m,
        scale_m,
    })
}

/// Decodes `frame` into `cloud` and `point_cameras` (replacing their contents; no allocation
/// once they have room). On an error they are left as they were.
pub fn decode(
    frame: &[u8],
    cloud: &mut PointCloud,
    point_cameras: &mut Vec<u8>,
) -> Result<Header, WireError> {
    let h = header(frame)?;
    let payload = &frame[HEADER_BYTES..];
    let expected = u32::from_le_bytes([frame[60], frame[61], frame[62], frame[63]]);
    let found = crc32fast::hash(&frame[CRC_FROM..]);
    if found != expected {
        return Err(WireError::Checksum {
            sequence: h.meta.sequence,
            expected,
            found,
        });
    }
    let n = h.points as usize;
    let (pos, rest) = payload.split_at(6 * n);
    let (nrm, rest) = rest.split_at(4 * n);
    let (col, cam) = rest.split_at(3 * n);
    cloud.clear();
    // Sized first (within the capacity an earlier frame left), then filled in parallel.
    cloud.positions.resize(n, Vec3::ZERO);
    cloud.normals.resize(n, Vec3::ZERO);
    cloud
        .positions
        .par_chunks_mut(CHUNK)
        .zip(pos.par_chunks(6 * CHUNK))
        .for_each(|(ps, qs)| {
            for (p, q) in ps.iter_mut().zip(qs.chunks_exact(6)) {
                let s = |k: usize| f32::from(u16::from_le_bytes([q[2 * k], q[2 * k + 1]]));
                *p = h.origin_m + Vec3::new(s(0), s(1), s(2)) * h.scale_m;
            }
        });
    cloud
        .normals
        .par_chunks_mut(CHUNK)
        .zip(nrm.par_chunks(4 * CHUNK))
        .for_each(|(vs, qs)| {
            for (v, q) in vs.iter_mut().zip(qs.chunks_exact(4)) {
                *v = unfold_normal(
                    i16::from_le_bytes([q[0], q[1]]),
                    i16::from_le_bytes([q[2], q[3]]),
                );
            }
        });
    cloud
        .colors
        .extend(col.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
    point_cameras.clear();
    point_cameras.extend_from_slice(cam);
    Ok(h)
}

/// The first four bytes of a viewer table.
pub const VIEWERS_MAGIC: [u8; 4] = *b"HRVT";
/// The viewer table's format version.
pub const VIEWERS_VERSION: u16 = 1;
/// Bytes of a viewer table's header (magic, version, slot count, sequence) and of one slot.
const VIEWERS_HEAD: usize = 16;
const SLOT_BYTES: usize = 33;

/// One viewer slot as the fusion host tells the CGH hosts about it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlotState {
    /// A viewer is there.
    pub active: bool,
    /// Bumped on every add and remove: a CGH host that sees a new value starts the viewer
    /// afresh.
    pub generation: u64,
    /// The viewer's position, world metres.
    pub position_m: [f64; 3],
}

/// Encodes every viewer slot's state into `out` (replacing it): magic `HRVT`, version `u16`,
/// slot count `u16`, sequence `u64`, then per slot `u8` active, `u64` generation, `3 x f64`
/// position in metres, and a CRC-32 of everything before it. Little-endian.
pub fn encode_viewers(
    sequence: u64,
    slots: &[SlotState],
    out: &mut Vec<u8>,
) -> Result<(), WireError> {
    let count = u16::try_from(slots.len()).map_err(|_| WireError::TooMany {
        points: slots.len(),
    })?;
    if let Some(index) = slots
        .iter()
        .position(|s| !s.position_m.iter().all(|v| v.is_finite()))
    {
        return Err(WireError::NotFinite {
            index,
            field: "position",
        });
    }
    out.clear();
    out.extend_from_slice(&VIEWERS_MAGIC);
    out.extend_from_slice(&VIEWERS_VERSION.to_le_bytes());
    out.extend_from_slice(&count.to_le_bytes());
    out.extend_from_slice(&sequence.to_le_bytes());
    for s in slots {
        out.push(u8::from(s.active));
        out.extend_from_slice(&s.generation.to_le_bytes());
        for v in s.position_m {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    let crc = crc32fast::hash(out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(())
}

/// Decodes a viewer table into `slots` (replacing them; left as they were on an error);
/// returns its sequence number.
pub fn decode_viewers(bytes: &[u8], slots: &mut Vec<SlotState>) -> Result<u64, WireError> {
    if bytes.len() < VIEWERS_HEAD + 4 {
        return Err(WireError::Truncated {
            needed: VIEWERS_HEAD + 4,
            got: bytes.len(),
        });
    }
    let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != VIEWERS_MAGIC {
        return Err(WireError::Magic { found: magic });
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != VIEWERS_VERSION {
        return Err(WireError::Header {
            field: "viewer table version",
            value: version.to_string(),
        });
    }
    let count = usize::from(u16::from_le_bytes([bytes[6], bytes[7]]));
    let expected = VIEWERS_HEAD + count * SLOT_BYTES + 4;
    if bytes.len() != expected {
        return Err(WireError::Length {
            expected,
            got: bytes.len(),
            points: count as u32,
        });
    }
    let u64_at = |at: usize| {
        let mut b = [0; 8];
        b.copy_from_slice(&bytes[at..at + 8]);
        u64::from_le_bytes(b)
    };
    let sequence = u64_at(8);
    check_trailer(bytes, sequence)?;
    let mut decoded = Vec::with_capacity(count);
    for k in 0..count {
        let at = VIEWERS_HEAD + k * SLOT_BYTES;
        let position_m = std::array::from_fn(|i| f64::from_bits(u64_at(at + 9 + 8 * i)));
        if !position_m.iter().all(|v: &f64| v.is_finite()) {
            return Err(WireError::NotFinite {
                index: k,
                field: "position",
            });
        }
        decoded.push(SlotState {
            active: bytes[at] != 0,
            generation: u64_at(at + 1),
            position_m,
        });
    }
    *slots = decoded;
    Ok(sequence)
}

/// Checks a message whose last four bytes are the CRC-32 of all before it (its length already
/// checked, at least 4); `sequence` names it in the error.
fn check_trailer(bytes: &[u8], sequence: u64) -> Result<(), WireError> {
    let body = bytes.len() - 4;
    let stated = u32::from_le_bytes([
        bytes[body],
        bytes[body + 1],
        bytes[body + 2],
        bytes[body + 3],
    ]);
    let found = crc32fast::hash(&bytes[..body]);
    if found != stated {
        return Err(WireError::Checksum {
            sequence,
            expected: stated,
            found,
        });
    }
    Ok(())
}

/// The first four bytes of an encoded hologram (an SLM frame crossing to the host its SLM
/// hangs off).
pub const SLM_MAGIC: [u8; 4] = *b"HRSF";
/// The SLM frame message's version.
pub const SLM_VERSION: u16 = 1;
const SLM_HEAD: usize = 32;

/// Encodes `frame` into `out` (replacing it; no allocation once `out` has room): magic `HRSF`,
/// version `u16`, plane count `u16`, width and height `u32`, capture-set sequence and viewer
/// `u64`, the planes (row-major 8-bit levels, in wavelength order), a CRC-32 of all before it.
pub fn encode_slm_frame(
    frame: &holorig_core::slm::SlmFrame,
    out: &mut Vec<u8>,
) -> Result<(), WireError> {
    let pixels = frame.width as usize * frame.height as usize;
    if let Some(k) = frame.planes.iter().position(|p| p.len() != pixels) {
        return Err(WireError::Mismatch {
            field: "planes",
            len: frame.planes[k].len(),
            points: pixels,
        });
    }
    let planes = u16::try_from(frame.planes.len()).map_err(|_| WireError::TooMany {
        points: frame.planes.len(),
    })?;
    out.clear();
    out.extend_from_slice(&SLM_MAGIC);
    out.extend_from_slice(&SLM_VERSION.to_le_bytes());
    out.extend_from_slice(&planes.to_le_bytes());
    out.extend_from_slice(&frame.width.to_le_bytes());
    out.extend_from_slice(&frame.height.to_le_bytes());
    out.extend_from_slice(&frame.sequence.to_le_bytes());
    out.extend_from_slice(&(frame.viewer as u64).to_le_bytes());
    for p in &frame.planes {
        out.extend_from_slice(p);
    }
    let crc = crc32fast::hash(out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(())
}

/// Decodes an encoded hologram into `frame` (its planes reused; left as it was on an error).
pub fn decode_slm_frame(
    bytes: &[u8],
    frame: &mut holorig_core::slm::SlmFrame,
) -> Result<(), WireError> {
    if bytes.len() < SLM_HEAD + 4 {
        return Err(WireError::Truncated {
            needed: SLM_HEAD + 4,
            got: bytes.len(),
        });
    }
    let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != SLM_MAGIC {
        return Err(WireError::Magic { found: magic });
    }
    let u16_at = |at: usize| u16::from_le_bytes([bytes[at], bytes[at + 1]]);
    let u32_at =
        |at: usize| u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let u64_at = |at: usize| {
        let mut b = [0; 8];
        b.copy_from_slice(&bytes[at..at + 8]);
        u64::from_le_bytes(b)
    };
    if u16_at(4) != SLM_VERSION {
        return Err(WireError::Header {
            field: "SLM frame version",
            value: u16_at(4).to_string(),
        });
    }
    let (planes, width, height) = (usize::from(u16_at(6)), u32_at(8), u32_at(12));
    let pixels = width as usize * height as usize;
    let expected = SLM_HEAD + planes * pixels + 4;
    if bytes.len() != expected {
        return Err(WireError::Length {
            expected,
            got: bytes.len(),
            points: pixels as u32,
        });
    }
    check_trailer(bytes, u64_at(16))?;
    frame.width = width;
    frame.height = height;
    frame.sequence = u64_at(16);
    frame.viewer = u64_at(24) as usize;
    frame.planes.resize_with(planes, Vec::new);
    for (k, p) in frame.planes.iter_mut().enumerate() {
        let at = SLM_HEAD + k * pixels;
        p.clear();
        p.extend_from_slice(&bytes[at..at + pixels]);
    }
    Ok(())
}

/// A unit normal folded onto the octahedron and quantised; `(NO_NORMAL, NO_NORMAL)` for a zero
/// (unknown) normal.
fn fold_normal(v: Vec3) -> (i16, i16) {
    let l1 = v.x.abs() + v.y.abs() + v.z.abs();
    if l1 < 1e-12 {
        return (NO_NORMAL, NO_NORMAL);
    }
    let inv = 1.0 / l1;
    let (x, y) = (v.x * inv, v.y * inv);
    // Both sides computed and one chosen: the branch would be a coin toss.
    let (fx, fy) = ((1.0 - y.abs()) * sign(x), (1.0 - x.abs()) * sign(y));
    let back = v.z < 0.0;
    let (x, y) = (if back { fx } else { x }, if back { fy } else { y });
    // Half away from zero, then truncated (see the positions); |t| <= 1 keeps the code off
    // NO_NORMAL.
    let q = |t: f32| (t.clamp(-1.0, 1.0) * NORMAL_SCALE + 0.5f32.copysign(t)) as i16;
    (q(x), q(y))
}

/// The unit normal of a folded pair ([`fold_normal`]); zero for the unknown code. Branch-free
/// (random normals make the fold's branch a coin toss): where z < 0 each of x and y moves by
/// -z towards zero's far side, which is the fold undone.
fn unfold_normal(a: i16, b: i16) -> Vec3 {
    const STEP: f32 = 1.0 / NORMAL_SCALE;
    let (x, y) = (f32::from(a) * STEP, f32::from(b) * STEP);
    let z = 1.0 - x.abs() - y.abs();
    let t = (-z).max(0.0);
    let v = Vec3::new(x - t * sign(x), y - t * sign(y), z).normalize_or_zero();
    if a == NO_NORMAL && b == NO_NORMAL {
        Vec3::ZERO
    } else {
        v
    }
}

/// +1 for zero and positive values: the octahedral fold must not map 0 to 0.
fn sign(t: f32) -> f32 {
    if t >= 0.0 { 1.0 } else { -1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::rng::Rng;

    fn cloud(n: usize, seed: u64) -> (PointCloud, Vec<u8>) {
        let mut rng = Rng::new(seed);
        let mut c = PointCloud::with_capacity(n);
        let mut cams = Vec::new();
        for i in 0..n {
            c.positions.push(Vec3::new(
                rng.range(-1.2, 1.3) as f32,
                rng.range(-0.9, 1.1) as f32,
                rng.range(0.0, 2.0) as f32,
            ));
            let v = Vec3::new(
                rng.range(-1.0, 1.0) as f32,
                rng.range(-1.0, 1.0) as f32,
                rng.range(-1.0, 1.0) as f32,
            );
            // Every 17th normal unknown.
            c.normals.push(if i % 17 == 0 {
                Vec3::ZERO
            } else {
                v.normalize()
            });
            c.colors
                .push([(i % 256) as u8, (i * 7 % 256) as u8, (i * 13 % 256) as u8]);
            cams.push((i % 8) as u8);
        }
        (c, cams)
    }

    const META: FrameMeta = FrameMeta {
        sequence: 4711,
        time_us: -1_234_567,
        cameras: 7,
        voxel_m: 0.004,
        origin_unix_us: 1_766_000_000_123_456,
    };

    #[test]
    fn a_cloud_comes_back_within_its_quantisation() {
        let (c, cams) = cloud(5000, 1);
        let mut bytes = Vec::new();
        encode(&META, &c, &cams, &mut bytes).unwrap();
        assert_eq!(bytes.len(), HEADER_BYTES + 5000 * POINT_BYTES);
        let (mut d, mut dc) = (PointCloud::default(), Vec::new());
        let h = decode(&bytes, &mut d, &mut dc).unwrap();
        assert_eq!((h.meta, h.points), (META, 5000));
        let tol = h.position_error_m();
        // 2.5 m over 65,535 steps: about 19 um at most.
        assert!(tol.max_element() < 2.5e-5, "{tol}");
        for (i, (a, b)) in c.positions.iter().zip(&d.positions).enumerate() {
            let e = (*a - *b).abs();
            assert!(e.cmple(tol).all(), "point {i}: {a} -> {b}, off {e} > {tol}");
        }
        for (i, (a, b)) in c.normals.iter().zip(&d.normals).enumerate() {
            if *a == Vec3::ZERO {
                assert_eq!(*b, Vec3::ZERO, "point {i}: an unknown normal stays unknown");
            } else {
                // atan2 of |a x b| and a . b in f64: acos of an f32 dot near 1 cannot resolve
                // angles below about 3e-4 rad.
                let (a64, b64) = (a.as_dvec3(), b.as_dvec3());
                let angle = a64.cross(b64).length().atan2(a64.dot(b64));
                assert!(angle < 2e-4, "point {i}: normal {a} -> {b}, {angle} rad");
                assert!((b.length() - 1.0).abs() < 1e-6);
            }
        }
        assert_eq!(c.colors, d.colors);
        assert_eq!(cams, dc);
    }

    #[test]
    fn decoding_is_deterministic_and_a_decoded_cloud_encodes_to_the_same_points() {
        let (c, cams) = cloud(800, 2);
        let mut bytes = Vec::new();
        encode(&META, &c, &cams, &mut bytes).unwrap();
        let (mut d1, mut d2, mut k) = (PointCloud::default(), PointCloud::default(), Vec::new());
        decode(&bytes, &mut d1, &mut k).unwrap();
        decode(&bytes, &mut d2, &mut k).unwrap();
        assert_eq!(d1, d2);
        // A second trip moves nothing by more than the first trip's error.
        let mut again = Vec::new();
        encode(&META, &d1, &k, &mut again).unwrap();
        let mut d3 = PointCloud::default();
        let h = decode(&again, &mut d3, &mut k).unwrap();
        let tol = h.position_error_m();
        for (a, b) in d1.positions.iter().zip(&d3.positions) {
            assert!((*a - *b).abs().cmple(tol).all());
        }
    }

    #[test]
    fn every_corrupted_payload_byte_and_every_truncation_is_an_error() {
        let (c, cams) = cloud(40, 3);
        let mut bytes = Vec::new();
        encode(&META, &c, &cams, &mut bytes).unwrap();
        let (mut d, mut k) = (PointCloud::default(), Vec::new());
        // The checksum covers the capture's wall-clock time and the payload.
        for at in CRC_FROM..bytes.len() {
            let mut bad = bytes.clone();
            bad[at] ^= 0x10;
            assert!(
                matches!(
                    decode(&bad, &mut d, &mut k),
                    Err(WireError::Checksum { sequence: 4711, .. })
                ),
                "byte {at}"
            );
        }
        for len in 0..bytes.len() {
            let e = decode(&bytes[..len], &mut d, &mut k).unwrap_err();
            assert!(
                matches!(e, WireError::Truncated { got, .. } if got == len),
                "{len}: {e}"
            );
        }
        let mut long = bytes.clone();
        long.push(0);
        assert_eq!(
            decode(&long, &mut d, &mut k),
            Err(WireError::Length {
                expected: bytes.len(),
                got: bytes.len() + 1,
                points: 40
            })
        );
        // Nothing already good is lost: the last good decode's cloud was kept on every error.
        decode(&bytes, &mut d, &mut k).unwrap();
        let before = d.clone();
        let _ = decode(&bytes[..100], &mut d, &mut k);
        assert_eq!(d, before);
    }

    #[test]
    fn foreign_frames_and_later_versions_are_refused_by_name() {
        let (c, cams) = cloud(3, 4);
        let mut bytes = Vec::new();
        encode(&META, &c, &cams, &mut bytes).unwrap();
        let (mut d, mut k) = (PointCloud::default(), Vec::new());
        let mut png = bytes.clone();
        png[..4].copy_from_slice(b"\x89PNG");
        let e = decode(&png, &mut d, &mut k).unwrap_err();
        assert!(matches!(e, WireError::Magic { .. }), "{e}");
        for other in [1u16, 3] {
            let mut v = bytes.clone();
            v[4..6].copy_from_slice(&other.to_le_bytes());
            let e = decode(&v, &mut d, &mut k).unwrap_err();
            assert_eq!(e, WireError::Version { found: other });
            assert_eq!(
                e.to_string(),
                format!("cloud frame version {other}: this build reads version 2")
            );
        }
        let mut nan = bytes.clone();
        nan[48..52].copy_from_slice(&f32::NAN.to_le_bytes());
        let e = decode(&nan, &mut d, &mut k).unwrap_err();
        assert!(
            matches!(
                e,
                WireError::Header {
                    field: "scale_m",
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn bad_clouds_are_refused_naming_the_point_or_array() {
        let (mut c, cams) = cloud(10, 5);
        let mut out = Vec::new();
        assert_eq!(
            encode(&META, &c, &cams[..9], &mut out),
            Err(WireError::Mismatch {
                field: "point_cameras",
                len: 9,
                points: 10
            })
        );
        c.positions[6].y = f32::NAN;
        assert_eq!(
            encode(&META, &c, &cams, &mut out),
            Err(WireError::NotFinite {
                index: 6,
                field: "position"
            })
        );
        c.positions[6].y = 0.0;
        c.normals[3].z = f32::INFINITY;
        assert_eq!(
            encode(&META, &c, &cams, &mut out),
            Err(WireError::NotFinite {
                index: 3,
                field: "normal"
            })
        );
    }

    #[test]
    fn an_empty_cloud_and_a_single_point_round_trip_exactly() {
        let mut out = Vec::new();
        let (mut d, mut k) = (PointCloud::default(), Vec::new());
        encode(&META, &PointCloud::default(), &[], &mut out).unwrap();
        assert_eq!(out.len(), HEADER_BYTES);
        let h = decode(&out, &mut d, &mut k).unwrap();
        assert_eq!((h.points, d.len()), (0, 0));
        let mut one = PointCloud::default();
        one.positions.push(Vec3::new(0.25, -1.5, 2.0));
        one.normals.push(Vec3::Z);
        one.colors.push([1, 2, 3]);
        encode(&META, &one, &[5], &mut out).unwrap();
        decode(&out, &mut d, &mut k).unwrap();
        // A one-point box has zero extent: the position is the origin itself.
        assert_eq!(d, one);
        assert_eq!(k, [5]);
    }

    #[test]
    fn a_viewer_table_round_trips_and_a_torn_one_is_refused() {
        let slots = [
            SlotState {
                active: true,
                generation: 3,
                position_m: [0.5, -1.25, 1.0],
            },
            SlotState {
                active: false,
                generation: 0,
                position_m: [0.0; 3],
            },
        ];
        let mut bytes = Vec::new();
        encode_viewers(77, &slots, &mut bytes).unwrap();
        assert_eq!(bytes.len(), VIEWERS_HEAD + 2 * SLOT_BYTES + 4);
        let mut back = Vec::new();
        assert_eq!(decode_viewers(&bytes, &mut back), Ok(77));
        assert_eq!(back, slots);
        for at in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[at] ^= 0x01;
            assert!(decode_viewers(&bad, &mut back).is_err(), "byte {at}");
            assert!(
                decode_viewers(&bytes[..at], &mut back).is_err(),
                "length {at}"
            );
        }
        assert_eq!(back, slots, "nothing already good is lost");
        let mut nan = slots;
        nan[1].position_m[2] = f64::NAN;
        assert_eq!(
            encode_viewers(1, &nan, &mut bytes),
            Err(WireError::NotFinite {
                index: 1,
                field: "position"
            })
        );
    }

    #[test]
    fn an_slm_frame_round_trips_and_a_torn_one_is_refused() {
        let frame = holorig_core::slm::SlmFrame {
            width: 5,
            height: 3,
            viewer: 2,
            sequence: 99,
            planes: vec![(0..15).collect(), (100..115).collect()],
        };
        let mut bytes = Vec::new();
        encode_slm_frame(&frame, &mut bytes).unwrap();
        assert_eq!(bytes.len(), SLM_HEAD + 30 + 4);
        let mut back = holorig_core::slm::SlmFrame::default();
        decode_slm_frame(&bytes, &mut back).unwrap();
        assert_eq!(back, frame);
        for at in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[at] ^= 0x04;
            assert!(decode_slm_frame(&bad, &mut back).is_err(), "byte {at}");
            assert!(
                decode_slm_frame(&bytes[..at], &mut back).is_err(),
                "length {at}"
            );
        }
        assert_eq!(back, frame, "nothing already good is lost");
    }

    #[test]
    fn normals_on_the_octahedrons_folds_survive() {
        for v in [
            Vec3::X,
            -Vec3::X,
            Vec3::Y,
            -Vec3::Y,
            Vec3::Z,
            -Vec3::Z,
            Vec3::new(1.0, -1.0, -1.0).normalize(),
            Vec3::new(-1.0, 0.0, -1e-7).normalize(),
        ] {
            let (a, b) = fold_normal(v);
            let u = unfold_normal(a, b);
            let angle = v.as_dvec3().cross(u.as_dvec3()).length();
            assert!(angle < 1e-4 && v.dot(u) > 0.0, "{v} -> {u}");
        }
    }
}
