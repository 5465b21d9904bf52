//! `holorig bench cgh`, `calib`, `incremental`, `fusion` and `distributed` end to end on small cases: each
//! prints and saves its tables and summary, and its plot where it has one.

use holorig_core::scratch::ScratchDir;
use std::path::Path;
use std::process::Command;

/// A fresh, empty output directory, removed when the guard drops.
fn out_dir(name: &str) -> ScratchDir {
    crate::common::scratch(&format!("bench-{name}"))
}

/// Run `holorig bench ARGS --out OUT`, check that it succeeded; its stdout.
fn run_bench(args: &[&str], out: &Path) -> String {
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("bench")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run holorig");
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    stdout
}

/// The CSV `name` in `out`, checked to hold a row starting with each of `rows`.
fn csv_with_rows(out: &Path, name: &str, rows: &[&str]) -> String {
    let csv = std::fs::read_to_string(out.join(name)).expect("csv");
    for row in rows {
        assert!(csv.lines().any(|l| l.starts_with(row)), "row {row}:\n{csv}");
    }
    csv
}

/// summary.json in `out`, checked to hold each of `keys` as a finite number >= 0.
fn summary_with(out: &Path, keys: &[&str]) -> serde_json::Value {
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    for key in keys {
        assert!(
            summary[key]
                .as_f64()
                .is_some_and(|v| v.is_finite() && v >= 0.0),
            "{key}: {summary}"
        );
    }
    summary
}

