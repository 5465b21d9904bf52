//! `holorig calibrate detect` on an image rendered from the sim (the cuboid target at the rig
//! centre, camera 0): the corners at the rendered positions, the pose at the true one, with
//! the intrinsics from an OpenCV YAML and from the Kinect JSON; clear errors on bad input.

use crate::common;

use glam::DVec3;
use holorig_charuco::Target;
use holorig_charuco::intrinsics::opencv_yaml;
use holorig_core::capture::Capture;
use holorig_core::scratch::ScratchDir;
use holorig_core::transform::RigidTransform;
use holorig_sim::rig::{default_calibration_paths, load_default_calibration};
use holorig_sim::{Pacing, RigConfig, Scene, SimRig};
use holorig_sim_target::{centred_pose, sim_box};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn board_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/boards/cuboid.toml")
}

fn calibrate(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("calibrate")
        .args(args)
        .output()
        .expect("run holorig")
}

/// `calibrate detect IMAGE --board BOARD --intrinsics INTRINSICS`, then `extra`.
fn detect(image: &Path, board: &Path, intrinsics: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "detect",
        s(image),
        "--board",
        s(board),
        "--intrinsics",
        s(intrinsics),
    ];
    args.extend_from_slice(extra);
    calibrate(&args)
}

fn text(o: &Output) -> String {
    format!(
        "{:?}: {}{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

struct Rendered {
    /// The scratch directory holding the files below, removed when this drops.
    dir: ScratchDir,
    png: PathBuf,
    yaml: PathBuf,
    json: PathBuf,
    truth: RigidTransform,
    target: Target,
    world_to_color: RigidTransform,
    box_to_world: RigidTransform,
    intrinsics: holorig_core::camera::Intrinsics,
}

fn render(name: &str) -> Rendered {
    let target = Target::from_file(&board_file()).expect("board");
    let size = target.cuboid_size_m.expect("cuboid");
    let config = RigConfig {
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    };
    let box_to_world = centred_pose(size, DVec3::new(0.0, 0.0, config.target_height_m));
    let scene = Scene::calibration_room(sim_box(&target, box_to_world, 0.001).expect("box"));
    let raw = load_default_calibration().expect("calibration");
    let rig = SimRig::new(config, scene, &raw).expect("rig");
    let mut cap = Capture::default();
    rig.device(0).render(0, &mut cap);
    let img = cap.color.expect("colour");
    let rgb: Vec<u8> = img
        .bgra
        .chunks_exact(4)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect();
    let dir = common::scratch(&format!("calib-{name}"));
    let png = dir.join("camera0.png");
    holorig_core::image_io::write_rgb8(&png, img.width, img.height, &rgb).expect("png");
    let k = rig.calibration.color.intrinsics;
    let yaml = dir.join("camera0.yml");
    std::fs::write(&yaml, opencv_yaml(&k)).expect("yaml");
    let json = default_calibration_paths()
        .into_iter()
        .find(|p| p.is_file())
        .expect("the Kinect calibration");
    let world_to_color = rig.cameras[0].color_to_world.inverse();
    Rendered {
        dir,
        png,
        yaml,
        json,
        truth: world_to_color.compose(&box_to_world),
        target,
        world_to_color,
        box_to_world,
        intrinsics: k,
    }
}

#[test]
fn detect_finds_the_rendered_corners_and_pose_with_either_intrinsics_file() {
    let r = render("ok");
    for intr in [&r.yaml, &r.json] {
        let o = detect(&r.png, &board_file(), intr, &["--json"]);
        assert!(o.status.success(), "{}", text(&o));
        let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
        let corners = v["corners"].as_array().expect("corners");
        assert!(corners.len() >= 16, "{} corners", corners.len());
        let mut worst: f64 = 0.0;
        for c in corners {
            let id = c["id"].as_u64().expect("id") as usize;
            let px = [
                c["pixel"][0].as_f64().expect("u"),
                c["pixel"][1].as_f64().expect("v"),
            ];
            let p = r
                .world_to_color
                .apply(r.box_to_world.apply(r.target.corners[id].position));
            let uv = r.intrinsics.project(p).expect("in view");
            worst = worst.max((px[0] - uv[0]).hypot(px[1] - uv[1]));
        }
        assert!(worst < 0.5, "worst corner {worst} px ({})", intr.display());
        let pose = &v["pose"];
        let rot: Vec<f64> = pose["rotation_row_major"]
            .as_array()
            .expect("rotation")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect();
        let t: Vec<f64> = pose["translation_m"]
            .as_array()
            .expect("translation")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect();
        let got = RigidTransform::from_row_major(
            rot.try_into().expect("9 values"),
            t.try_into().expect("3 values"),
        );
        let dt = (got.translation_m - r.truth.translation_m).length();
        let d = got.rotation * r.truth.rotation.transpose();
        let angle = ((d.x_axis.x + d.y_axis.y + d.z_axis.z - 1.0) / 2.0)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        assert!(dt < 0.002 && angle < 0.2, "pose off by {dt} m, {angle} deg");
        assert!(pose["reprojection_rms_px"].as_f64().expect("rms") < 0.5);
    }
    // The same frame as a camera writes it, a JPEG, and as a dim 16-bit grey PNG (an IR
    // frame's format): the same corners, to the JPEG's compression.
    let corners_of = |image: &Path| -> Vec<(u64, [f64; 2])> {
        let o = detect(image, &board_file(), &r.json, &["--json"]);
        assert!(o.status.success(), "{}: {}", image.display(), text(&o));
        let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
        v["corners"]
            .as_array()
            .expect("corners")
            .iter()
            .map(|c| {
                let px = [
                    c["pixel"][0].as_f64().expect("u"),
                    c["pixel"][1].as_f64().expect("v"),
                ];
                (c["id"].as_u64().expect("id"), px)
            })
            .collect()
    };
    let grey = holorig_charuco::GreyImage::read(&r.png).expect("the rendered PNG");
    let jpeg = r.png.with_extension("jpg");
    write_jpeg(&jpeg, &grey);
    let ir = r.png.with_extension("ir16.png");
    {
        let file = std::fs::File::create(&ir).expect("create");
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), grey.width, grey.height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let samples: Vec<u8> = grey
            .data
            .iter()
            .flat_map(|v| (*v as u16 * 12 + 40).to_be_bytes())
            .collect();
        enc.write_header()
            .expect("header")
            .write_image_data(&samples)
            .expect("data");
    }
    let reference = corners_of(&r.png);
    for (image, limit_px) in [(&jpeg, 0.3), (&ir, 0.1)] {
        let got = corners_of(image);
        assert!(
            got.len() + 2 >= reference.len(),
            "{}: {} corners",
            image.display(),
            got.len()
        );
        for (id, px) in &got {
            let Some((_, want)) = reference.iter().find(|(i, _)| i == id) else {
                continue;
            };
            let d = (px[0] - want[0]).hypot(px[1] - want[1]);
            assert!(
                d < limit_px,
                "{}: corner {id} {d} px from the PNG's",
                image.display()
            );
        }
    }
    // The text form shows the same corners and the pose.
    let o = detect(&r.png, &board_file(), &r.yaml, &[]);
    let out = text(&o);
    assert!(
        o.status.success() && out.contains("reprojection RMS") && out.contains("corners"),
        "{out}"
    );
}

#[test]
fn bad_input_is_refused_naming_the_file_or_field() {
    let r = render("bad");
    let board = board_file();
    let fail = |args: &[&str], needles: &[&str]| {
        let o = calibrate(args);
        let out = text(&o);
        assert!(!o.status.success(), "{out}");
        for n in needles {
            assert!(out.contains(n), "{n:?} not in {out}");
        }
    };
    // One planar board by flags, of dictionary `dict`.
    let planar = |dict: &'static str| {
        [
            "detect",
            s(&r.png),
            "--squares",
            "14x9",
            "--square-size",
            "0.04",
            "--marker-size",
            "0.03",
            "--dictionary",
            dict,
            "--intrinsics",
            s(&r.yaml),
        ]
    };
    let missing = r.dir.join("missing.png");
    fail(
        &[
            "detect",
            s(&missing),
            "--board",
            s(&board),
            "--intrinsics",
            s(&r.yaml),
        ],
        &["missing.png"],
    );
    let bad_yaml = r.dir.join("bad.yml");
    std::fs::write(
        &bad_yaml,
        opencv_yaml(&r.intrinsics).replace("camera_matrix", "cam_matrix"),
    )
    .expect("write");
    fail(
        &[
            "detect",
            s(&r.png),
            "--board",
            s(&board),
            "--intrinsics",
            s(&bad_yaml),
        ],
        &["bad.yml", "camera_matrix"],
    );
    fail(
        &planar("DICT_9X9_10"),
        &["--dictionary", "DICT_9X9_10", "DICT_5X5_250"],
    );
    let bad_board = r.dir.join("bad.toml");
    std::fs::write(
        &bad_board,
        std::fs::read_to_string(&board)
            .expect("read")
            .replacen("DICT_4X4_100", "DICT_4X4_7", 1),
    )
    .expect("write");
    fail(
        &[
            "detect",
            s(&r.png),
            "--board",
            s(&bad_board),
            "--intrinsics",
            s(&r.yaml),
        ],
        &["bad.toml", "board[0].dictionary", "DICT_4X4_7"],
    );
    // A planar board of another dictionary is not in the image.
    fail(
        &planar("DICT_5X5_250"),
        &["camera0.png", "no board corner found"],
    );
}

