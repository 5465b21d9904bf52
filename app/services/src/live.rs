//! The services of a running rig, from its rig file and the command line's overrides; the run
//! loop's sampling (watchdog, status line, metrics snapshot); and a reload's live changes.

use crate::stall::StallWatch;
use crate::systemd::{LogControl, Watchdog, notify, watchdog_interval};
use crate::{
    ControlServer, FeedFigures, MetricsServer, Result, ServiceError, SharedSnapshot, Snapshot,
    ViewerFeeds, bail,
};
use glam::DVec3;
use holorig_config::Rig;
use holorig_config::rig::Endpoint;
use holorig_core::step::Context as _;
use holorig_pipeline::{PipelineReport, RunningPipeline};
use holorig_rig::reload::{Reload, diff_rig, level};
use holorig_rig::report::{fused_sets, status_line};
use sd_notify::NotifyState;
use std::io::Write as _;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the command line says over the rig file's `[control]` and `[metrics]`.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// Serve the control endpoint here, whatever `control.enabled` says.
    pub control: Option<Endpoint>,
    /// The control endpoint's token instead of `control.token`.
    pub control_token: Option<String>,
    /// Serve the metrics here instead of `metrics.listen`.
    pub metrics_addr: Option<SocketAddr>,
    /// Serve no metrics, whatever `metrics.enabled` says.
    pub no_metrics: bool,
    /// The viewer slots follow another host (a CGH host of a split rig): no control endpoint
    /// and no viewer feeds here, the fusion host serves them.
    pub slots_elsewhere: bool,
}

/// The services beside a running pipeline; each stops (sockets removed) when dropped.
pub struct Services {
    /// The live viewer feeds.
    pub feeds: ViewerFeeds,
    control: Option<ControlServer>,
    metrics: Option<MetricsServer>,
    /// What the metrics endpoint serves.
    pub snapshot: SharedSnapshot,
}

