//! `holorig calibrate detect` on an image rendered from the sim (the cuboid target at the rig
//! centre, camera 0): the corners at the rendered positions, the pose at the true one, with
//! the intrinsics from an OpenCV YAML and from the Kinect JSON; clear errors on bad input.

use glam::DVec3;
use holorig_charuco::Target;
use holorig_charuco::intrinsics::opencv_yaml;
use holorig_charuco::texture::{centred_pose, sim_box};
use holorig_core::capture::Capture;
use holorig_core::transform::RigidTransform;
use holorig_sim::rig::{default_calibration_paths, load_default_calibration};
use holorig_sim::{Pacing, RigConfig, Scene, SimRig};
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
    dir: PathBuf,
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
    let dir = std::env::temp_dir().join(format!("holorig-calib-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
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
    // The text form shows the same corners and the pose.
    let o = detect(&r.png, &board_file(), &r.yaml, &[]);
    let out = text(&o);
    assert!(
        o.status.success() && out.contains("reprojection RMS") && out.contains("corners"),
        "{out}"
    );
    std::fs::remove_dir_all(&r.dir).ok();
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
    std::fs::remove_dir_all(&r.dir).ok();
}
