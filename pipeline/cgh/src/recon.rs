//! Numerical reconstruction: band-limited angular-spectrum propagation (Matsushima & Shimobaba,
//! Opt. Express 17, 19662, 2009).

use std::sync::Arc;

use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};

use crate::{CghError, Complex32, HologramGeometry, check_wavelength, reduce_cycles};

/// Rows per parallel FFT / transpose task.
const ROWS_PER_TASK: usize = 16;

/// Forward and inverse FFT plans along both axes of an `nx` x `ny` grid.
pub(crate) struct Plans {
    pub(crate) nx: usize,
    pub(crate) ny: usize,
    pub(crate) fwd_x: Arc<dyn Fft<f32>>,
    pub(crate) inv_x: Arc<dyn Fft<f32>>,
    pub(crate) fwd_y: Arc<dyn Fft<f32>>,
    pub(crate) inv_y: Arc<dyn Fft<f32>>,
}

impl Plans {
    /// Plans (allocates) for an `nx` x `ny` grid.
    pub(crate) fn new(nx: usize, ny: usize) -> Self {
        let mut planner = FftPlanner::new();
        Self {
            nx,
            ny,
            fwd_x: planner.plan_fft_forward(nx),
            inv_x: planner.plan_fft_inverse(nx),
            fwd_y: planner.plan_fft_forward(ny),
            inv_y: planner.plan_fft_inverse(ny),
        }
    }
}

/// Propagates hologram-plane fields to planes toward the object (z > 0) and takes intensities.
///
/// The field is zero-padded to `padding` times its size (2 gives a linear convolution) and
/// propagated with the angular-spectrum transfer function, band-limited so that the sampled
/// transfer function does not alias. A point at depth z focuses to a spot at its (x, y) at
/// distance z. FFT plans and buffers are made once and reused.
pub struct Reconstructor {
    geom: HologramGeometry,
    padding: usize,
    plans: Option<Plans>,
    /// Padded field, row-major, `ny` rows of `nx`.
    grid: Vec<Complex32>,
    /// Spectrum, transposed: `nx` rows (one per fx) of `ny`.
    spec: Vec<Complex32>,
    /// Spectrum times transfer function, same layout as `spec`.
    work: Vec<Complex32>,
    /// Cropped complex result of the last propagation.
    field: Vec<Complex32>,
}

impl std::fmt::Debug for Reconstructor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reconstructor")
            .field("geom", &self.geom)
            .field("padding", &self.padding)
            .finish_non_exhaustive()
    }
}

impl Reconstructor {
    /// A reconstructor for holograms of `geom`, zero-padded `padding` times (0 is taken as 1, no
    /// padding, i.e. circular convolution). The geometry is checked on use.
    pub fn new(geom: &HologramGeometry, padding: usize) -> Self {
        Self {
            geom: *geom,
            padding: padding.max(1),
            plans: None,
            grid: Vec::new(),
            spec: Vec::new(),
            work: Vec::new(),
            field: Vec::new(),
        }
    }

    /// The geometry this reconstructor was made for.
    pub fn geometry(&self) -> &HologramGeometry {
        &self.geom
    }

    /// Complex field at `distance_m` (metres, toward the object; negative goes the other way)
    /// into `out` (cleared, `width * height`, row-major, cropped to the hologram). `field` must be
    /// `width * height`; non-finite samples are taken as zero.
    pub fn propagate(
        &mut self,
        field: &[Complex32],
        wavelength_m: f64,
        distance_m: f64,
        out: &mut Vec<Complex32>,
    ) -> Result<(), CghError> {
        self.prepare(field, wavelength_m, &[distance_m])?;
        self.apply(wavelength_m, distance_m);
        out.clear();
        out.extend_from_slice(&self.field);
        Ok(())
    }

    /// Intensity |U|^2 at `distance_m` (metres, toward the object) into `out` (cleared,
    /// `width * height`, row-major). See [`Reconstructor::propagate`].
    pub fn intensity(
        &mut self,
        field: &[Complex32],
        wavelength_m: f64,
        distance_m: f64,
        out: &mut Vec<f32>,
    ) -> Result<(), CghError> {
        self.prepare(field, wavelength_m, &[distance_m])?;
        self.apply(wavelength_m, distance_m);
        out.clear();
        out.extend(self.field.iter().map(|c| c.norm_sqr()));
        Ok(())
    }

