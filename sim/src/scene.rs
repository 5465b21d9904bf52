//! The synthetic scene: a textured, person-sized object (built from primitives, or any mesh read
//! from PLY) standing on a floor inside a room whose walls give later preprocessing something
//! to remove. The object moves and turns over time so the pipeline has video.
//!
//! World frame: origin on the floor at the centre of the camera ring, z up, metres.
//! Object frame: origin on the floor under the object, x its front, z up.

use crate::geometry::{Hit, Mesh, Ray, Shape};
use crate::target::TexturedBox;
use glam::{DMat3, DVec3};
use holorig_core::color::srgb_to_linear;
use holorig_core::ply::PlyData;
use holorig_core::transform::RigidTransform;

/// Ground-truth id of what a pixel sees: nothing.
pub const ID_NONE: u16 = 0;
/// Ground-truth id: the floor.
pub const ID_FLOOR: u16 = 1;
/// Ground-truth id: a wall or the ceiling.
pub const ID_WALL: u16 = 2;
/// Ground-truth id: the object (the person or the mesh).
pub const ID_OBJECT: u16 = 3;
/// Ground-truth id: a textured box (a calibration target).
pub const ID_TARGET: u16 = 4;

/// Surface look of an object part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    /// Plain linear-RGB albedo.
    Solid([f32; 3]),
    /// Horizontal stripes of two albedos, `period_m` apart along the object's z.
    Stripes([f32; 3], [f32; 3], f64),
    /// Skin with darker hair above and behind a given height (for the head).
    Head {
        /// Skin albedo.
        skin: [f32; 3],
        /// Hair albedo.
        hair: [f32; 3],
        /// Centre of the head in the object frame, metres.
        centre: DVec3,
    },
}

impl Material {
    fn albedo(&self, p_obj: DVec3) -> [f32; 3] {
        match *self {
            Material::Solid(c) => c,
            Material::Stripes(a, b, period) => {
                if (p_obj.z / period).floor() as i64 % 2 == 0 {
                    a
                } else {
                    b
                }
            }
            Material::Head { skin, hair, centre } => {
                let d = p_obj - centre;
                // Hair on top and at the back; the face looks along +x.
                if d.z > 0.03 || d.x < -0.02 {
                    hair
                } else {
                    skin
                }
            }
        }
    }
}

/// What the object is made of.
#[derive(Clone, Debug)]
pub enum ObjectGeometry {
    /// Primitives with their materials.
    Primitives(Vec<(Shape, Material)>),
    /// A triangle mesh with optional per-vertex linear-RGB albedo.
    Mesh {
        /// The mesh, in the object frame.
        mesh: Mesh,
        /// Per-vertex albedo, when the file had colours.
        albedo: Option<Vec<[f32; 3]>>,
    },
}

/// How the object moves: it turns about the vertical axis and sways along the world's x.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion {
    /// Initial heading, radians.
    pub heading_rad: f64,
    /// Turn rate, radians per second.
    pub turn_rate_rad_s: f64,
    /// Sway amplitude, metres.
    pub sway_amplitude_m: f64,
    /// Sway period, seconds.
    pub sway_period_s: f64,
}

impl Default for Motion {
    fn default() -> Self {
        Self {
            heading_rad: 0.0,
            turn_rate_rad_s: 0.4,
            sway_amplitude_m: 0.04,
            sway_period_s: 4.0,
        }
    }
}

impl Motion {
    /// A motion that keeps the object still, facing `heading_rad`.
    pub fn still(heading_rad: f64) -> Self {
        Self {
            heading_rad,
            turn_rate_rad_s: 0.0,
            sway_amplitude_m: 0.0,
            sway_period_s: 1.0,
        }
    }
}

/// One ray's answer from the scene, in world coordinates.
#[derive(Clone, Copy, Debug)]
pub struct SceneHit {
    /// Ray parameter (the depth along the optical axis for the cameras' `(x, y, 1)` rays).
    pub t: f64,
    /// Hit point, world metres.
    pub point: DVec3,
    /// Unit normal, world, facing the ray.
    pub normal: DVec3,
    /// One of the `ID_*` constants.
    pub id: u16,
    /// Linear-RGB albedo at the hit.
    pub albedo: [f32; 3],
}

