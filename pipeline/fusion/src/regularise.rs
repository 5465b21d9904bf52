//! Regularisation of sparse regions (the paper's Sec. 2, Figs. 4-5, eqs. 5a-5c), per camera on
//! its organised grid.
//!
//! The grid's natural mesh (two triangles per 2x2 quad of kept pixels, none across a depth
//! discontinuity) is refined where it is sparse: a triangle whose area exceeds a threshold gets
//! a point at its circumcentre (equidistant from its three vertices, in its plane) and splits
//! into three, and the pieces are tested again. Guards:
//!
//! - a right or obtuse triangle has its circumcentre on or beyond its longest edge: the point
//!   goes to that edge's midpoint instead (for a right triangle, that *is* the circumcentre)
//!   and the triangle splits into two. The quads' triangles are nearly right-angled, so this
//!   is the common case; the midpoint is shared with the triangle across the edge, which
//!   reuses it rather than inserting it twice;
//! - a degenerate (nearly collinear) triangle, whose circumcentre is at infinity, is skipped;
//! - a depth cap and a per-frame point cap bound the work on a pathological frame.
//!
//! Areas are measured in the tangent plane given by the grid normals, not of the noisy triangles.
//! An inserted point keeps the normal of the original triangle it lies in (the pieces are in
//! its plane) and takes the mean colour of the vertices it was made from. Inserted points go to
//! a separate buffer; the grid is left as it was.

use crate::frame::{CameraFrame, Status, kept_span};
use glam::{DVec3, Vec3};
use holorig_core::cloud::PointCloud;
use holorig_core::hash::IntMap;

/// Parameters of [`Regulariser`].
#[derive(Clone, Debug, PartialEq)]
pub struct RegulariseConfig {
    /// A triangle larger than this is split, m^2. Default: the square of the target point
    /// spacing of 5 mm (the merge voxel). Half of it (a right triangle with 5 mm legs) is the
    /// exact target density, but on the standard rig's noisy depth it splits ten times as many
    /// triangles (78k points a set against 7k) for a small gain in uniformity once the merge
    /// has averaged each voxel (measured with `holorig bench fusion`).
    pub max_area_m2: f32,
    /// An edge whose end depths differ by more than this fraction of the nearer depth crosses
    /// a discontinuity: its triangle is not used (dimensionless; 2% is 3 cm at 1.5 m).
    pub max_jump: f32,
    /// Most successive splits of one grid triangle.
    pub max_depth: u8,
    /// Most points inserted per frame.
    pub max_points: usize,
}

/// The target point spacing the default area threshold derives from, metres.
pub const TARGET_SPACING_M: f32 = 0.005;

impl Default for RegulariseConfig {
    fn default() -> Self {
        Self {
            max_area_m2: TARGET_SPACING_M * TARGET_SPACING_M,
            max_jump: 0.02,
            max_depth: 8,
            max_points: 100_000,
        }
    }
}

/// The points one camera's regularisation inserted, reused frame after frame.
#[derive(Clone, Debug, Default)]
pub struct Regularised {
    /// Inserted points: camera-frame positions (metres), colours, unit normals (facing the
    /// camera; zero where the triangle had none).
    pub cloud: PointCloud,
    /// Triangles split at their circumcentre.
    pub circumcentres: usize,
    /// Right or obtuse triangles split at the midpoint of their longest edge.
    pub edge_midpoints: usize,
    /// Triangles over the threshold skipped as degenerate.
    pub degenerate: usize,
    /// Triangles left over the threshold by the depth or point cap.
    pub capped: usize,
}

impl Regularised {
    fn clear(&mut self) {
        self.cloud.clear();
        self.circumcentres = 0;
        self.edge_midpoints = 0;
        self.degenerate = 0;
        self.capped = 0;
    }
}

