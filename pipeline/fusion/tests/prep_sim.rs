//! Preprocessing on the synthetic rig, scored against its ground truth, and the stress cases.

mod common;

use glam::{DVec3, Vec3};
use holorig_core::camera::{CameraCalibration, DeviceCalibration, Intrinsics};
use holorig_core::capture::{Capture, ColorImage, DepthImage};
use holorig_core::transform::RigidTransform;
use holorig_fusion::prep::colour::{ColourProjector, LANES};
use holorig_fusion::prep::illumination::{self, seam_levels};
use holorig_fusion::prep::{
    ColourSource, CorrespondenceFinder, IlluminationConfig, Pixels, PrepConfig, Preprocessor,
    WorldBox, camera_view,
};
use holorig_fusion::{CameraFrame, CameraModel, FrameIssue, Status};

/// No NaN or infinity in the kept points, normals and colours (colours are bytes: checked by
/// type), and every kept point in front of the camera.
fn assert_finite(frame: &CameraFrame) {
    for (i, s) in frame.status.iter().enumerate() {
        if *s == Status::Kept {
            assert!(
                frame.points[i].is_finite() && frame.points[i].z > 0.0,
                "pixel {i}"
            );
            assert!(frame.normals[i].is_finite(), "pixel {i}");
        }
    }
}

#[test]
fn every_step_removes_what_it_should_and_keeps_the_person() {
    let rig = common::rig();
    let models = common::models(&rig);
    // One camera of each ring.
    let mut all = common::Score::default();
    let mut floor_only = common::Score::default();
    for k in [0, 5] {
        let bg = common::background(&rig, k, 3);
        let (capture, gt) = common::live(&rig, k, 0);
        let mut prep = Preprocessor::new(k);
        prep.set_background(Some(bg));
        let mut frame = CameraFrame::default();
        let cfg = PrepConfig::default();
        let report = *prep.run(&models[k], &capture, &cfg, &mut frame);
        assert_finite(&frame);
        assert!(frame.issues.is_empty(), "{:?}", frame.issues);
        let plane = prep.floor().expect("floor fitted from the background");
        assert!(plane.normal.dot(Vec3::Z) > 0.9999 && plane.offset_m.abs() < 0.005);
        all.add(&frame, &gt);
        assert!(report.colour.sampled > report.counts.get(Status::Kept) * 9 / 10);

        // The floor step alone (no background model) must clear the floor too.
        let floor_cfg = PrepConfig {
            background: holorig_fusion::prep::BackgroundConfig {
                enabled: false,
                ..Default::default()
            },
            ..PrepConfig::default()
        };
        prep.run(&models[k], &capture, &floor_cfg, &mut frame);
        assert_finite(&frame);
        floor_only.add(&frame, &gt);
    }
    let msg = all.describe();
    assert!(all.background_removed() >= 0.99, "{msg}");
    assert!(all.good_removed() <= 0.02, "{msg}");
    for s in [
        Status::Background,
        Status::Floor,
        Status::Flying,
        Status::Outlier,
    ] {
        assert!(all.good_removed_by(s) <= 0.01, "{s:?}: {msg}");
    }
    // Grossly wrong depths (the sim's flying pixels) that reached the flying step.
    let caught = all.flying_caught_by(Status::Flying, true);
    let with_outliers = caught + all.flying_caught_by(Status::Outlier, true);
    assert!(caught >= 0.5 && with_outliers >= 0.85, "{msg}");

    let floor_msg = floor_only.describe();
    // Floor pixels only: the lower camera sees some ceiling within 2 m, which is not floor.
    let floor_px = floor_only.floor_status.iter().sum::<usize>();
    let removed_as_floor = floor_only.floor_status[Status::Floor as usize];
    assert!(floor_px > 5_000, "{floor_px} floor pixels");
    assert!(
        removed_as_floor as f64 >= 0.99 * floor_px as f64,
        "{removed_as_floor} of {floor_px}: {floor_msg}"
    );
    assert!(
        floor_only.good_removed_by(Status::Floor) <= 0.02,
        "{floor_msg}"
    );
}

