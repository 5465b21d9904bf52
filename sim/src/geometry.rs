//! Ray casting against the primitives the synthetic scene is built from, and against triangle
//! meshes through a bounding-volume hierarchy. All in f64, metres.

use glam::DVec3;

/// A ray `origin + t * dir`, `t > 0`. `dir` need not be unit length: the synthetic cameras use
/// `(x, y, 1)` so that `t` is the depth along the optical axis.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    /// Origin, metres.
    pub origin: DVec3,
    /// Direction.
    pub dir: DVec3,
}

/// The nearest intersection found.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter.
    pub t: f64,
    /// Unit surface normal, facing against the ray.
    pub normal: DVec3,
    /// Index of the shape within its group.
    pub shape: usize,
    /// Barycentric colour weights for mesh triangles (triangle index, u, v); `None` for primitives.
    pub triangle: Option<(usize, f64, f64)>,
}

/// A solid primitive.
#[derive(Clone, Debug)]
pub enum Shape {
    /// Sphere.
    Sphere {
        /// Centre, metres.
        centre: DVec3,
        /// Radius, metres.
        radius: f64,
    },
    /// Capsule: all points within `radius` of the segment a-b.
    Capsule {
        /// Segment end, metres.
        a: DVec3,
        /// Segment end, metres.
        b: DVec3,
        /// Radius, metres.
        radius: f64,
    },
    /// Axis-aligned box.
    Cuboid {
        /// Minimum corner, metres.
        min: DVec3,
        /// Maximum corner, metres.
        max: DVec3,
    },
}

fn orient(normal: DVec3, dir: DVec3) -> DVec3 {
    if normal.dot(dir) > 0.0 {
        -normal
    } else {
        normal
    }
}

fn sphere_t(ray: &Ray, centre: DVec3, radius: f64, t_min: f64) -> Option<f64> {
    let oc = ray.origin - centre;
    let a = ray.dir.length_squared();
    let half_b = oc.dot(ray.dir);
    let c = oc.length_squared() - radius * radius;
    let disc = half_b * half_b - a * c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let t0 = (-half_b - s) / a;
    if t0 > t_min {
        return Some(t0);
    }
    let t1 = (-half_b + s) / a;
    (t1 > t_min).then_some(t1)
}

impl Shape {
    /// Nearest intersection with `t > t_min`: (t, unit outward normal).
    pub fn intersect(&self, ray: &Ray, t_min: f64) -> Option<(f64, DVec3)> {
        match *self {
            Shape::Sphere { centre, radius } => {
                let t = sphere_t(ray, centre, radius, t_min)?;
                let p = ray.origin + ray.dir * t;
                Some((t, (p - centre) / radius))
            }
            Shape::Capsule { a, b, radius } => capsule(ray, a, b, radius, t_min),
            Shape::Cuboid { min, max } => {
                let inv = ray.dir.recip();
                let t0 = (min - ray.origin) * inv;
                let t1 = (max - ray.origin) * inv;
                let tn = t0.min(t1);
                let tf = t0.max(t1);
                let t_near = tn.max_element();
                let t_far = tf.min_element();
                if t_near > t_far || t_far <= t_min {
                    return None;
                }
                let (t, axis_t) = if t_near > t_min {
                    (t_near, tn)
                } else {
                    (t_far, tf)
                };
                let n = if t == axis_t.x {
                    DVec3::X
                } else if t == axis_t.y {
                    DVec3::Y
                } else {
                    DVec3::Z
                };
                Some((t, orient(n, ray.dir)))
            }
        }
    }

    /// A sphere enclosing the shape (centre, radius).
    pub fn bounding_sphere(&self) -> (DVec3, f64) {
        match *self {
            Shape::Sphere { centre, radius } => (centre, radius),
            Shape::Capsule { a, b, radius } => ((a + b) * 0.5, (b - a).length() * 0.5 + radius),
            Shape::Cuboid { min, max } => ((min + max) * 0.5, (max - min).length() * 0.5),
        }
    }
}

