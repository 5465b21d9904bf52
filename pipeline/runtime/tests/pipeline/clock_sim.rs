//! Clock offsets estimated from the first frames of the synthetic rig (device clocks starting
//! anywhere in five seconds, 160 us subordinate stagger, timestamp jitter, milliseconds of
//! delivery latency): within the grouping tolerance of the sim's truth, after which every
//! capture set forms complete; a camera whose first frames are late or lost does not spoil it.

use holorig_core::capture::Capture;
use holorig_core::pool::{Pool, Pooled};
use holorig_core::rng::Rng;
use holorig_pipeline::group::{
    CaptureMsg, CaptureSet, Grouper, GroupingConfig, IncompletePolicy, Offsets, WarmUp,
};
use holorig_sim::rig::{RigConfig, SimRig};
use std::time::{Duration, Instant};

const FRAMES: u64 = 120;

fn rig(seed: u64) -> SimRig {
    let config = RigConfig {
        color_resolution: None,
        seed,
        ..RigConfig::default()
    };
    SimRig::standard(config).expect("the default calibration (shared/data) is needed")
}

/// Feed `FRAMES` frames of every camera; camera `late` delivers its first frame 300 ms late and
/// camera `lost` loses its first three frames. Returns the grouper and the complete sets.
fn run(rig: &SimRig, late: usize, lost: usize) -> (Grouper, u64) {
    let delays: Vec<i64> = rig.cameras.iter().map(|c| c.sync_delay_us as i64).collect();
    let mut cfg = GroupingConfig::with_offsets(
        Offsets::Estimate(WarmUp::for_rig(delays, rig.config.fps)),
        rig.config.fps,
    );
    cfg.incomplete = IncompletePolicy::Drop;
    let mut g = Grouper::new(cfg);
    assert!(g.warming_up());
    let devices = rig.devices();
    let pool = Pool::new(64, 0, Capture::default);
    let mut rng = Rng::new(rig.config.seed);
    let t0 = Instant::now();
    let mut complete = 0u64;
    let mut emit = |s: Pooled<CaptureSet>| {
        if s.is_complete() {
            complete += 1;
        }
    };
    for n in 0..FRAMES {
        for j in 0..devices.len() {
            let k = (j + n as usize) % devices.len();
            if k == lost && n < 3 {
                continue;
            }
            // USB and thread latency of 1 to 8 ms; the late frame a third of a second.
            let mut lag_us = 1_000 + (rng.uniform() * 7_000.0) as u64;
            if k == late && n == 0 {
                lag_us += 300_000;
            }
            let mut c = pool.get();
            c.camera_index = k;
            c.sequence = n;
            c.device_timestamp_us = devices[k].device_timestamp_us(n);
            let trigger_us = (devices[k].frame_time_s(n) * 1e6) as u64;
            g.push(
                CaptureMsg {
                    capture: c,
                    arrived: t0 + Duration::from_micros(trigger_us + lag_us),
                },
                &mut emit,
            );
        }
    }
    g.flush_all(&mut emit);
    (g, complete)
}

#[test]
fn estimated_offsets_match_the_truth_and_every_set_after_the_warm_up_is_complete() {
    for seed in [3, 17, 2024] {
        let rig = rig(seed);
        let truth = rig.grouping_offsets_us();
        let (g, complete) = run(&rig, 5, 2);
        let estimate = match g.clock() {
            Some(Ok(e)) => e.clone(),
            other => panic!("seed {seed}: no estimate: {other:?}"),
        };
        assert!(!g.warming_up());
        let tol = GroupingConfig::for_rig(truth.clone(), rig.config.fps).tolerance_us;
        let est = g.offsets_us();
        for k in 0..truth.len() {
            let err = (est[k] - est[0]) - (truth[k] - truth[0]);
            // Jitter is 30 us sigma: the snapped estimate is far inside the tolerance.
            assert!(
                err.abs() < 200 && err.abs() < tol,
                "seed {seed} camera {k}: error {err} us ({estimate})"
            );
            let clock =
                rig.cameras[k].clock_offset_us as i64 - rig.cameras[0].clock_offset_us as i64;
            let got = estimate.clock_offsets_us[k].expect("every camera estimated");
            assert!(
                (got - clock).abs() < 200,
                "seed {seed} camera {k}: clock {got} vs {clock}"
            );
        }
        // The warm-up takes ten frames per camera (camera 2 lost three): every later trigger
        // forms one complete set.
        let s = g.stats();
        assert!(s.warm_up >= 8 * 10, "{s:?}");
        assert!(
            complete >= FRAMES - 14,
            "seed {seed}: {complete} complete of {FRAMES}: {s:?}"
        );
        // At most the trigger during which the warm-up ended is short of the frames it took.
        assert!(s.incomplete_dropped <= 1, "seed {seed}: {s:?}");
    }
}

#[test]
fn without_the_warm_up_the_cameras_own_clocks_never_group() {
    // The same frames with offsets that ignore the clocks (sync delays only): sets fall apart,
    // so the estimate above is what makes them form.
    let rig = rig(3);
    let delays: Vec<i64> = rig.cameras.iter().map(|c| c.sync_delay_us as i64).collect();
    let mut cfg = GroupingConfig::with_offsets(Offsets::Given(delays), rig.config.fps);
    cfg.incomplete = IncompletePolicy::Drop;
    let mut g = Grouper::new(cfg);
    let pool = Pool::new(64, 0, Capture::default);
    let devices = rig.devices();
    let mut complete = 0u64;
    let t0 = Instant::now();
    for n in 0..FRAMES {
        for (k, d) in devices.iter().enumerate() {
            let mut c = pool.get();
            c.camera_index = k;
            c.device_timestamp_us = d.device_timestamp_us(n);
            let arrived = t0 + Duration::from_micros(n * 33_333);
            g.push(
                CaptureMsg {
                    capture: c,
                    arrived,
                },
                &mut |s: Pooled<CaptureSet>| complete += s.is_complete() as u64,
            );
        }
    }
    assert_eq!(complete, 0, "{:?}", g.stats());
}
