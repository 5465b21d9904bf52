//! Flying pixels: time-of-flight pixels at a depth discontinuity mix the returns of both
//! surfaces and float in the air between them. On the organised grid a pixel is flying when
//! it lies between two opposite neighbours that differ from it (and each other) by more than
//! the jump threshold, or when none of its four direct neighbours is within the threshold.

use crate::frame::{CameraFrame, FrameIssue, Status, kept_span};
use crate::unproject::SATURATED_MM;

/// The depth image the filter reads its depths from, with the range the unprojection kept.
/// The depths come from the image rather than the frame's points: a pixel removed as
/// background by the unprojection's own pass has a measured depth but no point computed (its
/// slot holds an earlier frame's), and a stale depth beside a kept pixel would make that pixel
/// look like it floats between two surfaces.
#[derive(Clone, Copy, Debug)]
pub struct MeasuredDepth<'a> {
    /// Depth per pixel, millimetres, row-major (the capture's depth image).
    pub mm: &'a [u16],
    /// The depths kept by the range crop, whole millimetres, [lo, hi] (lo at least 1).
    pub range_mm: (u16, u16),
}

impl MeasuredDepth<'_> {
    /// The measured depths as one test: `d - lo <= span` in wrapping arithmetic holds
    /// exactly for lo <= d <= lo + span. `None` when no depth can be in range.
    fn window(&self) -> Option<(u16, u16)> {
        let lo = self.range_mm.0.max(1);
        let hi = self.range_mm.1.min(SATURATED_MM - 1);
        (lo <= hi).then_some((lo, hi - lo))
    }
}

/// Flying-pixel parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct FlyingConfig {
    /// Run the filter. Default true.
    pub enabled: bool,
    /// Depth jump threshold as a fraction of the pixel's depth (dimensionless). Default 0.015
    /// (24 mm at 1.6 m: ten sigma of the noise, and a surface must be steeper than about 80
    /// degrees to the ray for neighbours on it to differ this much).
    pub jump_fraction: f32,
    /// Smallest jump threshold, metres. Default 0.01.
    pub jump_min_m: f32,
    /// Note [`FrameIssue::MostlyFlying`] when at least this fraction of the pixels kept before
    /// the filter are flying. Default 0.9.
    pub mostly_fraction: f32,
    /// ... and at least this many pixels were kept before the filter. Default 100.
    pub mostly_min_pixels: usize,
}

impl Default for FlyingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            jump_fraction: 0.015,
            jump_min_m: 0.01,
            mostly_fraction: 0.9,
            mostly_min_pixels: 100,
        }
    }
}

