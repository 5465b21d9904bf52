//! `holorig bench cgh` end to end on a tiny case: it prints and saves its table, summary and plot.

use std::process::Command;

#[test]
fn the_cgh_benchmark_writes_its_table_summary_and_plot() {
    let out = std::env::temp_dir().join(format!("holorig-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args([
            "bench",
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
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("run holorig");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let csv = std::fs::read_to_string(out.join("cgh.csv")).expect("csv");
    assert!(
        csv.lines()
            .next()
            .is_some_and(|h| h.starts_with("method,skip,points"))
    );
    for method in [
        "fast,none",
        "gemm,none",
        "reference,none",
        "fast,backface",
        "fast,amplitude",
    ] {
        assert!(
            csv.lines().any(|l| l.starts_with(method)),
            "row {method}:\n{csv}"
        );
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    for key in [
        "fast_point_pixels_per_s",
        "gemm_point_pixels_per_s",
        "fast_rel_l2_error",
    ] {
        assert!(
            summary[key]
                .as_f64()
                .is_some_and(|v| v.is_finite() && v >= 0.0),
            "{key}: {summary}"
        );
    }
    assert!(
        summary["fast_rel_l2_error"]
            .as_f64()
            .is_some_and(|e| e < 1e-4),
        "{summary}"
    );
    let png = std::fs::read(out.join("cgh_time_vs_error.png")).expect("plot");
    assert_eq!(&png[1..4], b"PNG");
    assert!(stdout.contains("| method |"), "the table is printed");
    let _ = std::fs::remove_dir_all(&out);
}
