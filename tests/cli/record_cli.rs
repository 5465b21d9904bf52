//! `holorig record` end to end: the sim recorded into one file per camera, each read back by
//! `holorig inspect` (serial, captures, modes) and by the reader (frames equal to the sim's:
//! depth and colour exact, device timestamps); `--source devices` without a camera fails with
//! the SDK's no-device error.

use crate::common;

use holorig_core::capture::Capture;
use holorig_core::scratch::ScratchDir;
use holorig_k4a_record::{Decoder, RawCapture, Recording};
use std::path::Path;
use std::process::{Command, Output};

fn holorig(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args(args)
        .output()
        .expect("run holorig")
}

/// A fresh, empty scratch directory (`holorig record` writes into it), removed when the guard
/// drops.
fn tmp(name: &str) -> ScratchDir {
    common::scratch(&format!("record-{name}"))
}

fn record(out: &Path, extra: &[&str]) {
    let mut args = vec!["record", "--source", "sim", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = holorig(&args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let cameras = if extra.contains(&"--config") { 4 } else { 8 };
    assert!(
        err.contains(&format!("{cameras} synthetic cameras")),
        "{err}"
    );
}

/// The rig `holorig record --source sim --seed SEED` films (the default rig file's sim).
fn sim_rig(seed: u64) -> holorig_sim::SimRig {
    let sim = holorig_config::rig::SimSection::default();
    holorig_sim::SimRig::standard(holorig_sim::RigConfig {
        seed,
        ring_radius_m: sim.ring_radius_m,
        ..Default::default()
    })
    .expect("the sim rig")
}

#[test]
fn sim_recordings_inspect_and_read_back_as_the_sims_frames() {
    let out = tmp("sim");
    record(&out, &["--frames", "3", "--seed", "3"]);
    let rig = sim_rig(3);
    for (k, truth) in rig.cameras.iter().enumerate() {
        let path = out.join(format!("cam{k}-{}.mkv", truth.serial));
        let o = holorig(&["inspect", path.to_str().unwrap(), "--json"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
        assert_eq!(v["serial"], truth.serial.as_str());
        assert_eq!(v["captures"], 3);
        assert_eq!(v["depth_mode"], "NFOV_UNBINNED");
        assert_eq!(v["color_format"], "BGRA");
        assert_eq!(v["color_resolution"], "720P");
        assert_eq!(v["has_calibration"], true);
        assert!(v["read_error"].is_null(), "{v}");
        let sync = if k == 0 { "MASTER" } else { "SUBORDINATE" };
        let tags = v["tags"].as_array().unwrap();
        assert!(
            tags.iter()
                .any(|t| t[0] == "K4A_WIRED_SYNC_MODE" && t[1] == sync),
            "camera {k}: {tags:?}"
        );

        // The frames: exactly what the sim renders for this camera.
        let mut rec = Recording::open_file(&path).unwrap();
        let dec = Decoder::new(rec.info());
        let mut dev = rig.device(k);
        let (mut raw, mut got, mut want) = (
            RawCapture::default(),
            Capture::default(),
            Capture::default(),
        );
        for f in 0..3 {
            assert!(
                rec.next_raw(&mut raw, true).unwrap(),
                "camera {k} capture {f}"
            );
            dec.decode(&raw, &mut got).unwrap();
            dev.render(f, &mut want);
            assert_eq!(
                got.device_timestamp_us, want.device_timestamp_us,
                "camera {k} capture {f}"
            );
            assert!(
                got.depth.data_mm == want.depth.data_mm,
                "camera {k} capture {f}: depth"
            );
            assert!(got.color == want.color, "camera {k} capture {f}: colour");
        }
        assert!(!rec.next_raw(&mut raw, false).unwrap());
    }
}

#[test]
fn duration_sets_the_capture_count() {
    let out = tmp("duration");
    // 0.1 s at 30 fps: 3 captures.
    record(&out, &["--duration", "0.1"]);
    let rec = common::recordings_in(&out).len();
    // One recording per camera, beside the sim's extrinsics.toml.
    assert_eq!(rec, 8);
    assert!(out.join("extrinsics.toml").is_file());
    let o = holorig(&[
        "inspect",
        out.join("cam0-SIM000000001.mkv").to_str().unwrap(),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["captures"], 3);
}

#[test]
fn devices_without_a_camera_fail_with_the_sdks_no_device_error() {
    let out = tmp("devices");
    let o = holorig(&[
        "record",
        "--source",
        "devices",
        "--out",
        out.to_str().unwrap(),
        "--frames",
        "1",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("--source devices")
            && err.contains("no device: 0 Azure Kinect devices installed"),
        "{err}"
    );
    assert_eq!(std::fs::read_dir(&out).map(|d| d.count()).unwrap_or(0), 0);
}

/// Every test can also run from files: the sim recorded (with its true poses written beside
/// the recordings) plays through the whole chain as recorded cameras (four, on two azimuths
/// of the two rings), whose clock offsets the pipeline estimates itself, and forms complete
/// capture sets.
#[test]
fn the_rig_runs_from_the_sims_recordings() {
    let dir = tmp("demo-from-files");
    let sim = dir.join("sim.toml");
    std::fs::write(&sim, "[source.sim]\nazimuths_deg = [45.0, 225.0]\n").unwrap();
    // The first 10 frames per camera go to the clock-offset warm-up.
    record(&dir, &["--frames", "20", "--config", sim.to_str().unwrap()]);
    let extrinsics = dir.join("extrinsics.toml");
    let truth = holorig_config::extrinsics::Extrinsics::load(&extrinsics).expect("extrinsics");
    assert_eq!(truth.cameras.len(), 4);
    // cam0 .. cam3: rig order.
    let files = common::recordings_in(&dir);
    assert_eq!(files.len(), 4);
    let config = dir.join("small.toml");
    // No empty-scene frames in a recording: no background model, the world box does the work.
    let list: Vec<String> = files
        .iter()
        .map(|f| format!("{:?}", f.display().to_string()))
        .collect();
    std::fs::write(
        &config,
        format!(
            "extrinsics = {:?}\n[source]\nkind = \"recordings\"\n[source.recordings]\nfiles = [{}]\n\
             [fusion]\npoint_budget = 4000\nbackground_frames = 0\n\
             [hologram]\nwidth = 128\nheight = 128\nwavelengths_m = [520e-9]\n[metrics]\nenabled = false\n",
            extrinsics.display().to_string(),
            list.join(", ")
        ),
    )
    .unwrap();
    let out = dir.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
        .arg("--config")
        .arg(&config)
        .arg("--preview")
        .arg(&out)
        .output()
        .expect("run holorig");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "run failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("holorig run: 4 cameras"), "{stdout}");
    let complete: usize = stdout
        .split("capture sets: ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no capture-set count in:\n{stdout}"));
    assert!(complete >= 3, "{complete} complete sets:\n{stdout}");
    let cloud = holorig_core::ply::read_ply_file(&out.join("fused.ply")).expect("fused.ply");
    assert!(cloud.cloud.len() > 1000, "{} points", cloud.cloud.len());
}