/// Mark [`Status::Flying`] the kept pixels of `frame` that are flying (see the module docs),
/// judged on the depths of `depth` (the frame's own depth image). Every pixel with a depth in
/// range counts as a neighbour, also one removed by an earlier step (its depth was measured),
/// so the result does not depend on the scan order. A depth image of another size than the
/// frame marks nothing. `scratch` holds three rows of depths (reused: no allocation once
/// grown). Returns the pixels marked.
pub fn apply(
    frame: &mut CameraFrame,
    depth: MeasuredDepth,
    cfg: &FlyingConfig,
    scratch: &mut Vec<f32>,
) -> usize {
    let (w, h) = (frame.width, frame.height);
    if w < 3 || h < 3 || frame.len() != w * h || depth.mm.len() != w * h {
        return 0;
    }
    let Some((lo, span)) = depth.window() else {
        return 0;
    };
    let mut candidates = 0;
    let mut flying = 0;
    // Depth in metres (as the unprojection computes it), NaN where nothing in range was
    // measured (no depth, saturated, out of range): NaN fails every comparison below, so a
    // missing neighbour is neither near nor part of a bracketing pair. Branch-free.
    let z = |d: u16| {
        let z = d as f32 * 1e-3;
        if d.wrapping_sub(lo) <= span {
            z
        } else {
            f32::NAN
        }
    };
    scratch.resize(3 * w, f32::NAN);
    let (above, rest) = scratch.split_at_mut(w);
    let (at, below) = rest.split_at_mut(w);
    let (jump, jump_min) = (cfg.jump_fraction, cfg.jump_min_m);
    // Row by row over the kept span of each (border pixels have no complete neighbourhood:
    // left to the outlier step), with the three rows' depths converted once per pixel rather
    // than nine times, and a test without branches that the compiler can vectorise.
    for v in 1..h - 1 {
        let row = v * w;
        let Some((a, b)) = kept_span(&frame.status[row..row + w]) else {
            continue;
        };
        let (a, b) = (a.max(1), b.min(w - 2));
        if a > b {
            continue;
        }
        for (dst, r) in [
            (&mut *above, row - w),
            (&mut *at, row),
            (&mut *below, row + w),
        ] {
            for (o, &d) in dst[a - 1..=b + 1]
                .iter_mut()
                .zip(&depth.mm[r + a - 1..=r + b + 1])
            {
                *o = z(d);
            }
        }
        let st = &mut frame.status[row + a..=row + b];
        let mut n_kept = 0;
        let mut n_fly = 0;
        for (k, s) in st.iter_mut().enumerate() {
            let u = a + k;
            let zi = at[u];
            let t = (jump * zi).max(jump_min);
            let (l, r, up, dn) = (at[u - 1], at[u + 1], above[u], below[u]);
            let (ul, dr, ur, dl) = (above[u - 1], below[u + 1], above[u + 1], below[u - 1]);
            let near = |zn: f32| (zn - zi).abs() <= t;
            // Non-short-circuit operators throughout: every test is a few vector lanes.
            let any_near = near(l) | near(r) | near(up) | near(dn);
            let any_valid = !(l.is_nan() & r.is_nan() & up.is_nan() & dn.is_nan());
            let between =
                |a: f32, b: f32| ((a + t < zi) & (zi < b - t)) | ((b + t < zi) & (zi < a - t));
            let is_flying = (any_valid & !any_near)
                | between(l, r)
                | between(up, dn)
                | between(ul, dr)
                | between(ur, dl);
            let kept = *s == Status::Kept;
            let fly = kept & is_flying;
            n_kept += kept as usize;
            n_fly += fly as usize;
            *s = if fly { Status::Flying } else { *s };
        }
        candidates += n_kept;
        flying += n_fly;
    }
    if candidates >= cfg.mostly_min_pixels
        && flying as f32 >= cfg.mostly_fraction * candidates as f32
    {
        frame.note(FrameIssue::MostlyFlying);
    }
    flying
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    const RANGE_MM: (u16, u16) = (100, 2000);

    /// A frame of points straight ahead at `depths` (metres; 0 = no depth) and its depth image.
    fn frame(depths: &[&[f32]]) -> (CameraFrame, Vec<u16>) {
        let (h, w) = (depths.len(), depths[0].len());
        let mut f = CameraFrame::default();
        f.reset(0, w, h);
        let mut mm = vec![0u16; w * h];
        for (v, row) in depths.iter().enumerate() {
            for (u, &d) in row.iter().enumerate() {
                if d > 0.0 {
                    f.points[v * w + u] = Vec3::new(0.0, 0.0, d);
                    f.status[v * w + u] = Status::Kept;
                    mm[v * w + u] = (d * 1e3).round() as u16;
                }
            }
        }
        (f, mm)
    }

    fn run(f: &mut CameraFrame, mm: &[u16]) -> usize {
        let depth = MeasuredDepth {
            mm,
            range_mm: RANGE_MM,
        };
        apply(f, depth, &FlyingConfig::default(), &mut Vec::new())
    }

    #[test]
    fn a_pixel_between_two_surfaces_flies_and_the_surfaces_stay() {
        let (mut f, mm) = frame(&[
            &[1.0, 1.0, 1.5, 2.0, 2.0],
            &[1.0, 1.0, 1.5, 2.0, 2.0],
            &[1.0, 1.0, 1.0, 2.0, 2.0],
            &[1.0, 1.0, 1.0, 2.0, 2.0],
        ]);
        assert_eq!(run(&mut f, &mm), 1);
        assert_eq!(f.status[5 + 2], Status::Flying);
        assert!(f.issues.is_empty());
    }

    #[test]
    fn a_checkerboard_is_all_flying() {
        let rows: Vec<Vec<f32>> = (0..20)
            .map(|v| {
                (0..20)
                    .map(|u| if (u + v) % 2 == 0 { 1.0 } else { 1.6 })
                    .collect()
            })
            .collect();
        let rows: Vec<&[f32]> = rows.iter().map(|r| r.as_slice()).collect();
        let (mut f, mm) = frame(&rows);
        assert_eq!(run(&mut f, &mm), 18 * 18);
        assert_eq!(f.issues, vec![FrameIssue::MostlyFlying]);
    }

    #[test]
    fn a_background_neighbour_counts_at_its_measured_depth_not_its_stale_point() {
        // A surface at 1.0 m with a deeper one (1.5 m) on its right, and on its left a pixel
        // the unprojection removed as background (wall at 1.95 m): its point slot still holds
        // an earlier frame's 0.5 m. Judged on that stale point, the middle pixel would sit
        // between 0.5 and 1.5 m and fly; on the measured 1.95 m it does not.
        let (mut f, mut mm) = frame(&[
            &[1.0, 1.0, 1.0, 1.0, 1.0],
            &[1.0, 1.0, 1.0, 1.5, 1.5],
            &[1.0, 1.0, 1.0, 1.0, 1.0],
        ]);
        let x = 5 + 1;
        f.status[x] = Status::Background;
        f.points[x] = Vec3::new(0.0, 0.0, 0.5);
        mm[x] = 1950;
        assert_eq!(run(&mut f, &mm), 0, "{:?}", f.status);
        assert_eq!(f.status[x + 1], Status::Kept);
        // Out-of-range, saturated and empty neighbours are not measured: with all four direct
        // neighbours of the middle pixel so, it has none near but none valid either.
        let (mut f, mut mm) = frame(&[
            &[1.0, 1.0, 1.0, 1.0, 1.0],
            &[1.0, 1.0, 1.0, 1.0, 1.0],
            &[1.0, 1.0, 1.0, 1.0, 1.0],
        ]);
        for (j, d) in [(2, 2500), (6, SATURATED_MM), (8, 0), (12, 50)] {
            mm[j] = d;
            f.status[j] = Status::OutOfRange;
        }
        run(&mut f, &mm);
        assert_eq!(f.status[7], Status::Kept);
        // A depth image of another size marks nothing.
        assert_eq!(run(&mut f, &mm[1..]), 0);
    }

    #[test]
    fn the_row_scan_agrees_with_the_plain_rule_per_pixel() {
        let cfg = FlyingConfig::default();
        let mut rnd = crate::frame::xorshift(0x2545_f491);
        for (w, h) in [(3, 3), (5, 4), (19, 11), (64, 40)] {
            // Two surfaces and their edge, noise, holes, saturated and out-of-range depths.
            let mm: Vec<u16> = (0..w * h)
                .map(|i| match rnd() % 100 {
                    0..=4 => 0,
                    5..=6 => SATURATED_MM,
                    7..=8 => 2500,
                    9..=14 => 1000 + (rnd() % 700) as u16,
                    _ if i % w < w / 2 => 1000 + (rnd() % 8) as u16,
                    _ => 1400 + (rnd() % 8) as u16,
                })
                .collect();
            let mut f = CameraFrame::default();
            f.reset(0, w, h);
            for (i, d) in mm.iter().enumerate() {
                f.status[i] = match *d {
                    0 => Status::NoDepth,
                    SATURATED_MM => Status::Saturated,
                    2500 => Status::OutOfRange,
                    _ if rnd().is_multiple_of(10) => Status::Background,
                    _ => Status::Kept,
                };
            }
            let z = |j: usize| {
                let d = mm[j];
                if (RANGE_MM.0..=RANGE_MM.1).contains(&d) && d != SATURATED_MM {
                    d as f32 * 1e-3
                } else {
                    f32::NAN
                }
            };
            let want: Vec<Status> = (0..w * h)
                .map(|i| {
                    let (u, v) = (i % w, i / w);
                    let s = f.status[i];
                    if s != Status::Kept || u == 0 || v == 0 || u + 1 == w || v + 1 == h {
                        return s;
                    }
                    let zi = z(i);
                    let t = (cfg.jump_fraction * zi).max(cfg.jump_min_m);
                    let direct = [z(i - 1), z(i + 1), z(i - w), z(i + w)];
                    let pairs = [
                        (z(i - 1), z(i + 1)),
                        (z(i - w), z(i + w)),
                        (z(i - w - 1), z(i + w + 1)),
                        (z(i - w + 1), z(i + w - 1)),
                    ];
                    let any_near = direct.iter().any(|zn| (zn - zi).abs() <= t);
                    let any_valid = direct.iter().any(|zn| !zn.is_nan());
                    let between = pairs
                        .iter()
                        .any(|&(a, b)| (a + t < zi && zi < b - t) || (b + t < zi && zi < a - t));
                    if (any_valid && !any_near) || between {
                        Status::Flying
                    } else {
                        s
                    }
                })
                .collect();
            let marked = run(&mut f, &mm);
            assert_eq!(f.status, want, "{w}x{h}");
            assert_eq!(
                marked,
                want.iter().filter(|s| **s == Status::Flying).count()
            );
            assert!(marked > 0 || w * h < 30, "{w}x{h}: nothing flew");
        }
    }
}
