//! The benchmark's own f64 yardstick, written apart from holorig-cgh (no shared zone, pixel or
//! phase code), so that an error of the library's model or zone code shows in the figures instead
//! of cancelling out.
//!
//! Conventions, restated from docs/conventions.md: pixel (u, v) of a W x H hologram of pitch p
//! sits at x = (u - W/2) p, y = (v - H/2) p metres; a point at depth z > 0 in front of it.

use holorig_cgh::{CghPoint, Complex64, HologramGeometry};
use rayon::prelude::*;

/// What the yardstick sums.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Physics {
    /// The exact spherical wave of every point at every pixel (no zone):
    /// `a (z / r) exp(j 2 pi r / lambda)`.
    Exact,
    /// The paraxial (Fresnel) chirp `a exp(j 2 pi [z / lambda + (dx^2 + dy^2) / (2 lambda z)])`,
    /// each point only where its local fringe frequency is below the pixel grid's Nyquist
    /// limit: `|dx|, |dy| <= lambda z / (2 p)` - the model and zone the CGH methods implement.
    FresnelNyquist,
    /// The exact spherical wave within its own Nyquist zone (`|dx|, |dy| <= r lambda / (2 p)`):
    /// the zone's share of the model-and-zone error.
    ExactNyquist,
}

impl Physics {
    /// Its name in the tables.
    pub fn name(self) -> &'static str {
        match self {
            Physics::Exact => "exact spherical, full zone",
            Physics::FresnelNyquist => "Fresnel, Nyquist zone",
            Physics::ExactNyquist => "exact spherical, Nyquist zone",
        }
    }
}

/// Fractional part of a number of cycles, in [0, 1).
fn frac(t: f64) -> f64 {
    t - t.floor()
}

/// The field of `points` at each of `pixels` (`(u, v)`), wavelength `lambda_m` metres, in f64.
pub fn field_at(
    points: &[CghPoint],
    geom: &HologramGeometry,
    lambda_m: f64,
    pixels: &[(u32, u32)],
    physics: Physics,
) -> Vec<Complex64> {
    let p = geom.pitch_m;
    let (cx, cy) = (0.5 * f64::from(geom.width), 0.5 * f64::from(geom.height));
    // Largest ray slope the grid samples without aliasing: sin(theta) = lambda / (2 p).
    let slope = lambda_m / (2.0 * p);
    pixels
        .par_iter()
        .map(|&(u, v)| {
            let x = (f64::from(u) - cx) * p;
            let y = (f64::from(v) - cy) * p;
            let (mut re, mut im) = (0.0f64, 0.0f64);
            for q in points {
                let (dx, dy, z) = (x - q.x_m, y - q.y_m, q.z_m);
                let a = f64::from(q.amplitude);
                let (m, cycles) = match physics {
                    Physics::FresnelNyquist => {
                        let half = slope * z;
                        if dx.abs() > half || dy.abs() > half {
                            continue;
                        }
                        // Two reductions so that neither term's integer cycles eat the f64
                        // mantissa the fraction needs.
                        let t =
                            frac(z / lambda_m) + frac((dx * dx + dy * dy) / (2.0 * lambda_m * z));
                        (a, t)
                    }
                    Physics::Exact | Physics::ExactNyquist => {
                        let r = (dx * dx + dy * dy + z * z).sqrt();
                        if physics == Physics::ExactNyquist
                            && (dx.abs() > slope * r || dy.abs() > slope * r)
                        {
                            continue;
                        }
                        (a * z / r, r / lambda_m)
                    }
                };
                let (s, c) = (std::f64::consts::TAU * frac(cycles)).sin_cos();
                re += m * c;
                im += m * s;
            }
            Complex64::new(re, im)
        })
        .collect()
}

/// Relative L2 distance of `test` from `reference` (both at the same pixels); 0 for a zero
/// reference.
pub fn rel_l2(test: &[Complex64], reference: &[Complex64]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (t, r) in test.iter().zip(reference) {
        num += (t - r).norm_sqr();
        den += r.norm_sqr();
    }
    if den > 0.0 { (num / den).sqrt() } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geom() -> HologramGeometry {
        HologramGeometry {
            width: 64,
            height: 48,
            pitch_m: 8e-6,
        }
    }

    #[test]
    fn one_point_on_axis_has_the_models_phase_and_magnitude() {
        let g = geom();
        let lambda = 520e-9;
        let z = 0.01;
        let pt = CghPoint {
            x_m: 0.0,
            y_m: 0.0,
            z_m: z,
            amplitude: 0.5,
        };
        // Pixel (32, 24) sits on the axis: r = z, the chirp term vanishes.
        let at = [(32, 24), (40, 24)];
        let fresnel = field_at(&[pt], &g, lambda, &at, Physics::FresnelNyquist);
        let exact = field_at(&[pt], &g, lambda, &at, Physics::Exact);
        let phase = std::f64::consts::TAU * frac(z / lambda);
        for f in [fresnel[0], exact[0]] {
            assert!((f.norm() - 0.5).abs() < 1e-12, "{f}");
            assert!((f.arg() - Complex64::from_polar(1.0, phase).arg()).abs() < 1e-9);
        }
        // Eight pixels off axis (64 um): the paraxial phase differs from the exact one by the
        // quartic term dx^4 / (8 z^3 lambda) cycles, tiny here.
        let dx: f64 = 8.0 * 8e-6;
        let quartic = dx.powi(4) / (8.0 * z.powi(3) * lambda);
        let d = (exact[1] / fresnel[1]).arg() / std::f64::consts::TAU;
        assert!((d + quartic).abs() < 1e-6, "{d} vs -{quartic}");
    }

    #[test]
    fn the_nyquist_zone_drops_what_the_grid_cannot_sample() {
        let g = geom();
        let lambda = 520e-9;
        // Zone half width lambda z / (2 p) = 0.325 mm at z = 10 mm: a point 1 mm to the side is
        // outside for the centre pixel, but counted by the full exact sum.
        let pt = CghPoint {
            x_m: 1e-3,
            y_m: 0.0,
            z_m: 0.01,
            amplitude: 1.0,
        };
        let at = [(32, 24)];
        assert_eq!(
            field_at(&[pt], &g, lambda, &at, Physics::FresnelNyquist)[0],
            Complex64::new(0.0, 0.0)
        );
        assert_eq!(
            field_at(&[pt], &g, lambda, &at, Physics::ExactNyquist)[0],
            Complex64::new(0.0, 0.0)
        );
        assert!(field_at(&[pt], &g, lambda, &at, Physics::Exact)[0].norm() > 0.99);
        assert_eq!(
            rel_l2(&[Complex64::new(1.0, 0.0)], &[Complex64::new(2.0, 0.0)]),
            0.5
        );
    }
}
