//! The Azure Kinect camera model: pinhole intrinsics with Brown-Conrady rational distortion
//! (k1..k6, p1, p2), the deprecated Rational6KT variant, the metric-radius validity rule, and the
//! depth-to-colour extrinsics.
//!
//! Pixel convention (the SDK's): the centre of pixel (u, v) is at coordinates (u, v), so the
//! top-left pixel's centre is (0, 0).

use crate::transform::RigidTransform;
use glam::DVec3;
use std::sync::{Arc, Mutex, PoisonError, Weak};

/// A camera's per-pixel normalised rays (x/z, y/z), row-major, `None` where the model has
/// none.
pub type RayTable = Arc<[Option<[f64; 2]>]>;

/// The ray tables in use, by the intrinsics they were computed for: a rig's cameras of one
/// model, and the sim and the fusion looking through the same camera, share one table rather
/// than each solving the distortion for every pixel again (a third of a second per 720p
/// camera). Weak: a table goes when its last user does.
static RAY_TABLES: Mutex<Vec<InUse>> = Mutex::new(Vec::new());

/// A table in use and the intrinsics it is for.
type InUse = (Intrinsics, Weak<[Option<[f64; 2]>]>);

/// Which distortion formula the parameters follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DistortionModel {
    /// Retail devices: the same as OpenCV's 8-coefficient rational model.
    BrownConrady,
    /// Deprecated early model: centre of distortion (codx, cody), no factor 2 on the tangential
    /// x*y terms.
    Rational6Kt,
}

impl DistortionModel {
    /// The SDK's name (`K4A_CALIBRATION_LENS_DISTORTION_MODEL_` dropped), e.g. `BROWN_CONRADY`.
    pub fn sdk_name(self) -> &'static str {
        match self {
            Self::BrownConrady => "BROWN_CONRADY",
            Self::Rational6Kt => "RATIONAL_6KT",
        }
    }
}

/// Mode-specific intrinsics of one camera, in pixels of the output image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Output image width in pixels.
    pub width: u32,
    /// Output image height in pixels.
    pub height: u32,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Radial coefficients k1..k6 (numerator k1..k3, denominator k4..k6).
    pub k: [f64; 6],
    /// Centre of distortion on the z = 1 plane (Rational6KT only).
    pub codx: f64,
    /// Centre of distortion on the z = 1 plane (Rational6KT only).
    pub cody: f64,
    /// Tangential coefficient p1.
    pub p1: f64,
    /// Tangential coefficient p2.
    pub p2: f64,
    /// Radius on the z = 1 plane beyond which the model is invalid (dimensionless).
    pub metric_radius: f64,
    /// Distortion formula.
    pub model: DistortionModel,
}

/// Metric radius used when a calibration stores 0 (the SDK's rule).
pub const DEFAULT_METRIC_RADIUS: f64 = 1.7;

