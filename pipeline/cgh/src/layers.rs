//! Layer-based hologram: depths quantised to planes, each plane convolved with its depth's Fresnel
//! kernel by FFT, the planes summed in the frequency domain (one inverse FFT per hologram).
//!
//! The kernel of a plane at depth z is the crate's own Fresnel model sampled on the pixel grid,
//! `exp(j pi (dx^2 + dy^2) / (lambda z))`, limited to the point's zone (|dx|, |dy| <= lambda z / (2 p)
//! for [`Zone::Nyquist`], every offset for [`Zone::Full`]). Using the sampled impulse response rather
//! than the analytic transfer function `exp(-j pi lambda z f^2)` is deliberate: a point on a pixel
//! centre at a plane's depth then reproduces [`crate::reference_field`] exactly (same samples, same
//! zone), in both zones, and the Nyquist zone is exactly the alias-free band (a chirp's local
//! frequency dx / (lambda z) stays <= 1 / (2 p)). The analytic transfer function over the grid's band
//! gives the same band but with diffraction-softened zone edges: about 30 % relative L2 from the model
//! for one point at 256 x 256, p = 8 um, z = 10 mm (unit test below).
//! The kernel is separable, so its 2-D spectrum is the outer product of two 1-D FFTs: per plane the
//! cost is one 2-D FFT of the plane plus one multiply-accumulate.

use rayon::prelude::*;

use crate::recon::{Plans, fft_rows_with, transpose};
use crate::trig::cis_cycles;
use crate::zone::axis_range;
use crate::{
    CghError, CghPoint, CghStats, Complex32, Complex64, HologramGeometry, Zone, check_field_inputs,
    reduce_cycles,
};

/// Largest padding factor accepted (memory grows with its square).
pub(crate) const MAX_PADDING: usize = 8;

/// Largest number of layers accepted.
pub const MAX_LAYERS: usize = 1 << 16;

/// Rows per parallel multiply-accumulate task.
const MAC_ROWS: usize = 8;

/// Settings of [`LayerCgh::compute`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerParams {
    /// Number of depth planes, 1 to [`MAX_LAYERS`]. With L >= 2 they sit at
    /// `z_min + l (z_max - z_min) / (L - 1)`, l in `0..L` (both ends of the points' depth range
    /// included); with L = 1 at the middle of the range. Each point goes to the nearest plane, so
    /// the depth error is at most `(z_max - z_min) / (2 (L - 1))`. Planes with no point cost
    /// nothing.
    pub layers: usize,
    /// Zero padding of the FFT grid along each axis, 2 to 8: the grid is at most `padding * width`
    /// by `padding * height`. 2 makes the convolution linear over the hologram (no wrap-around)
    /// for points whose nearest pixel lies inside it; each step of 1 above 2 admits points up to
    /// another half hologram beyond each edge (others are skipped, see [`LayerCgh::compute`]).
    /// With [`Zone::Nyquist`] the grid is cut to the hologram plus two zone half-widths of the
    /// deepest plane (rounded up to a size with factors 2, 3, 5) where that is smaller; then every
    /// point whose zone reaches the hologram is included, whatever the padding.
    pub padding: usize,
    /// Zone of each point at its plane's depth (see the module notes).
    pub zone: Zone,
}

impl Default for LayerParams {
    fn default() -> Self {
        Self {
            layers: 32,
            padding: 2,
            zone: Zone::Nyquist,
        }
    }
}

pub(crate) fn check_padding(padding: usize) -> Result<(), CghError> {
    if (2..=MAX_PADDING).contains(&padding) {
        Ok(())
    } else {
        Err(CghError::InvalidParameter {
            name: "padding",
            value: padding as f64,
        })
    }
}

/// A 1-D kernel along one axis of the padded grid, given by its spectrum or by its samples.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Kernel {
    /// `scale exp(j pi (o p)^2 / (lambda z))` at offset o pixels where |o p| <= `half_m`, zero
    /// elsewhere.
    Impulse {
        lambda: f64,
        z: f64,
        half_m: f64,
        scale: Complex64,
    },
    /// The Fresnel transfer function `scale exp(-j pi lambda z f^2)`, zero beyond the frequency
    /// whose impulse-response position lambda z f leaves the padded window (it would wrap).
    Transfer {
        lambda: f64,
        z: f64,
        scale: Complex64,
    },
}

