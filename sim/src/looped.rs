//! A synthetic camera that films its scene once and then plays those frames in a loop at the
//! rig's frame rate, stamped with fresh device timestamps, so that a rig of eight runs at a
//! real 30 fps on a small machine (rendering each frame is far slower). Like a real device it
//! delivers the newest frame when its reader falls behind, and counts the frames it skipped;
//! its stream ends at the rig's frame limit.

use crate::device::SimCamera;
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::{Capture, ColorImage};
use holorig_core::source::{RgbdSource, SourceError};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

/// One camera's pre-rendered loop. Implements [`RgbdSource`].
pub struct LoopedCamera {
    camera: SimCamera,
    frames: Vec<Capture>,
    fps: f64,
    epoch: Arc<OnceLock<Instant>>,
    started: bool,
    next_frame: u64,
    skipped: u64,
}

impl LoopedCamera {
    /// Render frames `0..loop_frames` of `camera` (at least one), to be played from the
    /// instant in `epoch` on (shared by the rig's cameras so their trigger times line up).
    pub(crate) fn new(
        mut camera: SimCamera,
        loop_frames: usize,
        fps: f64,
        epoch: Arc<OnceLock<Instant>>,
    ) -> Self {
        let frames = (0..loop_frames.max(1) as u64)
            .map(|n| {
                let mut c = Capture::default();
                camera.render(n, &mut c);
                c
            })
            .collect();
        Self {
            camera,
            frames,
            fps,
            epoch,
            started: false,
            next_frame: 0,
            skipped: 0,
        }
    }

    /// Frames not delivered because the reader was more than a frame period late.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Frames in the loop.
    pub fn loop_len(&self) -> usize {
        self.frames.len()
    }
}

/// Copy `src` into `out`, reusing `out`'s buffers (no allocation once they have the size).
fn copy_capture(src: &Capture, out: &mut Capture) {
    out.depth.resize(src.depth.width, src.depth.height);
    out.depth.data_mm.copy_from_slice(&src.depth.data_mm);
    match &src.color {
        Some(c) => {
            let img = out.color.get_or_insert_with(ColorImage::default);
            img.resize(c.width, c.height);
            img.bgra.copy_from_slice(&c.bgra);
        }
        None => out.color = None,
    }
    out.ir = None;
}

impl RgbdSource for LoopedCamera {
    fn serial(&self) -> &str {
        self.camera.serial()
    }

    fn calibration(&self) -> &DeviceCalibration {
        self.camera.calibration()
    }

    fn start(&mut self) -> Result<(), SourceError> {
        self.epoch.get_or_init(Instant::now);
        self.started = true;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.started = false;
        Ok(())
    }

    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError> {
        if !self.started {
            return Err(SourceError::NotStarted {
                serial: self.serial().to_string(),
            });
        }
        let epoch = *self.epoch.get_or_init(Instant::now);
        let elapsed_s = epoch.elapsed().as_secs_f64();
        // The newest frame already exposed: a reader more than a period late gets it, not the
        // old ones (the device's queue would have overwritten them).
        let newest = (elapsed_s - self.camera.frame_time_s(0)).max(0.0) * self.fps;
        let newest = newest.floor() as u64;
        if newest > self.next_frame {
            self.skipped += newest - self.next_frame;
            self.next_frame = newest;
        }
        let n = self.next_frame;
        // The rig's frame limit counts frames of the loop's clock, as a live camera's does.
        if self.camera.frame_limit().is_some_and(|limit| n >= limit) {
            return Err(SourceError::EndOfStream {
                serial: self.serial().to_string(),
            });
        }
        let due = epoch + Duration::from_secs_f64(self.camera.frame_time_s(n));
        crate::device::wait_until(due, timeout, self.camera.serial())?;
        let src = &self.frames[(n % self.frames.len() as u64) as usize];
        copy_capture(src, out);
        out.camera_index = src.camera_index;
        out.sequence = n;
        out.device_timestamp_us = self.camera.device_timestamp_us(n);
        self.next_frame += 1;
        Ok(())
    }
}