// ---- `holorig calibrate --source ...`: the whole rig ----

fn tmp(name: &str) -> ScratchDir {
    common::scratch(&format!("rig-{name}"))
}

/// `calibrate --source SOURCE... --board BOARD --out OUT`, then `extra`.
fn rig_calibrate(source: &[&str], board: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["--source"];
    args.extend_from_slice(source);
    args.extend_from_slice(&["--board", s(board), "--out", s(out)]);
    args.extend_from_slice(extra);
    calibrate(&args)
}

fn poses(path: &Path) -> Vec<RigidTransform> {
    let e = holorig_config::extrinsics::Extrinsics::load(path).expect("extrinsics.toml loads");
    assert_eq!(e.reference_camera, 0);
    e.cameras
        .iter()
        .map(|c| RigidTransform::from_row_major(c.rotation, c.translation_m))
        .collect()
}

/// Per camera (degrees, mm): `got` (camera 0's frame) against the sim's `truth` (world).
fn truth_errors(got: &[RigidTransform], truth: &[RigidTransform]) -> Vec<(f64, f64)> {
    let to_ref = truth[0].inverse();
    got.iter()
        .zip(truth)
        .map(|(g, t)| {
            let t = to_ref.compose(t);
            (
                angle_deg(g, &t),
                (g.translation_m - t.translation_m).length() * 1e3,
            )
        })
        .collect()
}

