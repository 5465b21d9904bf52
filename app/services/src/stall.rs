//! The progress watchdog: a stage that has work (an item in hand, or items waiting) and
//! finishes nothing for `[pipeline] stage_stall_s` is stalled. Each stall is logged once, counted
//! (`holorig_stage_stalls_total`), named on the status line, stops the pets of systemd's watchdog
//! (so that systemd restarts a service that stays stuck), and leaves a thread dump: every
//! thread's name, state, kernel wait channel and backtrace (through `gdb`), written to a file
//! whose path the log line gives.

use holorig_pipeline::runtime::StageReport;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// One stage as the watchdog follows it.
#[derive(Debug)]
struct Watched {
    name: String,
    stalled: bool,
    stalls: u64,
    /// For a stage that feeds another ([`FEEDS`]): what that one had received, and since when
    /// (with this stage's processed count then).
    output: Option<(u64, Instant, u64)>,
}

/// Stages whose work reaches the next stage only when it succeeds: (stage, the stage it
/// feeds). A grouper that takes every frame and forms no set makes no progress although its
/// loop turns (the soak's stall); it is watched by what the next stage receives.
const FEEDS: &[(&str, &str)] = &[("group", "fuse")];

/// How a stage is stalled.
enum Stall {
    /// Work waiting, its loop not turning.
    Stuck,
    /// Taking items, passing none on.
    Silent {
        to: &'static str,
        taken: u64,
        for_s: f64,
    },
}

/// The watchdog over the stages' reports.
#[derive(Debug)]
pub struct StallWatch {
    limit_s: f64,
    dump_dir: PathBuf,
    stages: Vec<Watched>,
    /// The thread dump in progress (one at a time).
    dumping: Option<JoinHandle<()>>,
    /// Dumps written, in order.
    dumps: Vec<PathBuf>,
}

impl StallWatch {
    /// A watchdog with `limit` (zero: off), its dumps into `dump_dir` (default: the
    /// temporary folder).
    pub fn new(limit: Duration, dump_dir: Option<&Path>) -> Self {
        Self {
            limit_s: limit.as_secs_f64(),
            dump_dir: dump_dir.map_or_else(std::env::temp_dir, Path::to_path_buf),
            stages: Vec::new(),
            dumping: None,
            dumps: Vec::new(),
        }
    }

    /// Look at the stages' figures (taken now): a stage newly stalled is logged, counted and
    /// dumped; one that moves again is logged.
    pub fn tick(&mut self, stages: &[StageReport]) {
        self.tick_at(stages, Instant::now());
    }

    /// [`StallWatch::tick`] with the figures taken at `now`.
    pub fn tick_at(&mut self, stages: &[StageReport], now: Instant) {
        if self.limit_s <= 0.0 {
            return;
        }
        if self.stages.len() != stages.len()
            || self
                .stages
                .iter()
                .zip(stages)
                .any(|(w, s)| w.name != s.name)
        {
            self.stages = stages
                .iter()
                .map(|s| Watched {
                    name: s.name.clone(),
                    stalled: false,
                    stalls: 0,
                    output: None,
                })
                .collect();
        }
        let mut newly = Vec::new();
        for (k, s) in stages.iter().enumerate() {
            let stall = if s.stalled_s >= self.limit_s {
                Some(Stall::Stuck)
            } else {
                self.silent(k, s, stages, now)
            };
            let w = &mut self.stages[k];
            let was = std::mem::replace(&mut w.stalled, stall.is_some());
            match stall {
                Some(st) if !was => {
                    w.stalls += 1;
                    newly.push((s, st));
                }
                None if was => tracing::warn!(
                    stage = %w.name,
                    "stage {} makes progress again ({} processed)",
                    w.name,
                    s.processed
                ),
                _ => {}
            }
        }
        for (s, stall) in newly {
            let path = self.dump(&s.name, stages);
            let path = path.as_ref().map_or_else(
                || "skipped, one is being written".into(),
                |p| p.display().to_string(),
            );
            match stall {
                Stall::Stuck => tracing::error!(
                    stage = %s.name,
                    stalled_s = s.stalled_s,
                    "stage {} stalled: {} waiting{}, nothing finished for {:.1} s (limit {} s, {} processed); thread dump: {path}",
                    s.name,
                    s.queued,
                    if s.queued == 0 { " and an item in hand" } else { "" },
                    s.stalled_s,
                    self.limit_s,
                    s.processed,
                ),
                Stall::Silent { to, taken, for_s } => tracing::error!(
                    stage = %s.name,
                    "stage {} stalled: it took {taken} items and passed none on to {to} for {for_s:.1} s (limit {} s); thread dump: {path}",
                    s.name,
                    self.limit_s,
                ),
            }
        }
    }

