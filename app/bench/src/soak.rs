//! `holorig bench soak`: the standard synthetic rig (8 cameras, 30 fps, real-time pacing)
//! through the whole live pipeline for a long time, sampled every second: resident memory,
//! every link's queue, items dropped and unaccounted, and end-to-end latency window by window.
//! The reference is the run's own first window after the warm-up: the last window's memory
//! and p99 latency are reported as ratios to it.

use crate::{Result, bail};
use holorig_config::Rig;
use holorig_core::slm::SlmOutput;
use holorig_core::step::Context;
use holorig_pipeline::metrics::HistogramSnapshot;
use holorig_pipeline::runtime::StageReport;
use holorig_pipeline::{PipelineReport, RunningPipeline};
use holorig_rig::{empty_scene_frames, pipeline_config, sim_grouping, slm_geometry};
use holorig_sim::{Pacing, RigConfig, SimRig};
use holorig_slm::NullOutput;
use serde_json::json;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Options of `holorig bench soak`.
pub struct Args {
    /// Output directory (soak.md, soak.csv, summary.json).
    pub out: PathBuf,
    /// Length of the run, seconds.
    pub duration_s: f64,
    /// Seconds at the start left out of the figures (pools and threads reach their size).
    pub warmup_s: f64,
    /// Length of one reported window, seconds.
    pub window_s: f64,
    /// Viewers (one null SLM output each).
    pub viewers: usize,
    /// Hologram size, pixels.
    pub hologram: (u32, u32),
    /// Point budget of the fused cloud.
    pub point_budget: usize,
    /// Seed of the synthetic rig.
    pub seed: u64,
    /// Frames each camera renders before the run and then plays in a loop at 30 fps (0: render
    /// every frame live, as fast as the machine can).
    pub loop_frames: usize,
    /// The progress watchdog's limit, seconds (0: off); dumps go into `out`.
    pub stage_stall_s: f64,
}

/// One sample of the running pipeline: only the figures the report needs (about 1 KiB), so
/// that the benchmark's own bookkeeping does not show as growing memory.
struct Sample {
    /// Seconds since the start.
    t_s: f64,
    /// Resident set size, bytes.
    rss_bytes: u64,
    /// The machine's 1-minute load average.
    load: f64,
    /// Captures delivered, all cameras.
    captures: u64,
    /// Capture sets fused.
    sets: u64,
    /// Holograms computed, all viewers.
    holograms: u64,
    /// Items dropped at every stage's input.
    dropped: u64,
    /// The fullest stage input right now.
    deepest_queue: usize,
    /// Largest |unaccounted| item count over the stages with an input.
    unaccounted: i64,
    /// Capture-to-SLM latency counts, every viewer.
    latency: HistogramSnapshot,
}

impl Sample {
    fn new(t_s: f64, rss_bytes: u64, load: f64, r: &PipelineReport) -> Self {
        Self {
            t_s,
            rss_bytes,
            load,
            captures: processed(r, is_camera),
            sets: processed(r, |s| s.name == "fuse"),
            holograms: r.holograms,
            dropped: r.stages.iter().map(|s| s.dropped).sum(),
            deepest_queue: r.stages.iter().map(|s| s.queued).max().unwrap_or(0),
            unaccounted: r
                .stages
                .iter()
                .filter(|s| !is_camera(s))
                .map(|s| unaccounted(s).abs())
                .max()
                .unwrap_or(0),
            latency: r.shown_latency(),
        }
    }
}

/// Resident memory of this process, bytes (Linux: `VmRSS` of /proc/self/status).
fn resident_bytes() -> Result<u64> {
    let status =
        std::fs::read_to_string("/proc/self/status").context("reading /proc/self/status")?;
    let line = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .context("/proc/self/status has no VmRSS line")?;
    let kib: u64 = line
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .with_context(|| format!("VmRSS {line:?} is not a number of kB"))?;
    Ok(kib * 1024)
}

/// The 1-minute load average (0 where /proc/loadavg cannot be read: it is context only).
fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0.0)
}

