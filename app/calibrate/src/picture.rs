//! Pictures of the cameras' clouds in the world frame, before and after the calibration: each
//! camera's depth points near the target (background-free without a background model), moved
//! by a set of poses, coloured per camera, drawn as an orthographic top and side view.

use super::source::Captured;
use glam::DVec3;
use holorig_calib::Pose;
use holorig_charuco::Target;
use holorig_core::transform::RigidTransform;
use holorig_fusion::frame::{CameraFrame, Status};
use holorig_fusion::unproject::{CameraModel, unproject};
use std::path::Path;

/// Side of one view, pixels.
const VIEW_PX: usize = 480;
/// Points drawn per camera at most (a stride through the kept ones).
const MAX_POINTS: usize = 20_000;

const PALETTE: [[u8; 3]; 8] = [
    [230, 25, 75],
    [60, 180, 75],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 200, 200],
    [240, 50, 230],
    [128, 128, 0],
];

/// Per camera: its first frame's depth points (depth frame, metres) within the target's reach
/// of the mean of its lifted corners (the target's half diagonal plus 5 cm), so the room and
/// the floor away from the target drop out.
pub fn target_points(
    captured: &Captured,
    corners: &[Vec<DVec3>],
    target: &Target,
) -> Vec<Vec<DVec3>> {
    let reach = target.cuboid_size_m.map_or_else(
        || {
            target
                .corners
                .iter()
                .map(|c| c.position.length())
                .fold(0.0, f64::max)
        },
        |s| s.length() / 2.0,
    ) + 0.05;
    captured
        .cameras
        .iter()
        .zip(corners)
        .enumerate()
        .map(|(k, (cam, cs))| {
            let (Some(frame), false) = (cam.frames.first(), cs.is_empty()) else {
                return Vec::new();
            };
            let centre = cs.iter().copied().sum::<DVec3>() / cs.len() as f64;
            let model = CameraModel::new(&cam.calibration, &RigidTransform::IDENTITY);
            let mut out = CameraFrame::default();
            unproject(&model, k, &frame.depth, (0.1, 10.0), &mut out);
            let kept: Vec<DVec3> = out
                .points
                .iter()
                .zip(&out.status)
                .filter(|(_, s)| **s == Status::Kept)
                .map(|(p, _)| p.as_dvec3())
                .filter(|p| (*p - centre).length() <= reach)
                .collect();
            let stride = kept.len().div_ceil(MAX_POINTS).max(1);
            kept.into_iter().step_by(stride).collect()
        })
        .collect()
}

/// Draw `points` moved by `poses` into `path`: top view (world x right, z up the picture) on
/// the left, side view (world z right, -y up) on the right; each view fits its own bounds.
pub fn render(path: &Path, points: &[Vec<DVec3>], poses: &[Pose]) -> crate::Result<()> {
    let world: Vec<Vec<DVec3>> = points
        .iter()
        .zip(poses)
        .map(|(ps, pose)| ps.iter().map(|p| pose.apply(*p)).collect())
        .collect();
    let (w, h) = (2 * VIEW_PX, VIEW_PX);
    let mut img = vec![250u8; w * h * 3];
    let views: [fn(DVec3) -> (f64, f64); 2] = [|p| (p.x, p.z), |p| (p.z, -p.y)];
    for (v, view) in views.iter().enumerate() {
        let flat: Vec<(f64, f64)> = world.iter().flatten().map(|p| view(*p)).collect();
        let Some((lo, hi)) = bounds(&flat) else {
            continue;
        };
        let span = (hi.0 - lo.0).max(hi.1 - lo.1).max(1e-3) * 1.1;
        let mid = ((lo.0 + hi.0) / 2.0, (lo.1 + hi.1) / 2.0);
        let scale = VIEW_PX as f64 / span;
        for (k, ps) in world.iter().enumerate() {
            let c = PALETTE[k % PALETTE.len()];
            for p in ps {
                let (a, b) = view(*p);
                let x = ((a - mid.0) * scale + VIEW_PX as f64 / 2.0).floor();
                let y = (VIEW_PX as f64 / 2.0 - (b - mid.1) * scale).floor();
                if x >= 0.0 && y >= 0.0 && (x as usize) < VIEW_PX && (y as usize) < VIEW_PX {
                    let i = 3 * ((y as usize) * w + v * VIEW_PX + x as usize);
                    img[i..i + 3].copy_from_slice(&c);
                }
            }
        }
    }
    // A divider between the two views.
    for y in 0..h {
        let i = 3 * (y * w + VIEW_PX);
        img[i..i + 3].copy_from_slice(&[0, 0, 0]);
    }
    holorig_core::image_io::write_rgb8(path, w as u32, h as u32, &img)?;
    Ok(())
}

/// The 1st and 99th percentile box of the points per axis (stray depth pixels do not set the
/// scale), `None` without points.
fn bounds(points: &[(f64, f64)]) -> Option<((f64, f64), (f64, f64))> {
    if points.is_empty() {
        return None;
    }
    let q = |mut v: Vec<f64>| {
        v.sort_unstable_by(f64::total_cmp);
        let at = |f: f64| v[((v.len() - 1) as f64 * f) as usize];
        (at(0.01), at(0.99))
    };
    let (x0, x1) = q(points.iter().map(|p| p.0).collect());
    let (y0, y1) = q(points.iter().map(|p| p.1).collect());
    Some(((x0, y0), (x1, y1)))
}
