//! `holorig run`: the live pipeline from the rig file (the schema of config/rig.toml; the
//! built-in copy without `--config`) to its SLM outputs, until SIGTERM/SIGINT, `--duration` or
//! the end of the sources, with sd_notify (READY, STATUS, WATCHDOG, STOPPING), SIGHUP reloads,
//! Prometheus metrics and a status line on a terminal. The command line's flags override the
//! file's `[metrics]`.

use anyhow::{Context, Result, anyhow, bail};
use holorig_config::Rig;
use holorig_pipeline::{PipelineReport, RunningPipeline};
use holorig_rig::Prepared;
use holorig_rig::distribute::{Distributed, Split};
use holorig_rig::preview::Preview;
use holorig_rig::reload::level;
use holorig_rig::report::print_table;
use holorig_services::live::{Live, status};
use holorig_services::systemd::{Signals, init_logging_with, notify};
use holorig_services::{FeedFigures, Overrides, Sampler, Services};
use sd_notify::NotifyState;
use std::io::IsTerminal;
use std::net::SocketAddr;
use std::path::PathBuf;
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
    /// Which host of a split rig this is (`[distribution]`'s `[[distribution.hosts]]` name):
    /// every host runs the same rig file with its own name.
    #[arg(long, value_name = "NAME")]
    pub host: Option<String>,
}

impl RunArgs {
    fn check(&self) -> Result<()> {
        if !(self.status_interval > 0.0 && self.status_interval.is_finite()) {
            bail!(
                "--status-interval {}: must be a positive number of seconds",
                self.status_interval
            );
        }
        if let Some(d) = self.duration
            && !(d > 0.0 && d.is_finite())
        {
            bail!("--duration {d}: must be a positive number of seconds");
        }
        Ok(())
    }

    /// The command line over the rig file, on host `split` of a split rig: its own metrics
    /// address; the control endpoint only on the fusion host, which owns the viewer slots.
    fn overrides(&self, split: Option<&Split>) -> Overrides {
        let cgh_host = split.is_some_and(|s| !s.is_fusion());
        Overrides {
            control: self.control.clone(),
            control_token: self.control_token.clone(),
            metrics_addr: self
                .metrics_addr
                .or_else(|| split.and_then(|s| s.host.metrics_listen)),
            no_metrics: self.no_metrics,
            slots_elsewhere: cgh_host,
        }
    }

