//! Hard inputs: each gets a clear outcome (a typed error naming what is wrong, or a converged
//! answer), and no output ever holds a NaN or a reflection.

use glam::{DMat3, DQuat, DVec3};
use holorig_calib::icp::{Cloud, IcpConfig, point_to_plane};
use holorig_calib::joint::{self, JointConfig};
use holorig_calib::kabsch::fit;
use holorig_calib::ransac::{RansacConfig, ransac};
use holorig_calib::{CalibError, Observation, Pose, Problem, ProblemConfig, Status, kabsch};
use holorig_core::rng::Rng;
use holorig_sim::calib_target::{SyntheticConfig, generate, standard_rig};

fn pose(axis: DVec3, deg: f64, t: DVec3) -> Pose {
    Pose {
        rotation: DMat3::from_quat(DQuat::from_axis_angle(axis.normalize(), deg.to_radians())),
        translation_m: t,
    }
}

fn cloud(n: usize, seed: u64, spread: DVec3) -> Vec<DVec3> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            DVec3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            ) * spread
        })
        .collect()
}

fn assert_proper(p: &Pose) {
    assert!(p.rotation.is_finite() && p.translation_m.is_finite());
    assert!(
        (p.rotation.determinant() - 1.0).abs() < 1e-9,
        "det {}",
        p.rotation.determinant()
    );
}

#[test]
fn coplanar_points_give_the_right_rotation_never_a_reflection() {
    let t = pose(DVec3::new(1.0, 2.0, 0.5), 70.0, DVec3::new(0.3, -0.2, 1.0));
    let src = cloud(30, 1, DVec3::new(0.3, 0.2, 0.0));
    let dst: Vec<DVec3> = src.iter().map(|p| t.apply(*p)).collect();
    let f = fit(&src, &dst, None).expect("coplanar is enough for a rotation");
    assert_proper(&f.transform);
    assert!((f.transform.rotation - t.rotation).abs_diff_eq(DMat3::ZERO, 1e-9));
    assert!(f.rms_m < 1e-9);
}

#[test]
fn collinear_and_coincident_points_are_refused() {
    let src: Vec<DVec3> = (0..10)
        .map(|i| DVec3::new(i as f64 * 0.1, 0.0, 0.0))
        .collect();
    let dst = src.clone();
    assert!(matches!(
        fit(&src, &dst, None),
        Err(CalibError::Degenerate { .. })
    ));
    let same = vec![DVec3::ONE; 5];
    assert!(matches!(
        fit(&same, &same, None),
        Err(CalibError::Degenerate { .. })
    ));
}

#[test]
fn too_few_points_are_refused() {
    let pts = cloud(3, 2, DVec3::ONE);
    for n in 0..3 {
        assert_eq!(
            fit(&pts[..n], &pts[..n], None),
            Err(CalibError::TooFewCorrespondences { count: n, min: 3 })
        );
    }
    let f = fit(&pts, &pts, None).expect("three points fix a pose");
    assert_proper(&f.transform);
    assert!(f.transform.translation_m.length() < 1e-9);
}

#[test]
fn mirrored_point_sets_get_a_proper_rotation_and_a_large_residual() {
    let src = cloud(40, 3, DVec3::new(0.3, 0.2, 0.1));
    let dst: Vec<DVec3> = src.iter().map(|p| DVec3::new(-p.x, p.y, p.z)).collect();
    let f = fit(&src, &dst, None).expect("a best rotation exists");
    assert_proper(&f.transform);
    assert!(
        f.rms_m > 0.01,
        "a mirror cannot be fitted by a rotation: rms {}",
        f.rms_m
    );
}

fn rig_data() -> (Vec<Observation>, Vec<Pose>) {
    let (poses, depth) = standard_rig().expect("rig");
    let d = generate(&poses, &depth, &SyntheticConfig::default()).expect("data");
    (d.observations, d.truth)
}

