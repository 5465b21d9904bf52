//! The live pipeline's Fresnel hologram: separable, f32, multithreaded, allocation-free when warm.
//!
//! H(u, v) = sum_i c_i X_i(u) Y_i(v), with c_i = a_i exp(j 2 pi frac(z_i / lambda)),
//! X_i(u) = exp(j pi (x_u - x_i)^2 / (lambda z_i)) and Y_i likewise. Per point we tabulate X_i over
//! its zone's columns and c_i Y_i over its zone's rows (phases reduced in f64, stored as f32), then
//! every hologram row is a sum of scaled X segments: a complex AXPY per (point, row), which
//! vectorises. Rows are processed in blocks so that one point's X segment, loaded once into L1,
//! serves every row of the block.

use rayon::prelude::*;

use crate::trig::cis_cycles;
use crate::zone::{axis_range, coord};
use crate::{
    CghError, CghPoint, CghStats, Complex32, HologramGeometry, Zone, check_field_inputs,
    reduce_cycles,
};

/// Rows per parallel task. The block's accumulators (2 x 4 bytes x width x rows) stay in L2 and each
/// X segment is reused this many times from L1.
const BLOCK_ROWS: usize = 32;

/// Points per leaf of the parallel table fill.
const FILL_LEAF: usize = 64;

/// A point reduced to what the row sweep needs.
#[derive(Clone, Copy, Debug)]
struct Prep {
    /// Zone rows `[v0, v1)`.
    v0: usize,
    v1: usize,
    /// Zone columns `[u0, u0 + uw)`.
    u0: usize,
    uw: usize,
    /// Offsets of this point's X and Y tables.
    xoff: usize,
    yoff: usize,
    x: f64,
    y: f64,
    z: f64,
    a: f32,
}

/// Fast Fresnel CGH with reusable scratch.
///
/// A call with no more points (and no larger zones) than an earlier one on the same geometry
/// allocates nothing; rayon's global pool does the work.
#[derive(Debug, Default)]
pub struct FresnelCgh {
    preps: Vec<Prep>,
    x_re: Vec<f32>,
    x_im: Vec<f32>,
    y_re: Vec<f32>,
    y_im: Vec<f32>,
    /// Per row block, its re accumulators then its im accumulators.
    acc: Vec<f32>,
}

/// Constants of one call, shared by the table fill.
struct Ctx {
    w: u32,
    h: u32,
    pitch: f64,
    lambda: f64,
}

impl FresnelCgh {
    /// Empty scratch; the first call sizes it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Computes the Fresnel field of `points` (paper eq. 8, in f32) into `out`, which must hold
    /// `width * height` values; it is overwritten, row-major. `wavelength_m` in metres. With
    /// [`Zone::Nyquist`] each point covers only its square alias-free zone of half-width
    /// `lambda z / (2 p)`; with [`Zone::Full`], every pixel.
    ///
    /// Errors (nothing written): bad geometry or wavelength, wrong `out` length, a point with a
    /// non-finite value, z <= 0 or a negative amplitude (first offending index).
    pub fn compute(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        zone: Zone,
        out: &mut [Complex32],
    ) -> Result<CghStats, CghError> {
        self.run(points, geom, wavelength_m, zone, Write::Set, out)
    }

    /// Like [`FresnelCgh::compute`], but adds the points' field to `out` (`subtract` false) or
    /// subtracts it (`subtract` true) instead of overwriting: the CGH is linear in its points,
    /// so a field can be updated by the points that came and went. The same arithmetic as
    /// `compute`, so a point added then subtracted cancels up to one f32 rounding per pixel.
    pub fn accumulate(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        zone: Zone,
        subtract: bool,
        out: &mut [Complex32],
    ) -> Result<CghStats, CghError> {
        let write = if subtract { Write::Sub } else { Write::Add };
        self.run(points, geom, wavelength_m, zone, write, out)
    }

