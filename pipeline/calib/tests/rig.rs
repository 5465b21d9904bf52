//! The solvers on the standard synthetic rig: accuracy against ground truth, the joint solver
//! beating the chaining and the paper's descent, and robustness to outliers.

use holorig_calib::eval::{held_out_truth, pose_errors, split};
use holorig_calib::joint::{self, JointConfig};
use holorig_calib::paper_gd::{self, PaperGdConfig};
use holorig_calib::{Problem, ProblemConfig, Solution, Status, kabsch};
use holorig_sim::DepthNoise;
use holorig_sim::calib_target::{SyntheticConfig, SyntheticData, generate, standard_rig};

fn data(outliers: f64, noise: DepthNoise) -> SyntheticData {
    let lateral_sigma_px = if noise == DepthNoise::none() {
        0.0
    } else {
        0.2
    };
    let (poses, depth) = standard_rig().expect("standard rig");
    generate(
        &poses,
        &depth,
        &SyntheticConfig {
            outlier_fraction: outliers,
            noise,
            lateral_sigma_px,
            ..SyntheticConfig::default()
        },
    )
    .expect("synthetic data")
}

/// (mean held-out error vs truth in mm, worst rotation deg, worst translation mm).
fn score(d: &SyntheticData, s: &Solution) -> (f64, f64, f64) {
    let (_, held) = split(&d.observations, 5);
    let e = held_out_truth(&held, &s.poses, &d.truth, 0, |id| d.corner(id));
    let p = pose_errors(&s.poses, &d.truth, 0);
    assert!(
        s.poses
            .iter()
            .all(|p| p.rotation.is_finite() && p.translation_m.is_finite())
    );
    (
        e.mean_mm,
        p.iter().map(|e| e.rotation_deg).fold(0.0, f64::max),
        p.iter().map(|e| e.translation_mm).fold(0.0, f64::max),
    )
}

fn fit_problem(d: &SyntheticData) -> Problem {
    let (fit, _) = split(&d.observations, 5);
    Problem::new(&fit, &ProblemConfig::new(d.truth.len())).expect("problem")
}

#[test]
fn every_camera_sees_a_few_hundred_corners_and_the_graph_is_connected() {
    let d = data(0.0, DepthNoise::kinect());
    let p = fit_problem(&d);
    for (c, &n) in p.connectivity.counts.iter().enumerate() {
        assert!((100..=600).contains(&n), "camera {c} sees {n}");
    }
    assert_eq!(p.tree.len(), 7);
}

#[test]
fn noise_free_data_gives_the_exact_poses_from_every_solver() {
    let d = data(0.0, DepthNoise::none());
    let p = fit_problem(&d);
    let chain = kabsch::chain(&p).expect("chain");
    let (_, r, t) = score(&d, &chain);
    assert!(r < 1e-6 && t < 1e-5, "chain {r} deg {t} mm");
    let j = joint::refine(&p, &chain.poses, &JointConfig::default()).expect("joint");
    let (m, r, t) = score(&d, &j);
    assert!(
        m < 1e-5 && r < 1e-6 && t < 1e-5,
        "joint {m} mm {r} deg {t} mm"
    );
}

#[test]
fn joint_meets_its_target_and_beats_chaining_and_the_paper() {
    let d = data(0.0, DepthNoise::kinect());
    let p = fit_problem(&d);
    let chain = kabsch::chain(&p).expect("chain");
    let start = std::time::Instant::now();
    let j = joint::refine(&p, &chain.poses, &JointConfig::default()).expect("joint");
    let ms = start.elapsed().as_secs_f64() * 1e3;
    assert_eq!(j.status, Status::Converged);
    assert!(j.iterations < 40, "{} iterations", j.iterations);
    let gd = paper_gd::run(&p, &PaperGdConfig::default()).expect("paper gd");
    let (mj, rj, tj) = score(&d, &j);
    let (mc, _, _) = score(&d, &chain);
    let (mg, _, _) = score(&d, &gd);
    eprintln!(
        "joint {mj:.3} mm ({rj:.3} deg, {tj:.2} mm) in {ms:.1} ms; chain {mc:.3} mm; paper gd {mg:.3} mm after {} it",
        gd.iterations
    );
    assert!(mj <= 0.5, "joint held-out error {mj} mm");
    assert!(rj < 0.2 && tj < 5.0, "joint pose errors {rj} deg {tj} mm");
    assert!(mj < mc, "joint {mj} vs chain {mc}");
    assert!(mj < mg, "joint {mj} vs paper {mg}");
    assert!(
        j.residuals
            .iter()
            .all(|r| r.pairs > 0 && r.mean_m.is_finite())
    );
}

#[test]
fn joint_shrugs_off_five_percent_wrong_correspondences() {
    let d = data(0.05, DepthNoise::kinect());
    assert!(d.outlier.iter().filter(|&&o| o).count() > 50);
    let p = fit_problem(&d);
    let chain = kabsch::chain(&p).expect("chain");
    let j = joint::refine(&p, &chain.poses, &JointConfig::default()).expect("joint");
    let (mj, _, _) = score(&d, &j);
    let (mc, _, _) = score(&d, &chain);
    assert!(mj <= 0.6, "joint with outliers {mj} mm (chain {mc} mm)");
    assert!(
        mc > 2.0 * mj,
        "chain should suffer from outliers: {mc} vs {mj}"
    );
}

#[test]
fn paper_gd_follows_the_paper_stop_rule_and_lowers_its_loss() {
    let d = data(0.0, DepthNoise::kinect());
    let p = fit_problem(&d);
    let gd = |max_iterations, tolerance_mm2| {
        paper_gd::run(
            &p,
            &PaperGdConfig {
                max_iterations,
                tolerance_mm2,
                ..PaperGdConfig::default()
            },
        )
        .expect("gd")
    };
    let few = gd(2_000, 1e-10);
    assert_eq!(few.iterations, 2_000);
    assert_eq!(few.status, Status::IterationLimit);
    let more = gd(20_000, 1e-10);
    assert!(more.cost < few.cost, "{} !< {}", more.cost, few.cost);
    let loose = gd(200_000, 1e3);
    assert_eq!(loose.status, Status::Converged);
    assert!(loose.iterations < 2_000);
}
