//! The rig's start order over synthetic devices that record when they were started.

use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::Capture;
use holorig_core::source::{RgbdSource, SourceError};
use holorig_k4a::SyncRole;
use holorig_k4a::rig::{start_all, start_order};
use std::sync::{Arc, Mutex};
use std::time::Duration;

struct Recorder {
    serial: String,
    log: Arc<Mutex<Vec<String>>>,
    fail: bool,
    calibration: DeviceCalibration,
}

impl RgbdSource for Recorder {
    fn serial(&self) -> &str {
        &self.serial
    }
    fn calibration(&self) -> &DeviceCalibration {
        &self.calibration
    }
    fn start(&mut self) -> Result<(), SourceError> {
        if self.fail {
            return Err(SourceError::Device {
                serial: self.serial.clone(),
                message: "refused".into(),
            });
        }
        self.log
            .lock()
            .unwrap()
            .push(format!("start {}", self.serial));
        Ok(())
    }
    fn stop(&mut self) -> Result<(), SourceError> {
        self.log
            .lock()
            .unwrap()
            .push(format!("stop {}", self.serial));
        Ok(())
    }
    fn next_capture(&mut self, _: Duration, _: &mut Capture) -> Result<(), SourceError> {
        Ok(())
    }
}

/// What the recorders wrote, in order.
type Log = Arc<Mutex<Vec<String>>>;

fn rig(fail: Option<usize>) -> (Vec<Box<dyn RgbdSource>>, Log) {
    let log = Arc::new(Mutex::new(Vec::new()));
    let raw = holorig_sim::rig::load_default_calibration().unwrap();
    let calibration = raw.device_calibration(Default::default(), Default::default());
    let sources = (0..4)
        .map(|i| {
            Box::new(Recorder {
                serial: format!("S{i}"),
                log: Arc::clone(&log),
                fail: fail == Some(i),
                calibration: calibration.clone(),
            }) as Box<dyn RgbdSource>
        })
        .collect();
    (sources, log)
}

#[test]
fn the_master_starts_last_and_a_failure_stops_the_started_ones() {
    use SyncRole::*;
    let order = start_order(&[Master, Subordinate, Subordinate, Subordinate]);
    let (mut sources, log) = rig(None);
    start_all(&mut sources, &order).unwrap();
    assert_eq!(
        *log.lock().unwrap(),
        ["start S1", "start S2", "start S3", "start S0"]
    );
    let (mut sources, log) = rig(Some(3));
    assert!(start_all(&mut sources, &order).is_err());
    assert_eq!(
        *log.lock().unwrap(),
        ["start S1", "start S2", "stop S2", "stop S1"]
    );
}
