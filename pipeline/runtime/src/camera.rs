//! One camera's thread: it pulls captures from its source into pooled buffers and hands them to
//! the grouper, surviving what a failing device does. A panic inside the source is caught and
//! the source stopped and started again after a back-off; captures that fail validation (image
//! sizes against the source's calibration, a zero or backward timestamp) are dropped before
//! they reach fusion; a call that overruns its timeout is a stall. Each is counted per camera
//! and logged, rate-limited.

use crate::group::{CLOCK_JUMP_US, CaptureMsg};
use crate::link::Link;
use crate::metrics::{StageMetrics, panic_message, should_log};
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::Capture;
use holorig_core::pool::Pool;
use holorig_core::source::{RgbdSource, SourceError};
use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// First wait before a panicked source is started again; doubled at each panic in a row.
pub const RESTART_BACKOFF_MIN: Duration = Duration::from_millis(20);
/// Longest wait before a panicked source is started again.
pub const RESTART_BACKOFF_MAX: Duration = Duration::from_secs(2);
/// How much longer than its timeout a `next_capture` call may take before it counts as a
/// stall: a source returns within about its timeout plus one frame's work, and a loaded
/// machine adds scheduling delays; a device that hangs is far beyond this.
pub const STALL_SLACK: Duration = Duration::from_millis(500);
/// Pause after a source error, so that a device failing at once on every call does not spin.
const ERROR_PAUSE: Duration = Duration::from_millis(10);

/// One camera's fault figures, for reports.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CameraFaults {
    /// Source errors (device failures; timeouts are not errors).
    pub errors: u64,
    /// Calls that returned no capture within the timeout (a stopped camera shows here).
    pub timeouts: u64,
    /// Captures dropped by validation (wrong image size, zero or backward timestamp).
    pub rejected: u64,
    /// Calls of `next_capture` that took longer than the capture timeout plus
    /// [`STALL_SLACK`].
    pub stalls: u64,
    /// Times the source panicked and was stopped and started again.
    pub restarts: u64,
    /// Times the source reopened its lost device ([`RgbdSource::reacquired`]).
    pub reacquired: u64,
}

/// The live counters behind [`CameraFaults`], shared between a camera thread and the reports.
#[derive(Debug, Default)]
pub struct CameraCounters {
    errors: AtomicU64,
    timeouts: AtomicU64,
    rejected: AtomicU64,
    stalls: AtomicU64,
    restarts: AtomicU64,
    reacquired: AtomicU64,
}

impl CameraCounters {
    /// The figures now.
    pub fn load(&self) -> CameraFaults {
        CameraFaults {
            errors: self.errors.load(Ordering::Relaxed),
            timeouts: self.timeouts.load(Ordering::Relaxed),
            rejected: self.rejected.load(Ordering::Relaxed),
            stalls: self.stalls.load(Ordering::Relaxed),
            restarts: self.restarts.load(Ordering::Relaxed),
            reacquired: self.reacquired.load(Ordering::Relaxed),
        }
    }

    /// Count one more; the new count when this one is to be logged ([`should_log`]).
    fn bump(c: &AtomicU64) -> Option<u64> {
        let n = c.fetch_add(1, Ordering::Relaxed) + 1;
        should_log(n).then_some(n)
    }
}

/// Why a capture was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// The depth image's size or buffer does not match the calibration.
    #[error("depth image {width}x{height} with {len} pixels, calibration says {want_w}x{want_h}")]
    DepthSize {
        /// Width delivered, pixels.
        width: u32,
        /// Height delivered, pixels.
        height: u32,
        /// Pixels in the buffer.
        len: usize,
        /// Calibrated width, pixels.
        want_w: u32,
        /// Calibrated height, pixels.
        want_h: u32,
    },
    /// The colour image's size or buffer does not match the calibration.
    #[error("colour image {width}x{height} with {len} bytes, calibration says {want_w}x{want_h}")]
    ColorSize {
        /// Width delivered, pixels.
        width: u32,
        /// Height delivered, pixels.
        height: u32,
        /// Bytes in the buffer.
        len: usize,
        /// Calibrated width, pixels.
        want_w: u32,
        /// Calibrated height, pixels.
        want_h: u32,
    },
    /// Device timestamp 0 (no device clock reads 0 once streaming).
    #[error("device timestamp 0")]
    ZeroTimestamp,
    /// The device timestamp went back by less than a clock jump ([`CLOCK_JUMP_US`]); a larger
    /// step back is a restarted clock, which the grouper resynchronises.
    #[error("device timestamp {got_us} us is {back_us} us before the previous one")]
    Backward {
        /// The timestamp delivered, microseconds.
        got_us: u64,
        /// How far before the previous one, microseconds.
        back_us: u64,
    },
}

/// Check `c` against the calibration `cal` and the previous capture's device timestamp
/// `last_us` (microseconds).
pub fn validate(
    cal: &DeviceCalibration,
    c: &Capture,
    last_us: Option<u64>,
) -> Result<(), Rejection> {
    let dk = cal.depth.intrinsics;
    let d = &c.depth;
    if d.width != dk.width
        || d.height != dk.height
        || d.data_mm.len() != (dk.width * dk.height) as usize
    {
        return Err(Rejection::DepthSize {
            width: d.width,
            height: d.height,
            len: d.data_mm.len(),
            want_w: dk.width,
            want_h: dk.height,
        });
    }
    if let Some(col) = &c.color {
        let ck = cal.color.intrinsics;
        if col.width != ck.width
            || col.height != ck.height
            || col.bgra.len() != 4 * (ck.width * ck.height) as usize
        {
            return Err(Rejection::ColorSize {
                width: col.width,
                height: col.height,
                len: col.bgra.len(),
                want_w: ck.width,
                want_h: ck.height,
            });
        }
    }
    let t = c.device_timestamp_us;
    if t == 0 {
        return Err(Rejection::ZeroTimestamp);
    }
    if let Some(last) = last_us
        && t < last
        && last - t < CLOCK_JUMP_US as u64
    {
        return Err(Rejection::Backward {
            got_us: t,
            back_us: last - t,
        });
    }
    Ok(())
}

