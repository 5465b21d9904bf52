//! Accuracy, conventions and error handling of the CGH crate.

use holorig_cgh::{
    CghError, CghPoint, Complex32, Complex64, FresnelCgh, HologramGeometry, Model, PhaseLut,
    Reconstructor, Zone, encode_phase_only, field_from_phase_levels, reference_field,
};
use holorig_core::Rng;
use std::f64::consts::TAU;

const LAMBDA: f64 = 520e-9;
const PITCH: f64 = 8e-6;

fn geom(n: u32) -> HologramGeometry {
    HologramGeometry {
        width: n,
        height: n,
        pitch_m: PITCH,
    }
}

fn fast(points: &[CghPoint], g: &HologramGeometry, lambda: f64, zone: Zone) -> Vec<Complex32> {
    let mut out = vec![Complex32::new(f32::NAN, 1.0); g.pixels()];
    FresnelCgh::new()
        .compute(points, g, lambda, zone, &mut out)
        .expect("valid input");
    out
}

fn rel_l2_32(a: &[Complex32], b: &[Complex64]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b) in a.iter().zip(b) {
        let d = Complex64::new(f64::from(a.re), f64::from(a.im)) - b;
        num += d.norm_sqr();
        den += b.norm_sqr();
    }
    (num / den).sqrt()
}

fn rel_l2_64(a: &[Complex64], b: &[Complex64]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b) in a.iter().zip(b) {
        num += (a - b).norm_sqr();
        den += b.norm_sqr();
    }
    (num / den).sqrt()
}

fn random_points(rng: &mut Rng, n: usize, half_m: f64, z: (f64, f64)) -> Vec<CghPoint> {
    (0..n)
        .map(|_| CghPoint {
            x_m: rng.range(-half_m, half_m),
            y_m: rng.range(-half_m, half_m),
            z_m: rng.range(z.0, z.1),
            amplitude: rng.range(0.2, 1.0) as f32,
        })
        .collect()
}

/// Analytic zone plate of an on-axis point, f64, by a different route than the crate (one phase,
/// reduced once).
fn zone_plate(g: &HologramGeometry, z: f64, a: f64) -> Vec<Complex64> {
    let n = g.width as usize;
    let mut out = Vec::with_capacity(g.pixels());
    for v in 0..g.height as usize {
        for u in 0..n {
            let x = (u as f64 - f64::from(g.width) / 2.0) * g.pitch_m;
            let y = (v as f64 - f64::from(g.height) / 2.0) * g.pitch_m;
            let t = (z / LAMBDA + (x * x + y * y) / (2.0 * LAMBDA * z)).rem_euclid(1.0);
            out.push(Complex64::from_polar(a, TAU * t));
        }
    }
    out
}

#[test]
fn on_axis_point_is_the_analytic_zone_plate() {
    let g = geom(256);
    for &z in &[0.02, 0.1] {
        let a = 0.75;
        let pts = [CghPoint {
            x_m: 0.0,
            y_m: 0.0,
            z_m: z,
            amplitude: a as f32,
        }];
        let analytic = zone_plate(&g, z, a);
        let reference = reference_field(&pts, &g, LAMBDA, Model::Fresnel, Zone::Nyquist).unwrap();
        let fastf = fast(&pts, &g, LAMBDA, Zone::Nyquist);
        let half = LAMBDA * z / (2.0 * PITCH);
        let mut inside = 0;
        for v in 0..256usize {
            for u in 0..256usize {
                let k = v * 256 + u;
                let x = (u as f64 - 128.0) * PITCH;
                let y = (v as f64 - 128.0) * PITCH;
                if x.abs() <= half && y.abs() <= half {
                    inside += 1;
                    assert!((reference[k] - analytic[k]).norm() < 1e-9, "ref at {u},{v}");
                    let f = Complex64::new(f64::from(fastf[k].re), f64::from(fastf[k].im));
                    assert!(
                        (f - analytic[k]).norm() < 1e-5 * a,
                        "fast at {u},{v}: {f} vs {}",
                        analytic[k]
                    );
                } else {
                    assert_eq!(
                        reference[k],
                        Complex64::new(0.0, 0.0),
                        "ref outside {u},{v}"
                    );
                    assert_eq!(fastf[k], Complex32::new(0.0, 0.0), "fast outside {u},{v}");
                }
            }
        }
        if z == 0.02 {
            // Half-width 81.25 px: columns/rows 128 - 81 = 47 ..= 209 inside.
            assert_eq!(inside, 163 * 163);
            for &(u, v, on) in &[
                (47, 128, true),
                (46, 128, false),
                (209, 128, true),
                (210, 128, false),
                (128, 47, true),
                (128, 46, false),
                (128, 209, true),
                (128, 210, false),
                (209, 209, true),
                (210, 209, false),
            ] {
                let k = v * 256 + u;
                assert_eq!(reference[k].norm() > 0.0, on, "ref edge {u},{v}");
                assert_eq!(fastf[k].norm() > 0.0, on, "fast edge {u},{v}");
            }
        } else {
            // The zone (406 px half-width) covers the whole hologram.
            assert_eq!(inside, 256 * 256);
        }
    }
}

