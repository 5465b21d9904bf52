//! Numerical stability of the fast exact methods against the f64 reference, at the extremes.

use holorig_cgh::{
    CghPoint, Complex32, Complex64, FresnelCgh, GemmCgh, HologramGeometry, Model, Zone,
    reference_at, reference_field,
};
use holorig_core::Rng;
use proptest::prelude::*;

const LAMBDA: f64 = 520e-9;
const PITCH: f64 = 8e-6;

fn geom(w: u32, h: u32) -> HologramGeometry {
    HologramGeometry {
        width: w,
        height: h,
        pitch_m: PITCH,
    }
}

fn fast(points: &[CghPoint], g: &HologramGeometry, zone: Zone) -> Vec<Complex32> {
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    FresnelCgh::new()
        .compute(points, g, LAMBDA, zone, &mut out)
        .expect("fast");
    out
}

fn rel(a: &[Complex32], b: &[Complex64]) -> f64 {
    let (mut n, mut d) = (0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        n += (x.re as f64 - y.re).powi(2) + (x.im as f64 - y.im).powi(2);
        d += y.norm_sqr();
    }
    (n / d).sqrt()
}

fn cloud(rng: &mut Rng, n: usize, g: &HologramGeometry, z: (f64, f64)) -> Vec<CghPoint> {
    let (hx, hy) = (
        0.45 * g.width as f64 * PITCH,
        0.45 * g.height as f64 * PITCH,
    );
    (0..n)
        .map(|_| CghPoint {
            x_m: rng.range(-hx, hx),
            y_m: rng.range(-hy, hy),
            z_m: rng.range(z.0, z.1),
            amplitude: rng.range(0.2, 1.0) as f32,
        })
        .collect()
}

#[test]
fn a_few_points_are_the_sum_of_their_zone_plates() {
    let g = geom(96, 80);
    let pts = [
        (0.0, 0.0, 0.004, 1.0),
        (1.2e-4, -8e-5, 0.005, 0.5),
        (-2e-4, 1e-4, 0.0045, 0.25),
    ];
    let points: Vec<CghPoint> = pts
        .iter()
        .map(|&(x, y, z, a)| CghPoint {
            x_m: x,
            y_m: y,
            z_m: z,
            amplitude: a,
        })
        .collect();
    let r = reference_field(&points, &g, LAMBDA, Model::Fresnel, Zone::Full).expect("ref");
    for v in 0..80 {
        for u in 0..96 {
            let (x, y) = ((u as f64 - 48.0) * PITCH, (v as f64 - 40.0) * PITCH);
            let mut analytic = Complex64::new(0.0, 0.0);
            for &(px, py, z, a) in &pts {
                let phase = std::f64::consts::TAU
                    * (z / LAMBDA + ((x - px).powi(2) + (y - py).powi(2)) / (2.0 * LAMBDA * z));
                analytic += Complex64::from_polar(f64::from(a), phase);
            }
            assert!((r[v * 96 + u] - analytic).norm() < 1e-9, "({u}, {v})");
        }
    }
}

#[test]
fn phase_is_exact_from_1e5_to_1e7_cycles_of_depth() {
    let mut rng = Rng::new(4);
    for z in [0.052, 0.52, 5.2] {
        // A hologram wide enough for the zone at this depth to matter, sampled pixels for speed.
        let g = geom(256, 256);
        let pts = cloud(&mut rng, 50, &g, (z, z * 1.001));
        let f = fast(&pts, &g, Zone::Nyquist);
        let r = reference_field(&pts, &g, LAMBDA, Model::Fresnel, Zone::Nyquist).expect("ref");
        let e = rel(&f, &r);
        assert!(e < 1e-5, "z/lambda = {:.0e}: rel L2 {e}", z / LAMBDA);
    }
}

#[test]
fn the_nearest_supported_distance_and_a_point_on_a_pixel_centre() {
    let g = geom(64, 64);
    // Nearest depth whose zone still spans a pixel: half-width lambda z / (2 p) = p / 2.
    let z_min = PITCH * PITCH / LAMBDA;
    let on_pixel = CghPoint {
        x_m: 3.0 * PITCH,
        y_m: -5.0 * PITCH,
        z_m: z_min,
        amplitude: 0.7,
    };
    let f = fast(&[on_pixel], &g, Zone::Nyquist);
    let r = reference_field(&[on_pixel], &g, LAMBDA, Model::Fresnel, Zone::Nyquist).expect("ref");
    assert!(rel(&f, &r) < 1e-6);
    // On its own pixel the chirp is 1: the field is a exp(j 2 pi z / lambda).
    let centre = f[(32 - 5) * 64 + 32 + 3];
    let expect = Complex64::from_polar(0.7, std::f64::consts::TAU * (z_min / LAMBDA).fract());
    assert!(
        (centre.re as f64 - expect.re).abs() < 1e-6 && (centre.im as f64 - expect.im).abs() < 1e-6
    );
    assert!(f.iter().all(|c| c.re.is_finite() && c.im.is_finite()));
}

