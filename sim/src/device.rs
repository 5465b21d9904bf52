//! A virtual Azure Kinect: renders depth by ray casting through the real distortion model,
//! applies the noise model, renders 720p colour, and stamps frames with its own device clock.

use crate::geometry::Ray;
use crate::noise::{self, TruePixel};
use crate::rig::{CameraTruth, RigConfig};
use crate::scene::{ID_NONE, ID_TARGET, Scene};
use glam::DVec3;
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::{Capture, ColorImage};
use holorig_core::color::linear_to_srgb;
use holorig_core::rng::Rng;
use holorig_core::source::{Pacing, RgbdSource, SourceError};
use holorig_core::transform::RigidTransform;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

/// Normalised rays (x/z, y/z) of every pixel, `None` outside the model's validity.
pub struct RayTables {
    depth: holorig_core::camera::RayTable,
    color: holorig_core::camera::RayTable,
}

impl RayTables {
    /// Tables for the depth camera and, when `color`, the colour camera.
    pub fn new(cal: &DeviceCalibration, color: bool) -> Self {
        Self {
            depth: cal.depth.intrinsics.ray_table(),
            color: if color {
                cal.color.intrinsics.ray_table()
            } else {
                Arc::from(Vec::new())
            },
        }
    }
}

/// Ground truth of one rendered depth frame, per pixel (row-major).
#[derive(Clone, Debug, Default)]
pub struct GroundTruthFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// World point seen by each pixel (metres); meaningful where `ids[i] != ID_NONE`.
    pub points_world: Vec<DVec3>,
    /// Unit world normal at that point, facing the camera.
    pub normals_world: Vec<DVec3>,
    /// What each pixel sees (`scene::ID_*`).
    pub ids: Vec<u16>,
    /// True depth along the optical axis, metres (0 where nothing).
    pub depth_m: Vec<f64>,
}

/// One virtual Azure Kinect. Implements [`RgbdSource`].
pub struct SimCamera {
    index: usize,
    truth: CameraTruth,
    calibration: DeviceCalibration,
    scene: Arc<Scene>,
    tables: Arc<RayTables>,
    config: RigConfig,
    epoch: Arc<OnceLock<Instant>>,
    started: bool,
    next_frame: u64,
    scratch: Vec<TruePixel>,
}

const LIGHT: DVec3 = DVec3::new(0.3, 0.2, 1.0);

/// Rays per pixel side over a target's pixels (4 x 4 = 16 rays a pixel).
const TARGET_SUBSAMPLES: u32 = 4;

impl SimCamera {
    pub(crate) fn new(
        index: usize,
        truth: CameraTruth,
        calibration: DeviceCalibration,
        scene: Arc<Scene>,
        tables: Arc<RayTables>,
        config: RigConfig,
        epoch: Arc<OnceLock<Instant>>,
    ) -> Self {
        Self {
            index,
            truth,
            calibration,
            scene,
            tables,
            config,
            epoch,
            started: false,
            next_frame: 0,
            scratch: Vec::new(),
        }
    }

    /// This camera's ground truth (pose, clock, bias).
    pub fn truth(&self) -> &CameraTruth {
        &self.truth
    }

    /// Scene time of frame `n`, seconds since rig start (the sync delay included).
    /// Frames this camera delivers before its stream ends (`None`: endless).
    pub fn frame_limit(&self) -> Option<u64> {
        self.config.frame_limit
    }

    pub fn frame_time_s(&self, n: u64) -> f64 {
        n as f64 / self.config.fps + self.truth.sync_delay_us as f64 * 1e-6
    }

    /// Device timestamp of frame `n`, microseconds of this device's clock.
    pub fn device_timestamp_us(&self, n: u64) -> u64 {
        let t_us = self.frame_time_s(n) * 1e6;
        let mut rng = Rng::for_stream(self.config.seed, &[self.index as u64, n, 0x7157]);
        let jitter = rng.gaussian() * self.config.timestamp_jitter_us;
        let ts = self.truth.clock_offset_us as f64
            + t_us * (1.0 + self.truth.clock_drift_ppm * 1e-6)
            + jitter;
        ts.max(0.0).round() as u64
    }

