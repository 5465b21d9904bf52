//! `holorig run` with `[[faults]]` in the rig file: four of the eight synthetic cameras
//! misbehave (one stalls, one sends garbage, one's driver panics, one disappears and comes
//! back) and two of four SLMs (one panics, one blocks for ten minutes). The service keeps
//! running, each fault is counted in the metrics against exactly its own device, the healthy
//! viewers' holograms keep coming, and SIGTERM stops it with exit status 0 although an SLM is
//! still blocked (the stop deadline leaves that thread behind, named).

use crate::common;

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

/// An endless real-time sim, small holograms, four viewers with null SLMs, and the faults.
const RIG: &str = "[source.sim]\nframes = 1000000\nloop_frames = 2\n\
    [fusion]\npoint_budget = 1500\nbackground_frames = 1\n\
    [hologram]\nwidth = 48\nheight = 48\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
    [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n\
    [[viewers]]\nposition_m = [0.9, 0.2, 1.0]\n\
    [[viewers]]\nposition_m = [0.9, -0.2, 1.0]\n\
    [[viewers]]\nposition_m = [0.8, 0.4, 1.0]\n\
    [[slms]]\n[[slms]]\n[[slms]]\n[[slms]]\n\
    [logging]\nlevel = \"info\"\n\
    [pipeline]\nstall_dump_dir = \"dumps\"\n\
    [[faults]]\ncamera = 1\nat_capture = 20\nfault = \"stall\"\nduration_s = 3.0\n\
    [[faults]]\ncamera = 2\nat_capture = 20\nfault = \"garbage\"\ngarbage = \"wrong_size\"\n\
    [[faults]]\ncamera = 3\nat_capture = 20\nfault = \"panic\"\n\
    [[faults]]\ncamera = 4\nafter_s = 1.0\nfault = \"disappear\"\nduration_s = 1.5\n\
    [[faults]]\nslm = 0\nat_frame = 2\nfault = \"panic\"\n\
    [[faults]]\nslm = 1\nat_frame = 2\nfault = \"block\"\nduration_s = 600.0\n";

/// The cameras and SLMs the faults above name.
const FAULTY_CAMERAS: [usize; 4] = [1, 2, 3, 4];
const HEALTHY_DISPLAYS: [usize; 2] = [2, 3];

/// Deadlines for failing on a loaded machine, not timing checks.
const START: Duration = Duration::from_secs(180);
const FAULTS: Duration = Duration::from_secs(180);

use common::{metric_sample as sample, scrape_metrics as scrape};

fn camera(what: &str, k: usize) -> String {
    format!("holorig_camera_{what}_total{{camera=\"{k}\"}}")
}

fn stage(what: &str, name: &str) -> String {
    format!("holorig_stage_{what}_total{{stage=\"{name}\"}}")
}

/// Scrape until `done` holds for the body (every `what` failure shows the last body).
fn wait_metrics(addr: &str, what: &str, done: impl Fn(&str) -> bool) -> String {
    let t0 = Instant::now();
    loop {
        let body = scrape(addr);
        if done(&body) {
            return body;
        }
        assert!(t0.elapsed() < FAULTS, "{what}; last metrics:\n{body}");
        std::thread::sleep(Duration::from_millis(300));
    }
}

fn value(body: &str, series: &str) -> f64 {
    sample(body, series).unwrap_or_else(|| panic!("no {series} in\n{body}"))
}

/// Wait for a stderr line with `needle`; the lines read are kept in `seen`.
fn wait_line(rx: &Receiver<String>, needle: &str, seen: &mut Vec<String>) -> String {
    let t0 = Instant::now();
    while t0.elapsed() < START {
        if let Ok(line) = rx.recv_timeout(Duration::from_millis(200)) {
            seen.push(line.clone());
            if line.contains(needle) {
                return line;
            }
        }
    }
    panic!("no stderr line with {needle:?}; got:\n{}", seen.join("\n"));
}

fn finish(mut child: Child, timeout: Duration) -> (std::process::ExitStatus, String) {
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            let mut out = String::new();
            if let Some(mut s) = child.stdout.take() {
                let _ = s.read_to_string(&mut out);
            }
            return (status, out);
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            panic!("holorig run did not exit within {timeout:?} of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn faulty_cameras_and_slms_are_counted_and_survived_until_sigterm() {
    let dir = common::scratch("faults-cli");
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, RIG).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
        .arg("--config")
        .arg(&rig)
        .args(["--metrics-addr", "127.0.0.1:0", "--no-status"])
        .env_remove("HOLORIG_LOG")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("JOURNAL_STREAM")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start holorig run");
    let rx = common::stderr_lines(&mut child);
    let mut seen = Vec::new();
    let line = wait_line(&rx, "metrics at http://", &mut seen);
    let addr = common::metrics_addr(&line);
    // Each armed fault was logged at start (before the metrics line).
    let armed: Vec<&String> = seen.iter().filter(|l| l.contains("fault armed")).collect();
    assert_eq!(armed.len(), 6, "{seen:#?}");
    assert!(
        armed[0].contains("faults[0]: camera 1: stall for 3 s after 20 captures"),
        "{armed:?}"
    );
    assert!(
        armed[5].contains("faults[5]: SLM 1 (viewer1): block for 600 s at frame 2"),
        "{armed:?}"
    );

    // Every fault counted on its own device.
    let body = wait_metrics(&addr, "every fault counted", |b| {
        let at_least = |s: &str, n: f64| sample(b, s).is_some_and(|v| v >= n);
        at_least(&camera("stalls", 1), 1.0)
            && at_least(&camera("rejected", 2), 1.0)
            && at_least(&camera("restarts", 3), 1.0)
            && at_least(&camera("errors", 4), 1.0)
            && at_least(&stage("panics", "display-0"), 1.0)
            && at_least(&stage("processed", "display-1"), 2.0)
    });
    for k in 0..8 {
        let counts = ["errors", "rejected", "restarts"].map(|w| value(&body, &camera(w, k)));
        let expected = match k {
            2 => [0.0, counts[1], 0.0],
            3 => [0.0, 0.0, 1.0],
            4 => [counts[0], 0.0, 0.0],
            _ => [0.0; 3],
        };
        assert_eq!(counts, expected, "camera {k}: errors, rejected, restarts");
        // Stalls and timeouts are not checked for the healthy cameras: on a loaded machine a
        // healthy capture may take longer than the timeout too.
    }
    for st in [
        "fuse",
        "cgh-0",
        "cgh-1",
        "cgh-2",
        "cgh-3",
        "display-2",
        "display-3",
    ] {
        assert_eq!(value(&body, &stage("panics", st)), 0.0, "{st}");
    }
    assert_eq!(value(&body, &stage("panics", "display-0")), 1.0);
    assert_eq!(value(&body, "holorig_stuck_threads"), 0.0);

    // The healthy viewers' holograms keep coming, and so do the panicked SLM's; the blocked
    // SLM has shown its first two frames only.
    let shown = |b: &str, k: usize| value(b, &stage("processed", &format!("display-{k}")));
    let then = body.clone();
    let later = wait_metrics(&addr, "the holograms go on", |b| {
        HEALTHY_DISPLAYS.iter().chain(&[0]).all(|&k| {
            sample(b, &stage("processed", &format!("display-{k}"))) > Some(shown(&then, k) + 5.0)
        })
    });
    assert_eq!(
        shown(&later, 1),
        2.0,
        "display-1 is blocked in its third frame"
    );
    assert!(
        child.try_wait().expect("wait").is_none(),
        "the service still runs"
    );

    let ok = Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .expect("kill")
        .success();
    assert!(ok, "kill -TERM");
    // Three seconds of stop deadline, then the exit: far less than the ten-minute block.
    let (status, out) = finish(child, Duration::from_secs(120));
    assert!(status.success(), "exit status {status}; stdout:\n{out}");
    assert!(out.contains("(signal)"), "{out}");
    let faults = out
        .lines()
        .find(|l| l.starts_with("faults: "))
        .unwrap_or_else(|| panic!("no faults line in the final table:\n{out}"));
    for part in [
        "camera 1: ",
        "camera 2: ",
        "camera 3: ",
        "1 restarts",
        "camera 4: ",
        "display-0: 1 panics",
        "stuck at stop: display-1",
    ] {
        assert!(faults.contains(part), "{part:?} not in {faults:?}");
    }
    // A healthy camera may show timeouts or stalls on a loaded machine, never more.
    for part in faults.split("; ") {
        if let Some(k) = part
            .strip_prefix("camera ")
            .and_then(|p| p.split(':').next())
            .and_then(|k| k.parse::<usize>().ok())
            && !FAULTY_CAMERAS.contains(&k)
        {
            assert!(
                !["errors", "rejected", "restarts"]
                    .iter()
                    .any(|w| part.contains(w)),
                "{part:?}"
            );
        }
    }
}
