//! `holorig bench fusion`: one capture set of the standard synthetic rig (8 x NFOV unbinned),
//! noisy and noise-free, fused again and again: milliseconds per step (median), points in and
//! out, what preprocessing removed against the ground truth, normal errors of both normal
//! methods, and density uniformity before and after regularisation.

use crate::Result;
use crate::median_midpoint as median;
use glam::{DVec3, Vec3};
use holorig_core::capture::Capture;
use holorig_core::capture::DepthImage;
use holorig_core::step::Context;
use holorig_fusion::density::{DensityScratch, density};
use holorig_fusion::fusion::NormalMethod;
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::knn::Neighbours;
use holorig_fusion::{
    CameraModel, Fusion, FusionConfig, FusionReport, KdTree, PaperNormalConfig, RegulariseConfig,
    Status,
};
use holorig_sim::scene::{ID_FLOOR, ID_NONE, ID_OBJECT};
use holorig_sim::{DepthNoise, GroundTruthFrame, Pacing, RigConfig, SimRig};
use serde_json::json;
use std::fmt::Write as _;
use std::path::PathBuf;

/// What to run.
pub struct Args {
    /// Output directory.
    pub out: PathBuf,
    /// Timed fusions per case (the median is reported).
    pub runs: usize,
    /// Rig seed.
    pub seed: u64,
    /// Point budget of the fused cloud.
    pub point_budget: usize,
}

/// The `q` quantile of sorted `v` (nearest rank; NaN when empty).
fn quantile(v: &[f64], q: f64) -> f64 {
    match v.len() {
        0 => f64::NAN,
        n => v[((n - 1) as f64 * q).round() as usize],
    }
}

/// The ground truth's object points and normals, with a kd-tree for the nearest one.
struct TruthIndex {
    tree: KdTree,
    points: Vec<DVec3>,
    normals: Vec<DVec3>,
}

impl TruthIndex {
    fn new(truth: &[GroundTruthFrame]) -> Self {
        let (mut points, mut normals) = (Vec::new(), Vec::new());
        for gt in truth {
            for ((p, n), id) in gt.points_world.iter().zip(&gt.normals_world).zip(&gt.ids) {
                if *id == ID_OBJECT {
                    points.push(*p);
                    normals.push(*n);
                }
            }
        }
        let mut tree = KdTree::new();
        tree.build(&points.iter().map(|p| p.as_vec3()).collect::<Vec<_>>());
        Self {
            tree,
            points,
            normals,
        }
    }

    /// Index of the truth point nearest `p`.
    fn nearest(&self, p: DVec3, scratch: &mut Neighbours) -> Option<usize> {
        self.tree.nearest(p.as_vec3(), 1, None, scratch);
        scratch.indices().first().map(|&i| i as usize)
    }

    /// Mean angle (degrees) between the cloud's normals and the nearest truth normals, over
    /// points with a normal and a truth point within `max_m`; and the fraction without a normal.
    fn normal_error_deg(&self, cloud: &WorldCloud, max_m: f64) -> (f64, f64) {
        let c = &cloud.cloud;
        let (mut sum, mut n, mut missing) = (0.0, 0usize, 0usize);
        let mut scratch = Neighbours::default();
        for (p, nrm) in c.positions.iter().zip(&c.normals) {
            if *nrm == Vec3::ZERO {
                missing += 1;
                continue;
            }
            let p = p.as_dvec3();
            let Some(i) = self.nearest(p, &mut scratch) else {
                continue;
            };
            if self.points[i].distance(p) > max_m {
                continue;
            }
            let cos = nrm
                .as_dvec3()
                .normalize()
                .dot(self.normals[i])
                .clamp(-1.0, 1.0);
            sum += cos.acos().to_degrees();
            n += 1;
        }
        (
            sum / n.max(1) as f64,
            missing as f64 / c.len().max(1) as f64,
        )
    }
}

