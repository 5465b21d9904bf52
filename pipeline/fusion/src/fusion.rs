//! The whole fusion of one capture set: every camera's frame preprocessed on its own organised
//! grid (in parallel), given grid normals and regularised, then integrated into one world-frame
//! cloud under a point budget. Buffers live in [`Fusion`] and are reused set after set.

use crate::frame::{CameraFrame, FrameIssue, Geometry, Status, StatusCounts};
use crate::integrate::{Bucketed, MergeReport, VoxelMerger, WorldCloud, fill_missing_normals};
use crate::normals::{GridNormalConfig, GridNormalScratch, PaperNormalConfig, PaperNormals, View};
use crate::prep::background::{BackgroundError, BackgroundModel};
use crate::prep::illumination::{
    self, ColorGain, Correspondence, CorrespondenceFinder, GainSolver, IlluminationConfig,
    camera_view,
};
use crate::prep::{Pixels, PrepConfig, PrepReport, Preprocessor};
use crate::regularise::{RegulariseConfig, Regularised, Regulariser};
use crate::unproject::CameraModel;
use glam::Vec3;
use holorig_core::capture::Capture;
use holorig_core::capture::DepthImage;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};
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

/// Illumination compensation: per-camera colour gains solved on overlaps now and then (the
/// lighting changes slowly; the solve costs several milliseconds), applied to every set.
#[derive(Clone, Debug, PartialEq)]
pub struct IlluminationSchedule {
    /// The correspondence search and solve.
    pub config: IlluminationConfig,
    /// Solve on every n-th capture set (1 = every set), from the first.
    pub every_sets: u32,
}

impl Default for IlluminationSchedule {
    fn default() -> Self {
        Self {
            config: IlluminationConfig::default(),
            every_sets: 30,
        }
    }
}

/// Most cameras one fusion takes: the rig's limit (camera indices are stored as `u8`).
pub use holorig_core::source::MAX_CAMERAS;

/// Fusion parameters (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct FusionConfig {
    /// Per-camera preprocessing: range crop (the paper keeps 0.1-2.0 m), background, box,
    /// floor, flying pixels, outliers, colour.
    pub prep: PrepConfig,
    /// Illumination compensation; `None` skips it.
    pub illumination: Option<IlluminationSchedule>,
    /// Normals, computed per camera before regularisation (inserted points keep the normal
    /// of the triangle they were inserted in).
    pub normals: NormalMethod,
    /// Regularisation of sparse regions; `None` skips it.
    pub regularise: Option<RegulariseConfig>,
    /// Merge voxel edge, metres.
    pub voxel_m: f32,
    /// Most points the fused cloud may hold.
    pub point_budget: usize,
    /// Skip a capture set in which no camera's depth changed beyond the noise (the previous
    /// fused cloud is reused; see [`crate::change`]); `None` fuses every set.
    pub change: Option<crate::change::ChangeConfig>,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            prep: PrepConfig::default(),
            illumination: Some(IlluminationSchedule::default()),
            normals: NormalMethod::default(),
            regularise: Some(RegulariseConfig::default()),
            voxel_m: 0.005,
            point_budget: 200_000,
            change: None,
        }
    }
}

/// Time spent per step on one capture set, milliseconds. Per-camera steps are summed over
/// cameras (CPU time; they run in parallel); `total_ms` is the wall time of the whole set.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepTimes {
    /// Preprocessing (unprojection, range crop, background, box, floor, flying pixels,
    /// outliers, colour).
    pub prep_ms: f64,
    /// Illumination compensation: solving (on the sets it runs) and applying the gains.
    pub illumination_ms: f64,
    /// Normals (grid or paper, whichever is configured).
    pub normals_ms: f64,
    /// Regularisation.
    pub regularise_ms: f64,
    /// Into the world frame and merged under the budget.
    pub integrate_ms: f64,
    /// Wall time of the whole fusion.
    pub total_ms: f64,
    /// Wall times of its phases: cameras alone before they meet (prep, normals; on sets that
    /// do not solve the colour gains, everything per camera), the colour gains, cameras alone
    /// after (gains applied, regularisation, into the world frame and the merge's shares; only
    /// on sets that solve the gains), the merge.
    pub phases_ms: [f64; 4],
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
    /// The preprocessing's own report (step times, counts, colour sources).
    pub prep: PrepReport,
    /// Wall time of this camera's own work in the set (everything but the colour-gain solve
    /// and the merge), milliseconds.
    pub work_ms: f64,
}

