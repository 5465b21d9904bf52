//! The paper's normals (Sec. 2, Fig. 6): for each point of a cloud, its N = 10 nearest
//! neighbours; a Delaunay triangulation of the point and its neighbours; the normal of each
//! triangle of the point's 1-ring; their mean, oriented toward the camera that saw the point.
//!
//! The neighbourhood is triangulated in its tangent plane (principal axes of the neighbourhood)
//! with an incremental Bowyer-Watson in f64 on fixed-size arrays: nothing allocates per point,
//! and the points are processed in parallel.

use crate::knn::{KdTree, MAX_K, Neighbours};
use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// Parameters of [`PaperNormals::compute`].
#[derive(Clone, Debug, PartialEq)]
pub struct PaperNormalConfig {
    /// Nearest neighbours per point (the paper's N; at most [`MAX_K`]).
    pub neighbours: usize,
}

impl Default for PaperNormalConfig {
    fn default() -> Self {
        Self { neighbours: 10 }
    }
}

/// Where each point was seen from, to orient its normal toward (world frame, metres).
#[derive(Clone, Copy, Debug)]
pub enum View<'a> {
    /// One view point for every point.
    Point(Vec3),
    /// A view point per point (same length as the points).
    PerPoint(&'a [Vec3]),
    /// A camera index per point into a table of camera centres.
    PerCamera {
        /// Camera index of each point.
        camera: &'a [u8],
        /// Centre of each camera.
        centres: &'a [Vec3],
    },
}

impl View<'_> {
    /// Point `i`'s view point, `None` where the caller gave none.
    fn at(&self, i: usize) -> Option<Vec3> {
        match self {
            View::Point(c) => Some(*c),
            View::PerPoint(v) => v.get(i).copied(),
            View::PerCamera { camera, centres } => camera
                .get(i)
                .and_then(|&c| centres.get(c as usize).copied()),
        }
    }
}

/// The paper's normals, with the kd-tree it reuses from cloud to cloud.
#[derive(Clone, Debug, Default)]
pub struct PaperNormals {
    tree: KdTree,
}

impl PaperNormals {
    /// A new estimator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Normals of `points` (metres) into `out` (resized to match): unit, facing each point's
    /// view point, zero where undefined (fewer than 2 distinct neighbours, a degenerate
    /// neighbourhood, or no view point). Never NaN.
    pub fn compute(
        &mut self,
        points: &[Vec3],
        view: View<'_>,
        config: &PaperNormalConfig,
        out: &mut Vec<Vec3>,
    ) {
        self.tree.build(points);
        out.clear();
        out.resize(points.len(), Vec3::ZERO);
        let k = config.neighbours.min(MAX_K);
        let tree = &self.tree;
        out.par_iter_mut()
            .enumerate()
            .for_each_init(Neighbours::default, |nb, (i, n)| {
                let p = points[i];
                let Some(eye) = view.at(i) else { return };
                if !p.is_finite() || !eye.is_finite() {
                    return;
                }
                tree.nearest(p, k, Some(i as u32), nb);
                *n = point_normal(points, p, nb, eye);
            });
    }
}

/// Most triangulation vertices: the point, its neighbours and the super-triangle.
const MAXV: usize = MAX_K + 4;
/// Bowyer-Watson holds at most 2V - 5 triangles; room to spare.
const MAXT: usize = 2 * MAXV + 8;

