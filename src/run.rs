//! `holorig run`: the live pipeline from the rig file (the schema of config/rig.toml; the
//! built-in copy without `--config`) to its SLM outputs, until SIGTERM/SIGINT, `--duration` or
//! the end of the sources, with sd_notify (READY, STATUS, WATCHDOG, STOPPING), SIGHUP reloads,
//! Prometheus metrics and a status line on a terminal. The command line's flags override the
//! file's `[metrics]`.

use anyhow::{Context, Result, anyhow, bail};
use glam::DVec3;
use holorig_config::Rig;
use holorig_config::rig::Journald;
use holorig_pipeline::{PipelineReport, RunningPipeline};
use holorig_rig::Prepared;
use holorig_rig::reload::{Reload, diff_rig, level};
use holorig_rig::report::{fused_sets, print_table};
use holorig_services::systemd::{
    Journal, LogControl, Signals, Watchdog, init_logging_with, notify, watchdog_interval,
};
use holorig_services::{
    ControlServer, FeedFigures, MetricsServer, SharedSnapshot, Snapshot, ViewerFeeds,
};
use sd_notify::NotifyState;
use std::io::{IsTerminal, Write};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// `holorig run`'s options.
#[derive(clap::Args)]
pub struct RunArgs {
    /// The rig file (TOML, the schema of config/rig.toml; `holorig check-config` checks one);
    /// without it, the built-in config/rig.toml. SIGHUP re-reads it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop cleanly after this many seconds (default: run until SIGTERM, SIGINT or the end of
    /// the sources).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Serve the metrics here instead of the file's `metrics.listen`; port 0 picks a free one.
    #[arg(long)]
    pub metrics_addr: Option<SocketAddr>,
    /// Serve no metrics, whatever `metrics.enabled` says.
    #[arg(long)]
    pub no_metrics: bool,
    /// Print the status line on stderr even when it is not a terminal or `metrics.status_line`
    /// is false.
    #[arg(long, conflicts_with = "no_status")]
    pub status: bool,
    /// Never print the status line.
    #[arg(long)]
    pub no_status: bool,
    /// Seconds between status lines (and sd_notify STATUS updates).
    #[arg(long, default_value_t = 1.0)]
    pub status_interval: f64,
    /// Serve the viewer control endpoint (add, move, remove viewers) on `unix:PATH` or
    /// `IP:PORT`.
    #[arg(long, value_parser = str::parse::<holorig_config::rig::Endpoint>)]
    pub control: Option<holorig_config::rig::Endpoint>,
    /// The token every control request must send (`Authorization: Bearer TOKEN`); required
    /// when `--control` is not a loopback address.
    #[arg(long, requires = "control")]
    pub control_token: Option<String>,
    /// Write the preview here when the run ends (overrides `preview.dir`): each camera's
    /// frames, the fused cloud, each viewer's hologram and reconstruction, and overview.png.
    #[arg(long)]
    pub preview: Option<PathBuf>,
}

/// What the run loop changes live.
struct Live<'a> {
    pipeline: &'a RunningPipeline,
    log: &'a LogControl,
    /// `metrics.status_line` as in force.
    status_line: bool,
}

/// Re-read the rig file and apply what can change live; `running` takes the new file's live
/// parts only (so a section needing a restart is reported again on the next reload). A file
/// that does not load leaves everything as it was.
fn reload(args: &RunArgs, running: &mut Rig, live: &mut Live<'_>) -> Result<Reload> {
    let Some(path) = &args.config else {
        bail!("no --config file to re-read: the built-in rig file stays");
    };
    let new = holorig_rig::load(Some(path))?;
    let mut r = diff_rig(running, &new);
    if !r.restart.contains(&"viewers") {
        for (k, v) in new.viewers.iter().enumerate() {
            if let Some(p) = v.position_m
                && running.viewers[k].position_m != Some(p)
                && v.live.is_none()
            {
                // A viewer removed through the control endpoint stays removed: its slot is
                // idle, and the file's position waits for the next restart.
                match live.pipeline.set_viewer_position(k, DVec3::from_array(p)) {
                    Ok(()) => running.viewers[k].position_m = Some(p),
                    Err(e) => {
                        let moved = format!("viewer {k} moved");
                        r.applied.retain(|a| !a.starts_with(&moved));
                        r.applied.push(format!("viewer {k} not moved: {e}"));
                    }
                }
            }
        }
    }
    if running.logging.level != new.logging.level {
        let said = live
            .log
            .set_file_level(level(new.logging.level))
            .map_err(|e| anyhow!("{e}"))?;
        // The applied line says whether HOLORIG_LOG kept its level.
        for a in &mut r.applied {
            if a.starts_with("log level ") {
                a.clone_from(&said);
            }
        }
        running.logging.level = new.logging.level;
    }
    live.status_line = new.metrics.status_line;
    running.metrics.status_line = new.metrics.status_line;
    Ok(r)
}

