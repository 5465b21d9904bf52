//! What a run reports to its operator: the status line, the faults in a few words, the
//! closing per-stage table, and the progress bar of every long job.

use holorig_pipeline::PipelineReport;
use std::fmt::Write as _;

/// Capture sets fused so far.
pub fn fused_sets(r: &PipelineReport) -> u64 {
    // A CGH host of a split rig has no fusion: its clouds are the ones it received.
    r.stages
        .iter()
        .find(|s| s.name == "fuse" || s.name == "receive")
        .map_or(0, |s| s.processed)
}

/// One line of progress: time, captures, sets fused, holograms, drops.
pub fn status_line(r: &PipelineReport) -> String {
    let sets = fused_sets(r);
    let captured: u64 = r
        .stages
        .iter()
        .filter(|s| s.name.starts_with("camera-"))
        .map(|s| s.processed)
        .sum();
    let dropped: u64 = r.stages.iter().map(|s| s.dropped).sum();
    let mut line = format!(
        "{:5.1} s  captures {captured:4}  capture sets fused {sets:3}  holograms {:3}  dropped {dropped:4}",
        r.elapsed_s, r.holograms
    );
    let auto = auto_summary(r);
    if !auto.is_empty() {
        line += "  auto: ";
        line += &auto;
    }
    // Kept fields: the share of planes that cost nothing or only their changes.
    let u = &r.field_updates;
    let planes = u.unchanged + u.incremental + u.full + u.standby;
    if u.unchanged + u.incremental + u.standby > 0 {
        let pct = |n: u64| 100.0 * n as f64 / planes.max(1) as f64;
        let _ = write!(
            line,
            "  fields: {:.0}% unchanged, {:.0}% incremental, {:.0}% standby",
            pct(u.unchanged),
            pct(u.incremental),
            pct(u.standby)
        );
    }
    if let Some(l) = &r.link {
        line += "  ";
        line += &link_summary(l);
    }
    // Faults only when there are any, so a healthy rig's line stays short.
    let faults = fault_summary(r);
    if !faults.is_empty() {
        line += "  faults: ";
        line += &faults;
    }
    line
}

/// A split rig's link in a few words: clouds, megabytes, the hosts lost now.
pub fn link_summary(l: &holorig_pipeline::remote::LinkReport) -> String {
    let mut line = format!(
        "link {}: {} clouds, {:.1} MB, {} replaced, {} failed",
        l.host,
        l.clouds,
        l.bytes as f64 * 1e-6,
        l.replaced,
        l.failed
    );
    if l.holograms_relayed > 0 {
        let _ = write!(
            line,
            ", {} holograms shown for other hosts",
            l.holograms_relayed
        );
    }
    let lost: Vec<String> = l
        .peers
        .iter()
        .filter(|p| !p.up)
        .map(|p| match p.down_for_s {
            Some(s) => format!("{} ({s:.1} s)", p.host),
            None => p.host.clone(),
        })
        .collect();
    if !lost.is_empty() {
        let _ = write!(line, "; HOSTS LOST: {}", lost.join(", "));
        if l.clouds > 0 && l.peers.iter().all(|p| !p.up) {
            line += " - showing the last hologram";
        }
    }
    line
}

