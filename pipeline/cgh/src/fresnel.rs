//! The live pipeline's Fresnel hologram: separable, f32, multithreaded, allocation-free when warm.
//!
//! H(u, v) = sum_i c_i X_i(u) Y_i(v), with c_i = a_i exp(j 2 pi frac(z_i / lambda)),
//! X_i(u) = exp(j pi (x_u - x_i)^2 / (lambda z_i)) and Y_i likewise. Per point we tabulate X_i over
//! its zone's columns and c_i Y_i over its zone's rows (phases reduced in f64, the exponentials
//! in f32), then every hologram row is a sum of scaled X segments. Rows are processed in blocks
//! of `BLOCK_ROWS`; where the CPU has AVX-512, every point is summed in register tiles (four rows
//! by 32 columns, the accumulators held in registers while each point adds its X segment times
//! its four row weights: a small complex product). For that its tables are widened with zeros
//! to whole tile columns and row blocks: a zone's ragged edges cost a few multiplications by
//! zero at the tiles' rate instead of a memory-bound AXPY. What is left - the columns past the
//! last whole tile column, a last block whose rows are not a multiple of four, and CPUs without
//! AVX-512 - is a complex AXPY per (point, row), which vectorises.

use rayon::prelude::*;

use crate::trig::cis_reduced_f32;
use crate::zone::axis_range;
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
    /// Zone columns `[u0, u1)`.
    u0: usize,
    u1: usize,
    /// The columns `[tu0, tu1)` and rows `[tv0, tv1)` its tables hold: the zone, widened with
    /// zeros to whole tile columns and row blocks where register tiles are used (so that every
    /// pixel of its zone is summed in tiles).
    tu0: usize,
    tu1: usize,
    tv0: usize,
    tv1: usize,
    /// Offsets of this point's X and Y tables (column `tu0`, row `tv0`).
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
    /// Per row block, its point lists for the register tiles.
    lists: Vec<BlockLists>,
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
        let tiles = self.tiles.unwrap_or_else(Tiles::detect);
        // The tables' grid: tile columns and row blocks where there are tiles.
        let (gu, gv) = tiles.cols().map_or((1, 1), |cw| (cw, BLOCK_ROWS));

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
                tu0: u0 / gu * gu,
                tu1: u1.next_multiple_of(gu).min(w),
                tv0: v0 / gv * gv,
                tv1: v1.next_multiple_of(gv).min(h),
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
            nx += p.tu1 - p.tu0;
            ny += p.tv1 - p.tv0;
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
        self.lists
            .resize_with(h.div_ceil(BLOCK_ROWS), BlockLists::default);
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
            .zip(self.lists.par_iter_mut())
            .enumerate()
            .for_each(|(b, ((acc, out), lists))| {
                let (re, im) = acc.split_at_mut(acc.len() / 2);
                let r0 = b * BLOCK_ROWS;
                let r1 = r0 + out.len() / w;
                run_block(preps, &tables, w, r0, r1, re, im, lists, tiles);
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

/// Rows of a register tile: every tiled point's four row weights are broadcast once per tile.
const TILE_ROWS: usize = 4;

/// Live points a tile pass takes at a time: 96 X segments of 32 columns (24 KiB) and their row
/// weights fit in L1 beside the accumulators.
const TILE_GROUP: usize = 96;

/// The register tiles a call uses, or none (the row AXPY alone). Only AVX-512 has them: with
/// AVX2's sixteen registers a tile holds 4 x 8 accumulators, and measured on this project's
/// machines that was no faster than the row AXPY (0.8x to 1.1x), while AVX-512's 4 x 32 tiles
/// were 1.5x to 2x on zones covering the whole hologram, and with the zero-widened tables 1.4x
/// to 1.8x on Nyquist zones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tiles {
    /// The row AXPY alone.
    None,
    /// AVX-512F: 32 columns (two 16-lane vectors).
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
        Tiles::None
    }

    /// A tile's width in columns.
    fn cols(self) -> Option<usize> {
        match self {
            Tiles::None => None,
            Tiles::Avx512 => Some(32),
        }
    }
}

