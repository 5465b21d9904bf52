//! A depth noise model that follows the Azure Kinect's published behaviour.
//!
//! Sources and what each parameter stands for:
//! - Microsoft, "Azure Kinect DK hardware specifications": systematic error < 11 mm + 0.1 % of
//!   distance, random error sigma <= 17 mm; NFOV unbinned operating range 0.5-3.86 m; pixels
//!   outside the range or with too little signal are reported as 0 (invalid).
//! - Tolgyessy, Dekan, Chovanec, Hubinsky, "Evaluation of the Azure Kinect and Its Comparison to
//!   Kinect V1 and Kinect V2", Sensors 21(2):413, 2021, and Kurillo et al., "Evaluating the
//!   Accuracy of the Azure Kinect and Kinect v2", Sensors 22(7):2469, 2022: per-pixel standard
//!   deviation of about 1-2 mm at 1-1.5 m growing roughly quadratically with distance, worse on
//!   oblique surfaces; mixed ("flying") pixels at depth edges, most of which the firmware
//!   invalidates; depth over-estimated near concave corners by multipath interference.
//! - Time-of-flight physics: random error scales with 1/sqrt(returned signal), and the returned
//!   signal of a Lambertian surface scales with cos(incidence); hence `incidence_exponent` 0.5.
//!
//! The parameters are an approximation fitted by eye to those reports, not a device model: they
//! give later stages realistic things to cope with, at realistic magnitudes.

use holorig_core::rng::Rng;
// The model's parameters describe the sensor and live beside the hardware traits, where the
// calibration's solver reads them too; this module applies them to true depth.
pub use holorig_core::noise::DepthNoise;

/// A device's constant systematic error, drawn once per camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeviceBias {
    /// Constant offset, metres.
    pub offset_m: f64,
    /// Relative scale error.
    pub scale: f64,
    /// Colour gain per channel (r, g, b) on the sRGB levels: exposure times white balance.
    pub color_gain: [f64; 3],
    /// Colour offset per channel (r, g, b), 8-bit sRGB levels.
    pub color_offset_levels: [f64; 3],
}

impl DeviceBias {
    /// No systematic error at all.
    pub const NONE: Self = Self {
        offset_m: 0.0,
        scale: 0.0,
        color_gain: [1.0; 3],
        color_offset_levels: [0.0; 3],
    };

    /// Draw the bias of camera `camera` from the rig seed.
    pub fn draw(noise: &DepthNoise, seed: u64, camera: usize) -> Self {
        let mut rng = Rng::for_stream(seed, &[camera as u64, 0xB1A5]);
        let offset_m = rng.range(-1.0, 1.0) * noise.device_bias_max_m;
        let scale = rng.range(-1.0, 1.0) * noise.device_scale_error_max;
        // Drawn after the depth terms so that adding colour left the depth bias unchanged.
        let exposure = 1.0 + rng.range(-1.0, 1.0) * 0.6 * noise.color_gain_max;
        let color_gain =
            [(); 3].map(|_| exposure * (1.0 + rng.range(-1.0, 1.0) * 0.4 * noise.color_gain_max));
        let color_offset_levels =
            [(); 3].map(|_| rng.range(-1.0, 1.0) * noise.color_offset_max_levels);
        Self {
            offset_m,
            scale,
            color_gain,
            color_offset_levels,
        }
    }
}

/// Per-pixel inputs of the noise pass: what the ray caster found.
#[derive(Clone, Copy, Debug, Default)]
pub struct TruePixel {
    /// True depth along the optical axis, metres; 0 where the ray hit nothing.
    pub z_m: f64,
    /// |cos| of the angle between the ray and the surface normal.
    pub cos_incidence: f64,
    /// Distance to the nearest concave junction, metres.
    pub concave_m: f64,
}