/// Where a triangle over the threshold gets its new point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Insertion {
    /// At the circumcentre, inside the (acute) triangle.
    Circumcentre(DVec3),
    /// At the midpoint of the longest edge, the one opposite vertex `opposite` (right or
    /// obtuse triangle).
    EdgeMidpoint {
        /// Index (0..3) of the vertex opposite the edge.
        opposite: usize,
        /// The midpoint.
        point: DVec3,
    },
    /// Nearly collinear vertices (or non-finite ones): no point.
    Degenerate,
}

/// A triangle whose twice-area is below this fraction of its longest edge squared is
/// degenerate (its circumcentre is out of reach of f64).
const DEGENERATE: f64 = 1e-9;
/// An angle whose cosine is below this (about 84 deg or more) counts as right or obtuse: the
/// circumcentre is then within 10% of the circumradius of the longest edge, or beyond it.
const RIGHT_COS: f64 = 0.1;

/// The circumcentre of triangle (a, b, c): the point of its plane equidistant from the three
/// (eqs. 5a-5c), in closed form; `None` for a degenerate triangle.
pub fn circumcentre(a: DVec3, b: DVec3, c: DVec3) -> Option<DVec3> {
    if degenerate(a, b, c) {
        return None;
    }
    let (u, v) = (a - c, b - c);
    let n = u.cross(v);
    let o =
        c + (u.length_squared() * v - v.length_squared() * u).cross(n) / (2.0 * n.length_squared());
    o.is_finite().then_some(o)
}

/// True when (a, b, c) is too close to collinear, or not finite, to have a circumcentre.
fn degenerate(a: DVec3, b: DVec3, c: DVec3) -> bool {
    let (u, v) = (a - c, b - c);
    let n2 = u.cross(v).length_squared();
    let scale = u
        .length_squared()
        .max(v.length_squared())
        .max((a - b).length_squared());
    !exceeds(n2, (DEGENERATE * scale).powi(2)) || !n2.is_finite()
}

/// Where to put the point that splits triangle (a, b, c), with the guards described in the
/// module documentation.
pub fn insertion(a: DVec3, b: DVec3, c: DVec3) -> Insertion {
    let p = [a, b, c];
    for k in 0..3 {
        let (x, y) = (p[(k + 1) % 3] - p[k], p[(k + 2) % 3] - p[k]);
        // cos < RIGHT_COS without a square root.
        let d = x.dot(y);
        if d < 0.0 || d * d < RIGHT_COS * RIGHT_COS * x.length_squared() * y.length_squared() {
            if degenerate(a, b, c) {
                return Insertion::Degenerate;
            }
            return Insertion::EdgeMidpoint {
                opposite: k,
                point: 0.5 * (p[(k + 1) % 3] + p[(k + 2) % 3]),
            };
        }
    }
    match circumcentre(a, b, c) {
        Some(o) => Insertion::Circumcentre(o),
        None => Insertion::Degenerate,
    }
}

/// A triangle waiting to be tested: vertex ids (grid pixel index, or grid size + index of an
/// inserted point), how many splits made it, and the normal of the grid triangle it came from.
#[derive(Clone, Copy, Debug)]
struct Pending {
    v: [u32; 3],
    depth: u8,
    normal: Vec3,
}

/// One camera's regulariser; keep it from frame to frame (its buffers are reused).
#[derive(Clone, Debug, Default)]
pub struct Regulariser {
    /// Parameters.
    pub config: RegulariseConfig,
    stack: Vec<Pending>,
    edges: IntMap<u32>,
}

