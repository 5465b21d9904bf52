//! Colour per kept point: each point is mapped into the colour camera and projected through
//! the full Brown-Conrady model (an f32 fast path of the forward distortion), with an
//! occlusion check. The colour camera sits about 32 mm from the depth camera, so it does not
//! see everything the depth camera sees: a point hidden from it behind a nearer point would
//! otherwise take the occluder's colour. The kept points' colour-camera depths are splatted
//! into a coarse z-buffer over the colour image; a point takes the image's colour only if it is
//! within a tolerance of the nearest depth around its cell. Occluded points (and those outside
//! the colour image) take a visible grid neighbour's colour at a similar depth, else grey.

use super::Pixels;
use crate::frame::{self, CameraFrame, FrameIssue, GREY, Geometry, Status};
use crate::unproject::CameraModel;
use glam::Vec3;
use holorig_core::camera::{DistortionModel, Intrinsics};
use holorig_core::capture::{Capture, ColorImage};

/// Colour lookup parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct ColourConfig {
    /// Look colours up. Default true (off: every point stays grey).
    pub enabled: bool,
    /// Z-buffer cell edge, colour pixels. Default 2 (a depth pixel covers about 1.2 colour
    /// pixels at 720p, so cells are nearly always hit; the check looks at the 3 x 3 cells
    /// around a point so that gaps along an occluder's edge do not let its colour leak).
    pub cell_px: u32,
    /// Fixed part of the occlusion tolerance, metres. Default 0.015.
    pub occlusion_tol_m: f32,
    /// Part of the tolerance that grows with depth: this * z metres. Default 0.01.
    pub occlusion_tol_fraction: f32,
    /// Interpolate the colour image bilinearly; otherwise take the nearest pixel. Default
    /// false: a depth pixel covers about 1.2 colour pixels at 720p, so the nearest is within
    /// its footprint, and one read instead of four halves the step's time (it is bound by
    /// reads of the colour image).
    pub bilinear: bool,
    /// Passes of neighbour filling for occluded points (each pass reaches one pixel further).
    /// Default 8 (the parallax shadow behind an edge is a few depth pixels wide).
    pub fill_passes: usize,
}

impl Default for ColourConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            cell_px: 2,
            occlusion_tol_m: 0.015,
            occlusion_tol_fraction: 0.01,
            bilinear: false,
            fill_passes: 8,
        }
    }
}

/// Where a pixel's colour came from.
#[repr(u8)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ColourSource {
    /// Not a kept pixel (or colour not looked up).
    #[default]
    None = 0,
    /// Sampled from the colour image, where the colour camera sees the point.
    Sampled,
    /// Copied from a grid neighbour (the point was occluded or outside the colour image).
    Filled,
    /// Left grey.
    Grey,
}

/// Counts of one frame's colour lookup.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ColourStats {
    /// Kept points that projected into the colour image.
    pub projected: usize,
    /// Points that took the image's colour.
    pub sampled: usize,
    /// Points hidden from the colour camera by nearer points.
    pub occluded: usize,
    /// Points outside the colour image (or its model).
    pub outside: usize,
    /// Occluded or outside points coloured from a neighbour.
    pub filled: usize,
    /// Points left grey.
    pub grey: usize,
}

#[derive(Clone, Copy, Debug)]
struct Projected {
    pixel: u32,
    /// The colour image's pixel nearest (u, v), row-major.
    texel: u32,
    u: f32,
    v: f32,
    z: f32,
    /// Z-buffer cell: row << 16 | column while projecting, then its index in the z-buffer's box.
    cell: u32,
}

/// Reused buffers of the colour step (one per camera).
#[derive(Clone, Debug, Default)]
pub struct ColourScratch {
    sources: Vec<ColourSource>,
    zbuf: Vec<f32>,
    /// Row minima of the z-buffer.
    zmin: Vec<f32>,
    projected: Vec<Projected>,
    pending: Vec<u32>,
}

