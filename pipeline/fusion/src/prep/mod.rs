//! Per-camera preprocessing on the organised grid: unprojection with the range crop, then
//! background subtraction, the world box, floor removal, flying pixels, isolated outliers and
//! colour with an occlusion check. Every step only moves pixels from [`Status::Kept`] to its
//! own status, so [`CameraFrame::counts`] says what each step removed.
//!
//! Cross-camera illumination compensation ([`illumination`]) runs after all cameras of a set
//! are preprocessed.

pub mod background;
pub mod colour;
pub mod floor;
pub mod flying;
pub mod illumination;
pub mod outlier;

use crate::frame::{CameraFrame, Geometry, StatusCounts};
use crate::unproject::{CameraModel, unproject_with_background};
use glam::Vec3;
use holorig_core::capture::Capture;
use std::time::{Duration, Instant};

pub use background::{BackgroundConfig, BackgroundError, BackgroundModel, WorldBox};
pub use colour::{ColourConfig, ColourProjector, ColourScratch, ColourSource, ColourStats};
pub use floor::{FloorConfig, FloorFit, FloorFitter, FloorPlane};
pub use flying::{FlyingConfig, MeasuredDepth};
pub use illumination::{
    CameraView, ColorGain, Correspondence, CorrespondenceFinder, Gauge, IlluminationConfig,
    camera_view, seam_levels,
};
pub use outlier::OutlierConfig;

/// Every threshold of the preprocessing, with its unit. `Default` gives values tuned on the
/// synthetic rig (NFOV unbinned at 1-2 m).
#[derive(Clone, Debug, PartialEq)]
pub struct PrepConfig {
    /// Keep depths in [min, max] metres along the optical axis. Default (0.1, 2.0), the paper's.
    pub range_m: (f32, f32),
    /// Background subtraction (applies only once a [`BackgroundModel`] is set).
    pub background: BackgroundConfig,
    /// World-space box of interest; `None` (default) keeps everything.
    pub bounds: Option<WorldBox>,
    /// Floor removal.
    pub floor: FloorConfig,
    /// Flying-pixel filter.
    pub flying: FlyingConfig,
    /// Isolated-outlier removal.
    pub outlier: OutlierConfig,
    /// Colour lookup with the occlusion check.
    pub colour: ColourConfig,
}

impl Default for PrepConfig {
    fn default() -> Self {
        Self {
            range_m: (0.1, 2.0),
            background: BackgroundConfig::default(),
            bounds: None,
            floor: FloorConfig::default(),
            flying: FlyingConfig::default(),
            outlier: OutlierConfig::default(),
            colour: ColourConfig::default(),
        }
    }
}

/// Wall-clock time of each step of one [`Preprocessor::run`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PrepTimings {
    /// Unprojection and range crop.
    pub unproject: Duration,
    /// Background subtraction.
    pub background: Duration,
    /// World box (tested on the list of kept pixels the unprojection made).
    pub bounds: Duration,
    /// Floor fit (when it ran) and removal.
    pub floor: Duration,
    /// Flying pixels.
    pub flying: Duration,
    /// Outliers.
    pub outlier: Duration,
    /// Colour.
    pub colour: Duration,
}

impl PrepTimings {
    /// How many steps [`Self::steps`] lists.
    pub const STEPS: usize = 7;

    /// The steps' names and times, in pipeline order.
    pub fn steps(&self) -> [(&'static str, Duration); Self::STEPS] {
        [
            ("unproject", self.unproject),
            ("background", self.background),
            ("bounds", self.bounds),
            ("floor", self.floor),
            ("flying", self.flying),
            ("outlier", self.outlier),
            ("colour", self.colour),
        ]
    }

    /// Sum of all steps.
    pub fn total(&self) -> Duration {
        self.steps().iter().map(|(_, d)| *d).sum()
    }
}

/// What one [`Preprocessor::run`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PrepReport {
    /// Time per step.
    pub timings: PrepTimings,
    /// Pixels per status after the run.
    pub counts: StatusCounts,
    /// Colour lookup counts.
    pub colour: ColourStats,
}