#[test]
fn the_f32_colour_projection_agrees_with_the_f64_model() {
    let rig = common::rig();
    let models = common::models(&rig);
    let m = &models[3];
    let proj = ColourProjector::new(m);
    let (mut worst, mut count) = (0.0f64, 0);
    for v in (0..m.height).step_by(5) {
        for u in (0..m.width).step_by(5) {
            let [x, y] = m.rays[v * m.width + u];
            if x.is_nan() {
                continue;
            }
            for z in [0.3f32, 0.8, 1.5, 3.0] {
                let p = Vec3::new(x * z, y * z, z);
                let pc = m
                    .depth_to_color
                    .apply(DVec3::new(p.x as f64, p.y as f64, p.z as f64));
                match (proj.project(p), m.color.project_to_image(pc)) {
                    (Some([pu, pv, pz]), Some([qu, qv])) => {
                        worst = worst.max((pu as f64 - qu).hypot(pv as f64 - qv));
                        assert!((pz as f64 - pc.z).abs() < 1e-5);
                        count += 1;
                    }
                    (None, None) => {}
                    // Only right at the image edge may the two disagree about inside.
                    (a, b) => {
                        let uv = a.map(|a| [a[0] as f64, a[1] as f64]).or(b).expect("one");
                        let w = m.color.width as f64 - 0.5;
                        let h = m.color.height as f64 - 0.5;
                        let edge = [uv[0] + 0.5, uv[1] + 0.5, w - uv[0], h - uv[1]];
                        assert!(edge.iter().any(|e| e.abs() < 1e-3), "{a:?} vs {b:?}");
                    }
                }
            }
        }
    }
    assert!(count > 20_000, "{count} points compared");
    assert!(worst < 0.05, "worst f32 error {worst} px");
}

#[test]
fn the_projection_by_lanes_equals_the_one_by_point() {
    let rig = common::rig();
    let models = common::models(&rig);
    let proj = ColourProjector::new(&models[5]);
    // Points over the view and beyond it, behind the camera, at the origin, far off axis
    // (beyond the metric radius) and not finite.
    let mut points = Vec::new();
    for x in [-3.0f32, -0.9, -0.31, 0.0, 0.02, 0.5, 1.7] {
        for y in [-2.0f32, -0.4, 0.0, 0.13, 0.77] {
            for z in [-1.0f32, 0.0, 0.05, 0.4, 1.2, 2.5, 40.0] {
                points.push(Vec3::new(x * z.abs().max(0.1), y, z));
            }
        }
    }
    points.extend([
        Vec3::NAN,
        Vec3::new(0.1, f32::NAN, 1.0),
        Vec3::new(0.0, 0.0, f32::INFINITY),
    ]);
    let mut inside = 0;
    for chunk in points.chunks(LANES) {
        let mut p = [[0.0f32; LANES]; 3];
        for (k, q) in chunk.iter().enumerate() {
            (p[0][k], p[1][k], p[2][k]) = (q.x, q.y, q.z);
        }
        let lanes = proj.project_lanes(&p);
        for (k, q) in chunk.iter().enumerate() {
            let by_lane = lanes.inside[k].then(|| [lanes.u[k], lanes.v[k], lanes.z[k]]);
            let by_point = proj.project(*q);
            // Bit for bit: the colour step's results must not depend on the path.
            assert_eq!(
                by_lane.map(|a| a.map(f32::to_bits)),
                by_point.map(|a| a.map(f32::to_bits)),
                "{q}"
            );
            if !q.is_finite() || q.z <= 0.0 {
                assert_eq!(by_point, None, "{q} is behind the camera or not finite");
            }
            inside += usize::from(by_point.is_some());
        }
    }
    assert!(
        inside > 20 && inside < points.len() / 2,
        "{inside} of {}",
        points.len()
    );
}

/// A depth camera and a colour camera 32 mm to its right (both pinhole, 200 x 160).
fn pinhole_pair() -> CameraModel {
    let k = Intrinsics::pinhole(200, 160, 150.0, 150.0, 99.5, 79.5);
    let cal = DeviceCalibration {
        depth: CameraCalibration { intrinsics: k },
        color: CameraCalibration { intrinsics: k },
        // Depth-frame points move 32 mm left in the colour frame: the colour camera is at
        // x = +0.032 m.
        depth_to_color: RigidTransform {
            rotation: glam::DMat3::IDENTITY,
            translation_m: DVec3::new(-0.032, 0.0, 0.0),
        },
    };
    CameraModel::new(&cal, &RigidTransform::IDENTITY)
}

