//! `holorig demo` on a rig without ground truth: a real Azure Kinect recording played as the
//! rig's camera through the whole chain, and `--source devices` failing with the SDK's
//! no-device error naming what it looked for (there is no camera on this machine).

use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("holorig-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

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

#[test]
fn the_demo_runs_on_a_recording_and_fuses_its_capture() {
    let dir = scratch("live-recording");
    let config = dir.join("small.toml");
    // The recording films a room, not the sim's person: a wide box, no background frames.
    std::fs::write(
        &config,
        "[fusion]\nrange_m = [0.1, 5.0]\nroi_min_m = [-5.0, -5.0, -5.0]\nroi_max_m = [5.0, 5.0, 6.0]\n\
         point_budget = 3000\nbackground_frames = 0\n\
         [hologram]\nwidth = 128\nheight = 128\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n",
    )
    .expect("write config");
    let out = dir.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args(["demo", "--out"])
        .arg(&out)
        .arg("--config")
        .arg(&config)
        .arg("--extrinsics")
        .arg(extrinsics(&dir, "000000000000"))
        .args(["--as-fast-as-possible", "--source", "recordings"])
        .arg(recording())
        .output()
        .expect("run holorig");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "demo failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("holorig demo: 1 cameras"), "{stdout}");
    assert!(stdout.contains("capture sets: 1 complete"), "{stdout}");
    assert!(
        stdout.contains("cameras reacquired after a loss: [0]"),
        "{stdout}"
    );
    let cloud = holorig_core::ply::read_ply_file(&out.join("fused.ply")).expect("fused.ply");
    assert!(cloud.cloud.len() > 100, "{} points", cloud.cloud.len());
    assert!(out.join("viewer0_reconstruction.png").is_file());
}

#[test]
fn recordings_and_devices_need_extrinsics_and_devices_name_the_missing_camera() {
    let dir = scratch("live-devices");
    let demo = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_holorig"))
            .args(["demo", "--out"])
            .arg(dir.join("out"))
            .args(args)
            .output()
            .expect("run holorig")
    };
    let run = demo(&["--source", "devices"]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(stderr.contains("need --extrinsics"), "{stderr}");

    let run = demo(&["--source", "cameras"]);
    assert!(String::from_utf8_lossy(&run.stderr).contains("expected --source sim | recordings"));

    let ext = extrinsics(&dir, "000123456789");
    let run = demo(&[
        "--source",
        "devices",
        "--extrinsics",
        ext.to_str().expect("utf-8 path"),
    ]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    // The SDK reports no device installed (or, where it cannot load, why).
    assert!(
        stderr.contains("camera 0 (serial 000123456789)")
            && (stderr.contains(
                "no device: 0 Azure Kinect devices installed (looked for serial 000123456789)"
            ) || stderr.contains("Azure Kinect SDK")),
        "{stderr}"
    );
}
