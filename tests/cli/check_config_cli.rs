//! `holorig check-config`: the shipped rig file passes with its summary; files with a typo'd
//! key, a wrong enum value, an out-of-range number, a missing extrinsics file or a duplicate
//! serial fail with the file, line, column, key path and (for enums) the allowed values.

use holorig_core::scratch::ScratchDir;
use std::path::Path;
use std::process::{Command, Output};

fn check(file: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("check-config")
        .arg(file)
        .output()
        .expect("run holorig")
}

/// A fresh scratch directory of this test process, removed when the guard drops.
fn scratch(name: &str) -> ScratchDir {
    crate::common::scratch(&format!("check-config-{name}"))
}

/// Write `text` as `rig.toml` in a fresh scratch directory, check it, and return (success,
/// stdout, stderr, file name); the directory is removed again before this returns.
fn check_text(name: &str, text: &str) -> (bool, String, String, String) {
    check_in(&scratch(name), text)
}

/// Write `text` as `DIR/rig.toml`, check it, and return (success, stdout, stderr, file name).
fn check_in(dir: &Path, text: &str) -> (bool, String, String, String) {
    let path = dir.join("rig.toml");
    std::fs::write(&path, text).expect("write");
    let o = check(&path);
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
        path.display().to_string(),
    )
}

/// The error lines (those naming the file) of stderr.
fn error_lines(stderr: &str, file: &str) -> Vec<String> {
    stderr
        .lines()
        .filter(|l| l.starts_with(&format!("{file}:")))
        .map(|l| l[file.len() + 1..].to_string())
        .collect()
}

#[test]
fn the_shipped_rig_file_passes() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rig.toml");
    let o = check(&path);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        out.starts_with("OK: 8 cameras (synthetic rig), 3 viewers (0 live), 3 SLMs (null, null, null), 1920x1080 holograms"),
        "{out}"
    );
    assert!(out.contains("metrics 127.0.0.1:9187"), "{out}");
}

#[test]
fn a_typo_in_a_key_names_line_column_key_and_the_allowed_keys() {
    let (ok, _, err, file) =
        check_text("typo", "[fusion]\nvoxel_m = 0.005\n  point_budgt = 1000\n");
    assert!(!ok);
    assert_eq!(
        error_lines(&err, &file),
        [
            "3:3: fusion.point_budgt: unknown key \"point_budgt\": allowed keys are \"range_m\", \"roi_min_m\", \"roi_max_m\", \"voxel_m\", \"point_budget\", \"background_frames\""
        ]
    );
    assert!(err.contains(&format!("{file}: 1 error")), "{err}");
}

#[test]
fn a_wrong_enum_value_lists_the_allowed_values() {
    let (ok, _, err, file) = check_text(
        "enum",
        "[cgh]\nmethod = \"fastest\"\n\n[logging]\njournald = \"maybe\"\n",
    );
    assert!(!ok);
    // Both sections' errors, not only the first.
    assert_eq!(
        error_lines(&err, &file),
        [
            "2:10: cgh.method: \"fastest\": allowed values are \"reference\", \"fast\", \"gemm\", \"wrp\", \"layers\", \"auto\"",
            "5:12: logging.journald: \"maybe\": allowed values are \"auto\", \"on\", \"off\"",
        ]
    );
}

#[test]
fn an_out_of_range_number_is_located_at_its_value() {
    let (ok, _, err, file) = check_text(
        "range",
        "[hologram]\nwidth = 1920\npitch_m = -8e-6\nwavelengths_m = [638e-9, 1064e-9]\n",
    );
    assert!(!ok);
    assert_eq!(
        error_lines(&err, &file),
        [
            "3:11: hologram.pitch_m: must be in (0, 1e-3) m",
            "4:17: hologram.wavelengths_m: [6.38e-7, 1.064e-6]: 1 to 8 wavelengths, each 380e-9 to 780e-9 m",
        ]
    );
}

#[test]
fn a_missing_extrinsics_file_is_named_resolved_against_the_rig_files_directory() {
    let dir = scratch("extrinsics");
    let (ok, _, err, file) = check_in(&dir, "extrinsics = \"calib/missing.toml\"\n");
    assert!(!ok);
    assert_eq!(
        error_lines(&err, &file),
        [format!(
            "1:14: extrinsics: {} does not exist",
            dir.join("calib/missing.toml").display()
        )]
    );
}

