//! The cuboid target at the centre of the standard eight-camera sim rig: every camera finds
//! corners on at least one face, at the rendered positions; lifted through the noisy depth they
//! land near the true 3D corners; the pose matches the ground truth.

use glam::DVec3;
use holorig_charuco::{BoardDetector, DepthLifter, GreyImage, OpencvDetector, Target};
use holorig_core::capture::Capture;
use holorig_sim::rig::load_default_calibration;
use holorig_sim::{Pacing, RigConfig, Scene, SimRig};
use holorig_sim_target::{centred_pose, sim_box};
use std::collections::BTreeSet;
use std::path::Path;

fn cuboid() -> Target {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/boards/cuboid.toml");
    Target::from_file(&path).expect("the shipped board file is valid")
}

#[test]
fn every_camera_of_the_standard_rig_finds_and_lifts_the_cuboid() {
    let target = cuboid();
    let size = target.cuboid_size_m.expect("cuboid");
    let config = RigConfig {
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    };
    let pose = centred_pose(size, DVec3::new(0.0, 0.0, config.target_height_m));
    let scene = Scene::calibration_room(sim_box(&target, pose, 0.001).expect("box"));
    let raw = load_default_calibration().expect("calibration");
    let rig = SimRig::new(config, scene, &raw).expect("rig");
    let detector = OpencvDetector::new(target.clone()).expect("detector");
    let lifter = DepthLifter::new(&rig.calibration);
    let ck = rig.calibration.color.intrinsics;
    let mut all_px = Vec::new();
    let mut all_3d = Vec::new();
    for (i, truth) in rig.cameras.iter().enumerate() {
        let mut cap = Capture::default();
        rig.device(i).render(0, &mut cap);
        let grey = GreyImage::from_color(cap.color.as_ref().expect("colour"));
        let det = detector.detect(&grey, &ck).expect("detect");
        let world_to_color = truth.color_to_world.inverse();
        let world_to_depth = truth.depth_to_world.inverse();
        let faces: BTreeSet<usize> = det
            .corners
            .iter()
            .map(|c| target.locate(c.id).expect("id").0)
            .collect();
        assert!(!faces.is_empty(), "camera {i} found no corner");
        let mut px_err = Vec::new();
        for c in &det.corners {
            let p_world = pose.apply(target.corners[c.id as usize].position);
            let uv = ck.project(world_to_color.apply(p_world)).expect("in view");
            px_err.push((c.pixel[0] - uv[0]).hypot(c.pixel[1] - uv[1]));
        }
        let lifted = lifter.lift(&cap.depth, &det.corners);
        let mut e3 = Vec::new();
        for l in &lifted {
            let truth_d = world_to_depth.apply(pose.apply(target.corners[l.id as usize].position));
            e3.push((l.point_m - truth_d).length());
        }
        let p = det.pose.expect("pose");
        let gt = world_to_color.compose(&pose);
        let dt = (p.target_to_camera.translation_m - gt.translation_m).length();
        let r = p.target_to_camera.rotation * gt.rotation.transpose();
        let angle = ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0)
            .clamp(-1.0, 1.0)
            .acos();
        let max_px = px_err.iter().copied().fold(0.0, f64::max);
        let mean_3d = e3.iter().sum::<f64>() / e3.len().max(1) as f64;
        println!(
            "camera {i}: faces {faces:?}, {} corners (max {max_px:.3} px), {} lifted (mean {:.2} mm, max {:.2} mm), pose {:.2} mm {:.3} deg, rms {:.3} px",
            det.corners.len(),
            lifted.len(),
            mean_3d * 1e3,
            e3.iter().copied().fold(0.0, f64::max) * 1e3,
            dt * 1e3,
            angle.to_degrees(),
            p.rms_px
        );
        assert!(
            lifted.len() * 10 >= det.corners.len() * 9,
            "camera {i}: too few lifted"
        );
        assert!(
            dt < 0.005 && angle.to_degrees() < 0.3,
            "camera {i}: pose off by {dt} m, {angle} rad"
        );
        all_px.extend(px_err);
        all_3d.extend(e3);
    }
    let mean_px = all_px.iter().sum::<f64>() / all_px.len() as f64;
    let max_px = all_px.iter().copied().fold(0.0, f64::max);
    let mean_3d = all_3d.iter().sum::<f64>() / all_3d.len() as f64;
    println!(
        "all: {} corners, pixel error mean {mean_px:.3} max {max_px:.3} px; 3D error mean {:.2} mm",
        all_px.len(),
        mean_3d * 1e3
    );
    // The upper cameras see the top at about 73 degrees incidence: its corners are the worst.
    assert!(
        mean_px < 0.25 && max_px < 1.5,
        "pixel error mean {mean_px} max {max_px}"
    );
    let max_3d = all_3d.iter().copied().fold(0.0, f64::max);
    assert!(
        mean_3d < 0.003 && max_3d < 0.015,
        "3D error mean {mean_3d} m, max {max_3d} m"
    );
}