/// Signed pixel indices `lo..=hi` along an axis whose offsets to every hologram pixel fit the
/// padded grid's offset window `-(n/2)..=(n-1)/2` without wrapping.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct Window {
    pub(crate) lo: i64,
    pub(crate) hi: i64,
}

impl Window {
    fn new(size: usize, n: usize) -> Self {
        Self {
            lo: size as i64 - 1 - ((n as i64 - 1) / 2),
            hi: n as i64 / 2,
        }
    }

    pub(crate) fn contains(&self, i: i64) -> bool {
        (self.lo..=self.hi).contains(&i)
    }
}

/// Grid size along an axis of `size` pixels and the window of pixels that may hold input. Without
/// a reach: `padding * size`, the window being every pixel whose offsets to the whole hologram fit
/// the grid's offset window. With kernels zero beyond offset `r`: a pixel s contributes to
/// hologram pixel u only through offset u - s or an alias u - s - k n, and for s in
/// `size - n + r ..= n - r - 1` every alias lies beyond r. `n >= size + 2 r` makes that window
/// `-r ..= size + r - 1`, i.e. every pixel whose kernel reaches the hologram at all.
fn axis_size(size: usize, padding: usize, reach: Option<usize>) -> (usize, Window) {
    let full = size * padding;
    if let Some(r) = reach {
        let n = smooth_at_least(size.saturating_add(r.saturating_mul(2)));
        if n < full {
            let (n_, s_, r_) = (n as i64, size as i64, r as i64);
            return (
                n,
                Window {
                    lo: s_ - n_ + r_,
                    hi: n_ - r_ - 1,
                },
            );
        }
    }
    (full, Window::new(size, full))
}

/// Smallest m >= n whose prime factors are 2, 3 and 5 only (fast FFT sizes).
fn smooth_at_least(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut k = m;
        for p in [2, 3, 5] {
            while k.is_multiple_of(p) {
                k /= p;
            }
        }
        if k == 1 {
            return m;
        }
        m += 1;
    }
}

/// Offset (pixels) that index `m` of an `n`-point circular grid stands for.
#[inline]
fn offset_of(m: usize, n: usize) -> i64 {
    if m <= (n - 1) / 2 {
        m as i64
    } else {
        m as i64 - n as i64
    }
}

/// Sum over planes of (plane convolved with a separable kernel), by zero-padded FFTs. Shared by
/// [`LayerCgh`] and [`crate::WrpCgh`]. Buffers and plans are kept; warm calls allocate nothing.
#[derive(Default)]
pub(crate) struct PlaneSum {
    w: usize,
    h: usize,
    pitch: f64,
    plans: Option<Plans>,
    /// The plane being added: `ny` rows of `nx`, only rows of the window ever non-zero.
    grid: Vec<Complex32>,
    /// Its spectrum, transposed: `nx` rows (one per fx) of `ny`.
    spec: Vec<Complex32>,
    /// Sum of spectra times kernels, layout of `spec`.
    acc: Vec<Complex32>,
    kx: Vec<Complex32>,
    ky: Vec<Complex32>,
    scratch: Vec<Complex32>,
    /// Which rows of `grid` the current plane wrote.
    rows: Vec<bool>,
    pub(crate) win_x: Window,
    pub(crate) win_y: Window,
}

impl PlaneSum {
    /// Sizes buffers and plans for `geom` padded `padding` times (already checked) and zeroes the
    /// sum. With `reach` (pixels per axis: every kernel is zero beyond that offset) the grid is cut
    /// to the smallest FFT-friendly size that still cannot wrap, if smaller.
    pub(crate) fn reset(
        &mut self,
        geom: &HologramGeometry,
        padding: usize,
        reach: Option<(usize, usize)>,
    ) {
        let (w, h) = (geom.width as usize, geom.height as usize);
        let (nx, win_x) = axis_size(w, padding, reach.map(|r| r.0));
        let (ny, win_y) = axis_size(h, padding, reach.map(|r| r.1));
        self.w = w;
        self.h = h;
        self.pitch = geom.pitch_m;
        if self.plans.as_ref().is_none_or(|p| p.nx != nx || p.ny != ny) {
            self.plans = Some(Plans::new(nx, ny));
        }
        let zero = Complex32::new(0.0, 0.0);
        self.grid.resize(nx * ny, zero);
        self.spec.resize(nx * ny, zero);
        self.acc.clear();
        self.acc.resize(nx * ny, zero);
        self.kx.resize(nx, zero);
        self.ky.resize(ny, zero);
        self.win_x = win_x;
        self.win_y = win_y;
        // The whole grid once, then only the written rows between planes.
        self.grid.fill(zero);
        self.rows.clear();
        self.rows.resize(ny, false);
    }