impl Intrinsics {
    /// Pinhole intrinsics without distortion (handy for tests and synthetic viewers).
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            width,
            height,
            cx,
            cy,
            fx,
            fy,
            k: [0.0; 6],
            codx: 0.0,
            cody: 0.0,
            p1: 0.0,
            p2: 0.0,
            metric_radius: DEFAULT_METRIC_RADIUS,
            model: DistortionModel::BrownConrady,
        }
    }

    fn max_radius_sq(&self) -> f64 {
        let r = if self.metric_radius > 0.0 {
            self.metric_radius
        } else {
            DEFAULT_METRIC_RADIUS
        };
        r * r
    }

    /// Distort a normalised point (x/z, y/z); returns the distorted normalised point and the 2x2
    /// Jacobian d(distorted)/d(undistorted) in row-major order, or `None` outside the metric
    /// radius.
    pub fn distort(&self, xy: [f64; 2]) -> Option<([f64; 2], [f64; 4])> {
        let xp = xy[0] - self.codx;
        let yp = xy[1] - self.cody;
        let (xp2, yp2, xyp) = (xp * xp, yp * yp, xp * yp);
        let rs = xp2 + yp2;
        if rs > self.max_radius_sq() {
            return None;
        }
        let [k1, k2, k3, k4, k5, k6] = self.k;
        let rss = rs * rs;
        let rsc = rss * rs;
        let a = 1.0 + k1 * rs + k2 * rss + k3 * rsc;
        let b = 1.0 + k4 * rs + k5 * rss + k6 * rsc;
        let bi = if b != 0.0 { 1.0 / b } else { 1.0 };
        let d = a * bi;
        // The factor on the tangential x*y terms: 2 for Brown-Conrady, 1 for Rational6KT.
        let t = match self.model {
            DistortionModel::BrownConrady => 2.0,
            DistortionModel::Rational6Kt => 1.0,
        };
        let (p1, p2) = (self.p1, self.p2);
        let xd = xp * d + (rs + 2.0 * xp2) * p2 + t * xyp * p1;
        let yd = yp * d + (rs + 2.0 * yp2) * p1 + t * xyp * p2;

        let da = k1 + 2.0 * k2 * rs + 3.0 * k3 * rss;
        let db = k4 + 2.0 * k5 * rs + 3.0 * k6 * rss;
        let dd = (da * b - a * db) * bi * bi; // d(d)/d(rs)
        // d(rs)/dx = 2x, d(rs)/dy = 2y.
        let j00 = d + xp * dd * 2.0 * xp + 6.0 * xp * p2 + t * yp * p1;
        let j01 = xp * dd * 2.0 * yp + 2.0 * yp * p2 + t * xp * p1;
        let j10 = yp * dd * 2.0 * xp + 2.0 * xp * p1 + t * yp * p2;
        let j11 = d + yp * dd * 2.0 * yp + 6.0 * yp * p1 + t * xp * p2;
        Some(([xd + self.codx, yd + self.cody], [j00, j01, j10, j11]))
    }

    /// Project a point in this camera's frame (metres) to pixel coordinates. `None` behind the
    /// camera or outside the metric radius. The pixel may lie outside the image.
    pub fn project(&self, p: DVec3) -> Option<[f64; 2]> {
        if p.z <= 0.0 {
            return None;
        }
        let (d, _) = self.distort([p.x / p.z, p.y / p.z])?;
        Some([d[0] * self.fx + self.cx, d[1] * self.fy + self.cy])
    }

    /// [`Self::project`] with its Jacobian: the pixel and d(pixel)/d(point), pixels per metre,
    /// row-major 2 x 3.
    pub fn project_jacobian(&self, p: DVec3) -> Option<([f64; 2], [[f64; 3]; 2])> {
        if p.z <= 0.0 {
            return None;
        }
        let iz = 1.0 / p.z;
        let (x, y) = (p.x * iz, p.y * iz);
        let (d, j) = self.distort([x, y])?;
        // d(x/z, y/z)/dp = [[1/z, 0, -x/z], [0, 1/z, -y/z]]; then the distortion's Jacobian,
        // then the focal lengths.
        let row = |a: f64, b: f64, f: f64| [f * a * iz, f * b * iz, -f * (a * x + b * y) * iz];
        Some((
            [d[0] * self.fx + self.cx, d[1] * self.fy + self.cy],
            [row(j[0], j[1], self.fx), row(j[2], j[3], self.fy)],
        ))
    }

    /// Like [`Self::project`], but also `None` when the pixel centre falls outside the image.
    pub fn project_to_image(&self, p: DVec3) -> Option<[f64; 2]> {
        let uv = self.project(p)?;
        let inside = uv[0] >= -0.5
            && uv[1] >= -0.5
            && uv[0] < self.width as f64 - 0.5
            && uv[1] < self.height as f64 - 0.5;
        inside.then_some(uv)
    }

    /// Unproject a pixel to the normalised ray (x/z, y/z) by Gauss-Newton on the distortion,
    /// started from an approximate closed-form inverse. `None` where the model is invalid or the
    /// iteration does not converge to 1e-6 px (the SDK's acceptance rule, with a tighter target).
    pub fn unproject(&self, uv: [f64; 2]) -> Option<[f64; 2]> {
        let xd = (uv[0] - self.cx) / self.fx - self.codx;
        let yd = (uv[1] - self.cy) / self.fy - self.cody;
        // Approximate inverse: undo the radial factor evaluated at the distorted radius, then
        // the leading tangential terms.
        let rs = xd * xd + yd * yd;
        let [k1, k2, k3, k4, k5, k6] = self.k;
        let a = 1.0 + k1 * rs + k2 * rs * rs + k3 * rs * rs * rs;
        let b = 1.0 + k4 * rs + k5 * rs * rs + k6 * rs * rs * rs;
        let di = if a != 0.0 { b / a } else { 1.0 };
        let (mut x, mut y) = (xd * di, yd * di);
        let two_xy = 2.0 * x * y;
        let (xx, yy) = (x * x, y * y);
        x -= (yy + 3.0 * xx) * self.p2 + two_xy * self.p1;
        y -= (xx + 3.0 * yy) * self.p1 + two_xy * self.p2;
        x += self.codx;
        y += self.cody;

        let mut best = (f64::INFINITY, [x, y]);
        for _ in 0..40 {
            let (d, j) = self.distort([x, y])?;
            let ex = (uv[0] - (d[0] * self.fx + self.cx)) / self.fx;
            let ey = (uv[1] - (d[1] * self.fy + self.cy)) / self.fy;
            let err = ex * ex * self.fx * self.fx + ey * ey * self.fy * self.fy;
            if err >= best.0 {
                break;
            }
            best = (err, [x, y]);
            if err < 1e-24 {
                break;
            }
            let det = j[0] * j[3] - j[1] * j[2];
            if det.abs() < 1e-300 {
                break;
            }
            x += (j[3] * ex - j[1] * ey) / det;
            y += (-j[2] * ex + j[0] * ey) / det;
        }
        (best.0 <= 1e-12).then_some(best.1)
    }

    /// Every pixel's normalised ray ([`Self::unproject`] of each pixel centre), row-major;
    /// computed once per process for intrinsics equal to these while the table is in use.
    pub fn ray_table(&self) -> RayTable {
        let cached = |cache: &mut Vec<InUse>| {
            cache.retain(|(_, t)| t.strong_count() > 0);
            cache
                .iter()
                .find(|(k, _)| k == self)
                .and_then(|(_, t)| t.upgrade())
        };
        if let Some(t) = cached(&mut RAY_TABLES.lock().unwrap_or_else(PoisonError::into_inner)) {
            return t;
        }
        // Computed without the lock: another camera's table may be on its way meanwhile.
        let table: RayTable = (0..self.height)
            .flat_map(|v| (0..self.width).map(move |u| [u as f64, v as f64]))
            .map(|uv| self.unproject(uv))
            .collect();
        let mut cache = RAY_TABLES.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(t) = cached(&mut cache) {
            return t;
        }
        cache.push((*self, Arc::downgrade(&table)));
        table
    }

    /// Unproject a pixel with a depth along the optical axis (metres) to a 3D point.
    pub fn unproject_depth(&self, uv: [f64; 2], depth_m: f64) -> Option<DVec3> {
        let [x, y] = self.unproject(uv)?;
        Some(DVec3::new(x * depth_m, y * depth_m, depth_m))
    }
}

