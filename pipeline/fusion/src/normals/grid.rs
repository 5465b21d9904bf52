//! Fast normals on a camera's organised grid: per pixel, the sum of the cross products of the
//! four quadrants spanned by its kept neighbours at a pixel step (with all four present, this
//! equals the central-difference cross product; with some missing, it falls back to the
//! one-sided ones), then a depth-aware box filter of those unnormalised normals to beat the
//! sensor noise. Neighbours across a depth discontinuity are never used.

use crate::frame::{CameraFrame, Geometry, Status, kept_span};
use glam::{Vec3, Vec3A};

/// Parameters of [`grid_normals`].
#[derive(Clone, Debug, PartialEq)]
pub struct GridNormalConfig {
    /// Pixel step of the differences (1 = adjacent pixels).
    pub step: usize,
    /// A neighbour whose depth differs from the pixel's by more than this fraction of the
    /// pixel's depth lies across a discontinuity and is not used (dimensionless).
    pub max_jump: f32,
    /// Half-width of the box filter, pixels (0 = none).
    pub smooth_radius: usize,
}

impl Default for GridNormalConfig {
    fn default() -> Self {
        // Measured on the sim (see the tests): step 2 with a 7x7 filter keeps the mean error
        // under 5 deg at 1.5-2 m with the Kinect-like noise; 3% is about 5 cm at 1.7 m, the
        // sim's edge jump.
        Self {
            step: 2,
            max_jump: 0.03,
            smooth_radius: 3,
        }
    }
}

/// Scratch of [`grid_normals`], kept by the caller so that a frame allocates nothing.
#[derive(Clone, Debug, Default)]
pub struct GridNormalScratch {
    /// One row's unfiltered normals, then its row-filtered ones.
    raw: Vec<Vec3A>,
    row: Vec<Vec3A>,
    /// Running sums along one row segment, by column (one more than the row).
    prefix: Vec<Vec3A>,
    /// Per column: running sums down the current column segment, a ring of rows.
    ring: Vec<Vec3A>,
    /// Per column: first row of the current column segment, or `NONE`.
    start: Vec<u32>,
    /// Per column: next row of the current segment whose normal is still to be written.
    next: Vec<u32>,
    /// A ring of rows of the kept pixels' depths (metres), NaN where not kept: the
    /// neighbour tests read one f32 instead of a status and a point.
    kz: Vec<f32>,
    /// Each row's first and last kept pixel.
    spans: Vec<Option<(usize, usize)>>,
}

const NONE: u32 = u32::MAX;

/// Write `frame.normals` at every kept pixel: the camera-frame unit normal facing the camera
/// (the origin), or zero where the pixel has no kept neighbour on two axes. Never NaN. Pixels
/// not kept are left as they are (zero since [`CameraFrame::reset`]): rewriting the whole grid
/// would cost more than the normals.
///
/// One pass down the rows: each row's unfiltered normals, then the row filter, then running
/// sums down the columns, a column's window written once the rows below it are in. Every
/// filter sum runs within a segment (a run of kept pixels each within the depth jump of the
/// next), so it never spans a discontinuity, and costs O(1) per pixel whatever the radius.
pub fn grid_normals(
    frame: &mut CameraFrame,
    config: &GridNormalConfig,
    scratch: &mut GridNormalScratch,
) {
    let parts = frame.parts();
    grid_normals_of(&parts.geometry, parts.normals, config, scratch);
}