    /// Stage `k` as a feeder: follows what its next stage received; a stall when it took items
    /// and that stage received none for the limit.
    fn silent(
        &mut self,
        k: usize,
        s: &StageReport,
        stages: &[StageReport],
        now: Instant,
    ) -> Option<Stall> {
        let to = FEEDS.iter().find(|(from, _)| *from == s.name)?.1;
        let received = stages.iter().find(|x| x.name == to)?.received;
        let w = &mut self.stages[k];
        match w.output {
            Some((r, since, taken_then)) if r == received => {
                let for_s = now.saturating_duration_since(since).as_secs_f64();
                let taken = s.processed.saturating_sub(taken_then);
                (for_s >= self.limit_s && taken > 0).then_some(Stall::Silent { to, taken, for_s })
            }
            _ => {
                w.output = Some((received, now, s.processed));
                None
            }
        }
    }

    /// The stages stalled now, by name.
    pub fn stalled(&self) -> Vec<&str> {
        self.stages
            .iter()
            .filter(|w| w.stalled)
            .map(|w| w.name.as_str())
            .collect()
    }

    /// Per stage (in the order of the last report), the stalls seen.
    pub fn counts(&self) -> Vec<u64> {
        self.stages.iter().map(|w| w.stalls).collect()
    }

    /// The dumps written or being written, in order.
    pub fn dumps(&self) -> &[PathBuf] {
        &self.dumps
    }

    /// Wait for the dump in progress, if any (for a clean stop and for tests).
    pub fn finish(&mut self) {
        if let Some(t) = self.dumping.take() {
            let _ = t.join();
        }
    }

    /// Start a thread dump for `stage` on a thread of its own (gdb takes seconds, and only
    /// one debugger can attach at a time: a dump asked for while one is written waits for it).
    fn dump(&mut self, stage: &str, stages: &[StageReport]) -> Option<PathBuf> {
        let before = self.dumping.take();
        let unix = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default()
            .as_secs();
        let safe: String = stage
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect();
        // Numbered too: two stalls within a second keep both dumps.
        let n = self.dumps.len();
        let path = self
            .dump_dir
            .join(format!("holorig-stall-{safe}-{unix}-{n}.txt"));
        let mut head = format!("holorig thread dump: stage {stage} stalled\n\nstages:\n");
        head.push_str("stage            processed   queued  stalled s\n");
        for s in stages {
            head.push_str(&format!(
                "{:<16} {:>9} {:>8} {:>10.1}\n",
                s.name, s.processed, s.queued, s.stalled_s
            ));
        }
        let p = path.clone();
        let spawned = std::thread::Builder::new()
            .name("stall-dump".into())
            .spawn(move || {
                if let Some(t) = before {
                    let _ = t.join();
                }
                if let Err(e) = write_dump(&p, &head) {
                    tracing::error!("thread dump {}: {e}", p.display());
                }
            });
        match spawned {
            Ok(t) => {
                self.dumping = Some(t);
                self.dumps.push(path.clone());
                Some(path)
            }
            Err(e) => {
                tracing::error!("thread dump: no thread for it: {e}");
                None
            }
        }
    }
}