/// The room, the object and its motion.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Walls stand at x, y = +-this, metres.
    pub room_half_width_m: f64,
    /// Ceiling height, metres.
    pub room_height_m: f64,
    /// The object, in its own frame.
    pub object: ObjectGeometry,
    /// The object's motion.
    pub motion: Motion,
    /// Textured boxes standing still in the room (calibration targets), world placed.
    pub targets: Vec<TexturedBox>,
    bound_centre: DVec3,
    bound_radius: f64,
    // Object-frame box around all parts, and each part's bounding sphere: cheap rejections
    // before the exact tests (most rays miss most parts).
    bound_box: (DVec3, DVec3),
    part_spheres: Vec<(DVec3, f64)>,
    low_parts: Vec<Shape>,
}

fn ray_hits_sphere(ray: &Ray, centre: DVec3, radius: f64) -> bool {
    let oc = ray.origin - centre;
    let b = oc.dot(ray.dir);
    let c = oc.length_squared() - radius * radius;
    c <= 0.0 || (b < 0.0 && b * b >= ray.dir.length_squared() * c)
}

fn ray_hits_box(ray: &Ray, lo: DVec3, hi: DVec3) -> bool {
    let inv = ray.dir.recip();
    let t0 = (lo - ray.origin) * inv;
    let t1 = (hi - ray.origin) * inv;
    let tn = t0.min(t1).max_element();
    let tf = t0.max(t1).min_element();
    tn <= tf && tf > 0.0
}

/// The default person, 1.73 m tall, built from spheres, capsules and boxes.
pub fn person() -> Vec<(Shape, Material)> {
    let skin = [0.62, 0.42, 0.32];
    let shirt = Material::Stripes([0.65, 0.08, 0.06], [0.8, 0.8, 0.78], 0.06);
    let trousers = Material::Solid([0.06, 0.1, 0.3]);
    let shoes = Material::Solid([0.03, 0.03, 0.03]);
    let v = DVec3::new;
    let mut parts = vec![
        (
            Shape::Sphere {
                centre: v(0.0, 0.0, 1.62),
                radius: 0.105,
            },
            Material::Head {
                skin,
                hair: [0.08, 0.05, 0.03],
                centre: v(0.0, 0.0, 1.62),
            },
        ),
        (
            Shape::Sphere {
                centre: v(0.1, 0.0, 1.6),
                radius: 0.022,
            },
            Material::Solid(skin),
        ),
        (
            Shape::Capsule {
                a: v(0.0, 0.0, 1.45),
                b: v(0.0, 0.0, 1.53),
                radius: 0.05,
            },
            Material::Solid(skin),
        ),
        (
            Shape::Capsule {
                a: v(0.0, 0.0, 1.0),
                b: v(0.0, 0.0, 1.3),
                radius: 0.16,
            },
            shirt,
        ),
        (
            Shape::Capsule {
                a: v(0.0, -0.17, 1.38),
                b: v(0.0, 0.17, 1.38),
                radius: 0.075,
            },
            shirt,
        ),
    ];
    for side in [-1.0, 1.0] {
        parts.push((
            Shape::Capsule {
                a: v(0.0, side * 0.24, 1.38),
                b: v(0.06, side * 0.31, 0.9),
                radius: 0.05,
            },
            shirt,
        ));
        parts.push((
            Shape::Sphere {
                centre: v(0.07, side * 0.315, 0.86),
                radius: 0.045,
            },
            Material::Solid(skin),
        ));
        parts.push((
            Shape::Capsule {
                a: v(0.0, side * 0.1, 0.14),
                b: v(0.0, side * 0.1, 0.92),
                radius: 0.075,
            },
            trousers,
        ));
        parts.push((
            Shape::Cuboid {
                min: v(-0.07, side * 0.1 - 0.055, 0.0),
                max: v(0.17, side * 0.1 + 0.055, 0.09),
            },
            shoes,
        ));
    }
    parts
}

