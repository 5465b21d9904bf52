//! A warm encode and decode allocate nothing: the pipeline's buffers come from pools, and
//! their parallel work runs in the caller's own rayon pool (as the publish and receive stages
//! do), whose local queues do not allocate once warm.

use glam::Vec3;
use holorig_core::alloc_count::CountingAllocator;
use holorig_core::cloud::PointCloud;
use holorig_wire::{FrameMeta, decode, encode};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator::new();

#[test]
fn a_warm_encode_and_decode_allocate_nothing() {
    // Several parallel chunks' worth.
    let n = 40_000;
    let mut cloud = PointCloud::with_capacity(n);
    for i in 0..n {
        let t = i as f32 * 0.01;
        cloud.positions.push(Vec3::new(t.sin(), t.cos(), 0.001 * t));
        cloud.normals.push(Vec3::new(t.cos(), -t.sin(), 0.0));
        cloud.colors.push([i as u8, 0, 255]);
    }
    let cams = vec![3u8; n];
    let meta = FrameMeta {
        sequence: 1,
        time_us: 0,
        cameras: 8,
        voxel_m: 0.003,
        origin_unix_us: 1_700_000_000_000_000,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("pool");
    pool.install(|| {
        let (mut bytes, mut out, mut out_cams) = (Vec::new(), PointCloud::default(), Vec::new());
        for _ in 0..3 {
            encode(&meta, &cloud, &cams, &mut bytes).unwrap();
            decode(&bytes, &mut out, &mut out_cams).unwrap();
        }
        // Counted over several warm calls, the fewest taken: an allocation in the encoder or
        // decoder comes back on every call, while a pool worker that first steals work during
        // a counted call (on a loaded machine it may not get a turn while warming up) registers
        // itself once with the work-stealing queues' memory reclaimer, which allocates.
        let counts: Vec<u64> = (0..5)
            .map(|_| {
                ALLOC.set_counting(true);
                let e = encode(&meta, &cloud, &cams, &mut bytes);
                let d = decode(&bytes, &mut out, &mut out_cams);
                ALLOC.set_counting(false);
                assert!(e.is_ok() && d.is_ok());
                ALLOC.take()
            })
            .collect();
        assert_eq!(
            counts.iter().min(),
            Some(&0),
            "allocations in each of five warm encodes and decodes: {counts:?}"
        );
    });
}
