//! Depth image to organised camera-frame points through a per-pixel ray table, with the range
//! crop (the paper keeps 0.1-2.0 m).

use crate::frame::{CameraFrame, FrameIssue, Status};
use glam::Vec3;
use holorig_core::camera::{DepthCorrection, DeviceCalibration, Intrinsics};
use holorig_core::capture::DepthImage;
use holorig_core::transform::RigidTransform;

/// The value an Azure Kinect depth pixel takes when it is saturated: not a measurement.
pub const SATURATED_MM: u16 = u16::MAX;

/// What one camera's processing needs, prepared once per camera.
#[derive(Clone, Debug)]
pub struct CameraModel {
    /// Normalised rays (x/z, y/z) per depth pixel, row-major; NaN where the model has none.
    pub rays: Vec<[f32; 2]>,
    /// Depth image width, pixels.
    pub width: usize,
    /// Depth image height, pixels.
    pub height: usize,
    /// Depth camera to world, f64.
    pub depth_to_world: RigidTransform,
    /// Depth camera to world as f32 columns and translation (metres), for bulk points.
    pub depth_to_world_f32: ([Vec3; 3], Vec3),
    /// Depth camera to colour camera.
    pub depth_to_color: RigidTransform,
    /// Depth camera to colour camera as f32 columns and translation (metres).
    pub depth_to_color_f32: ([Vec3; 3], Vec3),
    /// Colour camera intrinsics (mode-specific).
    pub color: Intrinsics,
    /// Depth camera intrinsics (mode-specific).
    pub depth: Intrinsics,
    /// The depth camera's systematic error, taken out as each depth is unprojected.
    pub depth_correction: DepthCorrection,
    /// `depth_correction` as a raw millimetre value to metres: `(gain, bias_m)`.
    depth_mm_to_m: (f32, f32),
}

impl CameraModel {
    /// Prepare camera `calibration` mounted at `depth_to_world`.
    pub fn new(calibration: &DeviceCalibration, depth_to_world: &RigidTransform) -> Self {
        let rays = calibration
            .depth_ray_table()
            .into_iter()
            .map(|r| r.unwrap_or([f32::NAN; 2]))
            .collect();
        let k = calibration.depth.intrinsics;
        Self {
            rays,
            width: k.width as usize,
            height: k.height as usize,
            depth_to_world: *depth_to_world,
            depth_to_world_f32: depth_to_world.to_f32(),
            depth_to_color: calibration.depth_to_color,
            depth_to_color_f32: calibration.depth_to_color.to_f32(),
            color: calibration.color.intrinsics,
            depth: k,
            depth_correction: DepthCorrection::default(),
            depth_mm_to_m: DepthCorrection::default().linear_mm(),
        }
    }

    /// The same camera whose depth reads as `correction` says (from the rig's extrinsics).
    pub fn with_depth_correction(mut self, correction: DepthCorrection) -> Self {
        self.depth_correction = correction;
        self.depth_mm_to_m = correction.linear_mm();
        self
    }

    /// A raw depth value (millimetres) as the true depth along the optical axis, metres.
    #[inline]
    pub fn depth_m(&self, raw_mm: u16) -> f32 {
        raw_mm as f32 * self.depth_mm_to_m.0 + self.depth_mm_to_m.1
    }

    /// A depth as the camera measured it (metres, along the optical axis) as the true depth.
    #[inline]
    pub fn corrected_m(&self, measured_m: f32) -> f32 {
        measured_m * 1e3 * self.depth_mm_to_m.0 + self.depth_mm_to_m.1
    }

    /// Rotate a camera-frame vector into the world frame (f32).
    #[inline]
    pub fn rotate_to_world(&self, v: Vec3) -> Vec3 {
        let m = &self.depth_to_world_f32.0;
        m[0] * v.x + m[1] * v.y + m[2] * v.z
    }

    /// Map a camera-frame point into the world frame (f32, metres).
    #[inline]
    pub fn to_world(&self, p: Vec3) -> Vec3 {
        self.rotate_to_world(p) + self.depth_to_world_f32.1
    }