impl Scene {
    /// A room of the given half width and height around the object.
    pub fn new(
        object: ObjectGeometry,
        motion: Motion,
        room_half_width_m: f64,
        room_height_m: f64,
    ) -> Self {
        let part_spheres: Vec<(DVec3, f64)> = match &object {
            ObjectGeometry::Primitives(parts) => {
                parts.iter().map(|(s, _)| s.bounding_sphere()).collect()
            }
            ObjectGeometry::Mesh { .. } => Vec::new(),
        };
        let bound_box = match &object {
            // No part: an empty box at the origin, not infinite corners (which would make the
            // bounds NaN).
            ObjectGeometry::Primitives(parts) if parts.is_empty() => (DVec3::ZERO, DVec3::ZERO),
            ObjectGeometry::Primitives(_) => part_spheres.iter().fold(
                (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
                |(a, b), (c, r)| (a.min(*c - *r), b.max(*c + *r)),
            ),
            ObjectGeometry::Mesh { mesh, .. } => {
                mesh.bounds().unwrap_or((DVec3::ZERO, DVec3::ZERO))
            }
        };
        let (bound_centre, bound_radius, low_parts) = match &object {
            ObjectGeometry::Primitives(parts) if parts.is_empty() => (DVec3::ZERO, 0.0, Vec::new()),
            ObjectGeometry::Primitives(parts) => {
                let lo = parts.iter().map(|(s, _)| s.bounding_sphere()).fold(
                    (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
                    |(a, b), (c, r)| (a.min(c - r), b.max(c + r)),
                );
                let centre = (lo.0 + lo.1) * 0.5;
                let radius = parts
                    .iter()
                    .map(|(s, _)| {
                        let (c, r) = s.bounding_sphere();
                        (c - centre).length() + r
                    })
                    .fold(0.0, f64::max);
                let low = parts
                    .iter()
                    .filter(|(s, _)| s.bounding_sphere().0.z - s.bounding_sphere().1 < 0.2)
                    .map(|(s, _)| s.clone())
                    .collect();
                (centre, radius, low)
            }
            ObjectGeometry::Mesh { mesh, .. } => match mesh.bounds() {
                Some((lo, hi)) => ((lo + hi) * 0.5, (hi - lo).length() * 0.5, Vec::new()),
                None => (DVec3::ZERO, 0.0, Vec::new()),
            },
        };
        Self {
            room_half_width_m,
            room_height_m,
            object,
            motion,
            targets: Vec::new(),
            bound_centre,
            bound_radius,
            bound_box,
            part_spheres,
            low_parts,
        }
    }

    /// The same room as `self` with no object in it: what the cameras see before the person
    /// steps in (for learning a background model).
    pub fn empty_room_like(&self) -> Self {
        Self::new(
            ObjectGeometry::Primitives(Vec::new()),
            Motion::still(0.0),
            self.room_half_width_m,
            self.room_height_m,
        )
    }

    /// The default scene's room (4.4 m square, 2.8 m high) with only `target` in it: what the
    /// rig films while it is being calibrated.
    pub fn calibration_room(target: TexturedBox) -> Self {
        Self::empty_room().with_target(target)
    }

    /// This scene with `target` added.
    pub fn with_target(mut self, target: TexturedBox) -> Self {
        self.targets.push(target);
        self
    }

    /// The default scene's room (4.4 m square, 2.8 m high) with nothing in it.
    pub fn empty_room() -> Self {
        Self::default_person().empty_room_like()
    }

    /// The default scene: the person in a 4.4 m square room, turning and swaying.
    pub fn default_person() -> Self {
        Self::new(
            ObjectGeometry::Primitives(person()),
            Motion::default(),
            2.2,
            2.8,
        )
    }

    /// A scene around a mesh read from PLY, scaled by `scale` and stood on the floor, centred.
    pub fn from_ply(data: &PlyData, scale: f64, motion: Motion) -> Self {
        let mut verts: Vec<DVec3> = data
            .cloud
            .positions
            .iter()
            .map(|p| p.as_dvec3() * scale)
            .collect();
        if let Some((lo, hi)) = verts.iter().fold(None, |acc: Option<(DVec3, DVec3)>, p| {
            Some(acc.map_or((*p, *p), |(a, b)| (a.min(*p), b.max(*p))))
        }) {
            let shift = DVec3::new(-(lo.x + hi.x) * 0.5, -(lo.y + hi.y) * 0.5, -lo.z);
            verts.iter_mut().for_each(|p| *p += shift);
        }
        let albedo = data.has_colors.then(|| {
            data.cloud
                .colors
                .iter()
                .map(|c| {
                    [
                        srgb_to_linear(c[0]),
                        srgb_to_linear(c[1]),
                        srgb_to_linear(c[2]),
                    ]
                })
                .collect()
        });
        Self::new(
            ObjectGeometry::Mesh {
                mesh: Mesh::new(verts, data.faces.clone()),
                albedo,
            },
            motion,
            2.2,
            2.8,
        )
    }

    /// Object-to-world transform at time `t_s` seconds.
    pub fn object_pose(&self, t_s: f64) -> RigidTransform {
        let m = &self.motion;
        let heading = m.heading_rad + m.turn_rate_rad_s * t_s;
        let sway = m.sway_amplitude_m * (std::f64::consts::TAU * t_s / m.sway_period_s).sin();
        RigidTransform {
            rotation: DMat3::from_rotation_z(heading),
            translation_m: DVec3::new(sway, 0.0, 0.0),
        }
    }

    /// The object's bounding sphere in world coordinates at time `t_s` (centre, radius).
    pub fn object_bounds(&self, t_s: f64) -> (DVec3, f64) {
        (
            self.object_pose(t_s).apply(self.bound_centre),
            self.bound_radius,
        )
    }

    /// Cast a world ray at time `t_s`; `pose` must be `object_pose(t_s)` (passed in so a frame
    /// computes it once).
    pub fn cast(
        &self,
        ray: &Ray,
        pose: &RigidTransform,
        pose_inv: &RigidTransform,
    ) -> Option<SceneHit> {
        let mut best = self.cast_room(ray);
        let local = Ray {
            origin: pose_inv.apply(ray.origin),
            dir: pose_inv.apply_vector(ray.dir),
        };
        let may_hit = ray_hits_box(&local, self.bound_box.0, self.bound_box.1);
        if may_hit
            && let Some((hit, albedo)) = self.cast_object(&local)
            && best.as_ref().is_none_or(|h| hit.t < h.t)
        {
            best = Some(SceneHit {
                t: hit.t,
                point: ray.origin + ray.dir * hit.t,
                normal: pose.apply_vector(hit.normal),
                id: ID_OBJECT,
                albedo,
            });
        }
        for target in &self.targets {
            let (c, r) = target.bounding_sphere();
            if !ray_hits_sphere(ray, c, r) {
                continue;
            }
            if let Some((t, normal, albedo)) = target.intersect(ray)
                && best.as_ref().is_none_or(|h| t < h.t)
            {
                best = Some(SceneHit {
                    t,
                    point: ray.origin + ray.dir * t,
                    normal,
                    id: ID_TARGET,
                    albedo,
                });
            }
        }
        best
    }

    fn cast_object(&self, local: &Ray) -> Option<(Hit, [f32; 3])> {
        match &self.object {
            ObjectGeometry::Primitives(parts) => {
                let mut best: Option<(f64, DVec3, usize)> = None;
                for (i, (shape, _)) in parts.iter().enumerate() {
                    let (c, r) = self.part_spheres[i];
                    if !ray_hits_sphere(local, c, r) {
                        continue;
                    }
                    if let Some((t, n)) = shape.intersect(local, 1e-9)
                        && best.is_none_or(|(bt, _, _)| t < bt)
                    {
                        best = Some((t, n, i));
                    }
                }
                let (t, n, i) = best?;
                let p = local.origin + local.dir * t;
                let n = if n.dot(local.dir) > 0.0 { -n } else { n };
                Some((
                    Hit {
                        t,
                        normal: n,
                        shape: i,
                        triangle: None,
                    },
                    parts[i].1.albedo(p),
                ))
            }
            ObjectGeometry::Mesh { mesh, albedo } => {
                let hit = mesh.intersect(local, 1e-9)?;
                let colour = match (albedo, hit.triangle) {
                    (Some(cols), Some((tri, u, v))) => {
                        let [a, b, c] = mesh.triangles[tri];
                        let w = [1.0 - u - v, u, v];
                        let mut out = [0.0f32; 3];
                        for (k, idx) in [a, b, c].iter().enumerate() {
                            let col = cols.get(*idx as usize).copied().unwrap_or([0.6; 3]);
                            for ch in 0..3 {
                                out[ch] += w[k] as f32 * col[ch];
                            }
                        }
                        out
                    }
                    _ => [0.6, 0.6, 0.6],
                };
                Some((hit, colour))
            }
        }
    }

    fn cast_room(&self, ray: &Ray) -> Option<SceneHit> {
        let l = self.room_half_width_m;
        let planes = [
            (DVec3::Z, 0.0, ID_FLOOR),
            (-DVec3::Z, -self.room_height_m, ID_WALL),
            (DVec3::X, -l, ID_WALL),
            (-DVec3::X, -l, ID_WALL),
            (DVec3::Y, -l, ID_WALL),
            (-DVec3::Y, -l, ID_WALL),
        ];
        // Plane n.p = d with n pointing into the room.
        let mut best: Option<SceneHit> = None;
        for (n, d, id) in planes {
            let denom = n.dot(ray.dir);
            if denom >= 0.0 {
                continue;
            }
            let t = (d - n.dot(ray.origin)) / denom;
            if t <= 1e-9 || best.as_ref().is_some_and(|h| h.t <= t) {
                continue;
            }
            let p = ray.origin + ray.dir * t;
            best = Some(SceneHit {
                t,
                point: p,
                normal: n,
                id,
                albedo: [0.0; 3],
            });
        }
        // The texture only for the plane that is finally seen.
        if let Some(h) = best.as_mut() {
            h.albedo = self.room_albedo(h.id, h.point, h.normal);
        }
        best
    }

    fn room_albedo(&self, id: u16, p: DVec3, n: DVec3) -> [f32; 3] {
        if id == ID_FLOOR {
            let tile = ((p.x / 0.5).floor() as i64 + (p.y / 0.5).floor() as i64).rem_euclid(2);
            if tile == 0 {
                [0.22, 0.22, 0.24]
            } else {
                [0.4, 0.38, 0.36]
            }
        } else {
            // Vertical stripes along the wall's own horizontal axis.
            let along = if n.x.abs() > 0.5 { p.y } else { p.x };
            if (along / 0.3).floor() as i64 % 2 == 0 {
                [0.7, 0.64, 0.52]
            } else {
                [0.6, 0.56, 0.47]
            }
        }
    }

    /// Distance from a world point to the nearest concave junction of the scene (floor and wall,
    /// wall and wall, floor and the object's feet), metres: drives the multipath bias.
    pub fn concave_distance(&self, p: DVec3, id: u16, pose_inv: &RigidTransform) -> f64 {
        let l = self.room_half_width_m;
        let to_walls = (l - p.x.abs()).min(l - p.y.abs()).max(0.0);
        match id {
            ID_FLOOR => {
                let local = pose_inv.apply(p);
                let to_object = self
                    .low_parts
                    .iter()
                    .map(|s| sdf(s, local))
                    .fold(f64::INFINITY, f64::min);
                to_walls.min(to_object.max(0.0))
            }
            ID_WALL => to_walls
                .min(p.z.max(0.0))
                .min((self.room_height_m - p.z).max(0.0)),
            ID_OBJECT => p.z.max(0.0),
            _ => f64::INFINITY,
        }
    }
}

fn sdf(shape: &Shape, p: DVec3) -> f64 {
    match *shape {
        Shape::Sphere { centre, radius } => (p - centre).length() - radius,
        Shape::Capsule { a, b, radius } => {
            let ab = b - a;
            let h = ((p - a).dot(ab) / ab.length_squared().max(1e-300)).clamp(0.0, 1.0);
            (p - (a + ab * h)).length() - radius
        }
        Shape::Cuboid { min, max } => {
            let c = (min + max) * 0.5;
            let q = (p - c).abs() - (max - min) * 0.5;
            q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_down_the_middle_hits_the_head_then_floor_without_object() {
        let scene = Scene::new(
            ObjectGeometry::Primitives(person()),
            Motion::still(0.0),
            2.2,
            2.8,
        );
        let pose = scene.object_pose(0.0);
        let inv = pose.inverse();
        let ray = Ray {
            origin: DVec3::new(0.0, 0.0, 2.5),
            dir: -DVec3::Z,
        };
        let hit = scene.cast(&ray, &pose, &inv).expect("hit");
        assert_eq!(hit.id, ID_OBJECT);
        assert!((hit.point.z - (1.62 + 0.105)).abs() < 1e-9);
        let side = Ray {
            origin: DVec3::new(1.5, 1.5, 2.5),
            dir: -DVec3::Z,
        };
        let hit = scene.cast(&side, &pose, &inv).expect("hit");
        assert_eq!(hit.id, ID_FLOOR);
        assert!((hit.normal - DVec3::Z).length() < 1e-12);
    }

    #[test]
    fn the_person_turns() {
        let scene = Scene::default_person();
        let a = scene.object_pose(0.0);
        let b = scene.object_pose(1.0);
        let front = DVec3::X;
        assert!((a.apply_vector(front) - b.apply_vector(front)).length() > 0.1);
    }
}
