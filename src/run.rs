//! `holorig run`: the live pipeline from any source to the SLM outputs, until SIGTERM/SIGINT or
//! `--duration`, with sd_notify (READY, STATUS, WATCHDOG, STOPPING), SIGHUP reloads, Prometheus
//! metrics on localhost and a status line on a terminal.

use crate::demo::{Prepared, SourceArgs, fused_sets, load_rig, prepare, print_table, slm_geometry};
use crate::prometheus::{MetricsServer, SharedSnapshot, Snapshot};
use crate::service::{Notifier, Signals, Watchdog, watchdog_interval};
use anyhow::{Context, Result, bail};
use glam::DVec3;
use holorig_config::RigFile;
use holorig_core::slm::SlmOutput;
use holorig_pipeline::{PipelineReport, RunningPipeline};
use holorig_slm::raw::RawSink;
use holorig_slm::{FileMode, FileSink, NullOutput};
use std::io::{IsTerminal, Write};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Where the holograms go.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputKind {
    /// Counted and discarded.
    Null,
    /// One PNG per frame and wavelength, `DIR/viewerK_<sequence>_<nm>nm.png`.
    Png,
    /// One raw stream per viewer, `DIR/viewerK.raw` (layout in holorig_slm::raw).
    Raw,
}

/// `holorig run`'s options.
#[derive(clap::Args)]
pub struct RunArgs {
    /// The rig file and the source.
    #[command(flatten)]
    pub rig: SourceArgs,
    /// Stop cleanly after this many seconds (default: run until SIGTERM or SIGINT).
    #[arg(long)]
    pub duration: Option<f64>,
    /// The SLM output of every viewer.
    #[arg(long, value_enum, default_value_t = OutputKind::Null)]
    pub output: OutputKind,
    /// Directory of the png and raw outputs.
    #[arg(long, default_value = "run-out")]
    pub out: PathBuf,
    /// Address of the Prometheus text endpoint (GET /metrics); port 0 picks a free one.
    #[arg(long, default_value = "127.0.0.1:9187")]
    pub metrics_addr: SocketAddr,
    /// Serve no metrics.
    #[arg(long)]
    pub no_metrics: bool,
    /// Print the status line on stderr even when it is not a terminal.
    #[arg(long, conflicts_with = "no_status")]
    pub status: bool,
    /// Never print the status line (default: printed when stderr is a terminal).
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
}

