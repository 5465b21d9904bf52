//! Throughput of the live-pipeline workload (a quick look; the benchmark proper is
//! `holorig bench cgh`). Run with `cargo run -p holorig-cgh --release --example throughput`;
//! `CGH_N` (hologram side, pixels) and `CGH_POINTS` change the size.

use std::time::Instant;

use holorig_cgh::{
    CghPoint, Complex32, FresnelCgh, HologramGeometry, Model, Zone, reference_field,
};
use holorig_core::Rng;

fn main() {
    let n: u32 = std::env::var("CGH_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1024);
    let count: usize = std::env::var("CGH_POINTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000);
    let g = HologramGeometry {
        width: n,
        height: n,
        pitch_m: 8e-6,
    };
    let lambda = 520e-9;
    let half = f64::from(n) * 8e-6 / 2.0;
    let mut rng = Rng::new(3);
    let points: Vec<CghPoint> = (0..count)
        .map(|_| CghPoint {
            x_m: rng.range(-0.6 * half, 0.6 * half),
            y_m: rng.range(-0.6 * half, 0.6 * half),
            z_m: rng.range(0.048, 0.052),
            amplitude: rng.range(0.1, 1.0) as f32,
        })
        .collect();
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let mut cgh = FresnelCgh::new();
    cgh.compute(&points, &g, lambda, Zone::Nyquist, &mut out)
        .unwrap();
    let reps = 5;
    let mut best = f64::INFINITY;
    let mut pairs = 0;
    for _ in 0..reps {
        let t = Instant::now();
        let s = cgh
            .compute(&points, &g, lambda, Zone::Nyquist, &mut out)
            .unwrap();
        best = best.min(t.elapsed().as_secs_f64());
        pairs = s.point_pixels;
    }
    let tile: usize = std::env::var("CGH_TILE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(128);
    let mut gemm = holorig_cgh::GemmCgh::new(tile);
    let mut gbest = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        gemm.compute(&points, &g, lambda, Zone::Nyquist, &mut out)
            .unwrap();
        gbest = gbest.min(t.elapsed().as_secs_f64());
    }
    println!(
        "tiled GEMM (tile {tile}): {:.1} ms = {:.3e} useful pairs/s, {:.3e} MAC/s with padding",
        gbest * 1e3,
        pairs as f64 / gbest,
        gemm.last_macs() as f64 / gbest
    );
    // Error on the same work, against the f64 reference on a subset of points (the full
    // reference would take minutes).
    let sub = &points[..points.len().min(200)];
    cgh.compute(sub, &g, lambda, Zone::Nyquist, &mut out)
        .unwrap();
    let r = reference_field(sub, &g, lambda, Model::Fresnel, Zone::Nyquist).unwrap();
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b) in out.iter().zip(&r) {
        num += (f64::from(a.re) - b.re).powi(2) + (f64::from(a.im) - b.im).powi(2);
        den += b.norm_sqr();
    }
    println!(
        "{n}x{n}, {count} points, {threads} threads: {pairs} pairs in {ms:.1} ms = {rate:.3e} pairs/s; rel L2 vs f64 ({k} points) {e:.2e}",
        threads = rayon::current_num_threads(),
        ms = best * 1e3,
        rate = pairs as f64 / best,
        k = sub.len(),
        e = (num / den).sqrt(),
    );
}
