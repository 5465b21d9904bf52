//! Approximate CGH methods (layers, WRP) against the f64 direct sum of the same Fresnel model.

use holorig_cgh::{
    CghError, CghPoint, Complex32, Complex64, HologramGeometry, LayerCgh, LayerParams, Model,
    Reconstructor, WrpCgh, WrpParams, Zone, reference_field,
};
use holorig_core::Rng;

mod common;

use common::ALLOC;
use std::sync::Mutex;

/// Tests take `SERIAL` so that the allocation test sees no other test's allocations.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

const LAMBDA: f64 = 520e-9;
const PITCH: f64 = 8e-6;
const N: u32 = 256;
const Z: (f64, f64) = (10e-3, 12e-3);

fn geom() -> HologramGeometry {
    HologramGeometry {
        width: N,
        height: N,
        pitch_m: PITCH,
    }
}

fn rel_l2(a: &[Complex32], b: &[Complex64]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b) in a.iter().zip(b) {
        let d = Complex64::new(f64::from(a.re), f64::from(a.im)) - b;
        num += d.norm_sqr();
        den += b.norm_sqr();
    }
    (num / den).sqrt()
}

/// x or y of pixel i (the crate's convention).
fn coord(i: i64) -> f64 {
    (i as f64 - f64::from(N) / 2.0) * PITCH
}

/// Points on pixel centres (within the middle 3/4 of the hologram), depths from `depth`.
fn grid_points(rng: &mut Rng, n: usize, mut depth: impl FnMut(&mut Rng) -> f64) -> Vec<CghPoint> {
    let m = i64::from(N) / 8;
    (0..n)
        .map(|_| CghPoint {
            x_m: coord(m + (rng.range(0.0, 1.0) * 6.0 * m as f64) as i64),
            y_m: coord(m + (rng.range(0.0, 1.0) * 6.0 * m as f64) as i64),
            z_m: depth(rng),
            amplitude: rng.range(0.2, 1.0) as f32,
        })
        .collect()
}

fn layers(points: &[CghPoint], layers: usize, zone: Zone) -> Vec<Complex32> {
    let g = geom();
    let mut out = vec![Complex32::new(f32::NAN, 1.0); g.pixels()];
    let params = LayerParams {
        layers,
        padding: 2,
        zone,
    };
    LayerCgh::new()
        .compute(points, &g, LAMBDA, &params, &mut out)
        .expect("valid input");
    out
}

fn wrp(points: &[CghPoint], d: f64, zone: Zone) -> Vec<Complex32> {
    let g = geom();
    let mut out = vec![Complex32::new(f32::NAN, 1.0); g.pixels()];
    let params = WrpParams {
        wrp_distance_m: d,
        padding: 2,
        zone,
    };
    WrpCgh::new()
        .compute(points, &g, LAMBDA, &params, &mut out)
        .expect("valid input");
    out
}

fn reference(points: &[CghPoint], zone: Zone) -> Vec<Complex64> {
    reference_field(points, &geom(), LAMBDA, Model::Fresnel, zone).unwrap()
}

fn free_points(rng: &mut Rng, n: usize) -> Vec<CghPoint> {
    (0..n)
        .map(|_| CghPoint {
            x_m: rng.range(-0.75e-3, 0.75e-3),
            y_m: rng.range(-0.75e-3, 0.75e-3),
            z_m: rng.range(Z.0, Z.1),
            amplitude: rng.range(0.2, 1.0) as f32,
        })
        .collect()
}

/// The same points moved to their nearest pixel centres.
fn snapped(points: &[CghPoint]) -> Vec<CghPoint> {
    let s = |x: f64| coord((x / PITCH + f64::from(N) / 2.0).round() as i64);
    points
        .iter()
        .map(|p| CghPoint {
            x_m: s(p.x_m),
            y_m: s(p.y_m),
            ..*p
        })
        .collect()
}

#[test]
fn layers_exact_for_points_on_layer_depths_and_pixel_centres() {
    let _g = serial();
    let l = 16;
    let depth = |k: usize| Z.0 + k as f64 * (Z.1 - Z.0) / (l - 1) as f64;
    let mut rng = Rng::new(1);
    let mut pts = grid_points(&mut rng, 300, |r| {
        depth((r.range(0.0, 1.0) * l as f64) as usize)
    });
    // Pin both ends of the depth range, which fix the layers.
    pts[0].z_m = Z.0;
    pts[1].z_m = Z.1;
    for zone in [Zone::Nyquist, Zone::Full] {
        let e = rel_l2(&layers(&pts, l, zone), &reference(&pts, zone));
        eprintln!("layers on-layer on-grid, {zone:?}: rel L2 {e:.2e}");
        assert!(e < 1e-3, "{zone:?}: {e:.3e}");
    }
}

