//! Once its buffers have grown, fusing a capture set allocates nothing, illumination solve
//! included.

use holorig_core::alloc_count::CountingAllocator;
use holorig_core::capture::Capture;
use holorig_fusion::fusion::IlluminationSchedule;
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::{Fusion, FusionConfig};

mod common;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator::new();

#[test]
fn fusing_again_allocates_nothing() {
    // The counter must see an allocation when there is one (guards the test itself).
    ALLOC.set_counting(true);
    let v: Vec<u64> = std::hint::black_box(vec![1, 2, 3]);
    ALLOC.set_counting(false);
    assert!(
        v.len() == 3 && ALLOC.take() > 0,
        "the counting allocator counts"
    );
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
        ALLOC.set_counting(true);
        for _ in 0..3 {
            fusion.fuse(&set, &mut out);
        }
        ALLOC.set_counting(false);
    });
    let r = fusion.fuse(&set, &mut out);
    assert!(r.correspondences > 1000, "{}", r.correspondences);
    assert!(out.len() > 10_000);
    assert_eq!(ALLOC.count(), 0, "allocations while fusing");
}