impl ColourScratch {
    /// Where each kept pixel's colour came from in the last lookup (other pixels' entries are
    /// stale).
    pub fn sources(&self) -> &[ColourSource] {
        &self.sources
    }
}

/// The colour camera's model in f32, for projecting many depth-camera points.
#[derive(Clone, Copy, Debug)]
pub struct ColourProjector {
    rot: [Vec3; 3],
    trans: Vec3,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    k: [f32; 6],
    p1: f32,
    p2: f32,
    codx: f32,
    cody: f32,
    tangential: f32,
    max_r2: f32,
    width: f32,
    height: f32,
}

impl ColourProjector {
    /// From a camera model (depth-to-colour extrinsics and colour intrinsics).
    pub fn new(model: &CameraModel) -> Self {
        let k: &Intrinsics = &model.color;
        let r = if k.metric_radius > 0.0 {
            k.metric_radius
        } else {
            holorig_core::camera::DEFAULT_METRIC_RADIUS
        };
        Self {
            rot: model.depth_to_color_f32.0,
            trans: model.depth_to_color_f32.1,
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            k: k.k.map(|c| c as f32),
            p1: k.p1 as f32,
            p2: k.p2 as f32,
            codx: k.codx as f32,
            cody: k.cody as f32,
            tangential: match k.model {
                DistortionModel::BrownConrady => 2.0,
                DistortionModel::Rational6Kt => 1.0,
            },
            max_r2: (r * r) as f32,
            width: k.width as f32,
            height: k.height as f32,
        }
    }

    /// Project a depth-camera point (metres) to colour pixel coordinates and its depth in the
    /// colour camera (metres): the f32 twin of [`Intrinsics::project_to_image`] after the
    /// depth-to-colour transform. `None` behind the camera, outside the metric radius or
    /// outside the image.
    #[inline]
    pub fn project(&self, p: Vec3) -> Option<[f32; 3]> {
        let (uvz, inside) = self.lane(p.x, p.y, p.z);
        inside.then_some(uvz)
    }

    /// [`Self::project`] of up to [`LANES`] points given by coordinate (`p[0]` the x of each,
    /// then y, z; metres), lane by lane without branches (so that it compiles to vector
    /// instructions) and with the same results: a lane's `inside` is false where `project`
    /// gives `None`, and its other outputs are then meaningless.
    #[inline]
    pub fn project_lanes(&self, p: &[[f32; LANES]; 3]) -> Lanes {
        let mut out = Lanes::default();
        let points = p[0].iter().zip(&p[1]).zip(&p[2]);
        for (j, ((&x, &y), &z)) in points.enumerate() {
            let ([u, v, z], inside) = self.lane(x, y, z);
            out.inside[j] = inside;
            (out.u[j], out.v[j], out.z[j]) = (u, v, z);
        }
        out
    }

    /// One point's (u, v, colour-camera z) and whether it lands in the image, without
    /// branches: the outputs are meaningless where it does not.
    #[inline(always)]
    fn lane(&self, x: f32, y: f32, z: f32) -> ([f32; 3], bool) {
        let r = &self.rot;
        let pcx = r[0].x * x + r[1].x * y + r[2].x * z + self.trans.x;
        let pcy = r[0].y * x + r[1].y * y + r[2].y * z + self.trans.y;
        let pcz = r[0].z * x + r[1].z * y + r[2].z * z + self.trans.z;
        // False for NaN too, as for `within` below.
        let front = pcz > 0.0;
        let iz = 1.0 / pcz;
        let (x, y) = (pcx * iz - self.codx, pcy * iz - self.cody);
        let (x2, y2, xy) = (x * x, y * y, x * y);
        let rs = x2 + y2;
        let within = rs <= self.max_r2;
        let [k1, k2, k3, k4, k5, k6] = self.k;
        let a = 1.0 + rs * (k1 + rs * (k2 + rs * k3));
        let b = 1.0 + rs * (k4 + rs * (k5 + rs * k6));
        let d = if b != 0.0 { a / b } else { a };
        let xd = x * d + (rs + 2.0 * x2) * self.p2 + self.tangential * xy * self.p1;
        let yd = y * d + (rs + 2.0 * y2) * self.p1 + self.tangential * xy * self.p2;
        let u = (xd + self.codx) * self.fx + self.cx;
        let v = (yd + self.cody) * self.fy + self.cy;
        let inside = (u >= -0.5) & (v >= -0.5) & (u < self.width - 0.5) & (v < self.height - 0.5);
        ([u, v, pcz], front & within & inside)
    }
}

