//! Extrinsic calibration of the rig: every camera's depth-camera-to-world pose from 3D target
//! points (ChArUco corners of a cuboid box) that several cameras see, or from overlapping clouds.
//!
//! Units: metres and radians in every public type, `f64` throughout. The world frame is the
//! reference camera's depth-camera frame (docs/conventions.md): its pose is the identity.
//!
//! Solvers:
//! - [`paper_gd`]: the paper's plain gradient descent from identity poses (the baseline).
//! - [`kabsch`]: weighted closed-form rigid fits per camera pair and their chaining over a
//!   spanning tree from the reference camera.
//! - [`joint`]: all poses at once, robust Levenberg-Marquardt, started from the chaining.
//! - [`icp`]: markerless point-to-plane ICP between overlapping clouds, and [`ransac`] for a
//!   start from putative 3D-3D matches with many outliers.
//! - [`bundle`]: from a 3D solution, every pose and the target's fitted to the target corners'
//!   pixels in every colour image (what the operator's calibration ends with), and each depth
//!   camera's offset (and scale, over a deep enough span) against the target's faces.
//!
//! [`eval`] splits observations into fit and held-out sets and measures a solution;
//! `holorig_sim::calib_target` makes observations of the standard synthetic rig with ground
//! truth for it.

pub mod bundle;
pub mod coloured;
pub mod eval;
pub mod icp;
pub mod joint;
pub mod kabsch;
mod linalg;
pub mod paper_gd;
pub mod problem;
pub mod ransac;

use glam::DVec3;
pub use holorig_core::transform::RigidTransform;
pub use problem::{Connectivity, Problem, ProblemConfig};

/// A camera's pose: maps points from its depth-camera frame into the world frame (metres).
pub type Pose = RigidTransform;

/// Target point `target_id` (e.g. a ChArUco corner id on the cuboid) seen by `camera`, in that
/// camera's depth-camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Index of the camera, `0..cameras`.
    pub camera: usize,
    /// Which target point.
    pub target_id: u32,
    /// The point in the camera's depth-camera frame, metres.
    pub point_m: DVec3,
    /// Relative confidence, finite and >= 0 (1 for all alike). A matched pair weighs the
    /// product of its two observations' weights.
    pub weight: f64,
}

impl Observation {
    /// An observation of weight 1.
    pub fn new(camera: usize, target_id: u32, point_m: DVec3) -> Self {
        Self {
            camera,
            target_id,
            point_m,
            weight: 1.0,
        }
    }
}

/// How a solver ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// A closed form: no iteration.
    ClosedForm,
    /// The stop rule on the change of the cost (or of the step) was met.
    Converged,
    /// The iteration limit was reached first (the paper's rule for its gradient descent).
    IterationLimit,
}

/// Residuals of one camera over the matched pairs it takes part in.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct CameraResidual {
    /// Matched pairs involving this camera.
    pub pairs: usize,
    /// Mean distance between the two world points of its pairs, metres.
    pub mean_m: f64,
    /// Largest such distance, metres.
    pub max_m: f64,
}

/// A solver's result.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// Camera-to-world pose of every camera; the reference camera's is the identity.
    pub poses: Vec<Pose>,
    /// Per-camera residuals of the fitted correspondences.
    pub residuals: Vec<CameraResidual>,
    /// Iterations run (0 for a closed form).
    pub iterations: usize,
    /// How it ended.
    pub status: Status,
    /// Final value of the solver's own cost (its units are the solver's; see each solver).
    pub cost: f64,
}

/// Why a calibration could not be computed. Every variant names the cameras involved.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibError {
    /// A point or weight is NaN or infinite, or a weight is negative.
    #[error("camera {camera}, observation {index}: point or weight is not finite (or weight < 0)")]
    NonFinite {
        /// The camera the observation belongs to.
        camera: usize,
        /// Index of the observation in the input slice.
        index: usize,
    },
    /// An observation names a camera outside the rig.
    #[error("observation {index} names camera {camera}, but the rig has {cameras} cameras")]
    UnknownCamera {
        /// Index of the observation.
        index: usize,
        /// The camera it names.
        camera: usize,
        /// Cameras in the rig.
        cameras: usize,
    },
    /// The reference camera is not one of the rig's cameras.
    #[error("reference camera {reference} is not one of the rig's {cameras} cameras")]
    BadReference {
        /// The reference asked for.
        reference: usize,
        /// Cameras in the rig.
        cameras: usize,
    },
    /// A camera observes the same target point twice.
    #[error(
        "camera {camera} observes target {target_id} twice (observations {first} and {second})"
    )]
    Duplicate {
        /// The camera.
        camera: usize,
        /// The repeated target id.
        target_id: u32,
        /// First observation index.
        first: usize,
        /// Second observation index.
        second: usize,
    },
    /// A camera sees too few target points.
    #[error("camera {camera} sees {count} target points, fewer than the minimum {min}")]
    TooFewPoints {
        /// The camera.
        camera: usize,
        /// Points it sees.
        count: usize,
        /// The configured minimum.
        min: usize,
    },
    /// Some cameras cannot be reached from the reference through pairs sharing enough points.
    #[error(
        "cameras {unreachable:?} are not connected to reference camera {reference} by pairs sharing at least {min_shared} target ids; their best links (camera, other, shared): {best_links:?}"
    )]
    Disconnected {
        /// The reference camera.
        reference: usize,
        /// Cameras not reachable from it.
        unreachable: Vec<usize>,
        /// For each unreachable camera: the camera it shares most target ids with, and how many.
        best_links: Vec<(usize, usize, usize)>,
        /// The configured minimum of shared ids for a link.
        min_shared: usize,
    },
    /// Too few correspondences for a rigid fit.
    #[error("{count} correspondences, at least {min} needed for a rigid fit")]
    TooFewCorrespondences {
        /// Correspondences given.
        count: usize,
        /// Needed.
        min: usize,
    },
    /// The correspondences do not fix a rotation (all on one line or one point).
    #[error("degenerate correspondences: {reason}")]
    Degenerate {
        /// What is degenerate.
        reason: &'static str,
    },
    /// A fit between two cameras failed.
    #[error("cameras {a} and {b}: {source}")]
    Pair {
        /// First camera.
        a: usize,
        /// Second camera.
        b: usize,
        /// Why.
        source: Box<CalibError>,
    },
    /// An iterative solver stopped without meeting its convergence rule, or diverged.
    #[error("{solver} did not converge after {iterations} iterations: {reason}")]
    NotConverged {
        /// Which solver.
        solver: &'static str,
        /// Iterations run.
        iterations: usize,
        /// Why it stopped.
        reason: String,
    },
    /// A configuration value is out of range.
    #[error("configuration {field}: {message}")]
    Config {
        /// Which field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}
