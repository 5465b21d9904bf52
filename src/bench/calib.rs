//! `holorig bench calib`: every extrinsic-calibration solver on the standard synthetic rig (a
//! ChArUco cuboid seen by the eight cameras, Kinect-like noise) with 0 %, 1 % and 5 % wrong
//! correspondences: held-out point errors, pose errors against the ground truth, median time
//! per solve and iterations.

use super::plot::{Curve, plot_labelled};

use anyhow::{Context, Result};
use holorig_calib::eval::{PointError, held_out_pairs, held_out_truth, pose_errors, split};
use holorig_calib::joint::{self, JointConfig};
use holorig_calib::paper_gd::{self, PaperGdConfig};
use holorig_calib::synthetic::{SyntheticConfig, SyntheticData, generate, standard_rig};
use holorig_calib::{Observation, ProblemConfig, Solution, kabsch};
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
}

/// One held-out target id in this many.
const HOLD_OUT_EVERY: u32 = 5;
const OUTLIER_LEVELS: [f64; 3] = [0.0, 0.01, 0.05];

struct Row {
    solver: &'static str,
    outliers: f64,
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn measure(
    solver: &'static str,
    outliers: f64,
    data: &SyntheticData,
    runs: usize,
    solve: impl Fn(&[Observation]) -> Result<Solution, holorig_calib::CalibError>,
) -> Result<Row> {
    let (fit, held) = split(&data.observations, HOLD_OUT_EVERY);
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
    let errs = pose_errors(&s.poses, &data.truth, 0);
    let others = &errs[1..];
    let mean = |f: fn(&holorig_calib::eval::PoseError) -> f64| {
        others.iter().map(f).sum::<f64>() / others.len().max(1) as f64
    };
    let max =
        |f: fn(&holorig_calib::eval::PoseError) -> f64| others.iter().map(f).fold(0.0, f64::max);
    Ok(Row {
        solver,
        outliers,
        truth: held_out_truth(&held, &s.poses, &data.truth, 0, |id| data.corner(id)),
        pairs: held_out_pairs(&inlier_held, &s.poses),
        rot_mean_deg: mean(|e| e.rotation_deg),
        rot_max_deg: max(|e| e.rotation_deg),
        trans_mean_mm: mean(|e| e.translation_mm),
        trans_max_mm: max(|e| e.translation_mm),
        ms: median(times),
        runs: runs.max(1),
        iterations: s.iterations,
        status: format!("{:?}", s.status),
    })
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
    for &outliers in &OUTLIER_LEVELS {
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
    }
    write_report(args, &rows)
}

fn write_report(args: &Args, rows: &[Row]) -> Result<()> {
    let mut md = String::new();
    writeln!(
        md,
        "Extrinsic calibration on the standard synthetic rig (8 cameras, ChArUco cuboid 0.4 x 0.4 x 0.6 m, 4 cm squares, \
         Kinect-like depth noise along the ray + 0.2 px lateral), seed {}, one target id in {HOLD_OUT_EVERY} held out. \
         Held-out error vs truth: where each held-out corner's true point lands under the solved pose against where it is \
         (the calibration's own error). Held-out pairs: measured distance between two cameras' views of the same held-out \
         corner (includes both views' depth noise). Pose errors are over the 7 non-reference cameras, relative to camera 0. \
         Time: median over `runs` solves from the observations (validation included); the paper's gradient descent \
         (limit {} iterations) runs once per outlier level.\n",
        args.seed, args.gd_iterations
    )?;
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
    for r in rows {
        let cells = [
            r.solver.to_string(),
            format!("{:.0}", r.outliers * 100.0),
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
    print!("{md}");
    let at = |solver: &str, outliers: f64| {
        rows.iter()
            .find(|r| r.solver == solver && r.outliers == outliers)
    };
    let (joint0, gd0, chain0) = (
        at("joint", 0.0).context("joint row")?,
        at("paper_gd", 0.0).context("paper_gd row")?,
        at("kabsch_chain", 0.0).context("chain row")?,
    );
    let summary = json!({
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
    let curves: Vec<Curve> = ["kabsch_chain", "joint", "paper_gd"]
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
    super::write_outputs(
        &args.out,
        &[
            ("calib.md", md),
            ("calib.csv", csv),
            ("summary.json", serde_json::to_string_pretty(&summary)?),
        ],
    )
}
