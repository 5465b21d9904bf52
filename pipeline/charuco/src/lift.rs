//! Colour pixels to 3D points in the depth camera's frame, through the depth image.
//!
//! The depth image's points are projected into the colour image with the device's camera model;
//! the points that land within a small radius of the pixel are fitted with a plane (twice, the
//! second time without the points off the first plane by more than three spreads), and the
//! pixel's colour ray is intersected with it. A target corner lies on a flat face away from its
//! edges, so the fit averages the depth noise of some dozens of points instead of taking one.

use crate::detect::CornerDetection;
use glam::{DMat3, DVec3};
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::DepthImage;
use holorig_core::transform::RigidTransform;
use holorig_fusion::frame::{CameraFrame, Status};
use holorig_fusion::unproject::{CameraModel, unproject};

/// A target corner with its 3D position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiftedCorner {
    /// Target corner id.
    pub id: u32,
    /// Colour pixel.
    pub pixel: [f64; 2],
    /// Position in the depth camera's frame, metres.
    pub point_m: DVec3,
}

/// Lifts colour pixels of one device to 3D (see the module's note).
pub struct DepthLifter {
    model: CameraModel,
    color_to_depth: RigidTransform,
    /// Colour pixels around the query whose depth points are fitted, pixels.
    pub radius_px: f64,
    /// Fewest depth points a fit takes.
    pub min_points: usize,
}

/// A depth image's points with their colour-image positions, prepared once per frame, binned
/// by colour pixel so that a lift looks only at the points near its pixel.
pub struct LiftFrame {
    /// Points sorted by bin, row-major.
    points: Vec<(DVec3, [f64; 2])>,
    /// `points[start[k]..start[k + 1]]` lie in bin `k`.
    start: Vec<usize>,
    /// Bins per row and rows.
    bins: (usize, usize),
}

/// Side of a colour-pixel bin, pixels.
const BIN_PX: f64 = 8.0;

impl LiftFrame {
    fn new(mut points: Vec<(DVec3, [f64; 2])>) -> Self {
        // Projections are inside the colour image (non-negative); anything else would only
        // come from a broken model and is dropped rather than binned wrongly.
        points.retain(|(_, uv)| {
            uv[0] >= 0.0 && uv[1] >= 0.0 && uv[0].is_finite() && uv[1].is_finite()
        });
        let bin = |uv: [f64; 2]| ((uv[0] / BIN_PX) as usize, (uv[1] / BIN_PX) as usize);
        let cols = points.iter().map(|p| bin(p.1).0 + 1).max().unwrap_or(0);
        let rows = points.iter().map(|p| bin(p.1).1 + 1).max().unwrap_or(0);
        let key = |uv: [f64; 2]| {
            let (x, y) = bin(uv);
            y * cols + x
        };
        points.sort_by_key(|p| key(p.1));
        let mut start = vec![0; cols * rows + 1];
        for p in &points {
            start[key(p.1) + 1] += 1;
        }
        for k in 1..start.len() {
            start[k] += start[k - 1];
        }
        Self {
            points,
            start,
            bins: (cols, rows),
        }
    }

    /// The points whose colour pixel is within `radius` of `pixel`.
    fn near(&self, pixel: [f64; 2], radius: f64) -> Vec<DVec3> {
        let (cols, rows) = self.bins;
        if cols == 0 || !(pixel[0].is_finite() && pixel[1].is_finite() && radius >= 0.0) {
            return Vec::new();
        }
        let span = |c: f64, n: usize| {
            let lo = ((c - radius) / BIN_PX).floor().max(0.0) as usize;
            let hi = (((c + radius) / BIN_PX).floor().max(-1.0) as isize).min(n as isize - 1);
            lo..(hi + 1).max(0) as usize
        };
        let r2 = radius * radius;
        let mut out = Vec::new();
        for y in span(pixel[1], rows) {
            let xs = span(pixel[0], cols);
            if xs.is_empty() {
                continue;
            }
            let run = self.start[y * cols + xs.start]..self.start[y * cols + xs.end];
            out.extend(
                self.points[run]
                    .iter()
                    .filter(|(_, uv)| (uv[0] - pixel[0]).powi(2) + (uv[1] - pixel[1]).powi(2) <= r2)
                    .map(|(p, _)| *p),
            );
        }
        out
    }
}

impl DepthLifter {
    /// A lifter for a device with calibration `calibration`; radius 6 colour pixels.
    pub fn new(calibration: &DeviceCalibration) -> Self {
        Self {
            model: CameraModel::new(calibration, &RigidTransform::IDENTITY),
            color_to_depth: calibration.depth_to_color.inverse(),
            radius_px: 6.0,
            min_points: 8,
        }
    }

    /// Unproject `depth` and project its points into the colour image.
    pub fn prepare(&self, depth: &DepthImage) -> LiftFrame {
        let mut frame = CameraFrame::default();
        unproject(&self.model, 0, depth, (0.1, 10.0), &mut frame);
        let mut points = Vec::new();
        for (p, s) in frame.points.iter().zip(&frame.status) {
            if *s != Status::Kept {
                continue;
            }
            let p = p.as_dvec3();
            if let Some(uv) = self.model.color.project(self.model.depth_to_color.apply(p)) {
                points.push((p, uv));
            }
        }
        LiftFrame::new(points)
    }

