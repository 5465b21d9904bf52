//! `holorig run` end to end: the built-in rig file, sd_notify against a socket the test listens
//! on, SIGTERM with the `[[slms]]` file outputs, located rig-file errors, SIGHUP reloads (viewer
//! positions, log level, a broken file) and the Prometheus endpoint.

use crate::common;

use holorig_core::scratch::ScratchDir;
use holorig_slm::raw::RawReader;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

/// A small live rig: real-time sim (long enough never to end in a test), one background frame,
/// small single-wavelength holograms, info logs.
const SMALL: &str = "[source.sim]\nframes = 100000\nreal_time = true\nloop_frames = 2\n\
    [fusion]\npoint_budget = 2000\nbackground_frames = 1\n\
    [hologram]\nwidth = 256\nheight = 192\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
    [logging]\nlevel = \"info\"\n";

/// The default rig's viewer positions, world metres.
const VIEWERS: [[f64; 3]; 3] = [
    [0.766044443118978, -0.6427876096865393, 1.0],
    [1.0, 0.0, 1.0],
    [0.766044443118978, 0.6427876096865393, 1.0],
];

/// [`SMALL`] with these viewers and one `[[slms]]` per viewer from `slm(k)` (TOML lines).
fn small(viewers: &[[f64; 3]], slm: impl Fn(usize) -> String) -> String {
    let mut s = SMALL.to_string();
    for (k, p) in viewers.iter().enumerate() {
        s += &format!("[[viewers]]\nposition_m = {p:?}\n");
        s += &format!("[[slms]]\n{}\n", slm(k));
    }
    s
}

/// A pixel of the small rig's holograms, bytes per raw frame (16-byte frame header).
const RAW_FRAME: u64 = 16 + 256 * 192;

fn scratch(name: &str) -> ScratchDir {
    common::scratch(&format!("run-{name}"))
}

/// A running `holorig run` with its stderr lines and the notifications it sent.
struct Run {
    child: Child,
    stderr: Receiver<String>,
    notes: Option<Receiver<String>>,
}

/// Start `holorig run ARGS` in `dir` (its working directory), without `HOLORIG_LOG` (the rig
/// file's level holds); with `notify`, a NOTIFY_SOCKET in `dir` is bound and its datagrams
/// collected, and `WATCHDOG_USEC` set to `watchdog_us` when given.
fn start(dir: &Path, args: &[&str], notify: bool, watchdog_us: Option<u64>) -> Run {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_holorig"));
    cmd.arg("run")
        .args(args)
        .current_dir(dir)
        .env_remove("HOLORIG_LOG")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("WATCHDOG_PID")
        .env_remove("JOURNAL_STREAM")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let notes = notify.then(|| {
        let path = dir.join("notify.sock");
        let sock = UnixDatagram::bind(&path).expect("bind the notify socket");
        cmd.env("NOTIFY_SOCKET", &path);
        if let Some(us) = watchdog_us {
            cmd.env("WATCHDOG_USEC", us.to_string());
        }
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 4096];
            while let Ok(n) = sock.recv(&mut buf) {
                if tx
                    .send(String::from_utf8_lossy(&buf[..n]).into_owned())
                    .is_err()
                {
                    break;
                }
            }
        });
        rx
    });
    let mut child = cmd.spawn().expect("start holorig run");
    let stderr = common::stderr_lines(&mut child);
    Run {
        child,
        stderr,
        notes,
    }
}

/// A test that fails leaves no `holorig run` behind (it would run on, writing into a scratch
/// directory already removed).
impl Drop for Run {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

impl Run {
    /// Wait for the first stderr line containing `needle` (lines before it are kept in `seen`).
    fn wait_line(&self, needle: &str, timeout: Duration, seen: &mut Vec<String>) -> String {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Ok(line) = self.stderr.recv_timeout(Duration::from_millis(200)) {
                let hit = line.contains(needle);
                seen.push(line.clone());
                if hit {
                    return line;
                }
            }
        }
        panic!(
            "no stderr line with {needle:?} in {timeout:?}; got:\n{}",
            seen.join("\n")
        );
    }

