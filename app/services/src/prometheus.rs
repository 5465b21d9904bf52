//! `holorig run`'s live metrics in the OpenMetrics text format (which Prometheus scrapes),
//! encoded by the `prometheus-client` crate from the latest report at each scrape, served on
//! localhost by the bounded HTTP/1.1 server of `holorig-http` (GET /metrics only).

use holorig_http::{Handler, Limits, Listener, Request, Response, Server};
use holorig_pipeline::PipelineReport;
use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeMetric};
use prometheus_client::metrics::MetricType;
use prometheus_client::metrics::counter::ConstCounter;
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::registry::Registry;
use std::net::{SocketAddr, TcpListener};
use std::sync::{Arc, Mutex};

/// What the server shows: the latest report and each stage's frame rate over the last status
/// interval (frames per second, by stage name).
#[derive(Clone, Debug, Default)]
pub struct Snapshot {
    /// The pipeline's figures; `None` before the first.
    pub report: Option<PipelineReport>,
    /// Per stage (same order as the report's stages), items processed per second lately.
    pub fps: Vec<f64>,
    /// The live viewer position feeds' figures.
    pub viewer_feeds: Vec<crate::viewer_feed::FeedFigures>,
    /// Per stage (same order as the report's stages), the times the progress watchdog saw it
    /// stall.
    pub stalls: Vec<u64>,
}

/// The snapshot shared between the run loop (writer) and the server (reader).
pub type SharedSnapshot = Arc<Mutex<Snapshot>>;

/// The media type of what [`render`] writes.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// A sample's value.
#[derive(Clone, Copy, Debug)]
enum Num {
    Int(u64),
    Real(f64),
}

impl From<u64> for Num {
    fn from(v: u64) -> Self {
        Self::Int(v)
    }
}
impl From<usize> for Num {
    fn from(v: usize) -> Self {
        Self::Int(v as u64)
    }
}
impl From<f64> for Num {
    fn from(v: f64) -> Self {
        Self::Real(v)
    }
}

