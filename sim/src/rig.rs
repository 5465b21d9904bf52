//! The synthetic rig: eight virtual Azure Kinects as in the paper (four at 0.7 m and four at
//! 1.7 m high, on a ring around the object, each aimed at it), wired-sync timing, ground truth.

use crate::device::SimCamera;
use crate::noise::{DepthNoise, DeviceBias};
use crate::scene::Scene;
use glam::DVec3;
use holorig_core::camera::DeviceCalibration;
use holorig_core::rng::Rng;
use holorig_core::source::Pacing;
use holorig_core::transform::RigidTransform;
use holorig_k4a_calibration::{CalibrationError, ColorResolution, DepthMode, RawCalibration};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

/// Where the default device calibration is looked for, in order: `$HOLORIG_K4A_CALIBRATION`,
/// then `shared/data/k4a/pyk4a-calibration.json` beside the project's checkout, then under the
/// working directory.
pub fn default_calibration_paths() -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Some(p) = std::env::var_os("HOLORIG_K4A_CALIBRATION") {
        v.push(PathBuf::from(p));
    }
    let rel = "data/k4a/pyk4a-calibration.json";
    v.push(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared")
            .join(rel),
    );
    v.push(PathBuf::from("../shared").join(rel));
    v.push(PathBuf::from("shared").join(rel));
    v
}

/// Why a rig could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The calibration file is unreadable or malformed.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// No calibration file was found.
    #[error(
        "no Azure Kinect calibration found; looked in: {looked}. Set HOLORIG_K4A_CALIBRATION to a calibration.json"
    )]
    NoCalibration {
        /// The paths tried.
        looked: String,
    },
    /// A parameter is out of range.
    #[error("rig parameter {field}: {message}")]
    Parameter {
        /// Which parameter.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// Load the default calibration (see [`default_calibration_paths`]).
pub fn load_default_calibration() -> Result<RawCalibration, RigError> {
    let paths = default_calibration_paths();
    for p in &paths {
        if p.is_file() {
            return Ok(RawCalibration::from_file(p)?);
        }
    }
    Err(RigError::NoCalibration {
        looked: paths
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
    })
}

/// Everything that defines a synthetic rig.
#[derive(Clone, Debug)]
pub struct RigConfig {
    /// Seed of every random draw (noise, jitter, clocks).
    pub seed: u64,
    /// Ring radius, metres.
    pub ring_radius_m: f64,
    /// Heights of the two camera rings, metres.
    pub ring_heights_m: [f64; 2],
    /// Azimuths of the ring positions, degrees (one lower and one upper camera at each).
    pub azimuths_deg: Vec<f64>,
    /// Height of the point the cameras aim at, metres.
    pub target_height_m: f64,
    /// Frame rate, frames per second.
    pub fps: f64,
    /// Depth mode.
    pub depth_mode: DepthMode,
    /// Colour resolution; `None` renders no colour.
    pub color_resolution: Option<ColorResolution>,
    /// Step between subordinate delays, microseconds (160 us on a wired-sync rig).
    pub subordinate_delay_step_us: u64,
    /// Device timestamp jitter sigma, microseconds.
    pub timestamp_jitter_us: f64,
    /// Device clock drift drawn uniformly in +-this, parts per million.
    pub clock_drift_max_ppm: f64,
    /// Device clock offsets at rig start drawn uniformly in [0, this), microseconds.
    pub clock_offset_max_us: u64,
    /// Depth noise.
    pub noise: DepthNoise,
    /// Real-time pacing or as fast as the consumer takes.
    pub pacing: Pacing,
    /// Stop after this many frames per camera.
    pub frame_limit: Option<u64>,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            ring_radius_m: 1.7,
            ring_heights_m: [0.7, 1.7],
            azimuths_deg: vec![45.0, 135.0, 225.0, 315.0],
            target_height_m: 0.9,
            fps: 30.0,
            depth_mode: DepthMode::NfovUnbinned,
            color_resolution: Some(ColorResolution::R720p),
            subordinate_delay_step_us: 160,
            timestamp_jitter_us: 30.0,
            clock_drift_max_ppm: 50.0,
            clock_offset_max_us: 5_000_000,
            noise: DepthNoise::kinect(),
            pacing: Pacing::RealTime,
            frame_limit: None,
        }
    }
}