    /// Wait for a notification starting with `prefix`; every one received is kept in `seen`.
    fn wait_note(&self, prefix: &str, timeout: Duration, seen: &mut Vec<String>) {
        let rx = self.notes.as_ref().expect("a notify socket");
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Ok(n) = rx.recv_timeout(Duration::from_millis(200)) {
                let hit = n.starts_with(prefix);
                seen.push(n);
                if hit {
                    return;
                }
            }
        }
        panic!("no {prefix:?} notification in {timeout:?}; got {seen:?}");
    }

    fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("kill")
            .success();
        assert!(ok, "kill -{sig}");
    }

    /// Wait for the exit (at most `timeout`); the status and stdout.
    fn finish(mut self, timeout: Duration) -> (std::process::ExitStatus, String) {
        let t0 = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                let mut out = String::new();
                if let Some(mut s) = self.child.stdout.take() {
                    use std::io::Read;
                    let _ = s.read_to_string(&mut out);
                }
                return (status, out);
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                panic!("holorig run did not exit within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

#[test]
fn without_a_config_the_built_in_rig_file_runs_from_any_directory() {
    let dir = scratch("builtin");
    let run = start(
        &dir,
        &["--duration", "3", "--metrics-addr", "127.0.0.1:0"],
        false,
        None,
    );
    let (status, stdout) = run.finish(Duration::from_secs(300));
    assert!(status.success(), "exit {status:?}\n{stdout}");
    // The built-in rig's sim runs 15 frames: the run ends at them or at the duration.
    assert!(
        stdout.contains("stopped after")
            && (stdout.contains("(duration)") || stdout.contains("(end of the sources)")),
        "{stdout}"
    );
    for stage in [
        "camera-0",
        "camera-7",
        "group",
        "fuse",
        "cgh-0",
        "display-2",
    ] {
        assert!(
            stdout.lines().any(|l| l.starts_with(stage)),
            "no {stage} row in the report:\n{stdout}"
        );
    }
}

/// Run `holorig run --config dir/rig.toml` with `text` as the rig file to its exit; the status
/// and stderr.
fn run_to_exit(dir: &Path, text: &str) -> (std::process::ExitStatus, String) {
    let config = dir.join("rig.toml");
    std::fs::write(&config, text).expect("write config");
    let out = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args([
            "run",
            "--config",
            config.to_str().unwrap(),
            "--duration",
            "1",
        ])
        .current_dir(dir)
        .env_remove("NOTIFY_SOCKET")
        .output()
        .expect("run holorig");
    (
        out.status,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_bad_key_or_value_fails_with_its_file_line_and_column() {
    let dir = scratch("bad");
    let name = dir.join("rig.toml").display().to_string();
    let (status, err) = run_to_exit(&dir, &format!("{SMALL}[cgh]\nzone = \"near\"\n"));
    assert!(!status.success());
    assert!(err.contains(&format!("{name}:16:8: cgh.zone:")), "{err}");
    let (status, err) = run_to_exit(&dir, &format!("{SMALL}[pipeline]\nqueue_deep = 2\n"));
    assert!(!status.success());
    assert!(
        err.contains(&format!("{name}:16:1: pipeline.queue_deep:")),
        "{err}"
    );
    // Of the right type, but out of range: refused, located.
    let (status, err) = run_to_exit(&dir, &format!("{SMALL}[cgh]\ncull_cell_px = 0.0\n"));
    assert!(!status.success());
    assert!(
        err.contains(&format!("{name}:16:16: cgh.cull_cell_px:")),
        "{err}"
    );
    assert!(err.contains("positive number of pixels"), "{err}");
    // A LUT file of the wrong length names the SLM and the LUT.
    std::fs::write(dir.join("short.lut"), "0 1 2\n").unwrap();
    let (status, err) = run_to_exit(&dir, &small(&VIEWERS, |_| "luts = [\"short.lut\"]".into()));
    assert!(!status.success());
    assert!(
        err.contains("slms[0].luts[0]: ") && err.contains("3 entries"),
        "{err}"
    );
}

#[test]
fn notifications_arrive_in_order_with_the_watchdog() {
    let dir = scratch("notify");
    let (run, _) = start_small(&dir, &[], Some(2_000_000));
    let mut notes = Vec::new();
    run.wait_note("READY=1", Duration::from_secs(120), &mut notes);
    let ready = notes.len() - 1;
    // The watchdog is petted once the fusion has made progress (slow on a loaded machine).
    run.wait_note("WATCHDOG=1", Duration::from_secs(240), &mut notes);
    let watchdog = notes.len() - 1;
    run.signal("TERM");
    run.wait_note("STOPPING=1", Duration::from_secs(60), &mut notes);
    let (status, stdout) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "exit {status:?}\n{stdout}");
    assert!(notes[ready].contains("STATUS="), "{notes:?}");
    // Looped cameras fuse within the first sample, so the first pet may come before the first
    // status update: both follow READY, and the status updates go on.
    assert!(watchdog > ready, "{notes:?}");
    assert!(
        notes[ready + 1..]
            .iter()
            .any(|n| n.starts_with("STATUS=") && n.contains("capture sets fused")),
        "no STATUS after READY: {notes:?}"
    );
    assert!(
        notes[..ready].iter().all(|n| !n.contains("WATCHDOG=1")),
        "WATCHDOG before READY: {notes:?}"
    );
}

#[test]
fn a_stalled_stage_stops_the_watchdog_pets_while_the_fusion_goes_on() {
    let dir = scratch("stall-watchdog");
    // Viewer 1's SLM blocks for ten minutes at its second frame: its display stage stalls
    // while the fusion and viewer 0 go on.
    let text = small(&VIEWERS[..2], |_| String::new())
        + "[pipeline]\nstage_stall_s = 2.0\nstall_dump_dir = \"dumps\"\n\
           [[faults]]\nslm = 1\nat_frame = 2\nfault = \"block\"\nduration_s = 600.0\n";
    let (run, _) = start_with(&dir, &text, &[], Some(1_000_000));
    let mut notes = Vec::new();
    run.wait_note("WATCHDOG=1", Duration::from_secs(240), &mut notes);
    // Pets every half interval (0.5 s) while all goes well; then the stall is named.
    let t0 = Instant::now();
    let stalled_at = loop {
        let rx = run.notes.as_ref().expect("notify socket");
        if let Ok(n) = rx.recv_timeout(Duration::from_millis(200)) {
            let stalled = n.starts_with("STATUS=") && stalled_names(&n, "display-1");
            notes.push(n);
            if stalled {
                break notes.len();
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(240),
            "never stalled: {notes:?}"
        );
    };
    // Three more status updates with the stall on (a thread dump freezes the process for
    // seconds while gdb reads it): statuses go on, pets do not.
    let t1 = Instant::now();
    while notes[stalled_at..]
        .iter()
        .filter(|n| n.starts_with("STATUS="))
        .count()
        < 3
    {
        let rx = run.notes.as_ref().expect("notify socket");
        if let Ok(n) = rx.recv_timeout(Duration::from_millis(200)) {
            notes.push(n);
        }
        assert!(
            t1.elapsed() < Duration::from_secs(120),
            "no status: {notes:?}"
        );
    }
    let after = &notes[stalled_at..];
    assert!(
        after.iter().all(|n| !n.contains("WATCHDOG=1")),
        "petted while a stage is stalled: {after:?}"
    );
    assert!(
        after
            .iter()
            .all(|n| !n.starts_with("STATUS=") || stalled_names(n, "display-1")),
        "every status names the stalled stage: {after:?}"
    );
    run.signal("TERM");
    let (status, stdout) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "exit {status:?}\n{stdout}");
}

/// Whether a status line's `STALLED a, b` list names `stage`.
fn stalled_names(line: &str, stage: &str) -> bool {
    line.split("STALLED ")
        .nth(1)
        .is_some_and(|l| l.split(", ").any(|s| s.trim() == stage))
}

/// `holorig run --config dir/rig.toml (the small rig, null outputs) --metrics-addr
/// 127.0.0.1:0 EXTRA...` with a notify socket (and `WATCHDOG_USEC` = `watchdog_us`); the run
/// and the config's path.
fn start_small(dir: &Path, extra: &[&str], watchdog_us: Option<u64>) -> (Run, PathBuf) {
    start_with(dir, &small(&VIEWERS, |_| String::new()), extra, watchdog_us)
}

/// [`start_small`] with `text` as the rig file.
fn start_with(dir: &Path, text: &str, extra: &[&str], watchdog_us: Option<u64>) -> (Run, PathBuf) {
    let config = dir.join("rig.toml");
    std::fs::write(&config, text).expect("write config");
    let mut args = vec![
        "--config",
        config.to_str().unwrap(),
        "--metrics-addr",
        "127.0.0.1:0",
    ];
    args.extend_from_slice(extra);
    let run = start(dir, &args, true, watchdog_us);
    (run, config)
}

/// The small rig with every SLM `output` ("png": into `out/`, "raw": `out/viewerK.raw`).
fn small_with_output(output: &str, viewers: &[[f64; 3]]) -> String {
    small(viewers, |k| match output {
        "raw" => format!("output = \"raw\"\npath = \"out/viewer{k}.raw\""),
        _ => format!("output = \"{output}\"\npath = \"out\""),
    })
}

/// [`start_small`] with every SLM writing `output` into `dir/out`, waited for until READY; the
/// run, the config's and the output's paths.
fn start_ready(dir: &Path, output: &str) -> (Run, PathBuf, PathBuf) {
    let out = dir.join("out");
    let (run, config) = start_with(dir, &small_with_output(output, &VIEWERS), &[], None);
    let mut notes = Vec::new();
    run.wait_note("READY=1", Duration::from_secs(120), &mut notes);
    (run, config, out)
}

#[test]
fn sigterm_stops_cleanly_with_whole_raw_frames() {
    let dir = scratch("sigterm");
    let (run, _, out) = start_ready(&dir, "raw");
    // Wait until every viewer's stream holds a frame, then stop it mid-run.
    let t0 = Instant::now();
    let frame = RAW_FRAME;
    while (0..3).any(|k| {
        std::fs::metadata(out.join(format!("viewer{k}.raw"))).map_or(0, |m| m.len()) < 28 + frame
    }) {
        assert!(t0.elapsed() < Duration::from_secs(180), "no frames written");
        std::thread::sleep(Duration::from_millis(100));
    }
    run.signal("TERM");
    let (status, stdout) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "exit {status:?}\n{stdout}");
    assert!(stdout.contains("(signal)"), "{stdout}");
    for k in 0..3 {
        let path = out.join(format!("viewer{k}.raw"));
        let len = std::fs::metadata(&path).expect("raw file").len();
        assert_eq!((len - 28) % frame, 0, "{}: a partial frame", path.display());
        let mut r = RawReader::open(&path).expect("header");
        let mut f = holorig_core::slm::SlmFrame::default();
        let mut frames = 0;
        while r.read_into(&mut f).expect("whole frames") {
            assert_eq!(f.viewer, k);
            assert_eq!((f.width, f.height, f.planes.len()), (256, 192, 1));
            frames += 1;
        }
        assert!(frames >= 1 && frames as u64 == (len - 28) / frame);
    }
}

/// True when `bytes` is a whole PNG: the signature first and the IEND chunk last.
fn whole_png(bytes: &[u8]) -> bool {
    const IEND: [u8; 12] = [0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82];
    bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.ends_with(&IEND)
}

#[test]
fn sighup_rereads_the_rig_file_and_says_what_it_applied() {
    let dir = scratch("sighup");
    let (run, config, out) = start_ready(&dir, "png");
    let mut seen = Vec::new();
    run.wait_line("pipeline started", Duration::from_secs(30), &mut seen);
    // At info, the per-second status is not logged (it is at debug).
    std::thread::sleep(Duration::from_millis(2500));
    while let Ok(l) = run.stderr.try_recv() {
        seen.push(l);
    }
    assert!(seen.iter().all(|l| !l.contains("status: ")), "{seen:?}");
    let mut viewers = VIEWERS;
    viewers[0] = [0.0, -1.0, 1.1];
    let moved = small_with_output("png", &viewers)
        .replace("point_budget = 2000", "point_budget = 3000")
        .replace("level = \"info\"", "level = \"debug\"");
    std::fs::write(&config, moved).expect("rewrite config");
    run.signal("HUP");
    let line = run.wait_line("configuration re-read", Duration::from_secs(30), &mut seen);
    assert!(
        line.contains("viewer 0 moved to [0.0, -1.0, 1.1] m"),
        "{line}"
    );
    assert!(line.contains("log level debug"), "{line}");
    assert!(!line.contains("viewer 1 moved"), "{line}");
    assert!(
        line.contains("needs a restart to change: [fusion]"),
        "{line}"
    );
    // The new level is in force: the status comes at debug now.
    let status = run.wait_line("status: ", Duration::from_secs(30), &mut seen);
    assert!(status.contains("DEBUG"), "{status}");
    // A broken file is refused with its location and the run goes on.
    std::fs::write(&config, "[fusion]\nvoxel_m = -1\n").expect("break config");
    run.signal("HUP");
    let refused = run.wait_line(
        "configuration not re-read",
        Duration::from_secs(30),
        &mut seen,
    );
    let located = format!("{}:2:11: fusion.voxel_m", config.display());
    let t0 = Instant::now();
    while !refused.contains(&located) && !seen.iter().any(|l| l.contains(&located)) {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "no {located} in {seen:?}"
        );
        if let Ok(l) = run.stderr.recv_timeout(Duration::from_millis(200)) {
            seen.push(l);
        }
    }
    let t0 = Instant::now();
    while std::fs::read_dir(&out).map_or(0, |d| d.count()) < 3 {
        assert!(t0.elapsed() < Duration::from_secs(180), "no PNG written");
        std::thread::sleep(Duration::from_millis(100));
    }
    run.signal("TERM");
    let (status, stdout) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "exit {status:?}\n{stdout}");
    let mut pngs = 0;
    for e in std::fs::read_dir(&out).expect("out dir") {
        let p = e.expect("entry").path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.ends_with("_520nm.png"), "unexpected file {name}");
        assert!(
            whole_png(&std::fs::read(&p).expect("read")),
            "{name}: not a whole PNG"
        );
        pngs += 1;
    }
    assert!(pngs >= 3);
}

