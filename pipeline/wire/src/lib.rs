//! holorig-wire: the fused cloud as it crosses from the fusion host to the CGH hosts.
//!
//! One frame is a 64-byte header and the points in four arrays, all little-endian (the layout,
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

use glam::Vec3;
use holorig_core::cloud::PointCloud;

/// The first four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"HRCF";
/// The format version this crate writes and reads.
pub const VERSION: u16 = 1;
/// Bytes of the version-1 header.
pub const HEADER_BYTES: usize = 64;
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
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for (index, p) in cloud.positions.iter().enumerate() {
        if !p.is_finite() {
            return Err(WireError::NotFinite {
                index,
                field: "position",
            });
        }
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    if let Some(index) = cloud.normals.iter().position(|v| !v.is_finite()) {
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
    let (head, payload) = out.split_at_mut(HEADER_BYTES);
    let (pos, rest) = payload.split_at_mut(6 * n);
    let (nrm, rest) = rest.split_at_mut(4 * n);
    let (col, cam) = rest.split_at_mut(3 * n);
    for (p, q) in cloud.positions.iter().zip(pos.chunks_exact_mut(6)) {
        let s = ((*p - lo) * inv)
            .round()
            .clamp(Vec3::ZERO, Vec3::splat(STEPS));
        for (k, v) in s.to_array().into_iter().enumerate() {
            q[2 * k..2 * k + 2].copy_from_slice(&(v as u16).to_le_bytes());
        }
    }
    let mut any_normal = false;
    for (v, q) in cloud.normals.iter().zip(nrm.chunks_exact_mut(4)) {
        let (a, b) = fold_normal(*v);
        any_normal |= a != NO_NORMAL;
        q[..2].copy_from_slice(&a.to_le_bytes());
        q[2..].copy_from_slice(&b.to_le_bytes());
    }
    for (c, q) in cloud.colors.iter().zip(col.chunks_exact_mut(3)) {
        q.copy_from_slice(c);
    }
    cam.copy_from_slice(point_cameras);
    let crc = crc32fast::hash(payload);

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
    let found = crc32fast::hash(payload);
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
    cloud.positions.extend(pos.chunks_exact(6).map(|q| {
        let s = |k: usize| f32::from(u16::from_le_bytes([q[2 * k], q[2 * k + 1]]));
        h.origin_m + Vec3::new(s(0), s(1), s(2)) * h.scale_m
    }));
    cloud.normals.extend(nrm.chunks_exact(4).map(|q| {
        unfold_normal(
            i16::from_le_bytes([q[0], q[1]]),
            i16::from_le_bytes([q[2], q[3]]),
        )
    }));
    cloud
        .colors
        .extend(col.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
    point_cameras.clear();
    point_cameras.extend_from_slice(cam);
    Ok(h)
}

/// A unit normal folded onto the octahedron and quantised; `(NO_NORMAL, NO_NORMAL)` for a zero
/// (unknown) normal.
fn fold_normal(v: Vec3) -> (i16, i16) {
    let l1 = v.x.abs() + v.y.abs() + v.z.abs();
    if l1 < 1e-12 {
        return (NO_NORMAL, NO_NORMAL);
    }
    let (mut x, mut y) = (v.x / l1, v.y / l1);
    if v.z < 0.0 {
        (x, y) = ((1.0 - y.abs()) * sign(x), (1.0 - x.abs()) * sign(y));
    }
    let q = |t: f32| {
        (t * NORMAL_SCALE)
            .round()
            .clamp(-NORMAL_SCALE, NORMAL_SCALE) as i16
    };
    (q(x), q(y))
}

/// The unit normal of a folded pair ([`fold_normal`]); zero for the unknown code.
fn unfold_normal(a: i16, b: i16) -> Vec3 {
    if a == NO_NORMAL && b == NO_NORMAL {
        return Vec3::ZERO;
    }
    let (x, y) = (f32::from(a) / NORMAL_SCALE, f32::from(b) / NORMAL_SCALE);
    let z = 1.0 - x.abs() - y.abs();
    let (x, y) = if z < 0.0 {
        ((1.0 - y.abs()) * sign(x), (1.0 - x.abs()) * sign(y))
    } else {
        (x, y)
    };
    Vec3::new(x, y, z).normalize_or_zero()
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
        for at in HEADER_BYTES..bytes.len() {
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
        let mut v2 = bytes.clone();
        v2[4..6].copy_from_slice(&2u16.to_le_bytes());
        let e = decode(&v2, &mut d, &mut k).unwrap_err();
        assert_eq!(e, WireError::Version { found: 2 });
        assert_eq!(
            e.to_string(),
            "cloud frame version 2: this build reads version 1"
        );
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
