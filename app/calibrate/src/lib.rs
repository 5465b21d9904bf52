//! The operator's extrinsic calibration of the whole rig from the ChArUco target (`holorig
//! calibrate --source ... --board BOARD.toml --out extrinsics.toml`).
//!
//! Stages: capture sets from the source; the target's corners detected in every camera's
//! colour image and lifted to 3D through its depth image (averaged over frames per corner); the
//! refusals (too few corners in a camera, cameras not linked by shared corners); the joint
//! robust solver started from the chained pairwise fits, camera 0 the reference (world = camera
//! 0's depth-camera frame); from it, the image-space refinement (every pose and the target's
//! fitted to the corners' pixels in all colour images) and each camera's depth correction
//! against the target's boards; a held-out check; the extrinsics file, the report and pictures.
//!
//! The poses come from the pixels because the lifted corners carry each depth camera's offset
//! and scale (up to 2 mm in the sim's Kinect model) into a 3D fit: on the rendered rig the 3D
//! fit is 1.3-2.5 mm off the truth, the image-space solution 0.7 mm.

pub mod markerless;
mod picture;
pub mod source;

/// Why a calibration could not run or was refused.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// A step failed: what it was, and why.
    #[error(transparent)]
    Step(#[from] holorig_core::step::StepError),
    /// The cameras cannot be calibrated from what they saw (named, with counts).
    #[error(transparent)]
    Refusal(#[from] Refusal),
    /// A solver failed.
    #[error(transparent)]
    Calib(#[from] holorig_calib::CalibError),
    /// A file could not be written.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A report could not be formatted.
    #[error("formatting the report: {0}")]
    Format(#[from] std::fmt::Error),
    /// The report could not be serialised.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The input as given is refused.
    #[error("{0}")]
    Refused(String),
    /// A picture could not be written.
    #[error(transparent)]
    Image(#[from] holorig_core::image_io::ImageError),
    /// A capture's image could not be read.
    #[error(transparent)]
    ImageRead(#[from] holorig_charuco::image::ImageReadError),
    /// The board file is refused.
    #[error(transparent)]
    Board(#[from] holorig_charuco::BoardError),
    /// OpenCV failed.
    #[error(transparent)]
    Cv(#[from] holorig_charuco::cv::CvError),
    /// A device calibration does not parse.
    #[error(transparent)]
    Intrinsics(#[from] holorig_k4a_calibration::CalibrationError),
    /// A camera failed.
    #[error(transparent)]
    Source(#[from] holorig_core::source::SourceError),
    /// The target could not be put into the sim.
    #[error(transparent)]
    SimBox(#[from] holorig_sim_target::SimBoxError),
    /// The extrinsics could not be written.
    #[error(transparent)]
    Extrinsics(#[from] holorig_config::ConfigError),
    /// A recording could not be opened.
    #[error(transparent)]
    Rig(#[from] holorig_rig::RigError),
    /// The synthetic rig could not be built.
    #[error(transparent)]
    Sim(#[from] holorig_sim::rig::RigError),
}

/// A calibration's result.
pub type Result<T, E = CalibrateError> = std::result::Result<T, E>;

/// Return a [`CalibrateError::Refused`] with a formatted message.
macro_rules! bail {
    ($($t:tt)*) => {
        return Err($crate::CalibrateError::Refused(format!($($t)*)))
    };
}
pub(crate) use bail;

use holorig_calib::bundle;
use holorig_calib::eval::{self, PointError};
use holorig_calib::joint::{self, JointConfig};
use holorig_calib::problem::Problem;
use holorig_calib::{Observation, Pose, ProblemConfig, Solution, kabsch};
use holorig_charuco::{BoardDetector, CornerDetection, DepthLifter, OpencvDetector, Target};
use holorig_config::extrinsics::{CameraExtrinsics, Extrinsics};
use holorig_core::step::Context;
use serde_json::json;
use source::{Captured, Source};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::PathBuf;

/// Arguments of `calibrate --source ...`.
#[derive(Clone, Debug)]
pub struct Job {
    /// Where the capture sets come from: `sim` (the synthetic rig), `files DIR` (a capture
    /// directory as --save-captures writes it), `recording FILE...` or `devices`.
    pub source: Vec<String>,
    /// The target's board file (TOML, e.g. config/boards/cuboid.toml).
    pub board: Option<PathBuf>,
    /// The extrinsics file to write (TOML).
    pub out: Option<PathBuf>,
    /// Directory for report.md, report.json, before.png and after.png.
    pub report: Option<PathBuf>,
    /// Fewest lifted corners a camera must see.
    pub min_corners: usize,
    /// Capture sets to take; each corner's 3D point is averaged over them.
    pub frames: usize,
    /// Also write the capture sets to this directory (readable by `--source files`).
    pub save_captures: Option<PathBuf>,
    /// Seed of the synthetic rig (sim source).
    pub seed: u64,
    /// Hold out one corner id in this many for the held-out check (0: no check).
    pub hold_out_every: u32,
    /// Calibrate from the scene alone instead of from the target, and from what.
    pub markerless: Option<MarkerlessStart>,
}

/// Where a markerless calibration starts.
#[derive(Clone, Debug)]
pub enum MarkerlessStart {
    /// From these extrinsics and the depth corrections they hold.
    From(PathBuf),
    /// From colour feature matches between every pair of cameras, with no earlier extrinsics
    /// (the depth not corrected).
    Features,
}

/// Fewest corner ids two cameras must share to count as linked.
const MIN_SHARED: usize = 6;

/// Why the calibration was refused before solving.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    /// Cameras that see too few corners.
    #[error("{} of {cameras} cameras see fewer than {min} usable target corners: {}", short.len(), list(short))]
    TooFewCorners {
        /// The minimum (--min-corners).
        min: usize,
        /// Cameras in the rig.
        cameras: usize,
        /// Per failing camera: its name, corners detected and corners lifted to 3D.
        short: Vec<(String, usize, usize)>,
    },
    /// The camera graph splits.
    #[error(
        "the cameras are not connected (two cameras are linked when they see at least {min_shared} common corner ids): {} separate groups: {}",
        components.len(),
        components.iter().map(|c| format!("[{}]", c.join(", "))).collect::<Vec<_>>().join(" ")
    )]
    Disconnected {
        /// The link threshold.
        min_shared: usize,
        /// Camera names per connected component.
        components: Vec<Vec<String>>,
    },
}

fn list(short: &[(String, usize, usize)]) -> String {
    short
        .iter()
        .map(|(n, seen, lifted)| format!("{n}: {seen} detected, {lifted} lifted to 3D"))
        .collect::<Vec<_>>()
        .join("; ")
}

/// What the detection found in one camera.
struct CameraCorners {
    /// Distinct corner ids detected in any frame.
    seen: usize,
    /// Per corner id: the mean of its lifted 3D points over frames, depth frame, metres.
    points: BTreeMap<u32, glam::DVec3>,
    /// Every detection of every frame (the image-space refinement's input).
    pixels: Vec<CornerDetection>,
}

/// Run `calibrate --source ...`.
pub fn run(args: &Job) -> crate::Result<()> {
    if let Some(start) = &args.markerless {
        return run_markerless(args, start);
    }
    let (Some(board), Some(out)) = (&args.board, &args.out) else {
        crate::bail!("--board and --out are required");
    };
    if args.frames == 0 {
        crate::bail!("--frames must be at least 1");
    }
    let source = Source::parse(&args.source)?;
    let target = Target::from_file(board)?;
    let captured = match &source {
        Source::Sim => source::sim(&target, args.frames, args.seed)?,
        Source::Files(dir) => source::files(dir)?,
        Source::Recording(files) => source::recordings(files, args.frames)?,
        Source::Devices => source::devices(args.frames)?,
    };
    if let Some(dir) = &args.save_captures {
        source::save(&captured, dir)?;
    }
    let cal = calibrate(&captured, &target, args.min_corners, args.hold_out_every)?;
    let n = cal.poses().len();
    let extrinsics = Extrinsics {
        reference_camera: 0,
        world_frame: "depth-camera frame of camera 0 (x right, y down, z forward, metres)".into(),
        solver: "corner reprojection in every colour image (robust Levenberg-Marquardt), started from a joint 3D fit of the corners lifted through the depth"
            .into(),
        iterations: cal.image.bundle.iterations,
        date: utc_now(),
        cameras: (0..n)
            .map(|k| {
                let p = &cal.poses()[k];
                let r = &cal.residuals[k];
                CameraExtrinsics {
                    index: k,
                    serial: captured.cameras[k].serial.clone(),
                    rotation: p.rotation_row_major(),
                    translation_m: p.translation_m.to_array(),
                    residual_mean_mm: r.mean_m * 1e3,
                    residual_max_mm: r.max_m * 1e3,
                    corners_used: cal.used[k],
                    depth_correction: cal.image.depth[k].map(|d| d.correction.into()),
                }
            })
            .collect(),
    };
    extrinsics.save(out)?;
    eprintln!("wrote {}", out.display());
    let truth_errors = captured
        .truth
        .as_ref()
        .map(|t| eval::pose_errors(cal.poses(), t, 0));
    let report = Report {
        source: args.source.join(" "),
        board: board.display().to_string(),
        cal: &cal,
        truth: truth_errors.as_deref(),
        hold_out_every: args.hold_out_every,
    };
    print!("{}", report.markdown());
    if let Some(dir) = &args.report {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let md = dir.join("report.md");
        std::fs::write(&md, report.markdown())
            .with_context(|| format!("{}: cannot write", md.display()))?;
        let js = dir.join("report.json");
        std::fs::write(&js, serde_json::to_string_pretty(&report.json())?)
            .with_context(|| format!("{}: cannot write", js.display()))?;
        eprintln!(
            "pictures: each camera's points near the target, identity poses (before) and solved poses (after)"
        );
        let identity = vec![Pose::IDENTITY; n];
        let cam_points =
            picture::target_points(&captured, &corners_as_points(&cal.corners), &target);
        picture::render(&dir.join("before.png"), &cam_points, &identity)?;
        picture::render(&dir.join("after.png"), &cam_points, cal.poses())?;
        eprintln!("wrote the report to {}", dir.display());
    }
    Ok(())
}

/// `calibrate --markerless-from FILE` (the scene alone, from earlier extrinsics) and
/// `calibrate --markerless` (the scene alone, from its features).
fn run_markerless(args: &Job, start: &MarkerlessStart) -> crate::Result<()> {
    let Some(out) = &args.out else {
        crate::bail!("--out is required");
    };
    // A start file is read before anything is captured: a bad one fails at once.
    let loaded = match start {
        MarkerlessStart::From(file) => Some((Extrinsics::load(file)?, file.display().to_string())),
        MarkerlessStart::Features => None,
    };
    let source = Source::parse(&args.source)?;
    let captured = match &source {
        // The target box when a board is given, else a textured scene with no target.
        Source::Sim => match &args.board {
            Some(board) => source::sim(&Target::from_file(board)?, 1, args.seed)?,
            None => source::sim_scene(1, args.seed)?,
        },
        Source::Files(dir) => source::files(dir)?,
        Source::Recording(files) => source::recordings(files, 1)?,
        Source::Devices => source::devices(1)?,
    };
    let (from, started_from) = match loaded {
        Some(loaded) => loaded,
        None => {
            let (poses, fits) = markerless::feature_start(&captured)?;
            eprintln!(
                "markerless: feature start from {} camera pairs with a RANSAC fit ({}); the depth is not corrected (no marker calibration has measured it)",
                fits.len(),
                markerless::inlier_list(&fits)
            );
            if let Some(truth) = &captured.truth {
                for (k, e) in eval::pose_errors(&poses, truth, 0).iter().enumerate() {
                    eprintln!(
                        "camera {k}: feature start vs truth {:.3} deg, {:.2} mm",
                        e.rotation_deg, e.translation_mm
                    );
                }
            }
            (
                markerless::uncalibrated(&captured, &poses),
                "the feature start".to_string(),
            )
        }
    };
    let name = args.source.join(" ");
    let (solution, pairs) = markerless::refine(&captured, &from, &name)?;
    eprintln!(
        "markerless: {} iterations ({:?}), RMS point-to-plane {:.2} mm, grey levels {:.2}",
        solution.iterations,
        solution.status,
        solution.rms_geometric_m * 1e3,
        solution.rms_photometric
    );
    if solution.unconstrained.is_empty() {
        eprintln!("markerless: the scene fixes every camera's six directions");
    }
    for u in &solution.unconstrained {
        eprintln!(
            "markerless: camera {}: not fixed by the scene, held where it started: rotation axis {:.2?} with translation {:.2?} (information {:.1e} of the best-fixed direction's)",
            u.camera,
            u.rotation.to_array(),
            u.translation.to_array(),
            u.ratio
        );
    }
    let (start_poses, _) = markerless::start(&from);
    let vs_truth = captured
        .truth
        .as_ref()
        .map(|t| eval::pose_errors(&solution.poses, t, from.reference_camera));
    for (k, (a, b)) in start_poses.iter().zip(&solution.poses).enumerate() {
        let moved = eval::pose_errors(&[Pose::IDENTITY, *b], &[Pose::IDENTITY, *a], 0)[1];
        let vs_truth = vs_truth.as_ref().map(|e| e[k]);
        eprintln!(
            "camera {k}: moved {:.3} deg, {:.2} mm{}",
            moved.rotation_deg,
            moved.translation_mm,
            vs_truth.map_or_else(String::new, |e| format!(
                "; vs truth {:.3} deg, {:.2} mm",
                e.rotation_deg, e.translation_mm
            ))
        );
    }
    markerless::extrinsics(&from, &solution, pairs.len(), &started_from).save(out)?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// A calibration computed from capture sets: what `calibrate` writes and reports.
pub struct Calibrated {
    /// Camera names, in rig order.
    pub names: Vec<String>,
    /// The joint 3D fit of the lifted corners the image-space refinement starts from.
    pub joint: Solution,
    /// The image-space solution and each camera's depth correction.
    pub image: ImageSolution,
    /// Per camera the 3D residuals of its lifted corners under [`Self::poses`].
    pub residuals: Vec<holorig_calib::CameraResidual>,
    /// Per camera the corners that take part in at least one match.
    pub used: Vec<usize>,
    /// The held-out check.
    pub held_out: HeldOut,
    corners: Vec<CameraCorners>,
}

impl Calibrated {
    /// Depth-camera-to-world pose per camera (world: camera 0's depth frame): the image-space
    /// solution's.
    pub fn poses(&self) -> &[Pose] {
        &self.image.bundle.poses
    }
}

/// Detect, lift and solve: the 3D start, the image-space refinement, the depth corrections and
/// the held-out check (one corner id in `hold_out_every` left out of a second solve; below 2,
/// none).
pub fn calibrate(
    captured: &Captured,
    target: &Target,
    min_corners: usize,
    hold_out_every: u32,
) -> crate::Result<Calibrated> {
    let n = captured.cameras.len();
    let names: Vec<String> = captured
        .cameras
        .iter()
        .enumerate()
        .map(|(k, c)| c.name(k))
        .collect();
    let detector = OpencvDetector::new(target.clone())?;
    let corners = detect_all(captured, &detector, &names)?;
    let observations = lifted(&corners, |_| true);
    check(&corners, &observations, &names, min_corners)?;
    eprintln!(
        "solving: chained pairwise fits and the joint robust solver on the lifted corners, then the corners' reprojection in every colour image"
    );
    let config = ProblemConfig {
        cameras: n,
        reference: 0,
        min_points: min_corners.max(3),
        min_shared: MIN_SHARED,
    };
    let (problem, joint) = solve(&observations, &config).context("calibration")?;
    eprintln!(
        "joint 3D solver: {} iterations, RMS match distance {:.2} mm",
        joint.iterations,
        joint.cost.sqrt() * 1e3
    );
    let image = image_refine(&corners, captured, target, &joint.poses, |_| true)
        .context("the image-space refinement")?;
    eprintln!(
        "image-space refinement: {} iterations, reprojection RMS {:.3} px (worst camera)",
        image.bundle.iterations,
        image.bundle.rms_px.iter().copied().fold(0.0, f64::max)
    );
    let held_out = held_out_check(&corners, captured, target, &config, hold_out_every);
    // The lifted corners' residuals with each camera's depth corrected: what is left is the
    // depth's noise, not its bias.
    let poses = &image.bundle.poses;
    let residuals = Problem::new(&corrected(&observations, &image.depth), &config)
        .map_or_else(|_| problem.residuals(poses), |p| p.residuals(poses));
    Ok(Calibrated {
        names,
        residuals,
        used: corners_used(&problem),
        joint,
        image,
        held_out,
        corners,
    })
}

/// `observations` with each camera's depth correction applied (as measured where it has none).
fn corrected(observations: &[Observation], depth: &[Option<bundle::DepthFit>]) -> Vec<Observation> {
    observations
        .iter()
        .map(|o| match depth.get(o.camera).copied().flatten() {
            Some(d) => Observation {
                point_m: d.correction.correct(o.point_m),
                ..*o
            },
            None => *o,
        })
        .collect()
}

/// The lifted corners as observations, those whose id `ids` accepts.
fn lifted(corners: &[CameraCorners], ids: impl Fn(u32) -> bool) -> Vec<Observation> {
    corners
        .iter()
        .enumerate()
        .flat_map(|(k, c)| {
            c.points
                .iter()
                .filter(|(id, _)| ids(**id))
                .map(move |(&id, &p)| Observation::new(k, id, p))
        })
        .collect()
}

fn corners_as_points(corners: &[CameraCorners]) -> Vec<Vec<glam::DVec3>> {
    corners
        .iter()
        .map(|c| c.points.values().copied().collect())
        .collect()
}

/// Detect and lift the target's corners in every camera and frame; one progress line a camera.
fn detect_all(
    captured: &Captured,
    detector: &OpencvDetector,
    names: &[String],
) -> crate::Result<Vec<CameraCorners>> {
    let n = captured.cameras.len();
    let mut out = Vec::with_capacity(n);
    for (k, cam) in captured.cameras.iter().enumerate() {
        let lifter = DepthLifter::new(&cam.calibration);
        let mut seen = BTreeSet::new();
        let mut sums: BTreeMap<u32, (glam::DVec3, usize)> = BTreeMap::new();
        let mut pixels = Vec::new();
        for frame in &cam.frames {
            let det = detector
                .detect(&frame.grey, &cam.calibration.color.intrinsics)
                .with_context(|| format!("{}: {}: detection failed", names[k], frame.color_name))?;
            seen.extend(det.corners.iter().map(|c| c.id));
            pixels.extend_from_slice(&det.corners);
            for l in lifter.lift(&frame.depth, &det.corners) {
                let e = sums.entry(l.id).or_insert((glam::DVec3::ZERO, 0));
                e.0 += l.point_m;
                e.1 += 1;
            }
        }
        let points: BTreeMap<u32, glam::DVec3> = sums
            .into_iter()
            .map(|(id, (s, c))| (id, s / c as f64))
            .collect();
        eprintln!(
            "{} {}/{n}: {} corners detected, {} lifted to 3D",
            names[k],
            k + 1,
            seen.len(),
            points.len()
        );
        out.push(CameraCorners {
            seen: seen.len(),
            points,
            pixels,
        });
    }
    Ok(out)
}

/// The refusals: too few corners in any camera, or a split camera graph.
fn check(
    corners: &[CameraCorners],
    observations: &[Observation],
    names: &[String],
    min: usize,
) -> Result<(), Refusal> {
    let short: Vec<_> = corners
        .iter()
        .enumerate()
        .filter(|(_, c)| c.points.len() < min)
        .map(|(k, c)| (names[k].clone(), c.seen, c.points.len()))
        .collect();
    if !short.is_empty() {
        return Err(Refusal::TooFewCorners {
            min,
            cameras: corners.len(),
            short,
        });
    }
    let n = corners.len();
    // Observations are valid by construction (finite, one per camera and id), so counting
    // cannot fail; a failure would still be reported as a split, not a panic.
    let shared = match holorig_calib::problem::connectivity(observations, n) {
        Ok(c) => c.shared,
        Err(_) => vec![vec![0; n]; n],
    };
    let components = components(&shared, MIN_SHARED);
    if components.len() > 1 {
        return Err(Refusal::Disconnected {
            min_shared: MIN_SHARED,
            components: components
                .iter()
                .map(|c| c.iter().map(|&k| names[k].clone()).collect())
                .collect(),
        });
    }
    Ok(())
}

/// Connected components of the graph whose edges are pairs sharing at least `min` ids, each
/// sorted, in order of their smallest camera.
fn components(shared: &[Vec<usize>], min: usize) -> Vec<Vec<usize>> {
    let n = shared.len();
    let mut label = vec![usize::MAX; n];
    let mut out = Vec::new();
    for start in 0..n {
        if label[start] != usize::MAX {
            continue;
        }
        let id = out.len();
        let mut stack = vec![start];
        label[start] = id;
        let mut members = Vec::new();
        while let Some(a) = stack.pop() {
            members.push(a);
            for b in 0..n {
                if label[b] == usize::MAX && shared[a][b] >= min {
                    label[b] = id;
                    stack.push(b);
                }
            }
        }
        members.sort_unstable();
        out.push(members);
    }
    out
}

/// Chained start and joint refinement.
fn solve(
    observations: &[Observation],
    config: &ProblemConfig,
) -> Result<(Problem, Solution), holorig_calib::CalibError> {
    let problem = Problem::new(observations, config)?;
    let start = kabsch::chain(&problem)?;
    let solution = joint::refine(&problem, &start.poses, &JointConfig::default())?;
    Ok((problem, solution))
}

/// Standard deviation assumed for a ChArUco corner's sub-pixel position on a board seen face
/// on, pixels (the detector reaches 0.09-0.12 px against the true projections on the rendered
/// rig); a board seen at angle theta to its normal gives sigma / sqrt(cos theta): its squares
/// are narrower and their edges softer (weighting so lowered the position error by 5 % on
/// three seeds; by 1 / cos theta, no further).
const CORNER_SIGMA_PX: f64 = 0.15;
/// Depth points kept per board and camera for its depth correction.
const DEPTH_POINTS_PER_FACE: usize = 2000;
/// Depth points this close to a board's edge are left out (multipath at the box's edges,
/// mixed pixels), metres.
const FACE_MARGIN_M: f64 = 0.03;
/// A depth point counts as on a face when the solution puts it this close to its plane,
/// metres.
const FACE_BAND_M: f64 = 0.02;

/// The image-space solution: every pose and the target's, fitted to the corners' pixels.
pub struct ImageSolution {
    /// The poses (depth camera to camera 0's depth frame), the target's pose and the fit.
    pub bundle: bundle::BundleSolution,
    /// Per camera its depth correction against the target's boards, when it could be fitted.
    pub depth: Vec<Option<bundle::DepthFit>>,
}

/// The image-space refinement: from the 3D solution `start`, every pose and the target's pose
/// fitted to the corners' pixels in every camera's colour image (see
/// `holorig_calib::bundle`), then each camera's depth offset (and scale, where its points span
/// enough depth: `bundle::MIN_SCALE_SPAN_M`) against the target's boards. `ids` keeps the
/// corners whose id it accepts (the held-out check leaves some out).
fn image_refine(
    corners: &[CameraCorners],
    captured: &Captured,
    target: &Target,
    start: &[Pose],
    ids: impl Fn(u32) -> bool,
) -> crate::Result<ImageSolution> {
    // The target's starting pose: its corners fitted onto where the 3D solution puts them
    // (the mean over the cameras that lifted each).
    let mut world: BTreeMap<u32, (glam::DVec3, usize)> = BTreeMap::new();
    for (k, c) in corners.iter().enumerate() {
        for (&id, &p) in c.points.iter().filter(|(id, _)| ids(**id)) {
            let e = world.entry(id).or_insert((glam::DVec3::ZERO, 0));
            e.0 += start[k].apply(p);
            e.1 += 1;
        }
    }
    let (src, dst): (Vec<_>, Vec<_>) = world
        .iter()
        .filter_map(|(&id, &(sum, count))| {
            let x = target.corners.get(id as usize)?.position;
            Some((x, sum / count as f64))
        })
        .unzip();
    let target_start = kabsch::fit(&src, &dst, None)?.transform;
    let pixels: Vec<bundle::PixelObservation> = corners
        .iter()
        .enumerate()
        .flat_map(|(k, c)| {
            let to_camera = start[k].inverse().compose(&target_start);
            c.pixels.iter().filter(|d| ids(d.id)).filter_map(move |d| {
                let tc = target.corners.get(d.id as usize)?;
                let b = target.boards.get(tc.board)?;
                let normal = to_camera.rotation * b.normal();
                let ray = to_camera.apply(tc.position).normalize();
                let cos = normal.dot(ray).abs().max(0.05);
                Some(bundle::PixelObservation {
                    camera: k,
                    set: 0,
                    target_id: d.id,
                    pixel: d.pixel,
                    sigma_px: CORNER_SIGMA_PX / cos.sqrt(),
                })
            })
        })
        .collect();
    let cameras: Vec<_> = captured
        .cameras
        .iter()
        .map(|c| c.calibration.clone())
        .collect();
    let solution = bundle::refine(
        &cameras,
        &pixels,
        |id| target.corners.get(id as usize).map(|c| c.position),
        start,
        &[target_start],
        &bundle::BundleConfig::default(),
    )?;
    let planes: Vec<bundle::Plane> = target
        .boards
        .iter()
        .map(|b| bundle::Plane {
            normal: b.normal(),
            offset_m: b.normal().dot(b.origin),
        })
        .collect();
    let to_target = solution.target_poses[0].inverse();
    let depth = (0..captured.cameras.len())
        .map(|k| {
            let depth_to_target = to_target.compose(&solution.poses[k]);
            let points = face_points(captured, k, target, &planes, &depth_to_target);
            bundle::depth_correction(&points, &planes, &depth_to_target)
        })
        .collect();
    Ok(ImageSolution {
        bundle: solution,
        depth,
    })
}

/// Camera `k`'s depth points (first frame) on the target's boards (`planes`, one per board),
/// away from the boards' edges, at most [`DEPTH_POINTS_PER_FACE`] a board (evenly spread),
/// each with its board's index: `depth_to_target` says which points lie on which board.
fn face_points(
    captured: &Captured,
    k: usize,
    target: &Target,
    planes: &[bundle::Plane],
    depth_to_target: &Pose,
) -> Vec<(glam::DVec3, usize)> {
    use holorig_fusion::frame::{CameraFrame, Status};
    use holorig_fusion::unproject::{CameraModel, unproject};
    let cam = &captured.cameras[k];
    let Some(frame) = cam.frames.first() else {
        return Vec::new();
    };
    let model = CameraModel::new(&cam.calibration, &Pose::IDENTITY);
    let mut cloud = CameraFrame::default();
    unproject(&model, k, &frame.depth, (0.1, 10.0), &mut cloud);
    let mut per_board: Vec<Vec<glam::DVec3>> = vec![Vec::new(); target.boards.len()];
    for (p, s) in cloud.points.iter().zip(&cloud.status) {
        if *s != Status::Kept {
            continue;
        }
        let m = p.as_dvec3();
        let x = depth_to_target.apply(m);
        for (b, (board, plane)) in target.boards.iter().zip(planes).enumerate() {
            let [w, h] = board.spec.size_m();
            let d = x - board.origin;
            let (u, v) = (d.dot(board.x_axis), d.dot(board.y_axis));
            let off = plane.normal.dot(x) - plane.offset_m;
            let inside = u > FACE_MARGIN_M
                && u < w - FACE_MARGIN_M
                && v > FACE_MARGIN_M
                && v < h - FACE_MARGIN_M;
            if inside && off.abs() < FACE_BAND_M {
                per_board[b].push(m);
            }
        }
    }
    let mut out = Vec::new();
    for (b, pts) in per_board.iter().enumerate() {
        let step = pts.len().div_ceil(DEPTH_POINTS_PER_FACE).max(1);
        out.extend(pts.iter().step_by(step).map(|&p| (p, b)));
    }
    out
}

/// Corners of each camera that take part in at least one match.
fn corners_used(problem: &Problem) -> Vec<usize> {
    let mut ids = vec![BTreeSet::new(); problem.cameras];
    for m in &problem.matches {
        ids[m.a].insert(m.target_id);
        ids[m.b].insert(m.target_id);
    }
    ids.iter().map(BTreeSet::len).collect()
}

/// The held-out check: solved (3D start and image-space refinement) without one corner id in
/// `every`; then the held-out corners' reprojection error in their own cameras (pixels, and
/// millimetres across the line of sight at the corner) and, per camera, the distances of its
/// lifted held-out corners (depth corrected) to the other cameras' views of them (these
/// include the depth's noise).
pub enum HeldOut {
    /// Not run: why.
    Skipped(String),
    /// Run.
    Done {
        /// Per camera: lifted held-out corners (depth corrected) against the other cameras'
        /// views, mm.
        per_camera: Vec<PointError>,
        /// All such pair distances, mm.
        all: PointError,
        /// Per camera: held-out corners' reprojection error across the line of sight, mm.
        reprojection_mm: Vec<PointError>,
        /// Per camera: the held-out corners' mean reprojection error, pixels (0 where none).
        reprojection_px: Vec<f64>,
        /// The poses solved without the held-out corners.
        poses: Vec<Pose>,
        /// The held-out corners as lifted, depth corrected (camera, id, point).
        held: Vec<Observation>,
    },
}

fn held_out_check(
    corners: &[CameraCorners],
    captured: &Captured,
    target: &Target,
    config: &ProblemConfig,
    every: u32,
) -> HeldOut {
    if every < 2 {
        return HeldOut::Skipped("disabled (--hold-out-every below 2)".into());
    }
    let keep = |id: u32| !eval::is_held_out(id, every);
    let fit = lifted(corners, keep);
    let held_measured = lifted(corners, |id| !keep(id));
    let cfg = ProblemConfig {
        min_points: 3,
        ..config.clone()
    };
    let solved = solve(&fit, &cfg)
        .map_err(crate::CalibrateError::from)
        .and_then(|(_, s)| image_refine(corners, captured, target, &s.poses, keep));
    let image = match solved {
        Ok(s) => s,
        Err(e) => {
            return HeldOut::Skipped(format!(
                "the solve without the held-out corners failed: {e}"
            ));
        }
    };
    let poses = image.bundle.poses.clone();
    let held = corrected(&held_measured, &image.depth);
    eprintln!(
        "held-out check: {} of {} lifted corners held out (one corner id in {every})",
        held.len(),
        fit.len() + held.len()
    );
    let per_camera = (0..config.cameras)
        .map(|k| {
            let mut d = Vec::new();
            for a in held.iter().filter(|o| o.camera == k) {
                let pa = poses[k].apply(a.point_m);
                for b in held
                    .iter()
                    .filter(|o| o.camera != k && o.target_id == a.target_id)
                {
                    d.push((pa - poses[b.camera].apply(b.point_m)).length());
                }
            }
            point_error(&d)
        })
        .collect();
    let target_pose = image.bundle.target_poses[0];
    let (mut px, mut mm) = (Vec::new(), Vec::new());
    for (k, c) in corners.iter().enumerate() {
        let cal = &captured.cameras[k].calibration;
        let (mut e_px, mut e_m) = (Vec::new(), Vec::new());
        for d in c.pixels.iter().filter(|d| !keep(d.id)) {
            let Some(x) = target.corners.get(d.id as usize).map(|c| c.position) else {
                continue;
            };
            let Some(uv) = bundle::reproject(cal, &poses[k], &target_pose, x) else {
                continue;
            };
            let err = ((uv[0] - d.pixel[0]).powi(2) + (uv[1] - d.pixel[1]).powi(2)).sqrt();
            let depth_z = cal
                .depth_to_color
                .apply(poses[k].inverse().apply(target_pose.apply(x)))
                .z;
            e_px.push(err);
            e_m.push(err * depth_z / cal.color.intrinsics.fx);
        }
        px.push(e_px.iter().sum::<f64>() / e_px.len().max(1) as f64);
        mm.push(point_error(&e_m));
    }
    HeldOut::Done {
        per_camera,
        all: eval::held_out_pairs(&held, &poses),
        reprojection_mm: mm,
        reprojection_px: px,
        poses,
        held,
    }
}

fn point_error(distances_m: &[f64]) -> PointError {
    let mut e = PointError {
        count: distances_m.len(),
        ..PointError::default()
    };
    for &d in distances_m {
        e.mean_mm += d * 1e3;
        e.max_mm = e.max_mm.max(d * 1e3);
    }
    if e.count > 0 {
        e.mean_mm /= e.count as f64;
    }
    e
}

struct Report<'a> {
    source: String,
    board: String,
    cal: &'a Calibrated,
    truth: Option<&'a [eval::PoseError]>,
    hold_out_every: u32,
}

impl Report<'_> {
    fn depth_cell(&self, k: usize) -> String {
        match self.cal.image.depth[k] {
            Some(d) => format!(
                "{:+.2} / {} ({:.2} -> {:.2})",
                d.correction.offset_m * 1e3,
                if d.scale_fitted() {
                    format!("{:+.3}", d.correction.scale * 1e2)
                } else {
                    format!("not fitted, {:.2} m span", d.depth_span_m)
                },
                d.rms_before_m * 1e3,
                d.rms_after_m * 1e3
            ),
            None => "n/a".into(),
        }
    }

    fn markdown(&self) -> String {
        let c = self.cal;
        let mut s = String::new();
        let _ = writeln!(s, "# Extrinsic calibration\n");
        let _ = writeln!(
            s,
            "source `{}`, board `{}`; world = camera 0's depth-camera frame; poses from the corners' reprojection in every colour image ({} iterations), started from the joint 3D fit of the lifted corners ({} iterations, RMS match distance {:.2} mm)\n",
            self.source,
            self.board,
            c.image.bundle.iterations,
            c.joint.iterations,
            c.joint.cost.sqrt() * 1e3
        );
        let _ = write!(
            s,
            "| camera | corners seen | corners used | reprojection RMS (px) | 3D residual mean / max (mm) | held-out reprojection mean / max (mm) | held-out 3D pairs mean / max (mm) | depth offset (mm) / scale (%) (face RMS before -> after, mm) |"
        );
        if self.truth.is_some() {
            let _ = write!(s, " vs truth: rotation (deg) | translation (mm) |");
        }
        let _ = writeln!(s);
        let _ = write!(s, "|---|---|---|---|---|---|---|---|");
        if self.truth.is_some() {
            let _ = write!(s, "---|---|");
        }
        let _ = writeln!(s);
        for (k, name) in c.names.iter().enumerate() {
            let r = &c.residuals[k];
            let (reproj, pairs) = match &c.held_out {
                HeldOut::Done {
                    per_camera,
                    reprojection_mm,
                    ..
                } => (cell(&reprojection_mm[k]), cell(&per_camera[k])),
                HeldOut::Skipped(_) => ("n/a".into(), "n/a".into()),
            };
            let _ = write!(
                s,
                "| {name} | {} | {} | {:.3} | {:.2} / {:.2} | {reproj} | {pairs} | {} |",
                c.corners[k].seen,
                c.used[k],
                c.image.bundle.rms_px[k],
                r.mean_m * 1e3,
                r.max_m * 1e3,
                self.depth_cell(k)
            );
            if let Some(t) = self.truth {
                let _ = write!(
                    s,
                    " {:.3} | {:.2} |",
                    t[k].rotation_deg, t[k].translation_mm
                );
            }
            let _ = writeln!(s);
        }
        match &c.held_out {
            HeldOut::Done {
                all,
                reprojection_mm,
                ..
            } => {
                let r = merged(reprojection_mm);
                let _ = writeln!(
                    s,
                    "\nheld out: one corner id in {}, solved without them: {} corner views reproject {:.2} mm mean, {:.2} mm max across the line of sight; {} pairs of their lifted points {:.2} mm mean, {:.2} mm max apart (depth noise included)",
                    self.hold_out_every,
                    r.count,
                    r.mean_mm,
                    r.max_mm,
                    all.count,
                    all.mean_mm,
                    all.max_mm
                );
            }
            HeldOut::Skipped(why) => {
                let _ = writeln!(s, "\nheld-out check: {why}");
            }
        }
        s
    }

    fn json(&self) -> serde_json::Value {
        let c = self.cal;
        let cameras: Vec<_> = c
            .names
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let r = &c.residuals[k];
                let held = match &c.held_out {
                    HeldOut::Done {
                        per_camera,
                        reprojection_mm,
                        reprojection_px,
                        ..
                    } if reprojection_mm[k].count > 0 => json!({
                        "corners": reprojection_mm[k].count,
                        "reprojection_mean_mm": reprojection_mm[k].mean_mm,
                        "reprojection_max_mm": reprojection_mm[k].max_mm,
                        "reprojection_mean_px": reprojection_px[k],
                        "pairs": per_camera[k].count,
                        "pairs_mean_mm": per_camera[k].mean_mm,
                        "pairs_max_mm": per_camera[k].max_mm,
                    }),
                    _ => serde_json::Value::Null,
                };
                let truth = self.truth.map(|t| {
                    json!({"rotation_deg": t[k].rotation_deg, "translation_mm": t[k].translation_mm})
                });
                let depth = c.image.depth[k].map(|d| {
                    json!({
                        "offset_mm": d.correction.offset_m * 1e3,
                        "scale": d.correction.scale,
                        "scale_fitted": d.scale_fitted(),
                        "depth_span_m": d.depth_span_m,
                        "points": d.points,
                        "face_rms_before_mm": d.rms_before_m * 1e3,
                        "face_rms_after_mm": d.rms_after_m * 1e3,
                    })
                });
                json!({
                    "index": k,
                    "name": name,
                    "corners_seen": c.corners[k].seen,
                    "corners_lifted": c.corners[k].points.len(),
                    "corners_used": c.used[k],
                    "reprojection_rms_px": c.image.bundle.rms_px[k],
                    "residual_mean_mm": r.mean_m * 1e3,
                    "residual_max_mm": r.max_m * 1e3,
                    "depth_correction": depth,
                    "held_out": held,
                    "truth_error": truth,
                })
            })
            .collect();
        let held = match &c.held_out {
            HeldOut::Done {
                all,
                reprojection_mm,
                ..
            } => {
                let r = merged(reprojection_mm);
                json!({
                    "every": self.hold_out_every,
                    "corners": r.count,
                    "reprojection_mean_mm": r.mean_mm,
                    "reprojection_max_mm": r.max_mm,
                    "pairs": all.count,
                    "mean_mm": all.mean_mm,
                    "max_mm": all.max_mm,
                })
            }
            HeldOut::Skipped(why) => json!({"skipped": why}),
        };
        json!({
            "source": self.source,
            "board": self.board,
            "reference_camera": 0,
            "iterations": c.image.bundle.iterations,
            "joint_iterations": c.joint.iterations,
            "rms_match_mm": c.joint.cost.sqrt() * 1e3,
            "held_out": held,
            "cameras": cameras,
        })
    }
}

fn cell(e: &PointError) -> String {
    if e.count > 0 {
        format!("{:.2} / {:.2}", e.mean_mm, e.max_mm)
    } else {
        "n/a".into()
    }
}

/// Per-camera errors merged into one (count-weighted mean, overall max).
fn merged(per_camera: &[PointError]) -> PointError {
    let count: usize = per_camera.iter().map(|e| e.count).sum();
    PointError {
        count,
        mean_mm: per_camera
            .iter()
            .map(|e| e.mean_mm * e.count as f64)
            .sum::<f64>()
            / count.max(1) as f64,
        max_mm: per_camera.iter().map(|e| e.max_mm).fold(0.0, f64::max),
    }
}

/// Now, UTC, as RFC 3339 (no time-zone database needed for UTC).
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Days since 1970-01-01 to the civil date (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}