/// The status line: the demo's, plus the fusion's rate.
fn status(r: &PipelineReport, fps: &[f64]) -> String {
    let fuse_fps = r
        .stages
        .iter()
        .zip(fps)
        .find(|(s, _)| s.name == "fuse")
        .map_or(0.0, |(_, f)| *f);
    format!(
        "{}  fuse {fuse_fps:.1} fps",
        holorig_rig::report::status_line(r)
    )
}

fn check_args(args: &RunArgs) -> Result<()> {
    if !(args.status_interval > 0.0 && args.status_interval.is_finite()) {
        bail!(
            "--status-interval {}: must be a positive number of seconds",
            args.status_interval
        );
    }
    if let Some(d) = args.duration
        && !(d > 0.0 && d.is_finite())
    {
        bail!("--duration {d}: must be a positive number of seconds");
    }
    Ok(())
}

/// The services beside a running pipeline; each stops (sockets removed) when dropped.
struct Services {
    feeds: ViewerFeeds,
    _control: Option<ControlServer>,
    _metrics: Option<MetricsServer>,
    snapshot: SharedSnapshot,
}

/// The viewer feeds, the control endpoint and the metrics server the rig file and the flags
/// ask for. Viewer K's feed moves slot K; the feeds start before the control endpoint, so that
/// a client that sees the control socket finds the feeds listening.
fn start_services(args: &RunArgs, rig: &Rig, pipeline: &RunningPipeline) -> Result<Services> {
    let mut feeds = ViewerFeeds::new(Arc::new(pipeline.viewer_slots()));
    for (k, v) in rig.viewers.iter().enumerate() {
        if let Some(source) = &v.live {
            let at = feeds.add(k, source).map_err(|e| {
                anyhow!(
                    "{}",
                    rig.error_at(&format!("viewers[{k}].live"), format!("{e:#}"))
                )
            })?;
            tracing::info!(
                "viewer {k}: live positions from {at}; it waits at {:?} m until the first",
                v.position_m.unwrap_or_default()
            );
        }
    }
    // `--control` and `--control-token` override `[control]`.
    let control_at = args
        .control
        .clone()
        .or_else(|| rig.control.enabled.then(|| rig.control.listen.clone()));
    let control = match &control_at {
        Some(at) => {
            let token = args
                .control_token
                .clone()
                .or_else(|| rig.control.token.clone());
            let s = ControlServer::start(at, token, Box::new(pipeline.viewer_slots()))
                .with_context(|| format!("control endpoint {at:?}"))?;
            tracing::info!("control endpoint on {:?}", s.endpoint());
            Some(s)
        }
        None => None,
    };
    let snapshot: SharedSnapshot = Arc::new(Mutex::new(Snapshot::default()));
    let metrics_addr = args.metrics_addr.unwrap_or(rig.metrics.listen);
    let metrics = if args.no_metrics || !rig.metrics.enabled {
        None
    } else {
        let s = MetricsServer::start(metrics_addr, Arc::clone(&snapshot))
            .with_context(|| format!("metrics endpoint on {metrics_addr}"))?;
        tracing::info!(metrics_addr = %s.addr(), "metrics at http://{}/metrics", s.addr());
        Some(s)
    };
    Ok(Services {
        feeds,
        _control: control,
        _metrics: metrics,
        snapshot,
    })
}