/// A block's working lists (point indices), kept from call to call.
#[derive(Debug, Default)]
struct BlockLists {
    /// Points that cover every row of the block and at least one whole tile column, by first
    /// tile column.
    tiled: Vec<u32>,
    /// The tiled points covering the current tile column, as the tiles read them.
    live: Vec<Live>,
}

/// A tiled point as a tile reads it: where its tables sit relative to pixel indices, and the
/// tile column its whole columns end at.
#[derive(Clone, Copy, Debug)]
struct Live {
    /// Index into the X tables of column 0 (`xoff - tu0`; column c is at `x + c`).
    x: isize,
    /// Index into the Y tables of row 0 (`yoff - tv0`).
    y: isize,
    /// End of its whole tile columns.
    c1: usize,
}

/// The tile columns `[c0, c1)` (multiples of `cw`) a point's tables cover whole: all its zone's
/// but those past the hologram's last whole tile column.
#[inline]
fn tile_span(p: &Prep, cw: usize) -> (usize, usize) {
    (p.tu0.div_ceil(cw) * cw, p.tu1 / cw * cw)
}

/// Accumulates rows `[r0, r1)` into `re`/`im` (row-major, width `w`, row `r0` first). Points
/// that cover every row of the block are summed in register tiles (`TILE_ROWS` rows by one
/// tile of columns, the accumulators in registers while every such point is added: a small
/// complex product) over the tile columns they cover whole; everything else - their leftover
/// columns, the points that start or end inside the block - by the row AXPY.
#[allow(clippy::too_many_arguments)]
fn run_block(
    preps: &[Prep],
    t: &Tables<'_>,
    w: usize,
    r0: usize,
    r1: usize,
    re: &mut [f32],
    im: &mut [f32],
    lists: &mut BlockLists,
    tiles: Tiles,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features the function was compiled for (checked above).
            unsafe { run_block_avx2(preps, t, w, r0, r1, re, im, lists, tiles) };
            return;
        }
    }
    run_block_generic(preps, t, w, r0, r1, re, im, lists, tiles);
}

