//! The markerless rows of `holorig bench calib`: the standard sim rig (Kinect-like noise) films
//! a noise-textured box standing on the floor once; each camera's depth becomes a cropped cloud
//! with normals for point-to-plane ICP, and its colour image feeds the feature-match start.

use crate::Result;
use glam::{DMat3, DVec3};
use holorig_calib::Pose;
use holorig_calib::bundle::DepthCorrection;
use holorig_calib::coloured::{self, ColouredSolution};
use holorig_calib::icp::{self, Cloud, IcpConfig, IcpSolution};
use holorig_calib::ransac::RansacConfig;
use holorig_charuco::features::{OrbConfig, View};
use holorig_charuco::lift::LiftFrame;
use holorig_charuco::markerless::{self, PairPose};
use holorig_charuco::{DepthLifter, GreyImage};
use holorig_core::capture::Capture;
use holorig_core::rng::Rng;
use holorig_core::step::Context;
use holorig_fusion::normals::{GridNormalConfig, GridNormalScratch, grid_normals};
use holorig_fusion::unproject::unproject;
use holorig_fusion::{CameraFrame, CameraModel, Status};
use holorig_sim::rig::load_default_calibration;
use holorig_sim::{DepthNoise, Pacing, RigConfig, Scene, SimRig};
use holorig_sim_target::markerless_scene_box;
use rayon::prelude::*;

/// The operator's region of interest (world, metres): the box and the floor around and under
/// it, which pins the translations along the box faces that a pair shares.
const ROI_LO_M: DVec3 = DVec3::new(-0.65, -0.65, -0.05);
const ROI_HI_M: DVec3 = DVec3::new(0.65, 0.65, 1.45);

/// Overlapping camera pairs on the rig (cameras 0-3 on the lower ring, 4-7 above them, 90 deg
/// apart in azimuth): ring neighbours and the camera above.
pub const PAIRS: [(usize, usize); 12] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// The rendered rig: per camera its grey colour image, prepared depth and cropped cloud.
pub struct Rendered {
    /// Ground-truth depth-camera-to-world poses.
    pub truth: Vec<Pose>,
    /// Every camera's device calibration (the sim's cameras share one).
    calibration: holorig_core::camera::DeviceCalibration,
    lifter: DepthLifter,
    /// Per camera its grey colour image and prepared depth; empty when rendered without colour.
    views: Vec<(GreyImage, LiftFrame)>,
    /// Cropped, subsampled clouds (camera frames) with normals.
    pub clouds: Vec<Cloud>,
}

/// The sim's Kinect-like depth noise without its biases (per-device offset and scale error,
/// multipath at concave junctions): only the random parts are left.
pub fn unbiased_noise() -> DepthNoise {
    DepthNoise {
        multipath_bias_m: 0.0,
        device_bias_max_m: 0.0,
        device_scale_error_max: 0.0,
        ..DepthNoise::kinect()
    }
}

/// Render the rig (seed `seed`: its noise and every device's depth bias) once with depth noise
/// `noise` and build the clouds, at most `max_points` per camera; with `colour` false the
/// colour images are not rendered (no markerless start or colour refinement).
pub fn render(max_points: usize, noise: DepthNoise, colour: bool, seed: u64) -> Result<Rendered> {
    let defaults = RigConfig::default();
    let config = RigConfig {
        seed,
        pacing: Pacing::AsFastAsPossible,
        noise,
        color_resolution: defaults.color_resolution.filter(|_| colour),
        ..defaults
    };
    let scene = Scene::calibration_room(markerless_scene_box()?);
    let raw = load_default_calibration().context("the default device calibration")?;
    let rig = SimRig::new(config, scene, &raw).context("the sim rig")?;
    let lifter = DepthLifter::new(&rig.calibration);
    let truth = rig.extrinsics();
    // Cameras render independently: in parallel.
    let per_camera: Vec<(Option<(GreyImage, LiftFrame)>, Cloud)> = truth
        .par_iter()
        .enumerate()
        .map(|(i, to_world)| {
            let mut cap = Capture::default();
            rig.device(i).render(0, &mut cap);
            let view = cap
                .color
                .as_ref()
                .map(|c| (GreyImage::from_color(c), lifter.prepare(&cap.depth)));
            let (mut frame, mut scratch) = (CameraFrame::default(), GridNormalScratch::default());
            let model = CameraModel::new(&rig.calibration, &Pose::IDENTITY);
            unproject(&model, i, &cap.depth, (0.1, 4.0), &mut frame);
            grid_normals(&mut frame, &GridNormalConfig::default(), &mut scratch);
            Ok((view, crop(&frame, to_world, max_points)))
        })
        .collect::<Result<_>>()?;
    let (views, clouds): (Vec<_>, _) = per_camera.into_iter().unzip();
    let views = views.into_iter().flatten().collect();
    Ok(Rendered {
        truth,
        calibration: rig.calibration.clone(),
        lifter,
        views,
        clouds,
    })
}

/// The kept points of `frame` with a normal that fall inside the region of interest, every
/// k-th of them so that at most `max_points` remain. `to_world` only places the region of
/// interest in the camera's frame, as an operator's configured box would.
fn crop(frame: &CameraFrame, to_world: &Pose, max_points: usize) -> Cloud {
    let inside: Vec<(DVec3, DVec3)> = frame
        .points
        .iter()
        .zip(&frame.normals)
        .zip(&frame.status)
        .filter(|(_, s)| **s == Status::Kept)
        .map(|((p, n), _)| (p.as_dvec3(), n.as_dvec3()))
        .filter(|(p, n)| {
            let w = to_world.apply(*p);
            n.length_squared() > 0.5 && w.cmpge(ROI_LO_M).all() && w.cmple(ROI_HI_M).all()
        })
        .collect();
    let step = inside.len().div_ceil(max_points.max(1)).max(1);
    let (points_m, normals) = inside.into_iter().step_by(step).unzip();
    Cloud { points_m, normals }
}

