//! Throughput of the live-pipeline workload (a quick look; the benchmark proper is
//! `holorig bench cgh`). Run with `cargo run -p holorig-cgh --release --example throughput`;
//! `CGH_W` and `CGH_H` (hologram size, pixels; default 1024 each), `CGH_POINTS` and `CGH_PITCH`
//! (metres) change the workload; `CGH_FAST_ONLY=1` times the fast kernel alone (for a profiler), `CGH_AVX2=1` in its AVX2
//! tiles.

use std::time::Instant;

use holorig_cgh::{
    CghPoint, Complex32, FresnelCgh, HologramGeometry, Model, Zone, reference_field,
};
use holorig_core::Rng;

fn main() {
    let var = |name: &str, default: f64| -> f64 {
        std::env::var(name)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(default)
    };
    let (w, h) = (var("CGH_W", 1024.0) as u32, var("CGH_H", 1024.0) as u32);
    let pitch = var("CGH_PITCH", 8e-6);
    let count: usize = std::env::var("CGH_POINTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000);
    let g = HologramGeometry {
        width: w,
        height: h,
        pitch_m: pitch,
    };
    let lambda = 520e-9;
    let (half_x, half_y) = (f64::from(w) * pitch / 2.0, f64::from(h) * pitch / 2.0);
    let mut rng = Rng::new(3);
    let points: Vec<CghPoint> = (0..count)
        .map(|_| CghPoint {
            x_m: rng.range(-0.6 * half_x, 0.6 * half_x),
            y_m: rng.range(-0.6 * half_y, 0.6 * half_y),
            z_m: rng.range(0.048, 0.052),
            amplitude: rng.range(0.1, 1.0) as f32,
        })
        .collect();
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    // CGH_AVX2=1: the AVX2 + FMA tiles even where the CPU has AVX-512.
    let mut cgh = match std::env::var_os("CGH_AVX2") {
        Some(_) => FresnelCgh::avx2_tiles().expect("a CPU with AVX2 and FMA"),
        None => FresnelCgh::new(),
    };
    let mut untiled = FresnelCgh::untiled();
    let tile = var("CGH_TILE", 128.0) as usize;
    let mut gemm = holorig_cgh::GemmCgh::new(tile);
    let pairs = cgh
        .compute(&points, &g, lambda, Zone::Nyquist, &mut out)
        .unwrap()
        .point_pixels;
    untiled
        .compute(&points, &g, lambda, Zone::Nyquist, &mut out)
        .unwrap();
    // CGH_FAST_ONLY=1: the fast kernel alone (for a profiler).
    let fast_only = std::env::var_os("CGH_FAST_ONLY").is_some();
    // Rounds alternate the three so that a noisy machine slows them alike; the best of each.
    let mut best = [f64::INFINITY; 3];
    for _ in 0..var("CGH_REPS", 5.0) as usize {
        let t = Instant::now();
        cgh.compute(&points, &g, lambda, Zone::Nyquist, &mut out)
            .unwrap();
        best[0] = best[0].min(t.elapsed().as_secs_f64());
        if fast_only {
            continue;
        }
        let t = Instant::now();
        untiled
            .compute(&points, &g, lambda, Zone::Nyquist, &mut out)
            .unwrap();
        best[1] = best[1].min(t.elapsed().as_secs_f64());
        let t = Instant::now();
        gemm.compute(&points, &g, lambda, Zone::Nyquist, &mut out)
            .unwrap();
        best[2] = best[2].min(t.elapsed().as_secs_f64());
    }
    println!(
        "untiled: {:.1} ms; tiled GEMM (tile {tile}): {:.1} ms = {:.3e} useful pairs/s, {:.3e} MAC/s with padding; fast / GEMM time {:.3}",
        best[1] * 1e3,
        best[2] * 1e3,
        pairs as f64 / best[2],
        gemm.last_macs() as f64 / best[2],
        best[0] / best[2],
    );
    let best = best[0];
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
        "{w}x{h}, {count} points, {threads} threads: {pairs} pairs in {ms:.1} ms = {rate:.3e} pairs/s; rel L2 vs f64 ({k} points) {e:.2e}",
        threads = rayon::current_num_threads(),
        ms = best * 1e3,
        rate = pairs as f64 / best,
        k = sub.len(),
        e = (num / den).sqrt(),
    );
}
