//! First fusion stage: each camera's depth unprojected to coloured points with grid normals,
//! moved into the world frame with known extrinsics, cropped to a region of interest, and the
//! cameras' overlapping points merged on a voxel grid under a point budget.

use crate::group::CaptureSet;
use glam::{DVec3, Vec3};
use holorig_core::camera::{DeviceCalibration, Intrinsics};
use holorig_core::capture::Capture;
use holorig_core::cloud::PointCloud;
use holorig_core::transform::RigidTransform;
use std::time::Instant;

/// Fusion parameters (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct FusionConfig {
    /// Keep depths in [min, max] along the optical axis (the paper uses 0.1-2.0 m).
    pub range_m: (f32, f32),
    /// World-space box kept (min corner), metres.
    pub roi_min_m: Vec3,
    /// World-space box kept (max corner), metres.
    pub roi_max_m: Vec3,
    /// Edge length of the merge voxel, metres.
    pub voxel_m: f32,
    /// Most points the fused cloud may hold.
    pub point_budget: usize,
    /// Neighbours whose depth differs by more than this fraction of the depth are not used for
    /// a normal (they lie across a depth edge).
    pub normal_max_jump: f32,
    /// Pixel step of the central differences for normals.
    pub normal_step: u32,
    /// Keep every n-th pixel in each direction (1 = all).
    pub pixel_stride: u32,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            range_m: (0.1, 2.0),
            roi_min_m: Vec3::new(-0.7, -0.7, 0.03),
            roi_max_m: Vec3::new(0.7, 0.7, 2.1),
            voxel_m: 0.005,
            point_budget: 200_000,
            normal_max_jump: 0.03,
            normal_step: 2,
            pixel_stride: 1,
        }
    }
}

/// What one camera's unprojection needs, prepared once.
pub struct CameraModel {
    rays: Vec<[f32; 2]>,
    width: u32,
    height: u32,
    depth_to_world: ([Vec3; 3], Vec3),
    depth_to_color: RigidTransform,
    color: Intrinsics,
}

impl CameraModel {
    /// Prepare camera `calibration` mounted at `depth_to_world`.
    pub fn new(calibration: &DeviceCalibration, depth_to_world: &RigidTransform) -> Self {
        let rays = calibration
            .depth_ray_table()
            .into_iter()
            .map(|r| r.unwrap_or([f32::NAN; 2]))
            .collect();
        let k = calibration.depth.intrinsics;
        Self {
            rays,
            width: k.width,
            height: k.height,
            depth_to_world: depth_to_world.to_f32(),
            depth_to_color: calibration.depth_to_color,
            color: calibration.color.intrinsics,
        }
    }
}

/// The fused cloud of one capture set, in the world frame.
#[derive(Default)]
pub struct FusedCloud {
    /// Sequence number of the capture set.
    pub sequence: u64,
    /// Time of the capture set, microseconds on the rig's time base.
    pub time_us: i64,
    /// When the set's first frame arrived.
    pub origin: Option<Instant>,
    /// The points (world frame, metres).
    pub cloud: PointCloud,
    /// Points unprojected before cropping and merging.
    pub points_in: usize,
    /// Cameras that contributed.
    pub cameras: usize,
    /// Voxel size finally used to meet the budget, metres.
    pub voxel_m: f32,
}

/// The fusion stage's worker; its buffers are reused frame after frame.
pub struct Fuser {
    cameras: Vec<CameraModel>,
    config: FusionConfig,
    raw: PointCloud,
    keys: Vec<(u64, u32)>,
}

#[inline]
fn rot(m: &([Vec3; 3], Vec3), p: Vec3) -> Vec3 {
    m.0[0] * p.x + m.0[1] * p.y + m.0[2] * p.z
}

impl Fuser {
    /// A fuser for the given cameras (index = camera index of the captures).
    pub fn new(cameras: Vec<CameraModel>, config: FusionConfig) -> Self {
        Self {
            cameras,
            config,
            raw: PointCloud::default(),
            keys: Vec::new(),
        }
    }

    /// Fuse one capture set into `out`.
    pub fn fuse(&mut self, set: &CaptureSet, out: &mut FusedCloud) {
        self.raw.clear();
        let mut cameras = 0;
        for (k, cap) in set.captures.iter().enumerate() {
            if let (Some(cap), Some(model)) = (cap, self.cameras.get(k)) {
                unproject(model, &self.config, cap, &mut self.raw);
                cameras += 1;
            }
        }
        out.sequence = set.sequence;
        out.time_us = set.time_us;
        out.origin = set.origin;
        out.cameras = cameras;
        out.points_in = self.raw.len();
        let mut voxel = self.config.voxel_m;
        for _ in 0..4 {
            merge(
                &self.raw,
                voxel,
                self.config.roi_min_m,
                &mut self.keys,
                &mut out.cloud,
            );
            if out.cloud.len() <= self.config.point_budget {
                break;
            }
            // Surface points per voxel scale with the voxel's area.
            voxel *= ((out.cloud.len() as f32 / self.config.point_budget as f32).sqrt() * 1.05)
                .max(1.05);
        }
        out.voxel_m = voxel;
        decimate(&mut out.cloud, self.config.point_budget);
    }
}