/// Points [`ColourProjector::project_lanes`] takes at once.
pub const LANES: usize = 8;

/// Colour pixel coordinates and colour-camera depths (metres) of [`LANES`] points, and which
/// of them land inside the image.
#[derive(Clone, Copy, Debug, Default)]
pub struct Lanes {
    /// Column, colour pixels.
    pub u: [f32; LANES],
    /// Row, colour pixels.
    pub v: [f32; LANES],
    /// Depth in the colour camera, metres.
    pub z: [f32; LANES],
    /// Where `project` gives a pixel.
    pub inside: [bool; LANES],
}

/// The multiplier of [`per_cell`] for cells `cell` pixels wide (1 to 65535).
fn cell_recip(cell: u32) -> u64 {
    (1u64 << 32).div_ceil(u64::from(cell.clamp(1, u16::MAX as u32)))
}

/// floor(`n` / cell) as (n * ceil(2^32 / cell)) >> 32: exact for n and cell below 2^16 (the
/// error term n * (m * cell - 2^32) / 2^32 stays below one step of n / cell), which every
/// colour pixel coordinate is.
#[inline]
fn per_cell(n: u32, recip: u64) -> u32 {
    ((u64::from(n) * recip) >> 32) as u32
}

/// Bilinear (r, g, b) of a BGRA image at pixel coordinates (u, v) (pixel centres at integers).
#[inline]
fn sample(img: &ColorImage, u: f32, v: f32) -> [u8; 3] {
    let (w, h) = (img.width as usize, img.height as usize);
    let uf = u.clamp(0.0, (w - 1) as f32);
    let vf = v.clamp(0.0, (h - 1) as f32);
    let (u0, v0) = (uf as usize, vf as usize);
    let (u1, v1) = ((u0 + 1).min(w - 1), (v0 + 1).min(h - 1));
    let (fu, fv) = (uf - u0 as f32, vf - v0 as f32);
    let px = |uu: usize, vv: usize| 4 * (vv * w + uu);
    let (a, b, c, d) = (px(u0, v0), px(u1, v0), px(u0, v1), px(u1, v1));
    let bgra = &img.bgra;
    let mut out = [0u8; 3];
    for (ch, o) in out.iter_mut().enumerate() {
        // Output channel ch (r, g, b) is byte 2 - ch of BGRA.
        let k = 2 - ch;
        let top = bgra[a + k] as f32 * (1.0 - fu) + bgra[b + k] as f32 * fu;
        let bot = bgra[c + k] as f32 * (1.0 - fu) + bgra[d + k] as f32 * fu;
        *o = (top * (1.0 - fv) + bot * fv + 0.5) as u8;
    }
    out
}

/// Colour the kept points among `pixels` of `frame` from `capture`'s colour image (see the module docs).
/// A list of pixels must hold every kept pixel: the fill from neighbours reads the sources of
/// kept neighbours, which are fresh only for the pixels looked at. Without a colour image, or
/// with one of the wrong size, the points stay grey and [`FrameIssue::ColorMissing`] or
/// [`FrameIssue::ColorSizeMismatch`] is noted.
pub fn apply(
    model: &CameraModel,
    capture: &Capture,
    cfg: &ColourConfig,
    scratch: &mut ColourScratch,
    frame: &mut CameraFrame,
    pixels: Pixels,
) -> ColourStats {
    let parts = frame.parts();
    let out = Written {
        colors: parts.colors,
        issues: parts.issues,
    };
    apply_to(model, capture, cfg, scratch, &parts.geometry, out, pixels)
}