/// The run loop's sampling: every 200 ms the report (watchdog, metrics snapshot), every status
/// interval the per-stage rates and the status line.
struct Sampler {
    interval: Duration,
    watchdog: Option<Watchdog>,
    prev: Option<PipelineReport>,
    last_status: Instant,
    last_sample: Instant,
    fps: Vec<f64>,
}

impl Sampler {
    fn new(interval: Duration, started: Instant) -> Self {
        Self {
            interval,
            watchdog: watchdog_interval().map(|i| Watchdog::new(i, started, 0)),
            prev: None,
            last_status: started,
            last_sample: started - Duration::from_secs(1),
            fps: Vec::new(),
        }
    }

    /// One turn of the loop: `show` says whether the status line goes to stderr.
    fn tick(&mut self, pipeline: &RunningPipeline, services: &Services, show: bool) {
        if self.last_sample.elapsed() < Duration::from_millis(200) {
            return;
        }
        self.last_sample = Instant::now();
        let report = pipeline.report();
        if let Some(w) = &mut self.watchdog
            && w.due(self.last_sample, fused_sets(&report))
        {
            notify(&[NotifyState::Watchdog]);
        }
        if self.last_status.elapsed() >= self.interval {
            let dt = self.last_status.elapsed().as_secs_f64();
            self.last_status = Instant::now();
            let prev = self.prev.as_ref();
            self.fps = report
                .stages
                .iter()
                .map(|s| {
                    let before = prev
                        .and_then(|p| p.stages.iter().find(|q| q.name == s.name))
                        .map_or(0, |q| q.processed);
                    s.processed.saturating_sub(before) as f64 / dt
                })
                .collect();
            let line = status(&report, &self.fps);
            notify(&[NotifyState::Status(&line)]);
            tracing::debug!("status: {line}");
            if show {
                eprint!("\r{line}");
                let _ = std::io::stderr().flush();
            }
            self.prev = Some(report.clone());
        }
        if let Ok(mut s) = services.snapshot.lock() {
            s.fps.clone_from(&self.fps);
            s.report = Some(report);
            s.viewer_feeds = services.feeds.figures();
        }
    }
}

/// Apply a SIGHUP: re-read the rig file, say what changed, tell systemd.
fn on_reload(args: &RunArgs, rig: &mut Rig, live: &mut Live<'_>) {
    // systemd's notify-reload protocol wants the monotonic time with RELOADING.
    match NotifyState::monotonic_usec_now() {
        Ok(now) => notify(&[NotifyState::Reloading, now]),
        Err(_) => notify(&[NotifyState::Reloading]),
    }
    match reload(args, rig, live) {
        Ok(r) => tracing::info!(
            applied = r.applied.len(),
            restart = r.restart.len(),
            "configuration re-read: applied [{}]; needs a restart to change: [{}]",
            r.applied.join("; "),
            r.restart.join(", ")
        ),
        Err(e) => tracing::warn!("configuration not re-read, the running one stays: {e:#}"),
    }
    notify(&[NotifyState::Ready]);
}

/// The closing report on stdout: the per-stage table, the clock and reacquisitions of real
/// cameras, the feeds, and what the preview wrote.
fn print_end(rig: &Rig, report: &PipelineReport, feeds: &[FeedFigures], preview: &[String]) {
    print_table(report);
    if rig.source.kind != holorig_config::rig::SourceKind::Sim {
        match &report.clock {
            Some(Ok(c)) => {
                println!("clock offsets to camera 0, estimated from the first frames: {c}")
            }
            Some(Err(e)) => println!("clock offsets not estimated ({e}): sync delays used"),
            None => {}
        }
        println!("cameras reacquired after a loss: {:?}", report.reacquired);
    }
    for f in feeds {
        println!(
            "viewer feed {} ({}): {} applied, {} rejected, {} ignored{}",
            f.viewer,
            f.source,
            f.applied,
            f.rejected,
            f.ignored,
            f.last_update_age_s
                .map_or(String::new(), |a| format!(", last update {a:.1} s ago"))
        );
    }
    for line in preview {
        println!("{line}");
    }
}

