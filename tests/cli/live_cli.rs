//! `holorig run` on a rig without ground truth: a real Azure Kinect recording played as the
//! rig's camera through the whole chain into a preview, and `source.kind = "devices"` failing
//! with the SDK's no-device error naming what it looked for (there is no camera here).

use crate::common::scratch;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A one-camera extrinsics file (identity pose) for `serial`.
fn extrinsics(dir: &Path, serial: &str) -> PathBuf {
    let path = dir.join("extrinsics.toml");
    std::fs::write(
        &path,
        format!(
            "reference_camera = 0\nworld_frame = \"camera 0 depth frame\"\nsolver = \"given\"\n\
             iterations = 0\ndate = \"2026-01-01T00:00:00Z\"\n\n[[camera]]\nindex = 0\n\
             serial = \"{serial}\"\nrotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n\
             translation_m = [0.0, 0.0, 0.0]\nresidual_mean_mm = 0.0\nresidual_max_mm = 0.0\n\
             corners_used = 0\n"
        ),
    )
    .expect("write extrinsics");
    path
}

fn recording() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/k4a/pyk4a-recording.mkv")
}

/// `holorig run --config FILE` in `dir`.
fn run(dir: &Path, text: &str, extra: &[&str]) -> std::process::Output {
    let config = dir.join("rig.toml");
    std::fs::write(&config, text).expect("write config");
    Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
        .arg("--config")
        .arg(&config)
        .args(extra)
        .output()
        .expect("run holorig")
}

#[test]
fn a_recording_runs_through_the_chain_into_a_preview() {
    let dir = scratch("live-recording");
    extrinsics(&dir, "000000000000");
    // The recording films a room, not the sim's person: a wide box, no background frames.
    let text = format!(
        "extrinsics = \"extrinsics.toml\"\n\
         [source]\nkind = \"recordings\"\n\
         [source.recordings]\nfiles = [\"{}\"]\npacing = \"as_fast_as_possible\"\n\
         [fusion]\nrange_m = [0.1, 5.0]\nroi_min_m = [-5.0, -5.0, -5.0]\nroi_max_m = [5.0, 5.0, 6.0]\n\
         point_budget = 3000\nbackground_frames = 0\n\
         [hologram]\nwidth = 128\nheight = 128\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
         [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n[metrics]\nenabled = false\n",
        recording().display()
    );
    let out = dir.join("out");
    let o = run(
        &dir,
        &text,
        &["--preview", out.to_str().expect("utf-8 path")],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "run failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("holorig run: 1 cameras"), "{stdout}");
    assert!(stdout.contains("capture sets: 1 complete"), "{stdout}");
    assert!(
        stdout.contains("cameras reacquired after a loss: [0]"),
        "{stdout}"
    );
    let cloud = holorig_core::ply::read_ply_file(&out.join("fused.ply")).expect("fused.ply");
    assert!(cloud.cloud.len() > 100, "{} points", cloud.cloud.len());
    for f in [
        "viewer0_reconstruction.png",
        "camera0_depth.png",
        "camera0_color.png",
        "overview.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
}

#[test]
fn devices_need_extrinsics_and_name_the_missing_camera() {
    let dir = scratch("live-devices");
    let cameras = "[source]\nkind = \"devices\"\n[[cameras]]\nserial = \"000123456789\"\n";
    let o = run(&dir, cameras, &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("extrinsics: recordings and devices need an extrinsics file"),
        "{stderr}"
    );

    extrinsics(&dir, "000123456789");
    let o = run(
        &dir,
        &format!("extrinsics = \"extrinsics.toml\"\n{cameras}[metrics]\nenabled = false\n"),
        &[],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    // The SDK reports no device installed (or, where it cannot load, why).
    assert!(
        stderr.contains("camera 0 (serial 000123456789)")
            && (stderr.contains(
                "no device: 0 Azure Kinect devices installed (looked for serial 000123456789)"
            ) || stderr.contains("Azure Kinect SDK")),
        "{stderr}"
    );
}