#[test]
fn coincident_points_add_up() {
    let g = geom(64, 64);
    let p = CghPoint {
        x_m: 1e-5,
        y_m: 2e-5,
        z_m: 0.003,
        amplitude: 0.4,
    };
    let two = fast(&[p, p], &g, Zone::Nyquist);
    let one = fast(
        &[CghPoint {
            amplitude: 0.8,
            ..p
        }],
        &g,
        Zone::Nyquist,
    );
    for (a, b) in two.iter().zip(&one) {
        assert!((a - b).norm() < 1e-5);
    }
}

#[test]
fn a_million_points_accumulate_with_rounding_error_only() {
    // Small zones (z of a few mm at 8 um) keep this fast; judged on sampled pixels.
    let g = geom(512, 512);
    let mut rng = Rng::new(8);
    let pixels: Vec<(u32, u32)> = (0..200)
        .map(|_| ((rng.next_u64() % 512) as u32, (rng.next_u64() % 512) as u32))
        .collect();
    let mut errors = Vec::new();
    for n in [1_000usize, 1_000_000] {
        let pts = cloud(&mut rng, n, &g, (0.0006, 0.0012));
        let f = fast(&pts, &g, Zone::Nyquist);
        let mut tiled = vec![Complex32::new(0.0, 0.0); g.pixels()];
        GemmCgh::new(128)
            .compute(&pts, &g, LAMBDA, Zone::Nyquist, &mut tiled)
            .expect("gemm");
        let r =
            reference_at(&pts, &g, LAMBDA, Model::Fresnel, Zone::Nyquist, &pixels).expect("ref");
        let sample = |field: &[Complex32]| -> Vec<Complex32> {
            pixels
                .iter()
                .map(|&(u, v)| field[v as usize * 512 + u as usize])
                .collect()
        };
        let e = rel(&sample(&f), &r);
        let et = rel(&sample(&tiled), &r);
        assert!(
            e < 1e-4 && et < 1e-4,
            "{n} points: rel L2 {e} (rows), {et} (tiled)"
        );
        errors.push(e);
    }
    // With random phases the field grows like sqrt(N) and so does the rounding error: the
    // relative error stays put (a factor 10 of headroom for a 1000-fold increase in N).
    assert!(
        errors[1] < 10.0 * errors[0],
        "relative error grew from {} to {}",
        errors[0],
        errors[1]
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn the_field_is_linear_in_its_points(seed in 0u64..1000, split in 1usize..30) {
        let g = geom(64, 48);
        let mut rng = Rng::new(seed);
        let pts = cloud(&mut rng, 30, &g, (0.002, 0.004));
        let whole = fast(&pts, &g, Zone::Nyquist);
        let a = fast(&pts[..split], &g, Zone::Nyquist);
        let b = fast(&pts[split..], &g, Zone::Nyquist);
        for i in 0..whole.len() {
            prop_assert!((whole[i] - (a[i] + b[i])).norm() < 1e-4, "pixel {}", i);
        }
    }

    #[test]
    fn moving_a_point_by_one_pitch_shifts_its_field_by_one_pixel(
        x in -10i32..10, y in -10i32..10, z in 0.002f64..0.004, dx in -1i32..=1, dy in -1i32..=1
    ) {
        let g = geom(64, 64);
        let p = CghPoint { x_m: x as f64 * PITCH + 0.3 * PITCH, y_m: y as f64 * PITCH, z_m: z, amplitude: 1.0 };
        let moved = CghPoint { x_m: p.x_m + dx as f64 * PITCH, y_m: p.y_m + dy as f64 * PITCH, ..p };
        let f = fast(&[p], &g, Zone::Nyquist);
        let m = fast(&[moved], &g, Zone::Nyquist);
        for v in 1..63i32 {
            for u in 1..63i32 {
                let (su, sv) = (u - dx, v - dy);
                let a = m[(v * 64 + u) as usize];
                let b = f[(sv * 64 + su) as usize];
                prop_assert!((a - b).norm() < 1e-4, "({}, {})", u, v);
            }
        }
    }
}