    /// Render frame `n` into `out` (depth, colour, timestamps) without pacing.
    pub fn render(&mut self, n: u64, out: &mut Capture) {
        let t = self.frame_time_s(n);
        let pose = self.scene.object_pose(t);
        let inv = pose.inverse();
        let k = self.calibration.depth.intrinsics;
        out.camera_index = self.index;
        out.sequence = n;
        out.device_timestamp_us = self.device_timestamp_us(n);
        out.depth.resize(k.width, k.height);
        self.scratch
            .resize((k.width * k.height) as usize, TruePixel::default());
        let cam = self.truth.depth_to_world;
        for (i, ray) in self.tables.depth.iter().enumerate() {
            self.scratch[i] = match ray.and_then(|xy| cast(&self.scene, &cam, xy, &pose, &inv)) {
                Some((hit, dir_unit)) => TruePixel {
                    z_m: hit.t,
                    cos_incidence: hit.normal.dot(dir_unit).abs(),
                    concave_m: self.scene.concave_distance(hit.point, hit.id, &inv),
                },
                None => TruePixel::default(),
            };
        }
        let mut rng = Rng::for_stream(self.config.seed, &[self.index as u64, n, 0xDE97]);
        noise::apply(
            &self.config.noise,
            self.truth.bias,
            &self.scratch,
            k.width as usize,
            &mut rng,
            &mut out.depth.data_mm,
        );

        match self.config.color_resolution {
            Some(_) => {
                let ck = self.calibration.color.intrinsics;
                let img = out.color.get_or_insert_with(ColorImage::default);
                img.resize(ck.width, ck.height);
                let mut rng = Rng::for_stream(self.config.seed, &[self.index as u64, n, 0xC0102]);
                let sigma = self.config.noise.color_sigma_levels;
                let (gain, offset) = (
                    self.truth.bias.color_gain,
                    self.truth.bias.color_offset_levels,
                );
                let light = LIGHT.normalize();
                let ccam = self.truth.color_to_world;
                let shaded = |hit: &crate::scene::SceneHit| {
                    let shade = 0.35 + 0.65 * hit.normal.dot(light).max(0.0);
                    hit.albedo.map(|a| a as f64 * shade)
                };
                for (i, ray) in self.tables.color.iter().enumerate() {
                    let rgb = match ray.and_then(|xy| cast(&self.scene, &ccam, xy, &pose, &inv)) {
                        // A target's printed pattern has edges far sharper than a pixel: one
                        // ray would alias them (jagged, biased edges that no real camera
                        // shows), so its pixels average a grid of rays over the pixel's area.
                        Some((hit, _)) if hit.id == ID_TARGET => {
                            let (u, v) =
                                ((i as u32 % ck.width) as f64, (i as u32 / ck.width) as f64);
                            let mut sum = [0.0f64; 3];
                            let mut n = 0u32;
                            for sy in 0..TARGET_SUBSAMPLES {
                                for sx in 0..TARGET_SUBSAMPLES {
                                    let off =
                                        |s: u32| (s as f64 + 0.5) / TARGET_SUBSAMPLES as f64 - 0.5;
                                    let sub = ck
                                        .unproject([u + off(sx), v + off(sy)])
                                        .and_then(|xy| cast(&self.scene, &ccam, xy, &pose, &inv));
                                    if let Some((h, _)) = sub {
                                        let c = shaded(&h);
                                        for k in 0..3 {
                                            sum[k] += c[k];
                                        }
                                        n += 1;
                                    }
                                }
                            }
                            let n = n.max(1) as f64;
                            sum.map(|c| srgb_lut(c / n))
                        }
                        Some((hit, _)) => shaded(&hit).map(srgb_lut),
                        None => [0.0; 3],
                    };
                    let px = &mut img.bgra[4 * i..4 * i + 4];
                    // BGRA order: byte c holds channel 2 - c of (r, g, b).
                    for (c, value) in [rgb[2], rgb[1], rgb[0]].into_iter().enumerate() {
                        let g = if sigma > 0.0 {
                            rng.approx_gaussian() * sigma
                        } else {
                            0.0
                        };
                        let value = value * gain[2 - c] + offset[2 - c];
                        px[c] = (value + g).round().clamp(0.0, 255.0) as u8;
                    }
                    px[3] = 255;
                }
            }
            None => out.color = None,
        }
    }