/// What the colour step writes of a frame.
pub(crate) struct Written<'a> {
    pub(crate) colors: &'a mut Vec<[u8; 3]>,
    pub(crate) issues: &'a mut Vec<FrameIssue>,
}

/// [`apply`] on a frame's parts: reads the geometry, writes the colours and issues.
pub(crate) fn apply_to(
    model: &CameraModel,
    capture: &Capture,
    cfg: &ColourConfig,
    scratch: &mut ColourScratch,
    geometry: &Geometry,
    out: Written,
    pixels: Pixels,
) -> ColourStats {
    let Written { colors, issues } = out;
    let frame = geometry;
    let mut stats = ColourStats::default();
    let n = frame.len();
    if colors.len() != n {
        colors.resize(n, GREY);
    }
    let colors = &mut colors[..];
    // Every kept pixel looked at gets its source below, and only kept pixels' sources are
    // read, so a list of pixels (which holds every kept pixel: the preprocessor's) leaves the
    // others as they were rather than clearing the grid each frame.
    if scratch.sources.len() != n || matches!(pixels, Pixels::All) {
        scratch.sources.clear();
        scratch.sources.resize(n, ColourSource::None);
    }
    scratch.projected.clear();
    scratch.pending.clear();
    let image = match &capture.color {
        None => {
            frame::note(issues, FrameIssue::ColorMissing);
            None
        }
        Some(img)
            if img.width != model.color.width
                || img.height != model.color.height
                || img.bgra.len() != 4 * img.width as usize * img.height as usize
                || img.width == 0
                || img.height == 0 =>
        {
            frame::note(issues, FrameIssue::ColorSizeMismatch);
            None
        }
        Some(img) => Some(img),
    };
    let Some(img) = image else {
        pixels.each(n, |i| {
            if frame.status[i] == Status::Kept {
                colors[i] = GREY;
                scratch.sources[i] = ColourSource::Grey;
                stats.grey += 1;
            }
        });
        return stats;
    };

    let proj = ColourProjector::new(model);
    let cell = cfg.cell_px.max(1);
    let recip = cell_recip(cell);
    let per_cell = |n: u32| per_cell(n, recip);
    // Cell bounds of the projected points: the z-buffer covers only them (the object fills
    // a small part of the colour image), with one cell of margin all round so the 3 x 3 test
    // needs no bounds checks.
    let (mut c0, mut c1) = ([u32::MAX; 2], [0u32; 2]);
    // The kept points are projected eight at a time, lane by lane without branches, so that
    // the projection compiles to vector instructions; the results are then taken one by one.
    let mut chunk = [0u32; LANES];
    let mut len = 0;
    let mut take = |chunk: &[u32], scratch: &mut ColourScratch, stats: &mut ColourStats| {
        let mut p = [[0.0f32; LANES]; 3];
        for (k, &i) in chunk.iter().enumerate() {
            let q = frame.points[i as usize];
            (p[0][k], p[1][k], p[2][k]) = (q.x, q.y, q.z);
        }
        let lanes = proj.project_lanes(&p);
        for (k, &i) in chunk.iter().enumerate() {
            if !lanes.inside[k] {
                stats.outside += 1;
                scratch.sources[i as usize] = ColourSource::None;
                scratch.pending.push(i);
                continue;
            }
            let (u, v, z) = (lanes.u[k], lanes.v[k], lanes.z[k]);
            // Inside the image: rounding gives a pixel in [0, width) x [0, height). The float
            // to integer conversions (several instructions each, as Rust saturates) are done
            // once per point: the image's pixel for the sample, and from it the cell by an
            // integer multiply rather than a division. The cell is computed once, so the
            // splat and the test agree.
            let (pu, pv) = ((u + 0.5) as u32, (v + 0.5) as u32);
            let (cu, cv) = (per_cell(pu), per_cell(pv));
            c0 = [c0[0].min(cu), c0[1].min(cv)];
            c1 = [c1[0].max(cu), c1[1].max(cv)];
            scratch.projected.push(Projected {
                pixel: i,
                texel: pv * img.width + pu,
                u,
                v,
                z,
                cell: cv << 16 | cu,
            });
        }
    };
    pixels.each(n, |i| {
        if frame.status[i] != Status::Kept {
            return;
        }
        chunk[len] = i as u32;
        len += 1;
        if len == LANES {
            take(&chunk, scratch, &mut stats);
            len = 0;
        }
    });
    take(&chunk[..len], scratch, &mut stats);
    stats.projected = scratch.projected.len();
    if scratch.projected.is_empty() {
        fill_from_neighbours(frame, colors, cfg, scratch, &mut stats);
        return stats;
    }
    let bw = (c1[0] - c0[0] + 3) as usize;
    let bh = (c1[1] - c0[1] + 3) as usize;
    let local =
        |c: u32| ((c >> 16) - c0[1] + 1) as usize * bw + ((c & 0xFFFF) - c0[0] + 1) as usize;
    scratch.zbuf.clear();
    scratch.zbuf.resize(bw * bh, f32::INFINITY);
    // Each point's cell becomes its index in the box once, for the splat and the test.
    for q in &mut scratch.projected {
        let k = local(q.cell);
        q.cell = k as u32;
        let zb = &mut scratch.zbuf[k];
        *zb = zb.min(q.z);
    }
    // The nearest depth of the 3 x 3 cells around each cell, by a separable min filter over
    // the (small) box, rather than nine reads per point: `zmin` holds the rows' 3-wide minima,
    // then `zbuf` the columns' of those.
    min3_rows(&scratch.zbuf, bw, &mut scratch.zmin);
    min3_columns(&scratch.zmin, bw, &mut scratch.zbuf);
    let zbuf = &scratch.zbuf;
    for q in &scratch.projected {
        let zmin = zbuf[q.cell as usize];
        let tol = cfg.occlusion_tol_m + cfg.occlusion_tol_fraction * q.z;
        let i = q.pixel as usize;
        if q.z <= zmin + tol {
            colors[i] = if cfg.bilinear {
                sample(img, q.u, q.v)
            } else {
                // Inside the image, so the rounded pixel is too.
                img.rgb_at(q.texel as usize)
            };
            scratch.sources[i] = ColourSource::Sampled;
            stats.sampled += 1;
        } else {
            stats.occluded += 1;
            scratch.sources[i] = ColourSource::None;
            scratch.pending.push(q.pixel);
        }
    }
    fill_from_neighbours(frame, colors, cfg, scratch, &mut stats);
    stats
}

