//! `holorig calibrate --markerless-from EXTRINSICS.toml`: the rig re-calibrated from the scene
//! alone (no target needed in view), from earlier extrinsics: each camera's depth corrected by
//! the depth correction the marker calibration stored, its cloud and colour image into the
//! refinement by geometry and colour (`holorig_calib::coloured`) over the camera pairs that
//! overlap, the new extrinsics written. Directions the scene does not fix are held and named.
//!
//! `holorig calibrate --markerless`: the same with no earlier extrinsics, started from colour
//! feature matches between every pair of cameras lifted through the depth, a RANSAC fit per
//! pair and the fits chained from camera 0 (`holorig_charuco::markerless`); the depth is not
//! corrected (nothing has measured it).

use crate::source::Captured;
use holorig_calib::Pose;
use holorig_calib::bundle::DepthCorrection;
use holorig_calib::coloured::{self, ColouredConfig, ColouredSolution, View};
use holorig_calib::ransac::RansacConfig;
use holorig_charuco::DepthLifter;
use holorig_charuco::features::{self, OrbConfig};
use holorig_charuco::markerless::{self as start_from, PairPose};
use holorig_config::extrinsics::{CameraExtrinsics, Extrinsics};
use holorig_core::step::Context;
use holorig_fusion::frame::{CameraFrame, Status};
use holorig_fusion::normals::{GridNormalConfig, GridNormalScratch, grid_normals};
use holorig_fusion::unproject::{CameraModel, unproject};
use rayon::prelude::*;

/// Most points per camera's cloud (evenly spread over its kept depth pixels).
const MAX_POINTS: usize = 20_000;
/// Depth range used, metres: the rig's working volume (the walls beyond are noisier than the
/// refinement's 1.5 mm and see little of the other cameras' views).
const RANGE_M: (f32, f32) = (0.3, 2.5);
/// A pair overlaps when this fraction of its source points has a point of the other camera
/// within 3 cm under the start poses.
const MIN_OVERLAP: f64 = 0.05;

/// The starting extrinsics' poses and depth corrections.
pub fn start(extrinsics: &Extrinsics) -> (Vec<Pose>, Vec<DepthCorrection>) {
    let poses = extrinsics
        .cameras
        .iter()
        .map(|c| Pose::from_row_major(c.rotation, c.translation_m))
        .collect();
    (poses, extrinsics.depth_corrections())
}

/// Every camera's first capture as the refinement's view: depth unprojected, corrected by
/// `depth`, given grid normals, subsampled; the colour image's grey levels.
pub fn views(captured: &Captured, depth: &[DepthCorrection]) -> Vec<View> {
    captured
        .cameras
        .par_iter()
        .enumerate()
        .filter_map(|(k, cam)| {
            let frame = cam.frames.first()?;
            // Corrected as the live fusion corrects it: while unprojecting.
            let model = CameraModel::new(&cam.calibration, &Pose::IDENTITY)
                .with_depth_correction(depth.get(k).copied().unwrap_or_default());
            let (mut cloud, mut scratch) = (CameraFrame::default(), GridNormalScratch::default());
            unproject(&model, k, &frame.depth, RANGE_M, &mut cloud);
            grid_normals(&mut cloud, &GridNormalConfig::default(), &mut scratch);
            let kept: Vec<(glam::DVec3, glam::DVec3)> = cloud
                .points
                .iter()
                .zip(&cloud.normals)
                .zip(&cloud.status)
                .filter(|((_, n), s)| **s == Status::Kept && n.length_squared() > 0.5)
                .map(|((p, n), _)| (p.as_dvec3(), n.as_dvec3()))
                .collect();
            let step = kept.len().div_ceil(MAX_POINTS).max(1);
            let (points_m, normals) = kept.into_iter().step_by(step).unzip();
            Some(View {
                points_m,
                normals,
                width: frame.grey.width as usize,
                height: frame.grey.height as usize,
                grey: frame.grey.data.iter().map(|v| *v as f32).collect(),
                calibration: cam.calibration.clone(),
            })
        })
        .collect()
}

