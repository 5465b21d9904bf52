//! The steady state of the whole chain allocates nothing: a counting global allocator sees zero
//! allocations on any thread while holograms keep coming.

mod common;

use holorig_core::slm::SlmOutput;
use holorig_pipeline::RunningPipeline;
use holorig_sim::RigConfig;
use holorig_slm::NullOutput;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

struct Counting;

thread_local! {
    static IN_TRACE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// With HOLORIG_ALLOC_TRACE set, print where the first allocations come from (a debugging aid
/// for when this test fails).
fn trace() {
    if !TRACE.load(Ordering::Relaxed) || ALLOCATIONS.load(Ordering::Relaxed) > 40 {
        return;
    }
    IN_TRACE.with(|t| {
        if !t.replace(true) {
            eprintln!(
                "allocation:\n{}",
                std::backtrace::Backtrace::force_capture()
            );
            t.set(false);
        }
    });
}

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static TRACE: AtomicBool = AtomicBool::new(false);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) && !IN_TRACE.with(|t| t.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            trace();
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) && !IN_TRACE.with(|t| t.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            trace();
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) && !IN_TRACE.with(|t| t.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
            trace();
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    TRACE.store(
        std::env::var_os("HOLORIG_ALLOC_TRACE").is_some(),
        Ordering::SeqCst,
    );
    // The counter must see an allocation when there is one (guards the test itself). One test
    // per binary, so nothing else runs while it counts.
    COUNTING.store(true, Ordering::SeqCst);
    let v: Vec<u64> = std::hint::black_box(vec![1, 2, 3]);
    COUNTING.store(false, Ordering::SeqCst);
    assert_eq!(v.len(), 3);
    assert!(
        ALLOCATIONS.swap(0, Ordering::SeqCst) > 0,
        "the counting allocator counts"
    );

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

    // Warm up: every pool and buffer reaches its working size.
    assert!(
        wait_for(&pipeline, 16, Duration::from_secs(120)),
        "warm-up produced too few holograms"
    );
    let before = pipeline.holograms();
    COUNTING.store(true, Ordering::SeqCst);
    let steady = wait_for(&pipeline, before + 12, Duration::from_secs(120));
    COUNTING.store(false, Ordering::SeqCst);
    let during = pipeline.holograms() - before;
    let allocations = ALLOCATIONS.load(Ordering::SeqCst);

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