#[test]
fn fast_matches_reference_for_random_points() {
    let g = HologramGeometry {
        width: 160,
        height: 128,
        pitch_m: PITCH,
    };
    let mut rng = Rng::new(7);
    for &(zr, label) in &[((0.005, 0.02), "near"), ((0.999, 1.001), "z=1m")] {
        let pts = random_points(&mut rng, 25, 0.7e-3, zr);
        for zone in [Zone::Nyquist, Zone::Full] {
            let reference = reference_field(&pts, &g, LAMBDA, Model::Fresnel, zone).unwrap();
            let f = fast(&pts, &g, LAMBDA, zone);
            let e = rel_l2_32(&f, &reference);
            println!("{label} {zone:?}: rel L2 {e:.3e}");
            assert!(e <= 1e-5, "{label} {zone:?}: rel L2 {e}");
        }
    }
    // Off-centre point partly outside: zone clipped at the border.
    let pts = [CghPoint {
        x_m: 0.6e-3,
        y_m: -0.5e-3,
        z_m: 0.01,
        amplitude: 1.0,
    }];
    let reference = reference_field(&pts, &g, LAMBDA, Model::Fresnel, Zone::Nyquist).unwrap();
    let f = fast(&pts, &g, LAMBDA, Zone::Nyquist);
    assert!(rel_l2_32(&f, &reference) <= 1e-5);
}

#[test]
fn spherical_and_fresnel_agree_only_paraxially() {
    // Far: aperture 64 x 8 um = 0.5 mm at 1 m, the quartic term is ~1e-8 cycles.
    let g = geom(64);
    let far = [CghPoint {
        x_m: 20e-6,
        y_m: -10e-6,
        z_m: 1.0,
        amplitude: 1.0,
    }];
    let fr = reference_field(&far, &g, LAMBDA, Model::Fresnel, Zone::Full).unwrap();
    let sp = reference_field(&far, &g, LAMBDA, Model::Spherical, Zone::Full).unwrap();
    let e_far = rel_l2_64(&sp, &fr);
    // Near: 2 mm over a 2 mm aperture, far from paraxial.
    let g = geom(256);
    let near = [CghPoint {
        x_m: 0.0,
        y_m: 0.0,
        z_m: 2e-3,
        amplitude: 1.0,
    }];
    let fr = reference_field(&near, &g, LAMBDA, Model::Fresnel, Zone::Full).unwrap();
    let sp = reference_field(&near, &g, LAMBDA, Model::Spherical, Zone::Full).unwrap();
    let e_near = rel_l2_64(&sp, &fr);
    println!("spherical vs Fresnel: far {e_far:.3e}, near {e_near:.3e}");
    assert!(e_far < 1e-4, "far {e_far}");
    assert!(e_near > 0.5, "near {e_near}");

    // Nyquist zones agree too for the far point, and the spherical zone is round-ish but inside
    // the Fresnel square's bounding box scaled by 1/sqrt(1 - 2 s^2).
    let g = geom(64);
    let fr = reference_field(&far, &g, LAMBDA, Model::Fresnel, Zone::Nyquist).unwrap();
    let sp = reference_field(&far, &g, LAMBDA, Model::Spherical, Zone::Nyquist).unwrap();
    assert!(rel_l2_64(&sp, &fr) < 1e-4);
}

