//! Wavefront-recording-plane (WRP) hologram (Shimobaba et al., Opt. Lett. 34, 3133, 2009).
//!
//! Step 1: every point writes its Fresnel field on a plane parallel to the hologram at
//! `z_wrp = z_min - wrp_distance_m`, just in front of the nearest point. There point i is only
//! `d_i = z_i - z_wrp` away, so its alias-free zone has half-width `lambda d_i / (2 p)`: a few
//! pixels instead of hundreds, which is the whole saving. Step 2: one FFT propagation carries the
//! plane over `z_wrp` to the hologram.
//!
//! Why it is the same model: the continuous Fresnel kernels compose,
//! `h_{z_wrp} * h_{d_i} = h_{z_i}` with `h_z = exp(j pi r^2 / (lambda z)) / (j lambda z)`. The crate's
//! model writes point i as `a_i exp(j 2 pi z_i / lambda) j lambda z_i h_{z_i}`, so on the WRP the point
//! is `a_i (z_i / d_i) exp(j 2 pi [z_i / lambda + r^2 / (2 lambda d_i)])` (the phase offset of the
//! whole distance z_i, reduced in f64, so the global phase matches the reference) and the second
//! step is the plain Fresnel transfer function `exp(-j pi lambda z_wrp f^2)`.
//!
//! The zone: on the WRP each point is limited to its own Nyquist zone at d_i (beyond it the chirp
//! would alias on the WRP's grid). A ray from the point through WRP position s reaches the hologram
//! at the same direction cosine, so the limit |s - x_i| <= lambda d_i / (2 p) is the limit
//! |x - x_i| <= lambda z_i / (2 p) on the hologram: the WRP's zone *is* the hologram's Nyquist
//! zone, and the transfer function over the grid's band (|f| <= 1 / (2 p)) adds no alias of its
//! own. The zone's edges come out softened by diffraction at the WRP's truncation (edge width roughly
//! `z_i sqrt(lambda / d_i)` on the hologram), which is the method's error against the model's
//! hard-edged zone: it shrinks as the WRP moves away from the points (d grows), while the cost of
//! step 1 grows as d^2. That is the trade-off `wrp_distance_m` sets. Measured (tests/approx.rs,
//! 256 x 256, p = 8 um, 520 nm, z in [10, 12] mm), relative L2 against the model with its Nyquist
//! zone: 0.56 at d = 0.5 mm, 0.47 at 2 mm, 0.34 at 8 mm, 0.05 with the WRP 0.01 mm from the
//! hologram (where step 1 is nearly the direct sum). A band-limited field is not worse as a
//! hologram for having soft zone edges; this figure measures distance from the model, not quality.
//!
//! [`Zone::Full`] (the paper's unlimited sum) is refused: on a grid where a point's zone is smaller
//! than the hologram its field aliases, and no band-limited propagation produces an aliased field
//! (the discrete chirps do not compose beyond their zones).

use crate::layers::{Kernel, PlaneSum, check_grid, check_padding, depth_range};
use crate::trig::cis_cycles;
use crate::{
    CghError, CghPoint, CghStats, Complex32, Complex64, FresnelCgh, HologramGeometry, Zone,
    check_field_inputs, reduce_cycles,
};

/// Step 1 of [`WrpCgh::compute_with`]: writes the Fresnel field (Nyquist zone) of the points on
/// the grid at the wavelength (metres) into the slice.
pub type WrpStep1<'a, E> =
    dyn FnMut(&[CghPoint], &HologramGeometry, f64, &mut [Complex32]) -> Result<CghStats, E> + 'a;

/// Settings of [`WrpCgh::compute`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WrpParams {
    /// Distance of the WRP in front of the nearest point, metres, > 0: the WRP is the plane
    /// `z = z_min - wrp_distance_m` (z_min the smallest point depth), which must be > 0, i.e. still
    /// in front of the hologram. Larger is more accurate (sharper zone edges) and slower (each point
    /// covers `(lambda d / p)^2 / p^2` WRP pixels, d its distance to the WRP).
    pub wrp_distance_m: f64,
    /// Zero padding of the propagation FFT along each axis, 2 to 8 (2: no wrap-around for WRP
    /// samples over the hologram; more admits points further outside it).
    pub padding: usize,
    /// Zone of the final field: only [`Zone::Nyquist`] (see the module notes); [`Zone::Full`] is
    /// refused with [`CghError::UnsupportedZone`].
    pub zone: Zone,
}

impl Default for WrpParams {
    fn default() -> Self {
        Self {
            wrp_distance_m: 2e-3,
            padding: 2,
            zone: Zone::Nyquist,
        }
    }
}

/// WRP Fresnel CGH with reusable buffers: step 1 runs on a [`FresnelCgh`], step 2 on a padded FFT.
///
/// A warm call on the same geometry, padding and no more points allocates nothing.
#[derive(Default)]
pub struct WrpCgh {
    sum: PlaneSum,
    step1: FresnelCgh,
    wrp_points: Vec<CghPoint>,
    wrp_field: Vec<Complex32>,
    z_wrp: f64,
}

impl std::fmt::Debug for WrpCgh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WrpCgh")
            .field("z_wrp", &self.z_wrp)
            .finish_non_exhaustive()
    }
}

impl WrpCgh {
    /// Empty scratch; the first call sizes it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Depth of the WRP in the last successful call with points, metres (0 before one).
    pub fn wrp_depth_m(&self) -> f64 {
        self.z_wrp
    }