/// One camera of a device: its intrinsics in the current mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraCalibration {
    /// Mode-specific intrinsics.
    pub intrinsics: Intrinsics,
}

/// A depth camera's systematic error, as a calibration against a known target measures it:
/// the camera reports `z * (1 + scale) + offset_m` metres for a point at depth `z` metres
/// along its optical axis. The default is no error.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct DepthCorrection {
    /// Offset, metres.
    pub offset_m: f64,
    /// Relative scale error (0.001 is 0.1 %).
    pub scale: f64,
}

impl DepthCorrection {
    /// Where `measured` (a depth-frame point, metres) truly is: moved along its ray.
    pub fn correct(&self, measured: DVec3) -> DVec3 {
        if measured.z <= 0.0 {
            return measured;
        }
        let z = (measured.z - self.offset_m) / (1.0 + self.scale);
        measured * (z / measured.z)
    }

    /// The true depth, metres, of a raw depth value in millimetres, as `gain * raw_mm + bias_m`:
    /// `(gain, bias_m)`, for bulk conversion in f32 (both reduced in f64 first).
    pub fn linear_mm(&self) -> (f32, f32) {
        let inv = 1.0 / (1.0 + self.scale);
        ((1e-3 * inv) as f32, (-self.offset_m * inv) as f32)
    }

