//! `holorig inspect` on the real calibrations of the shared data: the table, `--json` (values
//! equal to the library's), mode selection, and the errors on bad input.

use holorig_k4a_calibration::{ColorResolution, DepthMode, RawCalibration};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn shared(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/k4a")
        .join(name)
}

fn inspect(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("inspect")
        .args(args)
        .output()
        .expect("run holorig")
}

/// Exit status, stdout and stderr in one string, for messages.
fn text(o: &Output) -> String {
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    format!("{:?}: {out}{err}", o.status)
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

#[test]
fn table_shows_both_cameras_and_the_extrinsics() {
    let cal = shared("pyk4a-calibration.json");
    let o = inspect(&[path_str(&cal)]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    for needle in [
        "depth mode NFOV_UNBINNED, colour resolution 720P",
        "BROWN_CONRADY",
        "metric radius",
        "640",
        "1280",
        "depth to colour",
        "SDK agrees",
    ] {
        assert!(out.contains(needle), "missing {needle:?} in\n{out}");
    }
}

#[test]
fn json_matches_the_library_in_every_selected_mode() {
    for (name, dm, cr, d, c) in [
        (
            "pyk4a-calibration.json",
            "wfov_2x2binned",
            "1536p",
            DepthMode::WfovBinned,
            ColorResolution::R1536p,
        ),
        (
            "sdk-test-calibration-rational6kt.json",
            "NFOV_2X2BINNED",
            "3072P",
            DepthMode::NfovBinned,
            ColorResolution::R3072p,
        ),
    ] {
        let cal = shared(name);
        let o = inspect(&[
            path_str(&cal),
            "--depth-mode",
            dm,
            "--color-resolution",
            cr,
            "--json",
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
        let lib = RawCalibration::from_file(&cal)
            .expect("parses")
            .device_calibration(d, c);
        assert_eq!(v["depth_mode"], d.sdk_name());
        assert_eq!(v["color_resolution"], c.sdk_name());
        for (key, k) in [
            ("depth", lib.depth.intrinsics),
            ("color", lib.color.intrinsics),
        ] {
            let j = &v[key];
            assert_eq!(j["width"], k.width);
            assert_eq!(j["height"], k.height);
            for (f, x) in [
                ("fx", k.fx),
                ("fy", k.fy),
                ("cx", k.cx),
                ("cy", k.cy),
                ("k1", k.k[0]),
                ("k6", k.k[5]),
                ("codx", k.codx),
                ("p1", k.p1),
                ("p2", k.p2),
                ("metric_radius", k.metric_radius),
            ] {
                assert_eq!(j[f].as_f64(), Some(x), "{name} {key}.{f}");
            }
        }
        let r = lib.depth_to_color.rotation_row_major();
        for (i, x) in r.iter().enumerate() {
            assert_eq!(v["depth_to_color"]["rotation"][i].as_f64(), Some(*x));
        }
        assert_eq!(
            v["depth_to_color"]["translation_m"][0].as_f64(),
            Some(lib.depth_to_color.translation_m.x)
        );
        assert!(
            v["sdk_max_2d_to_3d_difference_um"]
                .as_f64()
                .is_some_and(|um| um < 10.0),
            "{v}"
        );
    }
}

#[test]
fn unknown_modes_list_the_allowed_ones() {
    let cal = shared("pyk4a-calibration.json");
    let o = inspect(&[path_str(&cal), "--depth-mode", "NFOV"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("NFOV_2X2BINNED, NFOV_UNBINNED, WFOV_2X2BINNED, WFOV_UNBINNED"),
        "{err}"
    );
    let o = inspect(&[path_str(&cal), "--color-resolution", "4k"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("720P, 1080P, 1440P, 1536P, 2160P, 3072P"),
        "{err}"
    );
}

#[test]
fn malformed_calibrations_name_the_file_and_the_field() {
    let good = std::fs::read_to_string(shared("pyk4a-calibration.json")).expect("read");
    let dir = crate::common::scratch("inspect");
    let first_params = good.find("\"ModelParameters\"").expect("has parameters");
    let open = first_params + good[first_params..].find('[').expect("an array");
    let cases = [
        (
            "missing.json",
            good.replacen("\"ModelParameters\"", "\"Parameters\"", 1),
            "CalibrationInformation.Cameras[0].Intrinsics.ModelParameters: missing",
        ),
        (
            "short.json",
            format!(
                "{}[1, 2, 3]{}",
                &good[..open],
                &good[open + good[open..].find(']').expect("closed") + 1..]
            ),
            "ModelParameters: expected 14 numbers, found 3",
        ),
        (
            "text.json",
            format!("{}[\"a\",{}", &good[..open], &good[open + 1..]),
            "ModelParameters[0]: expected a number",
        ),
        (
            "broken.json",
            good[..good.len() / 2].to_string(),
            "not valid JSON",
        ),
    ];
    for (file, body, needle) in cases {
        let path = dir.join(file);
        std::fs::write(&path, body).expect("write");
        let o = inspect(&[path_str(&path)]);
        assert!(!o.status.success(), "{file}: {}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(path_str(&path)),
            "{file}: file not named: {err}"
        );
        assert!(err.contains(needle), "{file}: expected {needle:?} in {err}");
    }
}

#[test]
fn recording_json_and_table() {
    let rec = shared("pyk4a-recording.mkv");
    let o = inspect(&[path_str(&rec), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["serial"], "001514394512");
    assert_eq!(v["captures"], 1);
    assert_eq!(v["depth_mode"], "NFOV_UNBINNED");
    assert_eq!(v["color_format"], "MJPG");
    assert_eq!(v["color_resolution"], "720P");
    assert_eq!(v["start_offset_us"], 336_277);
    assert_eq!(v["has_calibration"], true);
    assert_eq!(v["has_ir"], true);
    assert_eq!(v["has_imu"], true);
    assert_eq!(v["first_depth_median_mm"], 1491);
    let o = inspect(&[path_str(&rec)]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    for needle in [
        "serial 001514394512",
        "DEPTH",
        "b16g",
        "MJPG",
        "1 captures",
        "median 1491 mm",
    ] {
        assert!(out.contains(needle), "missing {needle:?} in\n{out}");
    }
}