/// With `method = "auto"`: each viewer's choice, its measured PSNR and time
/// (`v0 wrp (nyquist zone, WRP 2.00 mm) 44.1 dB 120 ms; v1 ...`), empty otherwise. A choice
/// that misses the budget (none met it) is marked `below budget`.
pub fn auto_summary(r: &PipelineReport) -> String {
    r.auto
        .iter()
        .enumerate()
        .filter_map(|(k, a)| {
            let a = a.as_ref()?;
            let below = if a.within_budget { "" } else { " below budget" };
            Some(format!(
                "v{k} {} {:.1} dB {:.0} ms{below}",
                a.settings,
                a.psnr_db,
                a.seconds * 1e3
            ))
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// The faults of a report in a few words (`camera 1: 3 errors 2 stalls; display-0: 1 panic`),
/// empty when none occurred.
pub fn fault_summary(r: &PipelineReport) -> String {
    let mut parts = Vec::new();
    for (k, c) in r.cameras.iter().enumerate() {
        let counts = [
            (c.errors, "errors"),
            (c.timeouts, "timeouts"),
            (c.rejected, "rejected"),
            (c.stalls, "stalls"),
            (c.restarts, "restarts"),
        ];
        let said: Vec<String> = counts
            .iter()
            .filter(|(n, _)| *n > 0)
            .map(|(n, what)| format!("{n} {what}"))
            .collect();
        if !said.is_empty() {
            parts.push(format!("camera {k}: {}", said.join(" ")));
        }
    }
    for s in r.stages.iter().filter(|s| s.panics > 0) {
        parts.push(format!("{}: {} panics", s.name, s.panics));
    }
    if !r.stuck_threads.is_empty() {
        parts.push(format!("stuck at stop: {}", r.stuck_threads.join(", ")));
    }
    parts.join("; ")
}

/// The per-stage table of a report, on stdout.
pub fn print_table(r: &PipelineReport) {
    println!();
    println!(
        "{:<12} {:>9} {:>8} {:>9} {:>7} {:>10} {:>10} {:>11} {:>11} {:>7}",
        "stage",
        "processed",
        "dropped",
        "discarded",
        "errors",
        "p50 ms",
        "p99 ms",
        "lat p50 ms",
        "lat p99 ms",
        "queue"
    );
    for s in &r.stages {
        println!(
            "{:<12} {:>9} {:>8} {:>9} {:>7} {:>10.2} {:>10.2} {:>11.1} {:>11.1} {:>4}/{}",
            s.name,
            s.processed,
            s.dropped,
            s.discarded,
            s.errors,
            s.process_ms.0,
            s.process_ms.1,
            s.latency_ms.0,
            s.latency_ms.1,
            s.queue_max.0,
            s.queue_max.1
        );
        if let Some(e) = &s.last_error {
            println!("             last error: {e}");
        }
    }
    let faults = fault_summary(r);
    if !faults.is_empty() {
        println!("faults: {faults}");
    }
    let g = &r.grouping;
    println!(
        "capture sets: {} complete, {} incomplete emitted, {} incomplete dropped, {} late frames{}{}",
        g.complete,
        g.incomplete_emitted,
        g.incomplete_dropped,
        g.late,
        match g.resynced {
            0 => String::new(),
            n => format!(", {n} camera clocks resynced"),
        },
        match g.resumed {
            0 => String::new(),
            n => format!(", {n} times resumed after the grouper was held up"),
        }
    );
    let rate = if r.cgh_busy_s > 0.0 {
        r.point_pixels as f64 / r.cgh_busy_s
    } else {
        0.0
    };
    let share = |n: u64| 100.0 * n as f64 / (r.viewer_points_in.max(1)) as f64;
    println!(
        "CGH: {} holograms, {:.3e} point-pixels, {:.2e} point-pixels/s per busy stage, culled {:.1}% of points as back faces and {:.1}% as hidden",
        r.holograms,
        r.point_pixels as f64,
        rate,
        share(r.culled_backface),
        share(r.culled_occlusion)
    );
    let auto = auto_summary(r);
    if !auto.is_empty() {
        println!("CGH auto: {auto}");
    }
    let fields = fields_summary(r);
    if !fields.is_empty() {
        println!("CGH fields: {fields}");
    }
    if let Some(l) = &r.link {
        println!("{}", link_summary(l));
        for p in &l.peers {
            println!(
                "  host {}: {}, lost {} times",
                p.host,
                if p.up { "up" } else { "away" },
                p.losses
            );
        }
    }
}

/// What the kept fields did (`incremental`), or empty when no field was kept.
fn fields_summary(r: &PipelineReport) -> String {
    let u = &r.field_updates;
    if u.unchanged + u.incremental + u.standby == 0 && r.incremental_drift_psnr_db.is_none() {
        return String::new();
    }
    let mut line = format!(
        "{} unchanged, {} updated incrementally, {} recomputed, {} recomputed on standby (the scene changing everywhere); the diffs held {} points added and {} removed",
        u.unchanged, u.incremental, u.full, u.standby, u.points_added, u.points_removed
    );
    if let Some(db) = r.incremental_drift_psnr_db {
        let _ = write!(line, "; least drift measured {db:.0} dB");
    }
    line
}

/// A progress bar of `len` steps on stderr, `what` before it: drawn on a terminal only (a
/// pipe or a log gets the job's own lines, unchanged).
pub fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    let template =
        format!("{what} [{{bar:30}}] {{pos}}/{{len}} {{msg}} ({{elapsed}}, {{eta}} left)");
    if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}
