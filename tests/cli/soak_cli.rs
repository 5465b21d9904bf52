//! The short soak (`holorig bench soak`, the 10-minute run's 26-second form): eight looped
//! synthetic cameras at 30 fps through the whole pipeline; resident memory stays flat once the
//! pools are warm, no queue outgrows its capacity, no item goes missing, and the capture-to-SLM
//! p99 latency does not climb.

use std::process::Command;

#[test]
fn a_short_soak_stays_flat() {
    let out = crate::common::scratch("soak");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args(["bench", "soak", "--duration-s", "26", "--warmup-s", "10"])
        .args(["--window-s", "8", "--viewers", "2", "--hologram", "256x144"])
        .args(["--loop-frames", "4"])
        .arg("--out")
        .arg(out.path())
        .output()
        .expect("run holorig");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let s: serde_json::Value = serde_json::from_str(&text).expect("json");
    let num = |k: &str| {
        s[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {text}"))
    };
    let table = std::fs::read_to_string(out.join("soak.md")).expect("soak.md");
    assert!(table.contains("| window (s) |"), "{table}");
    assert_eq!(num("windows"), 2.0, "{text}");

    // The cameras ran at their rate and the pipeline kept working all along.
    assert!(num("camera_fps_mean") > 20.0, "{text}");
    assert!(num("sets_per_s_mean") > 0.1, "{text}");
    assert!(num("holograms") > 10.0, "{text}");
    // Memory: no buffer made after the warm-up, and resident memory flat (a leak of one
    // capture per fused set, the smallest per-frame leak, would add tens of MiB a minute).
    assert_eq!(s["pools_at_warmup"], s["pools_at_end"], "{text}");
    assert!(num("rss_end_over_start") < 1.05, "{text}");
    assert!(num("rss_slope_mib_per_min") < 24.0, "{text}");
    assert!(num("rss_growth_second_half_mib") < 32.0, "{text}");
    // Queues: bounded, and every item a stage received was processed, failed, dropped or is
    // still queued once the pipeline stopped (nothing lost between stages).
    assert_eq!(s["queues_over_capacity"], serde_json::json!([]), "{text}");
    assert_eq!(num("unaccounted_items_at_end"), 0.0, "{text}");
    // Latency: the last window's p99 not far above the first's (a growing queue would make it
    // climb window by window).
    assert!(num("p99_last_over_first") < 3.0, "{text}");
}
