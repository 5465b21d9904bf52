//! The steady state of [`GpuCgh::compute`] and [`GpuCgh::encode_phase`]: after a warm-up with the
//! largest scene, our own host work (the f64 records, tile lists and tables) allocates nothing;
//! what a whole call still allocates is wgpu's (command encoders, submissions, error scopes); it is
//! printed, not asserted (148 a frame with wgpu 30 on lavapipe, the same for every scene here). This is the crate's only unit test: the counting allocator is
//! global to the binary.

use super::*;
use holorig_core::Rng;
use holorig_core::alloc_count::CountingAllocator;

/// Counts allocations while asked to; HOLORIG_ALLOC_TRACE prints where the first ones come from.
#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator::new();

const RGB: [f64; 3] = [638e-9, 520e-9, 450e-9];

/// `n` points on a lattice over (and a little beyond) the hologram, depths 3 to 12 mm.
fn cloud(seed: u64, n: usize, g: &HologramGeometry) -> Vec<CghPoint> {
    let mut rng = Rng::new(seed);
    let (w, h) = (
        f64::from(g.width) * g.pitch_m,
        f64::from(g.height) * g.pitch_m,
    );
    let side = (n as f64).sqrt().ceil() as usize;
    (0..n)
        .map(|i| {
            let (a, b) = ((i % side) as f64, (i / side) as f64);
            CghPoint {
                x_m: (a / side as f64 - 0.5) * 1.2 * w,
                y_m: (b / side as f64 - 0.5) * 1.2 * h,
                z_m: 3e-3 + 9e-3 * rng.range(0.0, 1.0),
                amplitude: 0.5,
            }
        })
        .collect()
}

/// Allocations made by `f`, counted on every thread.
fn allocations(f: impl FnOnce()) -> u64 {
    ALLOC.take();
    ALLOC.set_counting(true);
    f();
    ALLOC.set_counting(false);
    ALLOC.take()
}

#[test]
fn compute_allocates_nothing_of_ours_in_the_steady_state() {
    ALLOC.set_trace(std::env::var_os("HOLORIG_ALLOC_TRACE").is_some());
    // The counter must see an allocation when there is one (guards the test itself).
    let n = allocations(|| {
        let v: Vec<u64> = std::hint::black_box(vec![1, 2, 3]);
        assert_eq!(v.len(), 3);
    });
    assert!(n > 0, "the counting allocator counts");

    let gpu = Gpu::from_env().unwrap_or_else(|e| panic!("needs a Vulkan adapter: {e}"));
    let mut cgh = GpuCgh::new(&gpu.device, &gpu.queue).expect("pipelines");
    let g = HologramGeometry {
        width: 160,
        height: 100,
        pitch_m: 8e-6,
    };
    let big = cloud(1, 700, &g);
    let small = cloud(2, 150, &g);
    let luts = [PhaseLut::linear(), PhaseLut::linear(), PhaseLut::linear()];
    let scenes: [&[&[CghPoint]]; 2] = [&[&big, &big], &[&small]];
    let mut frame = |views: &[&[CghPoint]], zone: Zone| {
        cgh.compute(views, &g, &RGB, zone).expect("compute");
        cgh.encode_phase(&luts).expect("encode");
        cgh.wait().expect("wait");
    };
    // Warm-up: every vector and buffer reaches its working size.
    for zone in [Zone::Nyquist, Zone::Full] {
        for views in scenes {
            frame(views, zone);
            frame(views, zone);
        }
    }

    // Whole frames: what is left is wgpu's per-submit bookkeeping (printed for the record).
    let mut per_frame = Vec::new();
    for zone in [Zone::Nyquist, Zone::Full] {
        for views in scenes {
            per_frame.push(allocations(|| frame(views, zone)));
        }
    }
    eprintln!("allocations per compute + encode + wait (wgpu's): {per_frame:?}");

    // Ours: the host side of a batch, large and small, Nyquist and full zone.
    let tiles = (g.width.div_ceil(TILE) * g.height.div_ceil(TILE)) as usize;
    for zone in [Zone::Nyquist, Zone::Full] {
        for views in scenes {
            let mut stats = GpuStats::default();
            let ours = allocations(|| {
                cgh.host
                    .stage(
                        (views.len(), RGB.len()),
                        |v, c| (views[v], RGB[c]),
                        &g,
                        zone,
                        u64::MAX,
                        &mut stats,
                    )
                    .expect("stage");
            });
            assert_eq!(
                ours,
                0,
                "{zone:?}, {} views: host staging allocated",
                views.len()
            );
            let entries = views.len() * RGB.len();
            assert_eq!(cgh.host.table.len(), 4 * entries);
            let full: usize = cgh.host.table.chunks(4).map(|e| e[1] as usize).sum();
            let starts = entries * (tiles + 1);
            if zone == Zone::Full {
                // Every zone meets every tile: no lists, just the empty starts.
                assert_eq!(full, stats.cgh.points);
                assert_eq!(cgh.host.lists.len(), starts);
            } else {
                // Shallow points' Nyquist zones miss most tiles: they are listed where they meet.
                assert!(full < stats.cgh.points, "{full} of {}", stats.cgh.points);
                assert!(cgh.host.lists.len() > starts);
                assert!(cgh.host.lists.len() < starts + tiles * (stats.cgh.points - full));
            }
        }
    }
}
