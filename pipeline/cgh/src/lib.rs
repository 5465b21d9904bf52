//! holorig-cgh: computer-generated holograms of point clouds.
//!
//! * [`CghEngine`]: one interface to every method ([`cpu_engine`] makes the CPU ones from
//!   [`EngineSettings`]), a viewer's fields per wavelength into pooled buffers.
//! * [`FresnelCgh`]: the live pipeline's fast Fresnel point-source hologram (paper eq. 8), f32,
//!   separable, multithreaded, allocation-free after warm-up.
//! * [`IncrementalField`]: a viewer's field kept over time, updated by the points that came and
//!   went (the CGH is linear in its points), with a periodic full recompute bounding f32 drift.
//! * [`GemmCgh`]: the same field as tiled complex matrix products through the `gemm` crate.
//! * [`reference_field`] / [`reference_at`]: an f64 direct sum of the Fresnel or exact spherical model, the yardstick
//!   for the fast path and for the Fresnel approximation itself.
//! * [`encode_phase_only`] / [`PhaseLut`]: 8-bit phase-only encoding for an SLM.
//! * [`encode_amplitude`] / [`AmplitudeLut`] / [`ReferenceWave`]: amplitude holograms;
//!   [`encode_double_phase`]: double-phase (checkerboard) encoding.
//! * [`OcclusionCull`]: a splatted z-buffer that drops hidden points.
//! * [`Method`], [`Zone`], [`Cull`], [`Encoding`]: the choices, named once for rig files and
//!   command lines.
//! * [`npy`]: NumPy `.npy` output of fields and intensities.
//! * [`LayerCgh`]: layer-based hologram, depths quantised to planes, FFT convolution per plane.
//! * [`WrpCgh`]: wavefront-recording-plane hologram, short direct sum then one FFT propagation.
//! * [`Reconstructor`]: band-limited angular-spectrum propagation, to look at a hologram.
//!
//! Conventions (docs/conventions.md): the hologram plane is z = 0; pixel (u, v), u the
//! column in `0..width`, v the row in `0..height`, sits at x = (u - width/2) p, y = (v - height/2) p
//! metres (real division, so an odd size has its centre between pixels). Fields are row-major,
//! index `v * width + u`. Points lie at z > 0. Phases are reduced modulo one cycle in f64 before any
//! f32 arithmetic.

#![warn(missing_docs)]

mod auto;
mod cull;
mod encode;
mod engine;
mod fresnel;
#[cfg(feature = "gemm")]
mod gemm_cgh;
mod incremental;
mod layers;
mod method;
pub mod npy;
mod quality;
mod recon;
mod reference;
mod trig;
mod wrp;
mod zone;

pub use auto::{
    AutoChoice, AutoEngine, DEFAULT_MIN_PSNR_DB, DEFAULT_REFRESH_S, MAX_PROBE_PX, PROBE_CROPS,
    PROBE_PX, auto_candidates, measured_psnr_db,
};
pub use cull::{CullBuffers, OcclusionCull};
pub use encode::{
    AmplitudeLut, Display, PhaseLut, ReferenceWave, displayed_field, double_phase_lowpass,
    encode_amplitude, encode_double_phase, encode_phase_only, field_from_amplitude_levels,
    field_from_phase_levels,
};
pub use engine::{
    CghEngine, CpuEngines, DeviceDisplay, EngineFactory, EngineSettings, Wave, cpu_engine, per_wave,
};
pub use fresnel::FresnelCgh;
#[cfg(feature = "gemm")]
pub use gemm_cgh::{ALayout, GemmCgh, matmul};
pub use incremental::{IncrementalConfig, IncrementalField, UpdateKind, UpdateStats};
pub use layers::{LayerCgh, LayerParams, MAX_LAYERS};
pub use method::{Cull, Encoding, Method, UnknownName};
pub use quality::{psnr_db, relative_l2};
pub use recon::Reconstructor;
pub use reference::{ReferenceCgh, reference_at, reference_field};
pub use rustfft::num_complex::{Complex32, Complex64};
pub use wrp::{WrpCgh, WrpParams, WrpStep1};

/// The hologram's pixel grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HologramGeometry {
    /// Columns (u), pixels.
    pub width: u32,
    /// Rows (v), pixels.
    pub height: u32,
    /// Pixel pitch, metres (the same along x and y).
    pub pitch_m: f64,
}

impl HologramGeometry {
    /// Number of pixels, `width * height`.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// x of column `u`, metres.
    pub fn x_of(&self, u: usize) -> f64 {
        zone::coord(u, self.width, self.pitch_m)
    }

    /// y of row `v`, metres.
    pub fn y_of(&self, v: usize) -> f64 {
        zone::coord(v, self.height, self.pitch_m)
    }