/// Ground truth of one virtual camera.
#[derive(Clone, Debug)]
pub struct CameraTruth {
    /// Serial number.
    pub serial: String,
    /// Depth camera to world.
    pub depth_to_world: RigidTransform,
    /// Colour camera to world.
    pub color_to_world: RigidTransform,
    /// Device clock value at rig start, microseconds.
    pub clock_offset_us: u64,
    /// Device clock drift, parts per million.
    pub clock_drift_ppm: f64,
    /// Subordinate delay off the master, microseconds (0 for the master).
    pub sync_delay_us: u64,
    /// Systematic depth error of this device.
    pub bias: DeviceBias,
}

impl CameraTruth {
    /// The per-device offset a capture-set grouper must subtract from this device's timestamps
    /// to put all devices on one time base: clock offset plus sync delay (drift is not known
    /// in advance and must stay within the grouper's tolerance).
    pub fn grouping_offset_us(&self) -> i64 {
        (self.clock_offset_us + self.sync_delay_us) as i64
    }
}

/// A synthetic rig: a scene, the cameras' poses and timing, and the devices built from them.
pub struct SimRig {
    /// The configuration.
    pub config: RigConfig,
    /// The scene all cameras film.
    pub scene: Arc<Scene>,
    /// Per-camera calibration (all cameras share the default device's intrinsics).
    pub calibration: DeviceCalibration,
    /// Per-camera ground truth.
    pub cameras: Vec<CameraTruth>,
    epoch: Arc<OnceLock<Instant>>,
    tables: Arc<crate::device::RayTables>,
}

impl SimRig {
    /// Build the rig around `scene` with the device calibration `raw`.
    pub fn new(config: RigConfig, scene: Scene, raw: &RawCalibration) -> Result<Self, RigError> {
        if !(config.fps > 0.0 && config.fps <= 120.0) {
            return Err(RigError::Parameter {
                field: "fps",
                message: format!("{} is not in (0, 120]", config.fps),
            });
        }
        if config.azimuths_deg.is_empty() {
            return Err(RigError::Parameter {
                field: "azimuths_deg",
                message: "no camera position".into(),
            });
        }
        let color = config.color_resolution.unwrap_or_default();
        let calibration = raw.device_calibration(config.depth_mode, color);
        let color_to_depth = calibration.depth_to_color.inverse();
        let mut cameras = Vec::new();
        let mut index = 0u64;
        for &h in &config.ring_heights_m {
            for &az in &config.azimuths_deg {
                let a = az.to_radians();
                let eye = DVec3::new(
                    config.ring_radius_m * a.cos(),
                    config.ring_radius_m * a.sin(),
                    h,
                );
                let target = DVec3::new(0.0, 0.0, config.target_height_m);
                let depth_to_world =
                    RigidTransform::look_at(eye, target, DVec3::Z).ok_or(RigError::Parameter {
                        field: "target_height_m",
                        message: "a camera looks straight up or down".into(),
                    })?;
                let mut rng = Rng::for_stream(config.seed, &[index, 0xC10C]);
                cameras.push(CameraTruth {
                    serial: format!("SIM{:09}", index + 1),
                    depth_to_world,
                    color_to_world: depth_to_world.compose(&color_to_depth),
                    clock_offset_us: (rng.uniform() * config.clock_offset_max_us as f64) as u64,
                    clock_drift_ppm: rng.range(-1.0, 1.0) * config.clock_drift_max_ppm,
                    sync_delay_us: index * config.subordinate_delay_step_us,
                    bias: DeviceBias::draw(&config.noise, config.seed, index as usize),
                });
                index += 1;
            }
        }
        let tables = Arc::new(crate::device::RayTables::new(
            &calibration,
            config.color_resolution.is_some(),
        ));
        Ok(Self {
            config,
            scene: Arc::new(scene),
            calibration,
            cameras,
            epoch: Arc::new(OnceLock::new()),
            tables,
        })
    }