pub fn run(args: &RunArgs) -> Result<()> {
    check_args(args)?;
    let mut rig = holorig_rig::load(args.config.as_deref())?;
    let journal = match rig.logging.journald {
        Journald::Auto => Journal::Auto,
        Journald::On => Journal::On,
        Journald::Off => Journal::Off,
    };
    let log = init_logging_with(level(rig.logging.level), journal)
        .map_err(|e| anyhow!("{}", rig.error_at("logging.journald", e)))?;
    let signals = Signals::install().context("installing the signal handlers")?;
    notify(&[NotifyState::Status("starting: building the rig")]);
    tracing::info!("rig file {}: {}", rig.path.display(), rig.summary());
    let Prepared {
        mut sources,
        extrinsics,
        config,
        summary,
        hotplug,
    } = holorig_rig::prepare(&rig)?;
    for line in &summary {
        tracing::info!("{line}");
        println!("holorig run: {line}");
    }
    let mut outs = holorig_rig::slm_outputs(&rig)?;
    for line in holorig_rig::inject_faults(&rig, &mut sources, &mut outs)? {
        tracing::warn!("fault armed: {line}");
    }
    let mut preview = match args.preview.as_ref().or(rig.preview.dir.as_ref()) {
        Some(dir) => Some(holorig_rig::preview::Preview::new(dir)?),
        None => None,
    };
    if let Some(p) = &mut preview {
        outs = p.wrap(outs);
    }
    let pipeline = RunningPipeline::start(sources, &extrinsics, outs, &config)?;
    if let Some(p) = &preview {
        p.attach(&pipeline);
    }
    let services = start_services(args, &rig, &pipeline)?;
    let terminal = std::io::stderr().is_terminal() && !log.journald;
    let show = |status_line: bool| !args.no_status && (args.status || (status_line && terminal));
    let mut live = Live {
        pipeline: &pipeline,
        log: &log,
        status_line: rig.metrics.status_line,
    };
    let duration = args.duration.map(Duration::from_secs_f64);
    let started = Instant::now();
    let mut sampler = Sampler::new(Duration::from_secs_f64(args.status_interval), started);
    notify(&[
        NotifyState::Ready,
        NotifyState::Status(&status(&pipeline.report(), &[])),
    ]);
    tracing::info!(viewers = rig.viewers.len(), "pipeline started");
    let why = loop {
        if signals.stop_requested() {
            break "signal";
        }
        if duration.is_some_and(|d| started.elapsed() >= d) {
            break "duration";
        }
        if pipeline.is_finished() {
            break "end of the sources";
        }
        if signals.take_reload() {
            on_reload(args, &mut rig, &mut live);
        }
        sampler.tick(&pipeline, &services, show(live.status_line));
        std::thread::sleep(Duration::from_millis(20));
    };
    notify(&[
        NotifyState::Stopping,
        NotifyState::Status(&format!("stopping ({why})")),
    ]);
    tracing::info!(reason = why, "stopping");
    let status_line = live.status_line;
    let mut written = Vec::new();
    if let Some(p) = &preview {
        let w = p
            .write(&rig, &pipeline, &config.hologram.luts)
            .with_context(|| format!("preview in {}", p.dir().display()))?;
        written.push(format!("preview in {}:", p.dir().display()));
        written.extend(w.lines.iter().map(|l| format!("  {l}")));
    }
    // Every stage thread is joined, so every output has been dropped (files flushed, closed).
    let report = pipeline.stop()?;
    drop(hotplug);
    if show(status_line) {
        eprintln!();
    }
    println!(
        "holorig run: stopped after {:.1} s ({why})",
        report.elapsed_s
    );
    let Services {
        feeds, snapshot, ..
    } = services;
    let figures = feeds.figures();
    drop(feeds);
    print_end(&rig, &report, &figures, &written);
    if let Ok(mut s) = snapshot.lock() {
        s.report = Some(report);
        s.viewer_feeds = figures;
    }
    Ok(())
}