#[test]
fn bad_points_are_errors_naming_the_index() {
    let g = geom(32);
    let ok = CghPoint {
        x_m: 0.0,
        y_m: 0.0,
        z_m: 0.05,
        amplitude: 1.0,
    };
    let mut cgh = FresnelCgh::new();
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let cases = [
        (
            CghPoint {
                x_m: f64::NAN,
                ..ok
            },
            2,
        ),
        (
            CghPoint {
                y_m: f64::INFINITY,
                ..ok
            },
            1,
        ),
        (
            CghPoint {
                z_m: f64::NEG_INFINITY,
                ..ok
            },
            0,
        ),
        (
            CghPoint {
                amplitude: f32::NAN,
                ..ok
            },
            2,
        ),
    ];
    for (bad, index) in cases {
        let mut pts = vec![ok; 3];
        pts[index] = bad;
        let e = cgh
            .compute(&pts, &g, LAMBDA, Zone::Nyquist, &mut out)
            .unwrap_err();
        assert!(
            matches!(e, CghError::NonFinitePoint { index: i, .. } if i == index),
            "{e}"
        );
        assert!(e.to_string().contains(&format!("point {index}")));
        let e = reference_field(&pts, &g, LAMBDA, Model::Spherical, Zone::Full).unwrap_err();
        assert!(matches!(e, CghError::NonFinitePoint { index: i, .. } if i == index));
    }
    let pts = [ok, CghPoint { z_m: 0.0, ..ok }];
    assert!(matches!(
        cgh.compute(&pts, &g, LAMBDA, Zone::Nyquist, &mut out),
        Err(CghError::NonPositiveDepth { index: 1, .. })
    ));
    let pts = [CghPoint {
        amplitude: -1.0,
        ..ok
    }];
    assert!(matches!(
        cgh.compute(&pts, &g, LAMBDA, Zone::Nyquist, &mut out),
        Err(CghError::NegativeAmplitude { index: 0, .. })
    ));
    // Geometry, wavelength and buffer errors.
    let bad_g = HologramGeometry {
        pitch_m: f64::NAN,
        ..g
    };
    assert!(matches!(
        cgh.compute(&[ok], &bad_g, LAMBDA, Zone::Nyquist, &mut out),
        Err(CghError::BadGeometry { .. })
    ));
    let bad_g = HologramGeometry { width: 0, ..g };
    assert!(matches!(
        reference_field(&[ok], &bad_g, LAMBDA, Model::Fresnel, Zone::Nyquist),
        Err(CghError::BadGeometry { .. })
    ));
    for l in [0.0, -1e-6, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            cgh.compute(&[ok], &g, l, Zone::Nyquist, &mut out),
            Err(CghError::BadWavelength { .. })
        ));
    }
    let mut short = vec![Complex32::new(0.0, 0.0); 10];
    assert!(matches!(
        cgh.compute(&[ok], &g, LAMBDA, Zone::Nyquist, &mut short),
        Err(CghError::BufferSize {
            expected: 1024,
            actual: 10
        })
    ));
}

#[test]
fn empty_and_outside_points_contribute_nothing() {
    let g = geom(64);
    let mut cgh = FresnelCgh::new();
    let mut out = vec![Complex32::new(3.0, -2.0); g.pixels()];
    let s = cgh
        .compute(&[], &g, LAMBDA, Zone::Nyquist, &mut out)
        .unwrap();
    assert_eq!(s.points, 0);
    assert_eq!(s.point_pixels, 0);
    assert!(out.iter().all(|c| *c == Complex32::new(0.0, 0.0)));

    // Zone half-width at 0.01 m: 0.325 mm; the hologram's half-width 0.256 mm.
    let outside = CghPoint {
        x_m: 1e-3,
        y_m: 0.0,
        z_m: 0.01,
        amplitude: 1.0,
    };
    let inside = CghPoint {
        x_m: 0.0,
        ..outside
    };
    out.fill(Complex32::new(1.0, 1.0));
    let s = cgh
        .compute(&[outside], &g, LAMBDA, Zone::Nyquist, &mut out)
        .unwrap();
    assert_eq!((s.points, s.skipped_outside, s.point_pixels), (1, 1, 0));
    assert!(out.iter().all(|c| *c == Complex32::new(0.0, 0.0)));

    let mut alone = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let s1 = cgh
        .compute(&[inside], &g, LAMBDA, Zone::Nyquist, &mut alone)
        .unwrap();
    let s2 = cgh
        .compute(&[outside, inside], &g, LAMBDA, Zone::Nyquist, &mut out)
        .unwrap();
    assert_eq!(s2.skipped_outside, 1);
    assert_eq!(s1.point_pixels, s2.point_pixels);
    assert_eq!(alone, out);
    let r = reference_field(&[outside], &g, LAMBDA, Model::Fresnel, Zone::Nyquist).unwrap();
    assert!(r.iter().all(|c| *c == Complex64::new(0.0, 0.0)));

    // With the full zone the same point is evaluated everywhere.
    let s = cgh
        .compute(&[outside], &g, LAMBDA, Zone::Full, &mut out)
        .unwrap();
    assert_eq!((s.skipped_outside, s.point_pixels), (0, 64 * 64));
    assert!(out.iter().all(|c| (c.norm() - 1.0).abs() < 1e-5));
}