    pub(crate) fn validate(&self) -> Result<(), CghError> {
        let ok = self.width > 0
            && self.height > 0
            && self.pitch_m.is_finite()
            && self.pitch_m > 0.0
            && (self.width as usize)
                .checked_mul(self.height as usize)
                .is_some();
        if ok {
            Ok(())
        } else {
            Err(CghError::BadGeometry {
                width: self.width,
                height: self.height,
                pitch_m: self.pitch_m,
            })
        }
    }
}

/// Which part of the hologram plane a point writes to (in rig files `nyquist` or `full`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Zone {
    /// Only where its chirp is representable on the grid: |dx|, |dy| <= lambda z / (2 p) for the
    /// Fresnel model, |dx| / r, |dy| / r <= lambda / (2 p) for the spherical one. Beyond that the
    /// wave aliases, so it would be wrong rather than merely faint.
    #[default]
    Nyquist,
    /// Every pixel: the paper's literal sum.
    Full,
}

/// Which wave a point emits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Model {
    /// Paraxial (Fresnel) chirp of paper eq. 8.
    #[default]
    Fresnel,
    /// Exact spherical wave `a exp(j k r) z / r` (the `z` factor gives it the Fresnel model's
    /// on-axis magnitude).
    Spherical,
}

/// One object point in the hologram frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CghPoint {
    /// x, metres.
    pub x_m: f64,
    /// y, metres.
    pub y_m: f64,
    /// Distance from the hologram plane, metres, > 0.
    pub z_m: f64,
    /// Real amplitude, >= 0 (already weighted by the obliquity of paper eq. 7).
    pub amplitude: f32,
}

/// What one [`FresnelCgh::compute`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CghStats {
    /// Points given.
    pub points: usize,
    /// Points whose zone misses the hologram entirely (they contribute nothing).
    pub skipped_outside: usize,
    /// Point-pixel pairs evaluated.
    pub point_pixels: u64,
}

/// Why a CGH call was refused. Nothing is written to the output when an error is returned.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum CghError {
    /// A coordinate or the amplitude is NaN or infinite.
    #[error(
        "point {index}: non-finite coordinate or amplitude ({x_m}, {y_m}, {z_m}) m, a = {amplitude}"
    )]
    NonFinitePoint {
        /// Index of the point in the input slice.
        index: usize,
        /// x, metres.
        x_m: f64,
        /// y, metres.
        y_m: f64,
        /// z, metres.
        z_m: f64,
        /// Amplitude.
        amplitude: f32,
    },
    /// The point is on or behind the hologram plane.
    #[error("point {index}: depth {z_m} m is not > 0")]
    NonPositiveDepth {
        /// Index of the point in the input slice.
        index: usize,
        /// z, metres.
        z_m: f64,
    },
    /// The amplitude is negative.
    #[error("point {index}: amplitude {amplitude} is negative")]
    NegativeAmplitude {
        /// Index of the point in the input slice.
        index: usize,
        /// Amplitude.
        amplitude: f32,
    },
    /// Zero size, a size whose pixel count overflows, or a pitch that is not a positive number.
    #[error("bad hologram geometry {width}x{height} at pitch {pitch_m} m")]
    BadGeometry {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// Pitch, metres.
        pitch_m: f64,
    },
    /// The wavelength is not a positive finite number.
    #[error("bad wavelength {wavelength_m} m")]
    BadWavelength {
        /// Wavelength, metres.
        wavelength_m: f64,
    },
    /// A propagation distance is not finite.
    #[error("bad propagation distance {distance_m} m")]
    BadDistance {
        /// Distance, metres.
        distance_m: f64,
    },
    /// A method parameter is out of its documented range (`name` is the field, `value` its value
    /// as f64).
    #[error("parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Name of the parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The method cannot produce the requested zone.
    #[error("{method} does not support zone {zone:?}")]
    UnsupportedZone {
        /// The method refusing it.
        method: &'static str,
        /// The zone asked for.
        zone: Zone,
    },
    /// The device computing the hologram (a GPU) failed.
    #[error("device: {0}")]
    Device(String),
    /// The method is not in this build (a cargo feature left out).
    #[error("method {method} is not in this build (built without its cargo feature)")]
    NotBuilt {
        /// The method.
        method: &'static str,
    },
    /// A buffer's length does not match the geometry (or its companion buffer).
    #[error("buffer holds {actual} elements, expected {expected}")]
    BufferSize {
        /// Required length.
        expected: usize,
        /// Given length.
        actual: usize,
    },
    /// A measured SLM phase response holds a non-finite value.
    #[error("phase response at grey level {level} is {phase_rad} rad, not a finite number")]
    BadPhaseResponse {
        /// Grey level, 0..=255.
        level: usize,
        /// The value, radians.
        phase_rad: f64,
    },
    /// An amplitude LUT's gamma is not a positive finite number.
    #[error("bad SLM gamma {gamma}")]
    BadGamma {
        /// The exponent.
        gamma: f64,
    },
    /// A reference wave's tilt is not finite.
    #[error("bad reference wave tilt ({angle_x_rad}, {angle_y_rad}) rad")]
    BadReferenceAngle {
        /// Tilt toward +x, radians.
        angle_x_rad: f64,
        /// Tilt toward +y, radians.
        angle_y_rad: f64,
    },
    /// Occlusion culling's cell size or depth tolerance is not a positive finite number.
    #[error("bad occlusion culling parameters: cell {cell_m} m, depth tolerance {tolerance_m} m")]
    BadCull {
        /// Cell side, metres.
        cell_m: f64,
        /// Depth tolerance, metres.
        tolerance_m: f64,
    },
}