/// What the fusion of one capture set did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FusionReport {
    /// Per camera.
    pub cameras: Vec<CameraReport>,
    /// Points going into the merge (kept pixels plus inserted points).
    pub points_in: usize,
    /// Colour correspondences found between cameras (on sets that solved the gains).
    pub correspondences: usize,
    /// Mean colour difference between cameras on their overlaps after compensation, sRGB
    /// levels (on sets that solved the gains; NaN-free, 0 when none).
    pub seam_levels: f32,
    /// The merge.
    pub merge: MergeReport,
    /// Points of the fused cloud whose normal could not be estimated (none, or its voxel's
    /// cancelled), given the unit vector toward their camera's centre instead.
    pub viewing_ray_normals: usize,
    /// Points dropped for want of any normal (no camera ray either): the cloud holds
    /// `merge.points_out` less these.
    pub dropped_without_normal: usize,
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

    /// The cameras' own work summed over them, milliseconds.
    pub fn work_ms(&self) -> f64 {
        self.cameras.iter().map(|c| c.work_ms).sum()
    }

    /// How long `threads` threads stood idle in the cameras' first phase, milliseconds: its
    /// wall time less their work shared out evenly.
    pub fn idle_ms(&self, threads: usize) -> f64 {
        self.times.phases_ms[0] - self.work_ms() / threads.max(1) as f64
    }
}

/// One camera's step times in the last set, milliseconds.
#[derive(Clone, Copy, Default)]
struct CameraTimes {
    prep_ms: f64,
    normals_ms: f64,
    regularise_ms: f64,
    /// Applying the colour gain.
    gain_ms: f64,
    /// Into the world frame and the merge's shares.
    world_ms: f64,
    /// Wall time of all of it (the scheduler's cost estimate for the next set).
    wall_ms: f64,
}

struct CameraState {
    /// Its index in the rig.
    k: usize,
    model: CameraModel,
    prep: Preprocessor,
    gain: ColorGain,
    frame: CameraFrame,
    grid: GridNormalScratch,
    paper: PaperNormals,
    kept: Vec<Vec3>,
    kept_normals: Vec<Vec3>,
    regulariser: Regulariser,
    regularised: Regularised,
    /// Its points (kept and inserted) in the world frame, summed per voxel and sorted into
    /// the merge's shares.
    buckets: Bucketed,
    times: CameraTimes,
}

impl CameraState {
    fn new(k: usize, model: CameraModel) -> Self {
        Self {
            k,
            model,
            prep: Preprocessor::new(k),
            gain: ColorGain::IDENTITY,
            frame: CameraFrame::default(),
            grid: GridNormalScratch::default(),
            paper: PaperNormals::default(),
            kept: Vec::new(),
            kept_normals: Vec::new(),
            regulariser: Regulariser::default(),
            regularised: Regularised::default(),
            buckets: Bucketed::default(),
            times: CameraTimes::default(),
        }
    }

    /// What this camera does alone before the cameras meet: preprocessing and normals.
    fn prepare(&mut self, k: usize, capture: Option<&Capture>, config: &FusionConfig) {
        self.times = CameraTimes::default();
        self.regularised.cloud.clear();
        self.buckets.clear();
        let Some(capture) = capture else {
            self.frame.reset(k, 0, 0);
            return;
        };
        let t = Instant::now();
        match &config.normals {
            // The grid normals run beside the colour lookup (both only read the geometry).
            NormalMethod::Grid(c) => {
                let grid = &mut self.grid;
                let normals_ms = &mut self.times.normals_ms;
                let normals = |g: &Geometry, n: &mut Vec<Vec3>| {
                    let t = Instant::now();
                    crate::normals::grid::grid_normals_of(g, n, c, grid);
                    *normals_ms = ms(t);
                };
                let report = self.prep.run_with(
                    &self.model,
                    capture,
                    &config.prep,
                    &mut self.frame,
                    Some(normals),
                );
                // The sum of its steps: the colour step ran beside the normals.
                self.times.prep_ms = report.timings.total().as_secs_f64() * 1e3;
            }
            NormalMethod::Paper(c) => {
                self.prep
                    .run(&self.model, capture, &config.prep, &mut self.frame);
                self.times.prep_ms = ms(t);
                let t = Instant::now();
                self.paper_normals(c);
                self.times.normals_ms = ms(t);
            }
        }
    }

