//! A recording played as an RGB-D source.

use crate::RecordError;
use crate::decode::Decoder;
use crate::recording::{RawCapture, Recording};
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::Capture;
use holorig_core::source::{Pacing, RgbdSource, SourceError};
use std::io::{Read, Seek};
use std::time::{Duration, Instant};

/// A recorded Azure Kinect: the captures of a recording, with its serial and calibration.
pub struct RecordedSource<R> {
    rec: Recording<R>,
    decoder: Decoder,
    calibration: DeviceCalibration,
    serial: String,
    pacing: Pacing,
    camera_index: usize,
    raw: RawCapture,
    /// Whether `raw` holds a capture read but not yet delivered (it was not due yet).
    raw_ready: bool,
    started: Option<(Instant, u64)>,
    sequence: u64,
}

impl RecordedSource<std::io::BufReader<std::fs::File>> {
    /// Open the recording at `path`.
    pub fn open_file(path: &std::path::Path, pacing: Pacing) -> Result<Self, RecordError> {
        Self::new(Recording::open_file(path)?, pacing)
    }
}

impl<R: Read + Seek + Send> RecordedSource<R> {
    /// Play `rec`; fails when it has no calibration attachment.
    pub fn new(rec: Recording<R>, pacing: Pacing) -> Result<Self, RecordError> {
        let calibration = rec.calibration()?;
        Ok(Self {
            decoder: Decoder::new(rec.info()),
            serial: rec.info().serial.clone(),
            calibration,
            rec,
            pacing,
            camera_index: 0,
            raw: RawCapture::default(),
            raw_ready: false,
            started: None,
            sequence: 0,
        })
    }

    /// Set the camera's index in the rig (written into each capture).
    pub fn with_camera_index(mut self, index: usize) -> Self {
        self.camera_index = index;
        self
    }

    /// The recording.
    pub fn recording(&self) -> &Recording<R> {
        &self.rec
    }

    fn device_error(&self, e: RecordError) -> SourceError {
        SourceError::Device {
            serial: self.serial.clone(),
            message: e.to_string(),
        }
    }
}

impl<R: Read + Seek + Send> RgbdSource for RecordedSource<R> {
    fn serial(&self) -> &str {
        &self.serial
    }

    fn calibration(&self) -> &DeviceCalibration {
        &self.calibration
    }

    fn start(&mut self) -> Result<(), SourceError> {
        self.rec.rewind();
        self.raw_ready = false;
        self.sequence = 0;
        self.started = Some((Instant::now(), 0));
        Ok(())
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.started = None;
        Ok(())
    }

    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError> {
        let Some((t0, first_us)) = self.started else {
            return Err(SourceError::NotStarted {
                serial: self.serial.clone(),
            });
        };
        if !self.raw_ready {
            match self.rec.next_raw(&mut self.raw, true) {
                Ok(true) => self.raw_ready = true,
                Ok(false) => {
                    return Err(SourceError::EndOfStream {
                        serial: self.serial.clone(),
                    });
                }
                Err(e) => return Err(self.device_error(e)),
            }
        }
        let ts = self.raw.device_timestamp_us().unwrap_or(0);
        if self.sequence == 0 {
            // The clock starts at the first capture.
            self.started = Some((Instant::now(), ts));
        } else if self.pacing == Pacing::RealTime {
            let due = t0 + Duration::from_micros(ts.saturating_sub(first_us));
            let now = Instant::now();
            if due > now + timeout {
                std::thread::sleep(timeout);
                return Err(SourceError::Timeout {
                    serial: self.serial.clone(),
                    timeout,
                });
            }
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        self.raw_ready = false;
        if let Err(e) = self.decoder.decode(&self.raw, out) {
            return Err(self.device_error(e));
        }
        out.camera_index = self.camera_index;
        out.sequence = self.sequence;
        self.sequence += 1;
        Ok(())
    }
}
