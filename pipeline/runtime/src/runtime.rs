//! Stage threads: a tiny task trait with no-op lifecycle defaults, a runner that pops from the
//! stage's input link, times every item, and shuts down cleanly on request or when its input
//! is finished, joining every thread (within a deadline: a thread stuck in a device call is
//! named and left behind). A panic while processing an item is caught, logged and counted, and
//! the stage restarted ([`Stage::restart`]) before the next item.

use crate::link::{Link, LinkStats};
use crate::metrics::{HistogramSnapshot, StageMetrics, monotonic_us, panic_message, should_log};
use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A failure of one item in a stage: counted and reported, the stage goes on.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct StageError(pub String);

/// Items that know when their data was captured (for end-to-end latency).
pub trait Timed {
    /// When the item's first frame arrived from its source.
    fn origin(&self) -> Option<Instant>;
}

/// One pipeline stage. It owns its output links and pushes to them from `process`.
pub trait Stage: Send + 'static {
    /// What the stage consumes.
    type Input: Send + Timed + 'static;

    /// Called once on the stage's thread before the first item.
    fn start(&mut self) -> Result<(), StageError> {
        Ok(())
    }

    /// Process one item.
    fn process(&mut self, input: Self::Input) -> Result<(), StageError>;

    /// Called when no item arrived for a while (for time-outs).
    fn idle(&mut self) {}

    /// Called after `process` panicked (the panic is caught, logged and counted), before the
    /// next item: reset whatever state the interrupted item may have left half-changed.
    /// Default: nothing to reset.
    fn restart(&mut self) {}

    /// Called once when the stage ends; close the output links here.
    fn stop(&mut self) {}
}

struct Entry {
    name: String,
    metrics: Arc<StageMetrics>,
    input: Option<Box<dyn Fn() -> LinkStats + Send + Sync>>,
    handle: Option<JoinHandle<()>>,
    wake: Option<Box<dyn Fn() + Send + Sync>>,
    last_error: Arc<std::sync::Mutex<Option<String>>>,
}

/// One stage's figures, for reports.
#[derive(Clone, Debug, PartialEq)]
pub struct StageReport {
    /// Stage name.
    pub name: String,
    /// Items processed.
    pub processed: u64,
    /// Items pushed into the stage's input.
    pub received: u64,
    /// Items dropped at the stage's input (newest wins).
    pub dropped: u64,
    /// Items waiting in the stage's input now.
    pub queued: usize,
    /// Items the stage discarded on purpose.
    pub discarded: u64,
    /// Items that failed.
    pub errors: u64,
    /// Items whose processing panicked (each caught; the stage restarted and went on).
    pub panics: u64,
    /// Processing time per item, median and 99th percentile, ms.
    pub process_ms: (f64, f64),
    /// Mean processing time per item, ms.
    pub process_mean_ms: f64,
    /// Latency from capture to the end of this stage, median and 99th percentile, ms.
    pub latency_ms: (f64, f64),
    /// The latency histogram's counts, for quantiles over a window of a long run.
    pub latency: HistogramSnapshot,
    /// Input queue's deepest fill and its capacity.
    pub queue_max: (usize, usize),
    /// The last error message, if any.
    pub last_error: Option<String>,
    /// Seconds the stage has had work (an item in hand, or items waiting) without its loop
    /// turning (no item finished, no empty poll); 0 while it makes progress or waits for
    /// input. The progress watchdog compares it with its limit.
    pub stalled_s: f64,
}

/// The running stage threads.
pub struct Runtime {
    stop: Arc<AtomicBool>,
    entries: Vec<Entry>,
    idle_period: Duration,
}

impl Default for Runtime {
    fn default() -> Self {
        Self::new()
    }
}

impl Runtime {
    /// An empty runtime.
    pub fn new() -> Self {
        Self {
            stop: Arc::new(AtomicBool::new(false)),
            entries: Vec::new(),
            idle_period: Duration::from_millis(5),
        }
    }