    fn run(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        zone: Zone,
        write: Write,
        out: &mut [Complex32],
    ) -> Result<CghStats, CghError> {
        check_field_inputs(points, geom, wavelength_m, Some(out))?;
        let ctx = Ctx {
            w: geom.width,
            h: geom.height,
            pitch: geom.pitch_m,
            lambda: wavelength_m,
        };
        let w = geom.width as usize;
        let h = geom.height as usize;

        // Zones.
        let mut stats = CghStats {
            points: points.len(),
            ..CghStats::default()
        };
        self.preps.clear();
        for pt in points {
            let half = match zone {
                Zone::Nyquist => ctx.lambda * pt.z_m / (2.0 * ctx.pitch),
                Zone::Full => f64::INFINITY,
            };
            let (Some((u0, u1)), Some((v0, v1))) = (
                axis_range(pt.x_m, half, ctx.w, ctx.pitch),
                axis_range(pt.y_m, half, ctx.h, ctx.pitch),
            ) else {
                stats.skipped_outside += 1;
                continue;
            };
            stats.point_pixels += ((u1 - u0) * (v1 - v0)) as u64;
            self.preps.push(Prep {
                v0,
                v1,
                u0,
                uw: u1 - u0,
                xoff: 0,
                yoff: 0,
                x: pt.x_m,
                y: pt.y_m,
                z: pt.z_m,
                a: pt.amplitude,
            });
        }
        // Sorted by first row, the points active in a row block are a prefix (minus those that
        // already ended), found by binary search. sort_unstable does not allocate.
        self.preps.sort_unstable_by_key(|p| p.v0);
        let (mut nx, mut ny) = (0usize, 0usize);
        for p in &mut self.preps {
            p.xoff = nx;
            p.yoff = ny;
            nx += p.uw;
            ny += p.v1 - p.v0;
        }
        // resize within capacity does not allocate; stale values are overwritten by the fill.
        self.x_re.resize(nx, 0.0);
        self.x_im.resize(nx, 0.0);
        self.y_re.resize(ny, 0.0);
        self.y_im.resize(ny, 0.0);
        fill_tables(
            &self.preps,
            &mut self.x_re,
            &mut self.x_im,
            &mut self.y_re,
            &mut self.y_im,
            &ctx,
        );

        self.acc.resize(2 * w * h, 0.0);
        let preps = &self.preps[..];
        let tables = Tables {
            x_re: &self.x_re,
            x_im: &self.x_im,
            y_re: &self.y_re,
            y_im: &self.y_im,
        };
        self.acc
            .par_chunks_mut(2 * w * BLOCK_ROWS)
            .zip(out.par_chunks_mut(w * BLOCK_ROWS))
            .enumerate()
            .for_each(|(b, (acc, out))| {
                let (re, im) = acc.split_at_mut(acc.len() / 2);
                let r0 = b * BLOCK_ROWS;
                let r1 = r0 + out.len() / w;
                run_block(preps, &tables, w, r0, r1, re, im);
                let pairs = out.iter_mut().zip(re.iter()).zip(im.iter());
                match write {
                    Write::Set => pairs.for_each(|((o, &r), &i)| *o = Complex32::new(r, i)),
                    Write::Add => pairs.for_each(|((o, &r), &i)| *o += Complex32::new(r, i)),
                    Write::Sub => pairs.for_each(|((o, &r), &i)| *o -= Complex32::new(r, i)),
                }
            });
        Ok(stats)
    }
}

/// How a call's field meets the output buffer.
#[derive(Clone, Copy)]
enum Write {
    Set,
    Add,
    Sub,
}

/// Borrowed per-point tables.
struct Tables<'a> {
    x_re: &'a [f32],
    x_im: &'a [f32],
    y_re: &'a [f32],
    y_im: &'a [f32],
}

/// Accumulates rows `[r0, r1)` into `re`/`im` (row-major, width `w`, row `r0` first).
fn run_block(
    preps: &[Prep],
    t: &Tables<'_>,
    w: usize,
    r0: usize,
    r1: usize,
    re: &mut [f32],
    im: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features the function was compiled for (checked above).
            unsafe { run_block_avx2(preps, t, w, r0, r1, re, im) };
            return;
        }
    }
    run_block_generic(preps, t, w, r0, r1, re, im);
}