    /// Focal stack: the intensity at each of `distances_m` (metres, toward the object), one image
    /// per distance in `out` (resized to `distances_m.len()`). The spectrum is computed once.
    pub fn focal_stack(
        &mut self,
        field: &[Complex32],
        wavelength_m: f64,
        distances_m: &[f64],
        out: &mut Vec<Vec<f32>>,
    ) -> Result<(), CghError> {
        self.prepare(field, wavelength_m, distances_m)?;
        out.resize_with(distances_m.len(), Vec::new);
        for (&d, img) in distances_m.iter().zip(out.iter_mut()) {
            self.apply(wavelength_m, d);
            img.clear();
            img.extend(self.field.iter().map(|c| c.norm_sqr()));
        }
        Ok(())
    }

    /// Checks the inputs, plans on first use and leaves the field's spectrum in `spec`.
    fn prepare(
        &mut self,
        field: &[Complex32],
        wavelength_m: f64,
        distances_m: &[f64],
    ) -> Result<(), CghError> {
        self.geom.validate()?;
        check_wavelength(wavelength_m)?;
        if let Some(&distance_m) = distances_m.iter().find(|d| !d.is_finite()) {
            return Err(CghError::BadDistance { distance_m });
        }
        let (w, h) = (self.geom.width as usize, self.geom.height as usize);
        if field.len() != w * h {
            return Err(CghError::BufferSize {
                expected: w * h,
                actual: field.len(),
            });
        }
        let nx = w * self.padding;
        let ny = h * self.padding;
        if self.plans.as_ref().is_none_or(|p| p.nx != nx || p.ny != ny) {
            self.plans = Some(Plans::new(nx, ny));
        }
        let Some(plans) = self.plans.as_ref() else {
            return Ok(());
        };
        let zero = Complex32::new(0.0, 0.0);
        self.grid.clear();
        self.grid.resize(nx * ny, zero);
        for (dst, src) in self.grid.chunks_mut(nx).zip(field.chunks(w)) {
            for (d, s) in dst.iter_mut().zip(src) {
                if s.re.is_finite() && s.im.is_finite() {
                    *d = *s;
                }
            }
        }
        // Rows below h are zero and stay zero under the row FFT.
        fft_rows(&plans.fwd_x, &mut self.grid[..h * nx], nx);
        self.spec.resize(nx * ny, zero);
        transpose(&self.grid, nx, h, &mut self.spec, ny);
        fft_rows(&plans.fwd_y, &mut self.spec, ny);
        Ok(())
    }