/// Removal fractions over pixels with a measured depth, by what the pixel truly sees.
#[derive(Default, Clone, Copy)]
struct Removal {
    background_removed: f64,
    floor_removed: f64,
    /// Object pixels removed by a cleaning step (background, floor, box, flying, outlier).
    object_wrongly_removed: f64,
    /// Object pixels beyond the configured depth range (the paper's 0.1-2.0 m crop).
    object_out_of_range: f64,
    object_pixels: usize,
}

fn removal(fusion: &Fusion, truth: &[GroundTruthFrame]) -> Removal {
    // Per truth class (background, floor, object): pixels, removed, removed by the range crop.
    let mut n = [[0usize; 3]; 3];
    for (k, gt) in truth.iter().enumerate() {
        let Some(frame) = fusion.frame(k) else {
            continue;
        };
        for (s, id) in frame.status.iter().zip(&gt.ids) {
            if matches!(s, Status::NoDepth | Status::InvalidRay | Status::Saturated) {
                continue;
            }
            let class = match *id {
                ID_NONE => continue,
                ID_OBJECT => 2,
                ID_FLOOR => 1,
                _ => 0,
            };
            n[class][0] += 1;
            n[class][1] += (*s != Status::Kept) as usize;
            n[class][2] += (*s == Status::OutOfRange) as usize;
        }
    }
    let f = |a: usize, b: usize| a as f64 / b.max(1) as f64;
    Removal {
        background_removed: f(n[0][1], n[0][0]),
        floor_removed: f(n[1][1], n[1][0]),
        object_wrongly_removed: f(n[2][1] - n[2][2], n[2][0]),
        object_out_of_range: f(n[2][2], n[2][0]),
        object_pixels: n[2][0],
    }
}

