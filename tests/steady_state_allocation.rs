//! The steady state of the whole chain allocates nothing: a counting global allocator sees zero
//! allocations on any thread while holograms keep coming, with the services of `holorig run`
//! (metrics server, control endpoint, a live viewer feed) running beside it.

mod common;

use holorig_core::alloc_count::CountingAllocator;
use holorig_core::slm::SlmOutput;
use holorig_pipeline::RunningPipeline;
use holorig_sim::RigConfig;
use holorig_slm::NullOutput;
use std::time::{Duration, Instant};

/// Counts allocations while asked to; with HOLORIG_ALLOC_TRACE set, prints where the first
/// ones come from (a debugging aid).
#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator::new();

fn wait_for(pipeline: &RunningPipeline, holograms: u64, limit: Duration) -> bool {
    let t0 = Instant::now();
    while pipeline.holograms() < holograms {
        if t0.elapsed() > limit {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    true
}

#[test]
fn the_steady_state_allocates_nothing() {
    ALLOC.set_trace(std::env::var_os("HOLORIG_ALLOC_TRACE").is_some());
    // The counter must see an allocation when there is one (guards the test itself). One test
    // per binary, so nothing else runs while it counts.
    ALLOC.set_counting(true);
    let v: Vec<u64> = std::hint::black_box(vec![1, 2, 3]);
    ALLOC.set_counting(false);
    assert_eq!(v.len(), 3);
    assert!(ALLOC.take() > 0, "the counting allocator counts");

    let rig = common::still_rig(RigConfig {
        seed: 3,
        ..RigConfig::default()
    });
    let config = common::pipeline_config(&rig, 2, 256, vec![520e-9, 638e-9]);
    let outputs: Vec<Box<dyn SlmOutput>> = (0..2)
        .map(|_| Box::new(NullOutput::new(common::slm_geometry(&config))) as Box<dyn SlmOutput>)
        .collect();
    let pipeline =
        RunningPipeline::start(rig.sources(), &rig.extrinsics(), outputs, &config).expect("start");
    // The services, listening on loopback (idle: a request would allocate its answer).
    let snapshot: holorig_services::SharedSnapshot = Default::default();
    let metrics = holorig_services::MetricsServer::start(
        "127.0.0.1:0".parse().unwrap(),
        snapshot,
        Default::default(),
    )
    .expect("metrics server");
    let control = holorig_services::ControlServer::start(
        &holorig_config::rig::Endpoint::Tcp("127.0.0.1:0".parse().unwrap()),
        None,
        Box::new(pipeline.viewer_slots()),
    )
    .expect("control endpoint");
    let mut feeds =
        holorig_services::ViewerFeeds::new(std::sync::Arc::new(pipeline.viewer_slots()));
    feeds
        .add(
            0,
            &holorig_config::rig::LiveSource::Udp("127.0.0.1:0".parse().unwrap()),
            None,
        )
        .expect("viewer feed");

    // Warm up: every pool and buffer reaches its working size.
    assert!(
        wait_for(&pipeline, 16, Duration::from_secs(120)),
        "warm-up produced too few holograms"
    );
    let before = pipeline.holograms();
    ALLOC.set_counting(true);
    let steady = wait_for(&pipeline, before + 12, Duration::from_secs(120));
    ALLOC.set_counting(false);
    let during = pipeline.holograms() - before;
    let allocations = ALLOC.count();

    drop((metrics, control, feeds));
    let report = pipeline.stop().expect("clean stop");
    assert!(steady, "the pipeline stalled: {during} holograms");
    assert_eq!(
        allocations, 0,
        "{allocations} allocations while {during} holograms were made"
    );
    assert!(
        report.stages.iter().all(|s| s.errors == 0),
        "{:?}",
        report.stages
    );
}