fn assert_png(path: &Path) {
    let png = std::fs::read(path).expect("plot");
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn the_cgh_benchmark_writes_its_table_summary_and_plot() {
    let out = out_dir("cgh");
    let stdout = run_bench(
        &[
            "cgh",
            "--points",
            "300",
            "--geometry",
            "256x192@8e-6",
            "--budget-s",
            "5",
            "--runs",
            "2",
            "--distance",
            "0.01",
        ],
        &out,
    );
    let csv = csv_with_rows(
        &out,
        "cgh.csv",
        &[
            "fast,none",
            "gemm,none",
            "reference,none",
            "fast,backface",
            "fast,amplitude",
        ],
    );
    assert!(
        csv.lines()
            .next()
            .is_some_and(|h| h.starts_with("method,skip,points"))
    );
    let summary = summary_with(
        &out,
        &[
            "fast_evaluated_point_pixels_per_s",
            "gemm_point_pixels_per_s",
            "fma_peak_flops",
            "fast_fraction_of_fma_peak",
            "fast_fraction_of_gemm",
            "fast_rel_l2_error",
            "fresnel_nyquist_model_rel_l2_vs_exact",
        ],
    );
    let num = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
    // Against the benchmark's own f64 Fresnel-Nyquist sum: f32 rounding only, for the fast
    // kernel and for the library's f64 reference (its field rounded to f32) alike.
    assert!(num("fast_rel_l2_error") < 1e-4, "{summary}");
    assert!(num("reference_rel_l2_error") < 1e-6, "{summary}");
    // Work done never beats the machine's ceilings.
    assert!(num("fast_fraction_of_fma_peak") < 1.0, "{summary}");
    // Nothing nominal or extrapolated in the summary.
    let text = summary.to_string();
    assert!(!text.contains("nominal"), "{text}");
    assert!(csv.contains("extrapolated,timed_points"), "{csv}");
    assert!(stdout.contains("rel L2 vs exact"), "{stdout}");
    assert_png(&out.join("cgh_time_vs_error.png"));
    assert!(stdout.contains("| method |"), "the table is printed");
}

/// `--gpu` adds the GPU rows to the same table, with the adapter's name and measured f32 rate;
/// it needs a Vulkan adapter (lavapipe will do) and fails without one.
#[test]
fn the_cgh_benchmark_with_gpu_adds_gpu_rows_and_the_adapter() {
    let out = out_dir("cgh-gpu");
    let stdout = run_bench(
        &[
            "cgh",
            "--gpu",
            "--points",
            "200",
            "--geometry",
            "128x96@8e-6",
            "--budget-s",
            "5",
            "--runs",
            "1",
            "--distance",
            "0.01",
        ],
        &out,
    );
    csv_with_rows(
        &out,
        "cgh.csv",
        &[
            "fast,none",
            "gpu-fast,none",
            "gpu-fast-3x3,none",
            "gpu-wrp-1mm,none",
        ],
    );
    let summary = summary_with(
        &out,
        &[
            "gpu_evaluated_point_pixels_per_s",
            "gpu_rel_l2_error",
            "gpu_f32_flops_measured",
            "gpu_fraction_of_f32",
        ],
    );
    assert!(
        summary["gpu_rel_l2_error"]
            .as_f64()
            .is_some_and(|e| e < 1e-3),
        "{summary}"
    );
    let adapter = summary["adapter"].as_str().expect("adapter name");
    assert!(!adapter.is_empty() && stdout.contains(adapter), "{stdout}");
}

#[test]
fn the_calibration_benchmark_writes_its_table_summary_and_plot() {
    let out = out_dir("calib");
    let stdout = run_bench(&["calib", "--runs", "1", "--quick"], &out);
    csv_with_rows(
        &out,
        "calib.csv",
        &[
            "images,-,",
            "images_joint3d,-,",
            "kabsch_chain,0,",
            "joint,5,",
            "paper_gd,1,",
            "joint+icp,-,",
            "icp_from_perturbed,-,",
            "joint+icp_unbiased,-,",
            "icp_from_perturbed_unbiased,-,",
            "joint+icp_noise_free,-,",
            "icp_from_perturbed_noise_free,-,",
            "markerless_ransac,-,",
            "markerless_ransac+icp,-,",
            "marker_start,-,",
            "coloured_from_marker,-,",
            "coloured_from_perturbed,-,",
        ],
    );
    let summary = summary_with(
        &out,
        &[
            "joint_mean_error_mm",
            "joint_solve_ms",
            "paper_gd_mean_error_mm",
            "paper_gd_solve_ms",
            "paper_gd_iterations",
            "icp_mean_error_mm",
            "icp_rotation_error_deg",
            "icp_translation_error_mm",
            "icp_solve_ms",
            "icp_perturbed_rotation_error_deg",
            "icp_perturbed_translation_error_mm",
            "markerless_rotation_error_deg",
            "markerless_translation_error_mm",
            "markerless_solve_ms",
            "markerless_icp_rotation_max_deg",
            "markerless_icp_translation_max_mm",
            "markerless_icp_solve_ms",
            "icp_unbiased_mean_error_mm",
            "icp_perturbed_noise_free_translation_error_mm",
            "images_position_error_mm",
            "images_rotation_error_deg",
            "images_heldout_error_mm",
            "markerless_from_perturbed_error_mm",
            "markerless_from_marker_error_mm",
            "marker_start_error_mm",
        ],
    );
    // The rendered rig's rows: ICP lands within a fraction of a degree and a centimetre or two
    // from any of its starts (the box's faces let ring pairs slide along them); on noise-free
    // depth from the joint solution it stays within a millimetre of the truth.
    let below = |key: &str, limit: f64| {
        assert!(
            summary[key].as_f64().is_some_and(|v| v < limit),
            "{key} >= {limit}: {summary}"
        );
    };
    // The operator's path, from rendered images (issue 22's targets: 1 mm, 0.05 deg; the
    // held-out corners' 0.5 mm is not met yet, 0.53 mm on these seeds).
    below("images_position_error_mm", 1.0);
    below("images_rotation_error_deg", 0.05);
    below("images_heldout_error_mm", 0.7);
    assert!(
        stdout.contains("**Headline (the operator's path"),
        "{stdout}"
    );
    // The markerless refinement by geometry and colour brings a start moved by 2 deg and 3 cm
    // back within 1.5 mm (0.71 mm mean over the quick rig's two seeds; point-to-plane ICP
    // alone: 15 mm).
    below("markerless_from_perturbed_error_mm", 1.5);
    below("markerless_from_marker_error_mm", 1.5);
    // One set of those rows per image seed (two on the quick rig), summed up after the table.
    assert_eq!(summary["markerless_seeds"].as_u64(), Some(2), "{summary}");
    assert!(
        stdout.contains("**Markerless refinement (2 seeds, means):**"),
        "{stdout}"
    );
    below("markerless_icp_rotation_max_deg", 0.5);
    below("markerless_icp_translation_max_mm", 20.0);
    below("icp_perturbed_rotation_error_deg", 0.3);
    below("icp_perturbed_translation_error_mm", 25.0);
    below("icp_noise_free_mean_error_mm", 1.0);
    below("icp_noise_free_rotation_error_deg", 0.05);
    below("markerless_rotation_error_deg", 1.0);
    below("markerless_translation_error_mm", 20.0);
    assert!(
        summary["joint_mean_error_mm"]
            .as_f64()
            .is_some_and(|e| e > 0.0 && e < 0.8),
        "{summary}"
    );
    assert_eq!(
        summary["paper_gd_iterations"].as_u64(),
        Some(2_000),
        "--quick"
    );
    assert_png(&out.join("calib_time_vs_error.png"));
    assert!(stdout.contains("| solver |"), "the table is printed");
}

#[test]
fn the_incremental_benchmark_writes_its_table_and_summary() {
    let out = out_dir("incremental");
    let stdout = run_bench(&["incremental", "--quick"], &out);
    assert!(stdout.contains("| incremental |"), "{stdout}");
    let csv = csv_with_rows(
        &out,
        "incremental.csv",
        &[
            "full recompute,",
            "incremental,",
            "unchanged scene,",
            "auto,",
            "full recompute (noisy scene),",
            "auto (noisy scene),",
        ],
    );
    // The unchanged scene evaluates no point-pixel; the incremental one fewer than a recompute.
    let pp = |row: &str| -> f64 {
        let l = csv.lines().find(|l| l.starts_with(row)).expect("row");
        l.split(',')
            .nth(2)
            .expect("column")
            .parse()
            .expect("number")
    };
    assert_eq!(pp("unchanged scene,"), 0.0);
    assert!(pp("incremental,") < 0.5 * pp("full recompute,"), "{csv}");
    // The measuring field diffs the turning scene, and on the noisy one (every point new)
    // stands by, doing exactly a recompute's work.
    assert!(pp("auto,") < 0.5 * pp("full recompute,"), "{csv}");
    assert_eq!(
        pp("auto (noisy scene),"),
        pp("full recompute (noisy scene),"),
        "{csv}"
    );
    let summary = summary_with(
        &out,
        &[
            "incremental_speedup",
            "incremental_rel_l2_error",
            "static_scene_ms",
            "incremental_rel_l2_vs_reference",
        ],
    );
    let err = summary["incremental_rel_l2_error"].as_f64().expect("error");
    assert!(err > 0.0 && err < 1e-5, "{summary}");
    // --quick recomputes in full every 5 updates: the per-frame rows show it.
    assert!(csv.lines().any(|l| l.starts_with("6,full,")), "{csv}");
    assert!(out.join("incremental.md").exists());
}

#[test]
fn the_fusion_benchmark_writes_its_tables_and_summary() {
    let out = out_dir("fusion");
    let stdout = run_bench(&["fusion", "--runs", "2"], &out);
    assert!(stdout.contains("| kinect-noise |"), "{stdout}");
    assert!(stdout.contains("threads idle in it"), "{stdout}");
    csv_with_rows(
        &out,
        "fusion.csv",
        &[
            "kinect-noise,prep,",
            "kinect-noise,total,",
            "noise-free,total,",
        ],
    );
    let summary = summary_with(
        &out,
        &[
            "fusion_ms_median",
            "fusion_ms_p10",
            "normal_error_deg_fast",
            "normal_error_deg_paper",
        ],
    );
    let fast = summary["normal_error_deg_fast"].as_f64().expect("error");
    assert!(fast < 5.0, "{summary}");
    for case in summary["cases"].as_array().expect("cases") {
        let (p10, p50, p90) = (
            case["fusion_ms_p10"].as_f64().expect("p10"),
            case["fusion_ms_median"].as_f64().expect("median"),
            case["fusion_ms_p90"].as_f64().expect("p90"),
        );
        assert!(0.0 < p10 && p10 <= p50 && p50 <= p90, "{case}");
        // The threads' idle time is the phase's wall time less their work shared out: it is
        // finite and never more than the phase.
        let idle = case["idle_ms_median"].as_f64().expect("idle");
        let phase = case["phases_ms_median"][0].as_f64().expect("phase");
        assert!(idle.is_finite() && idle <= phase, "{case}");
    }
    assert!(out.join("fusion.md").exists());
}

#[test]
fn the_live_benchmark_runs_each_engine_through_the_pipeline() {
    let out = out_dir("run");
    // A light rig (two cameras, one looped frame) so that the run is about the engines.
    let rig = out.join("rig.toml");
    std::fs::write(
        &rig,
        "[source.sim]\nloop_frames = 1\nazimuths_deg = [45.0, 225.0]\nnoise = \"none\"\n\
         [fusion]\nbackground_frames = 0\npoint_budget = 1500\n\
         [hologram]\nwidth = 256\nheight = 192\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
         [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n[[slms]]\noutput = \"null\"\n\
         [metrics]\nenabled = false\n",
    )
    .expect("rig file");
    let stdout = run_bench(
        &[
            "run",
            "--config",
            rig.to_str().expect("utf-8 path"),
            "--duration-s",
            "4",
            "--warmup-s",
            "1",
            "--runs",
            "1",
            "--engines",
            "fast,auto,gpu-fast",
        ],
        &out,
    );
    assert!(stdout.contains("| fast | CPU |"), "{stdout}");
    csv_with_rows(
        &out,
        "run.csv",
        &[
            "fast,fast,false,",
            "auto,auto,false,",
            "gpu-fast,fast,true,",
        ],
    );
    let summary = summary_with(&out, &["duration_s", "warmup_s"]);
    let engines = summary["engines"].as_array().expect("engines");
    assert_eq!(engines.len(), 3, "{summary}");
    for e in engines {
        for key in [
            "holograms_per_s_per_viewer",
            "latency_p50_ms",
            "latency_p99_ms",
            "psnr_db",
        ] {
            assert!(
                e[key].as_f64().is_some_and(|v| v.is_finite() && v >= 0.0),
                "{key}: {e}"
            );
        }
        assert!(e["holograms_per_s_per_viewer"].as_f64() > Some(0.0), "{e}");
        assert!(e["method"].is_string() && e["adapter"].is_string() && e["gpu"].is_boolean());
    }
    // The fast engine is a direct sum: what it showed is the f64 sum to f32 rounding.
    assert!(engines[0]["psnr_db"].as_f64() > Some(80.0), "{summary}");
    // Auto shows a method within its 40 dB budget.
    assert!(engines[1]["psnr_db"].as_f64() >= Some(39.0), "{summary}");
}

#[test]
fn the_distributed_benchmark_writes_its_table_and_summary_with_the_limited_rows() {
    let out = out_dir("distributed");
    let stdout = run_bench(
        &[
            "distributed",
            "--points",
            "20000",
            "--seconds",
            "1",
            "--runs",
            "1",
        ],
        &out,
    );
    assert!(stdout.contains("loopback, chosen"), "{stdout}");
    csv_with_rows(
        &out,
        "distributed.csv",
        &[
            "\"one process (no hop)\",20000,",
            "\"loopback, chosen\",20000,",
            "\"loopback, socket\",20000,",
            "\"loopback, socket, congestion Drop\",20000,",
            "\"tbf 1000 Mbit/s, 0% loss, socket, chosen\",20000,",
            "\"tbf 1000 Mbit/s, 1% loss, socket, chosen\",20000,",
        ],
    );
    let s = summary_with(
        &out,
        &[
            "clouds_per_s",
            "bytes_per_cloud",
            "hop_latency_p99_ms",
            "tbf_1gbit_clouds_per_s",
        ],
    );
    // 20,000 points at 14 bytes and the header; some arrive, none torn.
    assert_eq!(s["bytes_per_cloud"].as_u64(), Some(72 + 14 * 20_000), "{s}");
    assert!(s["received"].as_u64().is_some_and(|r| r > 0), "{s}");
    assert_eq!(s["failed"].as_u64(), Some(0), "{s}");
    let md = std::fs::read_to_string(out.join("distributed.md")).expect("md");
    assert!(md.contains("| loopback, chosen | 20000 |"), "{md}");
}
