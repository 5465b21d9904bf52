//! `holorig bench calib`: every extrinsic-calibration solver on the standard synthetic rig (a
//! ChArUco cuboid seen by the eight cameras, Kinect-like noise) with 0 %, 1 % and 5 % wrong
//! correspondences: held-out point errors, pose errors against the ground truth, median time
//! per solve and iterations; and the markerless solvers (point-to-plane ICP, the feature-match
//! start) on the same cameras rendered filming a textured box (see `calib_scene`).

use crate::calib_scene;
use crate::plot::{Curve, plot_labelled};

use crate::Result;
use crate::median_midpoint as median;
use holorig_calib::eval::{PointError, held_out_pairs, held_out_truth, pose_errors, split};
use holorig_calib::joint::{self, JointConfig};
use holorig_calib::paper_gd::{self, PaperGdConfig};
use holorig_calib::{Observation, Pose, ProblemConfig, Solution, kabsch};
use holorig_core::step::Context;
use holorig_sim::calib_target::{SyntheticConfig, SyntheticData, generate, standard_rig};
use serde_json::json;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// What to run.
pub struct Args {
    /// Output directory.
    pub out: PathBuf,
    /// Timed solves per case for the fast solvers (the median is reported).
    pub runs: usize,
    /// Seed of the synthetic data.
    pub seed: u64,
    /// Iteration limit of the paper's gradient descent (the paper: 200,000).
    pub gd_iterations: usize,
    /// A quick run: smaller clouds, fewer features and ICP iterations on the rendered rig.
    pub quick: bool,
}

/// One held-out target id in this many.
const HOLD_OUT_EVERY: u32 = 5;
const OUTLIER_LEVELS: [f64; 3] = [0.0, 0.01, 0.05];

struct Row {
    solver: &'static str,
    /// Fraction of wrong corner correspondences; `None` for the rows on the rendered rig.
    outliers: Option<f64>,
    truth: PointError,
    pairs: PointError,
    rot_mean_deg: f64,
    rot_max_deg: f64,
    trans_mean_mm: f64,
    trans_max_mm: f64,
    ms: f64,
    runs: usize,
    iterations: usize,
    status: String,
}

fn measure(
    solver: &'static str,
    outliers: f64,
    data: &SyntheticData,
    runs: usize,
    solve: impl Fn(&[Observation]) -> Result<Solution, holorig_calib::CalibError>,
) -> Result<Row> {
    let (fit, _) = split(&data.observations, HOLD_OUT_EVERY);
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        let s = solve(&fit)
            .with_context(|| format!("{solver} at {:.0} % outliers", outliers * 100.0))?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        last = Some(s);
    }
    let s = last.context("no run")?;
    let mut row = score(solver, data, &s.poses, times)?;
    row.outliers = Some(outliers);
    row.iterations = s.iterations;
    row.status = format!("{:?}", s.status);
    Ok(row)
}

/// Pose errors of the cameras other than the reference (camera 0) against the truth: means
/// and largest.
struct PoseSummary {
    rot_mean_deg: f64,
    rot_max_deg: f64,
    trans_mean_mm: f64,
    trans_max_mm: f64,
}

impl PoseSummary {
    fn of(poses: &[Pose], truth: &[Pose]) -> Self {
        let errs = pose_errors(poses, truth, 0);
        let others = &errs[1..];
        let mean = |f: fn(&holorig_calib::eval::PoseError) -> f64| {
            others.iter().map(f).sum::<f64>() / others.len().max(1) as f64
        };
        let max = |f: fn(&holorig_calib::eval::PoseError) -> f64| {
            others.iter().map(f).fold(0.0, f64::max)
        };
        Self {
            rot_mean_deg: mean(|e| e.rotation_deg),
            rot_max_deg: max(|e| e.rotation_deg),
            trans_mean_mm: mean(|e| e.translation_mm),
            trans_max_mm: max(|e| e.translation_mm),
        }
    }
}

/// One solver's rows over the seeds: mean position and rotation error, the worst camera of
/// any seed, the median time, and each seed's mean errors (mm, deg).
struct SeedSummary {
    trans_mean_mm: f64,
    trans_max_mm: f64,
    rot_mean_deg: f64,
    ms_median: f64,
    per_seed: Vec<(f64, f64)>,
}

/// `solve` run `runs` times (at least once): its last result and each run's time, ms.
fn timed<T>(runs: usize, solve: impl Fn() -> Result<T>) -> Result<(T, Vec<f64>)> {
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        last = Some(solve()?);
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok((last.context("no run")?, times))
}

