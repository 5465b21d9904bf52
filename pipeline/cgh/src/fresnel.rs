//! The live pipeline's Fresnel hologram: separable, f32, multithreaded, allocation-free when warm.
//!
//! H(u, v) = sum_i c_i X_i(u) Y_i(v), with c_i = a_i exp(j 2 pi frac(z_i / lambda)),
//! X_i(u) = exp(j pi (x_u - x_i)^2 / (lambda z_i)) and Y_i likewise. Per point we tabulate X_i over
//! its zone's columns and c_i Y_i over its zone's rows (phases reduced in f64, the exponentials
//! in f32); the field is then a product of those tables restricted to the zones. Where the CPU
//! has AVX-512F or AVX2 + FMA (chosen at run time) the tables are laid out as a GEMM's packed
//! panels and summed in register tiles ([`panels`]); elsewhere every hologram row is a sum of
//! scaled X segments, a complex AXPY per (point, row) in blocks of `BLOCK_ROWS` rows.

use rayon::prelude::*;

use crate::trig::cis_reduced_f32;
use crate::zone::axis_range;
use crate::{
    CghError, CghPoint, CghStats, Complex32, HologramGeometry, Zone, check_field_inputs,
    reduce_cycles,
};

mod panels;

/// Rows per parallel task of the AXPY path. The block's accumulators (2 x 4 bytes x width x
/// rows) stay in L2 and each X segment is reused this many times from L1.
const BLOCK_ROWS: usize = 32;

/// Points per leaf of the parallel table fill.
const FILL_LEAF: usize = 64;

/// A point reduced to what the sums need.
#[derive(Clone, Copy, Debug)]
struct Prep {
    /// Zone rows `[v0, v1)`.
    v0: usize,
    v1: usize,
    /// Zone columns `[u0, u1)`.
    u0: usize,
    u1: usize,
    /// Offsets of this point's X and Y tables (the AXPY path's).
    xoff: usize,
    yoff: usize,
    x: f64,
    y: f64,
    z: f64,
    a: f32,
}

impl Prep {
    /// 1 / (2 lambda z): the chirps' rate, cycles per square metre.
    fn inv(&self, ctx: &Ctx) -> f64 {
        1.0 / (2.0 * ctx.lambda * self.z)
    }

    /// The Y tables' constant phase: the huge z / lambda, reduced alone first.
    fn base(&self, ctx: &Ctx) -> f64 {
        reduce_cycles(self.z / ctx.lambda)
    }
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
    /// Per row block, its re accumulators then its im accumulators (the AXPY path's).
    acc: Vec<f32>,
    /// The register tiles' panels and accumulators.
    panels: panels::Panels,
    /// The tiles to use instead of the CPU's widest (tests of each unit).
    tiles: Option<Tiles>,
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

    /// The same sum by the row AXPY alone, without register tiles: the kernel before them, for
    /// benchmarks to compare against in the same run.
    pub fn untiled() -> Self {
        Self {
            tiles: Some(Tiles::None),
            ..Self::default()
        }
    }

    /// The AVX2 + FMA register tiles even where the CPU has AVX-512, for benchmarks to show both
    /// units in one run; `None` where the CPU lacks AVX2 or FMA.
    pub fn avx2_tiles() -> Option<Self> {
        avx2_fma().then(|| Self {
            tiles: Some(Tiles::Avx2),
            ..Self::default()
        })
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
                u1,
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
        let unit = self.tiles.unwrap_or_else(Tiles::detect);
        // The panels decline (writing nothing) only where their entries outgrow 32-bit indices.
        let tiled = unit != Tiles::None && self.panels.run(&self.preps, &ctx, write, out, unit);
        if !tiled {
            self.run_axpy(&ctx, write, out);
        }
        Ok(stats)
    }

    /// The sum by the row AXPY (per-point tables, row blocks in parallel).
    fn run_axpy(&mut self, ctx: &Ctx, write: Write, out: &mut [Complex32]) {
        let w = ctx.w as usize;
        let h = ctx.h as usize;
        let (mut nx, mut ny) = (0usize, 0usize);
        for p in &mut self.preps {
            p.xoff = nx;
            p.yoff = ny;
            nx += p.u1 - p.u0;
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
            ctx,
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
                write.rows(out, re, im, w, w);
            });
    }
}