#[test]
fn a_duplicate_serial_names_both_cameras() {
    let dir = scratch("serial");
    // A valid two-camera extrinsics file, so the serials are the only problem.
    let camera = |i: usize, x: f64| {
        format!(
            "[[camera]]\nindex = {i}\nrotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\ntranslation_m = [{x}, 0.0, 0.0]\nresidual_mean_mm = 1.0\nresidual_max_mm = 2.0\ncorners_used = 40\n"
        )
    };
    let extrinsics = format!(
        "reference_camera = 0\nworld_frame = \"camera 0 depth\"\nsolver = \"joint\"\niterations = 3\ndate = \"2026-01-01T00:00:00Z\"\n{}{}",
        camera(0, 0.0),
        camera(1, 1.0)
    );
    std::fs::write(dir.join("extrinsics.toml"), extrinsics).expect("write");
    let (ok, _, err, file) = check_in(
        &dir,
        "extrinsics = \"extrinsics.toml\"\n[source]\nkind = \"devices\"\n\n[[cameras]]\nserial = \"000123\"\nsync = \"master\"\n\n[[cameras]]\nserial = \"000123\"\nsync = \"subordinate\"\nsubordinate_delay_off_master_us = 160\n",
    );
    assert!(!ok);
    assert_eq!(
        error_lines(&err, &file),
        ["10:10: cameras[1].serial: \"000123\" is also cameras[0]'s serial"]
    );
    // With distinct serials the same rig passes.
    let (ok, out, err, _) = check_in(
        &dir,
        "extrinsics = \"extrinsics.toml\"\n[source]\nkind = \"devices\"\n\n[[cameras]]\nserial = \"000123\"\nsync = \"master\"\n\n[[cameras]]\nserial = \"000124\"\nsync = \"subordinate\"\nsubordinate_delay_off_master_us = 160\n",
    );
    assert!(ok, "{err}");
    assert!(
        out.starts_with("OK: 2 cameras (devices), 3 viewers"),
        "{out}"
    );
}

