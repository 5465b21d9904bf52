//! The whole fusion of one capture set: every camera's frame preprocessed on its own organised
//! grid (in parallel), given grid normals and regularised, then integrated into one world-frame
//! cloud under a point budget. Buffers live in [`Fusion`] and are reused set after set.

use crate::frame::{CameraFrame, FrameIssue, StatusCounts};
use crate::integrate::{MergeReport, VoxelMerger, WorldCloud};
use crate::unproject::{CameraModel, unproject};
use holorig_core::capture::Capture;
use rayon::prelude::*;
use std::time::Instant;

/// Fusion parameters (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct FusionConfig {
    /// Depths kept along the optical axis, metres (the paper keeps 0.1-2.0 m).
    pub range_m: (f32, f32),
    /// Merge voxel edge, metres.
    pub voxel_m: f32,
    /// Most points the fused cloud may hold.
    pub point_budget: usize,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            range_m: (0.1, 2.0),
            voxel_m: 0.005,
            point_budget: 200_000,
        }
    }
}

/// Time spent per step on one capture set, milliseconds. Per-camera steps are summed over
/// cameras (CPU time; they run in parallel); `total_ms` is the wall time of the whole set.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepTimes {
    /// Unprojection and range crop.
    pub unproject_ms: f64,
    /// Into the world frame and merged under the budget.
    pub integrate_ms: f64,
    /// Wall time of the whole fusion.
    pub total_ms: f64,
}

/// What one camera's frame went through.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraReport {
    /// Pixels per status.
    pub counts: StatusCounts,
    /// Frame-level issues met.
    pub issues: Vec<FrameIssue>,
    /// False when the set had no frame from this camera.
    pub present: bool,
}

/// What the fusion of one capture set did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FusionReport {
    /// Per camera.
    pub cameras: Vec<CameraReport>,
    /// Points going into the merge (kept pixels plus inserted points).
    pub points_in: usize,
    /// The merge.
    pub merge: MergeReport,
    /// Step times.
    pub times: StepTimes,
}

impl FusionReport {
    /// Pixel counts summed over cameras.
    pub fn counts(&self) -> StatusCounts {
        let mut c = StatusCounts::default();
        for cam in &self.cameras {
            c.add(&cam.counts);
        }
        c
    }

    /// Cameras that contributed a frame.
    pub fn present(&self) -> usize {
        self.cameras.iter().filter(|c| c.present).count()
    }
}

struct CameraState {
    model: CameraModel,
    frame: CameraFrame,
    unproject_ms: f64,
}

/// The fusion worker.
pub struct Fusion {
    cameras: Vec<CameraState>,
    config: FusionConfig,
    raw: WorldCloud,
    merger: VoxelMerger,
    report: FusionReport,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Fusion {
    /// A fusion worker for cameras `models` (index = the captures' camera index).
    pub fn new(models: Vec<CameraModel>, config: FusionConfig) -> Self {
        let cameras = models
            .into_iter()
            .map(|model| CameraState {
                model,
                frame: CameraFrame::default(),
                unproject_ms: 0.0,
            })
            .collect();
        Self {
            cameras,
            config,
            raw: WorldCloud::default(),
            merger: VoxelMerger::default(),
            report: FusionReport::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &FusionConfig {
        &self.config
    }

    /// The cameras' models.
    pub fn models(&self) -> impl Iterator<Item = &CameraModel> {
        self.cameras.iter().map(|c| &c.model)
    }

    /// Camera `k`'s organised frame from the last fused set.
    pub fn frame(&self, k: usize) -> Option<&CameraFrame> {
        self.cameras.get(k).map(|c| &c.frame)
    }

    /// Fuse one capture set (`captures[k]` from camera k, `None` where missing) into `out`.
    pub fn fuse(&mut self, captures: &[Option<&Capture>], out: &mut WorldCloud) -> &FusionReport {
        let start = Instant::now();
        let config = &self.config;
        self.cameras
            .par_iter_mut()
            .enumerate()
            .for_each(|(k, cam)| {
                cam.unproject_ms = 0.0;
                let Some(capture) = captures.get(k).copied().flatten() else {
                    cam.frame.reset(k, 0, 0);
                    return;
                };
                let t = Instant::now();
                unproject(
                    &cam.model,
                    k,
                    &capture.depth,
                    config.range_m,
                    &mut cam.frame,
                );
                cam.unproject_ms = ms(t);
            });
        let t = Instant::now();
        self.raw.clear();
        for cam in &self.cameras {
            self.raw.push_frame(&cam.model, &cam.frame);
        }
        let merge =
            self.merger
                .merge_within_budget(&self.raw, config.voxel_m, config.point_budget, out);
        let integrate_ms = ms(t);

        let r = &mut self.report;
        r.cameras
            .resize_with(self.cameras.len(), CameraReport::default);
        for ((k, cam), rep) in self.cameras.iter().enumerate().zip(r.cameras.iter_mut()) {
            rep.present = captures.get(k).copied().flatten().is_some();
            rep.counts = cam.frame.counts();
            // Logged when a camera's issues change, not at every frame (30 per second).
            for issue in &cam.frame.issues {
                if !rep.issues.contains(issue) {
                    tracing::warn!(camera = k, issue = issue.describe(), "fusion: frame issue");
                }
            }
            rep.issues.clone_from(&cam.frame.issues);
        }
        r.points_in = self.raw.len();
        r.merge = merge;
        r.times = StepTimes {
            unproject_ms: self.cameras.iter().map(|c| c.unproject_ms).sum(),
            integrate_ms,
            total_ms: ms(start),
        };
        &self.report
    }
}