fn angle_deg(a: &RigidTransform, b: &RigidTransform) -> f64 {
    let d = a.rotation * b.rotation.transpose();
    ((d.x_axis.x + d.y_axis.y + d.z_axis.z - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// `grey` written as a JPEG of quality 95 (a camera's colour frame).
fn write_jpeg(path: &Path, grey: &holorig_charuco::GreyImage) {
    jpeg_encoder::Encoder::new_file(path, 95)
        .expect("create")
        .encode(
            &grey.data,
            grey.width as u16,
            grey.height as u16,
            jpeg_encoder::ColorType::Luma,
        )
        .expect("encode");
}

fn fails_with(o: &Output, needles: &[&str]) {
    let out = text(o);
    assert!(!o.status.success(), "{out}");
    for n in needles {
        assert!(out.contains(n), "{n:?} not in {out}");
    }
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut Value)) {
    let path = dir.join("captures.json");
    let mut v: Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("JSON");
    f(&mut v);
    std::fs::write(&path, serde_json::to_string(&v).expect("JSON")).expect("write");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("dir");
    for e in std::fs::read_dir(from).expect("read dir") {
        let e = e.expect("entry");
        let dst = to.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).expect("copy");
        }
    }
}

#[test]
fn sim_rig_calibration_matches_the_truth_and_the_saved_files_give_the_same_result() {
    let dir = tmp("sim");
    let (out, report, caps) = (
        dir.join("extrinsics.toml"),
        dir.join("report"),
        dir.join("captures"),
    );
    let o = rig_calibrate(
        &["sim"],
        &board_file(),
        &out,
        &["--report", s(&report), "--save-captures", s(&caps)],
    );
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("camera 8/8") || log.contains("8/8:"), "{log}");
    let got = poses(&out);
    let truth = SimRig::standard(RigConfig::default())
        .expect("rig")
        .extrinsics();
    assert_eq!(got.len(), truth.len());
    for (k, (da, dt_mm)) in truth_errors(&got, &truth).into_iter().enumerate() {
        // From the corners' pixels, not their depth: the sim's per-device depth bias (up to
        // 2 mm) does not reach the poses (issue 22: 0.74 mm mean, 1.06 mm worst on two seeds).
        assert!(
            da < 0.08 && dt_mm < 2.0,
            "camera {k}: {da:.3} deg, {dt_mm:.2} mm"
        );
    }
    let j: Value = serde_json::from_str(
        &std::fs::read_to_string(report.join("report.json")).expect("report.json"),
    )
    .expect("JSON");
    let cams = j["cameras"].as_array().expect("cameras");
    assert_eq!(cams.len(), 8);
    for c in cams {
        assert!(c["corners_used"].as_u64().expect("used") >= 12, "{c}");
        let held = c["held_out"]["reprojection_mean_mm"]
            .as_f64()
            .expect("held-out reprojection");
        assert!(held > 0.0 && held < 1.0, "{c}");
        let pairs = c["held_out"]["pairs_mean_mm"]
            .as_f64()
            .expect("held-out pairs");
        assert!(pairs > 0.0 && pairs < 2.0, "{c}");
        assert!(c["truth_error"]["rotation_deg"].as_f64().expect("truth") < 0.08);
        // The depth correction is found, and brings the depth onto the target's faces.
        let d = &c["depth_correction"];
        let (before, after) = (
            d["face_rms_before_mm"].as_f64().expect("before"),
            d["face_rms_after_mm"].as_f64().expect("after"),
        );
        assert!(
            after < before && d["offset_mm"].as_f64().expect("offset").abs() < 5.0,
            "{c}"
        );
    }
    let md = std::fs::read_to_string(report.join("report.md")).expect("report.md");
    assert!(
        md.contains("held out") && md.contains("SIM000000008"),
        "{md}"
    );
    for png in ["before.png", "after.png"] {
        let bytes = std::fs::read(report.join(png)).expect(png);
        assert!(
            bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
            "{png}"
        );
    }

    // Re-calibrated from the scene alone, from these extrinsics moved by 2 deg and 3 cm (a
    // bumped rig): back within 1.5 mm of the truth on average, every direction fixed by the
    // scene (here the calibration room with the cuboid: 0.97 mm mean, camera 6 2.6 mm, whose
    // depth scale the marker calibration finds least well).
    let mut moved = holorig_config::extrinsics::Extrinsics::load(&out).expect("extrinsics");
    for (k, c) in moved.cameras.iter_mut().enumerate().skip(1) {
        let a = k as f64;
        let axis = DVec3::new(a.sin(), a.cos(), 0.5).normalize();
        let shift = DVec3::new((2.0 * a).cos(), 0.4, (2.0 * a).sin()).normalize() * 0.03;
        let p = RigidTransform::from_row_major(c.rotation, c.translation_m);
        let turn = glam::DMat3::from_axis_angle(axis, 2f64.to_radians());
        c.rotation = RigidTransform {
            rotation: turn * p.rotation,
            translation_m: DVec3::ZERO,
        }
        .rotation_row_major();
        c.translation_m = (turn * p.translation_m + shift).to_array();
    }
    let moved_file = dir.join("moved.toml");
    moved.save(&moved_file).expect("save");
    let refined = dir.join("markerless.toml");
    let o = calibrate(&[
        "--source",
        "sim",
        "--board",
        s(&board_file()),
        "--markerless-from",
        s(&moved_file),
        "--out",
        s(&refined),
    ]);
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("fixes every camera's six directions"), "{log}");
    let mut sum_mm = 0.0;
    for (k, (da, dt_mm)) in truth_errors(&poses(&refined), &truth)
        .into_iter()
        .enumerate()
    {
        assert!(
            da < 0.15 && dt_mm < 3.0,
            "camera {k} markerless: {da:.3} deg, {dt_mm:.2} mm"
        );
        sum_mm += dt_mm;
    }
    assert!(
        sum_mm / 7.0 < 1.5,
        "markerless: {:.2} mm mean",
        sum_mm / 7.0
    );

    // The saved capture sets, read back, give the same poses to the last bit: the files hold
    // the same pixels, and the solver's sums do not depend on how the threads split them.
    let out2 = dir.join("from-files.toml");
    let o = rig_calibrate(&["files", s(&caps)], &board_file(), &out2, &[]);
    assert!(o.status.success(), "{}", text(&o));
    for (k, (a, b)) in got.iter().zip(poses(&out2)).enumerate() {
        assert!(
            a.translation_m == b.translation_m && a.rotation == b.rotation,
            "camera {k}: files and sim differ: {a:?} / {b:?}"
        );
    }

    // The colour frames as the Azure Kinect writes them, JPEG (quality 95): read, and the
    // poses stay within the PNGs' bounds of the truth (the compression moves corners by
    // hundredths of a pixel, the poses by up to a millimetre).
    let jpegs = dir.join("jpeg");
    copy_dir(&caps, &jpegs);
    edit_manifest(&jpegs, |m| {
        for cam in m["cameras"].as_array_mut().expect("cameras") {
            for c in cam["color"].as_array_mut().expect("colour list") {
                let png_name = c.as_str().expect("name").to_string();
                let jpg_name = png_name.replace(".png", ".jpg");
                let grey = holorig_charuco::GreyImage::read(&jpegs.join(&png_name)).expect("png");
                write_jpeg(&jpegs.join(&jpg_name), &grey);
                std::fs::remove_file(jpegs.join(&png_name)).expect("remove");
                *c = Value::String(jpg_name);
            }
        }
    });
    let out3 = dir.join("from-jpeg.toml");
    let o = rig_calibrate(&["files", s(&jpegs)], &board_file(), &out3, &[]);
    assert!(o.status.success(), "{}", text(&o));
    for (k, (da, dt_mm)) in truth_errors(&poses(&out3), &truth).into_iter().enumerate() {
        assert!(
            da < 0.08 && dt_mm < 2.0,
            "camera {k} from JPEG: {da:.3} deg, {dt_mm:.2} mm"
        );
    }

    // Too many corners asked for: every camera is named with its count.
    let o = rig_calibrate(
        &["files", s(&caps)],
        &board_file(),
        &out2,
        &["--min-corners", "40"],
    );
    fails_with(
        &o,
        &["fewer than 40", "camera 0 (SIM000000001)", "camera 7"],
    );

    // A camera whose image shows no board.
    let blank = dir.join("blank");
    copy_dir(&caps, &blank);
    holorig_core::image_io::write_gray8(
        &blank.join("camera1/color-000.png"),
        1280,
        720,
        &vec![128; 1280 * 720],
    )
    .expect("png");
    let o = rig_calibrate(&["files", s(&blank)], &board_file(), &out2, &[]);
    fails_with(
        &o,
        &["1 of 8 cameras", "camera 1 (SIM000000002): 0 detected"],
    );

    // Cameras 0 and 2 face opposite sides of the box: no shared corner.
    let split = dir.join("split");
    copy_dir(&caps, &split);
    edit_manifest(&split, |v| {
        let cams = v["cameras"].as_array_mut().expect("cameras");
        let keep = vec![cams[0].clone(), cams[2].clone()];
        *cams = keep;
    });
    let o = rig_calibrate(&["files", s(&split)], &board_file(), &out2, &[]);
    fails_with(
        &o,
        &[
            "not connected",
            "[camera 0 (SIM000000001)] [camera 1 (SIM000000003)]",
        ],
    );

    // Missing and corrupt files are named.
    let broken = dir.join("broken");
    copy_dir(&caps, &broken);
    std::fs::remove_file(broken.join("camera3/depth-000.png")).expect("rm");
    let o = rig_calibrate(&["files", s(&broken)], &board_file(), &out2, &[]);
    fails_with(&o, &["camera3/depth-000.png"]);
    std::fs::write(broken.join("camera0/color-000.png"), b"not a png").expect("write");
    let o = rig_calibrate(&["files", s(&broken)], &board_file(), &out2, &[]);
    fails_with(&o, &["camera0/color-000.png", "neither a PNG nor a JPEG"]);
    std::fs::write(
        broken.join("camera0/color-000.png"),
        b"\x89PNG\r\n\x1a\ncut",
    )
    .expect("write");
    let o = rig_calibrate(&["files", s(&broken)], &board_file(), &out2, &[]);
    fails_with(&o, &["camera0/color-000.png", "not a readable PNG"]);
    std::fs::write(broken.join("camera0/color-000.png"), b"\xff\xd8\xff\xe0cut").expect("write");
    let o = rig_calibrate(&["files", s(&broken)], &board_file(), &out2, &[]);
    fails_with(&o, &["camera0/color-000.png", "not a readable JPEG"]);
    std::fs::write(broken.join("camera0/calibration.json"), "{ not json").expect("write");
    let o = rig_calibrate(&["files", s(&broken)], &board_file(), &out2, &[]);
    fails_with(&o, &["camera0/calibration.json"]);
    std::fs::write(broken.join("captures.json"), "{\"format\": 3}").expect("write");
    let o = rig_calibrate(&["files", s(&broken)], &board_file(), &out2, &[]);
    fails_with(&o, &["captures.json", "not a valid capture manifest"]);
    let o = rig_calibrate(
        &["files", s(&dir.join("nowhere"))],
        &board_file(),
        &out2,
        &[],
    );
    fails_with(&o, &["nowhere/captures.json"]);
}