/// One camera's preprocessor: owns its scratch buffers (reused, so a run allocates nothing
/// once they have grown to the frame size), its background model and its floor plane.
#[derive(Clone, Debug, Default)]
pub struct Preprocessor {
    camera: usize,
    background: Option<BackgroundModel>,
    floor: Option<FloorPlane>,
    fitter: FloorFitter,
    /// Frames to wait before the next floor fit attempt.
    floor_wait: u32,
    colour: ColourScratch,
    /// Pixels kept after background subtraction and the box.
    kept: Vec<u32>,
    /// Three rows of depths for the flying-pixel test.
    flying_rows: Vec<f32>,
    /// Pixels the outlier step's quick test leaves to its window scan.
    open: Vec<u32>,
    report: PrepReport,
}

impl Preprocessor {
    /// A preprocessor for camera `camera` (its index in the rig), with no background model and
    /// no floor plane yet.
    pub fn new(camera: usize) -> Self {
        Self {
            camera,
            ..Self::default()
        }
    }

    /// Use `model` for background subtraction from now on (`None` switches it off).
    pub fn set_background(&mut self, model: Option<BackgroundModel>) {
        self.background = model;
        self.floor_wait = 0;
    }

    /// The background model, if any.
    pub fn background(&self) -> Option<&BackgroundModel> {
        self.background.as_ref()
    }

    /// Use `plane` (world frame) for floor removal from now on. `None` makes the next run fit
    /// one again when [`FloorConfig::auto_fit`] is set.
    pub fn set_floor(&mut self, plane: Option<FloorPlane>) {
        self.floor = plane;
        self.floor_wait = 0;
    }

    /// The floor plane in use, if any.
    pub fn floor(&self) -> Option<FloorPlane> {
        self.floor
    }

    /// The pixels kept after background subtraction and the box (some may have been removed
    /// by a later step since: check their status).
    pub fn candidates(&self) -> &[u32] {
        &self.kept
    }

    /// Where each kept pixel's colour came from in the last run (for illumination
    /// correspondences; the entries of other pixels are stale).
    pub fn colour_sources(&self) -> &[ColourSource] {
        self.colour.sources()
    }

    /// The last run's report.
    pub fn report(&self) -> &PrepReport {
        &self.report
    }

    /// Preprocess one capture into `frame`: unproject -> background -> box -> floor -> flying
    /// -> outlier -> colour, each step as enabled in `cfg`.
    pub fn run(
        &mut self,
        model: &CameraModel,
        capture: &Capture,
        cfg: &PrepConfig,
        frame: &mut CameraFrame,
    ) -> &PrepReport {
        self.run_with(
            model,
            capture,
            cfg,
            frame,
            None::<fn(&Geometry, &mut Vec<Vec3>)>,
        )
    }

