//! `holorig run`'s progress watchdog end to end: an SLM whose `present` blocks (a fault drill)
//! stalls its display stage; the run logs it once naming the stage, the status line names it,
//! the metrics count it, and a thread dump with every thread's backtrace lands in the rig
//! file's `stall_dump_dir`. The other viewer's holograms keep coming.

use crate::common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const RIG: &str = "[source.sim]\nframes = 1000000\nloop_frames = 2\n\
    [fusion]\npoint_budget = 1500\nbackground_frames = 1\n\
    [hologram]\nwidth = 48\nheight = 48\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
    [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n\
    [[viewers]]\nposition_m = [0.9, 0.2, 1.0]\n\
    [[slms]]\n[[slms]]\n\
    [logging]\nlevel = \"info\"\n\
    [pipeline]\nstage_stall_s = 2.0\nstall_dump_dir = \"dumps\"\n\
    [[faults]]\nslm = 1\nat_frame = 2\nfault = \"block\"\nduration_s = 600.0\n";

/// The child's stderr cut at every newline and carriage return: the status line is redrawn
/// after a carriage return and ends no line of its own.
fn segments(child: &mut std::process::Child) -> std::sync::mpsc::Receiver<String> {
    use std::io::Read;
    let mut err = child.stderr.take().expect("stderr piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let (mut buf, mut part) = ([0u8; 4096], Vec::new());
        while let Ok(n) = err.read(&mut buf) {
            if n == 0 {
                break;
            }
            for &b in &buf[..n] {
                if b == b'\n' || b == b'\r' {
                    let seg = String::from_utf8_lossy(&part).into_owned();
                    part.clear();
                    if !seg.is_empty() && tx.send(seg).is_err() {
                        return;
                    }
                } else {
                    part.push(b);
                }
            }
        }
    });
    rx
}

/// A deadline for failing on a loaded machine, not a timing check.
const DEADLINE: Duration = Duration::from_secs(240);

#[test]
fn a_stage_that_stops_making_progress_is_named_counted_and_dumped() {
    let dir = common::scratch("stall-cli");
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, RIG).expect("rig file");
    std::fs::create_dir_all(dir.join("dumps")).expect("dump dir");
    let mut child = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
        .arg("--config")
        .arg(&rig)
        .args([
            "--metrics-addr",
            "127.0.0.1:0",
            "--status",
            "--status-interval",
            "0.5",
        ])
        .env_remove("HOLORIG_LOG")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("JOURNAL_STREAM")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start holorig run");
    let rx = segments(&mut child);
    // Killed if the test fails: a blocked SLM would keep it running for ten minutes.
    let mut child = KillOnDrop(child);
    let mut seen = Vec::new();
    // A segment holding every needle.
    let mut wait = |needles: &[&str]| -> String {
        let t0 = Instant::now();
        while t0.elapsed() < DEADLINE {
            if let Ok(line) = rx.recv_timeout(Duration::from_millis(200)) {
                seen.push(line.clone());
                if needles.iter().all(|n| line.contains(n)) {
                    return line;
                }
            }
        }
        panic!("no stderr line with {needles:?}; got:\n{}", seen.join("\n"));
    };
    let addr = common::metrics_addr(&wait(&["metrics at http://"]));
    let logged = wait(&["stage display-1 stalled"]);
    assert!(logged.contains("nothing finished for"), "{logged}");
    assert!(logged.contains("thread dump: "), "{logged}");
    // The status line (redrawn after a carriage return, no newline).
    let status = wait(&["STALLED ", "display-1"]);
    assert!(
        status
            .split("STALLED ")
            .nth(1)
            .is_some_and(|l| l.contains("display-1")),
        "{status}"
    );
    let t0 = Instant::now();
    let body = loop {
        let body = common::scrape_metrics(&addr);
        let stalls =
            common::metric_sample(&body, "holorig_stage_stalls_total{stage=\"display-1\"}");
        if stalls == Some(1.0) {
            break body;
        }
        assert!(t0.elapsed() < DEADLINE, "stall never counted:\n{body}");
        std::thread::sleep(Duration::from_millis(200));
    };
    let stalled =
        common::metric_sample(&body, "holorig_stage_stalled_seconds{stage=\"display-1\"}")
            .expect("stalled seconds");
    assert!(stalled >= 2.0, "{stalled}");
    assert_eq!(
        common::metric_sample(&body, "holorig_stage_stalls_total{stage=\"display-0\"}"),
        Some(0.0),
        "the healthy viewer's display is not stalled"
    );
    // The healthy viewer goes on while the other's display is stuck.
    let shown = |b: &str| {
        common::metric_sample(b, "holorig_stage_processed_total{stage=\"display-0\"}")
            .unwrap_or(0.0)
    };
    let before = shown(&body);
    let t1 = Instant::now();
    while shown(&common::scrape_metrics(&addr)) <= before {
        assert!(t1.elapsed() < DEADLINE, "the healthy viewer stopped too");
        std::thread::sleep(Duration::from_millis(200));
    }
    // The dump: every thread, the stuck one among them, with gdb's backtraces. (On a loaded
    // machine the fusion's first set may take longer than the limit too: its dump comes first.)
    let t2 = Instant::now();
    let text = loop {
        let dumps: Vec<_> = std::fs::read_dir(dir.join("dumps"))
            .expect("dump dir")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.to_string_lossy().contains("stall-display-1-"))
            .collect();
        let text = dumps
            .first()
            .map(|p| std::fs::read_to_string(p).unwrap_or_default())
            .unwrap_or_default();
        if text.contains(holorig_services::stall::DUMP_END) {
            break text;
        }
        assert!(
            t2.elapsed() < DEADLINE,
            "no finished dump in {dumps:?}:\n{text}"
        );
        std::thread::sleep(Duration::from_millis(300));
    };
    assert!(
        text.starts_with("holorig thread dump: stage display-1 stalled"),
        "{text}"
    );
    assert!(
        text.contains(" display-1 "),
        "the stuck thread listed:\n{text}"
    );
    assert!(
        text.contains("\"display-1\""),
        "gdb names the stuck thread:\n{text}"
    );
    let _ = Command::new("kill")
        .args(["-TERM", &child.0.id().to_string()])
        .status();
    let t3 = Instant::now();
    while child.0.try_wait().expect("wait").is_none() {
        assert!(
            t3.elapsed() < Duration::from_secs(60),
            "holorig run did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}
