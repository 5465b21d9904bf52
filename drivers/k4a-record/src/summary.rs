//! What a recording holds, read to its end: for `holorig inspect`.

use crate::RecordError;
use crate::decode::Decoder;
use crate::recording::{RawCapture, Recording, RecordingInfo};
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::Capture;
use std::io::{Read, Seek};

/// A recording's header, its captures counted and its first depth frame's statistics.
#[derive(Clone, Debug)]
pub struct Summary {
    /// Tracks, modes, serial, tags.
    pub info: RecordingInfo,
    /// Captures read.
    pub captures: u64,
    /// Device time from the first capture to the last, microseconds.
    pub duration_us: u64,
    /// IMU samples read.
    pub imu_samples: u64,
    /// The calibration attachment, when there is a readable one.
    pub calibration: Option<DeviceCalibration>,
    /// The first capture's valid depth values, millimetres, sorted.
    pub first_depth_valid_mm: Vec<u16>,
    /// Why reading stopped before the end, if it did (what came before is counted).
    pub read_error: Option<String>,
}

impl Summary {
    /// Reads the recording in `reader` to its end. Only a header that does not parse, or a
    /// first capture that does not decode, is an error; later damage ends the count and is
    /// kept in [`Summary::read_error`].
    pub fn read<R: Read + Seek>(reader: R) -> Result<Self, RecordError> {
        let mut rec = Recording::open(reader)?;
        let info = rec.info().clone();
        let decoder = Decoder::new(&info);
        let mut raw = RawCapture::default();
        let mut first = Capture::default();
        let (mut captures, mut first_us, mut last_us) = (0u64, None, 0u64);
        let mut read_error = None;
        loop {
            match rec.next_raw(&mut raw, captures == 0) {
                Ok(true) => {
                    if captures == 0 {
                        decoder.decode(&raw, &mut first)?;
                    }
                    let t = raw.device_timestamp_us().unwrap_or(0);
                    first_us.get_or_insert(t);
                    last_us = t;
                    captures += 1;
                }
                Ok(false) => break,
                Err(e) => {
                    read_error = Some(e.to_string());
                    break;
                }
            }
        }
        Ok(Self {
            info,
            captures,
            duration_us: last_us.saturating_sub(first_us.unwrap_or(0)),
            imu_samples: rec.imu_samples_read(),
            calibration: rec.calibration().ok(),
            first_depth_valid_mm: first.depth.sorted_valid_mm(),
            read_error,
        })
    }
}
