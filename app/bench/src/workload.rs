//! The standard CGH workload: the synthetic person, fused from the eight-camera rig without
//! noise, resampled to N points and mapped into a viewer's hologram frame.

use crate::Result;
use glam::{DVec3, Vec3};
use holorig_cgh::{CghPoint, HologramGeometry};
use holorig_core::capture::Capture;
use holorig_core::cloud::PointCloud;
use holorig_core::pool::Pool;
use holorig_core::rng::Rng;
use holorig_core::step::Context;
use holorig_fusion::PrepConfig;
use holorig_pipeline::fuse::{CameraModel, FusedCloud, Fuser, FusionConfig};
use holorig_pipeline::group::CaptureSet;
use holorig_pipeline::viewer::{HologramConfig, ViewerConfig, ViewerPoints, map_to_viewer};
use holorig_sim::{DepthNoise, Pacing, RigConfig, SimRig};

/// The fused person (world frame), as dense as the rig gives it.
pub fn person_cloud(seed: u64) -> Result<PointCloud> {
    let rig = SimRig::standard(RigConfig {
        seed,
        noise: DepthNoise::none(),
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    })
    .context("building the synthetic rig")?;
    let pool = Pool::new(rig.cameras.len(), 0, Capture::default);
    let mut set = CaptureSet::default();
    for k in 0..rig.cameras.len() {
        let mut c = pool.get();
        rig.device(k).render(0, &mut c);
        set.captures.push(Some(c));
    }
    let cameras = rig
        .cameras
        .iter()
        .map(|c| CameraModel::new(&rig.calibration, &c.depth_to_world))
        .collect();
    let config = FusionConfig {
        prep: PrepConfig {
            bounds: Some(demo_box()),
            ..PrepConfig::default()
        },
        voxel_m: 0.002,
        point_budget: 4_000_000,
        ..FusionConfig::default()
    };
    let mut fused = FusedCloud::default();
    Fuser::new(cameras, config).fuse(&set, &mut fused);
    Ok(fused.cloud)
}

/// The world box around the synthetic person of the demo's rig file (`config/demo.toml`).
pub fn demo_box() -> holorig_fusion::prep::background::WorldBox {
    let f = holorig_config::rig::FusionSection::default();
    holorig_fusion::prep::background::WorldBox::from_corners_m(f.roi_min_m, f.roi_max_m)
}

/// `n` points drawn from `cloud`: a random subset, or every point plus copies jittered within
/// `jitter_m` when more are asked for than the cloud has.
pub fn resample(cloud: &PointCloud, n: usize, jitter_m: f32, seed: u64) -> PointCloud {
    let mut rng = Rng::new(seed);
    let mut out = PointCloud::with_capacity(n);
    let m = cloud.len().max(1);
    for k in 0..n {
        let i = if n <= m {
            (k * m) / n
        } else {
            (rng.next_u64() % m as u64) as usize
        };
        let j = if n <= m || k < m {
            Vec3::ZERO
        } else {
            Vec3::new(
                rng.range(-1.0, 1.0) as f32,
                rng.range(-1.0, 1.0) as f32,
                rng.range(-1.0, 1.0) as f32,
            ) * jitter_m
        };
        let i = if n > m && k < m { k } else { i };
        out.push(cloud.positions[i] + j, cloud.colors[i], cloud.normals[i]);
    }
    out
}

/// The viewer of the standard workload: 1 m in front of the person at chest height.
pub fn standard_viewer() -> ViewerConfig {
    ViewerConfig {
        position_m: DVec3::new(1.0, 0.0, 1.1),
        up: DVec3::Z,
    }
}

/// Map `cloud` into the hologram frame of `geometry` at `distance_m` for `wavelength_m`:
/// amplitudes from the wavelength's colour channel with the eq. 7 weight. Returns the points and
/// whether each one faces the plane (eq. 6).
pub fn to_hologram(
    cloud: &PointCloud,
    geometry: HologramGeometry,
    wavelength_m: f64,
    distance_m: f64,
) -> (Vec<CghPoint>, Vec<bool>) {
    let mut cfg = HologramConfig::new(geometry, vec![wavelength_m], distance_m);
    cfg.backface_cull = false;
    let mut mapped = ViewerPoints::default();
    map_to_viewer(cloud, &standard_viewer(), &cfg, &mut mapped);
    cfg.backface_cull = true;
    let mut culled = ViewerPoints::default();
    map_to_viewer(cloud, &standard_viewer(), &cfg, &mut culled);
    let ch = holorig_pipeline::viewer::channel_of(wavelength_m);
    // The same cloud mapped twice: culled points are the ones missing from the second mapping.
    let mut faces = Vec::with_capacity(mapped.positions.len());
    let mut j = 0;
    for p in &mapped.positions {
        let hit = culled.positions.get(j).is_some_and(|q| q == p);
        if hit {
            j += 1;
        }
        faces.push(hit);
    }
    let points = mapped
        .positions
        .iter()
        .zip(&mapped.amplitudes)
        .map(|(p, a)| CghPoint {
            x_m: p.x,
            y_m: p.y,
            z_m: p.z,
            amplitude: a[ch],
        })
        .collect();
    (points, faces)
}
