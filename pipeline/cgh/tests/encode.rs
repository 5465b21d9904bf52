//! SLM encodings (amplitude, double-phase), LUTs from measured responses, and NumPy output.

use holorig_cgh::npy::{write_npy_complex64, write_npy_f32};
use holorig_cgh::{
    AmplitudeLut, CghError, CghPoint, Complex32, FresnelCgh, HologramGeometry, PhaseLut,
    Reconstructor, ReferenceWave, Zone, double_phase_lowpass, encode_amplitude,
    encode_double_phase, encode_phase_only, field_from_amplitude_levels, field_from_phase_levels,
};
use std::f64::consts::{PI, TAU};

const LAMBDA: f64 = 520e-9;
const PITCH: f64 = 8e-6;

fn geom(w: u32, h: u32) -> HologramGeometry {
    HologramGeometry {
        width: w,
        height: h,
        pitch_m: PITCH,
    }
}

/// Circular distance between two phases, radians in [0, pi].
fn phase_dist(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(TAU);
    d.min(TAU - d)
}

/// Index of the brightest pixel, as (u, v).
fn argmax(img: &[f32], w: usize) -> (usize, usize) {
    let k = img
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(k, _)| k);
    (k % w, k / w)
}

/// The Fresnel field of one unit point at pixel (u, v), depth z.
fn point_field(g: &HologramGeometry, u: usize, v: usize, z: f64, zone: Zone) -> Vec<Complex32> {
    let p = CghPoint {
        x_m: g.x_of(u),
        y_m: g.y_of(v),
        z_m: z,
        amplitude: 1.0,
    };
    let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
    FresnelCgh::new()
        .compute(&[p], g, LAMBDA, zone, &mut out)
        .expect("valid point");
    out
}

// ---------------------------------------------------------------------------------------------
// Phase LUT from a measured response

#[test]
fn phase_response_of_an_ideal_slm_gives_the_linear_table() {
    let response: [f64; 256] = std::array::from_fn(|g| TAU * (g as f64 + 0.5) / 256.0);
    assert_eq!(
        PhaseLut::from_phase_response(&response),
        Ok(PhaseLut::linear())
    );
    // Offset by whole turns: the same SLM.
    let turned = response.map(|p| p - 3.0 * TAU);
    assert_eq!(
        PhaseLut::from_phase_response(&turned),
        Ok(PhaseLut::linear())
    );
    // A response that falls with grey level reverses the table.
    let falling: [f64; 256] = std::array::from_fn(|g| TAU * (255.5 - g as f64) / 256.0);
    let lut = PhaseLut::from_phase_response(&falling).expect("finite");
    for (b, &l) in lut.levels.iter().enumerate() {
        assert_eq!(l as usize, 255 - b);
    }
}

#[test]
fn nonlinear_response_shows_the_requested_phase() {
    // A liquid-crystal-like response: an offset, a gamma-shaped curve, 2.1 pi in all (so every
    // phase is reachable, some by two levels).
    let response: [f64; 256] =
        std::array::from_fn(|g| 0.4 + 2.1 * PI * (g as f64 / 255.0).powf(1.6));
    let lut = PhaseLut::from_phase_response(&response).expect("finite");
    let max_step = response
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(0.0f64, f64::max);
    // The SLM shows response[level]; encode phases across the circle and measure what it shows.
    let n = 4096;
    let field: Vec<Complex32> = (0..n)
        .map(|i| {
            let phi = TAU * i as f64 / n as f64;
            Complex32::new(phi.cos() as f32, phi.sin() as f32)
        })
        .collect();
    let mut levels = vec![0u8; n];
    encode_phase_only(&field, &lut, &mut levels).expect("sizes match");
    let mut worst = 0.0f64;
    for (i, &l) in levels.iter().enumerate() {
        let phi = TAU * i as f64 / n as f64;
        worst = worst.max(phase_dist(response[l as usize], phi));
    }
    // Half the largest step of the response plus half a phase bin, and no more.
    let bound = 0.5 * max_step + PI / 256.0 + 1e-9;
    assert!(worst <= bound, "worst {worst} rad > {bound}");
    // The naive linear table on the same SLM is far off (the offset alone is 0.4 rad).
    let mut naive = vec![0u8; n];
    encode_phase_only(&field, &PhaseLut::linear(), &mut naive).expect("sizes match");
    let naive_worst = naive
        .iter()
        .enumerate()
        .map(|(i, &l)| phase_dist(response[l as usize], TAU * i as f64 / n as f64))
        .fold(0.0f64, f64::max);
    assert!(naive_worst > 0.3, "{naive_worst}");
}

