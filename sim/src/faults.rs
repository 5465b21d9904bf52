//! Fault injection through the same traits the real parts implement: [`FaultySource`] wraps any
//! [`RgbdSource`] (a synthetic camera, a recording's playback, a real device) and
//! [`FaultyOutput`] any [`SlmOutput`], each misbehaving on a schedule the way failing hardware
//! does (a camera that stops, stalls, sends garbage, restarts its clock, drops off the bus and
//! comes back, or panics inside its driver; an SLM that blocks, fails or panics).

use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::Capture;
use holorig_core::rng::Rng;
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_core::source::{RgbdSource, SourceError};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// When a scheduled fault fires.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Trigger {
    /// At the call after this many captures were delivered (0 = the first call).
    AtCapture(u64),
    /// At the first call this long after the source was first started.
    After(Duration),
}

/// A malformed capture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Garbage {
    /// The depth image at half the calibrated width and height.
    WrongSize,
    /// Every depth pixel a random value (millimetres, any `u16`).
    RandomDepth,
    /// A colour image whose pixel buffer is empty while its size says otherwise (a capture
    /// without colour is left as it is).
    EmptyColor,
    /// Device timestamp 0.
    ZeroTimestamp,
    /// Device timestamp [`BACKWARD_STEP_US`] before the previous capture's (a step back too
    /// small to be a restarted clock).
    BackwardTimestamp,
}

/// How far a [`Garbage::BackwardTimestamp`] capture goes back, microseconds: more than a
/// frame period, less than a clock jump.
pub const BACKWARD_STEP_US: u64 = 500_000;

/// What goes wrong.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// No more frames: every later call waits out its timeout and returns
    /// [`SourceError::Timeout`].
    Stop,
    /// This call blocks for the duration (ignoring its timeout), then delivers as usual.
    Stall(Duration),
    /// The next capture delivered (from this call on) is malformed.
    Garbage(Garbage),
    /// Every later device timestamp moves by this many microseconds (a restarted device
    /// clock); negative moves back.
    TimestampJump(i64),
    /// The device is lost for the duration ([`SourceError::Device`] on every call), then
    /// delivers again.
    Disappear(Duration),
    /// This call panics (a driver bug).
    Panic,
}

/// Counts of the faults a [`FaultySource`] or [`FaultyOutput`] has fired, shared with the test
/// that scheduled them.
#[derive(Debug, Default)]
pub struct FaultCounter {
    fired: AtomicU64,
    delivered: AtomicU64,
}

impl FaultCounter {
    /// Scheduled faults fired so far.
    pub fn fired(&self) -> u64 {
        self.fired.load(Ordering::Acquire)
    }

    /// Captures delivered (sources) or frames presented (outputs) so far.
    pub fn delivered(&self) -> u64 {
        self.delivered.load(Ordering::Acquire)
    }
}

/// A source that misbehaves on a schedule.
pub struct FaultySource<S: RgbdSource> {
    inner: S,
    schedule: Vec<(Trigger, Fault)>,
    next: usize,
    started_at: Option<Instant>,
    delivered: u64,
    shift_us: i64,
    last_timestamp_us: u64,
    stopped: bool,
    away_until: Option<Instant>,
    /// Garbage fired but not yet applied (the call it fired on delivered nothing).
    garbage: Option<Garbage>,
    rng: Rng,
    counter: Arc<FaultCounter>,
}

impl<S: RgbdSource> FaultySource<S> {
    /// Wrap `inner`; `schedule` is fired in order, each entry once, when its trigger is reached
    /// (an entry waits for the ones before it).
    pub fn new(inner: S, schedule: Vec<(Trigger, Fault)>) -> Self {
        Self {
            inner,
            schedule,
            next: 0,
            started_at: None,
            delivered: 0,
            shift_us: 0,
            last_timestamp_us: 0,
            stopped: false,
            away_until: None,
            garbage: None,
            rng: Rng::new(0x6661_756c_7473),
            counter: Arc::new(FaultCounter::default()),
        }
    }

    /// The counts of this source's faults and captures, to read while it runs elsewhere.
    pub fn counter(&self) -> Arc<FaultCounter> {
        Arc::clone(&self.counter)
    }

    /// The fault due now, if any (marked fired).
    fn due(&mut self) -> Option<Fault> {
        let (trigger, fault) = *self.schedule.get(self.next)?;
        let reached = match trigger {
            Trigger::AtCapture(n) => self.delivered >= n,
            Trigger::After(d) => self.started_at.is_some_and(|t| t.elapsed() >= d),
        };
        if !reached {
            return None;
        }
        self.next += 1;
        self.counter.fired.fetch_add(1, Ordering::AcqRel);
        Some(fault)
    }

    fn lost(&self) -> SourceError {
        SourceError::Device {
            serial: self.inner.serial().to_string(),
            message: "device lost (injected fault)".into(),
        }
    }