    /// Multiplies `spec` by the transfer function for `distance_m` and transforms back into
    /// `field`.
    fn apply(&mut self, wavelength_m: f64, distance_m: f64) {
        let Some(plans) = self.plans.as_ref() else {
            return;
        };
        let (nx, ny) = (plans.nx, plans.ny);
        let (w, h) = (self.geom.width as usize, self.geom.height as usize);
        let p = self.geom.pitch_m;
        let lambda = wavelength_m;
        let d = distance_m;
        // Band limit (Matsushima 2009, eq. 13): beyond it the transfer function's local frequency
        // exceeds what the padded window samples.
        let limit = |n: usize| {
            let l = n as f64 * p;
            1.0 / (lambda * ((2.0 * d / l).powi(2) + 1.0).sqrt())
        };
        let (lim_x, lim_y) = (limit(nx), limit(ny));
        let freq = |k: usize, n: usize| {
            let s = if k < n.div_ceil(2) {
                k as f64
            } else {
                k as f64 - n as f64
            };
            s / (n as f64 * p)
        };
        let d_cycles = d / lambda;
        self.work.resize(nx * ny, Complex32::new(0.0, 0.0));
        self.work
            .par_chunks_mut(ny)
            .zip(self.spec.par_chunks(ny))
            .enumerate()
            .for_each(|(kx, (dst, src))| {
                let fx = freq(kx, nx);
                for (ky, (o, s)) in dst.iter_mut().zip(src).enumerate() {
                    let fy = freq(ky, ny);
                    let q = lambda * lambda * (fx * fx + fy * fy);
                    if fx.abs() >= lim_x || fy.abs() >= lim_y || q >= 1.0 {
                        *o = Complex32::new(0.0, 0.0);
                        continue;
                    }
                    // Toward the object means against the recorded wave: the conjugate of the
                    // forward transfer exp(j 2 pi d sqrt(1/lambda^2 - f^2)). The constant
                    // exp(-j 2 pi d / lambda) is dropped (a global phase), leaving
                    // d/lambda (1 - sqrt(1 - q)) = d/lambda q / (1 + sqrt(1 - q)), which has no
                    // cancellation.
                    let t = reduce_cycles(d_cycles * q / (1.0 + (1.0 - q).sqrt()));
                    let (si, co) = (std::f64::consts::TAU * t).sin_cos();
                    *o = s * Complex32::new(co as f32, si as f32);
                }
            });
        fft_rows(&plans.inv_y, &mut self.work, ny);
        transpose(&self.work, ny, nx, &mut self.grid[..h * nx], nx);
        fft_rows(&plans.inv_x, &mut self.grid[..h * nx], nx);
        let scale = 1.0 / (nx as f32 * ny as f32);
        self.field.clear();
        for row in self.grid.chunks(nx).take(h) {
            self.field.extend(row[..w].iter().map(|c| c * scale));
        }
    }
}

/// In-place FFT of each `len`-long row of `buf`, rows spread over rayon's pool.
fn fft_rows(fft: &Arc<dyn Fft<f32>>, buf: &mut [Complex32], len: usize) {
    let mut scratch = Vec::new();
    fft_rows_with(fft, buf, len, &mut scratch);
}

/// [`fft_rows`] with caller-owned scratch, grown on first use only: one FFT scratch per task of
/// [`ROWS_PER_TASK`] rows, so that a warm call allocates nothing.
pub(crate) fn fft_rows_with(
    fft: &Arc<dyn Fft<f32>>,
    buf: &mut [Complex32],
    len: usize,
    scratch: &mut Vec<Complex32>,
) {
    if len == 0 || buf.is_empty() {
        return;
    }
    // At least one element: chunks of length zero are not allowed.
    let per = fft.get_inplace_scratch_len().max(1);
    let tasks = buf.len().div_ceil(len * ROWS_PER_TASK);
    if scratch.len() < per * tasks {
        scratch.resize(per * tasks, Complex32::new(0.0, 0.0));
    }
    buf.par_chunks_mut(len * ROWS_PER_TASK)
        .zip(scratch.par_chunks_mut(per))
        .for_each(|(rows, s)| fft.process_with_scratch(rows, s));
}

/// `dst` row r (of `dst_cols`) becomes column r of `src` (rows of `src_cols`): element c is
/// `src[c * src_cols + r]` for `c < src_rows`, zero beyond.
pub(crate) fn transpose(
    src: &[Complex32],
    src_cols: usize,
    src_rows: usize,
    dst: &mut [Complex32],
    dst_cols: usize,
) {
    if dst_cols == 0 {
        return;
    }
    dst.par_chunks_mut(dst_cols * ROWS_PER_TASK)
        .enumerate()
        .for_each(|(b, chunk)| {
            let r0 = b * ROWS_PER_TASK;
            let rows = chunk.len() / dst_cols;
            // Walk src row by row so that each read of ROWS_PER_TASK neighbours is contiguous.
            for c in 0..dst_cols {
                if c < src_rows {
                    let s = &src[c * src_cols + r0..c * src_cols + r0 + rows];
                    for (j, v) in s.iter().enumerate() {
                        chunk[j * dst_cols + c] = *v;
                    }
                } else {
                    for j in 0..rows {
                        chunk[j * dst_cols + c] = Complex32::new(0.0, 0.0);
                    }
                }
            }
        });
}