/// Sleep for `d`, waking early when `stop` is set.
fn sleep_unless(stop: &AtomicBool, d: Duration) {
    let end = Instant::now() + d;
    while !stop.load(Ordering::Acquire) {
        let now = Instant::now();
        if now >= end {
            break;
        }
        std::thread::sleep((end - now).min(Duration::from_millis(10)));
    }
}

/// What a camera thread needs besides its source.
pub(crate) struct CameraThread {
    /// The camera's index in the rig.
    pub index: usize,
    /// Capture buffers.
    pub pool: Pool<Capture>,
    /// The grouper's input.
    pub link: Arc<Link<CaptureMsg>>,
    /// Sources still running (the last one to end closes `link`).
    pub live: Arc<AtomicUsize>,
    /// This camera's fault counters.
    pub counters: Arc<CameraCounters>,
    /// How long one `next_capture` call may wait.
    pub timeout: Duration,
}

impl CameraThread {
    /// The thread's body: capture until `stop` is set or the source ends.
    pub fn run(self, mut source: Box<dyn RgbdSource>, stop: &AtomicBool, m: &StageMetrics) {
        let k = self.index;
        let f = &*self.counters;
        let cal = source.calibration().clone();
        let mut last_us = None;
        let mut seen_reacquired = 0;
        let mut backoff = RESTART_BACKOFF_MIN;
        while !stop.load(Ordering::Acquire) {
            let mut buf = self.pool.get();
            let t0 = Instant::now();
            // A panicking driver leaves the source to be restarted, so its state is not
            // trusted after the panic: hence the assertion.
            let got = std::panic::catch_unwind(AssertUnwindSafe(|| {
                source.next_capture(self.timeout, &mut buf)
            }));
            let took = t0.elapsed();
            if took > self.timeout + STALL_SLACK
                && let Some(n) = CameraCounters::bump(&f.stalls)
            {
                tracing::warn!(
                    camera = k,
                    stalls = n,
                    "capture took {took:?}, timeout {:?}",
                    self.timeout
                );
            }
            let got = match got {
                Ok(got) => got,
                Err(payload) => {
                    drop(buf);
                    if let Some(n) = CameraCounters::bump(&f.restarts) {
                        tracing::error!(
                            camera = k,
                            restarts = n,
                            "source panicked: {}; restarting it in {backoff:?}",
                            panic_message(payload.as_ref())
                        );
                    }
                    self.restart(&mut *source, stop, &mut backoff);
                    last_us = None;
                    continue;
                }
            };
            let r = source.reacquired();
            if r != seen_reacquired {
                // A reopened device starts a new clock.
                seen_reacquired = r;
                last_us = None;
                f.reacquired.store(r, Ordering::Relaxed);
            }
            match got {
                Ok(()) => {
                    backoff = RESTART_BACKOFF_MIN;
                    if let Err(why) = validate(&cal, &buf, last_us) {
                        if let Some(n) = CameraCounters::bump(&f.rejected) {
                            tracing::warn!(camera = k, rejected = n, "capture rejected: {why}");
                        }
                        continue;
                    }
                    last_us = Some(buf.device_timestamp_us);
                    buf.camera_index = k;
                    let arrived = Instant::now();
                    m.process_time.record(arrived - t0);
                    StageMetrics::add(&m.processed, 1);
                    self.link.push(CaptureMsg {
                        capture: buf,
                        arrived,
                    });
                }
                Err(SourceError::Timeout { .. }) => {
                    f.timeouts.fetch_add(1, Ordering::Relaxed);
                }
                Err(SourceError::EndOfStream { .. }) => break,
                Err(e) => {
                    StageMetrics::add(&m.errors, 1);
                    if let Some(n) = CameraCounters::bump(&f.errors) {
                        tracing::warn!(camera = k, errors = n, "{e}");
                    }
                    sleep_unless(stop, ERROR_PAUSE);
                }
            }
        }
        let _ = std::panic::catch_unwind(AssertUnwindSafe(|| source.stop()));
        // The last source to end closes the grouper's input.
        if self.live.fetch_sub(1, Ordering::AcqRel) == 1 {
            self.link.close();
        }
    }

    /// Stop `source` and start it again after `backoff` (doubled for the next time), retrying
    /// the start with growing back-off until it works or `stop` is set.
    fn restart(&self, source: &mut dyn RgbdSource, stop: &AtomicBool, backoff: &mut Duration) {
        let f = &*self.counters;
        let _ = std::panic::catch_unwind(AssertUnwindSafe(|| source.stop()));
        while !stop.load(Ordering::Acquire) {
            sleep_unless(stop, *backoff);
            *backoff = (*backoff * 2).min(RESTART_BACKOFF_MAX);
            match std::panic::catch_unwind(AssertUnwindSafe(|| source.start())) {
                Ok(Ok(())) => return,
                Ok(Err(e)) => {
                    if let Some(n) = CameraCounters::bump(&f.errors) {
                        tracing::warn!(camera = self.index, errors = n, "restart failed: {e}");
                    }
                }
                Err(_) => {
                    if let Some(n) = CameraCounters::bump(&f.restarts) {
                        tracing::error!(
                            camera = self.index,
                            restarts = n,
                            "source panicked in start"
                        );
                    }
                }
            }
        }
    }
}
