//! The fused cloud does not depend on how many threads fuse it or on the order the cameras
//! ran in (the scheduler hands the costliest camera left to whichever thread is free).

use holorig_core::capture::Capture;
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::{Fusion, FusionConfig};

mod common;

/// The cloud's points as (position, colour, camera), sorted by position.
fn sorted(c: &WorldCloud) -> Vec<([f32; 3], [u8; 3], u8)> {
    let mut v: Vec<_> = (0..c.len())
        .map(|i| {
            (
                c.cloud.positions[i].to_array(),
                c.cloud.colors[i],
                c.cameras[i],
            )
        })
        .collect();
    v.sort_by(|a, b| {
        a.0.iter()
            .zip(&b.0)
            .map(|(x, y)| x.total_cmp(y))
            .find(|o| o.is_ne())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    v
}

#[test]
fn one_two_and_three_threads_fuse_the_same_cloud() {
    let rig = common::rig();
    let models = common::models(&rig);
    let captures: Vec<Capture> = (0..models.len())
        .map(|k| common::capture(&rig, k, 0))
        .collect();
    let set: Vec<Option<&Capture>> = captures.iter().map(Some).collect();
    let mut clouds = Vec::new();
    for threads in [1, 2, 3] {
        let mut fusion = Fusion::new(models.clone(), FusionConfig::default());
        for k in 0..models.len() {
            fusion
                .learn_background(k, &common::empty_depths(&rig, k, 1))
                .expect("background");
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let mut out = WorldCloud::default();
        pool.install(|| {
            // The second and third sets run the cameras longest first, by the first's times.
            for _ in 0..3 {
                let r = fusion.fuse(&set, &mut out);
                for (k, c) in r.cameras.iter().enumerate() {
                    assert!(c.present && c.work_ms > 0.0, "camera {k}: {c:?}");
                }
            }
        });
        assert!(
            out.len() > 10_000,
            "{threads} threads: {} points",
            out.len()
        );
        clouds.push(sorted(&out));
    }
    let one = &clouds[0];
    for (threads, other) in [2, 3].iter().zip(&clouds[1..]) {
        assert_eq!(one.len(), other.len(), "{threads} threads");
        for (i, (a, b)) in one.iter().zip(other).enumerate() {
            // The sums of a voxel's points may be added in another order (the merge's shares
            // follow the thread count), so positions agree to rounding, not to the bit.
            let d =
                a.0.iter()
                    .zip(&b.0)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f32::max);
            assert!(
                d < 1e-6,
                "{threads} threads, point {i}: {a:?} against {b:?}"
            );
            assert!(
                a.1.iter().zip(&b.1).all(|(x, y)| x.abs_diff(*y) <= 1),
                "{threads} threads, point {i}: colour {a:?} against {b:?}"
            );
            assert_eq!(a.2, b.2, "{threads} threads, point {i}: camera");
        }
    }
}
