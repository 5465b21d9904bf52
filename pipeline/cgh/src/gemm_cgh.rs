//! The fast exact Fresnel CGH as complex matrix products, through the `gemm` crate.
//!
//! H(u, v) = sum_i (c_i Y_i(v)) X_i(u) is, over any tile of the hologram, the product of a thin
//! (rows x points) matrix and a (points x columns) one. The hologram is cut into square tiles;
//! each tile multiplies only the points whose zone touches it, with zeros outside each zone, so
//! the work wasted on padding is bounded by the tile size. Phases are reduced in f64 before the
//! f32 tables are built, exactly as in [`crate::FresnelCgh`].

use rayon::prelude::*;

use crate::trig::cis_cycles;
use crate::zone::{axis_range, coord};
use crate::{
    CghError, CghPoint, CghStats, Complex32, HologramGeometry, Zone, check_field_inputs,
    reduce_cycles,
};

/// Points per matrix product: bounds the gathered matrices (tile x this complex values).
const K_BLOCK: usize = 1024;

#[derive(Clone, Copy, Debug)]
struct Span {
    u0: usize,
    u1: usize,
    v0: usize,
    v1: usize,
    xoff: usize,
    yoff: usize,
}

/// Tiled-GEMM Fresnel CGH. Reusable between calls (its tables grow to the largest cloud).
#[derive(Debug)]
pub struct GemmCgh {
    tile: usize,
    spans: Vec<Span>,
    xs: Vec<Complex32>,
    ys: Vec<Complex32>,
    macs: u64,
}

impl Default for GemmCgh {
    fn default() -> Self {
        Self::new(128)
    }
}

impl GemmCgh {
    /// A CGH working on `tile` x `tile` pixel tiles (at least 16).
    pub fn new(tile: usize) -> Self {
        Self {
            tile: tile.max(16),
            spans: Vec::new(),
            xs: Vec::new(),
            ys: Vec::new(),
            macs: 0,
        }
    }

    /// Complex multiply-adds the last call performed, padding included.
    pub fn last_macs(&self) -> u64 {
        self.macs
    }

    /// The Fresnel field of `points` (paper eq. 8) into `out` (`width * height`, row-major,
    /// overwritten); same contract and result as [`crate::FresnelCgh::compute`].
    pub fn compute(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        zone: Zone,
        out: &mut [Complex32],
    ) -> Result<CghStats, CghError> {
        check_field_inputs(points, geom, wavelength_m, Some(out))?;
        let (w, h, p) = (geom.width as usize, geom.height as usize, geom.pitch_m);
        let mut stats = CghStats {
            points: points.len(),
            ..Default::default()
        };

        // Zones and table offsets.
        self.spans.clear();
        let (mut xlen, mut ylen) = (0usize, 0usize);
        let mut kept: Vec<&CghPoint> = Vec::with_capacity(points.len());
        for pt in points {
            let half = wavelength_m * pt.z_m / (2.0 * p);
            let ranges = match zone {
                Zone::Nyquist => axis_range(pt.x_m, half, geom.width, p).zip(axis_range(
                    pt.y_m,
                    half,
                    geom.height,
                    p,
                )),
                Zone::Full => Some(((0, w), (0, h))),
            };
            let Some(((u0, u1), (v0, v1))) = ranges else {
                stats.skipped_outside += 1;
                continue;
            };
            if pt.amplitude == 0.0 {
                continue;
            }
            self.spans.push(Span {
                u0,
                u1,
                v0,
                v1,
                xoff: xlen,
                yoff: ylen,
            });
            stats.point_pixels += ((u1 - u0) * (v1 - v0)) as u64;
            xlen += u1 - u0;
            ylen += v1 - v0;
            kept.push(pt);
        }
        self.xs.resize(xlen, Complex32::new(0.0, 0.0));
        self.ys.resize(ylen, Complex32::new(0.0, 0.0));
        fill_tables(
            &self.spans,
            &kept,
            geom,
            wavelength_m,
            &mut self.xs,
            &mut self.ys,
        );

        // Which points touch which tile.
        let t = self.tile;
        let (tw, th) = (w.div_ceil(t), h.div_ceil(t));
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); tw * th];
        for (i, s) in self.spans.iter().enumerate() {
            for tv in s.v0 / t..=(s.v1 - 1) / t {
                for tu in s.u0 / t..=(s.u1 - 1) / t {
                    lists[tv * tw + tu].push(i as u32);
                }
            }
        }
        self.macs = lists
            .iter()
            .enumerate()
            .map(|(k, l)| {
                let (tu, tv) = (k % tw, k / tw);
                let m = (h.min((tv + 1) * t) - tv * t) as u64;
                let n = (w.min((tu + 1) * t) - tu * t) as u64;
                m * n * l.len() as u64
            })
            .sum();

        let (spans, xs, ys) = (&self.spans, &self.xs, &self.ys);
        out.par_chunks_mut(t * w)
            .enumerate()
            .for_each(|(tv, band)| {
                let rows = band.len() / w;
                let mut a = vec![Complex32::new(0.0, 0.0); rows * K_BLOCK];
                let mut b = vec![Complex32::new(0.0, 0.0); K_BLOCK * t];
                let mut c = vec![Complex32::new(0.0, 0.0); rows * t];
                for tu in 0..tw {
                    let (u_lo, cols) = (tu * t, w.min((tu + 1) * t) - tu * t);
                    let list = &lists[tv * tw + tu];
                    c[..rows * cols].fill(Complex32::new(0.0, 0.0));
                    for (blk, chunk) in list.chunks(K_BLOCK).enumerate() {
                        let k = chunk.len();
                        // Gather: A (rows x k) is stored column by column, so each point's c_i Y_i
                        // over this band is one contiguous copy; B (k x cols) row by row, one copy of
                        // X_i each. Only the parts outside a zone are zeroed.
                        let zero = Complex32::new(0.0, 0.0);
                        for (j, &i) in chunk.iter().enumerate() {
                            let s = spans[i as usize];
                            let col = &mut a[j * rows..(j + 1) * rows];
                            let (r0, r1) =
                                (s.v0.max(tv * t) - tv * t, s.v1.min(tv * t + rows) - tv * t);
                            if r1 > r0 {
                                col[..r0].fill(zero);
                                col[r0..r1].copy_from_slice(
                                    &ys[s.yoff + r0 + tv * t - s.v0..s.yoff + r1 + tv * t - s.v0],
                                );
                                col[r1..].fill(zero);
                            } else {
                                col.fill(zero);
                            }
                            let row = &mut b[j * cols..(j + 1) * cols];
                            let (c0, c1) = (s.u0.max(u_lo), s.u1.min(u_lo + cols));
                            if c1 > c0 {
                                row[..c0 - u_lo].fill(zero);
                                row[c0 - u_lo..c1 - u_lo]
                                    .copy_from_slice(&xs[s.xoff + c0 - s.u0..s.xoff + c1 - s.u0]);
                                row[c1 - u_lo..].fill(zero);
                            } else {
                                row.fill(zero);
                            }
                        }
                        // The sizes were set up above; a mismatch here is a bug, not bad input.
                        matmul(
                            rows,
                            cols,
                            k,
                            &a[..rows * k],
                            ALayout::ColMajor,
                            &b[..k * cols],
                            &mut c[..rows * cols],
                            blk > 0,
                            1,
                        )
                        .expect("tile matrices sized for their product");
                    }
                    for r in 0..rows {
                        band[r * w + u_lo..r * w + u_lo + cols]
                            .copy_from_slice(&c[r * cols..r * cols + cols]);
                    }
                }
            });
        Ok(stats)
    }
}