#[test]
fn phase_only_encoding_levels() {
    let lut = PhaseLut::linear();
    let mut field = Vec::new();
    let mut expect = Vec::new();
    for b in 0..256u32 {
        // Bin centres at several magnitudes.
        let phi = TAU * (f64::from(b) + 0.5) / 256.0;
        let m = 0.1 + f64::from(b % 7);
        field.push(Complex32::new(
            (m * phi.cos()) as f32,
            (m * phi.sin()) as f32,
        ));
        expect.push(b as u8);
    }
    // Named phases: 0, pi/2, pi, -pi/2, just below 0 (= just below 2 pi), zero and NaN values.
    let named = [
        (Complex32::new(1.0, 0.0), 0u8),
        (Complex32::new(0.0, 2.0), 64),
        (Complex32::new(-1.0, 0.0), 128),
        (Complex32::new(0.0, -1.0), 192),
        (Complex32::new(1.0, -1e-9), 255),
        (Complex32::new(1.0, -0.0), 0),
        (Complex32::new(0.0, 0.0), 0),
        (Complex32::new(f32::NAN, 0.0), 0),
    ];
    for (c, l) in named {
        field.push(c);
        expect.push(l);
    }
    let mut out = vec![0u8; field.len()];
    encode_phase_only(&field, &lut, &mut out).unwrap();
    assert_eq!(out, expect);

    // A reversed table inverts the levels, and its inverse still gives the bin centre.
    let mut rev = PhaseLut::linear();
    rev.levels.reverse();
    encode_phase_only(&field, &rev, &mut out).unwrap();
    assert!(out.iter().zip(&expect).all(|(o, e)| *o == 255 - *e));
    assert!((rev.phase_of_level(255) - TAU * 0.5 / 256.0).abs() < 1e-12);

    let mut back = Vec::new();
    field_from_phase_levels(&[0, 64, 255], &lut, &mut back);
    for (c, l) in back.iter().zip([0.0f64, 64.0, 255.0]) {
        let phi = TAU * (l + 0.5) / 256.0;
        assert!(
            (f64::from(c.re) - phi.cos()).abs() < 1e-6
                && (f64::from(c.im) - phi.sin()).abs() < 1e-6
        );
    }

    let mut short = vec![0u8; 3];
    assert!(matches!(
        encode_phase_only(&field, &lut, &mut short),
        Err(CghError::BufferSize { .. })
    ));
}

fn peak(img: &[f32]) -> (usize, f32) {
    img.iter()
        .enumerate()
        .fold((0, f32::MIN), |b, (k, &v)| if v > b.1 { (k, v) } else { b })
}

