//! The fast kernel's register-tile path (AVX-512F, or AVX2 + FMA, chosen at run time): the
//! points' tables laid out as a GEMM's packed panels and summed in register tiles.
//!
//! The hologram is cut into tile columns of `TILE_COLS` and row blocks of `BLOCK_ROWS` (both
//! padded past its edges). Each tile column has an X panel: the 32-column X segments of the
//! points whose zones meet it, in point order; each row block a Y panel: the 32-row c Y segments
//! of the points whose zones meet it. A segment is zero outside its point's zone, so a zone's
//! ragged edges are a few multiplications by zero instead of a separate, memory-bound pass. A
//! block sweeps its tile columns; for each, the points in both panels (a merge of two lists in
//! point order, through the block's map from point to Y entry) are added in groups to
//! `TILE_ROWS` x 32 accumulators held in registers (AVX2: four passes of 8 columns), every
//! group's segments read in order from contiguous memory, as a GEMM's micro-kernel reads its
//! packed panels.

use rayon::prelude::*;

use super::{Axis, Ctx, Prep, Tiles, Write, chirp};
use crate::Complex32;

/// Columns of a tile (two 16-lane vectors).
const TILE_COLS: usize = 32;

/// Rows of a block: its Y segments' length, and the rows a block's tiles share X segments over.
const BLOCK_ROWS: usize = 32;

/// Rows of a register tile: every point's four row weights are broadcast once per tile.
const TILE_ROWS: usize = 4;

/// Floats of one panel entry: 32 re then 32 im.
const ENTRY: usize = 2 * TILE_COLS;

/// Points a tile pass takes at a time: their X segments (16 KiB) and Y segments stay in L1 for
/// all the block's row tiles.
const TILE_GROUP: usize = 64;

/// Points of a block swept over its tile columns at a time: their Y segments (256 KiB) stay in
/// L2 beside the block's accumulators.
const Y_RUN: usize = 1024;

/// A map's mark for a point whose zone misses the block.
const NONE: u32 = u32::MAX;

/// A point's extent on the tiles' grid.
#[derive(Clone, Copy, Debug, Default)]
struct Span {
    /// Tile columns `[c0, c1)`.
    c0: u32,
    c1: u32,
    /// Row blocks `[b0, b1)`.
    b0: u32,
    b1: u32,
}

/// A point as a tile pass reads it: its X entry in the column's panel and its Y entry in the
/// block's.
#[derive(Clone, Copy, Debug)]
struct Live {
    x: u32,
    y: u32,
}

/// Where a block's map from point to Y entry sits, and the points it covers.
#[derive(Clone, Copy, Debug, Default)]
struct MapAt {
    /// Offset in `ymap`.
    at: usize,
    /// The points `[j0, j1)` it maps (the block's first and last point, and those between).
    j0: u32,
    j1: u32,
}

/// The panels, the maps and the accumulators, kept from call to call.
#[derive(Debug, Default)]
pub(super) struct Panels {
    spans: Vec<Span>,
    /// Running maximum of `b1` over the points so far: a block's first point is where it
    /// passes the block.
    b1max: Vec<u32>,
    /// X panels, entry after entry; tile column c's entries are `[xs[c], xs[c + 1])`.
    x: Vec<f32>,
    /// The point of each X entry.
    xj: Vec<u32>,
    xs: Vec<usize>,
    /// Y panels; block b's entries are `[ys[b], ys[b + 1])`.
    y: Vec<f32>,
    ys: Vec<usize>,
    /// Per block, the Y entry of each point it maps (`NONE` where its zone misses the block).
    ymap: Vec<u32>,
    maps: Vec<MapAt>,
    /// Per block, its re then im accumulators (rows `BLOCK_ROWS`, width a whole number of tiles).
    acc: Vec<f32>,
    /// Per block, the live points of its current tile column.
    live: Vec<Vec<Live>>,
}