/// How the left matrix of [`matmul`] is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ALayout {
    /// Row after row.
    RowMajor,
    /// Column after column.
    ColMajor,
}

/// `c = a b` (or `c += a b` when `accumulate`) for complex f32 matrices through the `gemm` crate:
/// `a` is m x k in `a_layout`, `b` is k x n and `c` m x n, both row-major. `threads` > 1 splits
/// the product over rayon's pool. Sizes that do not match are an error and nothing is written.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    a: &[Complex32],
    a_layout: ALayout,
    b: &[Complex32],
    c: &mut [Complex32],
    accumulate: bool,
    threads: usize,
) -> Result<(), CghError> {
    for (expected, actual) in [(m * k, a.len()), (k * n, b.len()), (m * n, c.len())] {
        if expected != actual {
            return Err(CghError::BufferSize { expected, actual });
        }
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            c.fill(Complex32::new(0.0, 0.0));
        }
        return Ok(());
    }
    let (a_cs, a_rs) = match a_layout {
        ALayout::RowMajor => (1, k as isize),
        ALayout::ColMajor => (m as isize, 1),
    };
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the lengths were checked against the shapes and strides above, so every element
    // the product reads or writes lies inside its slice; `c` is exclusively borrowed and distinct
    // from `a` and `b`, and all three outlive the call.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            1,
            n as isize,
            Complex32::new(1.0, 0.0),
            Complex32::new(1.0, 0.0),
            false,
            false,
            false,
            parallelism,
        );
    }
    Ok(())
}