fn capsule(ray: &Ray, a: DVec3, b: DVec3, r: f64, t_min: f64) -> Option<(f64, DVec3)> {
    // Infinite cylinder about the axis, clipped to the segment, plus the two end spheres.
    let axis = b - a;
    let len2 = axis.length_squared();
    let mut best: Option<(f64, DVec3)> = None;
    let mut take = |t: f64, n: DVec3| {
        if t > t_min && best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, n));
        }
    };
    if len2 > 0.0 {
        let oa = ray.origin - a;
        let d_par = ray.dir.dot(axis) / len2;
        let o_par = oa.dot(axis) / len2;
        let d_perp = ray.dir - axis * d_par;
        let o_perp = oa - axis * o_par;
        let qa = d_perp.length_squared();
        let qb = 2.0 * d_perp.dot(o_perp);
        let qc = o_perp.length_squared() - r * r;
        let disc = qb * qb - 4.0 * qa * qc;
        if qa > 0.0 && disc >= 0.0 {
            let s = disc.sqrt();
            for t in [(-qb - s) / (2.0 * qa), (-qb + s) / (2.0 * qa)] {
                let h = o_par + t * d_par;
                if (0.0..=1.0).contains(&h) {
                    let p = ray.origin + ray.dir * t;
                    let foot = a + axis * h;
                    take(t, (p - foot) / r);
                }
            }
        }
    }
    for c in [a, b] {
        if let Some(t) = sphere_t(ray, c, r, t_min) {
            let p = ray.origin + ray.dir * t;
            take(t, (p - c) / r);
        }
    }
    best
}

/// A triangle mesh with a bounding-volume hierarchy.
#[derive(Clone, Debug)]
pub struct Mesh {
    /// Vertex positions, metres.
    pub vertices: Vec<DVec3>,
    /// Triangles (indices into `vertices`).
    pub triangles: Vec<[u32; 3]>,
    nodes: Vec<BvhNode>,
    order: Vec<u32>,
}

#[derive(Clone, Debug)]
struct BvhNode {
    min: DVec3,
    max: DVec3,
    // Leaf: first..first+count into `order`; inner: children at `first` and `first + 1`.
    first: u32,
    count: u32,
}

const LEAF_SIZE: usize = 4;

impl Mesh {
    /// Build the hierarchy (median split on the longest axis). Triangles whose indices are out of
    /// range must have been rejected by the caller.
    pub fn new(vertices: Vec<DVec3>, triangles: Vec<[u32; 3]>) -> Self {
        let mut mesh = Self {
            vertices,
            order: (0..triangles.len() as u32).collect(),
            triangles,
            nodes: Vec::new(),
        };
        if !mesh.triangles.is_empty() {
            mesh.nodes.push(BvhNode {
                min: DVec3::ZERO,
                max: DVec3::ZERO,
                first: 0,
                count: mesh.triangles.len() as u32,
            });
            mesh.build(0);
        }
        mesh
    }

    fn centroid(&self, tri: u32) -> DVec3 {
        let [a, b, c] = self.triangles[tri as usize];
        (self.vertices[a as usize] + self.vertices[b as usize] + self.vertices[c as usize]) / 3.0
    }

    fn build(&mut self, node: usize) {
        let (first, count) = (
            self.nodes[node].first as usize,
            self.nodes[node].count as usize,
        );
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for &t in &self.order[first..first + count] {
            for &v in &self.triangles[t as usize] {
                lo = lo.min(self.vertices[v as usize]);
                hi = hi.max(self.vertices[v as usize]);
            }
        }
        self.nodes[node].min = lo;
        self.nodes[node].max = hi;
        if count <= LEAF_SIZE {
            return;
        }
        let ext = hi - lo;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let mid = count / 2;
        let mut slice = self.order[first..first + count].to_vec();
        slice.select_nth_unstable_by(mid, |&a, &b| {
            self.centroid(a)[axis].total_cmp(&self.centroid(b)[axis])
        });
        self.order[first..first + count].copy_from_slice(&slice);
        let left = self.nodes.len();
        self.nodes.push(BvhNode {
            min: lo,
            max: hi,
            first: first as u32,
            count: mid as u32,
        });
        self.nodes.push(BvhNode {
            min: lo,
            max: hi,
            first: (first + mid) as u32,
            count: (count - mid) as u32,
        });
        self.nodes[node].first = left as u32;
        self.nodes[node].count = 0;
        self.build(left);
        self.build(left + 1);
    }

