//! A deliberately slow stage makes frames drop (newest wins), never memory grow, and every
//! frame is accounted for: received = processed + dropped + failed + still queued.

use crate::common;

use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_k4a_calibration::DepthMode;
use holorig_pipeline::RunningPipeline;
use holorig_sim::RigConfig;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// An SLM that takes a second to show a frame, and remembers the newest sequence it showed.
struct SlowSlm {
    geometry: SlmGeometry,
    shown: Arc<AtomicU64>,
}

impl SlmOutput for SlowSlm {
    fn geometry(&self) -> &SlmGeometry {
        &self.geometry
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.check_frame("slow", frame)?;
        std::thread::sleep(Duration::from_millis(1000));
        self.shown.fetch_max(frame.sequence, Ordering::Relaxed);
        Ok(())
    }
}

#[test]
fn a_slow_output_drops_frames_and_memory_stays_bounded() {
    let rig = common::still_rig(RigConfig {
        depth_mode: DepthMode::NfovBinned,
        color_resolution: None,
        seed: 5,
        ..RigConfig::default()
    });
    let config = common::pipeline_config(&rig, 2, 128, vec![520e-9]);
    let shown = Arc::new(AtomicU64::new(0));
    let outputs: Vec<Box<dyn SlmOutput>> = (0..2)
        .map(|_| {
            Box::new(SlowSlm {
                geometry: common::slm_geometry(&config),
                shown: Arc::clone(&shown),
            }) as Box<dyn SlmOutput>
        })
        .collect();
    // Pre-rendered frames played at 30 fps: a live-rendered sim falls behind real time on a
    // loaded machine, and the grouper then keeps resynchronising its cameras and forms no set
    // for minutes (seen with other tests running beside this one).
    let pipeline =
        RunningPipeline::start(rig.looped_sources(4), &rig.extrinsics(), outputs, &config)
            .expect("start");
    let t0 = std::time::Instant::now();
    let pools_early = {
        std::thread::sleep(Duration::from_secs(2));
        pipeline.pool_stats()
    };
    // At least 5 s, and until the fusion has done 10 sets (a loaded machine fuses slower; the
    // display's rate does not depend on it).
    let fused = |p: &RunningPipeline| {
        p.report()
            .stages
            .iter()
            .find(|s| s.name == "fuse")
            .map_or(0, |s| s.processed)
    };
    // The fusion's count as it went, to know what was new a few seconds before the stop.
    let mut samples = Vec::new();
    while t0.elapsed() < Duration::from_secs(5)
        || (fused(&pipeline) < 10 && t0.elapsed() < Duration::from_secs(120))
    {
        samples.push((t0.elapsed(), fused(&pipeline)));
        std::thread::sleep(Duration::from_millis(100));
    }
    let elapsed = t0.elapsed();
    let elapsed_s = elapsed.as_secs_f64();
    let pools = pipeline.pool_stats();
    let report = pipeline.stop().expect("clean stop: every thread joined");

    let stage = |name: &str| {
        report
            .stages
            .iter()
            .find(|s| s.name == name)
            .expect("stage present")
            .clone()
    };
    let fuse = stage("fuse");
    for k in 0..2 {
        let display = stage(&format!("display-{k}"));
        let cgh = stage(&format!("cgh-{k}"));
        assert!(
            display.dropped > 0,
            "display-{k} dropped nothing in {elapsed_s:.1} s: {display:?}; fuse {fuse:?}; cgh-{k} {cgh:?}"
        );
        assert!(
            display.processed as f64 <= 4.0 * elapsed_s + 2.0,
            "display-{k} cannot show more than 4 frames a second ({elapsed_s:.1} s): {display:?}"
        );
        // Upstream ran ahead of the display and was never held back by it: every hologram
        // reached the display's link, and what the display could not show was dropped there
        // (a ratio of rates would depend on how loaded the machine is).
        assert!(
            cgh.processed > display.processed
                && display.received + 1 >= cgh.processed
                && display.processed + display.dropped + display.queue_max.1 as u64
                    >= display.received,
            "upstream keeps its pace: cgh {cgh:?}, display {display:?}"
        );
        assert!(
            display.queue_max.0 <= display.queue_max.1,
            "the queue never exceeds its capacity"
        );
    }
    assert!(fuse.processed >= 10, "fusion kept going: {fuse:?}");
    // Every frame pushed into a stage was processed, failed, dropped or is still queued.
    for s in report
        .stages
        .iter()
        .filter(|s| !s.name.starts_with("camera-"))
    {
        assert_eq!(
            s.received,
            s.processed + s.errors + s.dropped + s.queued as u64,
            "stage {}: {s:?}",
            s.name
        );
        assert_eq!(s.errors, 0, "stage {}: {:?}", s.name, s.last_error);
    }
    // Newest wins: what the SLM showed last is recent, not the oldest frames. The last frame
    // it finished was taken at most two presents (2 s) before the stop, and was then the newest
    // but one: at least what the fusion had done 3 s before the stop (a count of sets, not a
    // rate, so the machine's speed does not enter).
    let before = samples
        .iter()
        .rev()
        .find(|(t, _)| *t + Duration::from_secs(3) <= elapsed)
        .map_or(0, |&(_, n)| n);
    assert!(
        shown.load(Ordering::Relaxed) + 2 >= before,
        "shown {} of {} ({} fused 3 s before the stop)",
        shown.load(Ordering::Relaxed),
        fuse.processed,
        before
    );
    // Memory is bounded: the pools made no new buffers once running.
    assert_eq!(
        pools.captures_created, pools_early.captures_created,
        "capture buffers grew"
    );
    assert!(
        pools.frames_created <= 2 * (config.queue_depth + 4),
        "{} frames",
        pools.frames_created
    );
    assert!(
        pools.clouds_created <= 3 * (config.queue_depth + 4),
        "{} clouds",
        pools.clouds_created
    );
}
