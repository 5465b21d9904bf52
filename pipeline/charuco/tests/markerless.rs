//! The paper's markerless start on the standard sim rig: a box with random multi-scale texture,
//! ORB matches between neighbouring cameras lifted to 3D, RANSAC: the relative pose of each
//! neighbouring pair comes out near the truth.

use holorig_calib::ransac::RansacConfig;
use holorig_charuco::features::{OrbConfig, View};
use holorig_charuco::markerless::pair_poses;
use holorig_charuco::{DepthLifter, GreyImage};
use holorig_core::capture::Capture;
use holorig_sim::rig::load_default_calibration;
use holorig_sim::{Pacing, RigConfig, Scene, SimRig};
use holorig_sim_target::markerless_scene_box;

fn angle_deg(r: glam::DMat3) -> f64 {
    ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

#[test]
fn neighbouring_cameras_get_their_relative_pose_from_colour_features_alone() {
    let config = RigConfig {
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    };
    let scene = Scene::calibration_room(markerless_scene_box().expect("box"));
    let raw = load_default_calibration().expect("calibration");
    let rig = SimRig::new(config, scene, &raw).expect("rig");
    let lifter = DepthLifter::new(&rig.calibration);
    // Cameras 0 and 4 stand one above the other; 0 and 1 are 90 degrees apart on the lower ring.
    let cams = [0usize, 1, 4];
    let rendered: Vec<(GreyImage, _)> = cams
        .iter()
        .map(|&i| {
            let mut cap = Capture::default();
            rig.device(i).render(0, &mut cap);
            let grey = GreyImage::from_color(cap.color.as_ref().expect("colour"));
            (grey, lifter.prepare(&cap.depth))
        })
        .collect();
    let view = |k: usize| View {
        image: &rendered[k].0,
        depth: &rendered[k].1,
        lifter: &lifter,
    };
    // Many features at a low FAST threshold find the soft blobs; the 30-90 degree viewpoint
    // changes blur descriptors, so the ratio and distance limits are looser than the default,
    // with cross-checking and RANSAC to remove what that lets through.
    let orb = OrbConfig {
        features: 12000,
        fast_threshold: 8,
        max_distance: 70.0,
        max_ratio: 0.85,
        ..OrbConfig::default()
    };
    // Camera 0 is in both pairs: its features are detected once.
    let views: Vec<View> = (0..cams.len()).map(view).collect();
    let fits =
        pair_poses(&views, &[(0, 2), (0, 1)], &orb, &RansacConfig::default()).expect("pair poses");
    assert_eq!(fits.len(), 2, "both pairs have a consensus");
    for p in &fits {
        let (a, b) = (cams[p.a], cams[p.b]);
        let truth = rig.cameras[a]
            .depth_to_world
            .inverse()
            .compose(&rig.cameras[b].depth_to_world);
        let rot = angle_deg(p.b_to_a.rotation.transpose() * truth.rotation);
        let trans = (p.b_to_a.translation_m - truth.translation_m).length();
        println!(
            "cameras {a}-{b}: {} lifted matches, {} inliers, {rot:.3} deg, {:.1} mm",
            p.matches,
            p.inliers,
            trans * 1e3
        );
        assert!(p.inliers >= 20, "cameras {a}-{b}: {} inliers", p.inliers);
        assert!(
            rot < 2.0 && trans < 0.03,
            "cameras {a}-{b}: {rot} deg, {trans} m"
        );
    }
}
