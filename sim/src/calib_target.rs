//! Synthetic calibration data: a ChArUco cuboid at the centre of the standard synthetic rig,
//! its corners as each camera's depth camera would measure them (Kinect-like noise), a fraction
//! of wrong correspondences, and the ground truth.

use crate::noise::{DepthNoise, DeviceBias};
use crate::{RigConfig, SimRig};
use glam::DVec3;
use holorig_calib::{CalibError, Observation, Pose};
use holorig_core::camera::Intrinsics;
use holorig_core::rng::Rng;

/// The calibration target: an axis-aligned box with a grid of ChArUco corners on each face.
#[derive(Clone, Debug, PartialEq)]
pub struct Cuboid {
    /// Centre in the world frame, metres.
    pub centre_m: DVec3,
    /// Edge lengths along world x, y, z, metres.
    pub size_m: DVec3,
    /// ChArUco square size, metres: corners lie on the interior grid of squares.
    pub square_m: f64,
}

impl Default for Cuboid {
    /// A 0.4 x 0.4 x 0.6 m box of 4 cm squares at the standard rig's aim point.
    fn default() -> Self {
        Self {
            centre_m: DVec3::new(0.0, 0.0, 0.9),
            size_m: DVec3::new(0.4, 0.4, 0.6),
            square_m: 0.04,
        }
    }
}

/// A target corner: id (face * 10,000 + row * 100 + column), world position, face normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    /// The corner's id.
    pub id: u32,
    /// World position, metres.
    pub position_m: DVec3,
    /// Outward normal of its face.
    pub normal: DVec3,
}

impl Cuboid {
    /// Every corner on the six faces (+x, -x, +y, -y, +z, -z).
    pub fn corners(&self) -> Vec<Corner> {
        let h = 0.5 * self.size_m;
        let mut out = Vec::new();
        for face in 0..6u32 {
            let axis = (face / 2) as usize;
            let sign = if face % 2 == 0 { 1.0 } else { -1.0 };
            let (u_axis, v_axis) = ((axis + 1) % 3, (axis + 2) % 3);
            let extent = |a: usize| self.size_m[a];
            let nu = (extent(u_axis) / self.square_m).round() as i64 - 1;
            let nv = (extent(v_axis) / self.square_m).round() as i64 - 1;
            for i in 0..nu.max(0) {
                for j in 0..nv.max(0) {
                    let mut p = DVec3::ZERO;
                    p[axis] = sign * h[axis];
                    p[u_axis] = -h[u_axis] + (i + 1) as f64 * self.square_m;
                    p[v_axis] = -h[v_axis] + (j + 1) as f64 * self.square_m;
                    let mut n = DVec3::ZERO;
                    n[axis] = sign;
                    out.push(Corner {
                        id: face * 10_000 + i as u32 * 100 + j as u32,
                        position_m: self.centre_m + p,
                        normal: n,
                    });
                }
            }
        }
        out
    }
}

/// What the generator draws.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticConfig {
    /// Seed of every draw.
    pub seed: u64,
    /// The target.
    pub cuboid: Cuboid,
    /// Depth noise along the ray (the sim's model); `DepthNoise::none()` for exact points.
    pub noise: DepthNoise,
    /// Also apply each device's constant depth offset and scale error (the sim's `DeviceBias`).
    pub device_bias: bool,
    /// Lateral noise of a detected corner, pixels (sigma per image axis).
    pub lateral_sigma_px: f64,
    /// Largest angle between a face's normal and the direction to the camera at which its
    /// corners are still detected, degrees.
    pub max_incidence_deg: f64,
    /// Fraction of observations made wrong: half displaced by 5-50 cm, half swapped in pairs
    /// with another observation of the same camera (wrong ids).
    pub outlier_fraction: f64,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            cuboid: Cuboid::default(),
            noise: DepthNoise::kinect(),
            device_bias: false,
            lateral_sigma_px: 0.2,
            max_incidence_deg: 70.0,
            outlier_fraction: 0.0,
        }
    }
}

/// Observations with their ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticData {
    /// Every camera's observations.
    pub observations: Vec<Observation>,
    /// Whether each observation was made an outlier.
    pub outlier: Vec<bool>,
    /// True depth-camera-to-world pose of each camera.
    pub truth: Vec<Pose>,
    /// The target's corners (true world positions).
    pub corners: Vec<Corner>,
}