impl Panels {
    /// Sums `preps` (sorted by first row) into `out` as `write` says, in the register tiles of
    /// `unit` (one the CPU has: [`Tiles::Avx512`] or [`Tiles::Avx2`]). Returns false, having
    /// written nothing, where the panels' entries or the points cannot be indexed in 32 bits
    /// (tables of hundreds of gigabytes).
    pub(super) fn run(
        &mut self,
        preps: &[Prep],
        ctx: &Ctx,
        write: Write,
        out: &mut [Complex32],
        unit: Tiles,
    ) -> bool {
        let (w, h) = (ctx.w as usize, ctx.h as usize);
        let ncols = w.div_ceil(TILE_COLS);
        let nblocks = h.div_ceil(BLOCK_ROWS);
        if !self.grid(preps, ncols, nblocks) {
            return false;
        }
        self.fill(preps, ctx);

        let stride = ncols * TILE_COLS;
        self.acc.resize(2 * stride * BLOCK_ROWS * nblocks, 0.0);
        // Grown, never shrunk: a caller alternating geometries would otherwise drop and
        // re-allocate the lists of the blocks between.
        if self.live.len() < nblocks {
            self.live.resize_with(nblocks, Vec::new);
        }
        let shared = Shared {
            x: &self.x,
            xj: &self.xj,
            xs: &self.xs,
            y: &self.y,
            ymap: &self.ymap,
            maps: &self.maps,
        };
        self.acc
            .par_chunks_mut(2 * stride * BLOCK_ROWS)
            .zip(out.par_chunks_mut(w * BLOCK_ROWS))
            .zip(self.live[..nblocks].par_iter_mut())
            .enumerate()
            .for_each(|(b, ((acc, out), live))| {
                let (re, im) = acc.split_at_mut(acc.len() / 2);
                match unit {
                    // SAFETY: `Tiles::Avx512` is only chosen where the CPU has AVX-512F.
                    #[cfg(target_arch = "x86_64")]
                    Tiles::Avx512 => unsafe { x86::block_avx512(&shared, b, ncols, re, im, live) },
                    // SAFETY: `Tiles::Avx2` is only chosen where the CPU has AVX2 and FMA.
                    #[cfg(target_arch = "x86_64")]
                    Tiles::Avx2 => unsafe { x86::block_avx2(&shared, b, ncols, re, im, live) },
                    // The AXPY path has no panels (the caller's dispatch).
                    _ => {}
                }
                write.rows(out, re, im, w, stride);
            });
        true
    }

    /// Every point's span on the grid, the panels' sizes and offsets, and the blocks' maps;
    /// false (nothing sized) where an entry or point index would not fit in 32 bits.
    fn grid(&mut self, preps: &[Prep], ncols: usize, nblocks: usize) -> bool {
        self.spans.clear();
        self.b1max.clear();
        self.xs.clear();
        self.xs.resize(ncols + 1, 0);
        self.ys.clear();
        self.ys.resize(nblocks + 1, 0);
        let mut top = 0;
        for p in preps {
            let s = Span {
                c0: (p.u0 / TILE_COLS) as u32,
                c1: p.u1.div_ceil(TILE_COLS) as u32,
                b0: (p.v0 / BLOCK_ROWS) as u32,
                b1: p.v1.div_ceil(BLOCK_ROWS) as u32,
            };
            // Counts by differences: +1 where a span starts, -1 past its end.
            for (v, (i0, i1)) in [(&mut self.xs, (s.c0, s.c1)), (&mut self.ys, (s.b0, s.b1))] {
                v[i0 as usize] = v[i0 as usize].wrapping_add(1);
                v[i1 as usize] = v[i1 as usize].wrapping_sub(1);
            }
            top = top.max(s.b1);
            self.spans.push(s);
            self.b1max.push(top);
        }
        // Differences -> counts -> start offsets (wrapping: a difference is -1 as usize).
        for v in [&mut self.xs, &mut self.ys] {
            let (mut count, mut start) = (0usize, 0usize);
            for d in v.iter_mut() {
                count = count.wrapping_add(*d);
                *d = start;
                start += count;
            }
        }
        let limit = NONE as usize;
        if self.xs[ncols] >= limit || self.ys[nblocks] >= limit || preps.len() >= limit {
            return false;
        }
        self.x.resize(self.xs[ncols] * ENTRY, 0.0);
        self.xj.resize(self.xs[ncols], 0);
        self.y.resize(self.ys[nblocks] * ENTRY, 0.0);
        // A block maps the points from its first (the running maximum of b1 passes it) to its
        // last (the first rows are sorted).
        self.maps.clear();
        let mut at = 0;
        for b in 0..nblocks as u32 {
            let j0 = self.b1max.partition_point(|&m| m <= b) as u32;
            let j1 = self.spans.partition_point(|s| s.b0 <= b) as u32;
            let j1 = j1.max(j0);
            self.maps.push(MapAt { at, j0, j1 });
            at += (j1 - j0) as usize;
        }
        self.ymap.resize(at, NONE);
        true
    }