/// The SLM outputs `kind` names, one per viewer of `file`.
fn outputs(
    file: &RigFile,
    kind: OutputKind,
    dir: &std::path::Path,
) -> Result<Vec<Box<dyn SlmOutput>>> {
    let geometry = slm_geometry(file);
    if kind != OutputKind::Null {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    (0..file.viewers.len())
        .map(|k| -> Result<Box<dyn SlmOutput>> {
            let name = format!("viewer{k}");
            Ok(match kind {
                OutputKind::Null => Box::new(NullOutput::new(geometry.clone())),
                OutputKind::Png => Box::new(FileSink::new(
                    &name,
                    dir,
                    geometry.clone(),
                    FileMode::Sequence,
                )?),
                OutputKind::Raw => Box::new(RawSink::create(
                    &name,
                    dir.join(format!("{name}.raw")),
                    geometry.clone(),
                )?),
            })
        })
        .collect()
}

/// What a SIGHUP changed: applied live, or needing a restart.
#[derive(Debug, Default, PartialEq)]
pub struct Reload {
    /// Changes applied to the running pipeline, one line each.
    pub applied: Vec<String>,
    /// Sections that changed but only take effect after a restart.
    pub restart: Vec<&'static str>,
}

/// Compare the running rig file with `new`: viewer positions (when the viewer count is the
/// same) apply live, everything else needs a restart.
pub fn diff_rig(old: &RigFile, new: &RigFile) -> Reload {
    let mut r = Reload::default();
    if old.viewers.len() == new.viewers.len() {
        for (k, (a, b)) in old.viewers.iter().zip(&new.viewers).enumerate() {
            if a.position_m != b.position_m {
                r.applied
                    .push(format!("viewer {k} moved to {:?} m", b.position_m));
            }
        }
    } else {
        r.restart.push("viewers (count)");
    }
    if old.sim != new.sim {
        r.restart.push("sim");
    }
    if old.fusion != new.fusion {
        r.restart.push("fusion");
    }
    if old.hologram != new.hologram {
        r.restart.push("hologram");
    }
    if old.pipeline != new.pipeline {
        r.restart.push("pipeline");
    }
    r
}

/// Re-read the rig file and apply what can change live; the running file becomes the new one's
/// live parts. Errors leave the running configuration as it was.
fn reload(args: &RunArgs, running: &mut RigFile, pipeline: &RunningPipeline) -> Result<Reload> {
    if args.rig.config.is_none() {
        bail!("no --config file to re-read: the built-in defaults stay");
    }
    let new = load_rig(&args.rig, None)?;
    let r = diff_rig(running, &new);
    if r.restart.iter().all(|s| *s != "viewers (count)") {
        for (k, v) in new.viewers.iter().enumerate() {
            pipeline.set_viewer_position(k, DVec3::from_array(v.position_m))?;
            running.viewers[k].position_m = v.position_m;
        }
    }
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
    format!("{}  fuse {fuse_fps:.1} fps", crate::demo::status_line(r))
}

pub fn run(args: &RunArgs) -> Result<()> {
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
    let signals = Signals::install().context("installing the signal handlers")?;
    let notifier = match Notifier::from_env() {
        Ok(n) => n,
        Err(e) => {
            tracing::warn!("NOTIFY_SOCKET unusable, not notifying systemd: {e}");
            None
        }
    };
    let notify = |state: &str| {
        if let Some(n) = &notifier
            && let Err(e) = n.send(state)
        {
            tracing::warn!("sd_notify {state:?}: {e}");
        }
    };
    let mut file = load_rig(&args.rig, None)?;
    notify("STATUS=starting: building the rig");
    let Prepared {
        sources,
        extrinsics,
        config,
        summary,
        hotplug,
        ..
    } = prepare(&file, &args.rig, None)?;
    for line in &summary {
        tracing::info!("{line}");
    }
    let outs = outputs(&file, args.output, &args.out)?;
    let pipeline = RunningPipeline::start(sources, &extrinsics, outs, &config)?;
    // The control endpoint drives the viewer slots through their own handle; dropped (its
    // socket file removed) when run returns.
    let _control = match &args.control {
        Some(at) => {
            let token = args.control_token.clone();
            let s =
                crate::control::ControlServer::start(at, token, Box::new(pipeline.viewer_slots()))
                    .context("--control")?;
            tracing::info!("control endpoint on {:?}", s.endpoint());
            Some(s)
        }
        None => None,
    };
    let snapshot: SharedSnapshot = Arc::new(Mutex::new(Snapshot::default()));
    let _server = if args.no_metrics {
        None
    } else {
        let s = MetricsServer::start(args.metrics_addr, Arc::clone(&snapshot))
            .with_context(|| format!("metrics endpoint on {}", args.metrics_addr))?;
        tracing::info!(metrics_addr = %s.addr(), "metrics at http://{}/metrics", s.addr());
        Some(s)
    };
    let show = !args.no_status && (args.status || std::io::stderr().is_terminal());
    let interval = Duration::from_secs_f64(args.status_interval);
    let duration = args.duration.map(Duration::from_secs_f64);
    let started = Instant::now();
    let mut watchdog = watchdog_interval().map(|i| Watchdog::new(i, started, 0));
    notify(&format!(
        "READY=1\nSTATUS={}",
        status(&pipeline.report(), &[])
    ));
    tracing::info!(
        viewers = file.viewers.len(),
        output = ?args.output,
        "pipeline started"
    );

    let mut prev: Option<PipelineReport> = None;
    let mut last_status = started;
    let mut last_sample = started - Duration::from_secs(1);
    let mut fps: Vec<f64> = Vec::new();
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
            notify("RELOADING=1");
            match reload(args, &mut file, &pipeline) {
                Ok(r) => tracing::info!(
                    applied = r.applied.len(),
                    restart = r.restart.len(),
                    "configuration re-read: applied [{}]; needs a restart to change: [{}]",
                    r.applied.join("; "),
                    r.restart.join(", ")
                ),
                Err(e) => tracing::warn!("configuration not re-read: {e:#}"),
            }
            notify("READY=1");
        }
        if last_sample.elapsed() >= Duration::from_millis(200) {
            last_sample = Instant::now();
            let report = pipeline.report();
            if let Some(w) = &mut watchdog
                && w.due(last_sample, fused_sets(&report))
            {
                notify("WATCHDOG=1");
            }
            if last_status.elapsed() >= interval {
                let dt = last_status.elapsed().as_secs_f64();
                last_status = Instant::now();
                fps = report
                    .stages
                    .iter()
                    .map(|s| {
                        let before = prev
                            .as_ref()
                            .and_then(|p| p.stages.iter().find(|q| q.name == s.name))
                            .map_or(0, |q| q.processed);
                        s.processed.saturating_sub(before) as f64 / dt
                    })
                    .collect();
                let line = status(&report, &fps);
                notify(&format!("STATUS={line}"));
                if show {
                    eprint!("\r{line}");
                    let _ = std::io::stderr().flush();
                }
                prev = Some(report.clone());
            }
            if let Ok(mut s) = snapshot.lock() {
                s.fps.clone_from(&fps);
                s.report = Some(report);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    notify(&format!("STOPPING=1\nSTATUS=stopping ({why})"));
    tracing::info!(reason = why, "stopping");
    // Every stage thread is joined, so every output has been dropped (files flushed, closed).
    let report = pipeline.stop()?;
    drop(hotplug);
    if show {
        eprintln!();
    }
    println!(
        "holorig run: stopped after {:.1} s ({why})",
        report.elapsed_s
    );
    print_table(&report);
    if let Ok(mut s) = snapshot.lock() {
        s.report = Some(report);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reload_applies_viewer_moves_and_names_the_rest() {
        let old = RigFile::default();
        let mut new = old.clone();
        new.viewers[1].position_m = [0.0, 1.0, 1.2];
        new.fusion.voxel_m = 0.004;
        let r = diff_rig(&old, &new);
        assert_eq!(r.applied, vec!["viewer 1 moved to [0.0, 1.0, 1.2] m"]);
        assert_eq!(r.restart, vec!["fusion"]);
        new.viewers.pop();
        let r = diff_rig(&old, &new);
        assert!(r.applied.is_empty());
        assert_eq!(r.restart, vec!["viewers (count)", "fusion"]);
    }
}