/// How a call's field meets the output buffer.
#[derive(Clone, Copy)]
enum Write {
    Set,
    Add,
    Sub,
}

impl Write {
    /// Writes the accumulators `re`/`im` (rows `stride` apart) into `out` (rows `w` wide, as
    /// many as it holds).
    fn rows(self, out: &mut [Complex32], re: &[f32], im: &[f32], w: usize, stride: usize) {
        for ((o, r), i) in out
            .chunks_mut(w)
            .zip(re.chunks(stride))
            .zip(im.chunks(stride))
        {
            let pairs = o.iter_mut().zip(r).zip(i);
            match self {
                Write::Set => pairs.for_each(|((o, &r), &i)| *o = Complex32::new(r, i)),
                Write::Add => pairs.for_each(|((o, &r), &i)| *o += Complex32::new(r, i)),
                Write::Sub => pairs.for_each(|((o, &r), &i)| *o -= Complex32::new(r, i)),
            }
        }
    }
}

/// Borrowed per-point tables.
struct Tables<'a> {
    x_re: &'a [f32],
    x_im: &'a [f32],
    y_re: &'a [f32],
    y_im: &'a [f32],
}

/// The register tiles a call uses over the packed panels, or none (per-point tables and the
/// row AXPY).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tiles {
    /// The row AXPY alone (CPUs without AVX2 + FMA).
    None,
    /// AVX2 + FMA: 4 rows by 8 columns, four passes to a 32-column tile.
    Avx2,
    /// AVX-512F: 4 rows by 32 columns (two 16-lane vectors).
    Avx512,
}

impl Tiles {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                return Tiles::Avx512;
            }
        }
        if avx2_fma() {
            return Tiles::Avx2;
        }
        Tiles::None
    }
}

/// Whether the CPU has AVX2 and FMA: the 8-lane builds of the row AXPY and the table fill, and
/// the AVX2 tiles.
fn avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Accumulates rows `[r0, r1)` into `re`/`im` (row-major, width `w`, row `r0` first): one
/// complex AXPY per (point, row).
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
    if avx2_fma() {
        // SAFETY: the CPU supports the features the function was compiled for (checked above).
        unsafe { run_block_avx2(preps, t, w, r0, r1, re, im) };
        return;
    }
    run_block_generic(preps, t, w, r0, r1, re, im);
}

/// [`run_block_generic`] compiled for AVX2 + FMA (the row AXPY in 8-lane f32), chosen at run
/// time once per block.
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
        let n = p.u1 - p.u0;
        let xr = &t.x_re[p.xoff..p.xoff + n];
        let xi = &t.x_im[p.xoff..p.xoff + n];
        for v in p.v0.max(r0)..p.v1.min(r1) {
            let k = p.yoff + (v - p.v0);
            let (wr, wi) = (t.y_re[k], t.y_im[k]);
            let s = (v - r0) * w + p.u0;
            let ar = &mut re[s..s + n];
            let ai = &mut im[s..s + n];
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
        let (inv, base) = (p.inv(ctx), p.base(ctx));
        let xs = p.xoff - bx..p.xoff - bx + (p.u1 - p.u0);
        let ys = p.yoff - by..p.yoff - by + (p.v1 - p.v0);
        let x = Axis::new(p.u0, ctx.w, ctx.pitch, p.x, inv);
        chirp(&mut x_re[xs.clone()], &mut x_im[xs], &x, 0.0, 1.0);
        let y = Axis::new(p.v0, ctx.h, ctx.pitch, p.y, inv);
        chirp(&mut y_re[ys.clone()], &mut y_im[ys], &y, base, p.a);
    }
}

/// One axis of a point's chirp: pixel `first` at `(first - n / 2) * pitch` metres, the point at
/// `centre_m`, the rate `inv` (cycles per square metre).
struct Axis {
    /// `first - n / 2`, pixels.
    first: f64,
    pitch: f64,
    centre_m: f64,
    inv: f64,
}

impl Axis {
    fn new(first: usize, n: u32, pitch: f64, centre_m: f64, inv: f64) -> Self {
        Self {
            first: first as f64 - f64::from(n) / 2.0,
            pitch,
            centre_m,
            inv,
        }
    }
}