    /// The depth camera's centre in the world frame, metres.
    pub fn centre_world(&self) -> Vec3 {
        self.depth_to_world_f32.1
    }
}

/// `range_m` (metres) as the whole millimetres kept, [lo, hi]: lo at least 1, so that an
/// empty pixel (0) is never in range.
pub(crate) fn range_mm(range_m: (f32, f32)) -> (u16, u16) {
    let lo = (range_m.0 * 1e3).ceil().clamp(1.0, 65535.0) as u16;
    let hi = (range_m.1 * 1e3).floor().clamp(0.0, 65535.0) as u16;
    (lo, hi)
}

/// Unproject `depth` into `out` (resized to the model's grid), keeping depths within
/// `range_m` (metres along the optical axis). A depth image of the wrong size leaves every
/// pixel [`Status::NoDepth`] and notes [`FrameIssue::DepthSizeMismatch`].
pub fn unproject(
    model: &CameraModel,
    camera: usize,
    depth: &DepthImage,
    range_m: (f32, f32),
    out: &mut CameraFrame,
) {
    let mut kept = Vec::new();
    unproject_with_background(model, camera, depth, range_m, None, out, &mut kept);
}

/// [`unproject`], also marking [`Status::Background`] every pixel whose depth is at or beyond
/// `background_mm[i]` (`u16::MAX` where no background is known: only saturated pixels reach
/// it, and they are marked first). A table of the wrong size is ignored. Done here, in the
/// one pass over the image, because most of a frame is background: its points are never
/// computed or stored. A pixel gets the first reason that applies, in this order: no depth,
/// saturated, out of range, background, no ray. `kept` is set to the row-major indices of the
/// pixels left kept, in order (the later steps go through them rather than the whole grid).
pub fn unproject_with_background(
    model: &CameraModel,
    camera: usize,
    depth: &DepthImage,
    range_m: (f32, f32),
    background_mm: Option<&[u16]>,
    out: &mut CameraFrame,
    kept: &mut Vec<u32>,
) {
    kept.clear();
    if depth.width as usize != model.width
        || depth.height as usize != model.height
        || depth.data_mm.len() != model.rays.len()
        || model.rays.len() != model.width * model.height
    {
        out.reset(camera, model.width, model.height);
        out.note(FrameIssue::DepthSizeMismatch);
        return;
    }
    // The classification below writes every pixel's status.
    out.reset_for_overwrite(camera, model.width, model.height);
    let background = background_mm.filter(|b| b.len() == model.rays.len());
    // Depth limits in whole millimetres: the tests per pixel stay in integers.
    let (lo, hi) = range_mm(range_m);
    // Two passes. The first classifies every pixel from its depth alone, branch-free, so that
    // it vectorises (the whole image, eight cameras, every frame); the second computes the
    // points of the pixels left, reading the ray table (8 bytes a pixel) only for them.
    let classify = |d: u16, limit: u16| -> Status {
        let s = if d >= limit {
            Status::Background
        } else {
            Status::Kept
        };
        let s = if d < lo || d > hi {
            Status::OutOfRange
        } else {
            s
        };
        let s = if d == SATURATED_MM {
            Status::Saturated
        } else {
            s
        };
        if d == 0 { Status::NoDepth } else { s }
    };
    match background {
        Some(b) => {
            for ((s, &d), &l) in out.status.iter_mut().zip(&depth.data_mm).zip(b) {
                *s = classify(d, l);
            }
        }
        None => {
            for (s, &d) in out.status.iter_mut().zip(&depth.data_mm) {
                *s = classify(d, u16::MAX);
            }
        }
    }
    // Runs of 64 pixels: most are wholly background or empty, skipped by one search.
    for (c, chunk) in out.status.chunks_mut(64).enumerate() {
        if !crate::frame::any_kept(chunk) {
            continue;
        }
        for (j, s) in chunk.iter_mut().enumerate() {
            if *s != Status::Kept {
                continue;
            }
            let i = c * 64 + j;
            let ray = model.rays[i];
            if ray[0].is_nan() {
                *s = Status::InvalidRay;
                continue;
            }
            let z = model.depth_m(depth.data_mm[i]);
            out.points[i] = Vec3::new(ray[0] * z, ray[1] * z, z);
            kept.push(i as u32);
        }
    }
    // Searches that stop at the first pixel with a depth (in a normal frame, within its
    // first rows).
    let any_depth = out.status.iter().any(|s| *s != Status::NoDepth);
    let any_unsaturated = any_depth
        && out
            .status
            .iter()
            .any(|s| !matches!(s, Status::NoDepth | Status::Saturated));
    if !any_depth {
        out.note(FrameIssue::NoValidDepth);
    } else if !any_unsaturated {
        out.note(FrameIssue::AllSaturated);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::camera::{CameraCalibration, Intrinsics};

    fn model() -> CameraModel {
        let k = Intrinsics::pinhole(8, 6, 5.0, 5.0, 3.5, 2.5);
        let cal = DeviceCalibration {
            depth: CameraCalibration { intrinsics: k },
            color: CameraCalibration { intrinsics: k },
            depth_to_color: RigidTransform::IDENTITY,
        };
        CameraModel::new(&cal, &RigidTransform::IDENTITY)
    }

    #[test]
    fn statuses_follow_the_depth_values() {
        let m = model();
        let mut d = DepthImage::new(8, 6);
        d.data_mm[0] = 1000;
        d.data_mm[1] = SATURATED_MM;
        d.data_mm[2] = 50; // below 0.1 m
        d.data_mm[3] = 2500; // beyond 2.0 m
        let mut f = CameraFrame::default();
        unproject(&m, 3, &d, (0.1, 2.0), &mut f);
        assert_eq!(f.camera, 3);
        assert_eq!(f.status[0], Status::Kept);
        assert_eq!(f.status[1], Status::Saturated);
        assert_eq!(f.status[2], Status::OutOfRange);
        assert_eq!(f.status[3], Status::OutOfRange);
        assert_eq!(f.status[4], Status::NoDepth);
        assert_eq!(f.counts().total(), 48);
        let p = f.points[0];
        assert!((p.z - 1.0).abs() < 1e-6 && (p.x - (0.0 - 3.5) / 5.0).abs() < 1e-6);
        assert!(f.issues.is_empty());
    }

    #[test]
    fn background_limits_mark_pixels_without_computing_them() {
        let m = model();
        let mut d = DepthImage::new(8, 6);
        d.data_mm[..3].copy_from_slice(&[1000, 1500, 1499]);
        let mut bg = vec![u16::MAX; 48];
        bg[..3].copy_from_slice(&[u16::MAX, 1500, 1500]);
        let mut f = CameraFrame::default();
        let mut kept = vec![7];
        unproject_with_background(&m, 0, &d, (0.1, 2.0), Some(&bg), &mut f, &mut kept);
        assert_eq!(
            &f.status[..3],
            &[Status::Kept, Status::Background, Status::Kept]
        );
        assert_eq!(kept, [0, 2]);
        // A table of the wrong size is ignored rather than misapplied.
        unproject_with_background(&m, 0, &d, (0.1, 2.0), Some(&bg[..10]), &mut f, &mut kept);
        assert_eq!(f.status[1], Status::Kept);
        assert_eq!(kept, [0, 1, 2]);
    }

    #[test]
    fn empty_saturated_and_wrong_sized_frames_are_noted() {
        let m = model();
        let mut f = CameraFrame::default();
        unproject(&m, 0, &DepthImage::new(8, 6), (0.1, 2.0), &mut f);
        assert_eq!(f.issues, vec![FrameIssue::NoValidDepth]);
        let mut d = DepthImage::new(8, 6);
        d.data_mm.fill(SATURATED_MM);
        unproject(&m, 0, &d, (0.1, 2.0), &mut f);
        assert_eq!(f.issues, vec![FrameIssue::AllSaturated]);
        assert_eq!(f.counts().get(Status::Saturated), 48);
        unproject(&m, 0, &DepthImage::new(4, 4), (0.1, 2.0), &mut f);
        assert_eq!(f.issues, vec![FrameIssue::DepthSizeMismatch]);
        assert_eq!(f.counts().get(Status::NoDepth), 48);
    }
}