use common::scrape_metrics as scrape;

/// The value of the sample `name{labels}`; it must be there.
fn sample(body: &str, series: &str) -> f64 {
    common::metric_sample(body, series).unwrap_or_else(|| panic!("no {series} in\n{body}"))
}

#[test]
fn the_metrics_endpoint_serves_prometheus_text_that_grows() {
    let dir = scratch("metrics");
    let (run, _) = start_small(&dir, &["--duration", "200"], None);
    let mut seen = Vec::new();
    let line = run.wait_line("metrics at http://", Duration::from_secs(120), &mut seen);
    let addr = common::metrics_addr(&line);
    let mut notes = Vec::new();
    run.wait_note("READY=1", Duration::from_secs(120), &mut notes);
    // The first scrape once the fusion has put out a cloud (slow on a loaded machine), the
    // second once camera 0 has delivered more.
    let fused = "holorig_stage_processed_total{stage=\"fuse\"}";
    let camera = "holorig_stage_processed_total{stage=\"camera-0\"}";
    let t0 = Instant::now();
    let a = loop {
        let body = scrape(&addr);
        // The fps gauges appear with the first status interval, which looped cameras can
        // beat to the first fused set.
        if body.contains(fused)
            && sample(&body, fused) >= 1.0
            && body.contains("holorig_stage_fps{")
        {
            break body;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(240),
            "no capture set fused"
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    // The fps gauge covers the last status interval only: on a loaded machine camera 0 can
    // deliver nothing in one interval after delivering before, so wait for a scrape where
    // both have moved (seen: the counter grown and the gauge still 0 in the same scrape).
    let fps = "holorig_stage_fps{stage=\"camera-0\"}";
    let b = loop {
        std::thread::sleep(Duration::from_millis(1500));
        let body = scrape(&addr);
        if sample(&body, camera) > sample(&a, camera) && sample(&body, fps) > 0.0 {
            break body;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "camera 0 stalled (or its fps stayed 0)"
        );
    };
    // A request for another path is refused without stopping the server.
    {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(&addr).expect("connect");
        s.write_all(b"GET / HTTP/1.1\r\n\r\n").expect("request");
        let mut t = String::new();
        s.read_to_string(&mut t).expect("response");
        assert!(t.starts_with("HTTP/1.1 404"), "{t}");
    }
    run.signal("TERM");
    let (status, _) = run.finish(Duration::from_secs(60));
    assert!(status.success());

    assert_eq!(sample(&a, "holorig_up"), 1.0);
    for body in [&a, &b] {
        for l in body
            .lines()
            .filter(|l| !l.starts_with('#') && !l.is_empty())
        {
            let v: f64 = l.rsplit_once(' ').unwrap().1.parse().expect(l);
            assert!(v.is_finite() && v >= 0.0, "{l}");
        }
        for series in [
            "holorig_stage_fps{stage=\"fuse\"}",
            "holorig_stage_latency_seconds{stage=\"fuse\",quantile=\"0.99\"}",
            "holorig_stage_process_seconds{stage=\"cgh-0\",quantile=\"0.5\"}",
            "holorig_stage_dropped_total{stage=\"fuse\"}",
            "holorig_stage_queue_depth{stage=\"group\"}",
            "holorig_cgh_point_pixels_per_second",
            "holorig_camera_reacquired_total{camera=\"7\"}",
        ] {
            sample(body, series);
        }
    }
    // Counters never go back; time and camera 0's captures went on.
    for l in a.lines().filter(|l| !l.starts_with('#')) {
        let (series, v) = l.rsplit_once(' ').unwrap();
        if series.split('{').next().unwrap().ends_with("_total") {
            let v: f64 = v.parse().unwrap();
            assert!(sample(&b, series) >= v, "{series} went back");
        }
    }
    for series in [camera, "holorig_uptime_seconds"] {
        assert!(
            sample(&b, series) > sample(&a, series),
            "{series} did not grow"
        );
    }
    assert!(sample(&a, "holorig_fusion_points_out_total") > 0.0);
    assert!(sample(&b, fps) > 0.0);
}