/// Every thread of this process: name, state and wait channel from /proc, then gdb's
/// backtraces, into `path` after `head`.
pub fn write_dump(path: &Path, head: &str) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut out = std::fs::File::create(path)?;
    out.write_all(head.as_bytes())?;
    writeln!(out, "\nthreads (/proc/self/task):")?;
    let mut tasks: Vec<(u64, PathBuf)> = std::fs::read_dir("/proc/self/task")?
        .filter_map(|e| e.ok())
        .filter_map(|e| Some((e.file_name().to_str()?.parse().ok()?, e.path())))
        .collect();
    tasks.sort();
    let read = |p: &Path, f: &str| {
        std::fs::read_to_string(p.join(f))
            .map(|s| s.trim().to_string())
            .unwrap_or_default()
    };
    for (tid, p) in &tasks {
        // The state is the field after the parenthesised name.
        let stat = read(p, "stat");
        let state = stat
            .rsplit_once(") ")
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .unwrap_or("?")
            .to_string();
        writeln!(
            out,
            "{tid:>8} {:<16} state {state} wchan {}",
            read(p, "comm"),
            read(p, "wchan")
        )?;
    }
    writeln!(out, "\nbacktraces (gdb):")?;
    out.flush()?;
    // gdb attaches to its parent: where Yama restricts ptrace to descendants, allow it for the
    // time of the dump.
    // SAFETY: prctl with integer arguments only; no memory is passed.
    unsafe {
        libc::prctl(libc::PR_SET_PTRACER, libc::PR_SET_PTRACER_ANY, 0, 0, 0);
    }
    // The executable through /proc: the file on disk may have been replaced since the start
    // (an upgrade, a rebuild), and gdb would find no symbols in the new one.
    let pid = std::process::id().to_string();
    let gdb = std::process::Command::new("gdb")
        .args(["-nx", "-batch"])
        .arg(format!("/proc/{pid}/exe"))
        .args(["-p", &pid])
        .args(["-ex", "set pagination off", "-ex", "thread apply all bt"])
        .stdin(std::process::Stdio::null())
        .stdout(out.try_clone()?)
        .stderr(out.try_clone()?)
        .status();
    // SAFETY: as above.
    unsafe {
        libc::prctl(libc::PR_SET_PTRACER, 0, 0, 0, 0);
    }
    match gdb {
        Ok(s) if s.success() => {}
        Ok(s) => writeln!(out, "gdb ended with {s}")?,
        Err(e) => writeln!(
            out,
            "no backtraces: gdb could not run ({e}); install it (Debian: apt-get install gdb)"
        )?,
    }
    writeln!(out, "\n{DUMP_END}")
}

/// The last line of a finished dump.
pub const DUMP_END: &str = "(end of the thread dump)";

#[cfg(test)]
mod tests {
    use super::*;

    fn stage(name: &str, queued: usize, stalled_s: f64) -> StageReport {
        StageReport {
            name: name.into(),
            processed: 7,
            received: 9,
            dropped: 0,
            queued,
            discarded: 0,
            errors: 0,
            panics: 0,
            process_ms: (1.0, 2.0),
            process_mean_ms: 1.0,
            latency_ms: (1.0, 2.0),
            latency: Default::default(),
            queue_max: (queued, 2),
            last_error: None,
            stalled_s,
        }
    }