    /// Fills the X and Y panels and the blocks' maps, in parallel.
    fn fill(&mut self, preps: &[Prep], ctx: &Ctx) {
        let ncols = self.xs.len() - 1;
        let nblocks = self.ys.len() - 1;
        let spans = &self.spans[..];
        let (xs, ys, maps) = (&self.xs[..], &self.ys[..], &self.maps[..]);
        let (x, xj, y, ymap) = (
            &mut self.x[..],
            &mut self.xj[..],
            &mut self.y[..],
            &mut self.ymap[..],
        );
        rayon::join(
            || fill_x(preps, spans, ctx, xs, 0..ncols, x, xj),
            || fill_y(preps, spans, ctx, ys, maps, 0..nblocks, y, ymap),
        );
    }
}

/// The X panels of tile columns `cols` into `x`/`xj` (which start at the first's entry).
fn fill_x(
    preps: &[Prep],
    spans: &[Span],
    ctx: &Ctx,
    xs: &[usize],
    cols: std::ops::Range<usize>,
    x: &mut [f32],
    xj: &mut [u32],
) {
    if cols.len() > 1 {
        let mid = cols.start + cols.len() / 2;
        let split = xs[mid] - xs[cols.start];
        let (xa, xb) = x.split_at_mut(split * ENTRY);
        let (ja, jb) = xj.split_at_mut(split);
        rayon::join(
            || fill_x(preps, spans, ctx, xs, cols.start..mid, xa, ja),
            || fill_x(preps, spans, ctx, xs, mid..cols.end, xb, jb),
        );
        return;
    }
    let Some(c) = cols.clone().next() else {
        return;
    };
    let mut e = 0;
    for (j, (p, s)) in preps.iter().zip(spans).enumerate() {
        if !(s.c0 as usize..s.c1 as usize).contains(&c) {
            continue;
        }
        let seg = &mut x[e * ENTRY..(e + 1) * ENTRY];
        let first = c * TILE_COLS;
        let zone = p.u0.max(first) - first..p.u1.min(first + TILE_COLS) - first;
        segment(seg, zone, |re, im, k0| {
            let axis = Axis::new(first + k0, ctx.w, ctx.pitch, p.x, p.inv(ctx));
            chirp(re, im, &axis, 0.0, 1.0);
        });
        xj[e] = j as u32;
        e += 1;
    }
}

/// The Y panels and maps of blocks `blocks` into `y`/`ymap` (which start at the first's).
#[allow(clippy::too_many_arguments)]
fn fill_y(
    preps: &[Prep],
    spans: &[Span],
    ctx: &Ctx,
    ys: &[usize],
    maps: &[MapAt],
    blocks: std::ops::Range<usize>,
    y: &mut [f32],
    ymap: &mut [u32],
) {
    if blocks.len() > 1 {
        let mid = blocks.start + blocks.len() / 2;
        let split = ys[mid] - ys[blocks.start];
        let msplit = maps[mid].at - maps[blocks.start].at;
        let (ya, yb) = y.split_at_mut(split * ENTRY);
        let (ma, mb) = ymap.split_at_mut(msplit);
        rayon::join(
            || fill_y(preps, spans, ctx, ys, maps, blocks.start..mid, ya, ma),
            || fill_y(preps, spans, ctx, ys, maps, mid..blocks.end, yb, mb),
        );
        return;
    }
    let Some(b) = blocks.clone().next() else {
        return;
    };
    let m = maps[b];
    let mut e = 0;
    for (k, j) in (m.j0..m.j1).enumerate() {
        let (p, s) = (&preps[j as usize], spans[j as usize]);
        if s.b1 as usize <= b {
            ymap[k] = NONE;
            continue;
        }
        let seg = &mut y[e * ENTRY..(e + 1) * ENTRY];
        let first = b * BLOCK_ROWS;
        let zone = p.v0.max(first) - first..p.v1.min(first + BLOCK_ROWS) - first;
        segment(seg, zone, |re, im, k0| {
            let axis = Axis::new(first + k0, ctx.h, ctx.pitch, p.y, p.inv(ctx));
            chirp(re, im, &axis, p.base(ctx), p.a);
        });
        ymap[k] = (ys[b] + e) as u32;
        e += 1;
    }
}

/// One panel entry: zeros, and `f(re, im, first)` over the pixels `zone` of its 32.
fn segment(
    seg: &mut [f32],
    zone: std::ops::Range<usize>,
    f: impl FnOnce(&mut [f32], &mut [f32], usize),
) {
    let (re, im) = seg.split_at_mut(TILE_COLS);
    for part in [0..zone.start, zone.end..TILE_COLS] {
        re[part.clone()].fill(0.0);
        im[part].fill(0.0);
    }
    let k0 = zone.start;
    f(&mut re[zone.clone()], &mut im[zone], k0);
}

