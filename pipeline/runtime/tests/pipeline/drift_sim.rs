//! Capture sets over three minutes of the synthetic rig's timestamps with clocks that drift by
//! up to 300 ppm: with drift tracking every set forms and the drift is estimated within 5 ppm;
//! without it the sets fall apart once drift exceeds the tolerance.

use holorig_core::capture::Capture;
use holorig_core::pool::{Pool, Pooled};
use holorig_pipeline::group::{CaptureMsg, CaptureSet, Grouper, GroupingConfig, IncompletePolicy};
use holorig_sim::rig::{RigConfig, SimRig};
use std::time::{Duration, Instant};

const FRAMES: u64 = 30 * 180;

fn rig() -> SimRig {
    let config = RigConfig {
        clock_drift_max_ppm: 300.0,
        color_resolution: None,
        seed: 11,
        ..RigConfig::default()
    };
    SimRig::standard(config).expect("the default calibration (shared/data) is needed")
}

/// Run every frame's timestamps through a grouper; returns (complete sets, grouper).
fn run(rig: &SimRig, track: bool) -> (u64, Grouper) {
    let mut cfg = GroupingConfig::for_rig(rig.grouping_offsets_us(), rig.config.fps);
    cfg.incomplete = IncompletePolicy::Drop;
    let mut g = Grouper::new(cfg);
    if track {
        g.track_drift(0, 300);
    }
    let devices = rig.devices();
    let pool = Pool::new(64, 0, Capture::default);
    let t0 = Instant::now();
    let mut complete = 0u64;
    let mut emit = |s: Pooled<CaptureSet>| {
        if s.is_complete() {
            complete += 1;
        }
    };
    for n in 0..FRAMES {
        // Cameras deliver in a rotating order.
        for j in 0..devices.len() {
            let k = (j + n as usize) % devices.len();
            let mut c = pool.get();
            c.camera_index = k;
            c.sequence = n;
            c.device_timestamp_us = devices[k].device_timestamp_us(n);
            g.push(
                CaptureMsg {
                    capture: c,
                    arrived: t0 + Duration::from_micros(n * 33_333),
                },
                &mut emit,
            );
        }
    }
    g.flush_all(&mut emit);
    (complete, g)
}

#[test]
fn sets_survive_minutes_of_drift_and_the_drift_is_estimated() {
    let rig = rig();
    let truth: Vec<f64> = rig.cameras.iter().map(|c| c.clock_drift_ppm).collect();
    assert!(
        truth.iter().any(|d| (d - truth[0]).abs() > 100.0),
        "the draw should include large relative drifts: {truth:?}"
    );
    let (complete, g) = run(&rig, true);
    assert_eq!(complete, FRAMES, "{:?}", g.stats());
    let est = g.drift().unwrap().estimates();
    for (k, e) in est.iter().enumerate() {
        let e = e.expect("every camera has an estimate");
        // Relative rate of camera k's clock against camera 0's.
        let want = ((1.0 + truth[k] * 1e-6) / (1.0 + truth[0] * 1e-6) - 1.0) * 1e6;
        assert!(
            (e.ppm - want).abs() < 5.0,
            "camera {k}: estimated {:.1} ppm, truth {want:.1}",
            e.ppm
        );
    }

    let (complete, g) = run(&rig, false);
    assert!(
        complete < FRAMES / 2,
        "without tracking most sets should break: {complete} complete, {:?}",
        g.stats()
    );
}