    /// Zeroes the plane (only its rows that were written).
    pub(crate) fn clear_plane(&mut self) {
        let nx = self.kx.len();
        let zero = Complex32::new(0.0, 0.0);
        for (row, used) in self.grid.chunks_mut(nx).zip(self.rows.iter_mut()) {
            if *used {
                row.fill(zero);
                *used = false;
            }
        }
    }

    /// Index into the plane of signed pixel (u, v); both must lie in their windows.
    #[inline]
    pub(crate) fn index(&self, u: i64, v: i64) -> usize {
        let nx = self.kx.len() as i64;
        let ny = self.ky.len() as i64;
        (v.rem_euclid(ny) * nx + u.rem_euclid(nx)) as usize
    }

    /// Writes `row` into the plane at signed pixels `(u0.., v)`, wrapping like the grid.
    pub(crate) fn put_row(&mut self, u0: i64, v: i64, row: &[Complex32]) {
        let nx = self.kx.len() as i64;
        let base = self.index(0, v);
        for (k, c) in row.iter().enumerate() {
            self.grid[base + (u0 + k as i64).rem_euclid(nx) as usize] = *c;
        }
        self.rows[base / nx as usize] = true;
    }

    /// Adds `value` to the plane at `index` (from [`PlaneSum::index`]).
    #[inline]
    pub(crate) fn add_at(&mut self, index: usize, value: Complex32) {
        self.grid[index] += value;
        self.rows[index / self.kx.len()] = true;
    }

    /// Sets the kernel along x (`x_axis`) or y.
    pub(crate) fn set_kernel(&mut self, x_axis: bool, kernel: Kernel) {
        let Some(plans) = self.plans.as_ref() else {
            return;
        };
        let p = self.pitch;
        let (k, fft) = if x_axis {
            (&mut self.kx, &plans.fwd_x)
        } else {
            (&mut self.ky, &plans.fwd_y)
        };
        let n = k.len();
        match kernel {
            Kernel::Impulse {
                lambda,
                z,
                half_m,
                scale,
            } => {
                let inv = 1.0 / (2.0 * lambda * z);
                for (m, o) in k.iter_mut().enumerate() {
                    let x = offset_of(m, n) as f64 * p;
                    *o = if x.abs() <= half_m {
                        let (c, s) = cis_cycles(reduce_cycles(x * x * inv));
                        to32(scale * Complex64::new(c, s))
                    } else {
                        Complex32::new(0.0, 0.0)
                    };
                }
                let need = fft.get_inplace_scratch_len();
                if self.scratch.len() < need {
                    self.scratch.resize(need, Complex32::new(0.0, 0.0));
                }
                fft.process_with_scratch(k, &mut self.scratch[..need]);
            }
            Kernel::Transfer { lambda, z, scale } => {
                // Beyond this frequency the impulse response's stationary point lambda z f lies
                // outside the padded window and would wrap around.
                let f_max = n as f64 * p / (2.0 * lambda * z.abs());
                for (m, o) in k.iter_mut().enumerate() {
                    let f = offset_of(m, n) as f64 / (n as f64 * p);
                    *o = if f.abs() <= f_max {
                        let (c, s) = cis_cycles(reduce_cycles(-0.5 * lambda * z * f * f));
                        to32(scale * Complex64::new(c, s))
                    } else {
                        Complex32::new(0.0, 0.0)
                    };
                }
            }
        }
    }

