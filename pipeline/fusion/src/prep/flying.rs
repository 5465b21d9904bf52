//! Flying pixels: time-of-flight pixels at a depth discontinuity mix the returns of both
//! surfaces and float in the air between them. On the organised grid a pixel is flying when
//! it lies between two opposite neighbours that differ from it (and each other) by more than
//! the jump threshold, or when none of its four direct neighbours is within the threshold.

use super::{Pixels, has_point};
use crate::frame::{CameraFrame, FrameIssue, Status};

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

/// Mark [`Status::Flying`] the kept pixels among `pixels` of `frame` that are flying (see the module docs).
/// Neighbours removed by an earlier step still count (their depth was measured), so the result
/// does not depend on the scan order. Returns the pixels marked.
pub fn apply(frame: &mut CameraFrame, cfg: &FlyingConfig, pixels: Pixels) -> usize {
    let (w, h) = (frame.width, frame.height);
    if w < 3 || h < 3 || frame.len() != w * h {
        return 0;
    }
    let mut candidates = 0;
    let mut flying = 0;
    // Depth of a measured pixel, NaN where none: NaN fails every comparison below, so a missing
    // neighbour is neither near nor part of a bracketing pair.
    let z = |frame: &CameraFrame, j: usize| {
        if has_point(frame.status[j]) {
            frame.points[j].z
        } else {
            f32::NAN
        }
    };
    pixels.each_uv(w * h, w, |i, u, v| {
        // Border pixels have no complete neighbourhood: left to the outlier step.
        if frame.status[i] == Status::Kept && u > 0 && v > 0 && u + 1 < w && v + 1 < h {
            candidates += 1;
            let zi = frame.points[i].z;
            let t = (cfg.jump_fraction * zi).max(cfg.jump_min_m);
            let (l, r, up, dn) = (
                z(frame, i - 1),
                z(frame, i + 1),
                z(frame, i - w),
                z(frame, i + w),
            );
            let (ul, dr, ur, dl) = (
                z(frame, i - w - 1),
                z(frame, i + w + 1),
                z(frame, i - w + 1),
                z(frame, i + w - 1),
            );
            let near = |zn: f32| (zn - zi).abs() <= t;
            let any_near = near(l) || near(r) || near(up) || near(dn);
            let any_valid = !(l.is_nan() && r.is_nan() && up.is_nan() && dn.is_nan());
            let between = |a: f32, b: f32| (a + t < zi && zi < b - t) || (b + t < zi && zi < a - t);
            let is_flying = (any_valid && !any_near)
                || between(l, r)
                || between(up, dn)
                || between(ul, dr)
                || between(ur, dl);
            if is_flying {
                frame.status[i] = Status::Flying;
                flying += 1;
            }
        }
    });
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

    fn frame(depths: &[&[f32]]) -> CameraFrame {
        let (h, w) = (depths.len(), depths[0].len());
        let mut f = CameraFrame::default();
        f.reset(0, w, h);
        for (v, row) in depths.iter().enumerate() {
            for (u, &d) in row.iter().enumerate() {
                if d > 0.0 {
                    f.points[v * w + u] = Vec3::new(0.0, 0.0, d);
                    f.status[v * w + u] = Status::Kept;
                }
            }
        }
        f
    }

    #[test]
    fn a_pixel_between_two_surfaces_flies_and_the_surfaces_stay() {
        let mut f = frame(&[
            &[1.0, 1.0, 1.5, 2.0, 2.0],
            &[1.0, 1.0, 1.5, 2.0, 2.0],
            &[1.0, 1.0, 1.0, 2.0, 2.0],
            &[1.0, 1.0, 1.0, 2.0, 2.0],
        ]);
        assert_eq!(apply(&mut f, &FlyingConfig::default(), Pixels::All), 1);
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
        let mut f = frame(&rows);
        assert_eq!(
            apply(&mut f, &FlyingConfig::default(), Pixels::All),
            18 * 18
        );
        assert_eq!(f.issues, vec![FrameIssue::MostlyFlying]);
    }
}