/// Refine `from` (the starting extrinsics) on `captured`: the solution and the pairs used.
pub fn refine(
    captured: &Captured,
    from: &Extrinsics,
    source_name: &str,
) -> crate::Result<(ColouredSolution, Vec<(usize, usize)>)> {
    let n = captured.cameras.len();
    if from.cameras.len() != n {
        crate::bail!(
            "{source_name}: {n} cameras, but the starting extrinsics list {}",
            from.cameras.len()
        );
    }
    let (poses, depth) = start(from);
    let views = views(captured, &depth);
    if views.len() != n {
        crate::bail!("{source_name}: a camera delivered no frame");
    }
    let pairs = coloured::overlapping_pairs(&views, &poses, 0.03, MIN_OVERLAP);
    eprintln!(
        "markerless: {} overlapping camera pairs (both ways): {}",
        pairs.len(),
        pairs
            .iter()
            .filter(|(a, b)| a < b)
            .map(|(a, b)| format!("{a}-{b}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    let solution = coloured::refine(
        &views,
        &poses,
        &pairs,
        from.reference_camera,
        &ColouredConfig::default(),
    )
    .context("the markerless refinement")?;
    Ok((solution, pairs))
}

/// The feature start: every pair of cameras' colour features matched and lifted through its
/// depth, a RANSAC fit per pair, the fits chained from camera 0 over the pairs with at least
/// [`start_from::MIN_CHAIN_INLIERS`] inliers. The poses (depth camera to camera 0's depth
/// frame) and every pair's fit.
pub fn feature_start(captured: &Captured) -> crate::Result<(Vec<Pose>, Vec<PairPose>)> {
    let n = captured.cameras.len();
    let mut frames = Vec::with_capacity(n);
    for (k, cam) in captured.cameras.iter().enumerate() {
        let Some(frame) = cam.frames.first() else {
            crate::bail!("{}: delivered no frame", cam.name(k));
        };
        frames.push(frame);
    }
    let lifters: Vec<DepthLifter> = captured
        .cameras
        .iter()
        .map(|c| DepthLifter::new(&c.calibration))
        .collect();
    let depths: Vec<_> = frames
        .par_iter()
        .zip(&lifters)
        .map(|(f, l)| l.prepare(&f.depth))
        .collect();
    let views: Vec<features::View> = frames
        .iter()
        .zip(&depths)
        .zip(&lifters)
        .map(|((f, depth), lifter)| features::View {
            image: &f.grey,
            depth,
            lifter,
        })
        .collect();
    // Which cameras overlap is not known yet: every pair is tried.
    let pairs: Vec<(usize, usize)> = (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .collect();
    let fits = start_from::pair_poses(
        &views,
        &pairs,
        &OrbConfig::soft_texture(),
        &RansacConfig::default(),
    )
    .context("the feature matches")?;
    let poses = start_from::chain(n, 0, &fits, start_from::MIN_CHAIN_INLIERS).with_context(|| {
        format!(
            "the feature start (pairs with at least {} RANSAC inliers link the cameras; found: {})",
            start_from::MIN_CHAIN_INLIERS,
            inlier_list(&fits)
        )
    })?;
    Ok((poses, fits))
}

/// "a-b: inliers" for every pair fit, for messages.
pub fn inlier_list(fits: &[PairPose]) -> String {
    if fits.is_empty() {
        return "none".into();
    }
    fits.iter()
        .map(|p| format!("{}-{}: {}", p.a, p.b, p.inliers))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Extrinsics with no earlier calibration behind them: camera 0's depth frame as the world,
/// every camera at `poses` with no depth correction.
pub fn uncalibrated(captured: &Captured, poses: &[Pose]) -> Extrinsics {
    Extrinsics {
        reference_camera: 0,
        world_frame: "camera 0's depth-camera frame".into(),
        solver: "markerless feature start".into(),
        iterations: 0,
        date: crate::utc_now(),
        cameras: captured
            .cameras
            .iter()
            .zip(poses)
            .enumerate()
            .map(|(index, (c, p))| CameraExtrinsics {
                index,
                serial: c.serial.clone(),
                rotation: p.rotation_row_major(),
                translation_m: p.translation_m.to_array(),
                residual_mean_mm: 0.0,
                residual_max_mm: 0.0,
                corners_used: 0,
                depth_correction: None,
            })
            .collect(),
    }
}

/// The refined extrinsics: `from` with the new poses and per-camera residuals; `started_from`
/// says what `from` is (for the file's solver line).
pub fn extrinsics(
    from: &Extrinsics,
    solution: &ColouredSolution,
    pairs: usize,
    started_from: &str,
) -> Extrinsics {
    Extrinsics {
        reference_camera: from.reference_camera,
        world_frame: from.world_frame.clone(),
        solver: format!(
            "markerless: point-to-plane and grey-level agreement over {pairs} overlapping camera pairs, from {started_from}"
        ),
        iterations: solution.iterations,
        date: crate::utc_now(),
        cameras: from
            .cameras
            .iter()
            .zip(&solution.poses)
            .zip(&solution.camera_residuals)
            .map(|((c, p), r)| CameraExtrinsics {
                rotation: p.rotation_row_major(),
                translation_m: p.translation_m.to_array(),
                residual_mean_mm: r.mean_m * 1e3,
                residual_max_mm: r.max_m * 1e3,
                corners_used: 0,
                ..c.clone()
            })
            .collect(),
    }
}