#[test]
fn short_response_saturates_at_its_nearest_end() {
    // Only 0..pi reachable: phases in (pi, 2 pi) go to level 0 or 255, whichever is nearer.
    let response: [f64; 256] = std::array::from_fn(|g| PI * g as f64 / 255.0);
    let lut = PhaseLut::from_phase_response(&response).expect("finite");
    assert_eq!(lut.levels[64], 128); // bin centre pi 64.5 / 128 is level 128.496 of the response
    assert_eq!(lut.levels[140], 255); // just past pi
    assert_eq!(lut.levels[250], 0); // just short of 2 pi
}

#[test]
fn non_finite_response_is_refused() {
    let mut response = [0.0f64; 256];
    response[17] = f64::NAN;
    assert!(matches!(
        PhaseLut::from_phase_response(&response),
        Err(CghError::BadPhaseResponse { level: 17, .. })
    ));
    response[17] = 0.0;
    response[200] = f64::INFINITY;
    assert!(matches!(
        PhaseLut::from_phase_response(&response),
        Err(CghError::BadPhaseResponse { level: 200, .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// Amplitude LUT and amplitude encoding

#[test]
fn amplitude_lut_from_gamma() {
    assert_eq!(AmplitudeLut::from_gamma(1.0), Ok(AmplitudeLut::linear()));
    let gamma = 2.2;
    let lut = AmplitudeLut::from_gamma(gamma).expect("valid gamma");
    for (b, w) in lut.levels.windows(2).enumerate() {
        assert!(w[0] <= w[1], "not monotone at bin {b}");
    }
    // The SLM's amplitude (g / 255)^gamma at the chosen level is the bin centre, to within what
    // rounding the grey level can move it.
    for (b, &l) in lut.levels.iter().enumerate() {
        let want = (b as f64 + 0.5) / 256.0;
        let shown = (f64::from(l) / 255.0).powf(gamma);
        let slope = gamma * (f64::from(l.max(1)) / 255.0).powf(gamma - 1.0) / 255.0;
        assert!(
            (shown - want).abs() <= 0.5 * slope + 1e-3,
            "bin {b}: level {l} shows {shown}, want {want}"
        );
    }
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            AmplitudeLut::from_gamma(bad),
            Err(CghError::BadGamma { .. })
        ));
    }
    let lin = AmplitudeLut::linear();
    assert!((lin.amplitude_of_level(0) - 0.5 / 256.0).abs() < 1e-12);
    assert!((lin.amplitude_of_level(255) - 255.5 / 256.0).abs() < 1e-12);
}

#[test]
fn on_axis_amplitude_is_the_normalised_real_part() {
    let g = geom(4, 1);
    // Re = -2, 0, 1, 2 (the imaginary parts must not matter on axis).
    let field = [
        Complex32::new(-2.0, 5.0),
        Complex32::new(0.0, -1.0),
        Complex32::new(1.0, 3.0),
        Complex32::new(2.0, 0.0),
    ];
    let mut out = [0u8; 4];
    encode_amplitude(
        &field,
        &ReferenceWave::OnAxis,
        &g,
        LAMBDA,
        &AmplitudeLut::linear(),
        &mut out,
    )
    .expect("valid");
    // t = (s + 2) / 4 = 0, 0.5, 0.75, 1 -> bins 0, 128, 192, 255.
    assert_eq!(out, [0, 128, 192, 255]);
    // A LUT is applied after normalising.
    let mut inverted = AmplitudeLut::linear();
    inverted.levels.reverse();
    encode_amplitude(
        &field,
        &ReferenceWave::OnAxis,
        &g,
        LAMBDA,
        &inverted,
        &mut out,
    )
    .expect("valid");
    assert_eq!(out, [255, 127, 63, 0]);
}

#[test]
fn off_axis_reference_sign_and_carrier() {
    let g = geom(64, 8);
    // A carrier of 1/(8 p): one period every 8 pixels along x.
    let angle_x_rad = (LAMBDA / (8.0 * PITCH)).asin();
    let reference = ReferenceWave::OffAxis {
        angle_x_rad,
        angle_y_rad: 0.0,
    };
    let lut = AmplitudeLut::linear();
    let mut out = vec![0u8; g.pixels()];
    // O equal to R itself: O R* = 1 everywhere, a constant, which encodes as flat mid-grey.
    let same: Vec<Complex32> = (0..g.pixels())
        .map(|k| {
            let t = TAU * g.x_of(k % 64) * angle_x_rad.sin() / LAMBDA;
            Complex32::new(t.cos() as f32, t.sin() as f32)
        })
        .collect();
    encode_amplitude(&same, &reference, &g, LAMBDA, &lut, &mut out).expect("valid");
    assert!(out.iter().all(|&l| l == 128), "{:?}", &out[..16]);
    // An on-axis plane wave O = 1: s = cos(2 pi (u - 32) / 8), fringes of period 8 pixels.
    let flat = vec![Complex32::new(1.0, 0.0); g.pixels()];
    encode_amplitude(&flat, &reference, &g, LAMBDA, &lut, &mut out).expect("valid");
    for v in 0..8 {
        for u in 0..64 {
            let s = (TAU * (u as f64 - 32.0) / 8.0).cos();
            let want = ((s + 1.0) / 2.0 * 256.0).min(255.0);
            let got = f64::from(out[v * 64 + u]);
            assert!((got - want).abs() <= 1.0, "({u}, {v}): {got} vs {want}");
        }
    }
    // The tilt along y is y's business alone.
    let reference_y = ReferenceWave::OffAxis {
        angle_x_rad: 0.0,
        angle_y_rad: angle_x_rad,
    };
    let g_t = geom(8, 64);
    let mut out_t = vec![0u8; g_t.pixels()];
    encode_amplitude(&flat, &reference_y, &g_t, LAMBDA, &lut, &mut out_t).expect("valid");
    for v in 0..64 {
        assert!(out_t[v * 8..v * 8 + 8].iter().all(|&l| l == out_t[v * 8]));
        assert!(out_t[v * 8].abs_diff(out[v]) <= 1, "row {v}");
    }
}

#[test]
fn zero_or_broken_field_gives_flat_mid_grey() {
    let g = geom(16, 16);
    let lut = AmplitudeLut::linear();
    let mut out = vec![7u8; g.pixels()];
    let zero = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let off = ReferenceWave::OffAxis {
        angle_x_rad: 0.01,
        angle_y_rad: -0.02,
    };
    encode_amplitude(&zero, &off, &g, LAMBDA, &lut, &mut out).expect("valid");
    assert!(out.iter().all(|&l| l == 128));
    // NaN and infinity count as zero, so this is zero too.
    let mut broken = zero.clone();
    broken[3] = Complex32::new(f32::NAN, 1.0);
    broken[9] = Complex32::new(f32::INFINITY, 0.0);
    out.fill(7);
    encode_amplitude(&broken, &off, &g, LAMBDA, &lut, &mut out).expect("valid");
    assert!(out.iter().all(|&l| l == 128));
    // Its reconstruction field is finite.
    let mut f = Vec::new();
    field_from_amplitude_levels(&out, &lut, &off, &g, LAMBDA, false, &mut f).expect("valid");
    assert!(f.iter().all(|c| c.re.is_finite() && c.im.is_finite()));
    assert!(f.iter().all(|c| (c.norm() - 128.5 / 256.0).abs() < 1e-6));
    // Blocking the zero order leaves nothing of a flat hologram.
    field_from_amplitude_levels(&out, &lut, &off, &g, LAMBDA, true, &mut f).expect("valid");
    assert!(f.iter().all(|c| c.norm() < 1e-9));
}

#[test]
fn amplitude_encoding_errors() {
    let g = geom(8, 8);
    let field = vec![Complex32::new(1.0, 0.0); 64];
    let lut = AmplitudeLut::linear();
    let mut out = vec![0u8; 64];
    let on = ReferenceWave::OnAxis;
    assert!(matches!(
        encode_amplitude(&field, &on, &g, LAMBDA, &lut, &mut out[..63]),
        Err(CghError::BufferSize {
            expected: 64,
            actual: 63
        })
    ));
    assert!(matches!(
        encode_amplitude(&field[..60], &on, &g, LAMBDA, &lut, &mut out),
        Err(CghError::BufferSize { .. })
    ));
    assert!(matches!(
        encode_amplitude(&field, &on, &g, f64::NAN, &lut, &mut out),
        Err(CghError::BadWavelength { .. })
    ));
    let nan_tilt = ReferenceWave::OffAxis {
        angle_x_rad: f64::NAN,
        angle_y_rad: 0.0,
    };
    assert!(matches!(
        encode_amplitude(&field, &nan_tilt, &g, LAMBDA, &lut, &mut out),
        Err(CghError::BadReferenceAngle { .. })
    ));
    assert!(matches!(
        encode_amplitude(&field, &on, &geom(0, 8), LAMBDA, &lut, &mut out),
        Err(CghError::BadGeometry { .. })
    ));
}

#[test]
fn amplitude_hologram_of_a_point_focuses_at_its_pixel() {
    let g = geom(256, 256);
    let z = 0.05;
    let (pu, pv) = (150, 100);
    let field = point_field(&g, pu, pv, z, Zone::Nyquist);
    let lut = AmplitudeLut::linear();
    let mut recon = Reconstructor::new(&g, 1);
    let mut levels = vec![0u8; g.pixels()];
    let (mut lit, mut img) = (Vec::new(), Vec::new());
    let tilt = (LAMBDA / (4.0 * PITCH)).asin();
    for reference in [
        ReferenceWave::OnAxis,
        ReferenceWave::OffAxis {
            angle_x_rad: tilt,
            angle_y_rad: 0.0,
        },
    ] {
        encode_amplitude(&field, &reference, &g, LAMBDA, &lut, &mut levels).expect("valid");
        let mut contrast = [0.0f64; 2];
        for (block, c) in [false, true].into_iter().zip(&mut contrast) {
            field_from_amplitude_levels(&levels, &lut, &reference, &g, LAMBDA, block, &mut lit)
                .expect("valid");
            recon.intensity(&lit, LAMBDA, z, &mut img).expect("valid");
            let (u, v) = argmax(&img, 256);
            assert!(
                u.abs_diff(pu) <= 1 && v.abs_diff(pv) <= 1,
                "{reference:?}, block {block}: peak at ({u}, {v})"
            );
            // Focused: the peak stands far above the mean (twin and any bias included).
            let mean = img.iter().map(|&x| f64::from(x)).sum::<f64>() / img.len() as f64;
            *c = f64::from(img[pv * 256 + pu]) / mean;
            assert!(*c > 500.0, "{reference:?}, block {block}: peak / mean {c}");
        }
        assert!(
            contrast[1] > 2.0 * contrast[0],
            "{reference:?}: blocking the zero order must raise the contrast, {contrast:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Double phase

#[test]
fn double_phase_checkerboard_layout() {
    let g = geom(6, 5);
    // One sample at the peak magnitude 2, the rest 1 at phase 0.3: normalised a = 0.5.
    let mut field = vec![Complex32::from_polar(1.0, 0.3); g.pixels()];
    field[0] = Complex32::new(2.0, 0.0);
    let lut = PhaseLut::linear();
    let mut out = vec![0u8; g.pixels()];
    encode_double_phase(&field, &g, &lut, &mut out).expect("valid");
    let bin = |t: f64| ((t.rem_euclid(TAU) / TAU * 256.0) as usize).min(255) as u8;
    let half = 0.5f64.acos();
    for v in 0..5 {
        for u in 0..6 {
            if (u, v) == (0, 0) {
                assert_eq!(out[0], 0, "a = 1: both phases are the sample's own, 0");
                continue;
            }
            let want = if (u + v) % 2 == 0 {
                bin(0.3 + half)
            } else {
                bin(0.3 - half)
            };
            assert_eq!(out[v * 6 + u], want, "({u}, {v})");
        }
    }
    // An all-zero field: +-pi/2 on the checkerboard, levels 64 and 192.
    let zero = vec![Complex32::new(0.0, 0.0); g.pixels()];
    encode_double_phase(&zero, &g, &lut, &mut out).expect("valid");
    for (k, &l) in out.iter().enumerate() {
        let (u, v) = (k % 6, k / 6);
        assert_eq!(l, if (u + v) % 2 == 0 { 64 } else { 192 });
    }
    assert!(matches!(
        encode_double_phase(&zero, &g, &lut, &mut out[..29]),
        Err(CghError::BufferSize { .. })
    ));
}

#[test]
fn double_phase_2x2_average_is_the_normalised_field() {
    let (w, h) = (128usize, 96usize);
    let g = geom(w as u32, h as u32);
    // A smooth field: Gaussian magnitude (peak 3, so normalisation matters), slow phase.
    let field: Vec<Complex32> = (0..w * h)
        .map(|k| {
            let (x, y) = ((k % w) as f64 - 60.0, (k / w) as f64 - 50.0);
            let a = 3.0 * (-(x * x + y * y) / (2.0 * 30.0 * 30.0)).exp();
            let phi = 0.002 * (x * x - 0.5 * y * y) + 0.05 * x;
            Complex32::from_polar(a as f32, phi as f32)
        })
        .collect();
    let peak = field.iter().map(|c| c.norm()).fold(0.0f32, f32::max);
    let lut = PhaseLut::linear();
    let mut levels = vec![0u8; w * h];
    encode_double_phase(&field, &g, &lut, &mut levels).expect("valid");
    let mut slm = Vec::new();
    field_from_phase_levels(&levels, &lut, &mut slm);
    let (mut num, mut den, mut single) = (0.0f64, 0.0f64, 0.0f64);
    for v in 0..h - 1 {
        for u in 0..w - 1 {
            let ks = [
                v * w + u,
                v * w + u + 1,
                (v + 1) * w + u,
                (v + 1) * w + u + 1,
            ];
            let avg_slm: Complex32 = ks.iter().map(|&k| slm[k]).sum::<Complex32>() / 4.0;
            let avg_field: Complex32 = ks.iter().map(|&k| field[k] / peak).sum::<Complex32>() / 4.0;
            num += f64::from((avg_slm - avg_field).norm_sqr());
            den += f64::from(avg_field.norm_sqr());
            // One SLM pixel alone is a unit phasor, nowhere near the field.
            single += f64::from((slm[ks[0]] - field[ks[0]] / peak).norm_sqr());
        }
    }
    let err = (num / den).sqrt();
    assert!(err < 0.03, "2x2 low-pass relative error {err}");
    assert!(
        (single / den).sqrt() > 0.5,
        "the test would not notice a plain phase map"
    );

    // The library's low-pass is, inside the frame, the mean of the four 2x2 averages around a
    // pixel, and it too gives back the normalised field.
    let mut lp = Vec::new();
    double_phase_lowpass(&slm, &g, &mut lp).expect("valid");
    let box2 = |u: usize, v: usize| -> Complex32 {
        (slm[v * w + u] + slm[v * w + u + 1] + slm[(v + 1) * w + u] + slm[(v + 1) * w + u + 1])
            / 4.0
    };
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for v in 1..h - 1 {
        for u in 1..w - 1 {
            let want = (box2(u - 1, v - 1) + box2(u, v - 1) + box2(u - 1, v) + box2(u, v)) / 4.0;
            let got = lp[v * w + u];
            assert!((got - want).norm() < 1e-5, "({u}, {v}): {got} vs {want}");
            num += f64::from((got - field[v * w + u] / peak).norm_sqr());
            den += f64::from((field[v * w + u] / peak).norm_sqr());
        }
    }
    let err = (num / den).sqrt();
    assert!(err < 0.03, "centred low-pass relative error {err}");
    assert!(matches!(
        double_phase_lowpass(&slm[1..], &g, &mut lp),
        Err(CghError::BufferSize { .. })
    ));
}

#[test]
fn double_phase_of_a_point_focuses_at_its_pixel() {
    let g = geom(256, 256);
    let (pu, pv) = (140, 110);
    // Depth at which half the Nyquist zone spans 64 pixels; a point limited to half its zone has
    // a chirp of at most 1/(4 p), within the band a 2x2 average keeps.
    let z = 256.0 * PITCH * PITCH / LAMBDA;
    let full = point_field(&g, pu, pv, z, Zone::Nyquist);
    let half = LAMBDA * z / (4.0 * PITCH);
    let field: Vec<Complex32> = full
        .iter()
        .enumerate()
        .map(|(k, &c)| {
            let (dx, dy) = (g.x_of(k % 256) - g.x_of(pu), g.y_of(k / 256) - g.y_of(pv));
            if dx.abs() <= half && dy.abs() <= half {
                c
            } else {
                Complex32::new(0.0, 0.0)
            }
        })
        .collect();
    let lut = PhaseLut::linear();
    let mut levels = vec![0u8; g.pixels()];
    encode_double_phase(&field, &g, &lut, &mut levels).expect("valid");
    let mut slm = Vec::new();
    field_from_phase_levels(&levels, &lut, &mut slm);
    let mut recon = Reconstructor::new(&g, 1);
    let (mut img, mut ideal) = (Vec::new(), Vec::new());
    recon.intensity(&slm, LAMBDA, z, &mut img).expect("valid");
    recon
        .intensity(&field, LAMBDA, z, &mut ideal)
        .expect("valid");
    let (u, v) = argmax(&img, 256);
    assert_eq!((u, v), (pu, pv));
    // Nearly all of the ideal focus survives the encoding (the field's peak is 1, so no scale).
    let k = pv * 256 + pu;
    let ratio = img[k] / ideal[k];
    assert!(ratio > 0.8, "focus {} vs ideal {}", img[k], ideal[k]);
    // The plain phase-only encoding of the same field (its magnitude thrown away) focuses less
    // cleanly: the double phase is doing something.
    let mut po = vec![0u8; g.pixels()];
    encode_phase_only(&field, &lut, &mut po).expect("valid");
    field_from_phase_levels(&po, &lut, &mut slm);
    let mut img_po = Vec::new();
    recon
        .intensity(&slm, LAMBDA, z, &mut img_po)
        .expect("valid");
    let energy = |im: &[f32]| im.iter().map(|&x| f64::from(x)).sum::<f64>();
    let frac_dp = f64::from(img[k]) / energy(&img);
    let frac_po = f64::from(img_po[k]) / energy(&img_po);
    assert!(frac_dp > 1.5 * frac_po, "{frac_dp} vs {frac_po}");
}

// ---------------------------------------------------------------------------------------------
// NumPy

#[test]
fn npy_complex64_header_is_byte_exact() {
    let data: Vec<Complex32> = (0..6)
        .map(|i| Complex32::new(i as f32, -(i as f32) * 0.5))
        .collect();
    let mut buf = Vec::new();
    write_npy_complex64(&mut buf, 2, 3, &data).expect("in memory");
    let dict = "{'descr': '<c8', 'fortran_order': False, 'shape': (2, 3), }";
    let mut want = b"\x93NUMPY\x01\x00\x76\x00".to_vec();
    want.extend_from_slice(dict.as_bytes());
    want.extend(std::iter::repeat_n(b' ', 128 - 10 - dict.len() - 1));
    want.push(b'\n');
    assert_eq!(&buf[..128], &want[..]);
    assert_eq!(buf.len(), 128 + 6 * 8);
    // Row-major, real then imaginary, little-endian.
    let at = |k: usize| f32::from_le_bytes([buf[k], buf[k + 1], buf[k + 2], buf[k + 3]]);
    assert_eq!(at(128 + 5 * 8), 5.0);
    assert_eq!(at(128 + 5 * 8 + 4), -2.5);
    assert_eq!(at(128 + 8), 1.0);
}

#[test]
fn npy_f32_header_and_size_checks() {
    let mut buf = Vec::new();
    write_npy_f32(&mut buf, 1080, 1920, &vec![0.25; 1080 * 1920]).expect("in memory");
    let text = String::from_utf8_lossy(&buf[10..128]);
    assert_eq!(
        text.trim_end(),
        "{'descr': '<f4', 'fortran_order': False, 'shape': (1080, 1920), }"
    );
    assert_eq!(buf[127], b'\n');
    assert_eq!(buf.len(), 128 + 4 * 1080 * 1920);
    assert_eq!(&buf[128..132], &0.25f32.to_le_bytes());
    let mut small = Vec::new();
    let err = write_npy_f32(&mut small, 2, 2, &[1.0; 3]).expect_err("3 values, 4 wanted");
    assert_eq!(err.kind(), std::io::ErrorKind::InvalidInput);
    assert!(small.is_empty(), "nothing written on error");
    assert!(write_npy_complex64(&mut small, 2, 2, &[Complex32::new(0.0, 0.0); 5]).is_err());
    assert!(small.is_empty());
}

/// A Python 3 that imports NumPy: `python3` on the PATH, else Debian's, which its
/// python3-numpy serves (a pyenv or venv python3 ahead on the PATH does not see it); or why
/// neither does.
fn python_with_numpy() -> Result<&'static str, String> {
    let mut why = Vec::new();
    for python in ["python3", "/usr/bin/python3"] {
        match std::process::Command::new(python)
            .args(["-c", "import numpy"])
            .output()
        {
            Ok(o) if o.status.success() => return Ok(python),
            Ok(o) => {
                let err = String::from_utf8_lossy(&o.stderr);
                let last = err.lines().last().unwrap_or("no message").to_string();
                why.push(format!("{python}: {last}"));
            }
            Err(e) => why.push(format!("{python}: {e}")),
        }
    }
    Err(why.join("; "))
}

#[test]
fn numpy_loads_what_we_write() {
    // Not skipped: a missing NumPy would otherwise pass unseen.
    let python = python_with_numpy().unwrap_or_else(|why| {
        panic!(
            "this test needs python3 with NumPy (Debian: apt-get install python3 python3-numpy; \
             scripts/test installs them): {why}"
        )
    });
    let dir = holorig_core::scratch::ScratchDir::new("npy").expect("temp dir");
    let (h, w) = (3usize, 5usize);
    let c: Vec<Complex32> = (0..h * w)
        .map(|k| Complex32::new(k as f32 * 0.5, 1.0 - k as f32))
        .collect();
    let f: Vec<f32> = (0..h * w).map(|k| (k * k) as f32 / 7.0).collect();
    let cp = dir.join("c.npy");
    let fp = dir.join("f.npy");
    write_npy_complex64(std::fs::File::create(&cp).expect("create"), h, w, &c).expect("write");
    write_npy_f32(std::fs::File::create(&fp).expect("create"), h, w, &f).expect("write");
    let script = "import sys, numpy as np\n\
        c = np.load(sys.argv[1]); f = np.load(sys.argv[2])\n\
        assert c.dtype == np.complex64 and c.shape == (3, 5), (c.dtype, c.shape)\n\
        assert f.dtype == np.float32 and f.shape == (3, 5), (f.dtype, f.shape)\n\
        k = np.arange(15).reshape(3, 5)\n\
        assert np.array_equal(c, (k * 0.5 + 1j * (1.0 - k)).astype(np.complex64)), c\n\
        assert np.allclose(f, (k * k / 7.0).astype(np.float32), rtol=0, atol=0), f\n\
        print('ok')";
    let out = std::process::Command::new(python)
        .arg("-c")
        .arg(script)
        .arg(&cp)
        .arg(&fp)
        .output()
        .expect("run python3");
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).trim() == "ok",
        "numpy check failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
