//! A camera that comes back: [`Reacquiring`] wraps a source opened by serial, lets it go when
//! its device leaves (a hot-plug event or a device error) and reopens it when it returns, so a
//! rig keeps running with the camera missing from its sets meanwhile.

use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::Capture;
use holorig_core::source::{RgbdSource, SourceError};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

pub use holorig_core::source::HotplugEvent;

/// Opens the source of a serial.
pub type Opener = Box<dyn FnMut(&str) -> Result<Box<dyn RgbdSource>, SourceError> + Send>;

/// A source that is reopened by serial when its device comes back.
pub struct Reacquiring {
    serial: String,
    open: Opener,
    source: Option<Box<dyn RgbdSource>>,
    calibration: DeviceCalibration,
    events: Option<Receiver<HotplugEvent>>,
    started: bool,
    retry: Duration,
    next_try: Option<Instant>,
    reopened: u64,
}

impl Reacquiring {
    /// Open `serial` with `open` (it must be there now: its calibration is kept for the
    /// times it is away). `events` (optional) are hot-plug events; without them, or when
    /// they are missed, a lost device is retried every `retry`.
    pub fn new(
        serial: &str,
        mut open: Opener,
        events: Option<Receiver<HotplugEvent>>,
        retry: Duration,
    ) -> Result<Self, SourceError> {
        let source = open(serial)?;
        Ok(Self {
            serial: serial.to_string(),
            calibration: source.calibration().clone(),
            source: Some(source),
            open,
            events,
            started: false,
            retry,
            next_try: None,
            reopened: 0,
        })
    }

    /// True while the device is held.
    pub fn is_present(&self) -> bool {
        self.source.is_some()
    }

    /// Times the device was reopened after losing it.
    pub fn reopened(&self) -> u64 {
        self.reopened
    }

    fn lose(&mut self) {
        if let Some(mut s) = self.source.take() {
            let _ = s.stop();
        }
        self.next_try = Some(Instant::now() + self.retry);
    }

    fn try_open(&mut self) {
        let Ok(mut s) = (self.open)(&self.serial) else {
            self.next_try = Some(Instant::now() + self.retry);
            return;
        };
        if self.started && s.start().is_err() {
            self.next_try = Some(Instant::now() + self.retry);
            return;
        }
        self.source = Some(s);
        self.next_try = None;
        self.reopened += 1;
    }

    fn handle_events(&mut self) {
        let mut arrived = false;
        while let Some(e) = self.events.as_ref().and_then(|rx| rx.try_recv().ok()) {
            match e {
                HotplugEvent::Left { serial } if serial == self.serial => {
                    self.lose();
                    arrived = false;
                }
                HotplugEvent::Arrived { serial } if serial == self.serial => arrived = true,
                _ => {}
            }
        }
        let due = self.next_try.is_some_and(|t| Instant::now() >= t);
        if self.source.is_none() && (arrived || due) {
            self.try_open();
        }
    }
}

impl RgbdSource for Reacquiring {
    fn serial(&self) -> &str {
        &self.serial
    }

    fn calibration(&self) -> &DeviceCalibration {
        &self.calibration
    }

    fn reacquired(&self) -> u64 {
        self.reopened
    }

    fn start(&mut self) -> Result<(), SourceError> {
        self.started = true;
        match self.source.as_mut() {
            Some(s) => s.start(),
            None => Ok(()),
        }
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.started = false;
        match self.source.as_mut() {
            Some(s) => s.stop(),
            None => Ok(()),
        }
    }

    /// While the device is away this waits out `timeout` and reports a timeout (the camera
    /// is missing from the sets, the rig goes on).
    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError> {
        self.handle_events();
        let Some(source) = self.source.as_mut() else {
            std::thread::sleep(timeout.min(self.retry));
            return Err(SourceError::Timeout {
                serial: self.serial.clone(),
                timeout,
            });
        };
        match source.next_capture(timeout, out) {
            Err(SourceError::Device { serial, message }) => {
                self.lose();
                Err(SourceError::Device { serial, message })
            }
            other => other,
        }
    }
}

/// Fans one stream of hot-plug events (one USB watcher for the whole rig) out to each
/// camera's [`Reacquiring`], by serial. Its thread ends when the event sender is dropped.
pub struct HotplugDispatcher {
    thread: Option<std::thread::JoinHandle<u64>>,
}

impl HotplugDispatcher {
    /// Forward `events` to one receiver per serial of `serials` (returned in that order);
    /// events of other serials are dropped. Serials compare with blanks and NULs trimmed.
    pub fn spawn(
        events: Receiver<HotplugEvent>,
        serials: &[String],
    ) -> std::io::Result<(Self, Vec<Receiver<HotplugEvent>>)> {
        let trim = |s: &str| {
            s.trim_matches(|c: char| c == '\0' || c.is_whitespace())
                .to_string()
        };
        let mut senders = Vec::new();
        let mut receivers = Vec::new();
        for s in serials {
            let (tx, rx) = std::sync::mpsc::channel();
            senders.push((trim(s), tx));
            receivers.push(rx);
        }
        let thread = std::thread::Builder::new()
            .name("hotplug-dispatch".into())
            .spawn(move || {
                let mut forwarded = 0u64;
                for e in events {
                    let (HotplugEvent::Arrived { serial } | HotplugEvent::Left { serial }) = &e;
                    let serial = trim(serial);
                    for (s, tx) in &senders {
                        // A camera that was dropped no longer listens: nothing to do.
                        if *s == serial && tx.send(e.clone()).is_ok() {
                            forwarded += 1;
                        }
                    }
                }
                forwarded
            })?;
        Ok((
            Self {
                thread: Some(thread),
            },
            receivers,
        ))
    }

    /// Wait for the thread to end (after the event sender is dropped); events forwarded.
    pub fn join(mut self) -> u64 {
        self.thread.take().and_then(|t| t.join().ok()).unwrap_or(0)
    }
}