/// `out[k]` = the least of `z[k - 1..=k + 1]` within each row of `w` cells (the row's ends
/// take the two they have).
fn min3_rows(z: &[f32], w: usize, out: &mut Vec<f32>) {
    out.clear();
    out.resize(z.len(), f32::INFINITY);
    for (zr, or) in z.chunks_exact(w).zip(out.chunks_exact_mut(w)) {
        if w < 3 {
            let m = zr.iter().fold(f32::INFINITY, |a, &b| a.min(b));
            or.fill(m);
            continue;
        }
        or[0] = zr[0].min(zr[1]);
        or[w - 1] = zr[w - 2].min(zr[w - 1]);
        // The inside of the row from three shifted slices: no index checks, vector code.
        for (((o, a), b), c) in or[1..w - 1].iter_mut().zip(zr).zip(&zr[1..]).zip(&zr[2..]) {
            *o = a.min(*b).min(*c);
        }
    }
}

/// `out[k]` = the least of the cells above, at and below `k` in `z` (rows of `w` cells; the
/// first and last rows take the two they have).
fn min3_columns(z: &[f32], w: usize, out: &mut [f32]) {
    let h = z.len() / w.max(1);
    for r in 0..h {
        let above = &z[r.saturating_sub(1) * w..][..w];
        let at = &z[r * w..][..w];
        let below = &z[(r + 1).min(h - 1) * w..][..w];
        let o = &mut out[r * w..][..w];
        for k in 0..w {
            o[k] = above[k].min(at[k]).min(below[k]);
        }
    }
}

