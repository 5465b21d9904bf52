//! Shared set-up of the end-to-end tests: a small but complete chain on the synthetic rig.
#![allow(dead_code)]

use glam::DVec3;
use holorig_cgh::HologramGeometry;
use holorig_core::scratch::ScratchDir;
use holorig_core::slm::SlmGeometry;
use holorig_fusion::prep::background::WorldBox;
use holorig_fusion::{FusionConfig, PrepConfig};
use holorig_pipeline::PipelineConfig;
use holorig_pipeline::group::GroupingConfig;
use holorig_pipeline::viewer::{HologramConfig, ViewerConfig};
use holorig_sim::scene::{Motion, ObjectGeometry, Scene, person};
use holorig_sim::{Pacing, RigConfig, SimRig};
use std::time::Duration;

/// The standard rig with a still person, delivering as fast as it can render.
pub fn still_rig(config: RigConfig) -> SimRig {
    let raw = holorig_sim::rig::load_default_calibration().expect("calibration");
    let scene = Scene::new(
        ObjectGeometry::Primitives(person()),
        Motion::still(0.4),
        2.2,
        2.8,
    );
    SimRig::new(
        RigConfig {
            pacing: Pacing::AsFastAsPossible,
            ..config
        },
        scene,
        &raw,
    )
    .expect("rig")
}

/// A small hologram for `viewers` viewers.
pub fn pipeline_config(
    rig: &SimRig,
    viewers: usize,
    side: u32,
    wavelengths: Vec<f64>,
) -> PipelineConfig {
    let mut grouping = GroupingConfig::for_rig(rig.grouping_offsets_us(), rig.config.fps);
    grouping.max_wait = rig.suggested_max_wait();
    let box_ = holorig_config::rig::FusionSection::default();
    PipelineConfig {
        grouping,
        fusion: FusionConfig {
            prep: PrepConfig {
                // The demo's box around the person (config/demo.toml).
                bounds: Some(WorldBox::from_corners_m(box_.roi_min_m, box_.roi_max_m)),
                ..PrepConfig::default()
            },
            point_budget: 3000,
            ..FusionConfig::default()
        },
        backgrounds: Vec::new(),
        depth_corrections: Vec::new(),
        hologram: HologramConfig::new(
            HologramGeometry {
                width: side,
                height: side,
                pitch_m: 8e-6,
            },
            wavelengths,
            0.02,
        ),
        viewers: (0..viewers)
            .map(|k| {
                let a = (k as f64 * 40.0 - 20.0).to_radians();
                ViewerConfig {
                    position_m: DVec3::new(a.cos(), a.sin(), 1.0),
                    up: DVec3::Z,
                }
            })
            .collect(),
        idle_slots: 0,
        queue_depth: 2,
        capture_timeout: Duration::from_millis(50),
        cgh_helper_threads: 1,
        fusion_threads: 0,
        start_order: Vec::new(),
        engines: std::sync::Arc::new(holorig_cgh::CpuEngines),
    }
}

/// The SLM geometry matching a pipeline configuration.
pub fn slm_geometry(config: &PipelineConfig) -> SlmGeometry {
    let g = config.hologram.geometry;
    SlmGeometry {
        width: g.width,
        height: g.height,
        pixel_pitch_m: g.pitch_m,
        wavelengths_m: config.hologram.wavelengths_m.clone(),
        bit_depth: 8,
    }
}

/// The recordings `holorig record` wrote into `dir` (`camK-SERIAL.mkv`), sorted: rig order for
/// up to ten cameras. Other files there (the sim's extrinsics.toml) are left out.
pub fn recordings_in(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .expect("the recordings' directory")
        .map(|e| e.expect("a directory entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "mkv"))
        .collect();
    files.sort();
    files
}

/// One request to a `holorig run` control socket: the status code and the JSON body.
pub fn control_call(
    sock: &std::path::Path,
    method: &str,
    path: &str,
    body: &str,
) -> (u16, serde_json::Value) {
    use std::io::{Read, Write};
    let mut s =
        std::os::unix::net::UnixStream::connect(sock).expect("connect to the control socket");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").expect("a response");
    let code = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (code, serde_json::from_str(body).expect("a JSON body"))
}

/// Start `holorig run --config RIG --duration 60 --no-status EXTRA...` (stdout piped, stderr
/// dropped) and wait (a bounded time) until its control socket `sock` is there.
pub fn run_until_control_socket(
    rig: &std::path::Path,
    extra: &[&str],
    sock: &std::path::Path,
) -> std::process::Child {
    use std::time::{Duration, Instant};
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
        .arg("--config")
        .arg(rig)
        .args(["--duration", "60", "--no-status"])
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start holorig run");
    let t0 = Instant::now();
    while !sock.exists() {
        assert!(t0.elapsed() < Duration::from_secs(60), "no control socket");
        std::thread::sleep(Duration::from_millis(50));
    }
    child
}

/// End a `holorig run` with SIGTERM: it must exit cleanly (status 0); its output.
pub fn sigterm(child: std::process::Child) -> std::process::Output {
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success(), "kill -TERM");
    let out = child.wait_with_output().expect("wait");
    assert!(out.status.success(), "{:?}", out.status);
    out
}

/// A fresh, empty scratch directory for test `name` of this process, removed (with what it
/// holds) when the guard drops, also when the test fails. Keep it alive while anything (a child
/// process, a thread) still uses the directory.
pub fn scratch(name: &str) -> ScratchDir {
    ScratchDir::new(name).expect("scratch dir")
}

/// The `IP:PORT` of a log line that says `... metrics at http://IP:PORT/metrics`.
pub fn metrics_addr(line: &str) -> String {
    line.split("http://")
        .nth(1)
        .and_then(|s| s.split('/').next())
        .expect("address")
        .to_string()
}

/// GET /metrics at `addr` (IP:PORT): the body, checked to be a 200 in the OpenMetrics text
/// format (which Prometheus scrapes).
pub fn scrape_metrics(addr: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).expect("connect to the metrics endpoint");
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .expect("request");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("response");
    let (head, body) = text.split_once("\r\n\r\n").expect("headers");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(
        head.contains("application/openmetrics-text; version=1.0.0"),
        "{head}"
    );
    assert!(body.ends_with("# EOF\n"), "{body}");
    body.to_string()
}

/// The value of the sample `series` (name and labels, exactly the part before the value), if
/// the metrics text has it.
pub fn metric_sample(body: &str, series: &str) -> Option<f64> {
    body.lines().filter(|l| !l.starts_with('#')).find_map(|l| {
        let (k, v) = l.rsplit_once(' ')?;
        (k == series).then(|| v.parse::<f64>().expect("a number"))
    })
}

/// The child's stderr, line by line, through a channel fed by a thread (so tests can wait on
/// lines with deadlines while the child runs).
pub fn stderr_lines(child: &mut std::process::Child) -> std::sync::mpsc::Receiver<String> {
    use std::io::BufRead;
    let err = child.stderr.take().expect("stderr piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(err).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}