#[test]
fn the_rig_calibrates_from_a_scene_alone_with_no_earlier_extrinsics() {
    // The sim's textured box with no target: the feature start, then the refinement by
    // geometry and colour. The depth is not corrected (up to 2 mm offset and 0.05 % scale per
    // device in the sim), which is what limits the positions: 1.6-4.2 mm, 2.6 mm mean on seed 1.
    let dir = tmp("markerless-features");
    let out = dir.join("extrinsics.toml");
    let o = calibrate(&["--source", "sim", "--markerless", "--out", s(&out)]);
    let log = text(&o);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("feature start from"), "{log}");
    assert!(log.contains("the depth is not corrected"), "{log}");
    let truth = SimRig::standard(RigConfig::default())
        .expect("rig")
        .extrinsics();
    let errors = truth_errors(&poses(&out), &truth);
    assert_eq!(errors.len(), 8);
    for (k, (da, dt_mm)) in errors.iter().enumerate() {
        assert!(
            *da < 0.15 && *dt_mm < 6.0,
            "camera {k}: {da:.3} deg, {dt_mm:.2} mm\n{log}"
        );
    }
    let mean = errors.iter().map(|e| e.1).sum::<f64>() / 7.0;
    assert!(mean < 3.5, "{mean:.2} mm mean\n{log}");
    let e = holorig_config::extrinsics::Extrinsics::load(&out).expect("loads");
    assert!(e.solver.contains("from the feature start"), "{}", e.solver);
    assert!(e.cameras.iter().all(|c| c.depth_correction.is_none()));

    // Both ways of starting at once are refused by name.
    let o = calibrate(&[
        "--source",
        "sim",
        "--markerless",
        "--markerless-from",
        s(&out),
        "--out",
        s(&dir.join("x.toml")),
    ]);
    fails_with(&o, &["--markerless"]);
}