    /// Adds the current plane convolved with the current kernels to the sum.
    pub(crate) fn add_plane(&mut self) {
        let Some(plans) = self.plans.as_ref() else {
            return;
        };
        let (nx, ny) = (plans.nx, plans.ny);
        // Unwritten rows are zero and stay zero under the row FFT: a sparse layer skips most.
        fft_marked_rows(&plans.fwd_x, &mut self.grid, &self.rows, &mut self.scratch);
        transpose(&self.grid, nx, ny, &mut self.spec, ny);
        fft_rows_with(&plans.fwd_y, &mut self.spec, ny, &mut self.scratch);
        let (kx, ky) = (&self.kx, &self.ky);
        self.acc
            .par_chunks_mut(ny * MAC_ROWS)
            .zip(self.spec.par_chunks(ny * MAC_ROWS))
            .enumerate()
            .for_each(|(b, (acc, spec))| {
                for (r, (acc, spec)) in acc.chunks_mut(ny).zip(spec.chunks(ny)).enumerate() {
                    let kxr = kx[b * MAC_ROWS + r];
                    for ((a, s), k) in acc.iter_mut().zip(spec).zip(ky) {
                        *a += s * (k * kxr);
                    }
                }
            });
    }

    /// Transforms the sum back and writes the hologram's `width * height` pixels into `out`.
    pub(crate) fn finish(&mut self, out: &mut [Complex32]) {
        let Some(plans) = self.plans.as_ref() else {
            return;
        };
        let (nx, ny) = (plans.nx, plans.ny);
        let (w, h) = (self.w, self.h);
        fft_rows_with(&plans.inv_y, &mut self.acc, ny, &mut self.scratch);
        transpose(&self.acc, ny, nx, &mut self.grid[..h * nx], nx);
        fft_rows_with(
            &plans.inv_x,
            &mut self.grid[..h * nx],
            nx,
            &mut self.scratch,
        );
        let scale = 1.0 / (nx as f32 * ny as f32);
        out.par_chunks_mut(w)
            .zip(self.grid.par_chunks(nx))
            .for_each(|(o, g)| {
                for (o, g) in o.iter_mut().zip(g) {
                    let c = g * scale;
                    // Overflow to inf / NaN is only reachable with absurd amplitudes; never emit it.
                    *o = if c.re.is_finite() && c.im.is_finite() {
                        c
                    } else {
                        Complex32::new(0.0, 0.0)
                    };
                }
            });
        // The grid's first rows now hold the result, not a zero plane.
        self.grid[..h * nx].fill(Complex32::new(0.0, 0.0));
        self.rows[..h].fill(false);
    }
}

/// In-place FFT of the rows of `grid` (each `fft.len()` long) that `marked` flags, over rayon's
/// pool; `scratch` grows on first use only.
fn fft_marked_rows(
    fft: &std::sync::Arc<dyn rustfft::Fft<f32>>,
    grid: &mut [Complex32],
    marked: &[bool],
    scratch: &mut Vec<Complex32>,
) {
    let len = fft.len();
    if len == 0 {
        return;
    }
    let per = fft.get_inplace_scratch_len().max(1);
    let tasks = marked.len().div_ceil(MAC_ROWS);
    if scratch.len() < per * tasks {
        scratch.resize(per * tasks, Complex32::new(0.0, 0.0));
    }
    grid.par_chunks_mut(len * MAC_ROWS)
        .zip(marked.par_chunks(MAC_ROWS))
        .zip(scratch.par_chunks_mut(per))
        .for_each(|((rows, marks), s)| {
            for (row, &m) in rows.chunks_mut(len).zip(marks) {
                if m {
                    fft.process_with_scratch(row, s);
                }
            }
        });
}

#[inline]
pub(crate) fn to32(c: Complex64) -> Complex32 {
    Complex32::new(c.re as f32, c.im as f32)
}

/// One point placed on a plane.
#[derive(Clone, Copy, Debug)]
struct Splat {
    layer: u32,
    index: usize,
    value: Complex32,
}

/// Layer-based Fresnel CGH with reusable FFT plans and buffers.
///
/// A warm call on the same geometry, padding and no more points allocates nothing.
#[derive(Default)]
pub struct LayerCgh {
    sum: PlaneSum,
    splats: Vec<Splat>,
    depths: Vec<f64>,
}

impl std::fmt::Debug for LayerCgh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LayerCgh")
            .field("depths", &self.depths)
            .finish_non_exhaustive()
    }
}

impl LayerCgh {
    /// Empty scratch; the first call sizes it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Depths of the planes of the last successful call, metres (empty before one, or after a
    /// call with no points).
    pub fn depths(&self) -> &[f64] {
        &self.depths
    }