/// `amp exp(j 2 pi (base + (x_k - centre)^2 inv))` for the pixels `k` from the axis's first on,
/// into `re`/`im`: the phases reduced in f64 and stored as f32 cycles in [-0.5, 0.5], then their
/// exponentials in f32 - two passes so that both vectorise (chosen at run time: AVX2 + FMA where
/// the CPU has it, as the baseline x86-64 target has no SSE4.1 rounding and each round would be
/// a library call).
fn chirp(re: &mut [f32], im: &mut [f32], axis: &Axis, base: f64, amp: f32) {
    #[cfg(target_arch = "x86_64")]
    if avx2_fma() {
        // SAFETY: the CPU supports the features the function was compiled for (checked above).
        unsafe { chirp_avx2(re, im, axis, base, amp) };
        return;
    }
    chirp_generic(re, im, axis, base, amp);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn chirp_avx2(re: &mut [f32], im: &mut [f32], axis: &Axis, base: f64, amp: f32) {
    chirp_generic(re, im, axis, base, amp);
}

#[inline(always)]
fn chirp_generic(re: &mut [f32], im: &mut [f32], axis: &Axis, base: f64, amp: f32) {
    for (k, r) in (0..).zip(re.iter_mut()) {
        let d = (axis.first + f64::from(k)) * axis.pitch - axis.centre_m;
        *r = reduce_cycles(base + reduce_cycles(d * d * axis.inv)) as f32;
    }
    for (r, i) in re.iter_mut().zip(im.iter_mut()) {
        let (c, s) = cis_reduced_f32(*r);
        (*r, *i) = (amp * c, amp * s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Model, reference_field};
    use holorig_core::Rng;

    /// The units this CPU can run, the row AXPY alone first.
    fn units() -> Vec<Tiles> {
        let mut u = vec![Tiles::None];
        if avx2_fma() {
            u.push(Tiles::Avx2);
        }
        if Tiles::detect() == Tiles::Avx512 {
            u.push(Tiles::Avx512);
        }
        u
    }

    #[test]
    fn every_tile_unit_gives_the_reference_field_and_tiles_do_run() {
        // 250 x 190: neither side a multiple of a tile or a block, so ragged edges, a short
        // last block and the columns beyond the last whole tile all occur.
        let g = HologramGeometry {
            width: 250,
            height: 190,
            pitch_m: 8e-6,
        };
        let lambda = 520e-9;
        let mut rng = Rng::new(5);
        let pts: Vec<CghPoint> = (0..300)
            .map(|_| CghPoint {
                x_m: rng.range(-1.1e-3, 1.1e-3),
                y_m: rng.range(-0.8e-3, 0.8e-3),
                // Zones of 50 to 160 pixels: most cover whole blocks and tiles, some do not.
                z_m: rng.range(6e-3, 20e-3),
                amplitude: rng.range(0.1, 1.0) as f32,
            })
            .collect();
        for zone in [Zone::Nyquist, Zone::Full] {
            let reference = reference_field(&pts, &g, lambda, Model::Fresnel, zone).unwrap();
            let fields: Vec<Vec<Complex32>> = units()
                .into_iter()
                .map(|u| {
                    let mut cgh = FresnelCgh {
                        tiles: Some(u),
                        ..FresnelCgh::default()
                    };
                    let mut out = vec![Complex32::new(f32::NAN, 0.0); g.pixels()];
                    cgh.compute(&pts, &g, lambda, zone, &mut out).unwrap();
                    let (mut num, mut den) = (0.0, 0.0);
                    for (a, r) in out.iter().zip(&reference) {
                        num += (f64::from(a.re) - r.re).powi(2) + (f64::from(a.im) - r.im).powi(2);
                        den += r.norm_sqr();
                    }
                    let e = (num / den).sqrt();
                    assert!(e <= 1e-5, "{u:?} {zone:?}: rel L2 {e:.3e}");
                    out
                })
                .collect();
            // The tiles sum in another order than the AXPY: some pixel's rounding differs,
            // which shows that they ran.
            for f in &fields[1..] {
                assert!(f.iter().zip(&fields[0]).any(|(a, b)| a != b), "{zone:?}");
            }
        }
    }
}
