//! The whole fusion of one capture set: every camera's frame preprocessed on its own organised
//! grid (in parallel), given grid normals and regularised, then integrated into one world-frame
//! cloud under a point budget. Buffers live in [`Fusion`] and are reused set after set.

use crate::frame::{CameraFrame, FrameIssue, Status, StatusCounts};
use crate::integrate::{MergeReport, VoxelMerger, WorldCloud};
use crate::normals::{GridNormalConfig, GridNormalScratch, PaperNormalConfig, PaperNormals, View};
use crate::regularise::{RegulariseConfig, Regularised, Regulariser};
use crate::unproject::{CameraModel, unproject};
use glam::Vec3;
use holorig_core::capture::Capture;
use rayon::prelude::*;
use std::time::Instant;

/// How point normals are computed.
#[derive(Clone, Debug, PartialEq)]
pub enum NormalMethod {
    /// On each camera's organised grid (fast; the default).
    Grid(GridNormalConfig),
    /// The paper's: nearest neighbours, their Delaunay triangulation, the mean of the 1-ring
    /// face normals; on each camera's kept points (a reference, far slower).
    Paper(PaperNormalConfig),
}

impl Default for NormalMethod {
    fn default() -> Self {
        NormalMethod::Grid(GridNormalConfig::default())
    }
}

/// Fusion parameters (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct FusionConfig {
    /// Depths kept along the optical axis, metres (the paper keeps 0.1-2.0 m).
    pub range_m: (f32, f32),
    /// Normals, computed per camera before regularisation (inserted points keep the normal
    /// of the triangle they were inserted in).
    pub normals: NormalMethod,
    /// Regularisation of sparse regions; `None` skips it.
    pub regularise: Option<RegulariseConfig>,
    /// Merge voxel edge, metres.
    pub voxel_m: f32,
    /// Most points the fused cloud may hold.
    pub point_budget: usize,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            range_m: (0.1, 2.0),
            normals: NormalMethod::default(),
            regularise: Some(RegulariseConfig::default()),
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
    /// Normals (grid or paper, whichever is configured).
    pub normals_ms: f64,
    /// Regularisation.
    pub regularise_ms: f64,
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
    /// Points inserted by regularisation.
    pub inserted: usize,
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

#[derive(Default)]
struct CameraState {
    model: Option<CameraModel>,
    frame: CameraFrame,
    grid: GridNormalScratch,
    paper: PaperNormals,
    kept: Vec<Vec3>,
    kept_normals: Vec<Vec3>,
    regulariser: Regulariser,
    regularised: Regularised,
    times: [f64; 3],
}

impl CameraState {
    /// Everything this camera does alone, on its own grid.
    fn process(&mut self, k: usize, capture: Option<&Capture>, config: &FusionConfig) {
        self.times = [0.0; 3];
        self.regularised.cloud.clear();
        let (Some(model), Some(capture)) = (&self.model, capture) else {
            self.frame.reset(k, 0, 0);
            return;
        };
        let t = Instant::now();
        unproject(model, k, &capture.depth, config.range_m, &mut self.frame);
        self.times[0] = ms(t);
        let t = Instant::now();
        match &config.normals {
            NormalMethod::Grid(c) => crate::normals::grid_normals(&mut self.frame, c, &mut self.grid),
            NormalMethod::Paper(c) => self.paper_normals(c),
        }
        self.times[1] = ms(t);
        let t = Instant::now();
        if let Some(c) = &config.regularise {
            self.regulariser.config.clone_from(c);
            self.regulariser.run(&self.frame, &mut self.regularised);
        }
        self.times[2] = ms(t);
    }

    /// The paper's normals over this camera's kept points, oriented toward the camera (the
    /// origin of its frame).
    fn paper_normals(&mut self, config: &PaperNormalConfig) {
        let f = &mut self.frame;
        self.kept.clear();
        self.kept.extend(
            f.points
                .iter()
                .zip(&f.status)
                .filter(|(_, s)| **s == Status::Kept)
                .map(|(p, _)| *p),
        );
        self.paper
            .compute(&self.kept, View::Point(Vec3::ZERO), config, &mut self.kept_normals);
        let mut it = self.kept_normals.iter();
        for (n, s) in f.normals.iter_mut().zip(&f.status) {
            if *s == Status::Kept {
                *n = it.next().copied().unwrap_or(Vec3::ZERO);
            }
        }
    }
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
                model: Some(model),
                ..CameraState::default()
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
        self.cameras.iter().filter_map(|c| c.model.as_ref())
    }

    /// Camera `k`'s organised frame from the last fused set.
    pub fn frame(&self, k: usize) -> Option<&CameraFrame> {
        self.cameras.get(k).map(|c| &c.frame)
    }

    /// The points camera `k`'s regularisation inserted in the last set (camera frame).
    pub fn inserted(&self, k: usize) -> Option<&Regularised> {
        self.cameras.get(k).map(|c| &c.regularised)
    }

    /// The cloud of the last set as integrated, before the merge (world frame).
    pub fn integrated(&self) -> &WorldCloud {
        &self.raw
    }

    /// Fuse one capture set (`captures[k]` from camera k, `None` where missing) into `out`.
    pub fn fuse(&mut self, captures: &[Option<&Capture>], out: &mut WorldCloud) -> &FusionReport {
        let start = Instant::now();
        let config = &self.config;
        self.cameras
            .par_iter_mut()
            .enumerate()
            .for_each(|(k, cam)| cam.process(k, captures.get(k).copied().flatten(), config));
        let t = Instant::now();
        self.raw.clear();
        for (k, cam) in self.cameras.iter().enumerate() {
            let Some(model) = &cam.model else { continue };
            self.raw.push_frame(model, &cam.frame);
            let r = &cam.regularised.cloud;
            self.raw
                .push_camera_points(model, k, &r.positions, &r.colors, &r.normals);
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
            rep.inserted = cam.regularised.cloud.len();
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
            unproject_ms: self.cameras.iter().map(|c| c.times[0]).sum(),
            normals_ms: self.cameras.iter().map(|c| c.times[1]).sum(),
            regularise_ms: self.cameras.iter().map(|c| c.times[2]).sum(),
            integrate_ms,
            total_ms: ms(start),
        };
        &self.report
    }
}
