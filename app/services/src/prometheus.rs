//! `holorig run`'s live metrics in the Prometheus text format (version 0.0.4), served on
//! localhost by a small HTTP/1.1 server on its own thread (GET /metrics only).

use holorig_pipeline::PipelineReport;
use std::fmt::Write as _;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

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
}

/// The snapshot shared between the run loop (writer) and the server (reader).
pub type SharedSnapshot = Arc<Mutex<Snapshot>>;

fn family(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// Label values escaped as the text format wants (backslash, quote, newline).
fn escape(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// The snapshot in the Prometheus text format. Times in seconds (Prometheus' base unit).
pub fn render(s: &Snapshot) -> String {
    let mut out = String::with_capacity(8192);
    family(
        &mut out,
        "holorig_up",
        "gauge",
        "1 while the pipeline runs.",
    );
    let Some(r) = &s.report else {
        out.push_str("holorig_up 0\n");
        return out;
    };
    out.push_str("holorig_up 1\n");
    family(
        &mut out,
        "holorig_uptime_seconds",
        "gauge",
        "Seconds since the pipeline started.",
    );
    let _ = writeln!(out, "holorig_uptime_seconds {:.3}", r.elapsed_s);

    type Counter = fn(&holorig_pipeline::runtime::StageReport) -> u64;
    let counters: [(&str, &str, Counter); 5] = [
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
    ];
    for (what, help, get) in counters {
        let name = format!("holorig_stage_{what}_total");
        family(&mut out, &name, "counter", help);
        for st in &r.stages {
            let _ = writeln!(out, "{name}{{stage=\"{}\"}} {}", escape(&st.name), get(st));
        }
    }
    family(
        &mut out,
        "holorig_stage_fps",
        "gauge",
        "Items a stage processed per second over the last status interval.",
    );
    for (st, fps) in r.stages.iter().zip(&s.fps) {
        let _ = writeln!(
            out,
            "holorig_stage_fps{{stage=\"{}\"}} {fps:.3}",
            escape(&st.name)
        );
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
        family(&mut out, name, "gauge", help);
        for st in &r.stages {
            let (p50, p99) = if pick == 0 {
                st.process_ms
            } else {
                st.latency_ms
            };
            for (q, v) in [("0.5", p50), ("0.99", p99)] {
                let _ = writeln!(
                    out,
                    "{name}{{stage=\"{}\",quantile=\"{q}\"}} {:.6}",
                    escape(&st.name),
                    v / 1000.0
                );
            }
        }
    }
    type Gauge = fn(&holorig_pipeline::runtime::StageReport) -> usize;
    let gauges: [(&str, &str, Gauge); 2] = [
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
        family(&mut out, name, "gauge", help);
        for st in &r.stages {
            let _ = writeln!(out, "{name}{{stage=\"{}\"}} {}", escape(&st.name), get(st));
        }
    }
    let g = &r.grouping;
    family(
        &mut out,
        "holorig_capture_sets_total",
        "counter",
        "Capture sets by outcome.",
    );
    for (kind, v) in [
        ("complete", g.complete),
        ("incomplete_emitted", g.incomplete_emitted),
        ("incomplete_dropped", g.incomplete_dropped),
    ] {
        let _ = writeln!(out, "holorig_capture_sets_total{{outcome=\"{kind}\"}} {v}");
    }
    family(
        &mut out,
        "holorig_late_frames_total",
        "counter",
        "Frames that arrived after their capture set had left.",
    );
    let _ = writeln!(out, "holorig_late_frames_total {}", g.late);
    let totals: [(&str, &str, u64); 8] = [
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
        family(&mut out, name, "counter", help);
        let _ = writeln!(out, "{name} {v}");
    }
    family(
        &mut out,
        "holorig_cgh_point_pixels_per_second",
        "gauge",
        "Point-pixel pairs per second of CGH stage time.",
    );
    let rate = if r.cgh_busy_s > 0.0 {
        r.point_pixels as f64 / r.cgh_busy_s
    } else {
        0.0
    };
    let _ = writeln!(out, "holorig_cgh_point_pixels_per_second {rate:.1}");
    family(
        &mut out,
        "holorig_camera_reacquired_total",
        "counter",
        "Times a camera's device was reacquired after it was lost.",
    );
    for (k, n) in r.reacquired.iter().enumerate() {
        let _ = writeln!(out, "holorig_camera_reacquired_total{{camera=\"{k}\"}} {n}");
    }
    // Faults: each camera's, each stage's caught panics, and the threads a stop left behind.
    type CameraCount = fn(&holorig_pipeline::camera::CameraFaults) -> u64;
    let camera_faults: [(&str, &str, CameraCount); 5] = [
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
        let name = format!("holorig_camera_{what}_total");
        family(&mut out, &name, "counter", help);
        for (k, c) in r.cameras.iter().enumerate() {
            let _ = writeln!(out, "{name}{{camera=\"{k}\"}} {}", get(c));
        }
    }
    family(
        &mut out,
        "holorig_stage_panics_total",
        "counter",
        "Items whose processing panicked in a stage (caught; the stage went on).",
    );
    for st in &r.stages {
        let _ = writeln!(
            out,
            "holorig_stage_panics_total{{stage=\"{}\"}} {}",
            escape(&st.name),
            st.panics
        );
    }
    family(
        &mut out,
        "holorig_stuck_threads",
        "gauge",
        "Threads still running at the stop deadline, left detached (0 while running).",
    );
    let _ = writeln!(out, "holorig_stuck_threads {}", r.stuck_threads.len());
    if let Some(Ok(c)) = &r.clock {
        family(
            &mut out,
            "holorig_camera_clock_offset_microseconds",
            "gauge",
            "A camera's clock minus the reference camera's, estimated from the first frames.",
        );
        for (k, o) in c.clock_offsets_us.iter().enumerate() {
            if let Some(o) = o {
                let _ = writeln!(
                    out,
                    "holorig_camera_clock_offset_microseconds{{camera=\"{k}\"}} {o}"
                );
            }
        }
    }
    render_auto(&mut out, r);
    render_fields(&mut out, r);
    render_viewer_feeds(&mut out, &s.viewer_feeds);
    if let Some(l) = &r.link {
        render_link(&mut out, l);
    }
    out
}

/// A split rig's link: the clouds that crossed, and each watched host, up or away.
fn render_link(out: &mut String, l: &holorig_pipeline::remote::LinkReport) {
    let host = escape(&l.host);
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
        let name = format!("holorig_link_{what}_total");
        family(out, &name, "counter", help);
        let _ = writeln!(out, "{name}{{host=\"{host}\"}} {n}");
    }
    if let Some(age) = l.last_cloud_age_s {
        let name = "holorig_link_last_cloud_age_seconds";
        family(
            out,
            name,
            "gauge",
            "Seconds since the last cloud frame crossed.",
        );
        let _ = writeln!(out, "{name}{{host=\"{host}\"}} {age:.3}");
    }
    family(
        out,
        "holorig_host_up",
        "gauge",
        "1 while a watched host of the rig is there (its liveliness token), 0 while it is away.",
    );
    for p in &l.peers {
        let _ = writeln!(
            out,
            "holorig_host_up{{host=\"{}\"}} {}",
            escape(&p.host),
            u8::from(p.up)
        );
    }
    family(
        out,
        "holorig_host_losses_total",
        "counter",
        "Times a watched host of the rig went away.",
    );
    for p in &l.peers {
        let _ = writeln!(
            out,
            "holorig_host_losses_total{{host=\"{}\"}} {}",
            escape(&p.host),
            p.losses
        );
    }
}

/// How the hologram planes' fields were brought up to date, by kind, and the least drift a
/// kept field measured (`incremental`).
fn render_fields(out: &mut String, r: &PipelineReport) {
    let name = "holorig_cgh_fields_total";
    family(
        out,
        name,
        "counter",
        "Hologram planes by how their field was brought up to date: unchanged (kept, nothing computed), incremental (the points that changed), full (recomputed), standby (recomputed without a diff, the scene changing everywhere).",
    );
    let u = &r.field_updates;
    for (kind, n) in [
        ("unchanged", u.unchanged),
        ("incremental", u.incremental),
        ("full", u.full),
        ("standby", u.standby),
    ] {
        let _ = writeln!(out, "{name}{{kind=\"{kind}\"}} {n}");
    }
    if let Some(db) = r.incremental_drift_psnr_db {
        let name = "holorig_cgh_incremental_drift_psnr_db";
        family(
            out,
            name,
            "gauge",
            "The least PSNR bound of a kept field's drift against its periodic recompute, dB.",
        );
        let _ = writeln!(out, "{name} {db}");
    }
}

/// With `method = "auto"`: each viewer's choice (labelled with its method and knobs), its
/// measured PSNR and time, whether it met the budget, and how often it changed.
fn render_auto(out: &mut String, r: &PipelineReport) {
    let chosen: Vec<(usize, &holorig_cgh::AutoChoice)> = r
        .auto
        .iter()
        .enumerate()
        .filter_map(|(k, a)| Some((k, a.as_ref()?)))
        .collect();
    if chosen.is_empty() {
        return;
    }
    type Value = fn(&holorig_cgh::AutoChoice) -> f64;
    let families: [(&str, &str, &str, Value); 3] = [
        (
            "holorig_cgh_auto_psnr_db",
            "gauge",
            "PSNR of the chosen method's reconstruction against the exact field's, dB, as measured.",
            |a| a.psnr_db,
        ),
        (
            "holorig_cgh_auto_hologram_seconds",
            "gauge",
            "The chosen method's time for one hologram (all wavelengths), seconds.",
            |a| a.seconds,
        ),
        (
            "holorig_cgh_auto_within_budget",
            "gauge",
            "1 when the chosen method meets min_psnr_db (0: none did, the most accurate is used).",
            |a| f64::from(u8::from(a.within_budget)),
        ),
    ];
    for (name, kind, help, get) in families {
        family(out, name, kind, help);
        for (k, a) in &chosen {
            let _ = writeln!(
                out,
                "{name}{{viewer=\"{k}\",method=\"{}\",choice=\"{}\"}} {}",
                a.settings.method,
                escape(&a.settings.to_string()),
                get(a)
            );
        }
    }
    let name = "holorig_cgh_auto_switches_total";
    family(
        out,
        name,
        "counter",
        "Times the automatic choice of method changed.",
    );
    for (k, a) in &chosen {
        let _ = writeln!(out, "{name}{{viewer=\"{k}\"}} {}", a.switches);
    }
}

/// The live viewer feeds' families, by viewer (slot); none without feeds.
fn render_viewer_feeds(out: &mut String, feeds: &[crate::viewer_feed::FeedFigures]) {
    if feeds.is_empty() {
        return;
    }
    type Count = fn(&crate::viewer_feed::FeedFigures) -> u64;
    let counters: [(&str, &str, Count); 3] = [
        (
            "applied",
            "Live position updates that moved the viewer.",
            |f| f.applied,
        ),
        (
            "rejected",
            "Live position messages dropped as malformed, out of range or late.",
            |f| f.rejected,
        ),
        (
            "ignored",
            "Live position messages for a removed viewer (idle slot).",
            |f| f.ignored,
        ),
    ];
    for (what, help, get) in counters {
        let name = format!("holorig_viewer_feed_{what}_total");
        family(out, &name, "counter", help);
        for f in feeds {
            let _ = writeln!(out, "{name}{{viewer=\"{}\"}} {}", f.viewer, get(f));
        }
    }
    let name = "holorig_viewer_feed_last_update_age_seconds";
    family(
        out,
        name,
        "gauge",
        "Seconds since a viewer's feed last moved it (absent before the first update).",
    );
    for f in feeds {
        if let Some(age) = f.last_update_age_s {
            let _ = writeln!(out, "{name}{{viewer=\"{}\"}} {age:.3}", f.viewer);
        }
    }
}

/// The metrics server: a listener on its own thread, stopped when dropped.
pub struct MetricsServer {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl MetricsServer {
    /// Listen on `addr` and serve `snapshot` at GET /metrics.
    pub fn start(addr: SocketAddr, snapshot: SharedSnapshot) -> std::io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        let addr = listener.local_addr()?;
        // Non-blocking accept, polled, so that dropping the server ends the thread promptly.
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("metrics-http".into())
            .spawn(move || {
                while !flag.load(Ordering::Acquire) {
                    match listener.accept() {
                        Ok((stream, _)) => {
                            if let Err(e) = serve(stream, &snapshot) {
                                tracing::debug!("metrics request: {e}");
                            }
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            std::thread::sleep(Duration::from_millis(20));
                        }
                        Err(e) => {
                            tracing::warn!("metrics listener: {e}");
                            std::thread::sleep(Duration::from_millis(200));
                        }
                    }
                }
            })?;
        Ok(Self {
            addr,
            stop,
            thread: Some(thread),
        })
    }

    /// The address it listens on (the port resolved when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Answer one connection: the request line and headers read, one response written, closed.
fn serve(stream: TcpStream, snapshot: &SharedSnapshot) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_secs(2)))?;
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut request = String::new();
    reader.read_line(&mut request)?;
    // The headers are read and ignored; a body is never expected.
    let mut line = String::new();
    while reader.read_line(&mut line)? > 0 && line.trim_end() != "" {
        line.clear();
    }
    let mut parts = request.split_whitespace();
    let (method, path) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let (status, kind, body) = match (method, path) {
        ("GET", "/metrics") => {
            let snap = snapshot.lock().map(|s| s.clone()).unwrap_or_default();
            (
                "200 OK",
                "text/plain; version=0.0.4; charset=utf-8",
                render(&snap),
            )
        }
        ("GET", _) => (
            "404 Not Found",
            "text/plain",
            "only /metrics is served\n".into(),
        ),
        _ => (
            "405 Method Not Allowed",
            "text/plain",
            "only GET is served\n".into(),
        ),
    };
    let mut out = stream;
    write!(
        out,
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )?;
    out.flush()
}