#[test]
fn points_hidden_from_the_colour_camera_do_not_take_the_occluders_colour() {
    let m = pinhole_pair();
    let (w, h) = (m.width, m.height);
    // A near square (x, y in [-0.1, 0.1] at 1 m) in front of a wall at 2 m.
    let in_square = |x: f64, y: f64| x.abs() <= 0.1 && y.abs() <= 0.1;
    let mut depth = DepthImage::new(w as u32, h as u32);
    for v in 0..h {
        for u in 0..w {
            let [x, y] = m.rays[v * w + u];
            depth.data_mm[v * w + u] = if in_square(x as f64, y as f64) {
                1000
            } else {
                2000
            };
        }
    }
    // What the colour camera sees: red on the square, blue on the wall.
    let mut color = ColorImage::new(w as u32, h as u32);
    let c_centre = DVec3::new(0.032, 0.0, 0.0);
    for v in 0..h {
        for u in 0..w {
            let xy = m.color.unproject([u as f64, v as f64]).expect("pinhole");
            let dir = DVec3::new(xy[0], xy[1], 1.0);
            let on_square = c_centre + dir * 1.0;
            let bgra = if in_square(on_square.x, on_square.y) {
                [0, 0, 220, 255]
            } else {
                [220, 0, 0, 255]
            };
            color.bgra[4 * (v * w + u)..4 * (v * w + u) + 4].copy_from_slice(&bgra);
        }
    }
    let capture = Capture {
        depth,
        color: Some(color),
        ..Capture::default()
    };
    let cfg = PrepConfig {
        flying: holorig_fusion::prep::FlyingConfig {
            enabled: false,
            ..Default::default()
        },
        floor: holorig_fusion::prep::FloorConfig {
            enabled: false,
            ..Default::default()
        },
        range_m: (0.1, 3.0),
        ..PrepConfig::default()
    };
    let mut prep = Preprocessor::new(0);
    let mut frame = CameraFrame::default();
    let report = *prep.run(&m, &capture, &cfg, &mut frame);
    assert_finite(&frame);
    let (mut wall_red, mut wall_hidden, mut square_red, mut square) = (0, 0, 0, 0);
    for i in 0..frame.len() {
        if frame.status[i] != Status::Kept {
            continue;
        }
        let c = frame.colors[i];
        let red = c[0] > 150 && c[2] < 50;
        if frame.points[i].z < 1.5 {
            square += 1;
            square_red += red as usize;
        } else {
            wall_red += red as usize;
            wall_hidden += (prep.colour_sources()[i] != ColourSource::Sampled) as usize;
        }
    }
    // The colour camera's shadow of the square on the wall: 32 mm at 2 m, about 2.4 pixels
    // wide on the depth grid, by the square's 30 rows.
    assert!(report.colour.occluded >= 60, "{:?}", report.colour);
    assert_eq!(wall_red, 0, "wall points took the occluder's colour");
    assert!(wall_hidden >= 60);
    assert!(square_red >= square * 95 / 100, "{square_red} of {square}");
    assert_eq!(
        report.colour.grey, 0,
        "hidden wall points take the wall's colour"
    );

    // Next frame, the wall the colour camera saw is gone (no depth) and only its hidden
    // strip is left: the strip has no visible neighbour on its surface now, so it goes grey.
    // The sources of the pixels that were sampled last frame are stale, not cleared (the
    // preprocessor does not clear the grid each frame): they must not be used.
    let mut second = capture.clone();
    let mut hidden = 0;
    for i in 0..frame.len() {
        let wall = frame.points[i].z > 1.5;
        if frame.status[i] == Status::Kept && wall {
            if prep.colour_sources()[i] == ColourSource::Sampled {
                second.depth.data_mm[i] = 0;
            } else {
                hidden += 1;
            }
        }
    }
    let report = *prep.run(&m, &second, &cfg, &mut frame);
    let mut grey_wall = 0;
    for i in 0..frame.len() {
        if frame.status[i] == Status::Kept && frame.points[i].z > 1.5 {
            assert_eq!(frame.colors[i], holorig_fusion::frame::GREY, "pixel {i}");
            assert_eq!(prep.colour_sources()[i], ColourSource::Grey, "pixel {i}");
            grey_wall += 1;
        }
    }
    assert!(
        hidden >= 60 && grey_wall >= hidden * 9 / 10,
        "{grey_wall} of {hidden}"
    );
    assert_eq!(report.colour.grey, grey_wall, "{:?}", report.colour);
}