/// [`grid_normals`] of `frame`'s geometry into `normals` (resized to the grid).
pub fn grid_normals_of(
    frame: &Geometry,
    normals: &mut Vec<Vec3>,
    config: &GridNormalConfig,
    scratch: &mut GridNormalScratch,
) {
    let (w, h) = (frame.width, frame.height);
    let n = w * h;
    if frame.points.len() != n || frame.status.len() != n || n >= NONE as usize {
        return;
    }
    if normals.len() != n {
        normals.clear();
        normals.resize(n, Vec3::ZERO);
    }
    let rad = config.smooth_radius;
    let ring_rows = 2 * rad + 2;
    let sc = scratch;
    sc.raw.resize(w, Vec3A::ZERO);
    sc.row.resize(w, Vec3A::ZERO);
    sc.prefix.resize(w + 1, Vec3A::ZERO);
    sc.ring.resize(ring_rows * w, Vec3A::ZERO);
    sc.start.clear();
    sc.start.resize(w, NONE);
    sc.next.clear();
    sc.next.resize(w, 0);
    let s = config.step.max(1);
    let jump = config.max_jump;
    let (pts, st) = (frame.points, frame.status);
    sc.spans.clear();
    sc.spans
        .extend((0..h).map(|v| kept_span(&st[v * w..(v + 1) * w])));
    // Rows v - s ..= v + s of the depths of kept pixels (NaN elsewhere; NaN fails every
    // test, as a pixel not kept must): row r in slot r % kz_rows.
    let kz_rows = 2 * s + 1;
    sc.kz.resize(kz_rows * w, f32::NAN);
    let fill = |kz: &mut [f32], spans: &[Option<(usize, usize)>], r: usize| {
        let dst = &mut kz[(r % kz_rows) * w..][..w];
        dst.fill(f32::NAN);
        if let Some((a, b)) = spans[r] {
            for ((d, p), t) in dst[a..=b]
                .iter_mut()
                .zip(&pts[r * w + a..=r * w + b])
                .zip(&st[r * w + a..=r * w + b])
            {
                if *t == Status::Kept {
                    *d = p.z;
                }
            }
        }
    };
    for r in 0..s.min(h) {
        fill(&mut sc.kz, &sc.spans, r);
    }
    let near = |zn: f32, z: f32| (zn - z).abs() <= jump * z;
    let normals = &mut normals[..];
    // Write pixel (u, j)'s normal from the column sums of its segment (from row `top`) up to
    // row `hi`, whose ring slot is `hi_slot` (slots without a division: this runs per pixel).
    let emit = |normals: &mut [Vec3],
                ring: &[Vec3A],
                u: usize,
                j: usize,
                top: usize,
                hi: (usize, usize)| {
        let (hi, hi_slot) = hi;
        let lo = j.saturating_sub(rad).max(top);
        let mut sum = ring[hi_slot * w + u];
        if lo > top {
            let back = hi - (lo - 1);
            let slot = if hi_slot >= back {
                hi_slot - back
            } else {
                hi_slot + ring_rows - back
            };
            sum -= ring[slot * w + u];
        }
        let i = j * w + u;
        let m = Vec3::from(sum.normalize_or_zero());
        normals[i] = if m.dot(pts[i]) > 0.0 { -m } else { m };
    };

    let mut prev_span: Option<(usize, usize)> = None;
    for v in 0..h {
        let row = v * w;
        if v + s < h {
            fill(&mut sc.kz, &sc.spans, v + s);
        }
        let span = sc.spans[v];
        let kz_row = |r: usize| &sc.kz[(r % kz_rows) * w..][..w];
        // Rows out of the grid are never read (the tests check v against s and h first).
        let (up, mid, dn) = (kz_row(v + kz_rows - s), kz_row(v), kz_row(v + s));
        if let Some((a, b)) = span {
            for u in a..=b {
                let i = row + u;
                let z = mid[u];
                if z.is_nan() {
                    continue;
                }
                let p = pts[i];
                let (ol, or) = (
                    u >= s && near(mid[u - s], z),
                    u + s < w && near(mid[u + s], z),
                );
                let (ot, ob) = (v >= s && near(up[u], z), v + s < h && near(dn[u], z));
                // The filter's sums in SIMD vectors (a third of the instructions of Vec3's).
                let p = Vec3A::from(p);
                let at = |ok: bool, j: usize| {
                    if ok {
                        Vec3A::from(pts[j]) - p
                    } else {
                        Vec3A::ZERO
                    }
                };
                let (l, r) = (at(ol, i.wrapping_sub(s)), at(or, i + s));
                let (t, b) = (at(ot, i.wrapping_sub(s * w)), at(ob, i + s * w));
                // x right, y down, z forward: right x down points away from the camera.
                sc.raw[u] = if ol && or && ot && ob {
                    // The four quadrants' cross products sum to this one: r x b + b x l +
                    // l x t + t x r = (r - l) x (b - t). Nearly every pixel takes this path.
                    (b - t).cross(r - l)
                } else {
                    // A missing neighbour is zero, so its quadrants add nothing.
                    -(r.cross(b) + b.cross(l) + l.cross(t) + t.cross(r))
                };
            }
            row_filter(&st[row..row + w], &pts[row..row + w], (a, b), rad, jump, sc);
        }
        // Columns with work in this row: kept here, or with a segment open from the last row.
        let cols = match (span, prev_span) {
            (Some((a, b)), Some((c, d))) => Some((a.min(c), b.max(d))),
            (x, y) => x.or(y),
        };
        prev_span = span;
        let Some((a, b)) = cols else { continue };
        let cur = v % ring_rows;
        let prev = if cur == 0 { ring_rows - 1 } else { cur - 1 };
        let (slot, prev_slot) = (cur * w, prev * w);
        // This row's and the last row's depths (the last row is read only where a segment is
        // open, so never in row 0).
        let mid = &sc.kz[(v % kz_rows) * w..][..w];
        let above = &sc.kz[((v + kz_rows - 1) % kz_rows) * w..][..w];
        for u in a..=b {
            let kept = !mid[u].is_nan();
            let open = sc.start[u] != NONE;
            let joined = open && kept && near(mid[u], above[u]);
            if open && !joined {
                let top = sc.start[u] as usize;
                for j in sc.next[u] as usize..v {
                    emit(normals, &sc.ring, u, j, top, (v - 1, prev));
                }
                sc.start[u] = NONE;
            }
            if !kept {
                continue;
            }
            sc.ring[slot + u] = if joined {
                sc.ring[prev_slot + u] + sc.row[u]
            } else {
                sc.start[u] = v as u32;
                sc.next[u] = v as u32;
                sc.row[u]
            };
            let j = sc.next[u] as usize;
            if j + rad == v {
                emit(normals, &sc.ring, u, j, sc.start[u] as usize, (v, cur));
                sc.next[u] += 1;
            }
        }
    }
    let last = (h.max(1) - 1, (h.max(1) - 1) % ring_rows);
    for u in 0..w {
        if sc.start[u] != NONE {
            let top = sc.start[u] as usize;
            for j in sc.next[u] as usize..h {
                emit(normals, &sc.ring, u, j, top, last);
            }
        }
    }
}