#[test]
fn layers_error_falls_with_layer_count() {
    let _g = serial();
    let mut rng = Rng::new(2);
    let pts = grid_points(&mut rng, 300, |r| r.range(Z.0, Z.1));
    for (zone, counts) in [
        (Zone::Nyquist, &[4, 16, 64][..]),
        (Zone::Full, &[4, 16, 64, 256][..]),
    ] {
        let r = reference(&pts, zone);
        let errs: Vec<f64> = counts
            .iter()
            .map(|&l| rel_l2(&layers(&pts, l, zone), &r))
            .collect();
        eprintln!("layers on-grid, random depth, {zone:?}: L {counts:?} -> rel L2 {errs:.3?}");
        // Full's far, aliased parts decorrelate at coarse L, so only require a fall there.
        let factor = if zone == Zone::Nyquist { 0.7 } else { 1.0 };
        for w in errs.windows(2) {
            assert!(w[1] < factor * w[0], "{zone:?}: {errs:?}");
        }
        if zone == Zone::Full {
            assert!(errs[3] < 0.25, "{errs:?}");
        }
        // Depth error at most 2 mm / (2 (L - 1)): phase error pi lambda dz / (4 p^2) at a Nyquist
        // zone's edge, ~0.1 rad at L = 64.
        if zone == Zone::Nyquist {
            assert!(errs[2] < 0.1, "{errs:?}");
        }
    }
}

#[test]
fn layers_off_grid_error_is_the_lateral_snap() {
    let _g = serial();
    let mut rng = Rng::new(3);
    let pts = free_points(&mut rng, 300);
    let got = layers(&pts, 64, Zone::Nyquist);
    let e_true = rel_l2(&got, &reference(&pts, Zone::Nyquist));
    let e_snap = rel_l2(&got, &reference(&snapped(&pts), Zone::Nyquist));
    eprintln!(
        "layers off-grid, L = 64, Nyquist: rel L2 {e_true:.2e} vs true positions, {e_snap:.2e} vs snapped"
    );
    // Moving a point by up to p / 2 costs up to pi / 2 of phase at its zone's edge (rms ~0.7 rad
    // over the zone); what is left against the snapped points is the depth quantisation.
    assert!(e_snap < 0.1, "{e_snap:.3e}");
    assert!(
        e_true > 0.4 && e_true > 5.0 * e_snap,
        "{e_true:.3e} {e_snap:.3e}"
    );
}

#[test]
fn wrp_error_falls_and_cost_grows_as_the_wrp_moves_away_from_the_points() {
    let _g = serial();
    let mut rng = Rng::new(4);
    let pts = free_points(&mut rng, 300);
    let r = reference(&pts, Zone::Nyquist);
    let g = geom();
    let mut cgh = WrpCgh::new();
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let mut rows = Vec::new();
    // The last WRPs sit 0.1 and 0.01 mm in front of the hologram: almost the direct sum.
    for d in [0.5e-3, 2e-3, 8e-3, Z.0 - 0.1e-3, Z.0 - 0.01e-3] {
        let params = WrpParams {
            wrp_distance_m: d,
            ..WrpParams::default()
        };
        let s = cgh.compute(&pts, &g, LAMBDA, &params, &mut out).unwrap();
        let e = rel_l2(&out, &r);
        eprintln!(
            "wrp d = {:.1} mm (z_wrp = {:.1} mm): rel L2 {e:.2e} vs Nyquist reference, {} WRP point-pixels",
            d * 1e3,
            cgh.wrp_depth_m() * 1e3,
            s.point_pixels
        );
        rows.push((e, s.point_pixels));
    }
    for w in rows.windows(2) {
        assert!(w[1].0 < w[0].0 && w[1].1 > w[0].1, "{rows:?}");
    }
    assert!(rows[4].0 < 0.1, "{rows:?}");
}

