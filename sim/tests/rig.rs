//! The synthetic rig: determinism and geometric ground truth.

use glam::DVec3;
use holorig_core::capture::Capture;
use holorig_core::source::RgbdSource;
use holorig_sim::noise::DepthNoise;
use holorig_sim::scene::{ID_FLOOR, ID_NONE, ID_OBJECT};
use holorig_sim::{Pacing, RigConfig, SimRig};
use std::time::Duration;

fn config(noise: DepthNoise) -> RigConfig {
    RigConfig {
        noise,
        pacing: Pacing::AsFastAsPossible,
        seed: 42,
        ..RigConfig::default()
    }
}

fn capture(rig: &SimRig, cam: usize, frames: u64) -> Vec<Capture> {
    let mut dev = rig.device(cam);
    dev.start().expect("start");
    (0..frames)
        .map(|_| {
            let mut c = Capture::default();
            dev.next_capture(Duration::from_secs(1), &mut c)
                .expect("capture");
            c
        })
        .collect()
}

#[test]
fn same_seed_gives_the_same_bytes() {
    let a = SimRig::standard(config(DepthNoise::kinect())).expect("rig");
    let b = SimRig::standard(config(DepthNoise::kinect())).expect("rig");
    for cam in [0, 5] {
        let fa = capture(&a, cam, 2);
        let fb = capture(&b, cam, 2);
        for (x, y) in fa.iter().zip(&fb) {
            assert_eq!(x.depth, y.depth);
            assert_eq!(x.color, y.color);
            assert_eq!(x.device_timestamp_us, y.device_timestamp_us);
        }
        assert_ne!(
            fa[0].depth, fa[1].depth,
            "the scene moves and the noise is fresh"
        );
    }
    let c = SimRig::standard(RigConfig {
        seed: 43,
        ..config(DepthNoise::kinect())
    })
    .expect("rig");
    assert_ne!(
        capture(&c, 0, 1)[0].depth,
        capture(&a, 0, 1)[0].depth,
        "another seed, other noise"
    );
}

#[test]
fn the_rig_matches_the_paper_layout_and_sees_the_object() {
    let rig = SimRig::standard(config(DepthNoise::none())).expect("rig");
    assert_eq!(rig.cameras.len(), 8);
    let heights: Vec<f64> = rig
        .cameras
        .iter()
        .map(|c| c.depth_to_world.translation_m.z)
        .collect();
    assert_eq!(
        heights.iter().filter(|h| (**h - 0.7).abs() < 1e-12).count(),
        4
    );
    assert_eq!(
        heights.iter().filter(|h| (**h - 1.7).abs() < 1e-12).count(),
        4
    );
    for (i, cam) in rig.cameras.iter().enumerate() {
        // Each camera's optical axis passes through the aim point.
        let axis = cam.depth_to_world.apply_vector(DVec3::Z);
        let to_target = (DVec3::new(0.0, 0.0, 0.9) - cam.depth_to_world.translation_m).normalize();
        assert!(
            axis.dot(to_target) > 1.0 - 1e-12,
            "camera {i} aims at the object"
        );
        assert_eq!(cam.sync_delay_us, 160 * i as u64);
        let gt = rig.device(i).ground_truth(0);
        let object = gt.ids.iter().filter(|&&id| id == ID_OBJECT).count();
        let floor = gt.ids.iter().filter(|&&id| id == ID_FLOOR).count();
        assert!(object > 15_000, "camera {i} sees the person ({object} px)");
        assert!(floor > 10_000, "camera {i} sees the floor ({floor} px)");
    }
}

#[test]
fn timestamps_are_30_fps_with_jitter_and_staggered_delays() {
    let rig = SimRig::standard(config(DepthNoise::none())).expect("rig");
    let devs = rig.devices();
    for (i, d) in devs.iter().enumerate() {
        let truth = d.truth();
        for n in 0..50u64 {
            let ts = d.device_timestamp_us(n) as f64;
            let ideal = truth.clock_offset_us as f64
                + (n as f64 * 1e6 / 30.0 + truth.sync_delay_us as f64)
                    * (1.0 + truth.clock_drift_ppm * 1e-6);
            assert!(
                (ts - ideal).abs() < 200.0,
                "camera {i} frame {n}: {ts} vs {ideal}"
            );
        }
        // Subtracting the grouping offset lines all devices up within drift and jitter.
        let t = d.device_timestamp_us(30) as i64 - truth.grouping_offset_us();
        assert!((t - 1_000_000).abs() < 300, "camera {i}: {t}");
    }
}