#[test]
fn a_camera_without_overlap_is_named() {
    let (mut obs, _) = rig_data();
    // Camera 5 sees ids no other camera sees.
    for o in obs.iter_mut().filter(|o| o.camera == 5) {
        o.target_id += 1_000_000;
    }
    match Problem::new(&obs, &ProblemConfig::new(8)) {
        Err(CalibError::Disconnected {
            unreachable,
            best_links,
            ..
        }) => {
            assert_eq!(unreachable, vec![5]);
            assert_eq!(best_links[0].0, 5);
            assert_eq!(best_links[0].2, 0);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_camera_seeing_too_few_corners_is_named() {
    let (obs, _) = rig_data();
    let mut kept = 0;
    let obs: Vec<Observation> = obs
        .into_iter()
        .filter(|o| {
            o.camera != 2 || {
                kept += 1;
                kept <= 4
            }
        })
        .collect();
    assert_eq!(
        Problem::new(&obs, &ProblemConfig::new(8)),
        Err(CalibError::TooFewPoints {
            camera: 2,
            count: 4,
            min: 6
        })
    );
}

#[test]
fn non_finite_input_names_camera_and_index() {
    let (mut obs, _) = rig_data();
    let i = obs.iter().position(|o| o.camera == 3).expect("camera 3") + 7;
    let camera = obs[i].camera;
    obs[i].point_m.y = f64::NAN;
    assert_eq!(
        Problem::new(&obs, &ProblemConfig::new(8)),
        Err(CalibError::NonFinite { camera, index: i })
    );
    obs[i].point_m.y = 0.0;
    obs[i].weight = f64::INFINITY;
    assert_eq!(
        Problem::new(&obs, &ProblemConfig::new(8)),
        Err(CalibError::NonFinite { camera, index: i })
    );
    let pairs = vec![(DVec3::ZERO, DVec3::NAN); 10];
    assert!(matches!(
        ransac(&pairs, &RansacConfig::default()),
        Err(CalibError::NonFinite { index: 0, .. })
    ));
}

#[test]
fn joint_from_ninety_degrees_and_a_metre_off_converges_to_the_truth() {
    let (obs, truth) = rig_data();
    let p = Problem::new(&obs, &ProblemConfig::new(8)).expect("problem");
    let good = kabsch::chain(&p).expect("chain").poses;
    let bad: Vec<Pose> = good
        .iter()
        .enumerate()
        .map(|(c, g)| {
            if c == 0 {
                *g
            } else {
                pose(DVec3::Z, 90.0, DVec3::new(1.0, 0.0, 0.0)).compose(g)
            }
        })
        .collect();
    // The corners pin every pose: Gauss-Newton from this far off still finds the truth (22
    // iterations at the time of writing), to within the corner noise.
    let s = joint::refine(&p, &bad, &JointConfig::default()).expect("converges");
    assert_eq!(s.status, Status::Converged, "{} iterations", s.iterations);
    s.poses.iter().for_each(assert_proper);
    let errs = holorig_calib::eval::pose_errors(&s.poses, &truth, 0);
    assert!(
        errs.iter()
            .all(|e| e.rotation_deg < 0.2 && e.translation_mm < 5.0),
        "{errs:?}"
    );
}

/// A box's surface sampled with normals, in a camera frame given by `cam_to_world`.
fn box_cloud(cam_to_world: &Pose, seed: u64) -> Cloud {
    let mut rng = Rng::new(seed);
    let half = DVec3::new(0.3, 0.25, 0.2);
    let to_cam = cam_to_world.inverse();
    let mut c = Cloud::default();
    for _ in 0..6000 {
        let axis = (rng.uniform() * 3.0) as usize % 3;
        let sign = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
        let mut p = DVec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ) * half;
        p[axis] = sign * half[axis];
        let mut n = DVec3::ZERO;
        n[axis] = sign;
        c.points_m.push(to_cam.apply(p + DVec3::new(0.0, 0.0, 2.0)));
        c.normals.push(to_cam.apply_vector(n));
    }
    c
}

#[test]
fn icp_converges_from_a_few_degrees_and_centimetres() {
    let cam_a = pose(DVec3::Y, 20.0, DVec3::new(0.2, 0.0, 0.0));
    let cam_b = pose(DVec3::Y, -25.0, DVec3::new(-0.3, 0.05, 0.1));
    let (a, b) = (box_cloud(&cam_a, 1), box_cloud(&cam_b, 2));
    let truth = cam_b.inverse().compose(&cam_a); // a -> b
    // 3 degrees about the box's centre in b's frame, then 2 cm off.
    let centre = Pose {
        rotation: DMat3::IDENTITY,
        translation_m: cam_b.inverse().apply(DVec3::new(0.0, 0.0, 2.0)),
    };
    let turn = centre
        .compose(&pose(DVec3::new(1.0, 1.0, 0.0), 3.0, DVec3::ZERO))
        .compose(&centre.inverse());
    let start = pose(DVec3::X, 0.0, DVec3::new(0.012, -0.01, 0.012))
        .compose(&turn)
        .compose(&truth);
    let (got, s) = point_to_plane(&a, &b, &start, &IcpConfig::default()).expect("icp");
    assert_proper(&got);
    assert!(
        (got.translation_m - truth.translation_m).length() < 2e-3,
        "{s:?}"
    );
    assert!(
        (got.rotation - truth.rotation).abs_diff_eq(DMat3::ZERO, 2e-3),
        "{s:?}"
    );
}

#[test]
fn icp_from_far_off_says_it_did_not_converge() {
    let cam = pose(DVec3::Y, 10.0, DVec3::ZERO);
    let (a, b) = (box_cloud(&cam, 3), box_cloud(&cam, 4));
    let start = pose(DVec3::X, 90.0, DVec3::new(1.0, 0.0, 0.0));
    let r = point_to_plane(&a, &b, &start, &IcpConfig::default());
    assert!(
        matches!(r, Err(CalibError::NotConverged { solver: "icp", .. })),
        "{r:?}"
    );
}

#[test]
fn ransac_recovers_the_pose_with_half_the_matches_wrong() {
    let t = pose(DVec3::new(0.2, 1.0, -0.3), 40.0, DVec3::new(0.5, -0.1, 0.3));
    let mut rng = Rng::new(9);
    let src = cloud(200, 5, DVec3::new(0.5, 0.4, 0.3));
    let pairs: Vec<(DVec3, DVec3)> = src
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let noise = DVec3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.002;
            let q = if i % 2 == 0 {
                t.apply(*p) + noise
            } else {
                cloud(1, 100 + i as u64, DVec3::ONE)[0]
            };
            (*p, q)
        })
        .collect();
    let f = ransac(&pairs, &RansacConfig::default()).expect("ransac");
    assert_proper(&f.transform);
    assert!((f.transform.translation_m - t.translation_m).length() < 3e-3);
    assert!((f.transform.rotation - t.rotation).abs_diff_eq(DMat3::ZERO, 5e-3));
    let wrong = f.inliers.iter().filter(|&&i| i % 2 == 1).count();
    assert!(
        f.inliers.len() >= 90 && wrong <= 2,
        "{} inliers, {wrong} wrong",
        f.inliers.len()
    );
}
