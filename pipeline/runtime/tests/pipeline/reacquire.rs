//! A synthetic camera that leaves and comes back is reopened by serial.

use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::Capture;
use holorig_core::source::{RgbdSource, SourceError};
use holorig_pipeline::reacquire::{HotplugEvent, Reacquiring};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Duration;

/// Delivers frames while `present`; fails like an unplugged device otherwise.
struct Plug {
    present: Arc<AtomicBool>,
    calibration: DeviceCalibration,
    started: bool,
    n: u64,
}

impl RgbdSource for Plug {
    fn serial(&self) -> &str {
        "000111222333"
    }
    fn calibration(&self) -> &DeviceCalibration {
        &self.calibration
    }
    fn start(&mut self) -> Result<(), SourceError> {
        self.started = true;
        Ok(())
    }
    fn next_capture(&mut self, _: Duration, out: &mut Capture) -> Result<(), SourceError> {
        if !self.present.load(Ordering::SeqCst) {
            return Err(SourceError::Device {
                serial: "000111222333".into(),
                message: "device lost".into(),
            });
        }
        assert!(self.started, "a reopened device is started again");
        out.sequence = self.n;
        self.n += 1;
        Ok(())
    }
}

#[test]
fn a_camera_that_leaves_and_returns_is_reopened() {
    let present = Arc::new(AtomicBool::new(true));
    let opens = Arc::new(AtomicU64::new(0));
    let calibration = holorig_sim::rig::load_default_calibration()
        .unwrap()
        .device_calibration(Default::default(), Default::default());
    let (p, o) = (Arc::clone(&present), Arc::clone(&opens));
    let open = Box::new(
        move |serial: &str| -> Result<Box<dyn RgbdSource>, SourceError> {
            if !p.load(Ordering::SeqCst) {
                return Err(SourceError::Device {
                    serial: serial.into(),
                    message: "no device".into(),
                });
            }
            o.fetch_add(1, Ordering::SeqCst);
            Ok(Box::new(Plug {
                present: Arc::clone(&p),
                calibration: calibration.clone(),
                started: false,
                n: 0,
            }))
        },
    );
    let (tx, rx) = mpsc::channel();
    // A long retry: only the hot-plug event brings it back in this test.
    let mut s =
        Reacquiring::new("000111222333", open, Some(rx), Duration::from_secs(3600)).unwrap();
    s.start().unwrap();
    let mut c = Capture::default();
    let t = Duration::from_millis(1);
    s.next_capture(t, &mut c).unwrap();

    // Unplugged: the first read fails as a device error, then it is away (timeouts).
    present.store(false, Ordering::SeqCst);
    tx.send(HotplugEvent::Left {
        serial: "000111222333".into(),
    })
    .unwrap();
    assert!(matches!(
        s.next_capture(t, &mut c),
        Err(SourceError::Timeout { .. })
    ));
    assert!(!s.is_present());
    // Another camera's arrival changes nothing.
    tx.send(HotplugEvent::Arrived {
        serial: "000999".into(),
    })
    .unwrap();
    assert!(s.next_capture(t, &mut c).is_err());

    // Back: the arrival reopens and restarts it.
    present.store(true, Ordering::SeqCst);
    tx.send(HotplugEvent::Arrived {
        serial: "000111222333".into(),
    })
    .unwrap();
    s.next_capture(t, &mut c).unwrap();
    assert_eq!(c.sequence, 0, "a fresh device");
    assert!(s.is_present());
    assert_eq!(s.reopened(), 1);
    assert_eq!(opens.load(Ordering::SeqCst), 2);
    // The calibration stays available throughout.
    assert!(s.calibration().depth.intrinsics.width > 0);
}