#[test]
fn illumination_compensation_closes_the_seams() {
    let rig = common::rig();
    let models = common::models(&rig);
    let cfg = PrepConfig {
        // The box removes the room instead of background models (fewer renders).
        bounds: Some(WorldBox {
            min_m: Vec3::new(-0.7, -0.7, 0.03),
            max_m: Vec3::new(0.7, 0.7, 2.1),
        }),
        ..PrepConfig::default()
    };
    let n = models.len();
    let mut preps: Vec<Preprocessor> = (0..n).map(Preprocessor::new).collect();
    let mut frames = vec![CameraFrame::default(); n];
    for k in 0..n {
        let (capture, _) = common::live(&rig, k, 0);
        preps[k].run(&models[k], &capture, &cfg, &mut frames[k]);
        assert!(frames[k].counts().get(Status::Kept) > 20_000);
    }
    let icfg = IlluminationConfig::default();
    let views: Vec<_> = (0..n)
        .map(|k| camera_view(&models[k], &frames[k], Some(preps[k].colour_sources())))
        .collect();
    let mut corr = Vec::new();
    CorrespondenceFinder::default().collect(views.iter().copied(), &icfg, &mut corr);
    assert!(corr.len() > 5_000, "{} correspondences", corr.len());
    let gains = illumination::solve(&corr, n, &icfg);
    let (before, after) = (seam_levels(&corr, None), seam_levels(&corr, Some(&gains)));
    assert!(after < 0.6 * before, "seam {before} -> {after} levels");
    // Against the truth: camera k's corrected colours should map onto the reference's
    // (camera 0), over the levels the scene shows.
    let (err_before, err_after) = common::colour_error_vs_reference(&rig, &gains);
    assert!(
        err_after < 0.4 * err_before && err_after < 3.0,
        "colour error vs the reference camera {err_before:.2} -> {err_after:.2} levels"
    );
    for (k, f) in frames.iter_mut().enumerate() {
        illumination::apply(&gains[k], f, Pixels::All);
    }
}

/// A capture for the rig's camera model with every depth pixel set to `mm`.
fn flat_capture(rig: &holorig_sim::SimRig, mm: u16, color: Option<ColorImage>) -> Capture {
    let k = rig.calibration.depth.intrinsics;
    let mut depth = DepthImage::new(k.width, k.height);
    depth.data_mm.fill(mm);
    Capture {
        depth,
        color,
        ..Capture::default()
    }
}

#[test]
fn stress_frames_give_counted_statuses_and_issues_without_nan() {
    let rig = common::rig();
    let models = common::models(&rig);
    let m = &models[0];
    let ck = rig.calibration.color.intrinsics;
    let good_colour = || Some(ColorImage::new(ck.width, ck.height));
    let cfg = PrepConfig::default();
    let mut prep = Preprocessor::new(0);
    let mut frame = CameraFrame::default();
    let n = m.width * m.height;

    // All-zero depth.
    let r = *prep.run(m, &flat_capture(&rig, 0, good_colour()), &cfg, &mut frame);
    assert_eq!(frame.issues, vec![FrameIssue::NoValidDepth]);
    assert_eq!(r.counts.get(Status::NoDepth), n);
    assert_finite(&frame);

    // Saturated depth.
    let r = *prep.run(
        m,
        &flat_capture(&rig, u16::MAX, good_colour()),
        &cfg,
        &mut frame,
    );
    assert_eq!(frame.issues, vec![FrameIssue::AllSaturated]);
    assert_eq!(
        r.counts.get(Status::Saturated) + r.counts.get(Status::InvalidRay),
        n
    );

    // A camera with no valid pixel in range (everything at 3 m).
    let r = *prep.run(
        m,
        &flat_capture(&rig, 3000, good_colour()),
        &cfg,
        &mut frame,
    );
    assert_eq!(r.counts.get(Status::Kept), 0);
    assert!(r.counts.get(Status::OutOfRange) > n / 2);
    assert!(frame.issues.is_empty(), "{:?}", frame.issues);

    // A wall at 1.5 m without colour, and with colour of the wrong size.
    let r = *prep.run(m, &flat_capture(&rig, 1500, None), &cfg, &mut frame);
    assert_eq!(frame.issues, vec![FrameIssue::ColorMissing]);
    assert!(r.counts.get(Status::Kept) > n / 2);
    assert_eq!(r.colour.grey, r.counts.get(Status::Kept));
    assert!(
        frame
            .colors
            .iter()
            .zip(&frame.status)
            .all(|(c, s)| *s != Status::Kept || *c == holorig_fusion::frame::GREY)
    );
    assert_finite(&frame);
    let small = Some(ColorImage::new(64, 48));
    let r = *prep.run(m, &flat_capture(&rig, 1500, small), &cfg, &mut frame);
    assert_eq!(frame.issues, vec![FrameIssue::ColorSizeMismatch]);
    assert_eq!(r.colour.grey, r.counts.get(Status::Kept));

    // A checkerboard of 1.0 m and 1.6 m: every pixel is a flying pixel.
    let mut cap = flat_capture(&rig, 0, good_colour());
    for (i, d) in cap.depth.data_mm.iter_mut().enumerate() {
        let (u, v) = (i % m.width, i / m.width);
        *d = if (u + v) % 2 == 0 { 1000 } else { 1600 };
    }
    let r = *prep.run(m, &cap, &cfg, &mut frame);
    assert!(
        frame.issues.contains(&FrameIssue::MostlyFlying),
        "{:?}",
        frame.issues
    );
    let valid = n - r.counts.get(Status::InvalidRay);
    assert!(
        r.counts.get(Status::Flying) as f64 > 0.95 * valid as f64,
        "{:?}",
        r.counts
    );
    assert_finite(&frame);

    // A depth image of the wrong size.
    let mut cap = flat_capture(&rig, 1500, good_colour());
    cap.depth = DepthImage::new(320, 288);
    cap.depth.data_mm.fill(1500);
    let r = *prep.run(m, &cap, &cfg, &mut frame);
    assert!(frame.issues.contains(&FrameIssue::DepthSizeMismatch));
    assert_eq!(r.counts.get(Status::Kept), 0);
}