/// A row for `poses` (camera to camera 0) against `data`'s truth and held-out corners, timed
/// by `times` (ms).
fn score(
    solver: &'static str,
    data: &SyntheticData,
    poses: &[Pose],
    times: Vec<f64>,
) -> Result<Row> {
    let (_, held) = split(&data.observations, HOLD_OUT_EVERY);
    // The measured pair distances use only correct held-out observations: a wrong
    // correspondence would measure itself, not the calibration.
    let inlier_held: Vec<Observation> = data
        .observations
        .iter()
        .zip(&data.outlier)
        .filter(|(o, bad)| {
            !**bad
                && held
                    .iter()
                    .any(|h| h.camera == o.camera && h.target_id == o.target_id)
        })
        .map(|(o, _)| *o)
        .collect();
    let p = PoseSummary::of(poses, &data.truth);
    let runs = times.len();
    let row = Row {
        solver,
        outliers: None,
        truth: held_out_truth(&held, poses, &data.truth, 0, |id| data.corner(id)),
        pairs: held_out_pairs(&inlier_held, poses),
        rot_mean_deg: p.rot_mean_deg,
        rot_max_deg: p.rot_max_deg,
        trans_mean_mm: p.trans_mean_mm,
        trans_max_mm: p.trans_max_mm,
        ms: median(times),
        runs,
        iterations: 0,
        status: String::new(),
    };
    let finite = [
        row.truth.mean_mm,
        row.truth.max_mm,
        row.rot_max_deg,
        row.trans_max_mm,
        row.ms,
    ]
    .iter()
    .all(|v| v.is_finite());
    crate::ensure!(finite, "{solver}: a non-finite error or time");
    Ok(row)
}

/// Run the benchmark, print its table and write calib.md, calib.csv, summary.json and
/// calib_time_vs_error.png.
pub fn run(args: &Args) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let (poses, depth) = standard_rig().context("the standard synthetic rig")?;
    let pc = ProblemConfig::new(poses.len());
    let jc = JointConfig::default();
    let gc = PaperGdConfig {
        max_iterations: args.gd_iterations,
        ..PaperGdConfig::default()
    };
    let mut rows = Vec::new();
    let mut clean = None;
    let bar = crate::progress_bar(
        OUTLIER_LEVELS.len() as u64 + 1,
        "holorig bench calib: cases",
    );
    for &outliers in &OUTLIER_LEVELS {
        bar.set_message(format!("{} % wrong correspondences", outliers * 100.0));
        let data = generate(
            &poses,
            &depth,
            &SyntheticConfig {
                seed: args.seed,
                outlier_fraction: outliers,
                ..SyntheticConfig::default()
            },
        )?;
        rows.push(measure("kabsch_chain", outliers, &data, args.runs, |o| {
            kabsch::solve(o, &pc)
        })?);
        rows.push(measure("joint", outliers, &data, args.runs, |o| {
            joint::solve(o, &pc, &jc)
        })?);
        // Seconds per solve at 200,000 iterations: run once per outlier level.
        rows.push(measure("paper_gd", outliers, &data, 1, |o| {
            paper_gd::solve(o, &pc, &gc)
        })?);
        if outliers == 0.0 {
            clean = Some(data);
        }
        bar.inc(1);
    }
    let clean = clean.context("the outlier-free data")?;
    bar.set_message("the operator's path: rendered images, detection, lifting, solve");
    let (images, markers) = image_rows(args)?;
    bar.set_message("the rendered rig");
    rows.extend(scene_rows(args, &clean, &pc, &jc, &markers)?);
    bar.finish_and_clear();
    write_report(args, &SceneSettings::of(args), &rows, &images)
}

/// Seeds of the rows from rendered images: each renders the calibration room anew (its depth
/// and colour noise and every device's depth bias drawn from the seed).
fn image_seeds(args: &Args) -> Vec<u64> {
    let n = if args.quick { 2 } else { 5 };
    (0..n).map(|k| args.seed.wrapping_add(k)).collect()
}

/// The marker calibration of the rig as the scene rows render it (seed `seed`): its poses and
/// each camera's depth correction.
pub(crate) struct MarkerStart {
    seed: u64,
    poses: Vec<Pose>,
    depth: Vec<Option<holorig_calib::bundle::DepthCorrection>>,
}

