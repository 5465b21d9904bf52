//! Floor removal: a RANSAC plane fit with a prior that the floor's normal is near the world's
//! up direction, refined by least squares; then every kept point on or below the plane (within
//! a height) is marked [`Status::Floor`].

use super::Pixels;
use super::background::BackgroundModel;
use crate::frame::{CameraFrame, Status};
use crate::unproject::CameraModel;
use glam::{DVec3, Vec3};
use holorig_core::rng::Rng;

/// Floor fit and removal parameters (metres, radians).
#[derive(Clone, Debug, PartialEq)]
pub struct FloorConfig {
    /// Remove the floor when a plane is known. Default true.
    pub enabled: bool,
    /// When no plane is set, fit one from the background model if there is one, else from
    /// the frame before background subtraction (retrying every `refit_interval` frames while
    /// fits fail), and keep it. Default true.
    pub auto_fit: bool,
    /// Frames between fit attempts while none has succeeded. Default 30.
    pub refit_interval: u32,
    /// The world's up direction (unit). Default +z (the sim's and the rig file's world).
    pub up: Vec3,
    /// Most angle between a candidate plane's normal and `up`, radians. Default 10 degrees.
    pub max_tilt_rad: f32,
    /// RANSAC iterations. Default 200.
    pub ransac_iterations: usize,
    /// Distance from a candidate plane within which a point is an inlier, metres.
    /// Default 0.01.
    pub ransac_inlier_m: f32,
    /// Points deeper than this are not sampled for the fit (depth noise grows with the square
    /// of depth, and a far floor is seen at grazing incidence), metres. Default 2.5.
    pub max_depth_m: f32,
    /// Points the fit uses at most (a regular subsample of the kept points). Default 4000.
    pub sample_points: usize,
    /// A fit with fewer inliers than this is rejected. Default 150.
    pub min_inliers: usize,
    /// Seed of the RANSAC draws (the fit is deterministic). Default 0x5EED_F100.
    pub seed: u64,
    /// Every camera that contributed points sits at least this high above a floor candidate,
    /// metres (rules out the ceiling). Default 0.2.
    pub min_camera_height_m: f32,
    /// Points less than this high above the plane (and all below it) are floor, metres.
    /// Default 0.025 (4 sigma of the depth noise on a grazing floor at 2 m, plus the fit's
    /// error).
    pub remove_above_m: f32,
}

impl Default for FloorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            auto_fit: true,
            refit_interval: 30,
            up: Vec3::Z,
            max_tilt_rad: 10f32.to_radians(),
            ransac_iterations: 200,
            ransac_inlier_m: 0.01,
            max_depth_m: 2.5,
            sample_points: 4000,
            min_inliers: 150,
            seed: 0x5EED_F100,
            min_camera_height_m: 0.2,
            remove_above_m: 0.025,
        }
    }
}

/// A plane `normal . p = offset_m` in the world frame; `normal` is unit and points up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorPlane {
    /// Unit normal, pointing up (away from below the floor).
    pub normal: Vec3,
    /// Offset along the normal, metres.
    pub offset_m: f32,
}

impl FloorPlane {
    /// Signed height of world point `p` above the plane, metres.
    #[inline]
    pub fn height(&self, p: Vec3) -> f32 {
        self.normal.dot(p) - self.offset_m
    }
}

/// A fitted floor and how well it was supported.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorFit {
    /// The plane, world frame.
    pub plane: FloorPlane,
    /// Sample points within `ransac_inlier_m` of the final plane.
    pub inliers: usize,
    /// Sample points the fit used.
    pub samples: usize,
}

/// Collects world points from one or more frames and fits the floor; its buffer is reused.
#[derive(Clone, Debug, Default)]
pub struct FloorFitter {
    points: Vec<Vec3>,
    /// Centres of the cameras the points came from: the floor lies below all of them.
    cameras: Vec<Vec3>,
}

impl FloorFitter {
    /// Forget the collected points.
    pub fn clear(&mut self) {
        self.points.clear();
        self.cameras.clear();
    }

    /// Points collected so far.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when no point was collected.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Add a subsample (about `cfg.sample_points`) of `frame`'s kept points, in the world
    /// frame.
    pub fn add_frame(&mut self, model: &CameraModel, frame: &CameraFrame, cfg: &FloorConfig) {
        self.add_sample(model, cfg, frame.len(), |i| {
            (frame.status[i] == Status::Kept).then(|| frame.points[i])
        });
    }