/// A camera's calibrated depth correction takes its systematic error out as the depth is
/// unprojected: on a rig whose every device reads `z * (1 + scale) + offset` (large biases,
/// no other noise), the corrected points land on the sim's true surface within the depth's
/// millimetre rounding, where the uncorrected ones are off by the bias.
#[test]
fn a_depth_correction_puts_a_biased_cameras_points_on_the_true_surface() {
    let noise = holorig_sim::DepthNoise {
        device_bias_max_m: 0.02,
        device_scale_error_max: 0.01,
        ..holorig_sim::DepthNoise::none()
    };
    let rig = holorig_sim::SimRig::standard(holorig_sim::RigConfig {
        pacing: holorig_sim::Pacing::AsFastAsPossible,
        noise,
        color_resolution: None,
        ..holorig_sim::RigConfig::default()
    })
    .expect("the default calibration ships with the project");
    let mut frame = CameraFrame::default();
    for k in [0, 3, 6] {
        let (capture, gt) = common::live(&rig, k, 0);
        let bias = rig.cameras[k].bias;
        let correction = holorig_core::camera::DepthCorrection {
            offset_m: bias.offset_m,
            scale: bias.scale,
        };
        let plain = CameraModel::new(&rig.calibration, &rig.cameras[k].depth_to_world);
        let corrected = plain.clone().with_depth_correction(correction);
        // Mean distance of the kept points (world frame) to the surface point each pixel sees.
        let error_mm = |model: &CameraModel, frame: &mut CameraFrame| {
            holorig_fusion::unproject::unproject(model, k, &capture.depth, (0.1, 5.0), frame);
            let (mut sum, mut n) = (0.0, 0usize);
            for (i, s) in frame.status.iter().enumerate() {
                if *s == Status::Kept && gt.ids[i] != holorig_sim::scene::ID_NONE {
                    let p = model.depth_to_world.apply(frame.points[i].as_dvec3());
                    sum += (p - gt.points_world[i]).length();
                    n += 1;
                }
            }
            assert!(n > 10_000, "camera {k}: {n} points");
            sum / n as f64 * 1e3
        };
        let before = error_mm(&plain, &mut frame);
        let after = error_mm(&corrected, &mut frame);
        // Rounding to whole millimetres along the ray: at most 0.5 mm, 0.3 mm on average, plus
        // the f32 ray table's few micrometres.
        assert!(
            after < 0.4,
            "camera {k} (bias {:.1} mm, scale {:.2} %): {after:.3} mm after the correction",
            bias.offset_m * 1e3,
            bias.scale * 100.0
        );
        // Without it the points sit the bias (millimetres to centimetres) off the surface.
        assert!(
            before > 1.0 && before > 3.0 * after,
            "camera {k}: {before:.2} mm before, {after:.3} mm after"
        );
    }
}