type Labels = Vec<(&'static str, String)>;

/// One metric family: its samples, each with its labels.
#[derive(Debug)]
struct Family {
    name: String,
    help: &'static str,
    counter: bool,
    samples: Vec<(Labels, Num)>,
}

impl Family {
    /// A sample labelled `labels`.
    fn at(&mut self, labels: &[(&'static str, &str)], v: impl Into<Num>) -> &mut Self {
        let labels = labels.iter().map(|(k, v)| (*k, v.to_string())).collect();
        self.samples.push((labels, v.into()));
        self
    }

    /// The family's one unlabelled sample.
    fn set(&mut self, v: impl Into<Num>) {
        self.samples.push((Vec::new(), v.into()));
    }
}

/// A scrape's families, in order, encoded by `prometheus-client`.
#[derive(Debug, Default)]
struct Families(Vec<Family>);

impl Families {
    fn add(&mut self, name: impl Into<String>, help: &'static str, counter: bool) -> &mut Family {
        self.0.push(Family {
            name: name.into(),
            help,
            counter,
            samples: Vec::new(),
        });
        let last = self.0.len() - 1;
        &mut self.0[last]
    }

    /// A counter family; `name` ends in `_total` (which the encoder adds back).
    fn counter(&mut self, name: impl Into<String>, help: &'static str) -> &mut Family {
        self.add(name, help, true)
    }

    fn gauge(&mut self, name: impl Into<String>, help: &'static str) -> &mut Family {
        self.add(name, help, false)
    }
}

fn encode_value(
    counter: bool,
    v: Num,
    e: prometheus_client::encoding::MetricEncoder<'_>,
) -> std::fmt::Result {
    match (counter, v) {
        (true, Num::Int(n)) => ConstCounter::new(n).encode(e),
        (true, Num::Real(x)) => ConstCounter::new(x).encode(e),
        (false, Num::Int(n)) => ConstGauge::new(n).encode(e),
        (false, Num::Real(x)) => ConstGauge::new(x).encode(e),
    }
}

impl Collector for Families {
    fn encode(&self, mut encoder: DescriptorEncoder<'_>) -> std::fmt::Result {
        for f in &self.0 {
            let (name, kind) = if f.counter {
                let n = f.name.strip_suffix("_total").unwrap_or(&f.name);
                (n, MetricType::Counter)
            } else {
                (f.name.as_str(), MetricType::Gauge)
            };
            let mut metric = encoder.encode_descriptor(name, f.help, None, kind)?;
            match &f.samples[..] {
                // An unlabelled sample is written bare (an empty set would write `{}`).
                [(labels, v)] if labels.is_empty() => encode_value(f.counter, *v, metric)?,
                samples => {
                    for (labels, v) in samples {
                        encode_value(f.counter, *v, metric.encode_family(labels)?)?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// The snapshot in the OpenMetrics text format. Times in seconds (Prometheus' base unit).
pub fn render(s: &Snapshot) -> String {
    let mut registry = Registry::default();
    registry.register_collector(Box::new(families(s)));
    let mut out = String::with_capacity(16 * 1024);
    // Writing to a String does not fail; the collector's own encoding is ours and total.
    if let Err(e) = prometheus_client::encoding::text::encode(&mut out, &registry) {
        tracing::warn!("metrics encoding: {e}");
    }
    out
}

fn families(s: &Snapshot) -> Families {
    let mut f = Families::default();
    let up = f.gauge("holorig_up", "1 while the pipeline runs.");
    let Some(r) = &s.report else {
        up.set(0u64);
        return f;
    };
    up.set(1u64);
    f.gauge(
        "holorig_uptime_seconds",
        "Seconds since the pipeline started.",
    )
    .set(r.elapsed_s);
    stages(&mut f, s, r);
    totals(&mut f, r);
    faults(&mut f, r);
    auto(&mut f, r);
    fields(&mut f, r);
    viewer_feeds(&mut f, &s.viewer_feeds);
    if let Some(l) = &r.link {
        link(&mut f, l);
    }
    f
}

fn stages(f: &mut Families, s: &Snapshot, r: &PipelineReport) {
    type Count = fn(&holorig_pipeline::runtime::StageReport) -> u64;
    let counters: [(&str, &'static str, Count); 6] = [
        ("processed", "Items a stage processed.", |x| x.processed),
        ("received", "Items pushed into a stage's input.", |x| {
            x.received
        }),
        (
            "dropped",
            "Items dropped at a stage's full input (newest wins).",
            |x| x.dropped,
        ),
        ("discarded", "Items a stage discarded on purpose.", |x| {
            x.discarded
        }),
        ("errors", "Items that failed in a stage.", |x| x.errors),
        (
            "panics",
            "Items whose processing panicked in a stage (caught; the stage went on).",
            |x| x.panics,
        ),
    ];
    for (what, help, get) in counters {
        let fam = f.counter(format!("holorig_stage_{what}_total"), help);
        for st in &r.stages {
            fam.at(&[("stage", &st.name)], get(st));
        }
    }
    let fps = f.gauge(
        "holorig_stage_fps",
        "Items a stage processed per second over the last status interval.",
    );
    for (st, v) in r.stages.iter().zip(&s.fps) {
        fps.at(&[("stage", &st.name)], *v);
    }
    for (name, help, pick) in [
        (
            "holorig_stage_process_seconds",
            "Processing time per item, by quantile.",
            0,
        ),
        (
            "holorig_stage_latency_seconds",
            "Latency from capture to the end of a stage, by quantile.",
            1,
        ),
    ] {
        let fam = f.gauge(name, help);
        for st in &r.stages {
            let (p50, p99) = if pick == 0 {
                st.process_ms
            } else {
                st.latency_ms
            };
            for (q, v) in [("0.5", p50), ("0.99", p99)] {
                fam.at(&[("stage", &st.name), ("quantile", q)], v / 1000.0);
            }
        }
    }
    type Gauge = fn(&holorig_pipeline::runtime::StageReport) -> usize;
    let gauges: [(&str, &'static str, Gauge); 2] = [
        (
            "holorig_stage_queue_depth",
            "Items waiting in a stage's input now.",
            |x| x.queued,
        ),
        (
            "holorig_stage_queue_capacity",
            "Capacity of a stage's input queue.",
            |x| x.queue_max.1,
        ),
    ];
    for (name, help, get) in gauges {
        let fam = f.gauge(name, help);
        for st in &r.stages {
            fam.at(&[("stage", &st.name)], get(st));
        }
    }
    let fam = f.gauge(
        "holorig_stage_stalled_seconds",
        "Seconds a stage has had work (an item in hand or waiting) without finishing one; 0 while it makes progress.",
    );
    for st in &r.stages {
        fam.at(&[("stage", &st.name)], st.stalled_s);
    }
    let fam = f.counter(
        "holorig_stage_stalls_total",
        "Times the progress watchdog saw a stage stall (work waiting, nothing finished for [watchdog] stage_stall_s).",
    );
    for (k, st) in r.stages.iter().enumerate() {
        fam.at(
            &[("stage", &st.name)],
            s.stalls.get(k).copied().unwrap_or(0),
        );
    }
}

fn totals(f: &mut Families, r: &PipelineReport) {
    let g = &r.grouping;
    let sets = f.counter("holorig_capture_sets_total", "Capture sets by outcome.");
    for (kind, v) in [
        ("complete", g.complete),
        ("incomplete_emitted", g.incomplete_emitted),
        ("incomplete_dropped", g.incomplete_dropped),
    ] {
        sets.at(&[("outcome", kind)], v);
    }
    f.counter(
        "holorig_late_frames_total",
        "Frames that arrived after their capture set had left.",
    )
    .set(g.late);
    f.counter(
        "holorig_capture_clock_resyncs_total",
        "Times a camera's clock jumped (a restarted device) and its offset was estimated anew.",
    )
    .set(g.resynced);
    f.counter(
        "holorig_capture_grouper_resumed_total",
        "Times every camera was over a second past the last capture set at once (the grouper was held up) and sets started afresh.",
    )
    .set(g.resumed);
    let totals: [(&str, &'static str, u64); 9] = [
        (
            "holorig_viewers_added_total",
            "Viewers added while running (control endpoint).",
            r.viewers_added,
        ),
        (
            "holorig_viewers_removed_total",
            "Viewers removed while running (control endpoint).",
            r.viewers_removed,
        ),
        (
            "holorig_holograms_total",
            "Holograms computed, all viewers.",
            r.holograms,
        ),
        (
            "holorig_fusion_points_out_total",
            "Points in the fused clouds, all capture sets.",
            r.fused_points,
        ),
        (
            "holorig_fusion_normals_from_ray_total",
            "Fused points whose normal could not be estimated from their neighbours and was taken from their camera's viewing ray.",
            r.fusion_normals_from_ray,
        ),
        (
            "holorig_cgh_points_in_total",
            "Points given to the viewer (CGH) stages, all holograms.",
            r.viewer_points_in,
        ),
        (
            "holorig_cgh_points_culled_backface_total",
            "Points dropped by back-face selection, all holograms.",
            r.culled_backface,
        ),
        (
            "holorig_cgh_points_culled_occlusion_total",
            "Points dropped as hidden by the occlusion cull, all holograms.",
            r.culled_occlusion,
        ),
        (
            "holorig_cgh_point_pixels_total",
            "Point-pixel pairs the CGH evaluated.",
            r.point_pixels,
        ),
    ];
    for (name, help, v) in totals {
        f.counter(name, help).set(v);
    }
    let rate = if r.cgh_busy_s > 0.0 {
        r.point_pixels as f64 / r.cgh_busy_s
    } else {
        0.0
    };
    f.gauge(
        "holorig_cgh_point_pixels_per_second",
        "Point-pixel pairs per second of CGH stage time.",
    )
    .set(rate);
}

/// Each camera's faults, the threads a stop left behind, the clock offsets.
fn faults(f: &mut Families, r: &PipelineReport) {
    let fam = f.counter(
        "holorig_camera_reacquired_total",
        "Times a camera's device was reacquired after it was lost.",
    );
    for (k, n) in r.reacquired.iter().enumerate() {
        fam.at(&[("camera", &k.to_string())], *n);
    }
    type CameraCount = fn(&holorig_pipeline::camera::CameraFaults) -> u64;
    let camera_faults: [(&str, &'static str, CameraCount); 5] = [
        (
            "errors",
            "Source errors of a camera (device failures).",
            |c| c.errors,
        ),
        (
            "timeouts",
            "Captures a camera did not deliver within the capture timeout.",
            |c| c.timeouts,
        ),
        (
            "rejected",
            "Malformed captures of a camera dropped before fusion.",
            |c| c.rejected,
        ),
        (
            "stalls",
            "Capture calls of a camera that took longer than the capture timeout.",
            |c| c.stalls,
        ),
        (
            "restarts",
            "Times a camera's source panicked and was restarted.",
            |c| c.restarts,
        ),
    ];
    for (what, help, get) in camera_faults {
        let fam = f.counter(format!("holorig_camera_{what}_total"), help);
        for (k, c) in r.cameras.iter().enumerate() {
            fam.at(&[("camera", &k.to_string())], get(c));
        }
    }
    f.gauge(
        "holorig_stuck_threads",
        "Threads still running at the stop deadline, left detached (0 while running).",
    )
    .set(r.stuck_threads.len());
    if let Some(Ok(c)) = &r.clock {
        let fam = f.gauge(
            "holorig_camera_clock_offset_microseconds",
            "A camera's clock minus the reference camera's, estimated from the first frames.",
        );
        for (k, o) in c.clock_offsets_us.iter().enumerate() {
            if let Some(o) = o {
                fam.at(&[("camera", &k.to_string())], *o as f64);
            }
        }
    }
}

/// A split rig's link: the clouds that crossed, and each watched host, up or away.
fn link(f: &mut Families, l: &holorig_pipeline::remote::LinkReport) {
    for (what, help, n) in [
        (
            "clouds",
            "Cloud frames this host sent (fusion host) or received (CGH host).",
            l.clouds,
        ),
        ("bytes", "Bytes of those cloud frames.", l.bytes),
        (
            "replaced",
            "Whole cloud frames dropped because a newer one replaced them (newest wins).",
            l.replaced,
        ),
        (
            "failed",
            "Cloud frames the link refused or that did not decode.",
            l.failed,
        ),
        (
            "holograms_relayed",
            "Encoded holograms from another host shown on an SLM of this host.",
            l.holograms_relayed,
        ),
    ] {
        f.counter(format!("holorig_link_{what}_total"), help)
            .at(&[("host", &l.host)], n);
    }
    if let Some(age) = l.last_cloud_age_s {
        f.gauge(
            "holorig_link_last_cloud_age_seconds",
            "Seconds since the last cloud frame crossed.",
        )
        .at(&[("host", &l.host)], age);
    }
    let up = f.gauge(
        "holorig_host_up",
        "1 while a watched host of the rig is there (its liveliness token), 0 while it is away.",
    );
    for p in &l.peers {
        up.at(&[("host", &p.host)], u64::from(p.up));
    }
    let losses = f.counter(
        "holorig_host_losses_total",
        "Times a watched host of the rig went away.",
    );
    for p in &l.peers {
        losses.at(&[("host", &p.host)], p.losses);
    }
}

/// How the hologram planes' fields were brought up to date, by kind, and the least drift a
/// kept field measured (`incremental`).
fn fields(f: &mut Families, r: &PipelineReport) {
    let fam = f.counter(
        "holorig_cgh_fields_total",
        "Hologram planes by how their field was brought up to date: unchanged (kept, nothing computed), incremental (the points that changed), full (recomputed), standby (recomputed without a diff, the scene changing everywhere).",
    );
    let u = &r.field_updates;
    for (kind, n) in [
        ("unchanged", u.unchanged),
        ("incremental", u.incremental),
        ("full", u.full),
        ("standby", u.standby),
    ] {
        fam.at(&[("kind", kind)], n);
    }
    if let Some(db) = r.incremental_drift_psnr_db {
        f.gauge(
            "holorig_cgh_incremental_drift_psnr_db",
            "The least PSNR bound of a kept field's drift against its periodic recompute, dB.",
        )
        .set(db);
    }
}

/// With `method = "auto"`: each viewer's choice (labelled with its method and knobs), its
/// measured PSNR and time, whether it met the budget, and how often it changed.
fn auto(f: &mut Families, r: &PipelineReport) {
    let chosen: Vec<(String, &holorig_cgh::AutoChoice)> = r
        .auto
        .iter()
        .enumerate()
        .filter_map(|(k, a)| Some((k.to_string(), a.as_ref()?)))
        .collect();
    if chosen.is_empty() {
        return;
    }
    type Value = fn(&holorig_cgh::AutoChoice) -> f64;
    let families: [(&str, &'static str, Value); 3] = [
        (
            "holorig_cgh_auto_psnr_db",
            "PSNR of the chosen method's reconstruction against the exact field's, dB, as measured.",
            |a| a.psnr_db,
        ),
        (
            "holorig_cgh_auto_hologram_seconds",
            "The chosen method's time for one hologram (all wavelengths), seconds.",
            |a| a.seconds,
        ),
        (
            "holorig_cgh_auto_within_budget",
            "1 when the chosen method meets min_psnr_db (0: none did, the most accurate is used).",
            |a| f64::from(u8::from(a.within_budget)),
        ),
    ];
    for (name, help, get) in families {
        let fam = f.gauge(name, help);
        for (k, a) in &chosen {
            let method = a.settings.method.to_string();
            let choice = a.settings.to_string();
            fam.at(
                &[("viewer", k), ("method", &method), ("choice", &choice)],
                get(a),
            );
        }
    }
    let fam = f.counter(
        "holorig_cgh_auto_switches_total",
        "Times the automatic choice of method changed.",
    );
    for (k, a) in &chosen {
        fam.at(&[("viewer", k)], a.switches);
    }
}

/// The live viewer feeds' families, by viewer (slot); none without feeds.
fn viewer_feeds(f: &mut Families, feeds: &[crate::viewer_feed::FeedFigures]) {
    if feeds.is_empty() {
        return;
    }
    type Count = fn(&crate::viewer_feed::FeedFigures) -> u64;
    let counters: [(&str, &'static str, Count); 3] = [
        (
            "applied",
            "Live position updates that moved the viewer.",
            |f| f.applied,
        ),
        (
            "rejected",
            "Live position messages dropped as malformed, out of range, late, replayed or unauthenticated.",
            |f| f.rejected,
        ),
        (
            "ignored",
            "Live position messages for a removed viewer (idle slot).",
            |f| f.ignored,
        ),
    ];
    for (what, help, get) in counters {
        let fam = f.counter(format!("holorig_viewer_feed_{what}_total"), help);
        for feed in feeds {
            fam.at(&[("viewer", &feed.viewer.to_string())], get(feed));
        }
    }
    let fam = f.gauge(
        "holorig_viewer_feed_last_update_age_seconds",
        "Seconds since a viewer's feed last moved it (absent before the first update).",
    );
    for feed in feeds {
        if let Some(age) = feed.last_update_age_s {
            fam.at(&[("viewer", &feed.viewer.to_string())], age);
        }
    }
}

/// The endpoint's answers: the snapshot at GET /metrics.
struct Metrics(SharedSnapshot);

impl Handler for Metrics {
    fn handle(&self, r: &Request) -> Response {
        match (r.method.as_str(), r.path.as_str()) {
            ("GET", "/metrics") => {
                let snap = self.0.lock().map(|s| s.clone()).unwrap_or_default();
                Response::new(200, CONTENT_TYPE, render(&snap))
            }
            ("GET", _) => Response::text(404, "only /metrics is served\n"),
            _ => Response::text(405, "only GET is served\n"),
        }
    }
}

/// The metrics server, stopped when dropped.
pub struct MetricsServer {
    addr: SocketAddr,
    _server: Server,
}

impl MetricsServer {
    /// Listen on `addr` and serve `snapshot` at GET /metrics, within `limits`.
    pub fn start(
        addr: SocketAddr,
        snapshot: SharedSnapshot,
        limits: Limits,
    ) -> crate::Result<Self> {
        use crate::Context;
        let listener = TcpListener::bind(addr)
            .with_context(|| format!("binding the metrics endpoint {addr}"))?;
        let addr = listener
            .local_addr()
            .with_context(|| format!("reading the metrics endpoint's address {addr}"))?;
        let server = Server::start(
            "metrics-http",
            Listener::Tcp(listener),
            limits,
            Arc::new(Metrics(snapshot)),
        )?;
        Ok(Self {
            addr,
            _server: server,
        })
    }

    /// The address it listens on (the port resolved when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}