    /// Add a subsample (about `cfg.sample_points`) of a background model's points (the empty
    /// scene: the best view of the floor), in the world frame.
    pub fn add_background(
        &mut self,
        model: &CameraModel,
        background: &BackgroundModel,
        cfg: &FloorConfig,
    ) {
        if background.depth_m.len() != model.rays.len() {
            return;
        }
        self.add_sample(model, cfg, model.rays.len(), |i| {
            let (z, [x, y]) = (background.depth_m[i], model.rays[i]);
            let z = if z > 0.0 { model.corrected_m(z) } else { z };
            (z > 0.0 && !x.is_nan()).then(|| Vec3::new(x * z, y * z, z))
        });
    }

    /// Add about `cfg.sample_points` of the camera-frame points `point(i)`, `i < n`, that
    /// exist and lie within `cfg.max_depth_m`, in the world frame.
    fn add_sample(
        &mut self,
        model: &CameraModel,
        cfg: &FloorConfig,
        n: usize,
        point: impl Fn(usize) -> Option<Vec3>,
    ) {
        self.cameras.push(model.centre_world());
        let near = |i: usize| point(i).filter(|p| p.z <= cfg.max_depth_m);
        let count = (0..n).filter(|&i| near(i).is_some()).count();
        let step = count.div_ceil(cfg.sample_points.max(1)).max(1) as u32;
        for i in 0..n {
            if hashed_pick(i, step)
                && let Some(p) = near(i)
            {
                self.points.push(model.to_world(p));
            }
        }
    }

    /// Fit the floor to the collected points (at most `cfg.sample_points` of them, evenly
    /// taken). `None` when no candidate near `up` gathers `cfg.min_inliers`.
    pub fn fit(&self, cfg: &FloorConfig) -> Option<FloorFit> {
        let step = self.points.len().div_ceil(cfg.sample_points.max(1)).max(1);
        // Spread the sample over all collected frames rather than taking the first ones.
        let n = self.points.len() / step;
        if n < 3 {
            return None;
        }
        let pts = || self.points.iter().step_by(step).take(n);
        let up = cfg.up.normalize_or_zero();
        if up == Vec3::ZERO {
            return None;
        }
        let cos_tilt = cfg.max_tilt_rad.cos();
        // The ceiling is as flat and level as the floor: the floor is the one under the rig.
        let below_cameras = |plane: &FloorPlane| {
            self.cameras
                .iter()
                .all(|c| plane.height(*c) >= cfg.min_camera_height_m)
        };
        let tol = cfg.ransac_inlier_m;
        let count = |plane: &FloorPlane| pts().filter(|p| plane.height(**p).abs() < tol).count();
        let mut rng = Rng::new(cfg.seed);
        let mut best: Option<(usize, FloorPlane)> = None;
        for _ in 0..cfg.ransac_iterations {
            let mut pick = || self.points[(rng.next_u64() % n as u64) as usize * step];
            let (a, b, c) = (pick(), pick(), pick());
            let normal = (b - a).cross(c - a);
            let len = normal.length();
            // Degenerate (repeated or collinear) samples.
            if len.is_nan() || len <= 1e-9 {
                continue;
            }
            let mut normal = normal / len;
            if normal.dot(up) < 0.0 {
                normal = -normal;
            }
            if normal.dot(up) < cos_tilt {
                continue;
            }
            let plane = FloorPlane {
                normal,
                offset_m: normal.dot(a),
            };
            if !below_cameras(&plane) {
                continue;
            }
            let inliers = count(&plane);
            if best.is_none_or(|(k, _)| inliers > k) {
                best = Some((inliers, plane));
            }
        }
        let (_, plane) = best?;
        let plane = refine(pts().filter(|p| plane.height(**p).abs() < tol), up).unwrap_or(plane);
        if plane.normal.dot(up) < cos_tilt || !below_cameras(&plane) {
            return None;
        }
        let inliers = count(&plane);
        (inliers >= cfg.min_inliers).then_some(FloorFit {
            plane,
            inliers,
            samples: n,
        })
    }
}

/// About one index in `step`: a hashed rather than a regular pick, so that a sample cannot
/// alias with a pattern in the image (rows, or a periodic scene).
#[inline]
fn hashed_pick(i: usize, step: u32) -> bool {
    ((i as u32).wrapping_mul(0x9E37_79B1) >> 8).is_multiple_of(step)
}

/// Least-squares plane through `points`, as a height field over the plane orthogonal to `up`
/// (well conditioned because the floor is near horizontal). `None` when degenerate.
fn refine<'a>(points: impl Iterator<Item = &'a Vec3>, up: Vec3) -> Option<FloorPlane> {
    let up = up.as_dvec3();
    let e1 = up.any_orthonormal_vector();
    let e2 = up.cross(e1);
    // Normal equations of h = a s + b t + c.
    let mut m = [[0.0f64; 3]; 3];
    let mut r = [0.0f64; 3];
    for p in points {
        let p = p.as_dvec3();
        let x = [p.dot(e1), p.dot(e2), 1.0];
        let h = p.dot(up);
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += x[i] * x[j];
            }
            r[i] += x[i] * h;
        }
    }
    let [a, b, c] = solve3(m, r)?;
    let n = up - e1 * a - e2 * b;
    let len = n.length();
    let plane = FloorPlane {
        normal: (n / len).as_vec3(),
        offset_m: (c / len) as f32,
    };
    (plane.normal.is_finite() && plane.offset_m.is_finite()).then_some(plane)
}