    /// Axis-aligned bounds (min, max), `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(DVec3, DVec3)> {
        self.nodes.first().map(|n| (n.min, n.max))
    }

    /// Nearest intersection with `t > t_min`.
    pub fn intersect(&self, ray: &Ray, t_min: f64) -> Option<Hit> {
        if self.nodes.is_empty() {
            return None;
        }
        let inv = ray.dir.recip();
        let mut best: Option<Hit> = None;
        let mut best_t = f64::INFINITY;
        let mut stack = [0u32; 64];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            let t0 = (node.min - ray.origin) * inv;
            let t1 = (node.max - ray.origin) * inv;
            let tn = t0.min(t1).max_element();
            let tf = t0.max(t1).min_element();
            if tn > tf || tf <= t_min || tn >= best_t {
                continue;
            }
            if node.count > 0 {
                let (f, c) = (node.first as usize, node.count as usize);
                for &tri in &self.order[f..f + c] {
                    if let Some((t, u, v, n)) = self.triangle(ray, tri as usize, t_min)
                        && t < best_t
                    {
                        best_t = t;
                        best = Some(Hit {
                            t,
                            normal: orient(n, ray.dir),
                            shape: 0,
                            triangle: Some((tri as usize, u, v)),
                        });
                    }
                }
            } else if sp + 2 <= stack.len() {
                stack[sp] = node.first;
                stack[sp + 1] = node.first + 1;
                sp += 2;
            }
        }
        best
    }

    fn triangle(&self, ray: &Ray, tri: usize, t_min: f64) -> Option<(f64, f64, f64, DVec3)> {
        // Moller-Trumbore.
        let [a, b, c] = self.triangles[tri];
        let (a, b, c) = (
            self.vertices[a as usize],
            self.vertices[b as usize],
            self.vertices[c as usize],
        );
        let e1 = b - a;
        let e2 = c - a;
        let p = ray.dir.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-18 {
            return None;
        }
        let inv = 1.0 / det;
        let s = ray.origin - a;
        let u = s.dot(p) * inv;
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        let q = s.cross(e1);
        let v = ray.dir.dot(q) * inv;
        if v < 0.0 || u + v > 1.0 {
            return None;
        }
        let t = e2.dot(q) * inv;
        if t <= t_min {
            return None;
        }
        let n = e1.cross(e2).try_normalize()?;
        Some((t, u, v, n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_hit_where_expected() {
        let ray = Ray {
            origin: DVec3::new(0.0, 0.0, -5.0),
            dir: DVec3::Z,
        };
        let s = Shape::Sphere {
            centre: DVec3::ZERO,
            radius: 1.0,
        };
        let (t, n) = s.intersect(&ray, 0.0).expect("hit");
        assert!((t - 4.0).abs() < 1e-12 && (n - -DVec3::Z).length() < 1e-12);
        let c = Shape::Capsule {
            a: DVec3::new(-1.0, 0.0, 0.0),
            b: DVec3::new(1.0, 0.0, 0.0),
            radius: 0.5,
        };
        let (t, n) = c.intersect(&ray, 0.0).expect("hit");
        assert!((t - 4.5).abs() < 1e-12 && (n - -DVec3::Z).length() < 1e-12);
        let end = Ray {
            origin: DVec3::new(-5.0, 0.0, 0.0),
            dir: DVec3::X,
        };
        let (t, _) = c.intersect(&end, 0.0).expect("hits the end cap");
        assert!((t - 3.5).abs() < 1e-12);
        let b = Shape::Cuboid {
            min: DVec3::splat(-1.0),
            max: DVec3::splat(1.0),
        };
        let (t, n) = b.intersect(&ray, 0.0).expect("hit");
        assert!((t - 4.0).abs() < 1e-12 && (n - -DVec3::Z).length() < 1e-12);
        let miss = Ray {
            origin: DVec3::new(3.0, 0.0, -5.0),
            dir: DVec3::Z,
        };
        assert!(s.intersect(&miss, 0.0).is_none() && c.intersect(&miss, 0.0).is_none());
    }

    #[test]
    fn mesh_bvh_agrees_with_brute_force() {
        // A 20x20 height field of triangles.
        let n = 20;
        let mut verts = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f64 / n as f64, j as f64 / n as f64);
                verts.push(DVec3::new(x, y, 0.1 * (6.0 * x).sin() * (4.0 * y).cos()));
            }
        }
        let mut tris = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let a = (j * (n + 1) + i) as u32;
                tris.push([a, a + 1, a + n as u32 + 1]);
                tris.push([a + 1, a + n as u32 + 2, a + n as u32 + 1]);
            }
        }
        let mesh = Mesh::new(verts, tris);
        for k in 0..200 {
            let x = (k as f64 * 0.618).fract();
            let y = (k as f64 * 0.377).fract();
            let ray = Ray {
                origin: DVec3::new(x, y, 1.0),
                dir: DVec3::new(0.01, -0.02, -1.0),
            };
            let fast = mesh.intersect(&ray, 0.0).map(|h| h.t);
            let brute = (0..mesh.triangles.len())
                .filter_map(|t| mesh.triangle(&ray, t, 0.0).map(|h| h.0))
                .fold(None, |b: Option<f64>, t| Some(b.map_or(t, |b| b.min(t))));
            assert_eq!(fast.is_some(), brute.is_some());
            if let (Some(a), Some(b)) = (fast, brute) {
                assert!((a - b).abs() < 1e-12);
            }
        }
    }
}
