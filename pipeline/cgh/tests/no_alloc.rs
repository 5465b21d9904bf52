//! A warm `FresnelCgh::compute` allocates nothing, on any thread.

mod common;

use common::ALLOC;

use holorig_cgh::{CghPoint, Complex32, FresnelCgh, HologramGeometry, Zone};
use holorig_core::Rng;

#[test]
fn second_compute_allocates_nothing() {
    let g = HologramGeometry {
        width: 256,
        height: 192,
        pitch_m: 8e-6,
    };
    let mut rng = Rng::new(11);
    let points: Vec<CghPoint> = (0..2000)
        .map(|_| CghPoint {
            x_m: rng.range(-1.2e-3, 1.2e-3),
            y_m: rng.range(-1.0e-3, 1.0e-3),
            z_m: rng.range(0.01, 0.05),
            amplitude: rng.range(0.1, 1.0) as f32,
        })
        .collect();
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let mut cgh = FresnelCgh::new();
    cgh.compute(&points, &g, 520e-9, Zone::Nyquist, &mut out)
        .unwrap();

    ALLOC.set_counting(true);
    let same = cgh.compute(&points, &g, 520e-9, Zone::Nyquist, &mut out);
    let fewer = cgh.compute(&points[..700], &g, 520e-9, Zone::Nyquist, &mut out);
    ALLOC.set_counting(false);

    let n = ALLOC.count();
    assert!(same.is_ok() && fewer.is_ok());
    assert_eq!(n, 0, "{n} allocations in warm compute calls");

    // The counter itself works.
    ALLOC.set_counting(true);
    let probe = std::hint::black_box(vec![1u8; 64]);
    ALLOC.set_counting(false);
    drop(probe);
    assert_eq!(ALLOC.count(), 1);
}