    #[test]
    fn a_stalled_stage_is_named_counted_once_and_dumped_with_every_threads_backtrace() {
        let dir = holorig_core::scratch::ScratchDir::new("stall-test").expect("dir");
        // A thread stuck the way a stage would be, to find in the dump by name.
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let stuck = std::thread::Builder::new()
            .name("fuse".into())
            .spawn(move || rx.recv())
            .expect("thread");
        // Named and blocked before the dump, or the dump could catch it starting.
        let t0 = std::time::Instant::now();
        while !std::fs::read_dir("/proc/self/task")
            .expect("tasks")
            .any(|t| {
                t.ok().is_some_and(|t| {
                    let read = |f| std::fs::read_to_string(t.path().join(f)).unwrap_or_default();
                    read("comm").trim() == "fuse" && read("stat").contains(") S ")
                })
            })
        {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the thread never blocked"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let mut w = StallWatch::new(Duration::from_secs(10), Some(dir.path()));
        w.tick(&[stage("group", 0, 0.0), stage("fuse", 2, 3.0)]);
        assert!(w.stalled().is_empty(), "below the limit");
        w.tick(&[stage("group", 0, 0.0), stage("fuse", 2, 12.5)]);
        assert_eq!(w.stalled(), ["fuse"]);
        w.tick(&[stage("group", 0, 0.0), stage("fuse", 2, 13.0)]);
        assert_eq!(w.counts(), [0, 1], "one stall, counted once");
        assert_eq!(w.dumps().len(), 1, "dumped once");
        w.finish();
        w.tick(&[stage("group", 0, 0.0), stage("fuse", 0, 0.0)]);
        assert!(w.stalled().is_empty(), "moving again");
        w.tick(&[stage("group", 0, 0.0), stage("fuse", 1, 11.0)]);
        assert_eq!(w.counts(), [0, 2], "a second stall");
        w.finish();
        let text = std::fs::read_to_string(&w.dumps()[0]).expect("dump written");
        drop(tx);
        stuck.join().expect("join").ok();
        assert!(
            text.starts_with("holorig thread dump: stage fuse stalled"),
            "{text}"
        );
        assert!(
            text.contains("fuse                     7        2       12.5"),
            "{text}"
        );
        // /proc's list and gdb's backtraces both name the stuck thread.
        assert!(
            text.lines()
                .any(|l| l.contains(" fuse ") && l.contains("state S")),
            "{text}"
        );
        assert!(
            text.contains("\"fuse\"") && text.contains("#0 "),
            "gdb's backtraces (is gdb installed?):\n{text}"
        );
        assert!(text.contains("recv"), "the stuck thread's frames:\n{text}");
    }

    #[test]
    fn a_grouper_that_takes_frames_and_forms_no_set_is_stalled() {
        let dir = holorig_core::scratch::ScratchDir::new("stall-silent").expect("dir");
        let mut w = StallWatch::new(Duration::from_secs(10), Some(dir.path()));
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        let figures = |taken: u64, sets: u64| {
            let mut group = stage("group", 0, 0.0);
            group.processed = taken;
            let mut fuse = stage("fuse", 0, 0.0);
            fuse.received = sets;
            [group, fuse]
        };
        w.tick_at(&figures(100, 10), at(0.0));
        w.tick_at(&figures(400, 20), at(5.0));
        w.tick_at(&figures(700, 20), at(14.0));
        assert!(w.stalled().is_empty(), "9 s without a set: below the limit");
        w.tick_at(&figures(800, 20), at(16.0));
        assert_eq!(w.stalled(), ["group"], "frames taken, no set for 11 s");
        w.tick_at(&figures(900, 20), at(20.0));
        assert_eq!(w.counts(), [1, 0], "counted once");
        w.tick_at(&figures(950, 21), at(21.0));
        assert!(w.stalled().is_empty(), "sets again");
        // No frames at all (the cameras gone) is not the grouper's stall.
        w.tick_at(&figures(950, 21), at(40.0));
        assert!(w.stalled().is_empty());
        w.finish();
        assert_eq!(w.dumps().len(), 1);
    }

    #[test]
    fn a_zero_limit_watches_nothing() {
        let mut w = StallWatch::new(Duration::ZERO, None);
        w.tick(&[stage("fuse", 2, 1e6)]);
        assert!(w.stalled().is_empty());
        assert!(w.dumps().is_empty());
    }
}