pub(crate) fn check_wavelength(wavelength_m: f64) -> Result<(), CghError> {
    if wavelength_m.is_finite() && wavelength_m > 0.0 {
        Ok(())
    } else {
        Err(CghError::BadWavelength { wavelength_m })
    }
}

/// The checks every method makes before it computes a field: geometry, wavelength, points
/// and, when given, the output's size (in that order: the first failure is the one reported).
pub(crate) fn check_field_inputs(
    points: &[CghPoint],
    geom: &HologramGeometry,
    wavelength_m: f64,
    out: Option<&[Complex32]>,
) -> Result<(), CghError> {
    geom.validate()?;
    check_wavelength(wavelength_m)?;
    if let Some(out) = out {
        check_out(geom, out)?;
    }
    check_points(points)
}

/// The checks every method makes before it computes a field (geometry, wavelength, then every
/// point: finite, z > 0, amplitude >= 0, first bad index reported), for other crates' methods
/// (the GPU CGH) so that they refuse exactly what this crate refuses.
pub fn check_inputs(
    points: &[CghPoint],
    geom: &HologramGeometry,
    wavelength_m: f64,
) -> Result<(), CghError> {
    check_field_inputs(points, geom, wavelength_m, None)
}

/// The pixels a point of the Fresnel model writes to: columns `[u0, u1)` and rows `[v0, v1)` as
/// `((u0, u1), (v0, v1))`, or `None` when its zone misses the hologram. [`Zone::Nyquist`]: the
/// square of half-width `lambda z / (2 p)` around its foot, decided per pixel by the same
/// expression as [`reference_field`], so that other implementations agree on every edge pixel.
/// `wavelength_m` in metres. The point is assumed checked ([`check_inputs`]).
pub fn fresnel_zone_box(
    point: &CghPoint,
    geom: &HologramGeometry,
    wavelength_m: f64,
    zone: Zone,
) -> Option<((usize, usize), (usize, usize))> {
    let half = match zone {
        Zone::Nyquist => wavelength_m * point.z_m / (2.0 * geom.pitch_m),
        Zone::Full => f64::INFINITY,
    };
    Some((
        zone::axis_range(point.x_m, half, geom.width, geom.pitch_m)?,
        zone::axis_range(point.y_m, half, geom.height, geom.pitch_m)?,
    ))
}

/// Checks that `out` holds exactly one value per hologram pixel.
pub(crate) fn check_out(geom: &HologramGeometry, out: &[Complex32]) -> Result<(), CghError> {
    if out.len() == geom.pixels() {
        Ok(())
    } else {
        Err(CghError::BufferSize {
            expected: geom.pixels(),
            actual: out.len(),
        })
    }
}

/// Checks every point (finite, z > 0, amplitude >= 0), reporting the first bad index.
pub(crate) fn check_points(points: &[CghPoint]) -> Result<(), CghError> {
    for (index, p) in points.iter().enumerate() {
        if !(p.x_m.is_finite() && p.y_m.is_finite() && p.z_m.is_finite() && p.amplitude.is_finite())
        {
            return Err(CghError::NonFinitePoint {
                index,
                x_m: p.x_m,
                y_m: p.y_m,
                z_m: p.z_m,
                amplitude: p.amplitude,
            });
        }
        if p.z_m <= 0.0 {
            return Err(CghError::NonPositiveDepth { index, z_m: p.z_m });
        }
        if p.amplitude < 0.0 {
            return Err(CghError::NegativeAmplitude {
                index,
                amplitude: p.amplitude,
            });
        }
    }
    Ok(())
}

/// Subtracts the nearest integer: a phase in cycles reduced to [-0.5, 0.5]. A non-finite phase
/// (only reachable through overflow at absurd depths) becomes 0 rather than a NaN.
///
/// Ties go to the even integer (`round_ties_even`, which SSE4.1 and AVX do in one instruction,
/// where `round` is a library call), and it is always inlined, so that loops in functions built
/// for AVX2 vectorise; +0.5 and -0.5 cycles are the same phase.
#[inline(always)]
pub(crate) fn reduce_cycles(t: f64) -> f64 {
    if t.is_finite() {
        t - t.round_ties_even()
    } else {
        0.0
    }
}