/// Filter one row's unfiltered normals (`scratch.raw`, kept pixels `a..=b`) into
/// `scratch.row`: the sum over the pixels within `rad` in the same row segment.
fn row_filter(
    st: &[Status],
    pts: &[Vec3],
    (a, b): (usize, usize),
    rad: usize,
    jump: f32,
    sc: &mut GridNormalScratch,
) {
    let mut k = a;
    while k <= b {
        if st[k] != Status::Kept {
            k += 1;
            continue;
        }
        // One segment k..e, with prefix[j + 1] = sum of raw[..=j] (prefix[k] = 0): indexed
        // by column, sized once per frame, so the per-pixel loop has no push.
        let prefix = &mut sc.prefix[..];
        prefix[k] = Vec3A::ZERO;
        let mut e = k;
        let mut acc = Vec3A::ZERO;
        loop {
            acc += sc.raw[e];
            prefix[e + 1] = acc;
            let z = pts[e].z;
            e += 1;
            if !(e <= b && st[e] == Status::Kept && (pts[e].z - z).abs() <= jump * z) {
                break;
            }
        }
        for j in k..e {
            let (lo, hi) = (j.saturating_sub(rad).max(k), (j + rad + 1).min(e));
            sc.row[j] = prefix[hi] - prefix[lo];
        }
        k = e;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::normals::test_frames::{angle_error, sim_frame};
    use holorig_sim::DepthNoise;

    #[test]
    fn grid_normals_match_the_sim_truth() {
        let cfg = GridNormalConfig::default();
        let mut scratch = GridNormalScratch::default();
        for (noise, max_mean_deg) in [(DepthNoise::none(), 3.0), (DepthNoise::kinect(), 5.0)] {
            let mut f = sim_frame(1, noise);
            grid_normals(&mut f.frame, &cfg, &mut scratch);
            let (mean, coverage) = angle_error(&f, &f.frame.normals);
            eprintln!("grid normals: mean {mean:.2} deg, coverage {coverage:.4}");
            assert!(mean < max_mean_deg, "mean error {mean} deg");
            assert!(coverage > 0.99, "coverage {coverage}");
            for (n, s) in f.frame.normals.iter().zip(&f.frame.status) {
                assert!(n.is_finite());
                assert!(*s == Status::Kept || *n == Vec3::ZERO);
            }
        }
    }
}
