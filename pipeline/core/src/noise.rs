//! The Azure Kinect's depth noise as numbers: how its random error grows with range and
//! incidence, where pixels drop out, how edges and concave corners misbehave, how far one
//! device's offset and scale may stray. The sim draws noisy depth from it; the calibration
//! weights its corners by it. The sources behind each figure are listed in the sim's noise
//! module, which applies the model.

/// Parameters of the depth noise (metres, degrees, probabilities).
#[derive(Clone, Debug, PartialEq)]
pub struct DepthNoise {
    /// Random error sigma at zero distance, metres.
    pub sigma_base_m: f64,
    /// Quadratic growth of sigma with distance: sigma += this * z^2 (z in metres).
    pub sigma_quadratic_per_m: f64,
    /// sigma is divided by cos(incidence)^this.
    pub incidence_exponent: f64,
    /// Valid depth range, metres (outside: invalid).
    pub range_m: (f64, f64),
    /// Incidence angle where pixels start to drop out, degrees.
    pub grazing_start_deg: f64,
    /// Incidence angle beyond which every pixel is invalid, degrees.
    pub grazing_limit_deg: f64,
    /// Probability that any valid pixel drops out at random.
    pub dropout_probability: f64,
    /// Depth jump to a 4-neighbour that makes a pixel an edge pixel, metres.
    pub edge_jump_m: f64,
    /// Probability that an edge pixel is invalidated (the firmware's edge filter).
    pub edge_invalid_probability: f64,
    /// Probability that an edge pixel becomes a flying pixel (a mix of both sides).
    pub flying_probability: f64,
    /// Multipath over-estimate at a concave junction, metres.
    pub multipath_bias_m: f64,
    /// Decay length of the multipath bias away from the junction, metres.
    pub multipath_length_m: f64,
    /// Per-device constant depth offset drawn uniformly in +-this, metres.
    pub device_bias_max_m: f64,
    /// Per-device relative scale error drawn uniformly in +-this.
    pub device_scale_error_max: f64,
    /// Colour sensor noise sigma, in 8-bit levels.
    pub color_sigma_levels: f64,
    /// Per-device colour gain spread: each device's exposure gain is drawn in
    /// 1 +- 0.6 * this and its white balance per channel in 1 +- 0.4 * this, so the
    /// per-channel gain (their product) stays within about 1 +- this. Applied to the sRGB
    /// levels (the model an illumination compensation fits), dimensionless.
    pub color_gain_max: f64,
    /// Per-device colour offset per channel drawn uniformly in +-this, 8-bit sRGB levels
    /// (black level differences).
    pub color_offset_max_levels: f64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        Self::kinect()
    }
}

impl DepthNoise {
    /// The Azure Kinect-like model (NFOV unbinned).
    pub fn kinect() -> Self {
        Self {
            sigma_base_m: 0.0005,
            sigma_quadratic_per_m: 0.00075,
            incidence_exponent: 0.5,
            range_m: (0.5, 3.86),
            grazing_start_deg: 72.0,
            grazing_limit_deg: 82.0,
            dropout_probability: 0.001,
            edge_jump_m: 0.05,
            edge_invalid_probability: 0.4,
            flying_probability: 0.3,
            multipath_bias_m: 0.006,
            multipath_length_m: 0.05,
            device_bias_max_m: 0.002,
            device_scale_error_max: 0.0005,
            color_sigma_levels: 1.5,
            // Differences of a few percent up to ~15 % between devices' auto exposure and white
            // balance are what an uncompensated multi-camera rig shows at its seams.
            color_gain_max: 0.15,
            color_offset_max_levels: 4.0,
        }
    }

    /// No noise at all: only the range limits (pixels outside read 0). Depth is then the true
    /// depth rounded to whole millimetres.
    pub fn none() -> Self {
        Self {
            sigma_base_m: 0.0,
            sigma_quadratic_per_m: 0.0,
            incidence_exponent: 0.0,
            range_m: (0.5, 3.86),
            grazing_start_deg: 90.0,
            grazing_limit_deg: 90.0,
            dropout_probability: 0.0,
            edge_jump_m: f64::INFINITY,
            edge_invalid_probability: 0.0,
            flying_probability: 0.0,
            multipath_bias_m: 0.0,
            multipath_length_m: 1.0,
            device_bias_max_m: 0.0,
            device_scale_error_max: 0.0,
            color_sigma_levels: 0.0,
            color_gain_max: 0.0,
            color_offset_max_levels: 0.0,
        }
    }

    /// Sigma of the random error at depth `z_m` and incidence cosine `cos_incidence`, metres.
    pub fn sigma_m(&self, z_m: f64, cos_incidence: f64) -> f64 {
        let s = self.sigma_base_m + self.sigma_quadratic_per_m * z_m * z_m;
        if self.incidence_exponent == 0.0 {
            s
        } else {
            s / cos_incidence.max(0.05).powf(self.incidence_exponent)
        }
    }
}
