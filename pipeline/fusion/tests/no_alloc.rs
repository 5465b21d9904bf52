//! Once its buffers have grown, fusing a capture set allocates nothing, illumination solve
//! included.

use holorig_core::capture::Capture;
use holorig_fusion::fusion::IlluminationSchedule;
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::{Fusion, FusionConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

mod common;

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn fusing_again_allocates_nothing() {
    let rig = common::rig();
    let models = common::models(&rig);
    let config = FusionConfig {
        illumination: Some(IlluminationSchedule {
            every_sets: 1,
            ..IlluminationSchedule::default()
        }),
        ..FusionConfig::default()
    };
    let mut fusion = Fusion::new(models.clone(), config);
    let mut captures = Vec::new();
    for k in 0..models.len() {
        captures.push(common::capture(&rig, k, 0));
        fusion
            .learn_background(k, &common::empty_depths(&rig, k, 1))
            .expect("background");
    }
    let set: Vec<Option<&Capture>> = captures.iter().map(Some).collect();
    let mut out = WorldCloud::default();
    // Inside the pool: work started from outside a rayon pool goes through a queue that
    // allocates.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("pool");
    pool.install(|| {
        for _ in 0..3 {
            fusion.fuse(&set, &mut out);
        }
        COUNTING.store(true, Ordering::SeqCst);
        for _ in 0..3 {
            fusion.fuse(&set, &mut out);
        }
        COUNTING.store(false, Ordering::SeqCst);
    });
    let r = fusion.fuse(&set, &mut out);
    assert!(r.correspondences > 1000, "{}", r.correspondences);
    assert!(out.len() > 10_000);
    assert_eq!(
        ALLOCATIONS.load(Ordering::SeqCst),
        0,
        "allocations while fusing"
    );
}