    /// The 3D point (depth camera frame, metres) seen at colour pixel `pixel`, `None` where too
    /// few depth points surround it or they do not make a plane.
    pub fn lift_pixel(&self, frame: &LiftFrame, pixel: [f64; 2]) -> Option<DVec3> {
        let near = frame.near(pixel, self.radius_px);
        let xy = self.model.color.unproject(pixel)?;
        let origin = self.color_to_depth.translation_m;
        let dir = self
            .color_to_depth
            .apply_vector(DVec3::new(xy[0], xy[1], 1.0));
        let (c, n, spread) = fit_plane(&near, self.min_points)?;
        let kept: Vec<DVec3> = near
            .iter()
            .copied()
            .filter(|p| (*p - c).dot(n).abs() <= 3.0 * spread.max(1e-4))
            .collect();
        let (c, n, _) = fit_plane(&kept, self.min_points)?;
        let denom = n.dot(dir);
        if denom.abs() < 1e-6 {
            return None;
        }
        let t = n.dot(c - origin) / denom;
        let p = origin + dir * t;
        (t > 0.0 && p.is_finite()).then_some(p)
    }

    /// Lift detected corners from one colour image and its depth image; corners that cannot
    /// be lifted are left out.
    pub fn lift(&self, depth: &DepthImage, corners: &[CornerDetection]) -> Vec<LiftedCorner> {
        let frame = self.prepare(depth);
        corners
            .iter()
            .filter_map(|c| {
                Some(LiftedCorner {
                    id: c.id,
                    pixel: c.pixel,
                    point_m: self.lift_pixel(&frame, c.pixel)?,
                })
            })
            .collect()
    }
}

/// Least-squares plane: (centroid, unit normal, RMS distance), by inverse iteration on the
/// scatter matrix (its smallest eigenvector).
fn fit_plane(points: &[DVec3], min_points: usize) -> Option<(DVec3, DVec3, f64)> {
    if points.len() < min_points.max(3) {
        return None;
    }
    let c = points.iter().copied().sum::<DVec3>() / points.len() as f64;
    let mut m = DMat3::ZERO;
    for p in points {
        let d = *p - c;
        m += DMat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    let trace = m.x_axis.x + m.y_axis.y + m.z_axis.z;
    if trace.is_nan() || trace <= 0.0 {
        return None;
    }
    // A tiny shift keeps the matrix invertible for exactly planar points.
    let inv = (m + DMat3::from_diagonal(DVec3::splat(trace * 1e-9))).inverse();
    if !inv.is_finite() {
        return None;
    }
    let mut n = DVec3::new(0.577, 0.577, 0.577);
    for _ in 0..30 {
        n = (inv * n).try_normalize()?;
    }
    let spread2 = n.dot(m * n) / points.len() as f64;
    // Points along a line make no plane: the smaller in-plane spread must clearly exceed the
    // spread off the plane.
    let a = n.any_orthonormal_vector();
    let b = n.cross(a);
    let (saa, sab, sbb) = (a.dot(m * a), a.dot(m * b), b.dot(m * b));
    let half = 0.5 * (saa + sbb);
    let in_plane_min =
        (half - (0.25 * (saa - sbb).powi(2) + sab * sab).sqrt()) / points.len() as f64;
    if in_plane_min <= 4.0 * spread2 {
        return None;
    }
    Some((c, n, spread2.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_fit_finds_the_normal_and_refuses_a_line() {
        let pts: Vec<DVec3> = (0..50)
            .map(|i| {
                let (a, b) = ((i % 7) as f64 * 0.01, (i / 7) as f64 * 0.01);
                DVec3::new(a, b, 1.0 + 0.5 * a)
            })
            .collect();
        let (_, n, s) = fit_plane(&pts, 8).expect("plane");
        let want = DVec3::new(-0.5, 0.0, 1.0).normalize();
        assert!(n.dot(want).abs() > 1.0 - 1e-9 && s < 1e-9);
        let line: Vec<DVec3> = (0..20)
            .map(|i| DVec3::new(i as f64 * 0.01, 0.0, 1.0))
            .collect();
        assert!(fit_plane(&line, 8).is_none());
        assert!(fit_plane(&pts[..5], 8).is_none());
    }

    #[test]
    fn binned_neighbours_are_exactly_those_within_the_radius() {
        let mut rng = holorig_core::rng::Rng::new(9);
        let pts: Vec<(DVec3, [f64; 2])> = (0..3000)
            .map(|i| {
                (
                    DVec3::splat(i as f64),
                    [rng.uniform() * 200.0, rng.uniform() * 120.0],
                )
            })
            .collect();
        let frame = LiftFrame::new(pts.clone());
        for q in [
            [0.0, 0.0],
            [57.3, 33.1],
            [199.0, 119.5],
            [250.0, 10.0],
            [-20.0, -3.0],
        ] {
            for r in [0.0, 3.0, 6.0, 17.5] {
                let mut got: Vec<f64> = frame.near(q, r).iter().map(|p| p.x).collect();
                let mut want: Vec<f64> = pts
                    .iter()
                    .filter(|(_, uv)| (uv[0] - q[0]).powi(2) + (uv[1] - q[1]).powi(2) <= r * r)
                    .map(|(p, _)| p.x)
                    .collect();
                got.sort_by(f64::total_cmp);
                want.sort_by(f64::total_cmp);
                assert_eq!(got, want, "query {q:?} radius {r}");
            }
        }
        assert!(frame.near([f64::NAN, 1.0], 6.0).is_empty());
    }
}