/// One case's measurements.
struct Case {
    name: &'static str,
    steps: Vec<(&'static str, f64)>,
    /// Median wall times of the phases: cameras alone (prep, normals), colour gains, cameras
    /// alone again (regularise, into the world frame), the merge.
    phases_ms: [f64; 4],
    fusion_ms: f64,
    /// The 10th and 90th percentiles of the whole fusion's wall time (the machine is shared:
    /// the spread says how much of the median is waiting on other work).
    fusion_spread_ms: [f64; 2],
    /// Median time the pool's threads stood idle in the cameras' first phase: its wall time
    /// less the cameras' own work shared out evenly over the threads.
    idle_ms: f64,
    points_in: usize,
    points_out: usize,
    removal: Removal,
    normal_error_fast_deg: f64,
    normal_missing_fast: f64,
    normal_error_paper_deg: f64,
    paper_normals_ms: f64,
    density_cv_before: f64,
    density_cv_after: f64,
    /// Density after regularising at the exact target density (half the default area).
    density_cv_after_exact: f64,
    /// Regularisation time at that threshold, ms (CPU, summed over cameras).
    regularise_exact_ms: f64,
}

fn timed_fusions(
    fusion: &mut Fusion,
    captures: &[Option<&Capture>],
    runs: usize,
    out: &mut WorldCloud,
) -> Vec<FusionReport> {
    // One untimed run first: buffers reach their working size.
    fusion.fuse(captures, out);
    (0..runs.max(1))
        .map(|_| fusion.fuse(captures, out).clone())
        .collect()
}

/// Empty-room frames per camera the background model is learned from.
const BACKGROUND_FRAMES: u64 = 4;

fn density_cv(fusion: &Fusion, cameras: usize, with_inserted: bool) -> f64 {
    let mut scratch = DensityScratch::default();
    let mut pts = Vec::new();
    let mut cvs = Vec::new();
    for k in 0..cameras {
        let Some(frame) = fusion.frame(k) else {
            continue;
        };
        pts.clear();
        pts.extend(
            frame
                .points
                .iter()
                .zip(&frame.status)
                .filter(|(_, s)| **s == Status::Kept)
                .map(|(p, _)| *p),
        );
        if with_inserted && let Some(r) = fusion.inserted(k) {
            pts.extend_from_slice(&r.cloud.positions);
        }
        // Spacing to the 4th neighbour: the nearest one stays at the dense direction's pitch
        // on an oblique surface, whatever the sparse direction does.
        let d = density(&pts, 4, &mut scratch);
        if d.points > 0 {
            cvs.push(d.cv as f64);
        }
    }
    cvs.iter().sum::<f64>() / cvs.len().max(1) as f64
}

fn run_case(args: &Args, name: &'static str, noise: DepthNoise) -> Result<Case> {
    let rig = SimRig::standard(RigConfig {
        seed: args.seed,
        noise,
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    })
    .context("building the synthetic rig")?;
    let empty = rig.empty_room();
    let models: Vec<CameraModel> = rig
        .cameras
        .iter()
        .map(|c| CameraModel::new(&rig.calibration, &c.depth_to_world))
        .collect();
    let mut captures = Vec::new();
    let mut truth = Vec::new();
    let mut backgrounds = Vec::new();
    for k in 0..rig.cameras.len() {
        let mut dev = rig.device(k);
        let mut c = Capture::default();
        dev.render(0, &mut c);
        captures.push(c);
        truth.push(dev.ground_truth(0));
        let mut dev = empty.device(k);
        let frames: Vec<DepthImage> = (0..BACKGROUND_FRAMES)
            .map(|n| {
                let mut c = Capture::default();
                dev.render(n, &mut c);
                c.depth
            })
            .collect();
        backgrounds.push(frames);
    }
    let set: Vec<Option<&Capture>> = captures.iter().map(Some).collect();
    let new_fusion = |config: FusionConfig| -> Result<Fusion> {
        let mut f = Fusion::new(models.clone(), config);
        for (k, frames) in backgrounds.iter().enumerate() {
            f.learn_background(k, frames)
                .with_context(|| format!("learning camera {k}'s background"))?;
        }
        Ok(f)
    };
    let config = FusionConfig {
        point_budget: args.point_budget,
        ..FusionConfig::default()
    };
    let mut fusion = new_fusion(config.clone())?;
    let mut out = WorldCloud::default();
    let reports = timed_fusions(&mut fusion, &set, args.runs, &mut out);
    let step = |f: fn(&FusionReport) -> f64| median(reports.iter().map(f).collect());
    let steps = vec![
        ("prep", step(|r| r.times.prep_ms)),
        ("normals", step(|r| r.times.normals_ms)),
        ("illumination", step(|r| r.times.illumination_ms)),
        ("regularise", step(|r| r.times.regularise_ms)),
        ("integrate", step(|r| r.times.integrate_ms)),
    ];
    let fusion_ms = step(|r| r.times.total_ms);
    let mut totals: Vec<f64> = reports.iter().map(|r| r.times.total_ms).collect();
    totals.sort_by(f64::total_cmp);
    let fusion_spread_ms = [0.1, 0.9].map(|q| quantile(&totals, q));
    let threads = rayon::current_num_threads();
    let idle_ms = median(reports.iter().map(|r| r.idle_ms(threads)).collect());
    let phases_ms =
        [0, 1, 2, 3].map(|j| median(reports.iter().map(|r| r.times.phases_ms[j]).collect()));
    let last = reports.last().cloned().unwrap_or_default();
    let index = TruthIndex::new(&truth);
    let (normal_error_fast_deg, normal_missing_fast) = index.normal_error_deg(&out, 0.01);
    let removal = removal(&fusion, &truth);
    let density_cv_after = density_cv(&fusion, models.len(), true);
    let density_cv_before = density_cv(&fusion, models.len(), false);

    // Regularisation at the exact target density: a right triangle with legs of the voxel.
    let mut exact = new_fusion(FusionConfig {
        regularise: Some(RegulariseConfig {
            max_area_m2: 0.5 * config.voxel_m * config.voxel_m,
            ..RegulariseConfig::default()
        }),
        ..config.clone()
    })?;
    let mut exact_out = WorldCloud::default();
    let exact_reports = timed_fusions(&mut exact, &set, args.runs.min(5), &mut exact_out);
    let regularise_exact_ms = median(
        exact_reports
            .iter()
            .map(|r| r.times.regularise_ms)
            .collect(),
    );
    let density_cv_after_exact = density_cv(&exact, models.len(), true);

    // The paper's normals: the same fusion with them in place of the grid normals.
    let mut paper = new_fusion(FusionConfig {
        normals: NormalMethod::Paper(PaperNormalConfig::default()),
        ..config
    })?;
    let mut paper_out = WorldCloud::default();
    let paper_reports = timed_fusions(&mut paper, &set, args.runs.min(3), &mut paper_out);
    let paper_normals_ms = median(paper_reports.iter().map(|r| r.times.normals_ms).collect());
    let (normal_error_paper_deg, _) = index.normal_error_deg(&paper_out, 0.01);
    println!(
        "{name}: fusion {fusion_ms:.1} ms median; normals fast {normal_error_fast_deg:.2} deg, paper {normal_error_paper_deg:.2} deg in {paper_normals_ms:.0} ms"
    );
    Ok(Case {
        name,
        steps,
        phases_ms,
        fusion_ms,
        fusion_spread_ms,
        idle_ms,
        points_in: last.points_in,
        points_out: last.merge.points_out,
        removal,
        normal_error_fast_deg,
        normal_missing_fast,
        normal_error_paper_deg,
        paper_normals_ms,
        density_cv_before,
        density_cv_after,
        density_cv_after_exact,
        regularise_exact_ms,
    })
}

/// Run the benchmark, print its tables and write fusion.md, fusion.csv and summary.json.
pub fn run(args: &Args) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    println!(
        "holorig bench fusion: {} threads, {} timed runs per case, budget {} points",
        rayon::current_num_threads(),
        args.runs,
        args.point_budget
    );
    let bar = crate::progress_bar(2, "holorig bench fusion: cases");
    let mut cases = Vec::new();
    for (name, noise) in [
        ("kinect-noise", DepthNoise::kinect()),
        ("noise-free", DepthNoise::none()),
    ] {
        bar.set_message(name);
        cases.push(run_case(args, name, noise)?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    write_outputs(args, &cases)
}

fn write_outputs(args: &Args, cases: &[Case]) -> Result<()> {
    let mut md = String::new();
    let mut csv = String::from("case,step,ms_median\n");
    writeln!(md, "# holorig bench fusion\n")?;
    writeln!(
        md,
        "One capture set of the standard synthetic rig (8 x NFOV unbinned 640x576), {} timed runs, median ms; {} threads. Per-step times are CPU time summed over the cameras (they run in parallel) and include the merge's wall time for `integrate`; `fusion (wall)` is the whole set's wall time.\n",
        args.runs,
        rayon::current_num_threads()
    )?;
    let names: Vec<&str> = cases[0].steps.iter().map(|s| s.0).collect();
    writeln!(
        md,
        "| case | {} | fusion (wall) | p10 | p90 |",
        names.join(" | ")
    )?;
    writeln!(md, "|{}", "---|".repeat(names.len() + 4))?;
    for c in cases {
        let cells: Vec<String> = c.steps.iter().map(|s| format!("{:.2}", s.1)).collect();
        writeln!(
            md,
            "| {} | {} | {:.2} | {:.2} | {:.2} |",
            c.name,
            cells.join(" | "),
            c.fusion_ms,
            c.fusion_spread_ms[0],
            c.fusion_spread_ms[1]
        )?;
        for (s, v) in &c.steps {
            writeln!(csv, "{},{s},{v:.4}", c.name)?;
        }
        writeln!(csv, "{},total,{:.4}", c.name, c.fusion_ms)?;
    }
    writeln!(md)?;
    writeln!(
        md,
        "Wall time by phase (median ms): cameras alone (prep, normals; on the sets that do not solve the colour gains, everything per camera), and how long the threads stood idle in it (its wall time less the cameras' own work shared evenly over the threads) | colour gains (solved every 30th set) | cameras alone after the gains (regularise, into the world frame; only on sets that solve them) | merge.\n"
    )?;
    writeln!(
        md,
        "| case | cameras, first | threads idle in it | gains | cameras, second | merge |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    for c in cases {
        let p = c.phases_ms;
        writeln!(
            md,
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
            c.name, p[0], c.idle_ms, p[1], p[2], p[3]
        )?;
    }
    writeln!(md)?;
    writeln!(
        md,
        "| case | points in | points out | background removed | floor removed | object wrongly removed | object beyond range | normal error fast (deg) | no normal | normal error paper (deg) | paper normals ms | density CV before | after | after, exact-density threshold | its regularise ms |"
    )?;
    writeln!(md, "|{}", "---|".repeat(15))?;
    for c in cases {
        writeln!(
            md,
            "| {} | {} | {} | {:.2} % | {:.2} % | {:.2} % | {:.2} % | {:.2} | {:.2} % | {:.2} | {:.1} | {:.3} | {:.3} | {:.3} | {:.1} |",
            c.name,
            c.points_in,
            c.points_out,
            100.0 * c.removal.background_removed,
            100.0 * c.removal.floor_removed,
            100.0 * c.removal.object_wrongly_removed,
            100.0 * c.removal.object_out_of_range,
            c.normal_error_fast_deg,
            100.0 * c.normal_missing_fast,
            c.normal_error_paper_deg,
            c.paper_normals_ms,
            c.density_cv_before,
            c.density_cv_after,
            c.density_cv_after_exact,
            c.regularise_exact_ms
        )?;
    }
    print!("{md}");
    let noisy = &cases[0];
    let case_json = |c: &Case| {
        json!({
            "name": c.name,
            "steps_ms_median": c.steps.iter().map(|(s, v)| (s.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
            "fusion_ms_median": c.fusion_ms,
            "fusion_ms_p10": c.fusion_spread_ms[0],
            "fusion_ms_p90": c.fusion_spread_ms[1],
            "idle_ms_median": c.idle_ms,
            "phases_ms_median": c.phases_ms,
            "points_in": c.points_in,
            "points_out": c.points_out,
            "background_removed": c.removal.background_removed,
            "floor_removed": c.removal.floor_removed,
            "object_wrongly_removed": c.removal.object_wrongly_removed,
            "object_out_of_range": c.removal.object_out_of_range,
            "object_pixels": c.removal.object_pixels,
            "normal_error_deg_fast": c.normal_error_fast_deg,
            "normal_missing_fast": c.normal_missing_fast,
            "normal_error_deg_paper": c.normal_error_paper_deg,
            "paper_normals_ms": c.paper_normals_ms,
            "density_cv_before": c.density_cv_before,
            "density_cv_after": c.density_cv_after,
            "density_cv_after_exact_threshold": c.density_cv_after_exact,
            "regularise_exact_threshold_ms": c.regularise_exact_ms,
        })
    };
    let summary = json!({
        "threads": rayon::current_num_threads(),
        "runs": args.runs,
        "point_budget": args.point_budget,
        "fusion_ms_median": noisy.fusion_ms,
        "fusion_ms_p10": noisy.fusion_spread_ms[0],
        "normal_error_deg_fast": noisy.normal_error_fast_deg,
        "normal_error_deg_paper": noisy.normal_error_paper_deg,
        "cases": cases.iter().map(case_json).collect::<Vec<_>>(),
    });
    crate::write_outputs(
        &args.out,
        &[
            ("fusion.md", md),
            ("fusion.csv", csv),
            ("summary.json", serde_json::to_string_pretty(&summary)?),
        ],
    )
}