    /// Ground truth of frame `n`'s depth image (allocates: for tests and benchmarks).
    pub fn ground_truth(&self, n: u64) -> GroundTruthFrame {
        let t = self.frame_time_s(n);
        let pose = self.scene.object_pose(t);
        let inv = pose.inverse();
        let k = self.calibration.depth.intrinsics;
        let mut gt = GroundTruthFrame {
            width: k.width,
            height: k.height,
            ..Default::default()
        };
        for ray in self.tables.depth.iter() {
            match ray.and_then(|xy| cast(&self.scene, &self.truth.depth_to_world, xy, &pose, &inv))
            {
                Some((hit, _)) => {
                    gt.points_world.push(hit.point);
                    gt.normals_world.push(hit.normal);
                    gt.ids.push(hit.id);
                    gt.depth_m.push(hit.t);
                }
                None => {
                    gt.points_world.push(DVec3::ZERO);
                    gt.normals_world.push(DVec3::ZERO);
                    gt.ids.push(ID_NONE);
                    gt.depth_m.push(0.0);
                }
            }
        }
        gt
    }
}

/// Linear intensity to an sRGB level in [0, 255] through a table (the colour image is 900k
/// pixels a frame; `powf` per channel would dominate its cost). 4096 steps keep the error well
/// under one level after rounding.
fn srgb_lut(x: f64) -> f64 {
    static LUT: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    let lut = LUT.get_or_init(|| {
        (0..=4096)
            .map(|i| (linear_to_srgb(i as f64 / 4096.0) * 255.0) as f32)
            .collect()
    });
    let f = x.clamp(0.0, 1.0) * 4096.0;
    let i = (f as usize).min(4095);
    let w = f - i as f64;
    lut[i] as f64 * (1.0 - w) + lut[i + 1] as f64 * w
}

fn cast(
    scene: &Scene,
    cam: &RigidTransform,
    xy: [f64; 2],
    pose: &RigidTransform,
    inv: &RigidTransform,
) -> Option<(crate::scene::SceneHit, DVec3)> {
    // Direction (x, y, 1) in the camera frame, so t is the depth along the optical axis.
    let dir_cam = DVec3::new(xy[0], xy[1], 1.0);
    let ray = Ray {
        origin: cam.translation_m,
        dir: cam.apply_vector(dir_cam),
    };
    let hit = scene.cast(&ray, pose, inv)?;
    Some((hit, ray.dir.normalize()))
}

/// Sleep until `due`, as a device waits for its next exposure; a wait longer than `timeout`
/// sleeps `timeout` and gives the timeout error a real device's read gives.
pub(crate) fn wait_until(due: Instant, timeout: Duration, serial: &str) -> Result<(), SourceError> {
    let now = Instant::now();
    if due > now {
        let wait = due - now;
        if wait > timeout {
            std::thread::sleep(timeout);
            return Err(SourceError::Timeout {
                serial: serial.to_string(),
                timeout,
            });
        }
        std::thread::sleep(wait);
    }
    Ok(())
}

impl RgbdSource for SimCamera {
    fn serial(&self) -> &str {
        &self.truth.serial
    }

    fn calibration(&self) -> &DeviceCalibration {
        &self.calibration
    }

    fn start(&mut self) -> Result<(), SourceError> {
        self.epoch.get_or_init(Instant::now);
        self.started = true;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.started = false;
        Ok(())
    }

    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError> {
        if !self.started {
            return Err(SourceError::NotStarted {
                serial: self.truth.serial.clone(),
            });
        }
        let n = self.next_frame;
        if self.config.frame_limit.is_some_and(|limit| n >= limit) {
            return Err(SourceError::EndOfStream {
                serial: self.truth.serial.clone(),
            });
        }
        if self.config.pacing == Pacing::RealTime {
            let epoch = *self.epoch.get_or_init(Instant::now);
            let due = epoch + Duration::from_secs_f64(self.frame_time_s(n));
            wait_until(due, timeout, &self.truth.serial)?;
        }
        self.render(n, out);
        self.next_frame += 1;
        Ok(())
    }
}