impl Regulariser {
    /// A regulariser with `config`.
    pub fn new(config: RegulariseConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// Regularise `frame` (its kept points, colours and, when computed, grid normals) into
    /// `out`, replacing what it held. The frame is not changed.
    pub fn run(&mut self, frame: &CameraFrame, out: &mut Regularised) {
        out.clear();
        self.edges.clear();
        let (w, h) = (frame.width, frame.height);
        let n = w * h;
        if frame.points.len() != n
            || frame.status.len() != n
            || frame.colors.len() != n
            || frame.normals.len() != n
            || n >= u32::MAX as usize / 2
        {
            return;
        }
        let kept = |i: usize| frame.status[i] == Status::Kept;
        // The face test, squared, in f32, without a root: it runs for every grid triangle,
        // and the tangent-plane area is at most the face's, so most triangles stop there.
        let twice = 2.0 * self.config.max_area_m2;
        let limit = twice * twice;
        let span = |v: usize| kept_span(&frame.status[v * w..(v + 1) * w]);
        let mut below = if h > 0 { span(0) } else { None };
        for v in 0..h.saturating_sub(1) {
            // A quad needs kept pixels on both its rows: only the overlap of the rows' spans
            // (each row's searched once, as the lower row and then as the upper).
            let above = below;
            below = span(v + 1);
            let (Some((a0, b0)), Some((a1, b1))) = (above, below) else {
                continue;
            };
            for u in a0.max(a1).saturating_sub(1)..b0.min(b1).min(w - 2) + 1 {
                let a = v * w + u;
                let (b, c, d) = (a + 1, a + w, a + w + 1);
                let k = [kept(a), kept(b), kept(c), kept(d)];
                // Two triangles per quad on the b-c diagonal; with a corner missing, the
                // triangle of the other three.
                match k {
                    [true, true, true, true] => {
                        // Nearly every quad: both faces from the shared corners, here.
                        let p = [a, b, c, d].map(|i| frame.points[i]);
                        let f0 = (p[1] - p[0]).cross(p[2] - p[0]);
                        let f1 = (p[3] - p[1]).cross(p[2] - p[1]);
                        if exceeds_f32(f0.length_squared(), limit) {
                            self.refine(frame, [a, b, c], [p[0], p[1], p[2]], f0, out);
                        }
                        if exceeds_f32(f1.length_squared(), limit) {
                            self.refine(frame, [b, d, c], [p[1], p[3], p[2]], f1, out);
                        }
                    }
                    [false, true, true, true] => self.grid_triangle(frame, [b, d, c], out),
                    [true, false, true, true] => self.grid_triangle(frame, [a, d, c], out),
                    [true, true, false, true] => self.grid_triangle(frame, [a, b, d], out),
                    [true, true, true, false] => self.grid_triangle(frame, [a, b, c], out),
                    _ => {}
                }
            }
        }
    }

    /// Test one grid triangle and refine it while its pieces are over the threshold.
    fn grid_triangle(&mut self, frame: &CameraFrame, t: [usize; 3], out: &mut Regularised) {
        let p = t.map(|i| frame.points[i]);
        let face = (p[1] - p[0]).cross(p[2] - p[0]);
        let twice = 2.0 * self.config.max_area_m2;
        if exceeds_f32(face.length_squared(), twice * twice) {
            self.refine(frame, t, p, face, out);
        }
    }

    /// The rest of the tests of grid triangle `t` (points `p`, unnormalised face normal
    /// `face`, whose area is over the threshold), then its refinement: out of line, as few
    /// triangles get here.
    #[inline(never)]
    fn refine(
        &mut self,
        frame: &CameraFrame,
        t: [usize; 3],
        p: [Vec3; 3],
        face: Vec3,
        out: &mut Regularised,
    ) {
        let twice = 2.0 * self.config.max_area_m2;
        let jump = self.config.max_jump;
        for e in 0..3 {
            let (za, zb) = (p[e].z, p[(e + 1) % 3].z);
            if !within((za - zb).abs(), jump * za.min(zb)) {
                return;
            }
        }
        // The triangle's normal before any split: its vertices' grid normals, else its face.
        let mean = t.iter().map(|&i| frame.normals[i]).sum::<Vec3>();
        // Tangent area test on the unnormalised mean (|face . m| > 2A |m|), again squared.
        let along = face.dot(mean);
        if mean != Vec3::ZERO && !exceeds_f32(along * along, twice * twice * mean.length_squared())
        {
            return;
        }
        let normal = mean.try_normalize().unwrap_or_else(|| {
            let f = face.normalize_or_zero();
            if f.dot(p[0]) > 0.0 { -f } else { f }
        });
        if !exceeds(
            tangent_area(face.as_dvec3(), normal),
            self.config.max_area_m2 as f64,
        ) {
            return;
        }
        // Depth first, the current piece kept out of the stack: a piece pushed and popped at
        // once stalls on store forwarding, which cost a fifth of the time.
        let mut cur = Some(Pending {
            v: t.map(|i| i as u32),
            depth: 0,
            normal,
        });
        loop {
            while let Some(t) = cur {
                cur = self.split(frame, t, out);
            }
            match self.stack.pop() {
                Some(t) => cur = Some(t),
                None => break,
            }
        }
    }

    /// Split `t` if it is over the threshold; returns one piece and pushes the others.
    fn split(&mut self, frame: &CameraFrame, t: Pending, out: &mut Regularised) -> Option<Pending> {
        let n = frame.points.len();
        let pos = |id: u32| -> Vec3 {
            let id = id as usize;
            if id < n {
                frame.points[id]
            } else {
                out.cloud.positions[id - n]
            }
        };
        let color = |id: u32| -> [u8; 3] {
            let id = id as usize;
            if id < n {
                frame.colors[id]
            } else {
                out.cloud.colors[id - n]
            }
        };
        let [a, b, c] = t.v.map(|id| pos(id).as_dvec3());
        let area = tangent_area((b - a).cross(c - a), t.normal);
        if !exceeds(area, self.config.max_area_m2 as f64) {
            return None;
        }
        if t.depth >= self.config.max_depth || out.cloud.len() >= self.config.max_points {
            out.capped += 1;
            return None;
        }
        let depth = t.depth + 1;
        let normal = t.normal;
        match insertion(a, b, c) {
            Insertion::Degenerate => {
                out.degenerate += 1;
                None
            }
            Insertion::Circumcentre(o) => {
                let id = (n + out.cloud.len()) as u32;
                out.cloud
                    .push(o.as_vec3(), mean_color(t.v.map(color)), normal);
                out.circumcentres += 1;
                let [x, y, z] = t.v;
                for v in [[x, id, z], [x, y, id]] {
                    self.stack.push(Pending { v, depth, normal });
                }
                Some(Pending {
                    v: [id, y, z],
                    depth,
                    normal,
                })
            }
            Insertion::EdgeMidpoint { opposite, point } => {
                let (k, i, j) = (
                    t.v[opposite],
                    t.v[(opposite + 1) % 3],
                    t.v[(opposite + 2) % 3],
                );
                let key = (i.min(j) as u64) << 32 | i.max(j) as u64;
                let next = (n + out.cloud.len()) as u32;
                let id = *self.edges.entry(key).or_insert(next);
                if id == next {
                    let [ci, cj] = [color(i), color(j)];
                    out.cloud
                        .push(point.as_vec3(), mean_color([ci, cj]), normal);
                    out.edge_midpoints += 1;
                }
                self.stack.push(Pending {
                    v: [id, j, k],
                    depth,
                    normal,
                });
                Some(Pending {
                    v: [i, id, k],
                    depth,
                    normal,
                })
            }
        }
    }
}

/// Area (m^2) of the triangle whose edges' cross product is `cross`, projected on the plane of
/// unit normal `normal`. On the grid's smoothed normal this is the surface's area: the depth
/// noise tilts each small triangle at random and inflates its own area (by about 2x at 1.7 m
/// on the Kinect-like noise), which would regularise surfaces that are not sparse.
fn tangent_area(cross: DVec3, normal: Vec3) -> f64 {
    0.5 * cross.dot(normal.as_dvec3()).abs()
}

/// `x > limit`, false for NaN: a NaN area or jump never passes a test.
#[inline]
fn exceeds(x: f64, limit: f64) -> bool {
    x > limit
}

/// `x > limit` in f32, false for NaN.
#[inline]
fn exceeds_f32(x: f32, limit: f32) -> bool {
    x > limit
}

/// `x <= limit`, false for NaN.
#[inline]
fn within(x: f32, limit: f32) -> bool {
    x <= limit
}

/// Mean of `N` colours, rounded.
fn mean_color<const N: usize>(c: [[u8; 3]; N]) -> [u8; 3] {
    let mut s = [0u32; 3];
    for x in c {
        for (a, b) in s.iter_mut().zip(x) {
            *a += b as u32;
        }
    }
    s.map(|v| ((v + N as u32 / 2) / N as u32) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::density::{DensityScratch, density};
    use crate::normals::test_frames::sim_frame;
    use crate::normals::{GridNormalConfig, GridNormalScratch, grid_normals};
    use holorig_core::rng::Rng;
    use holorig_sim::DepthNoise;

    /// A regulariser at the exact target density: a right triangle with legs of the target
    /// spacing (half the default threshold), so that the tests see every split.
    fn exact_density() -> Regulariser {
        Regulariser::new(RegulariseConfig {
            max_area_m2: 0.5 * TARGET_SPACING_M * TARGET_SPACING_M,
            ..RegulariseConfig::default()
        })
    }

    /// A `w` x `h` grid seen through a pinhole of focal length `f` pixels, with depth `z(u, v)`
    /// (metres, NaN = not kept), normal `n(u, v)` and a colour ramp.
    fn grid(
        w: usize,
        h: usize,
        f: f32,
        z: impl Fn(usize, usize) -> f32,
        n: impl Fn(usize, usize) -> Vec3,
    ) -> CameraFrame {
        let mut frame = CameraFrame::default();
        frame.reset(0, w, h);
        for v in 0..h {
            for u in 0..w {
                let (i, d) = (v * w + u, z(u, v));
                if d.is_nan() {
                    continue;
                }
                let (x, y) = (
                    (u as f32 - w as f32 / 2.0) / f,
                    (v as f32 - h as f32 / 2.0) / f,
                );
                frame.points[i] = Vec3::new(x * d, y * d, d);
                frame.status[i] = Status::Kept;
                frame.colors[i] = [(4 * u) as u8, (4 * v) as u8, 100];
                frame.normals[i] = n(u, v);
            }
        }
        frame
    }

    fn in_bbox(p: DVec3, t: [DVec3; 3]) -> bool {
        let lo = t[0].min(t[1]).min(t[2]) - DVec3::splat(1e-12);
        let hi = t[0].max(t[1]).max(t[2]) + DVec3::splat(1e-12);
        p.is_finite() && p.cmpge(lo).all() && p.cmple(hi).all()
    }

    #[test]
    fn circumcentres_are_equidistant_and_in_the_plane() {
        let mut rng = Rng::new(11);
        let mut r = || DVec3::new(rng.uniform(), rng.uniform(), rng.uniform()) - 0.5;
        for _ in 0..1000 {
            let (a, b, c) = (r(), r(), r());
            let Some(o) = circumcentre(a, b, c) else {
                continue;
            };
            let (da, db, dc) = (o.distance(a), o.distance(b), o.distance(c));
            assert!(
                (da - db).abs() < 1e-9 && (db - dc).abs() < 1e-9,
                "{da} {db} {dc}"
            );
            let n = (b - a).cross(c - a).normalize();
            assert!((o - a).dot(n).abs() < 1e-9);
        }
    }

    #[test]
    fn guards_keep_every_point_finite_and_inside() {
        let d = DVec3::new;
        // Acute: the circumcentre itself, inside.
        let t = [d(0.0, 0.0, 1.0), d(1.0, 0.0, 1.0), d(0.4, 0.9, 1.0)];
        let Insertion::Circumcentre(o) = insertion(t[0], t[1], t[2]) else {
            panic!("acute triangle")
        };
        assert!(in_bbox(o, t));
        // Right, obtuse, needle: the midpoint of the longest edge, which is opposite the
        // right / obtuse / widest angle.
        for (t, opp) in [
            ([d(0.0, 0.0, 1.0), d(1.0, 0.0, 1.0), d(0.0, 1.0, 1.0)], 0),
            ([d(0.0, 0.0, 1.0), d(1.0, 0.0, 1.0), d(0.5, 0.1, 1.2)], 2),
            ([d(0.0, 0.0, 1.0), d(1.0, 0.0, 1.0), d(0.3, 1e-4, 1.0)], 2),
        ] {
            let ins = insertion(t[0], t[1], t[2]);
            let Insertion::EdgeMidpoint { opposite, point } = ins else {
                panic!("{t:?}: {ins:?}")
            };
            assert_eq!(opposite, opp);
            assert!(in_bbox(point, t), "{point} outside {t:?}");
            let mid = 0.5 * (t[(opp + 1) % 3] + t[(opp + 2) % 3]);
            assert!(point.distance(mid) < 1e-12);
        }
        // The circumcentre of the right triangle is that midpoint: the paper's point.
        let o = circumcentre(d(0.0, 0.0, 0.0), d(2.0, 0.0, 0.0), d(0.0, 2.0, 0.0));
        assert!(o.is_some_and(|o| o.distance(d(1.0, 1.0, 0.0)) < 1e-12));
        // Collinear, coincident, non-finite: no point.
        for t in [
            [d(0.0, 0.0, 1.0), d(1.0, 0.0, 1.0), d(3.0, 0.0, 1.0)],
            [d(0.5, 0.5, 1.0); 3],
            [d(0.0, 0.0, 1.0), d(1.0, 0.0, 1.0), d(f64::NAN, 0.0, 1.0)],
        ] {
            assert_eq!(insertion(t[0], t[1], t[2]), Insertion::Degenerate);
        }
    }

    #[test]
    fn sparse_quads_get_their_centre_once() {
        // 1 cm spacing at 1 m: each quad triangle (50 cm^2... 0.5e-4 m^2) is over the 12.5e-6
        // threshold, and its hypotenuse midpoint, the quad centre, splits it below.
        let (w, h) = (12, 9);
        let f = grid(w, h, 100.0, |_, _| 1.0, |_, _| -Vec3::Z);
        let mut out = Regularised::default();
        let mut reg = Regulariser::new(RegulariseConfig {
            max_area_m2: 0.3e-4,
            ..RegulariseConfig::default()
        });
        reg.run(&f, &mut out);
        assert_eq!(out.cloud.len(), (w - 1) * (h - 1));
        assert_eq!((out.circumcentres, out.degenerate, out.capped), (0, 0, 0));
        for (v, p) in (0..h - 1)
            .flat_map(|v| (0..w - 1).map(move |u| (u, v)))
            .zip(&out.cloud.positions)
        {
            let (a, d) = (f.points[v.1 * w + v.0], f.points[(v.1 + 1) * w + v.0 + 1]);
            assert!(p.distance(0.5 * (a + d)) < 1e-6);
        }
        assert!(out.cloud.normals.iter().all(|n| *n == -Vec3::Z));
    }

    #[test]
    fn two_planes_are_refined_but_never_bridged() {
        // Left half at 1.0 m, right half at 1.3 m, each with its own normal; 2 cm spacing so
        // that every triangle needs several splits.
        let (na, nb) = (Vec3::new(0.1, 0.0, -1.0).normalize(), -Vec3::Z);
        let f = grid(
            30,
            20,
            50.0,
            |u, _| if u < 15 { 1.0 } else { 1.3 },
            |u, _| if u < 15 { na } else { nb },
        );
        let mut out = Regularised::default();
        let mut reg = exact_density();
        reg.run(&f, &mut out);
        assert!(out.cloud.len() > 1000, "{}", out.cloud.len());
        assert_eq!((out.degenerate, out.capped), (0, 0));
        let left_x = f.points[14].x * 1.3 / 1.0;
        for ((p, n), c) in out
            .cloud
            .positions
            .iter()
            .zip(&out.cloud.normals)
            .zip(&out.cloud.colors)
        {
            assert!(p.is_finite());
            if (p.z - 1.0).abs() < 1e-5 {
                assert!(n.distance(na) < 1e-6);
            } else {
                assert!((p.z - 1.3).abs() < 1e-5, "point between the planes: {p}");
                assert!(n.distance(nb) < 1e-6);
                assert!(p.x > left_x);
            }
            assert_eq!(c[2], 100);
        }
        // Every piece ends up under the threshold: the new points are dense enough that each
        // has one within the target spacing.
        let all: Vec<Vec3> = f
            .points
            .iter()
            .copied()
            .chain(out.cloud.positions.iter().copied())
            .collect();
        let d = density(&all, 1, &mut DensityScratch::default());
        assert!(d.median_m < TARGET_SPACING_M, "{d:?}");
    }

    #[test]
    fn degenerate_frames_insert_nothing_and_the_cap_holds() {
        let mut out = Regularised::default();
        let mut reg = exact_density();
        for f in [
            CameraFrame::default(),
            grid(10, 10, 100.0, |_, _| f32::NAN, |_, _| Vec3::ZERO),
            grid(10, 10, 1e9, |_, _| 1.0, |_, _| Vec3::ZERO),
        ] {
            reg.run(&f, &mut out);
            assert!(out.cloud.is_empty());
        }
        // Collinear: every pixel on one ray's line.
        let mut f = grid(10, 10, 100.0, |_, _| 1.0, |_, _| Vec3::ZERO);
        for (i, p) in f.points.iter_mut().enumerate() {
            *p = Vec3::new(0.01 * i as f32, 0.0, 1.0);
        }
        reg.run(&f, &mut out);
        assert!(out.cloud.is_empty());
        // A grid with no normals gets face normals, facing the camera.
        let f = grid(30, 20, 50.0, |_, _| 1.0, |_, _| Vec3::ZERO);
        reg.config.max_points = 100;
        reg.run(&f, &mut out);
        assert_eq!(out.cloud.len(), 100);
        assert!(out.capped > 0);
        assert!(
            out.cloud
                .normals
                .iter()
                .all(|n| (*n - -Vec3::Z).length() < 1e-6)
        );
    }

    #[test]
    fn regularisation_evens_out_the_density_of_a_sim_frame() {
        let mut f = sim_frame(1, DepthNoise::kinect()).frame;
        grid_normals(
            &mut f,
            &GridNormalConfig::default(),
            &mut GridNormalScratch::default(),
        );
        let kept: Vec<Vec3> = (0..f.len())
            .filter(|&i| f.status[i] == Status::Kept)
            .map(|i| f.points[i])
            .collect();
        let mut out = Regularised::default();
        exact_density().run(&f, &mut out);
        let all: Vec<Vec3> = kept.iter().chain(&out.cloud.positions).copied().collect();
        let mut s = DensityScratch::default();
        // Spacing to the 4th neighbour sees the sparse direction of an oblique surface. (The
        // nearest neighbour does not: it stays the dense direction's pixel pitch, and a new
        // point at a sparse quad's centre is farther from its nearest than that pitch, so the
        // k = 1 spread grows slightly; see the profile example.)
        let (b, a) = (density(&kept, 4, &mut s), density(&all, 4, &mut s));
        eprintln!("before {b:?}\nafter  {a:?}\n{} inserted", out.cloud.len());
        assert!(a.cv < b.cv - 0.03, "cv {} -> {}", b.cv, a.cv);
        assert!(a.hole_fraction < 0.6 * b.hole_fraction);
        assert!(out.cloud.len() > kept.len() / 10 && out.cloud.len() < kept.len() / 2);
        assert_eq!((out.degenerate, out.capped), (0, 0));
        let n = &out.cloud.normals;
        assert!(n.iter().all(|n| (n.length() - 1.0).abs() < 1e-5));
    }
}
