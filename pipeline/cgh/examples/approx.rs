//! Time per hologram of the approximate methods (layers, WRP) next to the exact FresnelCgh, on the
//! throughput example's workload, with each one's error against the f64 reference on a subset of
//! the points. Run with `cargo run -p holorig-cgh --release --example approx`; `CGH_N` (hologram
//! side, pixels) and `CGH_POINTS` change the size.

use std::time::Instant;

use holorig_cgh::{
    CghPoint, Complex32, Complex64, FresnelCgh, HologramGeometry, LayerCgh, LayerParams, Model,
    WrpCgh, WrpParams, Zone, reference_field,
};
use holorig_core::Rng;

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn rel_l2(a: &[Complex32], b: &[Complex64]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b) in a.iter().zip(b) {
        num += (Complex64::new(f64::from(a.re), f64::from(a.im)) - b).norm_sqr();
        den += b.norm_sqr();
    }
    (num / den).sqrt()
}

/// Best of `reps` runs, seconds.
fn best(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let n = env("CGH_N", 1024) as u32;
    let count = env("CGH_POINTS", 10_000);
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
    // Errors on a subset: the full reference would take minutes.
    let sub = &points[..points.len().min(200)];
    let reference = reference_field(sub, &g, lambda, Model::Fresnel, Zone::Nyquist).unwrap();
    // The layer method moves each point to its nearest pixel centre; this reference separates
    // that (sub-pixel, invisible in a reconstruction) move from the depth quantisation.
    let snap = |x: f64| ((x / 8e-6 + f64::from(n) / 2.0).round() - f64::from(n) / 2.0) * 8e-6;
    let snapped: Vec<CghPoint> = sub
        .iter()
        .map(|p| CghPoint {
            x_m: snap(p.x_m),
            y_m: snap(p.y_m),
            ..*p
        })
        .collect();
    let ref_snapped = reference_field(&snapped, &g, lambda, Model::Fresnel, Zone::Nyquist).unwrap();
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    println!(
        "{n}x{n}, p = 8 um, 520 nm, {count} points at z in [48, 52] mm, {} threads; rel L2 vs f64 Nyquist reference on {} points",
        rayon::current_num_threads(),
        sub.len()
    );

    let mut fresnel = FresnelCgh::new();
    let t = best(3, || {
        fresnel
            .compute(&points, &g, lambda, Zone::Nyquist, &mut out)
            .unwrap();
    });
    fresnel
        .compute(sub, &g, lambda, Zone::Nyquist, &mut out)
        .unwrap();
    println!(
        "fresnel (exact)        {:8.1} ms   rel L2 {:.2e}",
        t * 1e3,
        rel_l2(&out, &reference)
    );

    let mut layers = LayerCgh::new();
    for l in [8, 32] {
        let params = LayerParams {
            layers: l,
            ..LayerParams::default()
        };
        let t = best(3, || {
            layers
                .compute(&points, &g, lambda, &params, &mut out)
                .unwrap();
        });
        layers.compute(sub, &g, lambda, &params, &mut out).unwrap();
        println!(
            "layers L = {l:<3}         {:8.1} ms   rel L2 {:.2e} ({:.2e} vs points snapped to pixel centres)",
            t * 1e3,
            rel_l2(&out, &reference),
            rel_l2(&out, &ref_snapped)
        );
    }

    let mut wrp = WrpCgh::new();
    for d in [1e-3, 2e-3, 5e-3] {
        let params = WrpParams {
            wrp_distance_m: d,
            ..WrpParams::default()
        };
        let t = best(3, || {
            wrp.compute(&points, &g, lambda, &params, &mut out).unwrap();
        });
        wrp.compute(sub, &g, lambda, &params, &mut out).unwrap();
        println!(
            "wrp d = {:.0} mm           {:8.1} ms   rel L2 {:.2e}",
            d * 1e3,
            t * 1e3,
            rel_l2(&out, &reference)
        );
    }
}
