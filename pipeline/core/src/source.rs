//! The RGB-D source trait: what a real Azure Kinect, a recording and a synthetic camera share.

use crate::camera::DeviceCalibration;
use crate::capture::Capture;
use std::time::Duration;

/// The most cameras a rig has: the Azure Kinect's wired-sync chain (a master and eight
/// subordinates). The rig file, the grouping and the fusion all hold to it.
pub const MAX_CAMERAS: usize = 9;

/// How a source that could deliver faster than real time paces its frames (a recording, a
/// synthetic camera). In rig files `recorded` or `as_fast_as_possible`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize)]
pub enum Pacing {
    /// Like a real camera: frame n no earlier than n / fps after the start (a recording's
    /// own timestamps, relative to its first).
    #[default]
    #[serde(rename = "recorded")]
    RealTime,
    /// As fast as the consumer takes them (tests, benchmarks, offline work).
    #[serde(rename = "as_fast_as_possible")]
    AsFastAsPossible,
}

/// Why a source could not deliver.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// No frame arrived within the timeout; the source is still usable.
    #[error("camera {serial}: no capture within {timeout:?}")]
    Timeout {
        /// Serial number of the camera.
        serial: String,
        /// The timeout that elapsed.
        timeout: Duration,
    },
    /// The source has no more frames (end of a recording, a finite synthetic run).
    #[error("camera {serial}: end of stream")]
    EndOfStream {
        /// Serial number of the camera.
        serial: String,
    },
    /// `next_capture` was called before `start` or after `stop`.
    #[error("camera {serial}: not started")]
    NotStarted {
        /// Serial number of the camera.
        serial: String,
    },
    /// The device or file failed; the message says how.
    #[error("camera {serial}: {message}")]
    Device {
        /// Serial number of the camera.
        serial: String,
        /// What went wrong.
        message: String,
    },
}

/// An RGB-D camera. Implementations: the Azure Kinect driver, recorded devices, synthetic devices.
pub trait RgbdSource: Send {
    /// The device's serial number (its identity in a rig file).
    fn serial(&self) -> &str;

    /// The calibration in the current depth mode and colour resolution.
    fn calibration(&self) -> &DeviceCalibration;

    /// Start streaming. Default: nothing to do.
    fn start(&mut self) -> Result<(), SourceError> {
        Ok(())
    }

    /// Stop streaming. Default: nothing to do.
    fn stop(&mut self) -> Result<(), SourceError> {
        Ok(())
    }

    /// Wait up to `timeout` for the next capture and write it into `out`, reusing its buffers.
    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError>;

    /// Times the device was reopened after it was lost (a source that reacquires its device
    /// counts them). Default: 0.
    fn reacquired(&self) -> u64 {
        0
    }
}

/// A boxed source is a source: the pipeline and the fault wrappers take either.
impl<T: RgbdSource + ?Sized> RgbdSource for Box<T> {
    fn serial(&self) -> &str {
        (**self).serial()
    }

    fn calibration(&self) -> &DeviceCalibration {
        (**self).calibration()
    }

    fn start(&mut self) -> Result<(), SourceError> {
        (**self).start()
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        (**self).stop()
    }

    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError> {
        (**self).next_capture(timeout, out)
    }

    fn reacquired(&self) -> u64 {
        (**self).reacquired()
    }
}

/// Start `sources` in `order` (camera indices; a wired-sync rig's subordinates before their
/// master); on a failure, stop the ones already started (the last started first) and return
/// the error. Indices past the end are skipped.
pub fn start_all(sources: &mut [Box<dyn RgbdSource>], order: &[usize]) -> Result<(), SourceError> {
    for (n, &i) in order.iter().enumerate() {
        let Some(source) = sources.get_mut(i) else {
            continue;
        };
        if let Err(e) = source.start() {
            for &j in order[..n].iter().rev() {
                if let Some(s) = sources.get_mut(j) {
                    let _ = s.stop();
                }
            }
            return Err(e);
        }
    }
    Ok(())
}

/// A device arriving on or leaving the bus, by serial.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HotplugEvent {
    /// The device (re)appeared.
    Arrived {
        /// Its serial.
        serial: String,
    },
    /// The device went away.
    Left {
        /// Its serial.
        serial: String,
    },
}