/// [`run_block_generic`] compiled for AVX2 + FMA (8-lane f32), chosen at run time.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_block_avx2(
    preps: &[Prep],
    t: &Tables<'_>,
    w: usize,
    r0: usize,
    r1: usize,
    re: &mut [f32],
    im: &mut [f32],
) {
    run_block_generic(preps, t, w, r0, r1, re, im);
}

#[inline(always)]
fn run_block_generic(
    preps: &[Prep],
    t: &Tables<'_>,
    w: usize,
    r0: usize,
    r1: usize,
    re: &mut [f32],
    im: &mut [f32],
) {
    re.fill(0.0);
    im.fill(0.0);
    let active = preps.partition_point(|p| p.v0 < r1);
    for p in &preps[..active] {
        if p.v1 <= r0 {
            continue;
        }
        let xr = &t.x_re[p.xoff..p.xoff + p.uw];
        let xi = &t.x_im[p.xoff..p.xoff + p.uw];
        for v in p.v0.max(r0)..p.v1.min(r1) {
            let k = p.yoff + (v - p.v0);
            let (wr, wi) = (t.y_re[k], t.y_im[k]);
            let s = (v - r0) * w + p.u0;
            let ar = &mut re[s..s + p.uw];
            let ai = &mut im[s..s + p.uw];
            for (((ar, ai), &xr), &xi) in ar.iter_mut().zip(ai.iter_mut()).zip(xr).zip(xi) {
                *ar += wr * xr - wi * xi;
                *ai += wr * xi + wi * xr;
            }
        }
    }
}

/// Fills every point's X table (its zone's columns) and c Y table (its zone's rows), splitting the
/// points across rayon's pool. The slices start at `preps[0]`'s offsets.
fn fill_tables(
    preps: &[Prep],
    x_re: &mut [f32],
    x_im: &mut [f32],
    y_re: &mut [f32],
    y_im: &mut [f32],
    ctx: &Ctx,
) {
    if preps.len() > FILL_LEAF {
        let mid = preps.len() / 2;
        let (pa, pb) = preps.split_at(mid);
        let sx = pb[0].xoff - pa[0].xoff;
        let sy = pb[0].yoff - pa[0].yoff;
        let (xra, xrb) = x_re.split_at_mut(sx);
        let (xia, xib) = x_im.split_at_mut(sx);
        let (yra, yrb) = y_re.split_at_mut(sy);
        let (yia, yib) = y_im.split_at_mut(sy);
        rayon::join(
            || fill_tables(pa, xra, xia, yra, yia, ctx),
            || fill_tables(pb, xrb, xib, yrb, yib, ctx),
        );
        return;
    }
    let Some(first) = preps.first() else {
        return;
    };
    let (bx, by) = (first.xoff, first.yoff);
    for p in preps {
        let inv = 1.0 / (2.0 * ctx.lambda * p.z);
        let xs = p.xoff - bx..p.xoff - bx + p.uw;
        for (k, (r, i)) in x_re[xs.clone()].iter_mut().zip(&mut x_im[xs]).enumerate() {
            let dx = coord(p.u0 + k, ctx.w, ctx.pitch) - p.x;
            let (c, s) = cis_cycles(reduce_cycles(dx * dx * inv));
            *r = c as f32;
            *i = s as f32;
        }
        // The huge z / lambda term is reduced alone first, then folded into the Y phase.
        let base = reduce_cycles(p.z / ctx.lambda);
        let a = f64::from(p.a);
        let ys = p.yoff - by..p.yoff - by + (p.v1 - p.v0);
        for (k, (r, i)) in y_re[ys.clone()].iter_mut().zip(&mut y_im[ys]).enumerate() {
            let dy = coord(p.v0 + k, ctx.h, ctx.pitch) - p.y;
            let (c, s) = cis_cycles(reduce_cycles(base + reduce_cycles(dy * dy * inv)));
            *r = (a * c) as f32;
            *i = (a * s) as f32;
        }
    }
}