#[test]
fn wrp_point_reconstructs_to_its_pixel() {
    let _g = serial();
    let g = geom();
    let pt = CghPoint {
        x_m: coord(100),
        y_m: coord(150),
        z_m: 11e-3,
        amplitude: 1.0,
    };
    let field = wrp(&[pt], 2e-3, Zone::Nyquist);
    let mut rec = Reconstructor::new(&g, 2);
    let mut img = Vec::new();
    rec.intensity(&field, LAMBDA, pt.z_m, &mut img).unwrap();
    assert_eq!(argmax(&img), 150 * N as usize + 100);
}

fn argmax(img: &[f32]) -> usize {
    img.iter()
        .enumerate()
        .fold(
            (0, f32::NEG_INFINITY),
            |b, (i, &v)| if v > b.1 { (i, v) } else { b },
        )
        .0
}

#[test]
fn layer_point_reconstructs_to_its_pixel_at_its_depth() {
    let _g = serial();
    let g = geom();
    // Three points on three of four layers; each must focus at its own pixel at its own depth.
    let pts = [
        (60, 70, Z.0),
        (180, 90, Z.0 + (Z.1 - Z.0) / 3.0),
        (128, 200, Z.1),
    ]
    .map(|(u, v, z)| CghPoint {
        x_m: coord(u),
        y_m: coord(v),
        z_m: z,
        amplitude: 1.0,
    });
    let field = layers(&pts, 4, Zone::Nyquist);
    let mut rec = Reconstructor::new(&g, 2);
    let mut img = Vec::new();
    for (pt, (u, v)) in pts.iter().zip([(60, 70), (180, 90), (128, 200)]) {
        rec.intensity(&field, LAMBDA, pt.z_m, &mut img).unwrap();
        assert_eq!(argmax(&img), v * N as usize + u, "{pt:?}");
    }
}

#[test]
fn zero_points_give_a_zero_field() {
    let _g = serial();
    assert!(
        layers(&[], 8, Zone::Nyquist)
            .iter()
            .all(|c| c.norm_sqr() == 0.0)
    );
    assert!(
        wrp(&[], 1e-3, Zone::Nyquist)
            .iter()
            .all(|c| c.norm_sqr() == 0.0)
    );
}

#[test]
fn bad_input_is_a_typed_error_and_writes_nothing() {
    let _g = serial();
    let g = geom();
    let mut rng = Rng::new(6);
    let mut pts = free_points(&mut rng, 10);
    pts[3].y_m = f64::NAN;
    let sentinel = Complex32::new(7.0, -7.0);
    let mut out = vec![sentinel; g.pixels()];
    let lp = LayerParams::default();
    let wp = WrpParams::default();
    let e = LayerCgh::new().compute(&pts, &g, LAMBDA, &lp, &mut out);
    assert!(
        matches!(e, Err(CghError::NonFinitePoint { index: 3, .. })),
        "{e:?}"
    );
    let e = WrpCgh::new().compute(&pts, &g, LAMBDA, &wp, &mut out);
    assert!(
        matches!(e, Err(CghError::NonFinitePoint { index: 3, .. })),
        "{e:?}"
    );
    pts[3].y_m = 0.0;
    pts[5].z_m = -1e-3;
    let e = LayerCgh::new().compute(&pts, &g, LAMBDA, &lp, &mut out);
    assert!(
        matches!(e, Err(CghError::NonPositiveDepth { index: 5, .. })),
        "{e:?}"
    );
    pts[5].z_m = 11e-3;

    let bad_layers = [
        LayerParams { layers: 0, ..lp },
        LayerParams { padding: 1, ..lp },
        LayerParams { padding: 9, ..lp },
    ];
    for params in bad_layers {
        let e = LayerCgh::new().compute(&pts, &g, LAMBDA, &params, &mut out);
        assert!(
            matches!(e, Err(CghError::InvalidParameter { .. })),
            "{params:?}: {e:?}"
        );
    }
    // A WRP at or behind the hologram plane, or no distance at all.
    for d in [Z.1, 20e-3, 0.0, -1e-3, f64::NAN, f64::INFINITY] {
        let params = WrpParams {
            wrp_distance_m: d,
            ..wp
        };
        let e = WrpCgh::new().compute(&pts, &g, LAMBDA, &params, &mut out);
        assert!(
            matches!(
                e,
                Err(CghError::InvalidParameter {
                    name: "wrp_distance_m",
                    ..
                })
            ),
            "{d}: {e:?}"
        );
    }
    let params = WrpParams {
        zone: Zone::Full,
        ..wp
    };
    let e = WrpCgh::new().compute(&pts, &g, LAMBDA, &params, &mut out);
    assert!(matches!(e, Err(CghError::UnsupportedZone { .. })), "{e:?}");
    let e = LayerCgh::new().compute(&pts, &g, f64::NAN, &lp, &mut out);
    assert!(matches!(e, Err(CghError::BadWavelength { .. })), "{e:?}");
    let e = WrpCgh::new().compute(&pts, &g, LAMBDA, &wp, &mut out[1..]);
    assert!(matches!(e, Err(CghError::BufferSize { .. })), "{e:?}");
    assert!(out.iter().all(|&c| c == sentinel));
}