/// The rows of the operator's path, one per seed: `holorig calibrate --source sim` as a
/// library call (the cuboid of `config/boards/cuboid.toml` rendered by the sim in its
/// calibration room, ChArUco detected by OpenCV, corners lifted through the depth, the joint
/// 3D fit, then the image-space refinement), scored against the sim's truth; and every seed's
/// calibration, the scene rows' marker starts (the first seed's first). The rendering is not
/// timed; detection and solving are.
fn image_rows(args: &Args) -> Result<(Vec<Row>, Vec<MarkerStart>)> {
    // The shipped cuboid, built in: the benchmark measures the target the rig ships with.
    let target = holorig_charuco::Target::parse(
        include_str!("../../../config/boards/cuboid.toml"),
        "config/boards/cuboid.toml",
    )
    .map_err(holorig_calibrate::CalibrateError::from)?;
    let target_pose =
        holorig_calibrate::source::sim_target_pose(&target).context("the board file's cuboid")?;
    let mut rows = Vec::new();
    let mut markers = Vec::new();
    for seed in image_seeds(args) {
        let captured = holorig_calibrate::source::sim(&target, 1, seed)
            .with_context(|| format!("rendering seed {seed}"))?;
        let truth = captured.truth.clone().context("the sim's truth")?;
        let t = Instant::now();
        let cal = holorig_calibrate::calibrate(&captured, &target, 6, HOLD_OUT_EVERY)
            .with_context(|| format!("calibrating seed {seed}"))?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let corner = |id: u32| {
            target
                .corners
                .get(id as usize)
                .map(|c| target_pose.apply(c.position))
        };
        let holorig_calibrate::HeldOut::Done { poses, held, .. } = &cal.held_out else {
            crate::bail!("seed {seed}: the held-out check did not run");
        };
        for (solver, solved) in [
            ("images", cal.poses()),
            ("images_joint3d", &cal.joint.poses),
        ] {
            // The held-out error: the solve without the held-out corners (for the 3D row, its
            // start is not kept, so the full solve's poses stand in: an optimistic figure).
            let held_poses = if solver == "images" { poses } else { solved };
            let p = PoseSummary::of(solved, &truth);
            rows.push(Row {
                solver,
                outliers: None,
                truth: held_out_truth(held, held_poses, &truth, 0, corner),
                pairs: held_out_pairs(held, held_poses),
                rot_mean_deg: p.rot_mean_deg,
                rot_max_deg: p.rot_max_deg,
                trans_mean_mm: p.trans_mean_mm,
                trans_max_mm: p.trans_max_mm,
                ms,
                runs: 1,
                iterations: if solver == "images" {
                    cal.image.bundle.iterations
                } else {
                    cal.joint.iterations
                },
                status: format!("seed {seed}"),
            });
        }
        markers.push(MarkerStart {
            seed,
            poses: cal.poses().to_vec(),
            depth: cal
                .image
                .depth
                .iter()
                .map(|d| d.map(|d| d.correction))
                .collect(),
        });
    }
    crate::ensure!(!markers.is_empty(), "no calibration seed");
    Ok((rows, markers))
}

/// Sizes of the rendered rig's rows.
struct SceneSettings {
    /// Most points per camera's cloud.
    points: usize,
    /// ORB features per image.
    features: i32,
    /// Most ICP iterations per stage.
    icp_iterations: usize,
}

impl SceneSettings {
    fn of(args: &Args) -> Self {
        if args.quick {
            Self {
                points: 6_000,
                // Fewer features lose the vertical pairs' consensus (0-4 fell to 14 inliers
                // at 6,000) and with it the upper ring's chain.
                features: 12_000,
                icp_iterations: 15,
            }
        } else {
            Self {
                points: 20_000,
                features: 12_000,
                icp_iterations: 60,
            }
        }
    }
}