/// The checker and `holorig run` agree on every value of the keys that choose what the live
/// pipeline does, on the fault drills, the control endpoint, `[[cameras]]` and `[preview]`:
/// what the checker accepts, `run --duration 0.3` starts (and ends cleanly); what it refuses,
/// `run` refuses with the same located first error.
#[test]
fn the_checker_accepts_exactly_what_run_starts() {
    let dir = scratch("agree");
    // A small synthetic rig (two cameras) that starts in about a second.
    let base = "[source.sim]\nframes = 0\nloop_frames = 1\nazimuths_deg = [45.0]\n[fusion]\nbackground_frames = 0\n\
        point_budget = 500\n[hologram]\nwidth = 32\nheight = 32\nwavelengths_m = [520e-9]\n\
        [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n[metrics]\nenabled = false\n";
    let png = dir.join("png");
    let raw = dir.join("v.raw");
    let slm = |body: &str| format!("[[slms]]\n{body}\n");
    let mut cases: Vec<String> = Vec::new();
    for method in ["reference", "fast", "gemm", "wrp", "layers", "auto"] {
        cases.push(format!("[cgh]\nmethod = \"{method}\"\n"));
    }
    cases.push("[cgh]\nmethod = \"auto\"\nmin_psnr_db = 30.0\nauto_refresh_s = 1.0\n".into());
    cases.push("[cgh]\nmethod = \"auto\"\nmin_psnr_db = 5.0\n".into());
    cases.push("[cgh]\nauto_refresh_s = 0.0\n".into());
    cases.push("[cgh]\nmethod = \"auto\"\nincremental = true\n".into());
    for zone in ["nyquist", "full"] {
        cases.push(format!("[cgh]\nzone = \"{zone}\"\n"));
    }
    for cull in ["none", "backface", "occlusion", "all"] {
        cases.push(format!("[cgh]\ncull = \"{cull}\"\n"));
    }
    for encoding in ["phase", "amplitude", "double-phase"] {
        cases.push(format!("[cgh]\nencoding = \"{encoding}\"\n"));
    }
    cases.push("[cgh]\nincremental = true\nincremental_full_every = 5\n".into());
    cases.push("[cgh]\nincremental = true\nmethod = \"wrp\"\n".into());
    cases.push("[cgh]\nincremental_full_every = 0\n".into());
    cases.push("[cgh]\nincremental = \"auto\"\nmethod = \"wrp\"\n".into());
    cases.push("[cgh]\nincremental = \"sometimes\"\n".into());
    cases.push("[cgh]\nincremental = false\n".into());
    for gpu in [false, true] {
        cases.push(format!("[cgh]\ngpu = {gpu}\nangle_weight = {gpu}\n"));
    }
    for noise in ["kinect", "none"] {
        cases.push(format!("[source.sim]\nnoise = \"{noise}\"\n").replace("[source.sim]\n", ""));
    }
    cases.push(slm("output = \"null\""));
    cases.push(slm(&format!(
        "output = \"png\"\npath = {:?}",
        png.display().to_string()
    )));
    cases.push(slm(&format!(
        "output = \"raw\"\npath = {:?}\ngamma = 2.0",
        raw.display().to_string()
    )));
    cases.push(slm("output = \"window\"\ncolour_sequential = true"));
    cases.push(slm("output = \"null\"\n[slms.geometry]\nwidth = 32\nheight = 32\npitch_m = 8e-6\nbit_depth = 10"));
    cases.push(slm("output = \"null\"\nwavelengths_m = [532e-9]"));
    for level in ["error", "warn", "info", "debug", "trace"] {
        cases.push(format!(
            "[logging]\nlevel = \"{level}\"\njournald = \"off\"\n"
        ));
    }
    // Every fault drill, and faults the checker must refuse (no duration, no such camera).
    let fault = |body: &str| format!("[[faults]]\n{body}\n");
    cases.push(fault("camera = 0\nat_capture = 2\nfault = \"stop\""));
    cases.push(fault(
        "camera = 1\nafter_s = 0.1\nfault = \"stall\"\nduration_s = 0.1",
    ));
    cases.push(fault(
        "camera = 0\nat_capture = 1\nfault = \"garbage\"\ngarbage = \"wrong_size\"",
    ));
    cases.push(fault(
        "camera = 1\nat_capture = 1\nfault = \"timestamp_jump\"\njump_us = -5000",
    ));
    cases.push(fault(
        "camera = 0\nat_capture = 1\nfault = \"disappear\"\nduration_s = 0.1",
    ));
    cases.push(fault("camera = 1\nafter_s = 0.1\nfault = \"panic\""));
    cases.push(fault("slm = 0\nat_frame = 1\nfault = \"panic\""));
    cases.push(fault(
        "slm = 0\nat_frame = 0\nfault = \"block\"\nduration_s = 0.05",
    ));
    cases.push(fault("slm = 0\nat_frame = 1\nfault = \"error\""));
    cases.push(fault("camera = 0\nfault = \"stall\""));
    cases.push(fault("camera = 2\nat_capture = 1\nfault = \"stop\""));
    cases.push(fault(
        "camera = 0\nslm = 0\nat_capture = 1\nfault = \"panic\"",
    ));
    cases.push(fault(
        "slm = 0\nat_frame = 1\nfault = \"garbage\"\ngarbage = \"random_depth\"",
    ));
    // The control endpoint on a Unix socket, on loopback, and beyond it with and without a
    // token; cameras named on a synthetic rig.
    let control = |body: &str| format!("[control]\nenabled = true\n{body}\n");
    cases.push(control("listen = \"unix:ctl.sock\""));
    cases.push(control("listen = \"127.0.0.1:0\""));
    cases.push(control("listen = \"0.0.0.0:0\""));
    cases.push(control(
        "listen = \"0.0.0.0:0\"\ntoken = \"a-long-enough-secret\"",
    ));
    cases.push(control("listen = \"0.0.0.0:0\"\ntoken = \"short\""));
    cases.push("[[cameras]]\nserial = \"000123\"\n".into());
    cases.push("[preview]\ndir = \"preview\"\n".into());
    // A split rig, run as its fusion host (the CGH host never comes: the fusion host starts and
    // reports it missing), and the split rig's rules.
    let port = |_| {
        std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .expect("a free port")
    };
    let host = |name: &str, rest: &str, p: u16| {
        format!(
            "[[distribution.hosts]]\nname = \"{name}\"\nendpoint = \"tcp/127.0.0.1:{p}\"\n{rest}\n"
        )
    };
    let split = |head: &str, hosts: &str| format!("[distribution]\n{head}\n{hosts}");
    let (p1, p2) = (port(1), port(2));
    let two = host("fuse", "fusion = true", p1) + &host("cgh", "viewers = [0]", p2);
    cases.push(split("rig = \"agree\"\nlease_ms = 500", &two));
    cases.push(split(
        "",
        &(host("fuse", "fusion = true\nviewers = [0]", port(3))
            + &host("cgh", "listen = \"tcp/127.0.0.1:0\"", port(4))),
    ));
    cases.push(split("", &host("fuse", "fusion = true", p1)));
    cases.push(split(
        "",
        &(host("fuse", "fusion = true", p1) + &host("cgh", "fusion = true", p2)),
    ));
    cases.push(split("", &(host("fuse", "", p1) + &host("cgh", "", p2))));
    cases.push(split(
        "",
        &(host("fuse", "fusion = true", p1) + &host("fuse", "", p2)),
    ));
    cases.push(split(
        "",
        &(host("fuse", "fusion = true", p1) + &host("cgh", "viewers = [3]", p2)),
    ));
    cases.push(split(
        "",
        &(host("fuse", "fusion = true\nviewers = [0]", p1) + &host("cgh", "viewers = [0]", p2)),
    ));
    cases.push(split("lease_ms = 50", &two));
    cases.push(split("rig = \"two words\"", &two));
    cases.push(split(
        "",
        &(host("fuse", "fusion = true", p1)
            + "[[distribution.hosts]]\nname = \"cgh\"\nendpoint = \"udp/127.0.0.1:9\"\n"),
    ));
    cases.push(split("", &(two.clone() + "metrics_listen = \"nowhere\"\n")));
    // An SLM on another host than the one computing its slot; a host that is not there; an SLM
    // host on a rig in one process.
    cases.push(split("", &two) + &slm("output = \"null\"\nhost = \"fuse\""));
    cases.push(split("", &two) + &slm("output = \"null\"\nhost = \"nope\""));
    cases.push(slm("output = \"null\"\nhost = \"fuse\""));
    // Every file written and checked first; then `run` on all of them, a few at a time (most
    // of a short run is start-up and waiting, so they overlap well).
    let mut files = Vec::new();
    for (i, case) in cases.iter().enumerate() {
        // The noise keys belong in [source.sim]: spliced into the base's table.
        let text = if case.starts_with("noise") {
            base.replace("loop_frames = 1\n", &format!("loop_frames = 1\n{case}"))
        } else {
            format!("{base}{case}")
        };
        let path = dir.join(format!("case{i}.toml"));
        std::fs::write(&path, &text).expect("write");
        let checked = check(&path);
        files.push((case, path, checked));
    }
    let mut accepted = 0;
    for batch in files.chunks(4) {
        let children: Vec<_> = batch
            .iter()
            .map(|(case, path, _)| {
                // A split rig starts as its fusion host.
                let host: &[&str] = if case.contains("[distribution]") {
                    &["--host", "fuse"]
                } else {
                    &[]
                };
                Command::new(env!("CARGO_BIN_EXE_holorig"))
                    .args(["run", "--duration", "0.3", "--no-status"])
                    .args(host)
                    .arg("--config")
                    .arg(path)
                    .env_remove("NOTIFY_SOCKET")
                    .stdout(std::process::Stdio::piped())
                    .stderr(std::process::Stdio::piped())
                    .spawn()
                    .expect("run holorig")
            })
            .collect();
        for ((case, path, checked), child) in batch.iter().zip(children) {
            let run = child.wait_with_output().expect("wait for holorig");
            let name = path.display().to_string();
            // `holorig run` puts its name before the first line of an error.
            let run_err = String::from_utf8_lossy(&run.stderr).replace("holorig: ", "");
            let check_err = String::from_utf8_lossy(&checked.stderr).into_owned();
            assert_eq!(
                checked.status.success(),
                run.status.success(),
                "{case}\ncheck-config:\n{check_err}\nrun:\n{run_err}"
            );
            if checked.status.success() {
                accepted += 1;
            } else {
                let first = |e: &str| error_lines(e, &name).into_iter().next();
                assert!(first(&check_err).is_some(), "{case}: located: {check_err}");
                assert_eq!(first(&check_err), first(&run_err), "{case}\n{run_err}");
            }
        }
    }
    // Most of the cases start: the test would pass vacuously if none did.
    assert!(accepted >= 30, "{accepted} of {} accepted", cases.len());
}
