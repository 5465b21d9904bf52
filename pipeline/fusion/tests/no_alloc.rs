//! Once its buffers have grown, fusing a capture set allocates nothing, illumination solve
//! included.

use holorig_core::capture::{Capture, DepthImage};
use holorig_fusion::fusion::IlluminationSchedule;
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::{CameraModel, Fusion, FusionConfig};
use holorig_sim::{Pacing, RigConfig, SimRig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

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
    let rig = SimRig::standard(RigConfig {
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    })
    .expect("the standard rig");
    let models: Vec<CameraModel> = rig
        .cameras
        .iter()
        .map(|c| CameraModel::new(&rig.calibration, &c.depth_to_world))
        .collect();
    let config = FusionConfig {
        illumination: Some(IlluminationSchedule {
            every_sets: 1,
            ..IlluminationSchedule::default()
        }),
        ..FusionConfig::default()
    };
    let mut fusion = Fusion::new(models.clone(), config);
    let empty = rig.empty_room();
    let mut captures = Vec::new();
    for k in 0..models.len() {
        let mut c = Capture::default();
        rig.device(k).render(0, &mut c);
        captures.push(c);
        let mut e = Capture::default();
        empty.device(k).render(0, &mut e);
        let frames: [&DepthImage; 1] = [&e.depth];
        fusion.learn_background(k, frames).expect("background");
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