#[test]
fn unprojecting_noise_free_depth_recovers_ground_truth_points() {
    let rig = SimRig::standard(config(DepthNoise::none())).expect("rig");
    for cam in [0usize, 3, 6] {
        let mut dev = rig.device(cam);
        let mut c = Capture::default();
        dev.render(0, &mut c);
        let gt = dev.ground_truth(0);
        let k = rig.calibration.depth.intrinsics;
        let to_world = rig.cameras[cam].depth_to_world;
        let (mut worst_along, mut worst_raw, mut n) = (0.0f64, 0.0f64, 0usize);
        for v in 0..k.height {
            for u in 0..k.width {
                let i = (v * k.width + u) as usize;
                let d = c.depth.data_mm[i];
                if d == 0 {
                    continue;
                }
                assert_ne!(gt.ids[i], ID_NONE, "a valid depth pixel saw something");
                let z = d as f64 / 1000.0;
                let p = to_world.apply(
                    k.unproject_depth([u as f64, v as f64], z)
                        .expect("valid pixel"),
                );
                let truth = gt.points_world[i];
                // The u16 mm quantisation moves the point along its ray: take that out, and
                // what is left is the camera model and ray casting alone.
                let origin = to_world.translation_m;
                let on_ray = origin + (truth - origin) * (z / gt.depth_m[i]);
                worst_along = worst_along.max((p - on_ray).length());
                let ray_len = (truth - origin).length() / gt.depth_m[i];
                worst_raw = worst_raw.max((p - truth).length() - 0.0005 * ray_len);
                n += 1;
            }
        }
        assert!(n > 100_000, "camera {cam}: {n} valid pixels");
        assert!(
            worst_along < 2e-6,
            "camera {cam}: {:.3} um off the ray",
            worst_along * 1e6
        );
        assert!(
            worst_raw < 2e-6,
            "camera {cam}: beyond quantisation by {:.3} um",
            worst_raw * 1e6
        );
    }
}

#[test]
fn a_mesh_read_from_ply_stands_in_for_the_person() {
    use holorig_core::ply::read_ply_file;
    use holorig_sim::geometry::Ray;
    use holorig_sim::scene::{Motion, Scene};
    // A 0.4 m cube as an ASCII PLY mesh with per-vertex colour.
    let dir = holorig_core::scratch::ScratchDir::new("sim-ply").expect("dir");
    let path = dir.join("cube.ply");
    let mut text = String::from(
        "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 6\n\
         property list uchar int vertex_indices\nend_header\n",
    );
    for i in 0..8 {
        let (x, y, z) = (
            (i & 1) as f32 * 0.4,
            ((i >> 1) & 1) as f32 * 0.4,
            ((i >> 2) & 1) as f32 * 0.4,
        );
        text.push_str(&format!("{x} {y} {z} 200 40 40\n"));
    }
    for f in [
        "4 0 2 3 1",
        "4 4 5 7 6",
        "4 0 1 5 4",
        "4 2 6 7 3",
        "4 0 4 6 2",
        "4 1 3 7 5",
    ] {
        text.push_str(f);
        text.push('\n');
    }
    std::fs::write(&path, text).expect("write");
    let data = read_ply_file(&path).expect("ply");
    let scene = Scene::from_ply(&data, 1.0, Motion::still(0.0));
    let pose = scene.object_pose(0.0);
    let inv = pose.inverse();
    // Stood on the floor and centred: the top face is at 0.4 m above the origin.
    let hit = scene
        .cast(
            &Ray {
                origin: DVec3::new(0.05, -0.05, 2.0),
                dir: -DVec3::Z,
            },
            &pose,
            &inv,
        )
        .expect("hit");
    assert_eq!(hit.id, ID_OBJECT);
    assert!(
        (hit.point.z - 0.4).abs() < 1e-6,
        "top at {} (f32 vertices)",
        hit.point.z
    );
    assert!(
        hit.albedo[0] > 0.5 && hit.albedo[1] < 0.1,
        "vertex colour: {:?}",
        hit.albedo
    );
    let miss = scene
        .cast(
            &Ray {
                origin: DVec3::new(0.5, 0.5, 2.0),
                dir: -DVec3::Z,
            },
            &pose,
            &inv,
        )
        .expect("floor");
    assert_eq!(miss.id, ID_FLOOR);
}