/// [`run_block_generic`] compiled for AVX2 + FMA (the row AXPY in 8-lane f32), chosen at run
/// time once per block.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn run_block_avx2(
    preps: &[Prep],
    t: &Tables<'_>,
    w: usize,
    r0: usize,
    r1: usize,
    re: &mut [f32],
    im: &mut [f32],
    lists: &mut BlockLists,
    tiles: Tiles,
) {
    run_block_generic(preps, t, w, r0, r1, re, im, lists, tiles);
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn run_block_generic(
    preps: &[Prep],
    t: &Tables<'_>,
    w: usize,
    r0: usize,
    r1: usize,
    re: &mut [f32],
    im: &mut [f32],
    lists: &mut BlockLists,
    tiles: Tiles,
) {
    re.fill(0.0);
    im.fill(0.0);
    let active = preps.partition_point(|p| p.v0 < r1);
    let cw = tiles.cols().filter(|_| (r1 - r0).is_multiple_of(TILE_ROWS));
    lists.tiled.clear();
    if cw.is_some() {
        // The block's active points bound both lists. A quarter more than that, so that the
        // next clouds' counts (which vary a little from set to set) do not grow them again in
        // the steady state.
        let room = active + active / 4;
        lists.tiled.reserve(room);
        // Emptied first: `reserve` counts from the length, and the last column's live points
        // are still there.
        lists.live.clear();
        lists.live.reserve(room);
    }
    for (i, p) in preps[..active].iter().enumerate() {
        if p.v1 <= r0 {
            continue;
        }
        let rows = p.v0.max(r0)..p.v1.min(r1);
        let cols = p.u0..p.u1;
        match cw {
            // The tables hold the whole block's rows (zeros outside the zone's) and whole tile
            // columns.
            Some(cw) => {
                let (c0, c1) = tile_span(p, cw);
                if c1 > c0 {
                    lists.tiled.push(i as u32);
                    axpy(p, t, w, r0, rows, c1.max(cols.start)..cols.end, re, im);
                } else {
                    axpy(p, t, w, r0, rows, cols, re, im);
                }
            }
            None => axpy(p, t, w, r0, rows, cols, re, im),
        }
    }
    let Some(cw) = cw else { return };
    if lists.tiled.is_empty() {
        return;
    }
    // By first tile column, so that a sweep across the columns takes the points up in order.
    lists
        .tiled
        .sort_unstable_by_key(|&i| tile_span(&preps[i as usize], cw).0);
    // Column by column, every row tile of the block: a live point's X segment, loaded for the
    // first row tile, stays in cache for the others. (`live` was emptied above.)
    let mut next = 0;
    for c in (0..w - w % cw).step_by(cw) {
        while let Some(&i) = lists.tiled.get(next) {
            let p = &preps[i as usize];
            let (c0, c1) = tile_span(p, cw);
            if c0 > c {
                break;
            }
            lists.live.push(Live {
                x: p.xoff as isize - p.tu0 as isize,
                y: p.yoff as isize - p.tv0 as isize,
                c1,
            });
            next += 1;
        }
        lists.live.retain(|l| l.c1 >= c + cw);
        if lists.live.is_empty() {
            continue;
        }
        // In groups small enough that their X segments and row weights stay in L1 for all the
        // block's row tiles (a whole column's live points can span megabytes).
        for group in lists.live.chunks(TILE_GROUP) {
            for rs in (r0..r1).step_by(TILE_ROWS) {
                let at = (rs - r0) * w + c;
                let (re, im) = (&mut re[at..], &mut im[at..]);
                tile(tiles, t, group, rs, c, w, re, im);
            }
        }
    }
}

/// Adds the tiled points `live` to the tile at row `rs`, column `c` (`re`/`im` start at its
/// top-left accumulator; rows `w` apart), on the unit `tiles` names (one the CPU has).
#[allow(clippy::too_many_arguments)]
fn tile(
    tiles: Tiles,
    t: &Tables<'_>,
    live: &[Live],
    rs: usize,
    c: usize,
    w: usize,
    re: &mut [f32],
    im: &mut [f32],
) {
    match tiles {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Tiles::Avx512` is only chosen where the CPU has AVX-512F.
        Tiles::Avx512 => unsafe { x86::tile_avx512(t, live, rs, c, w, re, im) },
        // No tiles are made without a vector unit (`Tiles::cols` is `None`).
        _ => {}
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Live, TILE_ROWS, Tables};
    use std::arch::x86_64::*;

    /// How many points ahead the tile loop prefetches.
    const PREFETCH: usize = 16;

    /// Tile of `TILE_ROWS` x 32 columns in 16 AVX-512 accumulators. Bounds: `tile_span`
    /// guarantees the columns `[c, c + 32)` and the rows `[rs, rs + TILE_ROWS)` are inside every
    /// live point's tables; the slices below are checked anyway.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn tile_avx512(
        t: &Tables<'_>,
        live: &[Live],
        rs: usize,
        c: usize,
        w: usize,
        re: &mut [f32],
        im: &mut [f32],
    ) {
        let z = _mm512_setzero_ps();
        let mut ar = [[z; 2]; TILE_ROWS];
        let mut ai = [[z; 2]; TILE_ROWS];
        for (n, l) in live.iter().enumerate() {
            // The points' tables are scattered (one per point): fetch a later point's ahead.
            if let Some(f) = live.get(n + PREFETCH).filter(|_| PREFETCH > 0) {
                let xo = (f.x + c as isize) as usize;
                let yo = (f.y + rs as isize) as usize;
                for (table, at) in [(t.x_re, xo), (t.x_im, xo), (t.y_re, yo), (t.y_im, yo)] {
                    if let Some(v) = table.get(at..at + 32) {
                        // SAFETY: a prefetch of memory inside a live slice.
                        unsafe {
                            _mm_prefetch::<_MM_HINT_T0>(v.as_ptr().cast());
                            _mm_prefetch::<_MM_HINT_T0>(v.as_ptr().add(16).cast());
                        }
                    }
                }
            }
            let xo = (l.x + c as isize) as usize;
            let (xr, xi) = (&t.x_re[xo..xo + 32], &t.x_im[xo..xo + 32]);
            // SAFETY: each slice holds 32 floats: two unaligned 16-lane loads.
            let (xr0, xr1, xi0, xi1) = unsafe {
                (
                    _mm512_loadu_ps(xr.as_ptr()),
                    _mm512_loadu_ps(xr.as_ptr().add(16)),
                    _mm512_loadu_ps(xi.as_ptr()),
                    _mm512_loadu_ps(xi.as_ptr().add(16)),
                )
            };
            let yo = (l.y + rs as isize) as usize;
            let (yr, yi) = (&t.y_re[yo..yo + TILE_ROWS], &t.y_im[yo..yo + TILE_ROWS]);
            for k in 0..TILE_ROWS {
                let (wr, wi) = (_mm512_set1_ps(yr[k]), _mm512_set1_ps(yi[k]));
                // (wr + j wi)(xr + j xi): re += wr xr - wi xi, im += wr xi + wi xr.
                ar[k][0] = _mm512_fnmadd_ps(wi, xi0, _mm512_fmadd_ps(wr, xr0, ar[k][0]));
                ar[k][1] = _mm512_fnmadd_ps(wi, xi1, _mm512_fmadd_ps(wr, xr1, ar[k][1]));
                ai[k][0] = _mm512_fmadd_ps(wi, xr0, _mm512_fmadd_ps(wr, xi0, ai[k][0]));
                ai[k][1] = _mm512_fmadd_ps(wi, xr1, _mm512_fmadd_ps(wr, xi1, ai[k][1]));
            }
        }
        for k in 0..TILE_ROWS {
            let (dr, di) = (&mut re[k * w..k * w + 32], &mut im[k * w..k * w + 32]);
            // SAFETY: each slice holds 32 floats: two unaligned 16-lane loads and stores.
            unsafe {
                for (h, off) in [0usize, 16].into_iter().enumerate() {
                    let r = _mm512_add_ps(_mm512_loadu_ps(dr.as_ptr().add(off)), ar[k][h]);
                    _mm512_storeu_ps(dr.as_mut_ptr().add(off), r);
                    let m = _mm512_add_ps(_mm512_loadu_ps(di.as_ptr().add(off)), ai[k][h]);
                    _mm512_storeu_ps(di.as_mut_ptr().add(off), m);
                }
            }
        }
    }
}

/// Adds point `p`'s field over `rows` x `cols` (absolute pixel indices) to the block's
/// accumulators (row `r0` first, width `w`): one complex AXPY per row, vectorised where the
/// block's caller was compiled for AVX2.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn axpy(
    p: &Prep,
    t: &Tables<'_>,
    w: usize,
    r0: usize,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    re: &mut [f32],
    im: &mut [f32],
) {
    let n = cols.len();
    if n == 0 {
        return;
    }
    let xo = p.xoff + (cols.start - p.tu0);
    let xr = &t.x_re[xo..xo + n];
    let xi = &t.x_im[xo..xo + n];
    for v in rows {
        let k = p.yoff + (v - p.tv0);
        let (wr, wi) = (t.y_re[k], t.y_im[k]);
        let s = (v - r0) * w + cols.start;
        let ar = &mut re[s..s + n];
        let ai = &mut im[s..s + n];
        for (((ar, ai), &xr), &xi) in ar.iter_mut().zip(ai.iter_mut()).zip(xr).zip(xi) {
            *ar += wr * xr - wi * xi;
            *ai += wr * xi + wi * xr;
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
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features the function was compiled for (checked above).
            unsafe { fill_leaf_avx2(preps, x_re, x_im, y_re, y_im, ctx) };
            return;
        }
    }
    fill_leaf(preps, x_re, x_im, y_re, y_im, ctx);
}

/// [`fill_leaf`] compiled for AVX2 + FMA, chosen at run time: the baseline x86-64 target has no
/// SSE4.1 rounding instruction, so each `f64::round` of the phase reductions is a libm call
/// there (a tenth of the fast method's time, measured), and the loops do not vectorise. The
/// arithmetic is the same: no multiply-add is fused.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fill_leaf_avx2(
    preps: &[Prep],
    x_re: &mut [f32],
    x_im: &mut [f32],
    y_re: &mut [f32],
    y_im: &mut [f32],
    ctx: &Ctx,
) {
    fill_leaf(preps, x_re, x_im, y_re, y_im, ctx);
}

/// The tables of a leaf's points (see [`fill_tables`]).
#[inline(always)]
fn fill_leaf(
    preps: &[Prep],
    x_re: &mut [f32],
    x_im: &mut [f32],
    y_re: &mut [f32],
    y_im: &mut [f32],
    ctx: &Ctx,
) {
    let Some(first) = preps.first() else {
        return;
    };
    let (bx, by) = (first.xoff, first.yoff);
    for p in preps {
        let inv = 1.0 / (2.0 * ctx.lambda * p.z);
        // The zone's columns, between the zeros that widen its table to the tiles' grid.
        let x0 = p.xoff - bx;
        let (zx, x1) = (x0 + (p.u0 - p.tu0), x0 + (p.u1 - p.tu0));
        let xe = x0 + (p.tu1 - p.tu0);
        for range in [x0..zx, x1..xe] {
            x_re[range.clone()].fill(0.0);
            x_im[range].fill(0.0);
        }
        // Two passes so that both vectorise: the phases, reduced in f64 and stored as f32
        // cycles in [-0.5, 0.5], then their exponentials in f32.
        let cu = p.u0 as f64 - f64::from(ctx.w) / 2.0;
        for (k, r) in (0..).zip(&mut x_re[zx..x1]) {
            let dx = (cu + f64::from(k)) * ctx.pitch - p.x;
            *r = reduced(dx * dx * inv) as f32;
        }
        for (r, i) in x_re[zx..x1].iter_mut().zip(&mut x_im[zx..x1]) {
            (*r, *i) = cis_reduced_f32(*r);
        }
        // The huge z / lambda term is reduced alone first, then folded into the Y phase.
        let base = reduce_cycles(p.z / ctx.lambda);
        let a = p.a;
        let y0 = p.yoff - by;
        let (zy, y1) = (y0 + (p.v0 - p.tv0), y0 + (p.v1 - p.tv0));
        let ye = y0 + (p.tv1 - p.tv0);
        for range in [y0..zy, y1..ye] {
            y_re[range.clone()].fill(0.0);
            y_im[range].fill(0.0);
        }
        let cv = p.v0 as f64 - f64::from(ctx.h) / 2.0;
        for (k, r) in (0..).zip(&mut y_re[zy..y1]) {
            let dy = (cv + f64::from(k)) * ctx.pitch - p.y;
            *r = reduced(base + reduced(dy * dy * inv)) as f32;
        }
        for (r, i) in y_re[zy..y1].iter_mut().zip(&mut y_im[zy..y1]) {
            let (c, s) = cis_reduced_f32(*r);
            (*r, *i) = (a * c, a * s);
        }
    }
}

/// `t` minus its nearest integer, in `[-0.5, 0.5]` (0 for a non-finite `t`): [`reduce_cycles`]
/// without its library call for `round`, so that the fill loops vectorise.
#[inline(always)]
fn reduced(t: f64) -> f64 {
    if t.is_finite() {
        t - t.round_ties_even()
    } else {
        0.0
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
        if Tiles::detect() != Tiles::None {
            u.push(Tiles::detect());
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