/// What every block reads.
struct Shared<'a> {
    x: &'a [f32],
    xj: &'a [u32],
    xs: &'a [usize],
    y: &'a [f32],
    ymap: &'a [u32],
    maps: &'a [MapAt],
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{BLOCK_ROWS, ENTRY, Live, NONE, Shared, TILE_COLS, TILE_GROUP, TILE_ROWS, Y_RUN};
    use std::arch::x86_64::*;

    /// A unit's entry point: [`block`] compiled for its features, summing in its tiles (the
    /// closure inherits the function's target features).
    macro_rules! unit {
        ($(#[$doc:meta])* $name:ident, $features:literal, $tile:ident) => {
            $(#[$doc])*
            #[target_feature(enable = $features)]
            pub(super) fn $name(
                s: &Shared<'_>,
                b: usize,
                ncols: usize,
                re: &mut [f32],
                im: &mut [f32],
                live: &mut Vec<Live>,
            ) {
                block(s, b, ncols, re, im, live, |s, l, k, stride, re, im| {
                    $tile(s, l, k, stride, re, im)
                });
            }
        };
    }

    unit!(
        /// [`block`] in AVX-512 tiles (4 rows x 32 columns).
        block_avx512,
        "avx512f",
        tile_avx512
    );
    unit!(
        /// [`block`] in AVX2 + FMA tiles (4 rows x 8 columns, four to a tile column).
        block_avx2,
        "avx2,fma",
        tile_avx2
    );

    /// Block `b`: zeroes its accumulators `re`/`im` (rows `ncols * 32` apart) and adds every
    /// point of its Y panel over the tile columns its zone meets.
    #[inline(always)]
    fn block<T>(
        s: &Shared<'_>,
        b: usize,
        ncols: usize,
        re: &mut [f32],
        im: &mut [f32],
        live: &mut Vec<Live>,
        tile: T,
    ) where
        T: Fn(&Shared<'_>, &[Live], usize, usize, &mut [f32], &mut [f32]),
    {
        re.fill(0.0);
        im.fill(0.0);
        let stride = ncols * TILE_COLS;
        let m = s.maps[b];
        let map = &s.ymap[m.at..m.at + (m.j1 - m.j0) as usize];
        // A run's column has at most `Y_RUN` live points: one reserve for every call.
        live.clear();
        live.reserve(Y_RUN);
        // The block's points in runs of `Y_RUN`: a run's Y segments stay in L2 while its points
        // are swept over every tile column (a whole block's can be megabytes).
        for j0 in (m.j0..m.j1).step_by(Y_RUN) {
            let j1 = (j0 + Y_RUN as u32).min(m.j1);
            for c in 0..ncols {
                let xe = &s.xj[s.xs[c]..s.xs[c + 1]];
                let lo = xe.partition_point(|&j| j < j0);
                let hi = lo + xe[lo..].partition_point(|&j| j < j1);
                live.clear();
                for (e, &j) in (s.xs[c] + lo..).zip(&xe[lo..hi]) {
                    let y = map[(j - m.j0) as usize];
                    if y != NONE {
                        live.push(Live { x: e as u32, y });
                    }
                }
                for group in live.chunks(TILE_GROUP) {
                    for k in 0..BLOCK_ROWS / TILE_ROWS {
                        let at = k * TILE_ROWS * stride + c * TILE_COLS;
                        tile(s, group, k, stride, &mut re[at..], &mut im[at..]);
                    }
                }
            }
        }
    }

    /// Adds the points `live` to row tile `k` of the block at one tile column (`re`/`im` start
    /// at its top-left accumulator; rows `stride` apart). The entries' bounds are checked.
    #[target_feature(enable = "avx512f")]
    fn tile_avx512(
        s: &Shared<'_>,
        live: &[Live],
        k: usize,
        stride: usize,
        re: &mut [f32],
        im: &mut [f32],
    ) {
        let z = _mm512_setzero_ps();
        let mut ar = [[z; 2]; TILE_ROWS];
        let mut ai = [[z; 2]; TILE_ROWS];
        for l in live {
            let xo = l.x as usize * ENTRY;
            let x = &s.x[xo..xo + ENTRY];
            // SAFETY: `x` holds 64 floats: four unaligned 16-lane loads.
            let (xr0, xr1, xi0, xi1) = unsafe {
                (
                    _mm512_loadu_ps(x.as_ptr()),
                    _mm512_loadu_ps(x.as_ptr().add(16)),
                    _mm512_loadu_ps(x.as_ptr().add(32)),
                    _mm512_loadu_ps(x.as_ptr().add(48)),
                )
            };
            let yo = l.y as usize * ENTRY + k * TILE_ROWS;
            let (yr, yi) = (
                &s.y[yo..yo + TILE_ROWS],
                &s.y[yo + TILE_COLS..yo + TILE_COLS + TILE_ROWS],
            );
            for r in 0..TILE_ROWS {
                let (wr, wi) = (_mm512_set1_ps(yr[r]), _mm512_set1_ps(yi[r]));
                // (wr + j wi)(xr + j xi): re += wr xr - wi xi, im += wr xi + wi xr.
                ar[r][0] = _mm512_fnmadd_ps(wi, xi0, _mm512_fmadd_ps(wr, xr0, ar[r][0]));
                ar[r][1] = _mm512_fnmadd_ps(wi, xi1, _mm512_fmadd_ps(wr, xr1, ar[r][1]));
                ai[r][0] = _mm512_fmadd_ps(wi, xr0, _mm512_fmadd_ps(wr, xi0, ai[r][0]));
                ai[r][1] = _mm512_fmadd_ps(wi, xr1, _mm512_fmadd_ps(wr, xi1, ai[r][1]));
            }
        }
        for r in 0..TILE_ROWS {
            let (dr, di) = (
                &mut re[r * stride..r * stride + TILE_COLS],
                &mut im[r * stride..r * stride + TILE_COLS],
            );
            // SAFETY: each slice holds 32 floats: two unaligned 16-lane loads and stores.
            unsafe {
                for (h, off) in [0usize, 16].into_iter().enumerate() {
                    let v = _mm512_add_ps(_mm512_loadu_ps(dr.as_ptr().add(off)), ar[r][h]);
                    _mm512_storeu_ps(dr.as_mut_ptr().add(off), v);
                    let v = _mm512_add_ps(_mm512_loadu_ps(di.as_ptr().add(off)), ai[r][h]);
                    _mm512_storeu_ps(di.as_mut_ptr().add(off), v);
                }
            }
        }
    }
    /// [`tile_avx512`] for AVX2 + FMA: sixteen 8-lane registers hold a 4 x 8 tile's
    /// accumulators with room for a segment and the row weights, so the tile column is summed
    /// in four passes of eight columns over the same (L1-resident) group.
    #[target_feature(enable = "avx2,fma")]
    fn tile_avx2(
        s: &Shared<'_>,
        live: &[Live],
        k: usize,
        stride: usize,
        re: &mut [f32],
        im: &mut [f32],
    ) {
        for q in (0..TILE_COLS).step_by(8) {
            let z = _mm256_setzero_ps();
            let mut ar = [z; TILE_ROWS];
            let mut ai = [z; TILE_ROWS];
            for l in live {
                let xo = l.x as usize * ENTRY;
                let x = &s.x[xo..xo + ENTRY];
                // SAFETY: `x` holds 64 floats and q + 8 <= 32: two unaligned 8-lane loads.
                let (xr, xi) = unsafe {
                    (
                        _mm256_loadu_ps(x.as_ptr().add(q)),
                        _mm256_loadu_ps(x.as_ptr().add(TILE_COLS + q)),
                    )
                };
                let yo = l.y as usize * ENTRY + k * TILE_ROWS;
                let (yr, yi) = (
                    &s.y[yo..yo + TILE_ROWS],
                    &s.y[yo + TILE_COLS..yo + TILE_COLS + TILE_ROWS],
                );
                for r in 0..TILE_ROWS {
                    let (wr, wi) = (_mm256_set1_ps(yr[r]), _mm256_set1_ps(yi[r]));
                    ar[r] = _mm256_fnmadd_ps(wi, xi, _mm256_fmadd_ps(wr, xr, ar[r]));
                    ai[r] = _mm256_fmadd_ps(wi, xr, _mm256_fmadd_ps(wr, xi, ai[r]));
                }
            }
            for r in 0..TILE_ROWS {
                let at = r * stride + q;
                let (dr, di) = (&mut re[at..at + 8], &mut im[at..at + 8]);
                // SAFETY: each slice holds 8 floats: an unaligned 8-lane load and store.
                unsafe {
                    let v = _mm256_add_ps(_mm256_loadu_ps(dr.as_ptr()), ar[r]);
                    _mm256_storeu_ps(dr.as_mut_ptr(), v);
                    let v = _mm256_add_ps(_mm256_loadu_ps(di.as_ptr()), ai[r]);
                    _mm256_storeu_ps(di.as_mut_ptr(), v);
                }
            }
        }
    }
}