/// Turn true depths into a noisy `u16` millimetre image, row-major `width` x `height`.
pub fn apply(
    noise: &DepthNoise,
    bias: DeviceBias,
    truth: &[TruePixel],
    width: usize,
    rng: &mut Rng,
    out_mm: &mut [u16],
) {
    let height = truth.len() / width.max(1);
    let cos_start = noise.grazing_start_deg.to_radians().cos();
    let cos_limit = noise.grazing_limit_deg.to_radians().cos();
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            let px = truth[i];
            // Draw the same number of variates for every pixel, so a change in one pixel's
            // outcome never shifts the random stream of the others.
            let (g, r_drop, r_edge, r_mix) =
                (rng.gaussian(), rng.uniform(), rng.uniform(), rng.uniform());
            if px.z_m <= 0.0 {
                out_mm[i] = 0;
                continue;
            }
            let mut z = px.z_m;
            // Edge pixels: invalidated by the firmware's filter, or a mix of both sides.
            if noise.edge_jump_m.is_finite() {
                let mut far: Option<f64> = None;
                let nbrs = [
                    (u > 0).then(|| i - 1),
                    (u + 1 < width).then(|| i + 1),
                    (v > 0).then(|| i - width),
                    (v + 1 < height).then(|| i + width),
                ];
                for j in nbrs.into_iter().flatten() {
                    let zn = truth[j].z_m;
                    let jump = if zn > 0.0 {
                        (zn - z).abs()
                    } else {
                        f64::INFINITY
                    };
                    if jump > noise.edge_jump_m && far.is_none_or(|f| jump > (f - z).abs()) {
                        far = Some(if zn > 0.0 {
                            zn
                        } else {
                            z + 4.0 * noise.edge_jump_m
                        });
                    }
                }
                if let Some(zf) = far {
                    if r_edge < noise.edge_invalid_probability {
                        out_mm[i] = 0;
                        continue;
                    }
                    if r_edge < noise.edge_invalid_probability + noise.flying_probability {
                        z += (0.2 + 0.6 * r_mix) * (zf - z);
                    }
                }
            }
            if px.cos_incidence < cos_limit
                || (px.cos_incidence < cos_start
                    && r_drop < (cos_start - px.cos_incidence) / (cos_start - cos_limit).max(1e-12))
                || r_drop < noise.dropout_probability
            {
                out_mm[i] = 0;
                continue;
            }
            z = z * (1.0 + bias.scale) + bias.offset_m;
            if noise.multipath_bias_m > 0.0 {
                z += noise.multipath_bias_m * (-px.concave_m / noise.multipath_length_m).exp();
            }
            z += g * noise.sigma_m(z, px.cos_incidence);
            out_mm[i] = if z < noise.range_m.0 || z > noise.range_m.1 {
                0
            } else {
                (z * 1000.0).round().clamp(1.0, u16::MAX as f64) as u16
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(z: f64, n: usize) -> Vec<TruePixel> {
        vec![
            TruePixel {
                z_m: z,
                cos_incidence: 1.0,
                concave_m: 10.0
            };
            n
        ]
    }

    #[test]
    fn none_rounds_to_millimetres_and_keeps_range() {
        let noise = DepthNoise::none();
        let bias = DeviceBias::draw(&noise, 1, 0);
        let mut truth = flat(1.2344, 16);
        truth[3].z_m = 0.3; // too near
        truth[4].z_m = 0.0; // nothing hit
        let mut out = vec![7u16; 16];
        apply(&noise, bias, &truth, 4, &mut Rng::new(1), &mut out);
        assert_eq!(out[0], 1234);
        assert_eq!(out[3], 0);
        assert_eq!(out[4], 0);
    }

    #[test]
    fn kinect_sigma_grows_with_distance_and_obliquity() {
        let noise = DepthNoise {
            dropout_probability: 0.0,
            multipath_bias_m: 0.0,
            ..DepthNoise::kinect()
        };
        let bias = DeviceBias::NONE;
        let measure = |z: f64, cos: f64| {
            let truth = vec![
                TruePixel {
                    z_m: z,
                    cos_incidence: cos,
                    concave_m: 10.0
                };
                40_000
            ];
            let mut out = vec![0u16; truth.len()];
            apply(&noise, bias, &truth, 200, &mut Rng::new(5), &mut out);
            let vals: Vec<f64> = out
                .iter()
                .filter(|&&d| d > 0)
                .map(|&d| d as f64 / 1000.0)
                .collect();
            let mean = vals.iter().sum::<f64>() / vals.len() as f64;
            let var = vals.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / vals.len() as f64;
            (mean, var.sqrt())
        };
        let (m1, s1) = measure(1.0, 1.0);
        let (_, s3) = measure(3.0, 1.0);
        let (_, s1o) = measure(1.0, 0.4);
        assert!((m1 - 1.0).abs() < 1e-4, "unbiased mean {m1}");
        assert!(
            (s1 - noise.sigma_m(1.0, 1.0)).abs() < 2e-4,
            "sigma at 1 m {s1}"
        );
        assert!(s3 > 3.0 * s1, "sigma grows with distance: {s1} -> {s3}");
        assert!(s1o > 1.3 * s1, "oblique is noisier: {s1} -> {s1o}");
        assert!(s3 < 0.017, "within the published worst case");
    }

    #[test]
    fn edges_get_invalid_and_flying_pixels() {
        let noise = DepthNoise::kinect();
        let bias = DeviceBias::NONE;
        // Left half at 1 m, right half at 2 m: the two middle columns are edge pixels.
        let (w, h) = (20, 500);
        let mut truth = flat(1.0, w * h);
        for v in 0..h {
            for u in w / 2..w {
                truth[v * w + u].z_m = 2.0;
            }
        }
        let mut out = vec![0u16; w * h];
        apply(&noise, bias, &truth, w, &mut Rng::new(9), &mut out);
        let edge: Vec<u16> = (0..h).map(|v| out[v * w + w / 2 - 1]).collect();
        let invalid = edge.iter().filter(|&&d| d == 0).count();
        let flying = edge.iter().filter(|&&d| d > 1100 && d < 1900).count();
        assert!(invalid > 150 && invalid < 260, "{invalid} invalid");
        assert!(flying > 100 && flying < 200, "{flying} flying");
        let inner = (0..h).filter(|v| out[v * w + 2] == 0).count();
        assert!(inner < 10, "interior pixels stay valid: {inner}");
    }
}
