//! Hot-plug events reach a running pipeline: one synthetic camera is unplugged (its device
//! fails, a `Left` event arrives through the dispatcher), the rig goes on with incomplete sets
//! without it, then it is plugged back (`Arrived`), reopened with its clock restarted near
//! zero, its offset found anew from the clock jump, and the sets are complete again; the
//! reacquisition is counted in the report.

use glam::DVec3;
use holorig_cgh::HologramGeometry;
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::Capture;
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_core::source::{RgbdSource, SourceError};
use holorig_k4a_calibration::DepthMode;
use holorig_pipeline::RunningPipeline;
use holorig_pipeline::group::{GroupStats, GroupingConfig, IncompletePolicy};
use holorig_pipeline::reacquire::{HotplugDispatcher, HotplugEvent, Reacquiring};
use holorig_pipeline::viewer::HologramConfig;
use holorig_sim::device::SimCamera;
use holorig_sim::rig::{RigConfig, SimRig};
use holorig_sim::{DepthNoise, Pacing};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

const FPS: f64 = 10.0;

/// A virtual camera delivering the frame that is due now (frames while it is away are lost, as
/// on a real device), its timestamps moved by `shift_us` (a restarted device clock), failing
/// like an unplugged device while `present` is false.
struct Paced {
    dev: SimCamera,
    epoch: Instant,
    last: Option<u64>,
    shift_us: i64,
    present: Arc<AtomicBool>,
}

impl Paced {
    fn due(&self) -> u64 {
        (self.epoch.elapsed().as_secs_f64() * FPS) as u64
    }
}

impl RgbdSource for Paced {
    fn serial(&self) -> &str {
        &self.dev.truth().serial
    }
    fn calibration(&self) -> &DeviceCalibration {
        self.dev.calibration()
    }
    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError> {
        if !self.present.load(Ordering::SeqCst) {
            return Err(SourceError::Device {
                serial: self.serial().to_string(),
                message: "device lost".into(),
            });
        }
        let n = match self.last {
            Some(l) if l >= self.due() => l + 1,
            _ => self.due(),
        };
        let at = self.epoch + Duration::from_secs_f64(n as f64 / FPS);
        let wait = at.saturating_duration_since(Instant::now());
        if wait > timeout {
            std::thread::sleep(timeout);
            return Err(SourceError::Timeout {
                serial: self.serial().to_string(),
                timeout,
            });
        }
        std::thread::sleep(wait);
        self.dev.render(n, out);
        out.device_timestamp_us = (self.dev.device_timestamp_us(n) as i64 + self.shift_us) as u64;
        self.last = Some(n);
        Ok(())
    }
}

struct Null(SlmGeometry);

impl SlmOutput for Null {
    fn geometry(&self) -> &SlmGeometry {
        &self.0
    }
    fn present(&mut self, _: &SlmFrame) -> Result<(), SlmError> {
        Ok(())
    }
}

fn wait_for(what: &str, p: &RunningPipeline, done: impl Fn(&GroupStats) -> bool) -> GroupStats {
    // A deadline for failing, not a timing check.
    let t0 = Instant::now();
    loop {
        let g = p.report().grouping;
        if done(&g) {
            return g;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{what}: {g:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn an_unplugged_camera_is_missing_from_the_sets_then_reacquired_by_its_hotplug_event() {
    let rig = Arc::new(
        SimRig::standard(RigConfig {
            azimuths_deg: vec![45.0, 225.0],
            depth_mode: DepthMode::NfovBinned,
            color_resolution: None,
            noise: DepthNoise::none(),
            pacing: Pacing::AsFastAsPossible,
            fps: FPS,
            seed: 9,
            ..RigConfig::default()
        })
        .expect("the default calibration (shared/data) is needed"),
    );
    let n = rig.cameras.len();
    let epoch = Instant::now();
    let here = Arc::new(AtomicBool::new(true));
    let serials: Vec<String> = rig.cameras.iter().map(|c| c.serial.clone()).collect();
    let (events, rx) = mpsc::channel();
    let (dispatcher, mut receivers) = HotplugDispatcher::spawn(rx, &serials).unwrap();

    let mut sources: Vec<Box<dyn RgbdSource>> = Vec::new();
    for k in 0..n {
        if k != 1 {
            sources.push(Box::new(Paced {
                dev: rig.device(k),
                epoch,
                last: None,
                shift_us: 0,
                present: Arc::new(AtomicBool::new(true)),
            }));
            continue;
        }
        let (dev_rig, present) = (Arc::clone(&rig), Arc::clone(&here));
        let mut opened = 0u32;
        let open = Box::new(
            move |serial: &str| -> Result<Box<dyn RgbdSource>, SourceError> {
                if !present.load(Ordering::SeqCst) {
                    return Err(SourceError::Device {
                        serial: serial.into(),
                        message: "no device".into(),
                    });
                }
                let mut p = Paced {
                    dev: dev_rig.device(1),
                    epoch,
                    last: None,
                    shift_us: 0,
                    present: Arc::clone(&present),
                };
                if opened > 0 {
                    // Reopened: the device clock restarts near zero.
                    p.shift_us = 4_321 - p.dev.device_timestamp_us(p.due()) as i64;
                }
                opened += 1;
                Ok(Box::new(p))
            },
        );
        let events = std::mem::replace(&mut receivers[1], mpsc::channel().1);
        sources.push(Box::new(
            Reacquiring::new(&serials[1], open, Some(events), Duration::from_secs(3600)).unwrap(),
        ));
    }

    let mut grouping = GroupingConfig::for_rig(rig.grouping_offsets_us(), FPS);
    grouping.max_wait = Duration::from_millis(500);
    grouping.incomplete = IncompletePolicy::Emit { min_cameras: 2 };
    let geometry = HologramGeometry {
        width: 64,
        height: 64,
        pitch_m: 8e-6,
    };
    let config = crate::common::config(
        grouping,
        2000,
        HologramConfig::new(geometry, vec![520e-9], 0.02),
        &[DVec3::new(1.0, 0.0, 1.0)],
    );
    let slm = SlmGeometry {
        width: 64,
        height: 64,
        pixel_pitch_m: 8e-6,
        wavelengths_m: vec![520e-9],
        bit_depth: 8,
    };
    let pipeline = RunningPipeline::start(
        sources,
        &rig.extrinsics(),
        vec![Box::new(Null(slm)) as Box<dyn SlmOutput>],
        &config,
    )
    .expect("start");

    let before = wait_for("complete sets at first", &pipeline, |g| g.complete >= 5);
    here.store(false, Ordering::SeqCst);
    events
        .send(HotplugEvent::Left {
            serial: serials[1].clone(),
        })
        .unwrap();
    // Away: the other three cameras' sets leave incomplete (and are emitted).
    let away = wait_for("incomplete sets while away", &pipeline, |g| {
        g.incomplete_emitted >= before.incomplete_emitted + 8
    });
    let g = pipeline.report().grouping;
    assert!(
        g.complete <= away.complete + 1,
        "no complete set without camera 1: {g:?}"
    );

    here.store(true, Ordering::SeqCst);
    events
        .send(HotplugEvent::Arrived {
            serial: serials[1].clone(),
        })
        .unwrap();
    let back = wait_for("complete sets again", &pipeline, |g| {
        g.complete >= away.complete + 5
    });
    assert!(
        back.resynced >= 1,
        "the restarted clock was resynchronised: {back:?}"
    );
    let report = pipeline.stop().expect("clean stop");
    assert_eq!(report.reacquired, vec![0, 1, 0, 0]);
    drop(events);
    assert!(dispatcher.join() >= 2, "both events reached camera 1");
}