/// Unproject one camera's depth image into world points with colour and normals, appending to
/// `out`. Pixels outside the range or the region of interest are skipped.
pub fn unproject(model: &CameraModel, cfg: &FusionConfig, cap: &Capture, out: &mut PointCloud) {
    let (w, h) = (model.width as usize, model.height as usize);
    let depth = &cap.depth;
    if depth.width as usize != w || depth.height as usize != h {
        return;
    }
    let point = |u: usize, v: usize| -> Option<Vec3> {
        let d = depth.data_mm[v * w + u];
        if d == 0 {
            return None;
        }
        let [x, y] = model.rays[v * w + u];
        if x.is_nan() {
            return None;
        }
        let z = d as f32 * 1e-3;
        Some(Vec3::new(x * z, y * z, z))
    };
    let step = cfg.normal_step.max(1) as usize;
    let stride = cfg.pixel_stride.max(1) as usize;
    for v in (0..h).step_by(stride) {
        for u in (0..w).step_by(stride) {
            let Some(p) = point(u, v) else { continue };
            if p.z < cfg.range_m.0 || p.z > cfg.range_m.1 {
                continue;
            }
            let pw = rot(&model.depth_to_world, p) + model.depth_to_world.1;
            if pw.cmplt(cfg.roi_min_m).any() || pw.cmpgt(cfg.roi_max_m).any() {
                continue;
            }
            let near =
                |q: Option<Vec3>| q.filter(|q| (q.z - p.z).abs() <= cfg.normal_max_jump * p.z);
            let normal = match (
                near((u >= step).then(|| point(u - step, v)).flatten()),
                near((u + step < w).then(|| point(u + step, v)).flatten()),
                near((v >= step).then(|| point(u, v - step)).flatten()),
                near((v + step < h).then(|| point(u, v + step)).flatten()),
            ) {
                (Some(l), Some(r), Some(t), Some(b)) => {
                    let n = (r - l).cross(b - t).normalize_or_zero();
                    // Face the camera, which sits at the origin of this frame.
                    let n = if n.dot(p) > 0.0 { -n } else { n };
                    rot(&model.depth_to_world, n)
                }
                _ => Vec3::ZERO,
            };
            let color = sample_color(model, cap, p).unwrap_or([128, 128, 128]);
            out.push(pw, color, normal);
        }
    }
}

fn sample_color(model: &CameraModel, cap: &Capture, p: Vec3) -> Option<[u8; 3]> {
    let img = cap.color.as_ref()?;
    if img.width != model.color.width || img.height != model.color.height {
        return None;
    }
    let pc = model
        .depth_to_color
        .apply(DVec3::new(p.x as f64, p.y as f64, p.z as f64));
    let [u, v] = model.color.project_to_image(pc)?;
    let (u, v) = (u.round() as u32, v.round() as u32);
    (u < img.width && v < img.height).then(|| img.rgb(u, v))
}

/// Merge points that share a voxel (mean position and colour, summed normal), writing `out`.
pub fn merge(
    input: &PointCloud,
    voxel_m: f32,
    origin: Vec3,
    keys: &mut Vec<(u64, u32)>,
    out: &mut PointCloud,
) {
    out.clear();
    keys.clear();
    let inv = 1.0 / voxel_m.max(1e-6);
    for (i, p) in input.positions.iter().enumerate() {
        let q = ((*p - origin) * inv).floor();
        if q.cmplt(Vec3::ZERO).any() || q.cmpge(Vec3::splat((1u32 << 21) as f32)).any() {
            continue;
        }
        let key = (q.x as u64) << 42 | (q.y as u64) << 21 | q.z as u64;
        keys.push((key, i as u32));
    }
    keys.sort_unstable();
    let mut start = 0;
    while start < keys.len() {
        let key = keys[start].0;
        let mut end = start;
        let (mut pos, mut nrm, mut col, mut n) = (Vec3::ZERO, Vec3::ZERO, [0u32; 3], 0u32);
        while end < keys.len() && keys[end].0 == key {
            let i = keys[end].1 as usize;
            pos += input.positions[i];
            nrm += input.normals[i];
            for (c, v) in col.iter_mut().zip(input.colors[i]) {
                *c += v as u32;
            }
            n += 1;
            end += 1;
        }
        let color = col.map(|c| ((c + n / 2) / n) as u8);
        out.push(pos / n as f32, color, nrm.normalize_or_zero());
        start = end;
    }
}

/// Keep at most `budget` points, evenly spread through the (spatially sorted) cloud.
pub fn decimate(cloud: &mut PointCloud, budget: usize) {
    let n = cloud.len();
    if n <= budget {
        return;
    }
    let mut w = 0;
    for k in 0..budget {
        let i = k * n / budget;
        cloud.positions[w] = cloud.positions[i];
        cloud.colors[w] = cloud.colors[i];
        cloud.normals[w] = cloud.normals[i];
        w += 1;
    }
    cloud.positions.truncate(w);
    cloud.colors.truncate(w);
    cloud.normals.truncate(w);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_averages_points_within_a_voxel() {
        let mut c = PointCloud::default();
        c.push(Vec3::new(0.001, 0.001, 0.001), [10, 20, 30], Vec3::Z);
        c.push(Vec3::new(0.003, 0.003, 0.003), [30, 40, 50], Vec3::Z);
        c.push(Vec3::new(0.5, 0.5, 0.5), [1, 2, 3], Vec3::ZERO);
        let (mut keys, mut out) = (Vec::new(), PointCloud::default());
        merge(&c, 0.005, Vec3::ZERO, &mut keys, &mut out);
        assert_eq!(out.len(), 2);
        assert!((out.positions[0] - Vec3::splat(0.002)).length() < 1e-7);
        assert_eq!(out.colors[0], [20, 30, 40]);
        assert_eq!(out.normals[0], Vec3::Z);
        assert_eq!(out.normals[1], Vec3::ZERO);
        decimate(&mut out, 1);
        assert_eq!(out.len(), 1);
    }
}