/// The rows on the rendered rig: ICP from the joint corner solution and from a perturbed
/// start, the markerless feature start and its ICP refinement. Scored against `data` (the
/// same cameras' truth and held-out corners); the rendering is not timed.
fn scene_rows(
    args: &Args,
    data: &SyntheticData,
    pc: &ProblemConfig,
    jc: &JointConfig,
    markers: &[MarkerStart],
) -> Result<Vec<Row>> {
    let SceneSettings {
        points,
        features,
        icp_iterations,
    } = SceneSettings::of(args);
    let scene = calib_scene::render(points, holorig_sim::DepthNoise::kinect(), true, args.seed)?;
    // The same cameras without the depth biases, and without any noise: depth only.
    let unbiased = calib_scene::render(points, calib_scene::unbiased_noise(), false, args.seed)?;
    let noise_free =
        calib_scene::render(points, holorig_sim::DepthNoise::none(), false, args.seed)?;
    crate::ensure!(
        scene
            .truth
            .iter()
            .zip(&data.truth)
            .all(|(a, b)| (a.translation_m - b.translation_m).length() < 1e-9),
        "the rendered rig and the synthetic rig must be the same cameras"
    );
    let (fit, _) = split(&data.observations, HOLD_OUT_EVERY);
    let start = joint::solve(&fit, pc, jc).context("joint start for ICP")?;
    let perturbed = calib_scene::perturbed(&start.poses, 2.0, 0.03, args.seed);
    // Every ICP solve takes the whole rendered rig and the feature start seconds: both are
    // timed over at most 3 runs.
    let runs = args.runs.clamp(1, 3);
    let mut rows = Vec::new();
    let icp_row = |solver: &'static str,
                   scene: &calib_scene::Rendered,
                   from: &[Pose],
                   runs: usize|
     -> Result<(Row, Vec<Pose>)> {
        let (s, times) = timed(runs, || {
            Ok(calib_scene::refine(scene, from, icp_iterations)
                .with_context(|| solver.to_string())?)
        })?;
        let mut row = score(solver, data, &s.poses, times)?;
        row.iterations = s.iterations;
        row.status = format!("{:?}", s.status);
        Ok((row, s.poses))
    };
    // The markerless refinement by geometry and colour, from the marker calibration and from
    // it perturbed by 2 deg and 3 cm; the first seed's timed over `runs`, the others once.
    let coloured_row = |solver: &'static str,
                        scene: &calib_scene::Rendered,
                        marker: &MarkerStart,
                        from: &[Pose],
                        runs: usize|
     -> Result<Row> {
        let (s, times) = timed(runs, || {
            Ok(calib_scene::coloured(scene, from, &marker.depth)
                .with_context(|| format!("{solver}, seed {}", marker.seed))?)
        })?;
        let mut row = score(solver, data, &s.poses, times)?;
        row.iterations = s.iterations;
        row.status = if s.unconstrained.is_empty() {
            format!(
                "seed {}; {:?}; every direction constrained",
                marker.seed, s.status
            )
        } else {
            format!(
                "seed {}; {:?}; unconstrained (held): {}",
                marker.seed,
                s.status,
                s.unconstrained
                    .iter()
                    .map(|u| format!("camera {} ratio {:.1e}", u.camera, u.ratio))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        Ok(row)
    };
    // Per seed: its marker start, and the refinement on that seed's rendering from it and from
    // it perturbed (the scene of the first seed is the other rows' too).
    for (k, marker) in markers.iter().enumerate() {
        let other;
        let (scene, runs) = if k == 0 {
            (&scene, runs)
        } else {
            other =
                calib_scene::render(points, holorig_sim::DepthNoise::kinect(), true, marker.seed)?;
            (&other, 1)
        };
        let mut row = score("marker_start", data, &marker.poses, vec![0.0])?;
        row.status = format!(
            "seed {}: the image-space marker calibration (seed as the scene)",
            marker.seed
        );
        rows.push(row);
        rows.push(coloured_row(
            "coloured_from_marker",
            scene,
            marker,
            &marker.poses,
            runs,
        )?);
        let perturbed = calib_scene::perturbed(&marker.poses, 2.0, 0.03, marker.seed);
        rows.push(coloured_row(
            "coloured_from_perturbed",
            scene,
            marker,
            &perturbed,
            runs,
        )?);
    }
    rows.push(icp_row("joint+icp", &scene, &start.poses, runs)?.0);
    rows.push(icp_row("icp_from_perturbed", &scene, &perturbed, runs)?.0);
    // The same solves on the rig rendered without the depth biases: what is left of the ICP
    // error once every camera sees the surfaces where they are.
    rows.push(icp_row("joint+icp_unbiased", &unbiased, &start.poses, runs)?.0);
    rows.push(icp_row("icp_from_perturbed_unbiased", &unbiased, &perturbed, runs)?.0);
    rows.push(icp_row("joint+icp_noise_free", &noise_free, &start.poses, runs)?.0);
    rows.push(
        icp_row(
            "icp_from_perturbed_noise_free",
            &noise_free,
            &perturbed,
            runs,
        )?
        .0,
    );
    let feature_runs = runs;
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..feature_runs {
        let t = Instant::now();
        let s = calib_scene::markerless_start(&scene, features).context("markerless start")?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        last = Some(s);
    }
    let (start, pairs) = last.context("no run")?;
    let mut row = score("markerless_ransac", data, &start, times.clone())?;
    row.iterations = pairs.len();
    // Inliers per pair, a wrong pose (off the truth by 2 deg or 3 cm) marked: what the
    // chain's inlier minimum separates.
    let inliers: Vec<String> = pairs
        .iter()
        .map(|p| {
            let mark = if calib_scene::pair_is_right(p, &scene.truth) {
                ""
            } else {
                "(wrong)"
            };
            format!("{}-{}:{}{mark}", p.a, p.b, p.inliers)
        })
        .collect();
    row.status = format!(
        "{} pairs (chain uses >= {} inliers); inliers {}",
        pairs.len(),
        holorig_charuco::markerless::MIN_CHAIN_INLIERS,
        inliers.join(" ")
    );
    rows.push(row);
    // Its time is the feature start's plus the refinement's.
    let start_ms = median(times);
    let (mut row, _) = icp_row("markerless_ransac+icp", &scene, &start, runs)?;
    row.ms += start_ms;
    rows.push(row);
    Ok(rows)
}

fn write_report(args: &Args, scene: &SceneSettings, rows: &[Row], images: &[Row]) -> Result<()> {
    let mut md = String::new();
    writeln!(
        md,
        "Extrinsic calibration on the standard synthetic rig (8 cameras, ChArUco cuboid 0.4 x 0.4 x 0.6 m, 4 cm squares, \
         Kinect-like depth noise along the ray + 0.2 px lateral), seed {}, one target id in {HOLD_OUT_EVERY} held out. \
         Held-out error vs truth: where each held-out corner's true point lands under the solved pose against where it is \
         (the calibration's own error). Held-out pairs: measured distance between two cameras' views of the same held-out \
         corner (includes both views' depth noise). Pose errors are over the 7 non-reference cameras, relative to camera 0. \
         Time: median over `runs` solves from the observations (validation included); the paper's gradient descent \
         (limit {} iterations) runs once per outlier level.\n\n\
         Rows with outliers `-` run on the same eight cameras rendered once by the sim (Kinect-like noise, colour 720p) \
         filming a 0.6 x 0.6 x 1.0 m noise-textured box centred 0.9 m above the floor; each camera's depth is unprojected, \
         cropped to a configured region of interest (the box and the floor around and under it), given grid normals and \
         subsampled to at most {} points. ICP: joint point-to-plane over the 12 overlapping pairs (ring neighbours and \
         the camera above), correspondences within 8, then 3, then 1.2 cm, at most {} iterations a stage. `joint+icp` \
         starts from the joint corner solution (0 % outliers); `icp_from_perturbed` from it with every camera but the \
         reference moved by 2 deg and 3 cm (seeded); the ICP and markerless rows are timed over at most 3 runs. \
         The `_unbiased` rows solve the same on the rig rendered without the sim's depth biases (per-device offset up to \
         2 mm and scale error up to 0.05 %, 6 mm multipath at concave junctions), the `_noise_free` rows without any \
         depth noise. Depth biases move each camera's surfaces; rigid poses cannot remove them, so a real rig's \
         markerless result carries them (correct depth per device first). Here they are not what limits ICP: the \
         box's flat faces leave each ring pair free to slide along the face it shares, so noise moves cameras along \
         those directions; without noise ICP stays wherever the start put them along them. `markerless_ransac`: ORB features ({} per image) matched per pair, \
         lifted to 3D, RANSAC, chained over the pairs with at least {} inliers, most first (detection once per camera, \
         matching and RANSAC per pair in parallel, timed; iterations = pairs found, the status lists each pair's inliers, \
         `(wrong)` where its pose is off the truth by 2 deg or 3 cm); `markerless_ransac+icp` refines it by ICP, its time the sum of both medians. \
         Their held-out errors map the synthetic target's held-out corners through the poses, as the other rows do. \
         `marker_start`: the image-space marker calibration of each image seed (its poses; its depth corrections are \
         applied to the clouds of the next two rows, as a rig whose target was put away keeps them), then on the rig \
         rendered with that seed `coloured_from_marker` / `coloured_from_perturbed`: the markerless refinement by \
         geometry and colour (point-to-plane plus grey-level agreement, both ways over the 12 pairs; stages: {}) from \
         those poses and from them moved by 2 deg and 3 cm (seeded); the first seed's are timed over at most 3 runs, \
         the others once; the status names any direction held as unconstrained.\n",
        args.seed,
        args.gd_iterations,
        scene.points,
        scene.icp_iterations,
        scene.features,
        holorig_charuco::markerless::MIN_CHAIN_INLIERS,
        holorig_calib::coloured::ColouredConfig::default()
            .stages
            .iter()
            .map(|s| format!(
                "images blurred {} px, correspondences within {} cm, {} source points per camera, at most {} iterations",
                s.blur_px,
                s.max_distance_m * 100.0,
                s.points,
                s.iterations
            ))
            .collect::<Vec<_>>()
            .join("; ")
    )?;
    // The headline: the operator's path, from rendered images (means over the seeds).
    let ops: Vec<&Row> = images.iter().filter(|r| r.solver == "images").collect();
    crate::ensure!(!ops.is_empty(), "no row from rendered images");
    let over = |f: fn(&Row) -> f64| ops.iter().map(|r| f(r)).sum::<f64>() / ops.len() as f64;
    let headline = json!({
        "images_seeds": ops.len(),
        "images_position_error_mm": over(|r| r.trans_mean_mm),
        "images_position_max_mm": ops.iter().map(|r| r.trans_max_mm).fold(0.0, f64::max),
        "images_rotation_error_deg": over(|r| r.rot_mean_deg),
        "images_rotation_max_deg": ops.iter().map(|r| r.rot_max_deg).fold(0.0, f64::max),
        "images_heldout_error_mm": over(|r| r.truth.mean_mm),
        "images_heldout_max_mm": ops.iter().map(|r| r.truth.max_mm).fold(0.0, f64::max),
        "images_heldout_pairs_mm": over(|r| r.pairs.mean_mm),
        "images_solve_ms": median(ops.iter().map(|r| r.ms).collect()),
    });
    let value = |key: &str| headline[key].as_f64().unwrap_or(f64::NAN);
    writeln!(
        md,
        "**Headline (the operator's path: the sim's calibration room rendered, ChArUco detected, corners lifted, joint 3D \
         fit, then every camera's corners reprojected jointly; {} seeds from {}):** camera position error {:.3} mm mean \
         (worst camera {:.3} mm), rotation {:.4} deg mean (worst {:.4} deg), held-out corners {:.3} mm mean from the truth \
         (worst {:.3} mm), {:.0} ms per calibration (median; detection and solving, the held-out solve included). Rows \
         `images` (one per seed; `images_joint3d`: the 3D fit it starts from, its held-out error under the full solve). \
         The synthetic-corner rows below are the solvers' own bound, on corners drawn with the noise model their \
         weights assume.\n",
        ops.len(),
        args.seed,
        value("images_position_error_mm"),
        value("images_position_max_mm"),
        value("images_rotation_error_deg"),
        value("images_rotation_max_deg"),
        value("images_heldout_error_mm"),
        value("images_heldout_max_mm"),
        value("images_solve_ms"),
    )?;
    let rows: Vec<&Row> = images.iter().chain(rows).collect();
    let header = [
        "solver",
        "outliers_pct",
        "truth_mean_mm",
        "truth_max_mm",
        "pairs_mean_mm",
        "pairs_max_mm",
        "rot_mean_deg",
        "rot_max_deg",
        "trans_mean_mm",
        "trans_max_mm",
        "ms_median",
        "runs",
        "iterations",
        "status",
    ];
    writeln!(md, "| {} |", header.join(" | "))?;
    writeln!(md, "|{}", " --- |".repeat(header.len()))?;
    let mut csv = header.join(",") + "\n";
    for r in &rows {
        let cells = [
            r.solver.to_string(),
            r.outliers
                .map_or_else(|| "-".to_string(), |o| format!("{:.0}", o * 100.0)),
            format!("{:.3}", r.truth.mean_mm),
            format!("{:.3}", r.truth.max_mm),
            format!("{:.2}", r.pairs.mean_mm),
            format!("{:.2}", r.pairs.max_mm),
            format!("{:.4}", r.rot_mean_deg),
            format!("{:.4}", r.rot_max_deg),
            format!("{:.2}", r.trans_mean_mm),
            format!("{:.2}", r.trans_max_mm),
            format!("{:.2}", r.ms),
            r.runs.to_string(),
            r.iterations.to_string(),
            r.status.clone(),
        ];
        writeln!(md, "| {} |", cells.join(" | "))?;
        writeln!(csv, "{}", cells.join(","))?;
    }
    let at = |solver: &str, outliers: Option<f64>| {
        rows.iter()
            .find(|r| r.solver == solver && r.outliers == outliers)
            .with_context(|| format!("{solver} row"))
    };
    let (joint0, gd0, chain0) = (
        at("joint", Some(0.0))?,
        at("paper_gd", Some(0.0))?,
        at("kabsch_chain", Some(0.0))?,
    );
    let (unbiased, noise_free, perturbed_noise_free) = (
        at("joint+icp_unbiased", None)?,
        at("joint+icp_noise_free", None)?,
        at("icp_from_perturbed_noise_free", None)?,
    );
    let (icp, perturbed, ml, ml_icp) = (
        at("joint+icp", None)?,
        at("icp_from_perturbed", None)?,
        at("markerless_ransac", None)?,
        at("markerless_ransac+icp", None)?,
    );
    let mut summary = json!({
        "threads": rayon::current_num_threads(),
        "runs": args.runs,
        "seed": args.seed,
        "gd_iteration_limit": args.gd_iterations,
        "joint_mean_error_mm": joint0.truth.mean_mm,
        "joint_max_error_mm": joint0.truth.max_mm,
        "joint_solve_ms": joint0.ms,
        "joint_iterations": joint0.iterations,
        "kabsch_chain_mean_error_mm": chain0.truth.mean_mm,
        "kabsch_chain_solve_ms": chain0.ms,
        "paper_gd_mean_error_mm": gd0.truth.mean_mm,
        "paper_gd_solve_ms": gd0.ms,
        "paper_gd_iterations": gd0.iterations,
        "rows": rows.iter().map(|r| json!({
            "solver": r.solver,
            "outliers": r.outliers,
            "runs": r.runs,
            "held_out_truth_mean_mm": r.truth.mean_mm,
            "held_out_truth_max_mm": r.truth.max_mm,
            "held_out_pairs_mean_mm": r.pairs.mean_mm,
            "held_out_pairs_max_mm": r.pairs.max_mm,
            "rotation_mean_deg": r.rot_mean_deg,
            "rotation_max_deg": r.rot_max_deg,
            "translation_mean_mm": r.trans_mean_mm,
            "translation_max_mm": r.trans_max_mm,
            "solve_ms": r.ms,
            "iterations": r.iterations,
            "status": r.status,
        })).collect::<Vec<_>>(),
    });
    let mut solvers: Vec<&str> = Vec::new();
    for r in &rows {
        if !solvers.contains(&r.solver) {
            solvers.push(r.solver);
        }
    }
    // The markerless rows' keys, apart: one `json!` with every key passes its macro recursion
    // limit.
    let markerless = json!({
        "icp_mean_error_mm": icp.truth.mean_mm,
        "icp_rotation_error_deg": icp.rot_mean_deg,
        "icp_translation_error_mm": icp.trans_mean_mm,
        "icp_solve_ms": icp.ms,
        "icp_perturbed_mean_error_mm": perturbed.truth.mean_mm,
        "icp_perturbed_rotation_error_deg": perturbed.rot_mean_deg,
        "icp_perturbed_translation_error_mm": perturbed.trans_mean_mm,
        "icp_perturbed_solve_ms": perturbed.ms,
        "markerless_mean_error_mm": ml.truth.mean_mm,
        "markerless_rotation_error_deg": ml.rot_mean_deg,
        "markerless_translation_error_mm": ml.trans_mean_mm,
        "markerless_solve_ms": ml.ms,
        "markerless_icp_mean_error_mm": ml_icp.truth.mean_mm,
        "markerless_icp_rotation_error_deg": ml_icp.rot_mean_deg,
        "markerless_icp_rotation_max_deg": ml_icp.rot_max_deg,
        "markerless_icp_translation_error_mm": ml_icp.trans_mean_mm,
        "markerless_icp_translation_max_mm": ml_icp.trans_max_mm,
        "markerless_icp_solve_ms": ml_icp.ms,
    });
    // The scene refinement's rows, one per seed: means over the seeds, the worst camera of any.
    let over_seeds = |solver: &str| -> Result<SeedSummary> {
        let of: Vec<&Row> = rows
            .iter()
            .copied()
            .filter(|r| r.solver == solver && r.outliers.is_none())
            .collect();
        crate::ensure!(!of.is_empty(), "no {solver} row");
        let mean = |f: fn(&Row) -> f64| of.iter().map(|r| f(r)).sum::<f64>() / of.len() as f64;
        Ok(SeedSummary {
            trans_mean_mm: mean(|r| r.trans_mean_mm),
            trans_max_mm: of.iter().map(|r| r.trans_max_mm).fold(0.0, f64::max),
            rot_mean_deg: mean(|r| r.rot_mean_deg),
            ms_median: median(of.iter().map(|r| r.ms).collect()),
            per_seed: of
                .iter()
                .map(|r| (r.trans_mean_mm, r.rot_mean_deg))
                .collect(),
        })
    };
    let coloured_marker = over_seeds("coloured_from_marker")?;
    let coloured_perturbed = over_seeds("coloured_from_perturbed")?;
    let marker_start = over_seeds("marker_start")?;
    // Seeds where the refinement from the marker start left the mean position or rotation
    // error worse than the start's.
    let worse = marker_start
        .per_seed
        .iter()
        .zip(&coloured_marker.per_seed)
        .filter(|(m, c)| c.0 > m.0 || c.1 > m.1)
        .count();
    let scene_refinement = json!({
        "markerless_seeds": marker_start.per_seed.len(),
        "markerless_from_perturbed_error_mm": coloured_perturbed.trans_mean_mm,
        "markerless_from_perturbed_max_mm": coloured_perturbed.trans_max_mm,
        "markerless_from_perturbed_rotation_deg": coloured_perturbed.rot_mean_deg,
        "markerless_from_perturbed_ms": coloured_perturbed.ms_median,
        "markerless_from_marker_error_mm": coloured_marker.trans_mean_mm,
        "markerless_from_marker_max_mm": coloured_marker.trans_max_mm,
        "markerless_from_marker_rotation_deg": coloured_marker.rot_mean_deg,
        "markerless_from_marker_ms": coloured_marker.ms_median,
        "markerless_from_marker_worse_seeds": worse,
        "marker_start_error_mm": marker_start.trans_mean_mm,
        "marker_start_max_mm": marker_start.trans_max_mm,
        "marker_start_rotation_deg": marker_start.rot_mean_deg,
    });
    writeln!(
        md,
        "\n**Markerless refinement ({} seeds, means):** from the marker start {:.3} mm / {:.4} deg (worst camera \
         {:.3} mm) to {:.3} mm / {:.4} deg (worst {:.3} mm) in {:.0} ms (median); from the perturbed start {:.3} mm / \
         {:.4} deg (worst {:.3} mm) in {:.0} ms. Seeds where the refinement left the marker start's mean position or \
         rotation error worse: {worse}.",
        marker_start.per_seed.len(),
        marker_start.trans_mean_mm,
        marker_start.rot_mean_deg,
        marker_start.trans_max_mm,
        coloured_marker.trans_mean_mm,
        coloured_marker.rot_mean_deg,
        coloured_marker.trans_max_mm,
        coloured_marker.ms_median,
        coloured_perturbed.trans_mean_mm,
        coloured_perturbed.rot_mean_deg,
        coloured_perturbed.trans_max_mm,
        coloured_perturbed.ms_median,
    )?;
    print!("{md}");
    let depth_noise = json!({
        "icp_unbiased_mean_error_mm": unbiased.truth.mean_mm,
        "icp_unbiased_translation_error_mm": unbiased.trans_mean_mm,
        "icp_noise_free_mean_error_mm": noise_free.truth.mean_mm,
        "icp_noise_free_rotation_error_deg": noise_free.rot_mean_deg,
        "icp_noise_free_translation_error_mm": noise_free.trans_mean_mm,
        "icp_perturbed_noise_free_rotation_error_deg": perturbed_noise_free.rot_mean_deg,
        "icp_perturbed_noise_free_translation_error_mm": perturbed_noise_free.trans_mean_mm,
    });
    if let Some(all) = summary.as_object_mut() {
        for extra in [&markerless, &depth_noise, &headline, &scene_refinement] {
            if let Some(extra) = extra.as_object() {
                all.extend(extra.clone());
            }
        }
    }
    let curves: Vec<Curve> = solvers
        .iter()
        .map(|s| Curve {
            label: s.to_uppercase().replace('_', " "),
            points: rows
                .iter()
                .filter(|r| r.solver == *s)
                .map(|r| (r.ms * 1e-3, r.truth.mean_mm))
                .collect(),
        })
        .collect();
    plot_labelled(
        &args.out.join("calib_time_vs_error.png"),
        &curves,
        "TIME PER SOLVE (S)",
        "HELD-OUT ERROR (MM)",
    )?;
    crate::write_outputs(
        &args.out,
        &[
            ("calib.md", md),
            ("calib.csv", csv),
            ("summary.json", serde_json::to_string_pretty(&summary)?),
        ],
    )
}