    /// Computes the Fresnel field of `points` (the model of [`crate::reference_field`]) into `out`
    /// (`width * height`, row-major, overwritten), `wavelength_m` in metres, by way of a WRP.
    ///
    /// Statistics: `skipped_outside` counts points whose WRP zone misses the WRP's window (the
    /// hologram, widened by the padding); `point_pixels` counts the WRP pixels written in step 1.
    ///
    /// Errors (nothing written): bad geometry, wavelength or parameters ([`Zone::Full`]; a WRP at or behind the
    /// hologram plane is `InvalidParameter { name: "wrp_distance_m" }`), wrong `out` length, a
    /// point with a non-finite value, z <= 0 or a negative amplitude (first offending index).
    pub fn compute(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        params: &WrpParams,
        out: &mut [Complex32],
    ) -> Result<CghStats, CghError> {
        // One hand-over to rayon's pool per call, not one per parallel step: each hand-over from
        // outside the pool takes a slot in its injector queue, which allocates a block every 63.
        rayon::scope(|_| {
            let mut step1 = std::mem::take(&mut self.step1);
            let r = self.compute_with(
                points,
                geom,
                wavelength_m,
                params,
                &mut |p: &[CghPoint], g: &HologramGeometry, l: f64, o: &mut [Complex32]| {
                    step1.compute(p, g, l, Zone::Nyquist, o)
                },
                out,
            );
            self.step1 = step1;
            r
        })
    }

    /// [`WrpCgh::compute`] with step 1 (the short Fresnel sum onto the WRP) done by `step1`, e.g.
    /// on a GPU: it is given the WRP's points (depths measured from the WRP, amplitudes scaled),
    /// the WRP's grid and the wavelength, and must write their Fresnel field with its Nyquist zone
    /// (the model of [`crate::reference_field`]) into the slice, row-major, overwritten. Its
    /// statistics are returned as the call's. Step 2 (the FFT propagation) runs here, on the CPU.
    /// Errors: those of [`WrpCgh::compute`], and whatever `step1` returns.
    pub fn compute_with<E: From<CghError>>(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        params: &WrpParams,
        step1: &mut WrpStep1<'_, E>,
        out: &mut [Complex32],
    ) -> Result<CghStats, E> {
        check_field_inputs(points, geom, wavelength_m, Some(out))?;
        check_padding(params.padding)?;
        check_grid(geom, params.padding)?;
        if params.zone != Zone::Nyquist {
            return Err(CghError::UnsupportedZone {
                method: "WrpCgh",
                zone: params.zone,
            }
            .into());
        }
        let bad_distance = CghError::InvalidParameter {
            name: "wrp_distance_m",
            value: params.wrp_distance_m,
        };
        if !(params.wrp_distance_m.is_finite() && params.wrp_distance_m > 0.0) {
            return Err(bad_distance.into());
        }
        if points.is_empty() {
            out.fill(Complex32::new(0.0, 0.0));
            return Ok(CghStats::default());
        }
        let (z_min, _) = depth_range(points);
        let z_wrp = z_min - params.wrp_distance_m;
        // Both terms are finite here, so this is the whole check.
        if z_wrp <= 0.0 {
            return Err(bad_distance.into());
        }
        let lambda = wavelength_m;
        let p = geom.pitch_m;

        // The WRP's pixels: the window of the padded grid, centred on the hologram so that a
        // FresnelCgh of that size has the same pixel lattice (x = (u - W/2) p).
        self.sum.reset(geom, params.padding, None);
        let (wx, wy) = (self.sum.win_x, self.sum.win_y);
        let side = |n: u32, lo: i64| u32::try_from(i64::from(n) - 2 * lo).ok();
        let (Some(width), Some(height)) = (side(geom.width, wx.lo), side(geom.height, wy.lo))
        else {
            return Err(CghError::InvalidParameter {
                name: "padding",
                value: params.padding as f64,
            }
            .into());
        };
        let wrp_geom = HologramGeometry {
            width,
            height,
            pitch_m: p,
        };

        // Step 1. FresnelCgh adds the phase d_i / lambda; the rest of z_i / lambda, z_wrp / lambda,
        // is common to all points and goes into the transfer function.
        self.wrp_points.clear();
        for pt in points {
            let d = pt.z_m - z_wrp;
            let amplitude = (f64::from(pt.amplitude) * pt.z_m / d) as f32;
            if !amplitude.is_finite() {
                return Err(bad_distance.into());
            }
            self.wrp_points.push(CghPoint {
                z_m: d,
                amplitude,
                ..*pt
            });
        }
        self.wrp_field
            .resize(wrp_geom.pixels(), Complex32::new(0.0, 0.0));
        let s1 = step1(&self.wrp_points, &wrp_geom, lambda, &mut self.wrp_field)?;
        self.sum.clear_plane();
        let ww = wrp_geom.width as usize;
        for (r, row) in self.wrp_field.chunks(ww).enumerate() {
            self.sum.put_row(wx.lo, wy.lo + r as i64, row);
        }

        // Step 2.
        let (c, s) = cis_cycles(reduce_cycles(z_wrp / lambda));
        let kx = Kernel::Transfer {
            lambda,
            z: z_wrp,
            scale: Complex64::new(c, s),
        };
        let ky = Kernel::Transfer {
            lambda,
            z: z_wrp,
            scale: Complex64::new(1.0, 0.0),
        };
        self.sum.set_kernel(true, kx);
        self.sum.set_kernel(false, ky);
        self.sum.add_plane();
        self.sum.finish(out);
        self.z_wrp = z_wrp;
        Ok(CghStats {
            points: points.len(),
            skipped_outside: s1.skipped_outside,
            point_pixels: s1.point_pixels,
        })
    }
}
