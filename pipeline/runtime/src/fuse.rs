//! The fusion stage's worker: a capture set through [`holorig_fusion::Fusion`] (per-camera
//! preprocessing, normals, regularisation, integration under a point budget) into a pooled
//! [`FusedCloud`].

use crate::group::CaptureSet;
use holorig_core::capture::{Capture, DepthImage};
use holorig_core::cloud::PointCloud;
use holorig_fusion::fusion::MAX_CAMERAS;
use holorig_fusion::integrate::WorldCloud;
pub use holorig_fusion::prep::background::BackgroundError;
pub use holorig_fusion::{CameraModel, Fusion, FusionConfig, FusionReport};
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
}

impl Fuser {
    /// A fuser for the given cameras (index = camera index of the captures).
    pub fn new(cameras: Vec<CameraModel>, config: FusionConfig) -> Self {
        Self {
            fusion: Fusion::new(cameras, config),
            world: WorldCloud::default(),
        }
    }

    /// Learn camera `k`'s background from depth frames of the empty scene.
    pub fn learn_background<'a>(
        &mut self,
        k: usize,
        frames: impl IntoIterator<Item = &'a DepthImage>,
    ) -> Result<(), BackgroundError> {
        self.fusion.learn_background(k, frames)
    }

    /// Fuse one capture set into `out`; returns what the fusion did.
    pub fn fuse(&mut self, set: &CaptureSet, out: &mut FusedCloud) -> &FusionReport {
        let mut refs: [Option<&Capture>; MAX_CAMERAS] = [None; MAX_CAMERAS];
        for (r, c) in refs.iter_mut().zip(&set.captures) {
            *r = c.as_deref();
        }
        let n = set.captures.len().min(MAX_CAMERAS);
        // Merged into the fuser's own buffers (larger than the budget before decimation, and
        // grown once), then copied: the pooled cloud never holds more than the budget.
        let report = self.fusion.fuse(&refs[..n], &mut self.world);
        out.cloud.clone_from(&self.world.cloud);
        out.point_cameras.clone_from(&self.world.cameras);
        out.sequence = set.sequence;
        out.time_us = set.time_us;
        out.origin = set.origin;
        out.cameras = report.present();
        out.points_in = report.points_in;
        out.voxel_m = report.merge.voxel_m;
        report
    }
}