#[test]
fn a_target_too_small_to_detect_is_refused_naming_the_cameras() {
    let dir = tmp("small");
    // The shipped cuboid at a tenth of its size: 1 cm squares, about 3 px at 1.9 m.
    let text_board = std::fs::read_to_string(board_file()).expect("board");
    let small = text_board
        .replace("0.56, 0.56, 0.56", "0.056, 0.056, 0.056")
        .replace("square_size_m = 0.1", "square_size_m = 0.01")
        .replace("marker_size_m = 0.075", "marker_size_m = 0.0075");
    let board = dir.join("small.toml");
    std::fs::write(&board, small).expect("write");
    let out = dir.join("extrinsics.toml");
    let o = rig_calibrate(&["sim"], &board, &out, &[]);
    fails_with(
        &o,
        &["8 of 8 cameras", "fewer than 12", "camera 0 (SIM000000001)"],
    );
    assert!(!out.exists(), "no extrinsics written on refusal");
}

#[test]
fn recordings_are_read_and_bad_sources_say_what_is_wrong() {
    let dir = tmp("missing-source");
    let out = dir.join("e.toml");
    // The real recording (one camera filming a room, no target): read through the recording
    // reader, then refused, naming the camera by the serial the recording carries.
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/k4a/pyk4a-recording.mkv");
    let real = real.display().to_string();
    let o = rig_calibrate(&["recording", &real], &board_file(), &out, &[]);
    fails_with(
        &o,
        &["camera 0 (001514394512)", "0 detected", "fewer than 12"],
    );
    let o = rig_calibrate(&["recording", "a.mkv", "b.mkv"], &board_file(), &out, &[]);
    fails_with(&o, &["a.mkv"]);
    // Through the real SDK; this machine has no camera.
    let o = rig_calibrate(&["devices"], &board_file(), &out, &[]);
    fails_with(
        &o,
        &[
            "--source devices",
            "no device: 0 Azure Kinect devices installed",
        ],
    );
    let o = rig_calibrate(&["files"], &board_file(), &out, &[]);
    fails_with(&o, &["--source files", "files DIR"]);
    assert!(!out.exists(), "no extrinsics written on refusal");
}