    /// Whether the status line goes to stderr, given `metrics.status_line` as in force.
    fn show_status(&self, status_line: bool, terminal: bool) -> bool {
        !self.no_status && (self.status || (status_line && terminal))
    }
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

/// A started rig: its pipeline, preview, what was prepared, and on a split rig this host's
/// link.
type Started = (
    RunningPipeline,
    Option<Preview>,
    Prepared,
    Option<Distributed>,
);

/// The rig file's pipeline (this host's part of it on a split rig) started: sources, SLM
/// outputs (with the fault drills and the preview's taps), and the preview.
fn start(args: &RunArgs, rig: &Rig, split: Option<&Split>) -> Result<Started> {
    let mut prepared = holorig_rig::prepare_for(rig, split)?;
    for line in &prepared.summary {
        tracing::info!("{line}");
        println!("holorig run: {line}");
    }
    // Each host of a split rig writes its own part of the preview.
    let preview_dir = args
        .preview
        .as_ref()
        .or(rig.preview.dir.as_ref())
        .map(|d| split.map_or(d.clone(), |s| d.join(&s.host.name)));
    let (mut outs, on_gpu) = holorig_rig::slm_sinks(rig, &prepared, preview_dir.is_some())?;
    for line in on_gpu {
        tracing::info!("{line}");
        println!("holorig run: {line}");
    }
    for line in holorig_rig::inject_faults(rig, &mut prepared.sources, &mut outs)? {
        tracing::warn!("fault armed: {line}");
    }
    let mut preview = match preview_dir {
        Some(dir) => Some(Preview::new(&dir)?),
        None => None,
    };
    if let Some(p) = &mut preview {
        outs = p.wrap(outs);
    }
    let (pipeline, distributed) = match split {
        None => {
            let sources = std::mem::take(&mut prepared.sources);
            let p = RunningPipeline::start(sources, &prepared.extrinsics, outs, &prepared.config)?;
            (p, None)
        }
        Some(s) => {
            let (p, d) = holorig_rig::distribute::start(rig, s, &mut prepared, outs)?;
            (p, Some(d))
        }
    };
    if let Some(p) = &preview {
        p.attach(&pipeline);
    }
    Ok((pipeline, preview, prepared, distributed))
}

/// Runs until a stop signal, `--duration` or the end of the sources; says which.
fn run_loop(
    args: &RunArgs,
    rig: &mut Rig,
    live: &mut Live<'_>,
    services: &Services,
    signals: &Signals,
    terminal: bool,
) -> &'static str {
    let duration = args.duration.map(Duration::from_secs_f64);
    let started = Instant::now();
    let stall = holorig_services::StallWatch::new(
        Duration::from_secs_f64(rig.pipeline.stage_stall_s),
        rig.pipeline.stall_dump_dir.as_deref(),
    );
    let mut sampler = Sampler::new(
        Duration::from_secs_f64(args.status_interval),
        started,
        stall,
    );
    loop {
        if signals.stop_requested() {
            return "signal";
        }
        if duration.is_some_and(|d| started.elapsed() >= d) {
            return "duration";
        }
        if live.pipeline.is_finished() {
            return "end of the sources";
        }
        if signals.take_reload() {
            live.reload(args.config.as_deref(), rig);
        }
        let show = args.show_status(live.status_line, terminal);
        sampler.tick(live.pipeline, services, show);
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs `holorig run`.
pub fn run(args: &RunArgs) -> Result<()> {
    args.check()?;
    let mut rig = holorig_rig::load(args.config.as_deref())?;
    let log = init_logging_with(level(rig.logging.level), rig.logging.journald)
        .map_err(|e| anyhow!("{}", rig.error_at("logging.journald", e)))?;
    let signals = Signals::install().context("installing the signal handlers")?;
    notify(&[NotifyState::Status("starting: building the rig")]);
    tracing::info!("rig file {}: {}", rig.path.display(), rig.summary());
    let split = Split::resolve(&rig, args.host.as_deref())?;
    let (pipeline, preview, prepared, distributed) = start(args, &rig, split.as_ref())?;
    let services = Services::start(&rig, &pipeline, &args.overrides(split.as_ref()))?;
    let terminal = std::io::stderr().is_terminal() && !log.journald;
    let mut live = Live {
        pipeline: &pipeline,
        log: &log,
        status_line: rig.metrics.status_line,
    };
    notify(&[
        NotifyState::Ready,
        NotifyState::Status(&status(&pipeline.report(), &[], &[])),
    ]);
    tracing::info!(viewers = rig.viewers.len(), "pipeline started");
    let why = run_loop(args, &mut rig, &mut live, &services, &signals, terminal);
    notify(&[
        NotifyState::Stopping,
        NotifyState::Status(&format!("stopping ({why})")),
    ]);
    tracing::info!(reason = why, "stopping");
    let shown = args.show_status(live.status_line, terminal);
    let mut written = Vec::new();
    if let Some(p) = &preview {
        let w = p
            .write(&rig, &pipeline, &prepared.config.hologram.luts)
            .with_context(|| format!("preview in {}", p.dir().display()))?;
        written.push(format!("preview in {}:", p.dir().display()));
        written.extend(w.lines.iter().map(|l| format!("  {l}")));
    }
    // Every stage thread is joined, so every output has been dropped (files flushed, closed).
    let report = pipeline.stop()?;
    drop(prepared.hotplug);
    drop(distributed);
    if shown {
        eprintln!();
    }
    println!(
        "holorig run: stopped after {:.1} s ({why})",
        report.elapsed_s
    );
    let figures = services.stop(&report);
    print_end(&rig, &report, &figures, &written);
    Ok(())
}