    /// Computes the Fresnel field of `points` (the model of [`crate::reference_field`]) into `out`
    /// (`width * height`, row-major, overwritten), `wavelength_m` in metres.
    ///
    /// Each point is moved to the nearest pixel centre and to the nearest plane (see
    /// [`LayerParams::layers`]) and keeps its own on-axis phase `exp(j 2 pi z / lambda)` (reduced in
    /// f64): a point on a pixel centre at a plane's depth is exact up to f32 rounding; otherwise
    /// the lateral snap (up to p / 2 per axis) and the depth snap are the errors.
    ///
    /// Statistics: `skipped_outside` counts points whose zone misses the hologram and points whose
    /// nearest pixel lies beyond the padded window (see [`LayerParams::padding`]); `point_pixels` is
    /// the number of point-pixel pairs the equivalent direct sum would evaluate.
    ///
    /// Errors (nothing written): bad geometry, wavelength or parameters, wrong `out` length, a
    /// point with a non-finite value, z <= 0 or a negative amplitude (first offending index).
    pub fn compute(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        params: &LayerParams,
        out: &mut [Complex32],
    ) -> Result<CghStats, CghError> {
        // One hand-over to rayon's pool per call, not one per parallel step: each hand-over from
        // outside the pool takes a slot in its injector queue, which allocates a block every 63.
        rayon::scope(|_| self.compute_in_pool(points, geom, wavelength_m, params, out))
    }

    fn compute_in_pool(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        params: &LayerParams,
        out: &mut [Complex32],
    ) -> Result<CghStats, CghError> {
        check_field_inputs(points, geom, wavelength_m, Some(out))?;
        check_padding(params.padding)?;
        if !(1..=MAX_LAYERS).contains(&params.layers) {
            return Err(CghError::InvalidParameter {
                name: "layers",
                value: params.layers as f64,
            });
        }
        check_grid(geom, params.padding)?;
        let mut stats = CghStats {
            points: points.len(),
            ..CghStats::default()
        };
        self.depths.clear();
        if points.is_empty() {
            out.fill(Complex32::new(0.0, 0.0));
            return Ok(stats);
        }
        let lambda = wavelength_m;
        let p = geom.pitch_m;
        let (z_min, z_max) = depth_range(points);
        let l_count = params.layers;
        let step = if l_count > 1 {
            (z_max - z_min) / (l_count - 1) as f64
        } else {
            0.0
        };
        self.depths.extend((0..l_count).map(|l| {
            if l_count == 1 {
                0.5 * (z_min + z_max)
            } else {
                z_min + l as f64 * step
            }
        }));

        // Nyquist kernels vanish beyond lambda z / (2 p) (deepest plane: z_max), which lets the
        // grid shrink from padding x the hologram to hologram + two zone half-widths.
        let reach = match params.zone {
            Zone::Nyquist => {
                let r = (lambda * z_max / (2.0 * p * p)).floor() + 1.0;
                // Saturating cast; a reach beyond the grid falls back to the full padding.
                let r = if r.is_finite() {
                    r as usize
                } else {
                    usize::MAX / 4
                };
                Some((r.min(usize::MAX / 4), r.min(usize::MAX / 4)))
            }
            Zone::Full => None,
        };
        self.sum.reset(geom, params.padding, reach);
        self.splats.clear();
        let (wx, wy) = (self.sum.win_x, self.sum.win_y);
        let half_w = f64::from(geom.width) / 2.0;
        let half_h = f64::from(geom.height) / 2.0;
        for pt in points {
            let layer = if step > 0.0 {
                ((pt.z_m - z_min) / step)
                    .round()
                    .clamp(0.0, (l_count - 1) as f64) as usize
            } else {
                0
            };
            let zl = self.depths[layer];
            // Saturating casts: a far-away point lands outside the window and is skipped.
            let u = (pt.x_m / p + half_w).round() as i64;
            let v = (pt.y_m / p + half_h).round() as i64;
            if !(wx.contains(u) && wy.contains(v)) {
                stats.skipped_outside += 1;
                continue;
            }
            let half = match params.zone {
                Zone::Nyquist => lambda * zl / (2.0 * p),
                Zone::Full => f64::INFINITY,
            };
            let xs = (u as f64 - half_w) * p;
            let ys = (v as f64 - half_h) * p;
            let (Some((u0, u1)), Some((v0, v1))) = (
                axis_range(xs, half, geom.width, p),
                axis_range(ys, half, geom.height, p),
            ) else {
                stats.skipped_outside += 1;
                continue;
            };
            stats.point_pixels += ((u1 - u0) * (v1 - v0)) as u64;
            let (c, s) = cis_cycles(reduce_cycles(pt.z_m / lambda));
            let a = f64::from(pt.amplitude);
            self.splats.push(Splat {
                layer: layer as u32,
                index: self.sum.index(u, v),
                value: Complex32::new((a * c) as f32, (a * s) as f32),
            });
        }
        // sort_unstable does not allocate.
        self.splats.sort_unstable_by_key(|s| s.layer);

        let mut rest = &self.splats[..];
        while let Some(first) = rest.first() {
            let layer = first.layer;
            let n = rest.partition_point(|s| s.layer == layer);
            let (group, tail) = rest.split_at(n);
            rest = tail;
            self.sum.clear_plane();
            for s in group {
                self.sum.add_at(s.index, s.value);
            }
            let z = self.depths[layer as usize];
            let half_m = match params.zone {
                Zone::Nyquist => lambda * z / (2.0 * p),
                Zone::Full => f64::INFINITY,
            };
            let k = Kernel::Impulse {
                lambda,
                z,
                half_m,
                scale: Complex64::new(1.0, 0.0),
            };
            self.sum.set_kernel(true, k);
            self.sum.set_kernel(false, k);
            self.sum.add_plane();
        }
        self.sum.finish(out);
        Ok(stats)
    }
}