#[test]
fn a_point_refocuses_at_its_pixel() {
    let g = geom(256);
    let (pu, pv) = (128 + 20, 128 - 12);
    let z = 0.02;
    let pt = CghPoint {
        x_m: 20.0 * PITCH,
        y_m: -12.0 * PITCH,
        z_m: z,
        amplitude: 1.0,
    };
    let field = fast(&[pt], &g, LAMBDA, Zone::Nyquist);
    let mut rec = Reconstructor::new(&g, 2);
    let mut at_z = Vec::new();
    let mut blurred = Vec::new();
    rec.intensity(&field, LAMBDA, z, &mut at_z).unwrap();
    rec.intensity(&field, LAMBDA, 0.8 * z, &mut blurred)
        .unwrap();
    let (k, top) = peak(&at_z);
    let (_, top_blur) = peak(&blurred);
    println!(
        "peak at z {top:.3e} (pixel {}, {}), at 0.8 z {top_blur:.3e}",
        k % 256,
        k / 256
    );
    assert_eq!((k % 256, k / 256), (pu, pv));
    assert!(top > 20.0 * top_blur, "{top} vs {top_blur}");
    assert!(at_z.iter().chain(&blurred).all(|v| v.is_finite()));

    // The wrong direction does not focus.
    let mut wrong = Vec::new();
    rec.intensity(&field, LAMBDA, -z, &mut wrong).unwrap();
    assert!(top > 20.0 * peak(&wrong).1);

    // Focal stack agrees with single planes.
    let mut stack = Vec::new();
    rec.focal_stack(&field, LAMBDA, &[0.8 * z, z], &mut stack)
        .unwrap();
    assert_eq!(stack.len(), 2);
    assert_eq!(stack[1], at_z);
    assert_eq!(stack[0], blurred);

    // The phase-only pattern the SLM would show still focuses there.
    let lut = PhaseLut::linear();
    let mut levels = vec![0u8; field.len()];
    encode_phase_only(&field, &lut, &mut levels).unwrap();
    let mut slm = Vec::new();
    field_from_phase_levels(&levels, &lut, &mut slm);
    let mut img = Vec::new();
    rec.intensity(&slm, LAMBDA, z, &mut img).unwrap();
    let (k2, _) = peak(&img);
    assert_eq!((k2 % 256, k2 / 256), (pu, pv));

    // Errors.
    assert!(matches!(
        rec.intensity(&field[..10], LAMBDA, z, &mut img),
        Err(CghError::BufferSize { .. })
    ));
    assert!(matches!(
        rec.intensity(&field, LAMBDA, f64::NAN, &mut img),
        Err(CghError::BadDistance { .. })
    ));
}

#[test]
fn extreme_depths_stay_finite() {
    let g = geom(32);
    let pts = [
        CghPoint {
            x_m: 0.0,
            y_m: 0.0,
            z_m: 1e-310,
            amplitude: 1.0,
        },
        CghPoint {
            x_m: 8e-6,
            y_m: 0.0,
            z_m: 1e300,
            amplitude: 1.0,
        },
    ];
    for zone in [Zone::Nyquist, Zone::Full] {
        let f = fast(&pts, &g, LAMBDA, zone);
        assert!(
            f.iter().all(|c| c.re.is_finite() && c.im.is_finite()),
            "{zone:?}"
        );
        for model in [Model::Fresnel, Model::Spherical] {
            let r = reference_field(&pts, &g, LAMBDA, model, zone).unwrap();
            assert!(
                r.iter().all(|c| c.re.is_finite() && c.im.is_finite()),
                "{model:?} {zone:?}"
            );
        }
    }
}

#[test]
fn reference_at_sampled_pixels_equals_the_full_reference() {
    let g = HologramGeometry {
        width: 120,
        height: 90,
        pitch_m: 8e-6,
    };
    let mut rng = holorig_core::Rng::new(21);
    let pts: Vec<CghPoint> = (0..40)
        .map(|_| CghPoint {
            x_m: rng.range(-0.5e-3, 0.5e-3),
            y_m: rng.range(-0.4e-3, 0.4e-3),
            z_m: rng.range(0.002, 0.004),
            amplitude: rng.range(0.1, 1.0) as f32,
        })
        .collect();
    let pixels: Vec<(u32, u32)> = (0..300)
        .map(|k| ((k * 37 % 120) as u32, (k * 53 % 90) as u32))
        .collect();
    for model in [Model::Fresnel, Model::Spherical] {
        for zone in [Zone::Nyquist, Zone::Full] {
            let full = reference_field(&pts, &g, 520e-9, model, zone).expect("full");
            let some =
                holorig_cgh::reference_at(&pts, &g, 520e-9, model, zone, &pixels).expect("sampled");
            for (&(u, v), s) in pixels.iter().zip(&some) {
                let f = full[v as usize * 120 + u as usize];
                assert!(
                    (f - s).norm() < 1e-9,
                    "{model:?} {zone:?} ({u}, {v}): {f} vs {s}"
                );
            }
        }
    }
}