    fn corrupt(&mut self, kind: Garbage, out: &mut Capture) {
        match kind {
            Garbage::WrongSize => {
                let (w, h) = (out.depth.width / 2, out.depth.height / 2);
                out.depth.resize(w, h);
            }
            Garbage::RandomDepth => {
                for d in &mut out.depth.data_mm {
                    *d = self.rng.next_u64() as u16;
                }
            }
            Garbage::EmptyColor => {
                if let Some(c) = &mut out.color {
                    c.bgra.clear();
                }
            }
            Garbage::ZeroTimestamp => out.device_timestamp_us = 0,
            Garbage::BackwardTimestamp => {
                out.device_timestamp_us = self.last_timestamp_us.saturating_sub(BACKWARD_STEP_US);
            }
        }
    }
}

impl<S: RgbdSource> RgbdSource for FaultySource<S> {
    fn serial(&self) -> &str {
        self.inner.serial()
    }

    fn calibration(&self) -> &DeviceCalibration {
        self.inner.calibration()
    }

    fn start(&mut self) -> Result<(), SourceError> {
        self.started_at.get_or_insert_with(Instant::now);
        self.inner.start()
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.inner.stop()
    }

    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError> {
        if let Some(fault) = self.due() {
            match fault {
                Fault::Stop => self.stopped = true,
                Fault::Stall(d) => std::thread::sleep(d),
                Fault::Garbage(g) => self.garbage = Some(g),
                Fault::TimestampJump(us) => self.shift_us += us,
                Fault::Disappear(d) => self.away_until = Some(Instant::now() + d),
                Fault::Panic => panic!(
                    "camera {}: injected panic after {} captures",
                    self.inner.serial(),
                    self.delivered
                ),
            }
        }
        if self.stopped {
            std::thread::sleep(timeout);
            return Err(SourceError::Timeout {
                serial: self.inner.serial().to_string(),
                timeout,
            });
        }
        if let Some(until) = self.away_until {
            if Instant::now() < until {
                return Err(self.lost());
            }
            self.away_until = None;
        }
        self.inner.next_capture(timeout, out)?;
        out.device_timestamp_us = out.device_timestamp_us.saturating_add_signed(self.shift_us);
        // The genuine timestamp, for a later backward step (not a garbage one).
        let genuine_us = out.device_timestamp_us;
        if let Some(g) = self.garbage.take() {
            self.corrupt(g, out);
        }
        self.last_timestamp_us = genuine_us;
        self.delivered += 1;
        self.counter.delivered.fetch_add(1, Ordering::AcqRel);
        Ok(())
    }

    fn reacquired(&self) -> u64 {
        self.inner.reacquired()
    }
}

/// What an SLM output does wrong.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OutputFault {
    /// `present` blocks this long, then shows the frame.
    Block(Duration),
    /// `present` fails with [`SlmError::Io`].
    Error,
    /// `present` panics.
    Panic,
}

/// An SLM output that misbehaves at given frames.
pub struct FaultyOutput<O: SlmOutput> {
    inner: O,
    /// (frame number counted from 0 over every `present` call, fault), in frame order.
    schedule: Vec<(u64, OutputFault)>,
    next: usize,
    calls: u64,
    counter: Arc<FaultCounter>,
}

impl<O: SlmOutput> FaultyOutput<O> {
    /// Wrap `inner`; each `(n, fault)` fires once, at the `n`th call of `present` (from 0).
    pub fn new(inner: O, mut schedule: Vec<(u64, OutputFault)>) -> Self {
        schedule.sort_by_key(|s| s.0);
        Self {
            inner,
            schedule,
            next: 0,
            calls: 0,
            counter: Arc::new(FaultCounter::default()),
        }
    }

    /// The counts of this output's faults and frames shown, to read while it runs elsewhere.
    pub fn counter(&self) -> Arc<FaultCounter> {
        Arc::clone(&self.counter)
    }
}

impl<O: SlmOutput> SlmOutput for FaultyOutput<O> {
    fn geometry(&self) -> &SlmGeometry {
        self.inner.geometry()
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        let n = self.calls;
        self.calls += 1;
        while let Some(&(at, fault)) = self.schedule.get(self.next) {
            if at > n {
                break;
            }
            self.next += 1;
            if at < n {
                continue;
            }
            self.counter.fired.fetch_add(1, Ordering::AcqRel);
            match fault {
                OutputFault::Block(d) => std::thread::sleep(d),
                OutputFault::Error => {
                    return Err(SlmError::Io {
                        output: "faulty".into(),
                        message: format!("injected failure at frame {n}"),
                    });
                }
                OutputFault::Panic => panic!("SLM output: injected panic at frame {n}"),
            }
        }
        self.inner.present(frame)?;
        self.counter.delivered.fetch_add(1, Ordering::AcqRel);
        Ok(())
    }
}