    /// The flag that asks every thread to stop.
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.stop)
    }

    /// Spawn `stage` on its own thread, fed from `input`.
    pub fn spawn_stage<S: Stage>(
        &mut self,
        name: &str,
        input: Arc<Link<S::Input>>,
        stage: S,
    ) -> Result<Arc<StageMetrics>, std::io::Error> {
        self.spawn_stage_with(name, input, stage, |body| body())
    }

    /// Like [`Runtime::spawn_stage`], with the stage's whole loop run through `runner` (e.g.
    /// inside a thread pool, so that the stage's parallel work uses that pool's workers).
    pub fn spawn_stage_with<S: Stage>(
        &mut self,
        name: &str,
        input: Arc<Link<S::Input>>,
        mut stage: S,
        runner: impl FnOnce(Box<dyn FnOnce() + Send>) + Send + 'static,
    ) -> Result<Arc<StageMetrics>, std::io::Error> {
        let metrics = Arc::new(StageMetrics::default());
        let m = Arc::clone(&metrics);
        let stop = Arc::clone(&self.stop);
        let link = Arc::clone(&input);
        let idle = self.idle_period;
        let last_error = Arc::new(std::sync::Mutex::new(None));
        let err_slot = Arc::clone(&last_error);
        let stage_name = name.to_string();
        let body = move || {
            let record_error = |e: StageError| {
                StageMetrics::add(&m.errors, 1);
                let count = StageMetrics::get(&m.errors);
                if should_log(count) {
                    tracing::warn!(stage = %stage_name, errors = count, "{e}");
                }
                if let Ok(mut slot) = err_slot.lock() {
                    *slot = Some(e.0);
                }
            };
            if let Err(e) = stage.start() {
                record_error(e);
            }
            m.alive_at_us.store(monotonic_us(), Ordering::Relaxed);
            // Items taken from the input, for naming the one a panic interrupted.
            let mut item_no = 0u64;
            while !stop.load(Ordering::Acquire) {
                match link.pop_timeout(idle) {
                    Some(item) => {
                        let origin = item.origin();
                        let t0 = Instant::now();
                        m.busy_since_us.store(monotonic_us(), Ordering::Relaxed);
                        // The stage's state may be half-changed by a panic: `restart` is
                        // where it is put right, hence the assertion.
                        match std::panic::catch_unwind(AssertUnwindSafe(|| stage.process(item))) {
                            Ok(Ok(())) => StageMetrics::add(&m.processed, 1),
                            Ok(Err(e)) => record_error(e),
                            Err(payload) => {
                                StageMetrics::add(&m.panics, 1);
                                let count = StageMetrics::get(&m.panics);
                                if should_log(count) {
                                    tracing::error!(
                                        stage = %stage_name,
                                        item = item_no,
                                        panics = count,
                                        "stage panicked: {}; restarting it",
                                        panic_message(payload.as_ref())
                                    );
                                }
                                if let Ok(mut slot) = err_slot.lock() {
                                    *slot = Some(format!(
                                        "panic at item {item_no}: {}",
                                        panic_message(payload.as_ref())
                                    ));
                                }
                                stage.restart();
                            }
                        }
                        item_no += 1;
                        let t1 = Instant::now();
                        m.busy_since_us.store(0, Ordering::Relaxed);
                        m.alive_at_us.store(monotonic_us(), Ordering::Relaxed);
                        m.process_time.record(t1 - t0);
                        if let Some(o) = origin {
                            m.latency.record(t1.saturating_duration_since(o));
                        }
                    }
                    None => {
                        m.alive_at_us.store(monotonic_us(), Ordering::Relaxed);
                        stage.idle();
                        if link.is_finished() {
                            break;
                        }
                    }
                }
            }
            stage.stop();
        };
        let handle = std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || runner(Box::new(body)))?;
        let stats_link = Arc::clone(&input);
        let wake_link = input;
        self.entries.push(Entry {
            name: name.to_string(),
            metrics: Arc::clone(&metrics),
            input: Some(Box::new(move || stats_link.stats())),
            handle: Some(handle),
            wake: Some(Box::new(move || wake_link.wake())),
            last_error,
        });
        Ok(metrics)
    }

    /// Spawn a thread that runs `body(stop_flag, metrics)` (a source); it has no input link.
    pub fn spawn_thread(
        &mut self,
        name: &str,
        body: impl FnOnce(Arc<AtomicBool>, Arc<StageMetrics>) + Send + 'static,
    ) -> Result<Arc<StageMetrics>, std::io::Error> {
        let metrics = Arc::new(StageMetrics::default());
        let m = Arc::clone(&metrics);
        let stop = Arc::clone(&self.stop);
        let handle = std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || body(stop, m))?;
        self.entries.push(Entry {
            name: name.to_string(),
            metrics: Arc::clone(&metrics),
            input: None,
            handle: Some(handle),
            wake: None,
            last_error: Arc::new(std::sync::Mutex::new(None)),
        });
        Ok(metrics)
    }

    /// Figures of every stage so far.
    pub fn reports(&self) -> Vec<StageReport> {
        let now = monotonic_us();
        self.entries
            .iter()
            .map(|e| {
                let m = &e.metrics;
                let link = e.input.as_ref().map(|f| f()).unwrap_or_default();
                let busy = StageMetrics::get(&m.busy_since_us) != 0;
                let alive = StageMetrics::get(&m.alive_at_us);
                // Sources (no input) and stages not yet started have no loop to watch.
                let stalled_s = if e.input.is_some() && alive != 0 && (busy || link.depth > 0) {
                    now.saturating_sub(alive) as f64 * 1e-6
                } else {
                    0.0
                };
                StageReport {
                    name: e.name.clone(),
                    processed: StageMetrics::get(&m.processed),
                    received: link.pushed,
                    dropped: link.dropped,
                    queued: link.depth,
                    discarded: StageMetrics::get(&m.discarded),
                    errors: StageMetrics::get(&m.errors),
                    panics: StageMetrics::get(&m.panics),
                    process_ms: (
                        m.process_time.quantile_ms(0.5),
                        m.process_time.quantile_ms(0.99),
                    ),
                    process_mean_ms: m.process_time.mean_ms(),
                    latency_ms: (m.latency.quantile_ms(0.5), m.latency.quantile_ms(0.99)),
                    latency: m.latency.snapshot(),
                    queue_max: (link.max_depth, link.capacity),
                    last_error: e.last_error.lock().ok().and_then(|s| s.clone()),
                    stalled_s,
                }
            })
            .collect()
    }

    /// True when every thread has finished.
    pub fn is_finished(&self) -> bool {
        self.entries
            .iter()
            .all(|e| e.handle.as_ref().is_none_or(|h| h.is_finished()))
    }

    /// Ask every thread to stop and wake the parked ones.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::Release);
        for e in &self.entries {
            if let Some(w) = &e.wake {
                w();
            }
        }
    }

    /// Join every thread (after a stop request, or once the sources have ended), waiting no
    /// longer than `deadline` in all: threads still running then (stuck in a device call that
    /// does not return) are left detached and named in [`Joined::stuck`].
    pub fn join_within(&mut self, deadline: Duration) -> Joined {
        let end = Instant::now() + deadline;
        let mut joined = Joined::default();
        for e in &mut self.entries {
            let Some(h) = e.handle.take() else { continue };
            while !h.is_finished() && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(2));
            }
            if !h.is_finished() {
                tracing::error!(thread = %e.name, "still running at the stop deadline; left behind");
                joined.stuck.push(e.name.clone());
            } else if h.join().is_err() {
                joined.panicked.push(e.name.clone());
            }
        }
        joined
    }

    /// Join every thread, waiting for each however long it takes (see
    /// [`Runtime::join_within`] for a bounded wait). Returns the names of threads that panicked.
    pub fn join(&mut self) -> Vec<String> {
        let mut panicked = Vec::new();
        for e in &mut self.entries {
            if let Some(h) = e.handle.take()
                && h.join().is_err()
            {
                panicked.push(e.name.clone());
            }
        }
        panicked
    }
}

/// What [`Runtime::join_within`] found.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Joined {
    /// Threads that ended by panicking.
    pub panicked: Vec<String>,
    /// Threads still running at the deadline, left detached.
    pub stuck: Vec<String>,
}

/// How long a dropped [`Runtime`] waits for its threads.
pub const DROP_JOIN_DEADLINE: Duration = Duration::from_secs(5);

impl Drop for Runtime {
    fn drop(&mut self) {
        self.request_stop();
        // Bounded: a thread stuck in a device call must not hang whoever drops the runtime.
        self.join_within(DROP_JOIN_DEADLINE);
    }
}