    /// What it does alone after the colour gains are known: correct its colours, then
    /// regularise (inserted points take the corrected colours of their triangle).
    fn finish(&mut self, config: &FusionConfig) {
        let model = &self.model;
        if self.frame.is_empty() {
            return;
        }
        let t = Instant::now();
        if config.illumination.is_some() && self.gain != ColorGain::IDENTITY {
            illumination::apply(
                &self.gain,
                &mut self.frame,
                Pixels::List(self.prep.candidates()),
            );
        }
        self.times.gain_ms = ms(t);
        let t = Instant::now();
        if let Some(c) = &config.regularise {
            self.regulariser.config.clone_from(c);
            self.regulariser.run(&self.frame, &mut self.regularised);
        }
        self.times.regularise_ms = ms(t);
        let t = Instant::now();
        let r = &self.regularised.cloud;
        // Summed per voxel here, in parallel, rather than in the merge's scan of every point.
        self.buckets.build_camera(
            model,
            &self.frame,
            self.prep.candidates(),
            (&r.positions, &r.colors, &r.normals),
            config.voxel_m,
            rayon::current_num_threads() * crate::integrate::SHARES_PER_THREAD,
        );
        self.times.world_ms = ms(t);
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
        self.paper.compute(
            &self.kept,
            View::Point(Vec3::ZERO),
            config,
            &mut self.kept_normals,
        );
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
    no_buckets: Bucketed,
    merger: VoxelMerger,
    finder: CorrespondenceFinder,
    correspondences: Vec<Correspondence>,
    solver: GainSolver,
    gains: Vec<ColorGain>,
    sets: u64,
    report: FusionReport,
}

/// Run `work` on every camera, in parallel on the current rayon pool: the cameras' loads
/// differ (the front ones see more of the object), so each thread takes the costliest camera
/// left (by its wall time in the last set) as soon as it is free. This greedy
/// longest-first order ends a set with the threads at most about one small camera apart;
/// rayon's halving of the list left one thread idle for several milliseconds at the end.
/// Allocates nothing.
fn longest_first(cameras: &mut [CameraState], work: impl Fn(&mut CameraState) + Sync) {
    let n = cameras.len().min(MAX_CAMERAS);
    let mut order = [0usize; MAX_CAMERAS];
    for (j, o) in order[..n].iter_mut().enumerate() {
        *o = j;
    }
    order[..n].sort_unstable_by(|&a, &b| {
        cameras[b]
            .times
            .wall_ms
            .total_cmp(&cameras[a].times.wall_ms)
            .then(a.cmp(&b))
    });
    // Each camera behind its own (uncontended) lock: a thread takes one by index.
    let slots: [Mutex<Option<&mut CameraState>>; MAX_CAMERAS] =
        std::array::from_fn(|_| Mutex::new(None));
    for (slot, cam) in slots.iter().zip(cameras.iter_mut()) {
        *slot.lock().unwrap_or_else(PoisonError::into_inner) = Some(cam);
    }
    let next = AtomicUsize::new(0);
    let threads = rayon::current_num_threads().clamp(1, n.max(1));
    (0..threads).into_par_iter().with_max_len(1).for_each(|_| {
        loop {
            let j = next.fetch_add(1, Ordering::Relaxed);
            let Some(&k) = order[..n].get(j) else { break };
            let mut slot = slots[k].lock().unwrap_or_else(PoisonError::into_inner);
            if let Some(cam) = slot.as_deref_mut() {
                work(cam);
            }
        }
    });
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Fusion {
    /// A fusion worker for cameras `models` (index = the captures' camera index). At most
    /// [`MAX_CAMERAS`] are used.
    pub fn new(models: Vec<CameraModel>, config: FusionConfig) -> Self {
        let cameras = models
            .into_iter()
            .take(MAX_CAMERAS)
            .enumerate()
            .map(|(k, model)| CameraState::new(k, model))
            .collect();
        Self {
            cameras,
            config,
            no_buckets: Bucketed::default(),
            merger: VoxelMerger::default(),
            finder: CorrespondenceFinder::default(),
            correspondences: Vec::new(),
            solver: GainSolver::default(),
            gains: Vec::new(),
            sets: 0,
            report: FusionReport::default(),
        }
    }

    /// Learn camera `k`'s background from depth frames of the empty scene (replacing any it
    /// had); the floor is then fitted from it on the next set.
    pub fn learn_background<'a>(
        &mut self,
        k: usize,
        frames: impl IntoIterator<Item = &'a DepthImage>,
    ) -> Result<(), BackgroundError> {
        let model = BackgroundModel::learn(frames, &self.config.prep.background)?;
        if let Some(cam) = self.cameras.get_mut(k) {
            cam.prep.set_background(Some(model));
            cam.prep.set_floor(None);
        }
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &FusionConfig {
        &self.config
    }

    /// What the last [`Fusion::fuse`] did (default before the first).
    pub fn report(&self) -> &FusionReport {
        &self.report
    }

    /// Camera `k`'s organised frame from the last fused set.
    pub fn frame(&self, k: usize) -> Option<&CameraFrame> {
        self.cameras.get(k).map(|c| &c.frame)
    }

    /// The points camera `k`'s regularisation inserted in the last set (camera frame).
    pub fn inserted(&self, k: usize) -> Option<&Regularised> {
        self.cameras.get(k).map(|c| &c.regularised)
    }

    /// Fuse one capture set (`captures[k]` from camera k, `None` where missing) into `out`.
    pub fn fuse(&mut self, captures: &[Option<&Capture>], out: &mut WorldCloud) -> &FusionReport {
        let start = Instant::now();
        let config = &self.config;
        // On the sets that solve the colour gains the cameras meet between their two halves
        // (the gains come from this set's colours); on the others each camera runs straight
        // through with the gains it has, one parallel region instead of two.
        let solve = config
            .illumination
            .as_ref()
            .is_some_and(|ill| self.sets.is_multiple_of(ill.every_sets.max(1) as u64));
        longest_first(&mut self.cameras, |cam| {
            let t = Instant::now();
            cam.prepare(cam.k, captures.get(cam.k).copied().flatten(), config);
            if !solve {
                cam.finish(config);
            }
            cam.times.wall_ms = ms(t);
        });
        let prepare_ms = ms(start);
        let t = Instant::now();
        let mut solved = None;
        if let Some(ill) = &config.illumination
            && solve
        {
            let views = self
                .cameras
                .iter()
                .filter(|c| !c.frame.is_empty())
                .map(|c| camera_view(&c.model, &c.frame, Some(c.prep.colour_sources())));
            self.finder
                .collect(views, &ill.config, &mut self.correspondences);
            self.solver.solve(
                &self.correspondences,
                self.cameras.len(),
                &ill.config,
                &mut self.gains,
            );
            for (cam, g) in self.cameras.iter_mut().zip(&self.gains) {
                cam.gain = *g;
            }
            solved = Some(illumination::seam_levels(
                &self.correspondences,
                Some(self.gains.as_slice()),
            ));
        }
        let solve_ms = ms(t);
        self.sets += 1;
        let t = Instant::now();
        if solve {
            longest_first(&mut self.cameras, |cam| {
                let t = Instant::now();
                cam.finish(config);
                cam.times.wall_ms += ms(t);
            });
        }
        let finish_ms = ms(t);
        let t = Instant::now();
        let mut buckets = [&self.no_buckets; MAX_CAMERAS];
        for (b, cam) in buckets.iter_mut().zip(&self.cameras) {
            *b = &cam.buckets;
        }
        let buckets = &buckets[..self.cameras.len().min(MAX_CAMERAS)];
        let points_in = buckets.iter().map(|b| b.points()).sum();
        let merge = self
            .merger
            .merge_buckets_within_budget(buckets, config.point_budget, out);
        // No zero or NaN normal leaves the fusion: the back-face rule and the obliquity weight
        // downstream would treat it arbitrarily.
        let mut centres = [Vec3::ZERO; MAX_CAMERAS];
        for (c, cam) in centres.iter_mut().zip(&self.cameras) {
            *c = cam.model.centre_world();
        }
        let filled = fill_missing_normals(out, &centres[..self.cameras.len().min(MAX_CAMERAS)]);
        let merge_ms = ms(t);
        let integrate_ms = merge_ms + self.cameras.iter().map(|c| c.times.world_ms).sum::<f64>();

        let r = &mut self.report;
        r.cameras
            .resize_with(self.cameras.len(), CameraReport::default);
        for ((k, cam), rep) in self.cameras.iter().enumerate().zip(r.cameras.iter_mut()) {
            rep.present = captures.get(k).copied().flatten().is_some();
            rep.prep.clone_from(cam.prep.report());
            rep.counts = if rep.present {
                rep.prep.counts
            } else {
                StatusCounts::default()
            };
            rep.inserted = cam.regularised.cloud.len();
            rep.work_ms = cam.times.wall_ms;
            // Logged when a camera's issues change, not at every frame (30 per second).
            for issue in &cam.frame.issues {
                if !rep.issues.contains(issue) {
                    tracing::warn!(camera = k, issue = issue.describe(), "fusion: frame issue");
                }
            }
            rep.issues.clone_from(&cam.frame.issues);
        }
        r.points_in = points_in;
        if let Some(seam) = solved {
            r.correspondences = self.correspondences.len();
            r.seam_levels = if seam.is_finite() { seam } else { 0.0 };
        }
        r.merge = merge;
        r.viewing_ray_normals = filled.viewing_ray;
        r.dropped_without_normal = filled.dropped;
        r.times = StepTimes {
            prep_ms: self.cameras.iter().map(|c| c.times.prep_ms).sum(),
            illumination_ms: solve_ms + self.cameras.iter().map(|c| c.times.gain_ms).sum::<f64>(),
            normals_ms: self.cameras.iter().map(|c| c.times.normals_ms).sum(),
            regularise_ms: self.cameras.iter().map(|c| c.times.regularise_ms).sum(),
            integrate_ms,
            total_ms: ms(start),
            phases_ms: [prepare_ms, solve_ms, finish_ms, merge_ms],
        };
        &self.report
    }
}
