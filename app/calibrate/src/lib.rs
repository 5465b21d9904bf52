//! The operator's extrinsic calibration of the whole rig from the ChArUco target (`holorig
//! calibrate --source ... --board BOARD.toml --out extrinsics.toml`).
//!
//! Stages: capture sets from the source; the target's corners detected in every camera's
//! colour image and lifted to 3D through its depth image (averaged over frames per corner); the
//! refusals (too few corners in a camera, cameras not linked by shared corners); the joint
//! robust solver started from the chained pairwise fits, camera 0 the reference (world = camera
//! 0's depth-camera frame); a held-out check; the extrinsics file, the report and pictures.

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

use holorig_calib::eval::{self, PointError};
use holorig_calib::joint::{self, JointConfig};
use holorig_calib::problem::Problem;
use holorig_calib::{Observation, Pose, ProblemConfig, Solution, kabsch};
use holorig_charuco::{BoardDetector, DepthLifter, OpencvDetector, Target};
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
}

/// Run `calibrate --source ...`.
pub fn run(args: &Job) -> crate::Result<()> {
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
    let n = captured.cameras.len();
    let names: Vec<String> = captured
        .cameras
        .iter()
        .enumerate()
        .map(|(k, c)| c.name(k))
        .collect();
    let detector = OpencvDetector::new(target.clone())?;
    let corners = detect_all(&captured, &detector, &names)?;
    let observations: Vec<Observation> = corners
        .iter()
        .enumerate()
        .flat_map(|(k, c)| {
            c.points
                .iter()
                .map(move |(&id, &p)| Observation::new(k, id, p))
        })
        .collect();
    check(&corners, &observations, &names, args.min_corners)?;

    eprintln!("solving: chained pairwise fits, then the joint robust solver");
    let config = ProblemConfig {
        cameras: n,
        reference: 0,
        min_points: args.min_corners.max(3),
        min_shared: MIN_SHARED,
    };
    let (problem, solution) = solve(&observations, &config).context("calibration")?;
    eprintln!(
        "joint solver: {} iterations, RMS match distance {:.2} mm",
        solution.iterations,
        solution.cost.sqrt() * 1e3
    );
    let held_out = held_out_check(&observations, &config, args.hold_out_every);
    let truth_errors = captured
        .truth
        .as_ref()
        .map(|t| eval::pose_errors(&solution.poses, t, 0));
    let used = corners_used(&problem);

    let extrinsics = Extrinsics {
        reference_camera: 0,
        world_frame: "depth-camera frame of camera 0 (x right, y down, z forward, metres)".into(),
        solver:
            "joint robust Levenberg-Marquardt (Cauchy), started from chained pairwise Kabsch fits"
                .into(),
        iterations: solution.iterations,
        date: utc_now(),
        cameras: (0..n)
            .map(|k| {
                let p = &solution.poses[k];
                let r = &solution.residuals[k];
                CameraExtrinsics {
                    index: k,
                    serial: captured.cameras[k].serial.clone(),
                    rotation: p.rotation_row_major(),
                    translation_m: p.translation_m.to_array(),
                    residual_mean_mm: r.mean_m * 1e3,
                    residual_max_mm: r.max_m * 1e3,
                    corners_used: used[k],
                }
            })
            .collect(),
    };
    extrinsics.save(out)?;
    eprintln!("wrote {}", out.display());

    let report = Report {
        source: args.source.join(" "),
        board: board.display().to_string(),
        names: &names,
        corners: &corners,
        used: &used,
        solution: &solution,
        held_out: &held_out,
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
        let cam_points = picture::target_points(&captured, &corners_as_points(&corners), &target);
        picture::render(&dir.join("before.png"), &cam_points, &identity)?;
        picture::render(&dir.join("after.png"), &cam_points, &solution.poses)?;
        eprintln!("wrote the report to {}", dir.display());
    }
    Ok(())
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
        for frame in &cam.frames {
            let det = detector
                .detect(&frame.grey, &cam.calibration.color.intrinsics)
                .with_context(|| format!("{}: {}: detection failed", names[k], frame.color_name))?;
            seen.extend(det.corners.iter().map(|c| c.id));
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

/// Corners of each camera that take part in at least one match.
fn corners_used(problem: &Problem) -> Vec<usize> {
    let mut ids = vec![BTreeSet::new(); problem.cameras];
    for m in &problem.matches {
        ids[m.a].insert(m.target_id);
        ids[m.b].insert(m.target_id);
    }
    ids.iter().map(BTreeSet::len).collect()
}

/// The held-out check: solved without one corner id in `every`, then per camera the distances
/// of its held-out corners to the other cameras' views of them.
enum HeldOut {
    Skipped(String),
    Done {
        per_camera: Vec<PointError>,
        all: PointError,
    },
}

fn held_out_check(observations: &[Observation], config: &ProblemConfig, every: u32) -> HeldOut {
    if every < 2 {
        return HeldOut::Skipped("disabled (--hold-out-every below 2)".into());
    }
    let (fit, held) = eval::split(observations, every);
    let cfg = ProblemConfig {
        min_points: 3,
        ..config.clone()
    };
    let solution = match solve(&fit, &cfg) {
        Ok((_, s)) => s,
        Err(e) => {
            return HeldOut::Skipped(format!(
                "the solve without the held-out corners failed: {e}"
            ));
        }
    };
    eprintln!(
        "held-out check: {} of {} observations held out (one corner id in {every})",
        held.len(),
        observations.len()
    );
    let per_camera = (0..config.cameras)
        .map(|k| {
            let mine: Vec<Observation> = held.iter().filter(|o| o.camera == k).copied().collect();
            let mut d = Vec::new();
            for a in &mine {
                let pa = solution.poses[k].apply(a.point_m);
                for b in held
                    .iter()
                    .filter(|o| o.camera != k && o.target_id == a.target_id)
                {
                    d.push((pa - solution.poses[b.camera].apply(b.point_m)).length());
                }
            }
            point_error(&d)
        })
        .collect();
    HeldOut::Done {
        per_camera,
        all: eval::held_out_pairs(&held, &solution.poses),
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
    names: &'a [String],
    corners: &'a [CameraCorners],
    used: &'a [usize],
    solution: &'a Solution,
    held_out: &'a HeldOut,
    truth: Option<&'a [eval::PoseError]>,
    hold_out_every: u32,
}

impl Report<'_> {
    fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# Extrinsic calibration\n");
        let _ = writeln!(
            s,
            "source `{}`, board `{}`; world = camera 0's depth-camera frame; joint solver {} iterations, RMS match distance {:.2} mm\n",
            self.source,
            self.board,
            self.solution.iterations,
            self.solution.cost.sqrt() * 1e3
        );
        let _ = write!(
            s,
            "| camera | corners seen | corners used | residual mean / max (mm) | held-out mean / max (mm) |"
        );
        if self.truth.is_some() {
            let _ = write!(s, " vs truth: rotation (deg) | translation (mm) |");
        }
        let _ = writeln!(s);
        let _ = write!(s, "|---|---|---|---|---|");
        if self.truth.is_some() {
            let _ = write!(s, "---|---|");
        }
        let _ = writeln!(s);
        for (k, name) in self.names.iter().enumerate() {
            let r = &self.solution.residuals[k];
            let held = match self.held_out {
                HeldOut::Done { per_camera, .. } if per_camera[k].count > 0 => {
                    format!("{:.2} / {:.2}", per_camera[k].mean_mm, per_camera[k].max_mm)
                }
                _ => "n/a".into(),
            };
            let _ = write!(
                s,
                "| {name} | {} | {} | {:.2} / {:.2} | {held} |",
                self.corners[k].seen,
                self.used[k],
                r.mean_m * 1e3,
                r.max_m * 1e3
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
        match self.held_out {
            HeldOut::Done { all, .. } => {
                let _ = writeln!(
                    s,
                    "\nheld out: one corner id in {}, {} pair distances, mean {:.2} mm, max {:.2} mm (solved without them)",
                    self.hold_out_every, all.count, all.mean_mm, all.max_mm
                );
            }
            HeldOut::Skipped(why) => {
                let _ = writeln!(s, "\nheld-out check: {why}");
            }
        }
        s
    }

    fn json(&self) -> serde_json::Value {
        let cameras: Vec<_> = self
            .names
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let r = &self.solution.residuals[k];
                let held = match self.held_out {
                    HeldOut::Done { per_camera, .. } if per_camera[k].count > 0 => json!({
                        "pairs": per_camera[k].count,
                        "mean_mm": per_camera[k].mean_mm,
                        "max_mm": per_camera[k].max_mm,
                    }),
                    _ => serde_json::Value::Null,
                };
                let truth = self.truth.map(|t| {
                    json!({"rotation_deg": t[k].rotation_deg, "translation_mm": t[k].translation_mm})
                });
                json!({
                    "index": k,
                    "name": name,
                    "corners_seen": self.corners[k].seen,
                    "corners_lifted": self.corners[k].points.len(),
                    "corners_used": self.used[k],
                    "residual_mean_mm": r.mean_m * 1e3,
                    "residual_max_mm": r.max_m * 1e3,
                    "held_out": held,
                    "truth_error": truth,
                })
            })
            .collect();
        let held = match self.held_out {
            HeldOut::Done { all, .. } => json!({
                "every": self.hold_out_every,
                "pairs": all.count,
                "mean_mm": all.mean_mm,
                "max_mm": all.max_mm,
            }),
            HeldOut::Skipped(why) => json!({"skipped": why}),
        };
        json!({
            "source": self.source,
            "board": self.board,
            "reference_camera": 0,
            "iterations": self.solution.iterations,
            "rms_match_mm": self.solution.cost.sqrt() * 1e3,
            "held_out": held,
            "cameras": cameras,
        })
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