/// Refuses padded grids whose element count overflows.
pub(crate) fn check_grid(geom: &HologramGeometry, padding: usize) -> Result<(), CghError> {
    let n = (geom.width as usize)
        .checked_mul(padding)
        .and_then(|nx| nx.checked_mul(geom.height as usize))
        .and_then(|n| n.checked_mul(padding));
    match n {
        Some(n) if n <= isize::MAX as usize / std::mem::size_of::<Complex32>() => Ok(()),
        _ => Err(CghError::InvalidParameter {
            name: "padding",
            value: padding as f64,
        }),
    }
}

/// Smallest and largest depth of a non-empty, checked point set.
pub(crate) fn depth_range(points: &[CghPoint]) -> (f64, f64) {
    points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.z_m), hi.max(p.z_m))
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Model, reference_field};

    /// A delta propagated with the Fresnel transfer function differs from the model's hard-edged
    /// zone by its softened edges; the sampled impulse response (what LayerCgh uses) does not.
    #[test]
    fn transfer_function_softens_the_zone_edge() {
        let g = HologramGeometry {
            width: 256,
            height: 256,
            pitch_m: 8e-6,
        };
        let (lambda, p, z) = (520e-9, 8e-6, 10e-3);
        let pt = CghPoint {
            x_m: 0.0,
            y_m: 0.0,
            z_m: z,
            amplitude: 1.0,
        };
        let r = reference_field(&[pt], &g, lambda, Model::Fresnel, Zone::Nyquist).unwrap();
        let (c, s) = cis_cycles(reduce_cycles(z / lambda));
        let on_axis = Complex64::new(c, s);
        let mut errs = Vec::new();
        for (kernel, weight) in [
            (
                Kernel::Transfer {
                    lambda,
                    z,
                    scale: Complex64::new(1.0, 0.0),
                },
                // The transfer function is the spectrum of h_z; the model is j lambda z h_z.
                Complex64::new(0.0, lambda * z / (p * p)),
            ),
            (
                Kernel::Impulse {
                    lambda,
                    z,
                    half_m: lambda * z / (2.0 * p),
                    scale: Complex64::new(1.0, 0.0),
                },
                Complex64::new(1.0, 0.0),
            ),
        ] {
            let mut sum = PlaneSum::default();
            sum.reset(&g, 2, None);
            sum.clear_plane();
            let i = sum.index(128, 128);
            sum.add_at(i, to32(on_axis * weight));
            sum.set_kernel(true, kernel);
            sum.set_kernel(false, kernel);
            sum.add_plane();
            let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
            sum.finish(&mut out);
            let (mut num, mut den) = (0.0, 0.0);
            for (a, b) in out.iter().zip(&r) {
                num += (Complex64::new(f64::from(a.re), f64::from(a.im)) - b).norm_sqr();
                den += b.norm_sqr();
            }
            errs.push((num / den).sqrt());
        }
        assert!((0.2..0.45).contains(&errs[0]), "transfer {:.3e}", errs[0]);
        assert!(errs[1] < 1e-5, "impulse {:.3e}", errs[1]);
    }
}
