//! The fusion stage's worker: a capture set through [`holorig_fusion::Fusion`] (per-camera
//! preprocessing, normals, regularisation, integration under a point budget) into a pooled
//! [`FusedCloud`].

use crate::group::CaptureSet;
use holorig_core::capture::{Capture, DepthImage};
use holorig_core::cloud::PointCloud;
use holorig_fusion::fusion::MAX_CAMERAS;
use holorig_fusion::integrate::WorldCloud;
pub use holorig_fusion::prep::background::BackgroundError;
pub use holorig_fusion::{
    CameraModel, ChangeConfig, ChangeDetector, Fusion, FusionConfig, FusionReport,
};
use std::time::Instant;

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
    /// Camera index of each point (its normal faces that camera).
    pub point_cameras: Vec<u8>,
    /// Points integrated before the merge (kept pixels and inserted points).
    pub points_in: usize,
    /// Cameras that contributed.
    pub cameras: usize,
    /// Voxel size finally used to meet the budget, metres.
    pub voxel_m: f32,
}

impl FusedCloud {
    /// Copy `src` into `self`, reusing the buffers.
    pub fn copy_from(&mut self, src: &FusedCloud) {
        self.sequence = src.sequence;
        self.time_us = src.time_us;
        self.origin = src.origin;
        self.points_in = src.points_in;
        self.cameras = src.cameras;
        self.voxel_m = src.voxel_m;
        self.cloud.clone_from(&src.cloud);
        self.point_cameras.clone_from(&src.point_cameras);
    }
}

/// The fusion stage's worker; its buffers are reused set after set.
pub struct Fuser {
    fusion: Fusion,
    world: WorldCloud,
    /// Per camera, its change test (empty when [`FusionConfig::change`] is `None`).
    detectors: Vec<ChangeDetector>,
    /// Which cameras the last fused set held (bit k = camera k); `None` before the first.
    last_present: Option<u64>,
    skipped: u64,
}

impl Fuser {
    /// A fuser for the given cameras (index = camera index of the captures).
    /// A change configuration out of range ([`ChangeConfig::validate`]) disables the change
    /// test (`RunningPipeline::start` refuses one).
    pub fn new(cameras: Vec<CameraModel>, config: FusionConfig) -> Self {
        let detectors = match config.change {
            Some(c) => (0..cameras.len().min(MAX_CAMERAS))
                .filter_map(|_| ChangeDetector::new(c).ok())
                .collect(),
            None => Vec::new(),
        };
        Self {
            fusion: Fusion::new(cameras, config),
            world: WorldCloud::default(),
            detectors,
            last_present: None,
            skipped: 0,
        }
    }

    /// Capture sets not fused because no camera saw a change (the previous cloud reused).
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Whether `set` holds the same cameras as the last fused set, none of them changed.
    fn unchanged(&mut self, set: &CaptureSet) -> bool {
        if self.detectors.is_empty() {
            return false;
        }
        let mut present = 0u64;
        for (k, c) in set.captures.iter().enumerate().take(MAX_CAMERAS) {
            if c.is_some() {
                present |= 1 << k;
            }
        }
        if self.last_present != Some(present) {
            return false;
        }
        // The first changed camera settles it; the rest need not be looked at.
        set.captures
            .iter()
            .zip(&mut self.detectors)
            .all(|(c, d)| c.as_deref().is_none_or(|c| !d.compare(&c.depth).changed))
    }