/// Solve a 3x3 system by Cramer's rule; `None` when near singular.
fn solve3(m: [[f64; 3]; 3], r: [f64; 3]) -> Option<[f64; 3]> {
    let cols = |c: usize, v: [f64; 3]| {
        let mut a = m;
        for i in 0..3 {
            a[i][c] = v[i];
        }
        a
    };
    let det = |a: [[f64; 3]; 3]| DVec3::from(a[0]).dot(DVec3::from(a[1]).cross(DVec3::from(a[2])));
    let d = det(m);
    let scale = m[0][0].abs() * m[1][1].abs() * m[2][2].abs();
    if d.is_nan() || d.abs() <= 1e-12 * scale {
        return None;
    }
    Some([0, 1, 2].map(|c| det(cols(c, r)) / d))
}

/// Mark [`Status::Floor`] every kept point of `frame` lower than `cfg.remove_above_m` above
/// `plane` (world frame), below-floor points included, among `pixels`. Returns the pixels
/// marked.
pub fn remove(
    plane: &FloorPlane,
    model: &CameraModel,
    frame: &mut CameraFrame,
    cfg: &FloorConfig,
    pixels: Pixels,
) -> usize {
    // The plane in the camera frame: height = n_c . p + h0, so a point costs three multiplies.
    let (cols, t) = model.depth_to_world_f32;
    let n_c = Vec3::new(
        cols[0].dot(plane.normal),
        cols[1].dot(plane.normal),
        cols[2].dot(plane.normal),
    );
    let h0 = plane.normal.dot(t) - plane.offset_m;
    let limit = cfg.remove_above_m;
    let mut n = 0;
    pixels.each(frame.len(), |i| {
        if frame.status[i] == Status::Kept && n_c.dot(frame.points[i]) + h0 < limit {
            frame.status[i] = Status::Floor;
            n += 1;
        }
    });
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::camera::{CameraCalibration, DeviceCalibration, Intrinsics};
    use holorig_core::transform::RigidTransform;

    #[test]
    fn fits_a_tilted_floor_among_clutter_and_removes_it() {
        let k = Intrinsics::pinhole(100, 100, 50.0, 50.0, 49.5, 49.5);
        let cal = DeviceCalibration {
            depth: CameraCalibration { intrinsics: k },
            color: CameraCalibration { intrinsics: k },
            depth_to_color: RigidTransform::IDENTITY,
        };
        // Identity pose: the camera frame is the world frame; "up" is -y here.
        let model = CameraModel::new(&cal, &RigidTransform::IDENTITY);
        let cfg = FloorConfig {
            up: -Vec3::Y,
            ..FloorConfig::default()
        };
        let tilt = 0.05f32; // rad, about x
        let normal = Vec3::new(0.0, -tilt.cos(), tilt.sin());
        let plane = FloorPlane {
            normal,
            offset_m: -0.8,
        };
        let mut f = CameraFrame::default();
        f.reset(0, 100, 100);
        let mut rng = Rng::new(3);
        for (i, (p, s)) in f.points.iter_mut().zip(f.status.iter_mut()).enumerate() {
            *s = Status::Kept;
            let (x, z) = (rng.range(-1.0, 1.0) as f32, rng.range(1.0, 3.0) as f32);
            if i % 3 == 0 {
                // Clutter: a vertical wall and random points.
                *p = Vec3::new(x, rng.range(-1.0, 0.5) as f32, 2.5);
            } else {
                // On the plane: -cos*y + sin*z = -0.8.
                let y = (0.8 + tilt.sin() * z) / tilt.cos();
                *p = Vec3::new(x, y + rng.range(-0.002, 0.002) as f32, z);
            }
        }
        let mut fitter = FloorFitter::default();
        fitter.add_frame(&model, &f, &cfg);
        let fit = fitter.fit(&cfg).expect("fits");
        assert!(fit.plane.normal.dot(normal) > 0.9999, "{:?}", fit.plane);
        assert!((fit.plane.offset_m - plane.offset_m).abs() < 0.003);
        assert!(fit.inliers > fit.samples / 2);
        let removed = remove(&fit.plane, &model, &mut f, &cfg, Pixels::All);
        assert_eq!(removed, 6666);
        // A floor steeper than the prior allows is not a floor.
        let strict = FloorConfig {
            max_tilt_rad: 0.01,
            ..cfg
        };
        assert_eq!(fitter.fit(&strict), None);
    }
}