#[test]
fn far_points_are_skipped_not_wrapped() {
    let _g = serial();
    let g = geom();
    // Nearest pixel beyond the padded window: skipped (its field would wrap around).
    let pts = [CghPoint {
        x_m: 0.1,
        y_m: 0.0,
        z_m: 11e-3,
        amplitude: 1.0,
    }];
    let mut out = vec![Complex32::new(1.0, 1.0); g.pixels()];
    let s = LayerCgh::new()
        .compute(&pts, &g, LAMBDA, &LayerParams::default(), &mut out)
        .unwrap();
    assert_eq!(s.skipped_outside, 1);
    assert!(out.iter().all(|c| c.norm_sqr() == 0.0));
    let s = WrpCgh::new()
        .compute(&pts, &g, LAMBDA, &WrpParams::default(), &mut out)
        .unwrap();
    assert_eq!(s.skipped_outside, 1);
    assert!(out.iter().all(|c| c.norm_sqr() == 0.0));
}

#[test]
fn second_compute_allocates_nothing() {
    let _g = serial();
    let g = HologramGeometry {
        width: 256,
        height: 192,
        pitch_m: PITCH,
    };
    let mut rng = Rng::new(7);
    let pts = free_points(&mut rng, 2000);
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let mut lc = LayerCgh::new();
    let mut wc = WrpCgh::new();
    let lp = LayerParams::default();
    let wp = WrpParams::default();
    lc.compute(&pts, &g, LAMBDA, &lp, &mut out).unwrap();
    wc.compute(&pts, &g, LAMBDA, &wp, &mut out).unwrap();

    // Counted from inside rayon's pool: handing work to the pool from outside takes a slot in its
    // injector queue, which allocates a new block every 63 hand-overs (rayon's, not ours; the
    // methods hand over once per call).
    let (a, b, c, d) = rayon::scope(|_| {
        ALLOC.set_counting(true);
        let r = (
            lc.compute(&pts, &g, LAMBDA, &lp, &mut out).is_ok(),
            lc.compute(&pts[..700], &g, LAMBDA, &lp, &mut out).is_ok(),
            wc.compute(&pts, &g, LAMBDA, &wp, &mut out).is_ok(),
            wc.compute(&pts[..700], &g, LAMBDA, &wp, &mut out).is_ok(),
        );
        ALLOC.set_counting(false);
        r
    });
    let n = ALLOC.take();
    assert!(a && b && c && d);
    assert_eq!(n, 0, "{n} allocations in warm compute calls");

    // The counter itself works.
    ALLOC.set_counting(true);
    let probe = std::hint::black_box(vec![1u8; 64]);
    ALLOC.set_counting(false);
    drop(probe);
    assert_eq!(ALLOC.take(), 1);
}

#[test]
fn layers_include_points_just_outside_the_hologram() {
    let _g = serial();
    // On pixel centres beyond the edges but within a zone half-width (48 px at 12 mm) of the
    // hologram: their zones reach in, so they must count, exactly.
    let pts = [
        (-30, 100, Z.0),
        (280, 40, Z.1),
        (128, -45, Z.1),
        (-20, 290, Z.0),
    ]
    .map(|(u, v, z)| CghPoint {
        x_m: coord(u),
        y_m: coord(v),
        z_m: z,
        amplitude: 1.0,
    });
    let g = geom();
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let params = LayerParams {
        layers: 2,
        ..LayerParams::default()
    };
    let s = LayerCgh::new()
        .compute(&pts, &g, LAMBDA, &params, &mut out)
        .unwrap();
    assert_eq!(s.skipped_outside, 0);
    let e = rel_l2(&out, &reference(&pts, Zone::Nyquist));
    assert!(e < 1e-3, "{e:.3e}");
}