#[test]
fn recordings_of_the_sim_calibrate_as_the_sim_does() {
    // `holorig record` films the target scene `--source sim` uses; calibrating from those files
    // must see the same frames and so solve the same poses.
    let dir = tmp("recorded");
    let rec_dir = dir.join("recordings");
    let o = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args(["record", "--source", "sim", "--board", s(&board_file())])
        .args(["--seed", "2", "--frames", "1", "--out", s(&rec_dir)])
        .output()
        .expect("run holorig");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // camK-...: rig order is the index order (single digits here).
    let files = common::recordings_in(&rec_dir);
    assert_eq!(files.len(), 8);
    let mut source = vec!["recording"];
    source.extend(files.iter().map(|p| s(p)));
    let from_files = dir.join("files.toml");
    let o = rig_calibrate(&source, &board_file(), &from_files, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let from_sim = dir.join("sim.toml");
    let o = rig_calibrate(&["sim"], &board_file(), &from_sim, &["--seed", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for (k, (a, b)) in poses(&from_files).iter().zip(poses(&from_sim)).enumerate() {
        assert!(
            a.rotation.abs_diff_eq(b.rotation, 1e-9),
            "camera {k}: {a:?} vs {b:?}"
        );
        assert!(
            (a.translation_m - b.translation_m).length() < 1e-9,
            "camera {k}"
        );
    }
}