    /// [`Self::run`], with `alongside` run on the frame's final geometry and its normals
    /// buffer at the same time as the colour step, on the current rayon pool: the normals need
    /// only the points and statuses, which the colour step leaves as they are, and splitting a
    /// camera's work in two evens out the threads' loads at the end of a set.
    pub fn run_with(
        &mut self,
        model: &CameraModel,
        capture: &Capture,
        cfg: &PrepConfig,
        frame: &mut CameraFrame,
        alongside: Option<impl FnOnce(&Geometry, &mut Vec<Vec3>) + Send>,
    ) -> &PrepReport {
        let mut t = PrepTimings::default();
        let mut clock = Instant::now();
        // The background test runs inside the unprojection's pass: most of a frame is
        // background, and its points are then never computed or stored.
        let limits = match &mut self.background {
            Some(bg) if cfg.background.enabled => {
                if bg.config() != &cfg.background {
                    bg.retune(&cfg.background);
                }
                Some(bg.limits_mm())
            }
            _ => None,
        };
        unproject_with_background(
            model,
            self.camera,
            &capture.depth,
            cfg.range_m,
            limits,
            frame,
            &mut self.kept,
        );
        t.unproject = lap(&mut clock);
        // Fit the floor (from the background model when there is one, which still holds the
        // floor the frame's background test removed).
        let mut floor_fit_time = Duration::ZERO;
        if cfg.floor.enabled && self.floor.is_none() && cfg.floor.auto_fit {
            if self.floor_wait == 0 {
                let start = Instant::now();
                self.fitter.clear();
                match &self.background {
                    Some(bg) => self.fitter.add_background(model, bg, &cfg.floor),
                    None => self.fitter.add_frame(model, frame, &cfg.floor),
                }
                self.floor = self.fitter.fit(&cfg.floor).map(|f| f.plane);
                self.floor_wait = cfg.floor.refit_interval;
                floor_fit_time = start.elapsed();
                clock = Instant::now();
            } else {
                self.floor_wait -= 1;
            }
        }
        t.background = lap(&mut clock);
        if let Some(b) = &cfg.bounds {
            b.apply_to_list(model, frame, &mut self.kept);
        }
        t.bounds = lap(&mut clock);
        let kept = Pixels::List(&self.kept);
        if cfg.floor.enabled
            && let Some(plane) = self.floor
        {
            floor::remove(&plane, model, frame, &cfg.floor, kept);
        }
        t.floor = lap(&mut clock);
        t.floor += floor_fit_time;
        if cfg.flying.enabled {
            let depth = flying::MeasuredDepth {
                mm: &capture.depth.data_mm,
                range_mm: crate::unproject::range_mm(cfg.range_m),
            };
            flying::apply(frame, depth, &cfg.flying, &mut self.flying_rows);
        }
        t.flying = lap(&mut clock);
        if cfg.outlier.enabled {
            outlier::apply(frame, &cfg.outlier, &mut self.open);
        }
        t.outlier = lap(&mut clock);
        let parts = frame.parts();
        let geometry = parts.geometry;
        let scratch = &mut self.colour;
        let mut colour_step = move || {
            let start = Instant::now();
            let stats = if cfg.colour.enabled {
                let out = colour::Written {
                    colors: parts.colors,
                    issues: parts.issues,
                };
                colour::apply_to(model, capture, &cfg.colour, scratch, &geometry, out, kept)
            } else {
                ColourStats::default()
            };
            (stats, start.elapsed())
        };
        let normals = parts.normals;
        let (colour, colour_time) = match alongside {
            Some(f) => rayon::join(colour_step, || f(&geometry, normals)).0,
            None => colour_step(),
        };
        t.colour = colour_time;
        self.report = PrepReport {
            timings: t,
            counts: frame.counts(),
            colour,
        };
        for issue in &frame.issues {
            tracing::debug!(
                camera = self.camera,
                issue = issue.describe(),
                "frame issue"
            );
        }
        &self.report
    }
}

/// The pixels a step looks at: the whole grid, or a list of pixel indices (the preprocessor
/// passes the pixels kept after background subtraction, so that the later steps do not scan
/// the whole grid for the few percent of pixels that remain).
#[derive(Clone, Copy, Debug)]
pub enum Pixels<'a> {
    /// Every pixel of the grid.
    All,
    /// These pixel indices (row-major); out-of-grid indices are skipped.
    List(&'a [u32]),
}

impl Pixels<'_> {
    /// Call `f` with each pixel index below `n`.
    #[inline]
    pub(crate) fn each(self, n: usize, mut f: impl FnMut(usize)) {
        match self {
            Pixels::All => (0..n).for_each(f),
            Pixels::List(list) => {
                for &i in list {
                    if (i as usize) < n {
                        f(i as usize);
                    }
                }
            }
        }
    }
}

/// Time since `clock`, restarting it.
fn lap(clock: &mut Instant) -> Duration {
    let now = Instant::now();
    let d = now - *clock;
    *clock = now;
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_gives_the_grid_or_the_list_within_it() {
        let n = 7 * 5 - 3;
        let mut seen = Vec::new();
        Pixels::All.each(n, |i| seen.push(i));
        assert_eq!(seen, (0..n).collect::<Vec<_>>());
        // A list in any order, with indices past the grid (skipped).
        let list = [0u32, 6, 7, 8, 30, 31, 3, 20, 13, 40, 12];
        seen.clear();
        Pixels::List(&list).each(n, |i| seen.push(i));
        let want: Vec<_> = list
            .iter()
            .map(|&i| i as usize)
            .filter(|&i| i < n)
            .collect();
        assert_eq!(seen, want);
    }
}