    /// Whether this corrects nothing.
    pub fn is_none(&self) -> bool {
        self.offset_m == 0.0 && self.scale == 0.0
    }
}

/// The full calibration of one Azure Kinect in one depth mode and colour resolution.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceCalibration {
    /// Depth camera (the device frame's origin).
    pub depth: CameraCalibration,
    /// Colour camera.
    pub color: CameraCalibration,
    /// Maps points from the depth camera's frame into the colour camera's frame (metres).
    pub depth_to_color: RigidTransform,
}

impl DeviceCalibration {
    /// Per-pixel normalised rays of the depth camera, row-major, `None` where invalid: the
    /// whole-image unprojection table that turns a depth image into points with one multiply.
    pub fn depth_ray_table(&self) -> Vec<Option<[f32; 2]>> {
        self.depth
            .intrinsics
            .ray_table()
            .iter()
            .map(|r| r.map(|xy| [xy[0] as f32, xy[1] as f32]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_table_is_every_pixels_unprojection_shared_while_in_use() {
        let mut k = kinect_like();
        (k.width, k.height) = (64, 48);
        let t = k.ray_table();
        assert_eq!(t.len(), 64 * 48);
        for (i, r) in t.iter().enumerate() {
            let uv = [(i % 64) as f64, (i / 64) as f64];
            assert_eq!(*r, k.unproject(uv), "pixel {uv:?}");
        }
        assert!(
            Arc::ptr_eq(&t, &k.ray_table()),
            "computed once while in use"
        );
        let mut other = k;
        other.fx += 1.0;
        let o = other.ray_table();
        assert!(
            !Arc::ptr_eq(&t, &o) && o[0] != t[0],
            "other intrinsics, another table"
        );
    }

    #[test]
    fn the_projection_jacobian_is_the_projections_slope() {
        let k = kinect_like();
        for p in [
            DVec3::new(0.0, 0.0, 1.0),
            DVec3::new(0.5, -0.3, 1.2),
            DVec3::new(-0.9, 0.6, 2.5),
        ] {
            let (uv, j) = k.project_jacobian(p).expect("in front and in the radius");
            let plain = k.project(p).expect("in front");
            assert!((uv[0] - plain[0]).abs() < 1e-9 && (uv[1] - plain[1]).abs() < 1e-9);
            const H: f64 = 1e-6;
            for (axis, step) in [DVec3::X, DVec3::Y, DVec3::Z].into_iter().enumerate() {
                let (a, b) = (k.project(p + step * H), k.project(p - step * H));
                let (Some(a), Some(b)) = (a, b) else {
                    panic!("{p:?} near the edge of the model");
                };
                for row in 0..2 {
                    let numeric = (a[row] - b[row]) / (2.0 * H);
                    assert!(
                        (numeric - j[row][axis]).abs() < 1e-4 * numeric.abs().max(1.0),
                        "{p:?} d{row}/d{axis}: {numeric} vs {}",
                        j[row][axis]
                    );
                }
            }
        }
        assert_eq!(k.project_jacobian(DVec3::new(0.0, 0.0, -1.0)), None);
    }

    #[test]
    fn a_depth_correction_undoes_the_error_it_describes() {
        let c = DepthCorrection {
            offset_m: 0.0021,
            scale: -0.0007,
        };
        let truth = DVec3::new(0.4, -0.2, 1.8);
        let measured = truth * ((truth.z * (1.0 + c.scale) + c.offset_m) / truth.z);
        assert!((c.correct(measured) - truth).length() < 1e-12);
        // The bulk form: the same depth from the raw millimetres, to f32 precision.
        let (gain, bias) = c.linear_mm();
        let raw_mm = (measured.z * 1e3) as f32;
        let z = raw_mm * gain + bias;
        let exact = c
            .correct(measured * (f64::from(raw_mm) * 1e-3 / measured.z))
            .z;
        assert!((f64::from(z) - exact).abs() < 1e-6, "{z} vs {exact}");
        assert!(DepthCorrection::default().is_none() && !c.is_none());
        assert_eq!(DepthCorrection::default().linear_mm(), (1e-3, 0.0));
    }

    fn kinect_like() -> Intrinsics {
        // NFOV-unbinned-like values with strong rational distortion (from a retail device).
        Intrinsics {
            width: 640,
            height: 576,
            cx: 0.5129697918891907 * 1024.0 - 192.0 - 0.5,
            cy: 0.5169235467910767 * 1024.0 - 180.0 - 0.5,
            fx: 0.4927808940410614 * 1024.0,
            fy: 0.49290284514427185 * 1024.0,
            k: [
                0.5479397773742676,
                -0.020971370860934258,
                -0.002652231603860855,
                0.8896790742874146,
                0.08613020926713943,
                -0.013910384848713875,
            ],
            codx: 0.0,
            cody: 0.0,
            p1: 2.0557534298859537e-05,
            p2: -7.210415787994862e-05,
            metric_radius: 1.739999771118164,
            model: DistortionModel::BrownConrady,
        }
    }

    #[test]
    fn unproject_inverts_project_over_the_image() {
        let k = kinect_like();
        let mut worst: f64 = 0.0;
        let mut valid = 0;
        for v in (0..576).step_by(7) {
            for u in (0..640).step_by(7) {
                if let Some(xy) = k.unproject([u as f64, v as f64]) {
                    valid += 1;
                    let p = DVec3::new(xy[0] * 2.0, xy[1] * 2.0, 2.0);
                    let uv = k.project(p).expect("projects back");
                    worst = worst.max((uv[0] - u as f64).hypot(uv[1] - v as f64));
                }
            }
        }
        assert!(valid > 6000, "{valid} valid pixels");
        assert!(worst < 1e-6, "round trip error {worst} px");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        for model in [DistortionModel::BrownConrady, DistortionModel::Rational6Kt] {
            let mut k = kinect_like();
            k.model = model;
            k.codx = 0.01;
            k.cody = -0.02;
            let xy = [0.31, -0.22];
            let (_, j) = k.distort(xy).expect("valid");
            let h = 1e-7;
            let (px, _) = k.distort([xy[0] + h, xy[1]]).expect("valid");
            let (mx, _) = k.distort([xy[0] - h, xy[1]]).expect("valid");
            let (py, _) = k.distort([xy[0], xy[1] + h]).expect("valid");
            let (my, _) = k.distort([xy[0], xy[1] - h]).expect("valid");
            let fd = [
                (px[0] - mx[0]) / (2.0 * h),
                (py[0] - my[0]) / (2.0 * h),
                (px[1] - mx[1]) / (2.0 * h),
                (py[1] - my[1]) / (2.0 * h),
            ];
            for i in 0..4 {
                assert!(
                    (fd[i] - j[i]).abs() < 1e-6,
                    "{model:?} J[{i}] {} vs {}",
                    j[i],
                    fd[i]
                );
            }
        }
    }

    #[test]
    fn metric_radius_rule() {
        let k = kinect_like();
        assert!(k.project(DVec3::new(1.0, 1.0, 1.0)).is_some()); // r^2 = 2 < 1.74^2
        assert!(k.project(DVec3::new(1.3, 1.3, 1.0)).is_none()); // r^2 = 3.38 > 3.03
        assert!(k.project(DVec3::new(0.0, 0.0, -1.0)).is_none());
        // r^2 = 2.93: inside 1.74^2 = 3.03, outside the default 1.7^2 = 2.89.
        assert!(k.distort([1.21, 1.21]).is_some());
        let mut z = k;
        z.metric_radius = 0.0;
        assert!(z.distort([1.21, 1.21]).is_none());
    }
}