/// Give pending (occluded or outside) points the colour of a 4-neighbour on the same surface
/// that has one, growing one pixel per pass; the rest go grey.
fn fill_from_neighbours(
    frame: &Geometry,
    colors: &mut [[u8; 3]],
    cfg: &ColourConfig,
    scratch: &mut ColourScratch,
    stats: &mut ColourStats,
) {
    let w = frame.width;
    let grid = crate::frame::GridIndex::new(w);
    let n = frame.len();
    for _ in 0..cfg.fill_passes {
        if scratch.pending.is_empty() {
            break;
        }
        let before = scratch.pending.len();
        let sources = &mut scratch.sources;
        scratch.pending.retain(|&pixel| {
            let i = pixel as usize;
            let z = frame.points[i].z;
            let tol = cfg.occlusion_tol_m + cfg.occlusion_tol_fraction * z;
            let (u, v) = grid.uv(i);
            let nbrs = [
                (u > 0).then(|| i - 1),
                (u + 1 < w).then(|| i + 1),
                (v > 0).then(|| i - w),
                (i + w < n).then(|| i + w),
            ];
            for j in nbrs.into_iter().flatten() {
                let ok = matches!(sources[j], ColourSource::Sampled | ColourSource::Filled)
                    && frame.status[j] == Status::Kept
                    && (frame.points[j].z - z).abs() <= tol;
                if ok {
                    colors[i] = colors[j];
                    sources[i] = ColourSource::Filled;
                    return false;
                }
            }
            true
        });
        stats.filled += before - scratch.pending.len();
        if scratch.pending.len() == before {
            break;
        }
    }
    for &pixel in &scratch.pending {
        colors[pixel as usize] = GREY;
        scratch.sources[pixel as usize] = ColourSource::Grey;
    }
    stats.grey += scratch.pending.len();
    scratch.pending.clear();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cell_of_a_pixel_is_its_integer_quotient() {
        for cell in (1..=17).chain([31, 64, 255, 1000, 65535]) {
            let recip = cell_recip(cell);
            for n in 0..=u16::MAX as u32 {
                assert_eq!(per_cell(n, recip), n / cell, "{n} / {cell}");
            }
        }
        // A zero cell size is taken as one.
        assert_eq!(per_cell(77, cell_recip(0)), 77);
    }

    #[test]
    fn the_min_filters_take_the_least_of_each_cells_three_neighbours() {
        let mut rnd = crate::frame::xorshift(0x1234_5678);
        for (w, h) in [(1, 1), (1, 4), (2, 3), (3, 1), (3, 3), (7, 5), (40, 9)] {
            let z: Vec<f32> = (0..w * h)
                .map(|_| {
                    let x = rnd();
                    if x.is_multiple_of(5) {
                        f32::INFINITY
                    } else {
                        (x % 1000) as f32 * 1e-3
                    }
                })
                .collect();
            let at = |u: isize, v: isize| {
                let inside = (0..w as isize).contains(&u) && (0..h as isize).contains(&v);
                if inside {
                    z[v as usize * w + u as usize]
                } else {
                    f32::INFINITY
                }
            };
            let mut rows = Vec::new();
            min3_rows(&z, w, &mut rows);
            let mut both = vec![0.0; w * h];
            min3_columns(&rows, w, &mut both);
            for v in 0..h as isize {
                for u in 0..w as isize {
                    let row = [-1, 0, 1]
                        .map(|d| at(u + d, v))
                        .into_iter()
                        .fold(f32::INFINITY, f32::min);
                    let all = (-1..=1)
                        .flat_map(|dv| (-1..=1).map(move |du| (du, dv)))
                        .map(|(du, dv)| at(u + du, v + dv))
                        .fold(f32::INFINITY, f32::min);
                    let k = v as usize * w + u as usize;
                    assert_eq!(rows[k], row, "row minimum at ({u}, {v}) of {w}x{h}");
                    assert_eq!(both[k], all, "3 x 3 minimum at ({u}, {v}) of {w}x{h}");
                }
            }
        }
    }
}