impl SyntheticData {
    /// True world position of a target id.
    pub fn corner(&self, id: u32) -> Option<DVec3> {
        self.corners
            .binary_search_by_key(&id, |c| c.id)
            .ok()
            .map(|i| self.corners[i].position_m)
    }
}

/// Poses and depth intrinsics of the standard synthetic rig (`SimRig::standard` with the
/// default config: eight cameras on two rings, NFOV unbinned).
pub fn standard_rig() -> Result<(Vec<Pose>, Intrinsics), crate::rig::RigError> {
    let rig = SimRig::standard(RigConfig {
        color_resolution: None,
        ..RigConfig::default()
    })?;
    Ok((rig.extrinsics(), rig.calibration.depth.intrinsics))
}

/// Observe the cuboid from cameras at `poses` (depth camera to world) with depth intrinsics
/// `depth`: a corner is seen when its face turns toward the camera within
/// `max_incidence_deg`, it projects into the image and lies within the depth range.
pub fn generate(
    poses: &[Pose],
    depth: &Intrinsics,
    config: &SyntheticConfig,
) -> Result<SyntheticData, CalibError> {
    if !(0.0..=1.0).contains(&config.outlier_fraction)
        || !config.cuboid.square_m.is_finite()
        || config.cuboid.square_m <= 0.0
    {
        return Err(CalibError::Config {
            field: "outlier_fraction/square_m",
            message: format!("{} / {}", config.outlier_fraction, config.cuboid.square_m),
        });
    }
    let mut corners = config.cuboid.corners();
    corners.sort_by_key(|c| c.id);
    let cos_max = config.max_incidence_deg.to_radians().cos();
    let mut observations = Vec::new();
    for (camera, pose) in poses.iter().enumerate() {
        let mut rng = Rng::for_stream(config.seed, &[camera as u64, 0xCA11]);
        let bias = if config.device_bias {
            DeviceBias::draw(&config.noise, config.seed, camera)
        } else {
            DeviceBias::NONE
        };
        let to_cam = pose.inverse();
        for c in &corners {
            let view = pose.translation_m - c.position_m;
            let cos = c.normal.dot(view) / view.length();
            let p = to_cam.apply(c.position_m);
            let in_range = p.z >= config.noise.range_m.0 && p.z <= config.noise.range_m.1;
            if cos < cos_max || !in_range || depth.project_to_image(p).is_none() {
                continue;
            }
            // Draw all variates for every visible corner so streams stay aligned.
            let (g, gx, gy) = (rng.gaussian(), rng.gaussian(), rng.gaussian());
            let mut z = p.z * (1.0 + bias.scale) + bias.offset_m;
            z += g * config.noise.sigma_m(z, cos);
            // Depth moves the point along its ray; the corner's pixel error moves it across.
            let mut q = p * (z / p.z);
            q.x += gx * config.lateral_sigma_px * z / depth.fx;
            q.y += gy * config.lateral_sigma_px * z / depth.fy;
            observations.push(Observation::new(camera, c.id, q));
        }
    }
    let mut outlier = vec![false; observations.len()];
    let mut rng = Rng::for_stream(config.seed, &[0x0_u64, 0xBAD]);
    let target = (config.outlier_fraction * observations.len() as f64).round() as usize;
    let mut made = 0;
    let mut guard = 0;
    while made < target && guard < 100 * observations.len().max(1) {
        guard += 1;
        let i = (rng.uniform() * observations.len() as f64) as usize % observations.len();
        if outlier[i] {
            continue;
        }
        if rng.uniform() < 0.5 || made + 2 > target {
            let dir =
                DVec3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()).normalize_or(DVec3::X);
            observations[i].point_m += dir * rng.range(0.05, 0.5);
            outlier[i] = true;
            made += 1;
        } else {
            // Swap ids with another inlier of the same camera at least 5 cm away.
            let cam = observations[i].camera;
            let j = (rng.uniform() * observations.len() as f64) as usize % observations.len();
            let far = (observations[j].point_m - observations[i].point_m).length() > 0.05;
            if j != i && !outlier[j] && observations[j].camera == cam && far {
                let id = observations[i].target_id;
                observations[i].target_id = observations[j].target_id;
                observations[j].target_id = id;
                outlier[i] = true;
                outlier[j] = true;
                made += 2;
            }
        }
    }
    Ok(SyntheticData {
        observations,
        outlier,
        truth: poses.to_vec(),
        corners,
    })
}