impl Services {
    /// The viewer feeds, the control endpoint and the metrics server that `rig` and
    /// `overrides` ask for. Viewer K's feed moves slot K; the feeds start before the control
    /// endpoint, so that a client that sees the control socket finds the feeds listening.
    pub fn start(rig: &Rig, pipeline: &RunningPipeline, overrides: &Overrides) -> Result<Self> {
        let mut feeds = ViewerFeeds::new(Arc::new(pipeline.viewer_slots()));
        for (k, v) in rig.viewers.iter().enumerate() {
            if overrides.slots_elsewhere {
                break;
            }
            if let Some(source) = &v.live {
                let key = match &v.live_key {
                    Some(hex) => Some(crate::viewer_feed::FeedKey::new(
                        &holorig_config::rig::feed_key_bytes(hex).map_err(|e| {
                            ServiceError::Located(
                                rig.error_at(&format!("viewers[{k}].live_key"), e),
                            )
                        })?,
                    )),
                    None => None,
                };
                let at = feeds.add(k, source, key).map_err(|e| {
                    ServiceError::Located(
                        rig.error_at(&format!("viewers[{k}].live"), e.to_string()),
                    )
                })?;
                tracing::info!(
                    "viewer {k}: live positions from {at}; it waits at {:?} m until the first",
                    v.position_m.unwrap_or_default()
                );
            }
        }
        let control_at = overrides
            .control
            .clone()
            .or_else(|| rig.control.enabled.then(|| rig.control.listen.clone()))
            .filter(|_| !overrides.slots_elsewhere);
        let control = match &control_at {
            Some(at) => {
                let token = overrides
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
        let metrics_addr = overrides.metrics_addr.unwrap_or(rig.metrics.listen);
        let metrics = if overrides.no_metrics || !rig.metrics.enabled {
            None
        } else {
            let s = MetricsServer::start(
                metrics_addr,
                Arc::clone(&snapshot),
                holorig_http::Limits::default(),
            )?;
            tracing::info!(metrics_addr = %s.addr(), "metrics at http://{}/metrics", s.addr());
            Some(s)
        };
        Ok(Self {
            feeds,
            control,
            metrics,
            snapshot,
        })
    }

    /// Stops the feeds, the control endpoint and the metrics server; returns the feeds'
    /// figures, which also go into the snapshot with the final `report`.
    pub fn stop(self, report: &PipelineReport) -> Vec<FeedFigures> {
        let figures = self.feeds.figures();
        drop((self.feeds, self.control, self.metrics));
        if let Ok(mut s) = self.snapshot.lock() {
            s.report = Some(report.clone());
            s.viewer_feeds.clone_from(&figures);
        }
        figures
    }
}

/// The status line: the pipeline's, plus the fusion's rate (sets per second), and the stages
/// the progress watchdog sees stalled.
pub fn status(r: &PipelineReport, fps: &[f64], stalled: &[&str]) -> String {
    let fuse_fps = r
        .stages
        .iter()
        .zip(fps)
        .find(|(s, _)| s.name == "fuse")
        .map_or(0.0, |(_, f)| *f);
    let stalled = if stalled.is_empty() {
        String::new()
    } else {
        format!("  STALLED {}", stalled.join(", "))
    };
    format!("{}  fuse {fuse_fps:.1} fps{stalled}", status_line(r))
}

/// The run loop's sampling: every 200 ms the report (watchdog, metrics snapshot), every status
/// interval the per-stage rates and the status line.
pub struct Sampler {
    interval: Duration,
    watchdog: Option<Watchdog>,
    prev: Option<PipelineReport>,
    last_status: Instant,
    last_sample: Instant,
    fps: Vec<f64>,
    /// Samples taken while a CGH host waited for its lost fusion host.
    waits: u64,
    /// The progress watchdog.
    stall: StallWatch,
}

impl Sampler {
    /// A sampler whose status line comes every `interval`, for a loop that began at `started`;
    /// it pets systemd's watchdog when `WATCHDOG_USEC` asks for one, unless `stall` sees a
    /// stage stalled.
    pub fn new(interval: Duration, started: Instant, stall: StallWatch) -> Self {
        Self {
            interval,
            watchdog: watchdog_interval().map(|i| Watchdog::new(i, started, 0)),
            prev: None,
            last_status: started,
            last_sample: started - Duration::from_secs(1),
            fps: Vec::new(),
            waits: 0,
            stall,
        }
    }

    /// One turn of the loop: `show` says whether the status line goes to stderr.
    pub fn tick(&mut self, pipeline: &RunningPipeline, services: &Services, show: bool) {
        if self.last_sample.elapsed() < Duration::from_millis(200) {
            return;
        }
        self.last_sample = Instant::now();
        let report = pipeline.report();
        // A CGH host whose fusion host is away has no clouds to take: that is reported, not a
        // hang, and systemd must not restart it (it keeps showing its last hologram).
        let waiting = report.link.as_ref().is_some_and(|l| {
            !l.lost().is_empty() && !report.stages.iter().any(|s| s.name == "fuse")
        });
        self.waits += u64::from(waiting);
        self.stall.tick(&report.stages);
        // A stalled stage is not progress, whatever the fusion does: no pet.
        if let Some(w) = &mut self.watchdog
            && self.stall.stalled().is_empty()
            && w.due(self.last_sample, fused_sets(&report) + self.waits)
        {
            notify(&[NotifyState::Watchdog]);
        }
        if self.last_status.elapsed() >= self.interval {
            self.rates(&report);
            let line = status(&report, &self.fps, &self.stall.stalled());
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
            s.stalls = self.stall.counts();
        }
    }

    /// Each stage's items per second since the last status line.
    fn rates(&mut self, report: &PipelineReport) {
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
    }
}

/// What a reload may change while the rig runs.
pub struct Live<'a> {
    /// The pipeline, whose viewers move.
    pub pipeline: &'a RunningPipeline,
    /// The logger, whose level changes.
    pub log: &'a LogControl,
    /// `metrics.status_line` as in force.
    pub status_line: bool,
}

impl Live<'_> {
    /// Applies a SIGHUP: re-reads `path`, says what changed, tells systemd. A file that does
    /// not load leaves everything as it was.
    pub fn reload(&mut self, path: Option<&Path>, running: &mut Rig) {
        // systemd's notify-reload protocol wants the monotonic time with RELOADING.
        match NotifyState::monotonic_usec_now() {
            Ok(now) => notify(&[NotifyState::Reloading, now]),
            Err(_) => notify(&[NotifyState::Reloading]),
        }
        match self.apply(path, running) {
            Ok(r) => tracing::info!(
                applied = r.applied.len(),
                restart = r.restart.len(),
                "configuration re-read: applied [{}]; needs a restart to change: [{}]",
                r.applied.join("; "),
                r.restart.join(", ")
            ),
            Err(e) => tracing::warn!("configuration not re-read, the running one stays: {e}"),
        }
        notify(&[NotifyState::Ready]);
    }

    /// `running` takes the new file's live parts only (so a section needing a restart is
    /// reported again on the next reload).
    fn apply(&mut self, path: Option<&Path>, running: &mut Rig) -> Result<Reload> {
        let Some(path) = path else {
            bail!("no --config file to re-read: the built-in rig file stays");
        };
        let new = holorig_rig::load(Some(path))?;
        let mut r = diff_rig(running, &new);
        if !r.restart.contains(&"viewers") {
            self.move_viewers(running, &new, &mut r);
        }
        if running.logging.level != new.logging.level {
            let said = self
                .log
                .set_file_level(level(new.logging.level))
                .map_err(ServiceError::Refused)?;
            // The applied line says whether HOLORIG_LOG kept its level.
            for a in &mut r.applied {
                if a.starts_with("log level ") {
                    a.clone_from(&said);
                }
            }
            running.logging.level = new.logging.level;
        }
        self.status_line = new.metrics.status_line;
        running.metrics.status_line = new.metrics.status_line;
        Ok(r)
    }

    fn move_viewers(&self, running: &mut Rig, new: &Rig, r: &mut Reload) {
        for (k, v) in new.viewers.iter().enumerate() {
            if let Some(p) = v.position_m
                && running.viewers[k].position_m != Some(p)
                && v.live.is_none()
            {
                // A viewer removed through the control endpoint stays removed: its slot is
                // idle, and the file's position waits for the next restart.
                match self.pipeline.set_viewer_position(k, DVec3::from_array(p)) {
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
}