/// Least-squares slope of `y` over `x` (per unit of x); 0 with fewer than two distinct x.
fn slope(xs: &[f64], ys: &[f64]) -> f64 {
    let n = xs.len() as f64;
    if xs.len() < 2 {
        return 0.0;
    }
    let mx = xs.iter().sum::<f64>() / n;
    let my = ys.iter().sum::<f64>() / n;
    let sxx: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    let sxy: f64 = xs.iter().zip(ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    if sxx > 0.0 { sxy / sxx } else { 0.0 }
}

/// Items a stage received but neither processed, failed, dropped nor holds: 0 when nothing is
/// lost (one item may be inside `process` at the moment of the sample).
fn unaccounted(s: &StageReport) -> i64 {
    s.received as i64 - s.processed as i64 - s.errors as i64 - s.dropped as i64 - s.queued as i64
}

fn is_camera(s: &StageReport) -> bool {
    s.name.starts_with("camera-")
}

fn processed(r: &PipelineReport, pick: impl Fn(&StageReport) -> bool) -> u64 {
    r.stages
        .iter()
        .filter(|s| pick(s))
        .map(|s| s.processed)
        .sum()
}

/// One reported window.
struct Window {
    start_s: f64,
    end_s: f64,
    rss_mib: f64,
    load: f64,
    camera_fps: f64,
    sets_per_s: f64,
    holograms_per_s: f64,
    dropped: u64,
    deepest_queue: usize,
    p50_ms: f64,
    p99_ms: f64,
}

impl Window {
    /// The figures after the window's start and end, as the table shows them.
    fn cells(&self) -> [String; 9] {
        [
            format!("{:.1}", self.load),
            format!("{:.1}", self.rss_mib),
            format!("{:.1}", self.camera_fps),
            format!("{:.2}", self.sets_per_s),
            format!("{:.2}", self.holograms_per_s),
            self.dropped.to_string(),
            self.deepest_queue.to_string(),
            format!("{:.0}", self.p50_ms),
            format!("{:.0}", self.p99_ms),
        ]
    }
}

fn window(a: &Sample, b: &Sample, samples: &[Sample], cameras: usize) -> Window {
    let dt = (b.t_s - a.t_s).max(1e-9);
    let inside: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.t_s > a.t_s && s.t_s <= b.t_s)
        .collect();
    let lat = b.latency.since(&a.latency);
    Window {
        start_s: a.t_s,
        end_s: b.t_s,
        rss_mib: b.rss_bytes as f64 / (1024.0 * 1024.0),
        load: inside.iter().map(|s| s.load).sum::<f64>() / inside.len().max(1) as f64,
        camera_fps: (b.captures - a.captures) as f64 / dt / cameras.max(1) as f64,
        sets_per_s: (b.sets - a.sets) as f64 / dt,
        holograms_per_s: (b.holograms - a.holograms) as f64 / dt,
        dropped: b.dropped - a.dropped,
        deepest_queue: inside.iter().map(|s| s.deepest_queue).max().unwrap_or(0),
        p50_ms: lat.quantile_ms(0.5),
        p99_ms: lat.quantile_ms(0.99),
    }
}