/// A seeded perturbation of every pose but camera 0's: `deg` about a random axis and `m` along
/// a random direction.
pub fn perturbed(poses: &[Pose], deg: f64, m: f64, seed: u64) -> Vec<Pose> {
    let mut rng = Rng::new(seed);
    let mut unit = || {
        let v = DVec3::new(rng.gaussian(), rng.gaussian(), rng.gaussian());
        v.try_normalize().unwrap_or(DVec3::X)
    };
    poses
        .iter()
        .enumerate()
        .map(|(c, p)| {
            if c == 0 {
                return *p;
            }
            let d = Pose {
                rotation: DMat3::from_axis_angle(unit(), deg.to_radians()),
                translation_m: unit() * m,
            };
            d.compose(p)
        })
        .collect()
}

/// Joint point-to-plane ICP over [`PAIRS`] from `initial`, coarse to fine: each stage's
/// correspondence distance catches what the previous left, the last one rejects the sensor's
/// outliers.
pub fn refine(
    r: &Rendered,
    initial: &[Pose],
    max_iterations: usize,
) -> Result<IcpSolution, holorig_calib::CalibError> {
    let mut poses = initial.to_vec();
    let mut last = None;
    let mut iterations = 0;
    for max_distance_m in [0.08, 0.03, 0.012] {
        let s = icp::joint_point_to_plane(
            &r.clouds,
            &poses,
            &PAIRS,
            0,
            &IcpConfig {
                max_distance_m,
                max_iterations,
                step_tolerance: 1e-6,
                ..IcpConfig::default()
            },
        )?;
        iterations += s.iterations;
        poses.clone_from(&s.poses);
        last = Some(s);
    }
    let mut s = last.ok_or(holorig_calib::CalibError::Config {
        field: "stages",
        message: "no ICP stage".into(),
    })?;
    s.iterations = iterations;
    Ok(s)
}

/// The markerless start: pair poses from feature matches over [`PAIRS`], chained from camera
/// 0 (poses in camera 0's frame), and the pair fits.
pub fn markerless_start(r: &Rendered, features: i32) -> Result<(Vec<Pose>, Vec<PairPose>)> {
    let orb = OrbConfig {
        features,
        ..OrbConfig::soft_texture()
    };
    let views: Vec<View> = r
        .views
        .iter()
        .map(|(image, depth)| View {
            image,
            depth,
            lifter: &r.lifter,
        })
        .collect();
    crate::ensure!(
        views.len() == r.truth.len(),
        "the markerless start needs the rig rendered with colour"
    );
    let pairs = markerless::pair_poses(&views, &PAIRS, &orb, &RansacConfig::default())?;
    let poses = markerless::chain(r.truth.len(), 0, &pairs, markerless::MIN_CHAIN_INLIERS)
        .with_context(|| {
            format!(
                "pair inliers {:?}",
                pairs
                    .iter()
                    .map(|p| (p.a, p.b, p.inliers))
                    .collect::<Vec<_>>()
            )
        })?;
    Ok((poses, pairs))
}

/// Whether pair `p`'s pose is within 2 deg and 3 cm of the truth's (camera-to-world `truth`).
pub fn pair_is_right(p: &PairPose, truth: &[Pose]) -> bool {
    let (Some(a), Some(b)) = (truth.get(p.a), truth.get(p.b)) else {
        return false;
    };
    let t = a.inverse().compose(b);
    let r = p.b_to_a.rotation.transpose() * t.rotation;
    let cos = ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
    cos.acos().to_degrees() < 2.0 && (p.b_to_a.translation_m - t.translation_m).length() < 0.03
}

/// The markerless refinement by geometry and colour (`holorig_calib::coloured`) from
/// `initial`, each camera's cloud corrected by its depth correction from the marker
/// calibration (`depth`, `None` where there is none): a rig whose target has been put away
/// keeps its devices' depth corrections.
pub fn coloured(
    r: &Rendered,
    initial: &[Pose],
    depth: &[Option<DepthCorrection>],
) -> Result<ColouredSolution, holorig_calib::CalibError> {
    let views: Vec<coloured::View> = r
        .clouds
        .iter()
        .zip(&r.views)
        .enumerate()
        .map(|(k, (cloud, (image, _)))| {
            let fix = depth.get(k).copied().flatten().unwrap_or_default();
            coloured::View {
                points_m: cloud.points_m.iter().map(|p| fix.correct(*p)).collect(),
                normals: cloud.normals.clone(),
                width: image.width as usize,
                height: image.height as usize,
                grey: image.data.iter().map(|v| *v as f32).collect(),
                calibration: r.calibration.clone(),
            }
        })
        .collect();
    // Both ways round: a pair's residuals follow its source camera's depth error, and the
    // reverse pair's cancel much of it (0.82 mm against 1.23 mm one way, on the rendered rig).
    let pairs: Vec<(usize, usize)> = PAIRS.iter().flat_map(|&(a, b)| [(a, b), (b, a)]).collect();
    coloured::refine(
        &views,
        initial,
        &pairs,
        0,
        &coloured::ColouredConfig::default(),
    )
}
