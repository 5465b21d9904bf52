//! `holorig calibrate --markerless-from EXTRINSICS.toml`: the rig re-calibrated from the scene
//! alone (no target needed in view), from earlier extrinsics: each camera's depth corrected by
//! the depth correction the marker calibration stored, its cloud and colour image into the
//! refinement by geometry and colour (`holorig_calib::coloured`) over the camera pairs that
//! overlap, the new extrinsics written. Directions the scene does not fix are held and named.

use crate::source::Captured;
use holorig_calib::Pose;
use holorig_calib::bundle::DepthCorrection;
use holorig_calib::coloured::{self, ColouredConfig, ColouredSolution, View};
use holorig_config::extrinsics::{CameraExtrinsics, Extrinsics};
use holorig_core::step::Context;
use holorig_fusion::frame::{CameraFrame, Status};
use holorig_fusion::normals::{GridNormalConfig, GridNormalScratch, grid_normals};
use holorig_fusion::unproject::{CameraModel, unproject};
use rayon::prelude::*;
use std::path::Path;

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

/// The refined extrinsics: `from` with the new poses and per-camera residuals.
pub fn extrinsics(
    from: &Extrinsics,
    solution: &ColouredSolution,
    pairs: usize,
    start_file: &Path,
) -> Extrinsics {
    Extrinsics {
        reference_camera: from.reference_camera,
        world_frame: from.world_frame.clone(),
        solver: format!(
            "markerless: point-to-plane and grey-level agreement over {pairs} overlapping camera pairs, from {}",
            start_file.display()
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