    /// Learn camera `k`'s background from depth frames of the empty scene.
    pub fn learn_background<'a>(
        &mut self,
        k: usize,
        frames: impl IntoIterator<Item = &'a DepthImage>,
    ) -> Result<(), BackgroundError> {
        self.fusion.learn_background(k, frames)
    }

    /// Fuse one capture set into `out`; returns what the fusion did. With a change test
    /// configured, a set of the same cameras as the last fused one in which none changed is not
    /// fused: the last cloud is given again (under this set's sequence and time) and the last
    /// report returned; [`Fuser::skipped`] counts them. A set where any camera changed is fused
    /// whole (the unchanged cameras' preprocessing is redone: their frames differ by noise).
    pub fn fuse(&mut self, set: &CaptureSet, out: &mut FusedCloud) -> &FusionReport {
        if self.unchanged(set) {
            self.skipped += 1;
            self.publish(set, out);
            return self.fusion.report();
        }
        let mut refs: [Option<&Capture>; MAX_CAMERAS] = [None; MAX_CAMERAS];
        for (r, c) in refs.iter_mut().zip(&set.captures) {
            *r = c.as_deref();
        }
        let n = set.captures.len().min(MAX_CAMERAS);
        // Merged into the fuser's own buffers (larger than the budget before decimation, and
        // grown once), then copied: the pooled cloud never holds more than the budget.
        self.fusion.fuse(&refs[..n], &mut self.world);
        if !self.detectors.is_empty() {
            let mut present = 0u64;
            for (k, (c, d)) in set.captures.iter().zip(&mut self.detectors).enumerate() {
                if let Some(c) = c.as_deref() {
                    present |= 1 << k;
                    d.accept(&c.depth);
                }
            }
            self.last_present = Some(present);
        }
        self.publish(set, out);
        self.fusion.report()
    }

    /// The fuser's current cloud into `out`, under `set`'s sequence and time.
    fn publish(&self, set: &CaptureSet, out: &mut FusedCloud) {
        let report = self.fusion.report();
        out.cloud.clone_from(&self.world.cloud);
        out.point_cameras.clone_from(&self.world.cameras);
        out.sequence = set.sequence;
        out.time_us = set.time_us;
        out.origin = set.origin;
        out.cameras = report.present();
        out.points_in = report.points_in;
        out.voxel_m = report.merge.voxel_m;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::pool::Pool;
    use holorig_sim::scene::{Motion, ObjectGeometry, person};
    use holorig_sim::{Pacing, RigConfig, Scene, SimRig};

    fn rig(motion: Motion) -> SimRig {
        let config = RigConfig {
            pacing: Pacing::AsFastAsPossible,
            color_resolution: None,
            azimuths_deg: vec![45.0, 225.0],
            ..RigConfig::default()
        };
        let raw = holorig_sim::rig::load_default_calibration()
            .expect("the sim rig needs the shared calibration");
        let scene = Scene::new(ObjectGeometry::Primitives(person()), motion, 2.2, 2.8);
        SimRig::new(config, scene, &raw).expect("sim rig")
    }

    /// Fuses frames `ns` of `rig` in order; returns the skip count and the last cloud.
    fn run(rig: &SimRig, ns: &[u64], change: Option<ChangeConfig>) -> (u64, Vec<FusedCloud>) {
        let cameras = rig
            .cameras
            .iter()
            .map(|c| CameraModel::new(&rig.calibration, &c.depth_to_world))
            .collect();
        let config = FusionConfig {
            point_budget: 5000,
            illumination: None,
            change,
            ..FusionConfig::default()
        };
        let mut fuser = Fuser::new(cameras, config);
        let pool = Pool::new(rig.cameras.len(), 0, Capture::default);
        let mut devices = rig.devices();
        let mut out = Vec::new();
        for &n in ns {
            let mut set = CaptureSet {
                sequence: n,
                ..CaptureSet::default()
            };
            for d in &mut devices {
                let mut c = pool.get();
                d.render(n, &mut c);
                set.captures.push(Some(c));
            }
            let mut fused = FusedCloud::default();
            fuser.fuse(&set, &mut fused);
            out.push(fused);
        }
        (fuser.skipped(), out)
    }

    #[test]
    fn a_still_scene_is_fused_once_and_a_moving_one_every_time() {
        let still = rig(Motion::still(0.5));
        let (skipped, clouds) = run(&still, &[0, 1, 2, 3], Some(ChangeConfig::default()));
        assert_eq!(skipped, 3);
        assert!(!clouds[0].cloud.is_empty());
        for c in &clouds[1..] {
            assert_eq!(c.cloud.positions, clouds[0].cloud.positions, "reused");
        }
        assert_eq!(clouds[3].sequence, 3, "under the new set's sequence");
        // Without the test every set is fused again: the noise moves the points.
        let (skipped, clouds) = run(&still, &[0, 1], None);
        assert_eq!(skipped, 0);
        assert_ne!(clouds[0].cloud.positions, clouds[1].cloud.positions);
        let moving = rig(Motion::default());
        let (skipped, _) = run(&moving, &[0, 3, 6], Some(ChangeConfig::default()));
        assert_eq!(skipped, 0);
    }
}