    /// The default rig: the person scene, the default calibration, the given config.
    pub fn standard(config: RigConfig) -> Result<Self, RigError> {
        let raw = load_default_calibration()?;
        Self::new(config, Scene::default_person(), &raw)
    }

    /// The same rig (cameras, poses, device biases, calibration) filming the same room with
    /// no object in it, for learning background models. Its random noise is drawn from a
    /// seed derived from this rig's, so an empty-room frame never shares its noise with the
    /// live frame of the same number (a background model would otherwise match it exactly).
    pub fn empty_room(&self) -> SimRig {
        let mut config = self.config.clone();
        config.seed = Rng::for_stream(self.config.seed, &[0xE3B7]).next_u64();
        SimRig {
            config,
            scene: Arc::new(self.scene.empty_room_like()),
            calibration: self.calibration.clone(),
            cameras: self.cameras.clone(),
            epoch: Arc::new(OnceLock::new()),
            tables: Arc::clone(&self.tables),
        }
    }

    /// Depth-camera-to-world extrinsics of every camera (the ground truth).
    pub fn extrinsics(&self) -> Vec<RigidTransform> {
        self.cameras.iter().map(|c| c.depth_to_world).collect()
    }

    /// Per-device grouping offsets, microseconds (see [`CameraTruth::grouping_offset_us`]).
    pub fn grouping_offsets_us(&self) -> Vec<i64> {
        self.cameras
            .iter()
            .map(|c| c.grouping_offset_us())
            .collect()
    }

    /// How long a capture-set grouper should wait for this rig's missing frames: the virtual
    /// cameras render slower than real time on a small machine, so the frames of one trigger
    /// can arrive up to seconds apart (a real rig's arrive within milliseconds).
    pub fn suggested_max_wait(&self) -> std::time::Duration {
        std::time::Duration::from_secs(3)
    }

    /// Frame period, microseconds.
    pub fn frame_period_us(&self) -> f64 {
        1e6 / self.config.fps
    }

    /// One virtual device per camera; all share the rig's start instant.
    pub fn devices(&self) -> Vec<SimCamera> {
        (0..self.cameras.len()).map(|i| self.device(i)).collect()
    }

    /// The devices as boxed sources, ready for a pipeline.
    pub fn sources(&self) -> Vec<Box<dyn holorig_core::source::RgbdSource>> {
        self.devices()
            .into_iter()
            .map(|d| Box::new(d) as Box<dyn holorig_core::source::RgbdSource>)
            .collect()
    }

    /// Every camera as a [`LoopedCamera`]: frames `0..loop_frames` rendered now (in
    /// parallel), then played in a loop at the rig's frame rate with fresh device timestamps,
    /// whatever the machine's rendering speed. The pacing setting does not apply.
    pub fn looped_sources(
        &self,
        loop_frames: usize,
    ) -> Vec<Box<dyn holorig_core::source::RgbdSource>> {
        use rayon::prelude::*;
        let epoch = Arc::new(OnceLock::new());
        (0..self.cameras.len())
            .into_par_iter()
            .map(|i| {
                Box::new(crate::looped::LoopedCamera::new(
                    self.device(i),
                    loop_frames,
                    self.config.fps,
                    Arc::clone(&epoch),
                )) as Box<dyn holorig_core::source::RgbdSource>
            })
            .collect()
    }

    /// The virtual device of camera `index`.
    pub fn device(&self, index: usize) -> SimCamera {
        SimCamera::new(
            index,
            self.cameras[index].clone(),
            self.calibration.clone(),
            Arc::clone(&self.scene),
            Arc::clone(&self.tables),
            self.config.clone(),
            Arc::clone(&self.epoch),
        )
    }
}