/// The mean 1-ring normal of `p` among its neighbours `nb`, oriented toward `eye`.
fn point_normal(points: &[Vec3], p: Vec3, nb: &Neighbours, eye: Vec3) -> Vec3 {
    if nb.len() < 2 {
        return Vec3::ZERO;
    }
    let pd = p.as_dvec3();
    // Local f64 coordinates about the query point: vertex 0 is the point itself.
    let mut q = [DVec3::ZERO; MAXV];
    let mut n = 1;
    for &j in nb.indices() {
        q[n] = points[j as usize].as_dvec3() - pd;
        n += 1;
    }
    let Some((e1, e2)) = tangent_frame(&q[..n]) else {
        return Vec3::ZERO;
    };
    let scale = q[..n].iter().map(|v| v.length()).fold(0.0, f64::max);
    if scale.is_nan() || scale <= 0.0 {
        return Vec3::ZERO;
    }
    let mut uv = [[0.0f64; 2]; MAXV];
    for (t, v) in uv.iter_mut().zip(&q[..n]) {
        *t = [v.dot(e1) / scale, v.dot(e2) / scale];
    }
    let mut dt = Delaunay::default();
    if !dt.triangulate(&uv[..n]) {
        return Vec3::ZERO;
    }
    let mut sum = DVec3::ZERO;
    for t in dt.real_triangles() {
        if !t.contains(&0) {
            continue;
        }
        let [a, b, c] = t.map(|i| q[i as usize]);
        // Counter-clockwise in (e1, e2) with e1 x e2 = e3: the face normal is along +e3.
        if let Some(f) = (b - a).cross(c - a).try_normalize() {
            sum += f;
        }
    }
    let Some(m) = sum.try_normalize() else {
        return Vec3::ZERO;
    };
    let m = if m.dot(eye.as_dvec3() - pd) < 0.0 {
        -m
    } else {
        m
    };
    let m = m.as_vec3();
    if m.is_finite() { m } else { Vec3::ZERO }
}

/// The tangent plane's axes (largest principal axis, then the one making a right-handed frame
/// with the smallest, the normal).
fn tangent_frame(q: &[DVec3]) -> Option<(DVec3, DVec3)> {
    let c = q.iter().copied().sum::<DVec3>() / q.len() as f64;
    let mut a = [[0.0f64; 3]; 3];
    for v in q {
        let d = (*v - c).to_array();
        for (r, row) in a.iter_mut().enumerate() {
            for (s, x) in row.iter_mut().enumerate() {
                *x += d[r] * d[s];
            }
        }
    }
    let (vals, vecs) = eigen_sym3(a);
    let col = |k: usize| DVec3::new(vecs[0][k], vecs[1][k], vecs[2][k]);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&x, &y| vals[y].total_cmp(&vals[x]));
    let e1 = col(order[0]).try_normalize()?;
    let e3 = col(order[2]).try_normalize()?;
    let e2 = e3.cross(e1).try_normalize()?;
    Some((e1, e2))
}

/// Eigenvalues and eigenvectors (columns) of a symmetric 3x3 matrix, by cyclic Jacobi.
pub(crate) fn eigen_sym3(mut a: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let scale = a[0][0].abs() + a[1][1].abs() + a[2][2].abs();
    for _ in 0..32 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off.is_nan() || off <= 1e-15 * scale {
            break;
        }
        for (p, r) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][r] == 0.0 {
                continue;
            }
            let theta = (a[r][r] - a[p][p]) / (2.0 * a[p][r]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for row in a.iter_mut() {
                let (x, y) = (row[p], row[r]);
                row[p] = c * x - s * y;
                row[r] = s * x + c * y;
            }
            let (mut rp, mut rr) = (a[p], a[r]);
            for (x, y) in rp.iter_mut().zip(rr.iter_mut()) {
                (*x, *y) = (c * *x - s * *y, s * *x + c * *y);
            }
            (a[p], a[r]) = (rp, rr);
            for row in v.iter_mut() {
                let (x, y) = (row[p], row[r]);
                row[p] = c * x - s * y;
                row[r] = s * x + c * y;
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2]], v)
}

#[derive(Clone, Copy, Default)]
struct Tri {
    v: [u8; 3],
    /// Circumcircle centre and squared radius (infinite for a degenerate triangle).
    cx: f64,
    cy: f64,
    r2: f64,
}

/// Incremental Bowyer-Watson over at most `MAXV - 3` points, on fixed arrays.
struct Delaunay {
    p: [[f64; 2]; MAXV],
    n: usize,
    tris: [Tri; MAXT],
    nt: usize,
}

impl Default for Delaunay {
    fn default() -> Self {
        Self {
            p: [[0.0; 2]; MAXV],
            n: 0,
            tris: [Tri::default(); MAXT],
            nt: 0,
        }
    }
}