fn fill_tables(
    spans: &[Span],
    points: &[&CghPoint],
    geom: &HologramGeometry,
    lambda: f64,
    xs: &mut [Complex32],
    ys: &mut [Complex32],
) {
    // Hand each point its own slices of the two tables, then fill them in parallel.
    let mut xr: Vec<&mut [Complex32]> = Vec::with_capacity(spans.len());
    let mut yr: Vec<&mut [Complex32]> = Vec::with_capacity(spans.len());
    let (mut xrest, mut yrest) = (xs, ys);
    for s in spans {
        let (a, b) = std::mem::take(&mut xrest).split_at_mut(s.u1 - s.u0);
        xr.push(a);
        xrest = b;
        let (a, b) = std::mem::take(&mut yrest).split_at_mut(s.v1 - s.v0);
        yr.push(a);
        yrest = b;
    }
    let p = geom.pitch_m;
    xr.into_par_iter()
        .zip(yr)
        .zip(spans)
        .zip(points)
        .for_each(|(((xrow, ycol), s), pt)| {
            let inv = 1.0 / (2.0 * lambda * pt.z_m);
            for (k, x) in xrow.iter_mut().enumerate() {
                let d = coord(s.u0 + k, geom.width, p) - pt.x_m;
                let (c, sn) = cis_cycles(reduce_cycles(d * d * inv));
                *x = Complex32::new(c as f32, sn as f32);
            }
            // c_i = a_i exp(j 2 pi frac(z / lambda)) folded into the Y column, phases summed in f64.
            let base = reduce_cycles(pt.z_m / lambda);
            for (k, y) in ycol.iter_mut().enumerate() {
                let d = coord(s.v0 + k, geom.height, p) - pt.y_m;
                let (c, sn) = cis_cycles(reduce_cycles(base + d * d * inv));
                let a = pt.amplitude as f64;
                *y = Complex32::new((a * c) as f32, (a * sn) as f32);
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{FresnelCgh, Model, reference_field};

    #[test]
    fn matmul_multiplies_in_both_layouts_and_checks_sizes() {
        let a_rows = [
            Complex32::new(1.0, 1.0),
            Complex32::new(2.0, 0.0),
            Complex32::new(0.0, 3.0),
            Complex32::new(1.0, -1.0),
        ];
        // The same 2 x 2 matrix by columns.
        let a_cols = [a_rows[0], a_rows[2], a_rows[1], a_rows[3]];
        let b = [
            Complex32::new(1.0, 0.0),
            Complex32::new(0.0, 1.0),
            Complex32::new(2.0, 0.0),
            Complex32::new(1.0, 1.0),
        ];
        let expect = [
            a_rows[0] * b[0] + a_rows[1] * b[2],
            a_rows[0] * b[1] + a_rows[1] * b[3],
            a_rows[2] * b[0] + a_rows[3] * b[2],
            a_rows[2] * b[1] + a_rows[3] * b[3],
        ];
        for (a, layout) in [(&a_rows, ALayout::RowMajor), (&a_cols, ALayout::ColMajor)] {
            let mut c = [Complex32::new(9.0, 9.0); 4];
            matmul(2, 2, 2, a, layout, &b, &mut c, false, 1).expect("sizes match");
            for (x, y) in c.iter().zip(&expect) {
                assert!((x - y).norm() < 1e-6, "{layout:?}: {x} vs {y}");
            }
            matmul(2, 2, 2, a, layout, &b, &mut c, true, 1).expect("sizes match");
            assert!((c[0] - expect[0] * 2.0).norm() < 1e-5, "accumulates");
        }
        let mut c = [Complex32::new(0.0, 0.0); 3];
        assert!(matches!(
            matmul(2, 2, 2, &a_rows, ALayout::RowMajor, &b, &mut c, false, 1),
            Err(CghError::BufferSize { .. })
        ));
    }

    #[test]
    fn matches_the_reference_and_the_row_kernel() {
        let g = HologramGeometry {
            width: 300,
            height: 200,
            pitch_m: 8e-6,
        };
        let mut rng = holorig_core::Rng::new(11);
        let pts: Vec<CghPoint> = (0..150)
            .map(|_| CghPoint {
                x_m: rng.range(-1.4e-3, 1.4e-3),
                y_m: rng.range(-0.9e-3, 0.9e-3),
                z_m: rng.range(0.01, 0.02),
                amplitude: rng.range(0.1, 1.0) as f32,
            })
            .collect();
        for zone in [Zone::Nyquist, Zone::Full] {
            let reference = reference_field(&pts, &g, 520e-9, Model::Fresnel, zone).expect("ref");
            let mut out = vec![Complex32::new(0.0, 0.0); g.pixels()];
            let mut cgh = GemmCgh::new(64);
            let stats = cgh.compute(&pts, &g, 520e-9, zone, &mut out).expect("gemm");
            let (mut num, mut den) = (0.0f64, 0.0f64);
            for (a, b) in out.iter().zip(&reference) {
                num += (a.re as f64 - b.re).powi(2) + (a.im as f64 - b.im).powi(2);
                den += b.norm_sqr();
            }
            let rel = (num / den).sqrt();
            assert!(rel < 1e-5, "{zone:?}: rel L2 {rel}");
            assert!(cgh.last_macs() >= stats.point_pixels);
            let mut row = vec![Complex32::new(0.0, 0.0); g.pixels()];
            let s2 = FresnelCgh::new()
                .compute(&pts, &g, 520e-9, zone, &mut row)
                .expect("row");
            assert_eq!(s2.point_pixels, stats.point_pixels);
        }
    }
}