pub fn run(args: &Args) -> Result<()> {
    let numbers_ok = [args.duration_s, args.warmup_s, args.window_s]
        .iter()
        .all(|v| v.is_finite() && *v > 0.0);
    if !numbers_ok || args.warmup_s + args.window_s > args.duration_s {
        bail!(
            "--duration-s {} must be a positive number of seconds of at least --warmup-s {} + \
             --window-s {} (both positive)",
            args.duration_s,
            args.warmup_s,
            args.window_s
        );
    }
    if args.viewers == 0 || args.hologram.0 == 0 || args.hologram.1 == 0 {
        bail!("--viewers and the hologram size must be at least 1");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;

    // The default rig file with the benchmark's hologram, point budget and viewers (spread
    // over 80 degrees in front of the rig, 1 m from its axis, at eye height).
    let mut text = format!(
        "[hologram]\nwidth = {}\nheight = {}\n[fusion]\npoint_budget = {}\n",
        args.hologram.0, args.hologram.1, args.point_budget
    );
    for k in 0..args.viewers {
        let a = (-40.0 + 80.0 * k as f64 / (args.viewers.max(2) - 1) as f64).to_radians();
        text += &format!(
            "[[viewers]]\nposition_m = [{:?}, {:?}, 1.0]\n[[slms]]\n",
            a.cos(),
            a.sin()
        );
    }
    let file = Rig::parse(&text, std::path::Path::new("bench soak"))
        .map_err(|e| crate::BenchError::Refused(format!("the soak's rig: {e}")))?;
    let rig = SimRig::standard(RigConfig {
        seed: args.seed,
        pacing: Pacing::RealTime,
        frame_limit: None,
        ..RigConfig::default()
    })
    .context("building the synthetic rig")?;
    let cameras = rig.cameras.len();
    let fps = rig.config.fps;
    let mut config = pipeline_config(&file, sim_grouping(&rig, args.loop_frames > 0));
    config.backgrounds = empty_scene_frames(&rig, file.fusion.background_frames);
    let geometry = slm_geometry(&file);
    let outputs: Vec<Box<dyn SlmOutput>> = (0..args.viewers)
        .map(|_| Box::new(NullOutput::new(geometry.clone())) as Box<dyn SlmOutput>)
        .collect();
    println!(
        "holorig bench soak: {cameras} synthetic cameras at {fps} fps, {} viewers, {}x{} \
         holograms, {:.0} s (warm-up {:.0} s, windows of {:.0} s)",
        args.viewers,
        args.hologram.0,
        args.hologram.1,
        args.duration_s,
        args.warmup_s,
        args.window_s
    );
    let sources = if args.loop_frames > 0 {
        rig.looped_sources(args.loop_frames)
    } else {
        rig.sources()
    };
    let pipeline = RunningPipeline::start(sources, &rig.extrinsics(), outputs, &config)?;
    let started = Instant::now();
    let mut samples: Vec<Sample> = Vec::with_capacity(args.duration_s as usize + 2);
    let mut pools_at_warmup = None;
    let mut next = 0.0;
    let bar = crate::progress_bar(args.duration_s as u64, "holorig bench soak: seconds");
    let mut stall = holorig_services::StallWatch::new(
        Duration::from_secs_f64(args.stage_stall_s.max(0.0)),
        Some(&args.out),
    );
    while started.elapsed().as_secs_f64() < args.duration_s {
        std::thread::sleep(Duration::from_millis(50));
        let t_s = started.elapsed().as_secs_f64();
        if t_s < next {
            continue;
        }
        next += 1.0;
        if pipeline.is_finished() {
            bail!("the pipeline ended after {t_s:.1} s; the synthetic cameras should run on");
        }
        if pools_at_warmup.is_none() && t_s >= args.warmup_s {
            let p = pipeline.pool_stats();
            pools_at_warmup = Some((p.captures_created, p.clouds_created, p.frames_created));
        }
        let report = pipeline.report();
        stall.tick(&report.stages);
        samples.push(Sample::new(t_s, resident_bytes()?, load_average(), &report));
        bar.set_position(t_s as u64);
        bar.set_message(holorig_rig::report::status_line(&report));
        // Without a terminal (no bar drawn) a line every 10 s says how it goes.
        if bar.is_hidden() && samples.len().is_multiple_of(10) {
            eprintln!(
                "  {t_s:5.0} s  {}",
                holorig_rig::report::status_line(&report)
            );
        }
    }
    bar.finish_and_clear();
    stall.finish();
    let p = pipeline.pool_stats();
    let pools_at_end = (p.captures_created, p.clouds_created, p.frames_created);
    let final_report = pipeline.stop()?;
    let pools_at_warmup = pools_at_warmup.unwrap_or(pools_at_end);

    // Windows from the end of the warm-up on.
    let steady: Vec<&Sample> = samples.iter().filter(|s| s.t_s >= args.warmup_s).collect();
    let Some(first) = steady.first() else {
        bail!("no sample after the warm-up");
    };
    let mut windows = Vec::new();
    let mut a = *first;
    for s in &steady {
        if s.t_s - a.t_s >= args.window_s - 0.5 {
            windows.push(window(a, s, &samples, cameras));
            a = s;
        }
    }
    if windows.is_empty() {
        bail!("the run after the warm-up is shorter than one window");
    }
    let xs: Vec<f64> = steady.iter().map(|s| s.t_s / 60.0).collect();
    let ys: Vec<f64> = steady
        .iter()
        .map(|s| s.rss_bytes as f64 / (1024.0 * 1024.0))
        .collect();
    let rss_slope = slope(&xs, &ys);
    let rss_start = ys[0];
    let rss_end = ys[ys.len() - 1];
    let rss_max = ys.iter().copied().fold(f64::MIN, f64::max);
    // Buffers reach their high-water marks in steps early on (pages first touched, scratch
    // grown for a larger set), so the second half shows whether memory is still climbing.
    let rss_half = ys[ys.len() / 2];
    let rss_growth_second_half = rss_end - rss_half;
    let (w0, wn) = (&windows[0], &windows[windows.len() - 1]);
    let worst_unaccounted = samples.iter().map(|s| s.unaccounted).max().unwrap_or(0);
    // After the stop every thread is joined: every item received is accounted for exactly.
    let unaccounted_at_end: i64 = final_report
        .stages
        .iter()
        .filter(|st| !is_camera(st))
        .map(|st| unaccounted(st).abs())
        .sum();
    let over_capacity: Vec<String> = final_report
        .stages
        .iter()
        .filter(|s| s.queue_max.0 > s.queue_max.1 && !is_camera(s))
        .map(|s| format!("{} {}/{}", s.name, s.queue_max.0, s.queue_max.1))
        .collect();
    let total_dropped: u64 = final_report.stages.iter().map(|s| s.dropped).sum();

    let mut md = String::new();
    writeln!(
        md,
        "# Soak: {cameras} synthetic cameras at {fps} fps, {} viewers, {}x{} holograms, {:.0} s\n",
        args.viewers, args.hologram.0, args.hologram.1, args.duration_s
    )?;
    writeln!(
        md,
        "Warm-up {:.0} s left out; windows of {:.0} s. Latency is capture to SLM output (all \
         viewers). The reference is the first window. Load is the machine's 1-minute load \
         average (2 cores; other work on a shared machine shows in it).\n",
        args.warmup_s, args.window_s
    )?;
    writeln!(
        md,
        "| window (s) | load | RSS MiB | camera fps | sets/s | holograms/s | dropped | deepest queue | p50 ms | p99 ms |"
    )?;
    writeln!(md, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")?;
    let mut csv = String::from(
        "start_s,end_s,load,rss_mib,camera_fps,sets_per_s,holograms_per_s,dropped,deepest_queue,p50_ms,p99_ms\n",
    );
    for w in &windows {
        let cells = w.cells();
        writeln!(
            md,
            "| {:.0}-{:.0} | {} |",
            w.start_s,
            w.end_s,
            cells.join(" | ")
        )?;
        writeln!(csv, "{:.1},{:.1},{}", w.start_s, w.end_s, cells.join(","))?;
    }
    writeln!(md)?;
    writeln!(
        md,
        "- resident memory: {rss_start:.1} MiB after the warm-up, {rss_end:.1} MiB at the end \
         (ratio {:.3}), at most {rss_max:.1} MiB; least-squares slope {rss_slope:+.2} MiB/min; \
         {rss_growth_second_half:+.1} MiB over the second half of the run",
        rss_end / rss_start
    )?;
    writeln!(
        md,
        "- p99 latency: first window {:.0} ms, last {:.0} ms (ratio {:.2}); worst window {:.0} ms",
        w0.p99_ms,
        wn.p99_ms,
        wn.p99_ms / w0.p99_ms.max(1e-9),
        windows.iter().map(|w| w.p99_ms).fold(0.0, f64::max)
    )?;
    writeln!(
        md,
        "- buffers made by the pools: {pools_at_warmup:?} (captures, clouds, frames) at the end \
         of the warm-up, {pools_at_end:?} at the end"
    )?;
    writeln!(
        md,
        "- queues: deepest fill within capacity on every link{}; {total_dropped} items dropped \
         (newest wins); {unaccounted_at_end} item(s) unaccounted after the stop, at most \
         {worst_unaccounted} in any sample while running (items inside a stage, or counted \
         between two reads)",
        if over_capacity.is_empty() {
            String::new()
        } else {
            format!(" EXCEPT {}", over_capacity.join(", "))
        }
    )?;
    let stalls: Vec<String> = stall
        .counts()
        .iter()
        .zip(&final_report.stages)
        .filter(|(n, _)| **n > 0)
        .map(|(n, s)| format!("{} {n}", s.name))
        .collect();
    writeln!(
        md,
        "- progress watchdog (a stage with work finishing nothing for {} s): {}",
        args.stage_stall_s,
        if stalls.is_empty() {
            "no stall".to_string()
        } else {
            format!(
                "stalls: {}; thread dumps: {}",
                stalls.join(", "),
                stall
                    .dumps()
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    )?;
    print!("{md}");
    holorig_rig::report::print_table(&final_report);
    let summary = json!({
        "duration_s": args.duration_s,
        "warmup_s": args.warmup_s,
        "window_s": args.window_s,
        "cameras": cameras,
        "fps": fps,
        "viewers": args.viewers,
        "hologram": [args.hologram.0, args.hologram.1],
        "samples": samples.len(),
        "windows": windows.len(),
        "rss_start_mib": rss_start,
        "rss_end_mib": rss_end,
        "rss_max_mib": rss_max,
        "rss_end_over_start": rss_end / rss_start,
        "rss_slope_mib_per_min": rss_slope,
        "rss_growth_second_half_mib": rss_growth_second_half,
        "p99_ms_first_window": w0.p99_ms,
        "p99_ms_last_window": wn.p99_ms,
        "p99_ms_worst_window": windows.iter().map(|w| w.p99_ms).fold(0.0, f64::max),
        "p99_last_over_first": wn.p99_ms / w0.p99_ms.max(1e-9),
        "camera_fps_mean": windows.iter().map(|w| w.camera_fps).sum::<f64>() / windows.len() as f64,
        "sets_per_s_mean": windows.iter().map(|w| w.sets_per_s).sum::<f64>() / windows.len() as f64,
        "holograms": final_report.holograms,
        "dropped": total_dropped,
        "deepest_queue": windows.iter().map(|w| w.deepest_queue).max(),
        "queues_over_capacity": over_capacity,
        "worst_unaccounted_items": worst_unaccounted,
        "unaccounted_items_at_end": unaccounted_at_end,
        "pools_at_warmup": [pools_at_warmup.0, pools_at_warmup.1, pools_at_warmup.2],
        "pools_at_end": [pools_at_end.0, pools_at_end.1, pools_at_end.2],
        "stage_stall_s": args.stage_stall_s,
        "stalls": stall.counts().iter().sum::<u64>(),
        "stall_dumps": stall.dumps().iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
    });
    crate::write_outputs(
        &args.out,
        &[
            ("soak.md", md),
            ("soak.csv", csv),
            (
                "summary.json",
                serde_json::to_string_pretty(&summary)? + "\n",
            ),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_line_and_of_noise() {
        let xs: Vec<f64> = (0..10).map(f64::from).collect();
        let ys: Vec<f64> = xs.iter().map(|x| 3.0 * x + 1.0).collect();
        assert!((slope(&xs, &ys) - 3.0).abs() < 1e-12);
        let flat: Vec<f64> = xs
            .iter()
            .map(|x| {
                if (*x as u32).is_multiple_of(2) {
                    5.0
                } else {
                    6.0
                }
            })
            .collect();
        assert!(slope(&xs, &flat).abs() < 0.1);
        assert_eq!(slope(&[1.0], &[2.0]), 0.0);
    }

    #[test]
    fn resident_memory_is_read() {
        let rss = resident_bytes().expect("VmRSS");
        assert!(rss > 1 << 20, "{rss} bytes");
    }
}