impl Delaunay {
    /// Triangulate `pts` (coordinates about 1 in size). Points nearly equal to one already
    /// inserted are skipped. False when the arrays would overflow.
    fn triangulate(&mut self, pts: &[[f64; 2]]) -> bool {
        let m = pts.len().min(MAXV - 3);
        // A super-triangle far outside the unit disc the points lie in, vertices m..m+3.
        self.p[m] = [-100.0, -100.0];
        self.p[m + 1] = [100.0, -100.0];
        self.p[m + 2] = [0.0, 100.0];
        self.n = m;
        self.nt = 0;
        self.push([m as u8, m as u8 + 1, m as u8 + 2]);
        let mut seen = 0;
        'points: for (i, &x) in pts[..m].iter().enumerate() {
            self.p[i] = x;
            for y in &pts[..seen] {
                if (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) < 1e-18 {
                    continue 'points;
                }
            }
            seen = i + 1;
            if !self.insert(i as u8) {
                return false;
            }
        }
        true
    }

    fn push(&mut self, v: [u8; 3]) -> bool {
        if self.nt == MAXT {
            return false;
        }
        let [a, b, c] = v.map(|i| self.p[i as usize]);
        let d = 2.0 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]));
        let (a2, b2, c2) = (
            a[0] * a[0] + a[1] * a[1],
            b[0] * b[0] + b[1] * b[1],
            c[0] * c[0] + c[1] * c[1],
        );
        let mut t = Tri {
            v,
            cx: 0.0,
            cy: 0.0,
            r2: f64::INFINITY,
        };
        if d.abs() > 1e-300 {
            t.cx = (a2 * (b[1] - c[1]) + b2 * (c[1] - a[1]) + c2 * (a[1] - b[1])) / d;
            t.cy = (a2 * (c[0] - b[0]) + b2 * (a[0] - c[0]) + c2 * (b[0] - a[0])) / d;
            t.r2 = (a[0] - t.cx).powi(2) + (a[1] - t.cy).powi(2);
            if !t.r2.is_finite() {
                t.r2 = f64::INFINITY;
            }
        }
        self.tris[self.nt] = t;
        self.nt += 1;
        true
    }

    fn insert(&mut self, i: u8) -> bool {
        let x = self.p[i as usize];
        // The cavity: triangles whose circumcircle holds the point, moved out of the list.
        let mut bad = [[0u8; 3]; MAXT];
        let (mut nb, mut keep) = (0, 0);
        for t in 0..self.nt {
            let tri = self.tris[t];
            if (x[0] - tri.cx).powi(2) + (x[1] - tri.cy).powi(2) < tri.r2 {
                bad[nb] = tri.v;
                nb += 1;
            } else {
                self.tris[keep] = tri;
                keep += 1;
            }
        }
        self.nt = keep;
        // Its boundary: edges of bad triangles that no other bad triangle shares (a shared
        // edge appears reversed in its neighbour, both being counter-clockwise).
        for (t, v) in bad[..nb].iter().enumerate() {
            for e in 0..3 {
                let (a, b) = (v[e], v[(e + 1) % 3]);
                let shared = bad[..nb]
                    .iter()
                    .enumerate()
                    .any(|(s, w)| s != t && (0..3).any(|f| w[f] == b && w[(f + 1) % 3] == a));
                if !shared && !self.push([a, b, i]) {
                    return false;
                }
            }
        }
        true
    }

    /// Triangles with no super-triangle vertex.
    fn real_triangles(&self) -> impl Iterator<Item = [u8; 3]> + '_ {
        let n = self.n as u8;
        self.tris[..self.nt]
            .iter()
            .map(|t| t.v)
            .filter(move |v| v.iter().all(|&i| i < n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::rng::Rng;

    fn angle_deg(a: Vec3, b: Vec3) -> f32 {
        a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn jacobi_diagonalises() {
        let a = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 1.0]];
        let (vals, v) = eigen_sym3(a);
        for k in 0..3 {
            for r in 0..3 {
                let av: f64 = (0..3).map(|s| a[r][s] * v[s][k]).sum();
                assert!((av - vals[k] * v[r][k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn delaunay_of_a_square_with_centre_has_four_triangles_around_it() {
        let pts = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]];
        let mut dt = Delaunay::default();
        assert!(dt.triangulate(&pts));
        let ring: Vec<_> = dt.real_triangles().filter(|t| t.contains(&0)).collect();
        assert_eq!(ring.len(), 4);
        assert_eq!(dt.real_triangles().count(), 4);
    }

    /// A jittered plane z = 0.2 x - 0.1 y sampled on about a 5 mm lattice.
    fn plane(rng: &mut Rng) -> Vec<Vec3> {
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let x = 0.005 * (i as f64 + 0.4 * rng.uniform());
                let y = 0.005 * (j as f64 + 0.4 * rng.uniform());
                pts.push(Vec3::new(x as f32, y as f32, (0.2 * x - 0.1 * y) as f32));
            }
        }
        pts
    }

    #[test]
    fn plane_normals_are_exact_and_face_the_view_point() {
        let mut rng = Rng::new(3);
        let pts = plane(&mut rng);
        let truth = Vec3::new(-0.2, 0.1, 1.0).normalize();
        let mut est = PaperNormals::new();
        let mut out = Vec::new();
        let cfg = PaperNormalConfig::default();
        for (eye, want) in [
            (Vec3::new(0.1, 0.1, 1.0), truth),
            (Vec3::new(0.1, 0.1, -1.0), -truth),
        ] {
            est.compute(&pts, View::Point(eye), &cfg, &mut out);
            let mean = out.iter().map(|n| angle_deg(*n, want)).sum::<f32>() / out.len() as f32;
            assert!(mean < 0.1, "mean error {mean} deg");
        }
    }

    #[test]
    fn sphere_normals_are_within_a_degree() {
        // Fibonacci sphere, r = 0.2 m, about 5 mm spacing; each point seen from outside.
        let n = 6000;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let pts: Vec<Vec3> = (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let a = golden * i as f64;
                (DVec3::new(r * a.cos(), r * a.sin(), z) * 0.2).as_vec3()
            })
            .collect();
        let eyes: Vec<Vec3> = pts.iter().map(|p| *p * 5.0).collect();
        let mut out = Vec::new();
        PaperNormals::new().compute(
            &pts,
            View::PerPoint(&eyes),
            &PaperNormalConfig::default(),
            &mut out,
        );
        let errs: Vec<f32> = pts
            .iter()
            .zip(&out)
            .map(|(p, n)| angle_deg(*n, p.normalize()))
            .collect();
        let mean = errs.iter().sum::<f32>() / n as f32;
        let max = errs.iter().copied().fold(0.0, f32::max);
        assert!(mean < 1.0 && max < 5.0, "mean {mean} max {max} deg");
    }

    #[test]
    fn degenerate_input_gives_zero_never_nan() {
        let mut est = PaperNormals::new();
        let mut out = vec![Vec3::ONE; 3];
        let cfg = PaperNormalConfig::default();
        let eye = View::Point(Vec3::Z);
        est.compute(&[], eye, &cfg, &mut out);
        assert!(out.is_empty());
        for pts in [
            vec![Vec3::splat(0.3); 20],
            (0..20).map(|i| Vec3::X * i as f32 * 0.01).collect(),
            vec![Vec3::ZERO, Vec3::X],
            vec![Vec3::ZERO, Vec3::NAN, Vec3::X, Vec3::Y],
        ] {
            est.compute(&pts, eye, &cfg, &mut out);
            assert_eq!(out.len(), pts.len());
            assert!(out.iter().all(|n| n.is_finite()));
            if pts.len() != 4 {
                assert!(out.iter().all(|n| *n == Vec3::ZERO), "{pts:?} -> {out:?}");
            }
        }
        // No view point for a point: zero.
        let pts = plane(&mut Rng::new(1));
        est.compute(&pts, View::PerPoint(&[]), &cfg, &mut out);
        assert!(out.iter().all(|n| *n == Vec3::ZERO));
    }
}
