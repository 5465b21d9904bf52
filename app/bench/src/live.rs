//! `holorig bench run`: a rig file's (by default the shipped one's) whole live pipeline (its synthetic cameras made
//! endless, its null SLM outputs), once per CGH engine, side by side: holograms per second per
//! viewer, capture-to-SLM latency p50/p99 and items dropped after a warm-up, and the error of
//! what was shown - the PSNR of the method each engine showed against the f64 sum's
//! reconstruction on the run's last fused cloud, measured as `method = "auto"` measures it
//! (six random crops, every wavelength; an independent reference: the f64 direct sum). The
//! reference row is the fast CPU engine, in the same run: rates are also given as ratios to it.

use crate::{Result, bail};
use holorig_cgh::{EngineFactory, Method, Wave, measured_psnr_db};
use holorig_config::Rig;
use holorig_core::step::Context;
use holorig_pipeline::metrics::HistogramSnapshot;
use holorig_pipeline::viewer::HologramWorker;
use holorig_pipeline::{PipelineReport, RunningPipeline};
use serde_json::json;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Options of `holorig bench run`.
pub struct Args {
    /// Output directory (run.md, run.csv, summary.json).
    pub out: PathBuf,
    /// Seconds each engine runs, warm-up included.
    pub duration_s: f64,
    /// Seconds at the start of each run left out of the figures.
    pub warmup_s: f64,
    /// The engines, each `METHOD` or `gpu-METHOD` (`fast`, `auto`, `wrp`, ...); the first should
    /// be `fast`, the reference.
    pub engines: Vec<String>,
    /// The hologram's size, pixels (none: the rig file's).
    pub hologram: Option<(u32, u32)>,
    /// The rig file (none: the shipped one).
    pub config: Option<PathBuf>,
    /// Runs per engine, taken in turn (engine after engine, then again): the medians are
    /// reported.
    pub runs: usize,
}

/// One engine's run.
struct Row {
    name: String,
    method: Method,
    gpu: bool,
    device: String,
    /// What it showed at the end (auto: its choice).
    shown: String,
    holograms_per_s_per_viewer: f64,
    latency_p50_ms: f64,
    latency_p99_ms: f64,
    dropped: u64,
    psnr_db: f64,
}

/// `fast`, `gpu-wrp`, ...: the method, on the GPU or not.
fn parse_engine(name: &str) -> Result<(Method, bool)> {
    let (gpu, method) = match name.strip_prefix("gpu-") {
        Some(m) => (true, m),
        None => (false, name),
    };
    match method.parse::<Method>() {
        Ok(m) => Ok((m, gpu)),
        Err(e) => bail!("--engines: {name:?}: {e} (a GPU engine: gpu-METHOD)"),
    }
}

/// Holograms, display latency counts and drops so far.
fn sample(r: &PipelineReport) -> (u64, HistogramSnapshot, u64) {
    (
        r.holograms,
        r.shown_latency(),
        r.stages.iter().map(|s| s.dropped).sum(),
    )
}

/// One engine through the rig for `args.duration_s`.
fn run_one(args: &Args, base: &Rig, name: &str) -> Result<Row> {
    let (method, gpu) = parse_engine(name)?;
    let mut rig = base.clone();
    rig.cgh.method = method;
    rig.cgh.gpu = gpu;
    rig.source.sim.frames = 0;
    if let Some((w, h)) = args.hologram {
        rig.hologram.width = w;
        rig.hologram.height = h;
    }
    let mut prepared = holorig_rig::prepare(&rig)?;
    let device = prepared.config.engines.device();
    let (outputs, _) = holorig_rig::slm_sinks(&rig, &prepared, false)?;
    let viewers = prepared.config.viewers.len().max(1);
    let sources = std::mem::take(&mut prepared.sources);
    let pipeline =
        RunningPipeline::start(sources, &prepared.extrinsics, outputs, &prepared.config)?;
    let started = Instant::now();
    let mut at_warmup = None;
    while started.elapsed().as_secs_f64() < args.duration_s {
        std::thread::sleep(Duration::from_millis(100));
        if pipeline.is_finished() {
            bail!("{name}: the pipeline ended early; the synthetic cameras should run on");
        }
        if at_warmup.is_none() && started.elapsed().as_secs_f64() >= args.warmup_s {
            at_warmup = Some((Instant::now(), sample(&pipeline.report())));
        }
    }
    let end = pipeline.report();
    let ended = Instant::now();
    let cloud = pipeline.latest_cloud();
    // Wait for the holograms in flight (a 1080p one on lavapipe takes tens of seconds): a
    // thread left running would take the next engine's CPU.
    let mut pipeline = pipeline;
    pipeline.set_stop_deadline(Duration::from_secs(300));
    pipeline.stop()?;
    let Some((t0, (h0, lat0, d0))) = at_warmup else {
        bail!("{name}: the run ended before its warm-up did");
    };
    let (h1, lat1, d1) = sample(&end);
    let dt = ended.duration_since(t0).as_secs_f64().max(1e-9);
    let latency = lat1.since(&lat0);
    // What viewer 0 showed: auto's choice, else the method itself.
    let shown = match end.auto.first().copied().flatten() {
        Some(c) => c.settings,
        None => prepared.config.hologram.engine,
    };
    // Nothing shown, nothing to judge (NaN: "-" in the table, null in the summary).
    let psnr_db = match &cloud {
        _ if h1 == 0 => f64::NAN,
        Some(cloud) => shown_psnr(&prepared.config, &*prepared.config.engines, cloud, &shown)?,
        None => bail!("{name}: no fused cloud to judge the holograms on"),
    };
    Ok(Row {
        name: name.to_string(),
        method,
        gpu,
        device,
        shown: shown.to_string(),
        holograms_per_s_per_viewer: (h1 - h0) as f64 / dt / viewers as f64,
        latency_p50_ms: latency.quantile_ms(0.5),
        latency_p99_ms: latency.quantile_ms(0.99),
        dropped: d1 - d0,
        psnr_db,
    })
}

/// The PSNR of `shown` on viewer 0's points of `cloud`, dB (as `auto` measures it).
fn shown_psnr(
    config: &holorig_pipeline::PipelineConfig,
    engines: &dyn EngineFactory,
    cloud: &holorig_pipeline::fuse::FusedCloud,
    shown: &holorig_cgh::EngineSettings,
) -> Result<f64> {
    let Some(viewer) = config.viewers.first() else {
        bail!("the rig has no viewer");
    };
    // The viewer stage's own mapping and culls, to get the points it computed.
    let mut worker =
        HologramWorker::new(viewer.clone(), config.hologram.clone(), cloud.cloud.len())
            .map_err(crate::BenchError::Refused)?;
    let mut frame = holorig_core::slm::SlmFrame::default();
    worker.render(cloud, 0, &mut frame)?;
    let waves: Vec<Wave<'_>> = config
        .hologram
        .wavelengths_m
        .iter()
        .zip(worker.points())
        .map(|(&wavelength_m, points)| Wave {
            wavelength_m,
            points,
        })
        .collect();
    Ok(measured_psnr_db(
        shown,
        engines,
        &config.hologram.geometry,
        &waves,
        PSNR_CROPS,
        7,
    )?)
}

/// The median of each figure over an engine's runs (the last run's `shown` and device).
fn median_row(mut runs: Vec<Row>) -> Row {
    let median = |runs: &[Row], f: fn(&Row) -> f64| crate::median(runs.iter().map(f).collect());
    let hps = median(&runs, |r| r.holograms_per_s_per_viewer);
    let p50 = median(&runs, |r| r.latency_p50_ms);
    let p99 = median(&runs, |r| r.latency_p99_ms);
    let dropped = median(&runs, |r| r.dropped as f64) as u64;
    let psnr = median(&runs, |r| r.psnr_db);
    let Some(mut row) = runs.pop() else {
        unreachable!("every engine runs at least once")
    };
    row.holograms_per_s_per_viewer = hps;
    row.latency_p50_ms = p50;
    row.latency_p99_ms = p99;
    row.dropped = dropped;
    row.psnr_db = psnr;
    row
}

/// The rig file's name for the reports.
fn rig_name(args: &Args) -> String {
    match &args.config {
        Some(p) => p.display().to_string(),
        None => "the shipped rig file".into(),
    }
}

/// Crops the error of what was shown is measured on, per wavelength.
const PSNR_CROPS: usize = 6;

pub fn run(args: &Args) -> Result<()> {
    let ok = [args.duration_s, args.warmup_s]
        .iter()
        .all(|v| v.is_finite() && *v > 0.0);
    if !ok || args.warmup_s >= args.duration_s {
        bail!(
            "--duration-s {} must be a positive number of seconds longer than --warmup-s {}",
            args.duration_s,
            args.warmup_s
        );
    }
    if args.engines.is_empty() {
        bail!("--engines: at least one engine");
    }
    for e in &args.engines {
        parse_engine(e)?;
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let base = holorig_rig::load(args.config.as_deref())?;
    let (w, h) = args
        .hologram
        .unwrap_or((base.hologram.width, base.hologram.height));
    println!(
        "holorig bench run: {} ({} viewers, {w}x{h} holograms, {} wavelengths), \
         {:.0} s per engine ({:.0} s warm-up): {}",
        rig_name(args),
        base.viewers.len(),
        base.hologram.wavelengths_m.len(),
        args.duration_s,
        args.warmup_s,
        args.engines.join(", ")
    );
    let runs = args.runs.max(1);
    let bar = crate::progress_bar(
        (args.engines.len() * runs) as u64,
        "holorig bench run: engine runs",
    );
    let mut all: Vec<Vec<Row>> = args.engines.iter().map(|_| Vec::new()).collect();
    for _ in 0..runs {
        for (e, done) in args.engines.iter().zip(&mut all) {
            bar.set_message(e.clone());
            let row = run_one(args, &base, e)?;
            // A line per run where no bar is drawn (a pipe, a log).
            if bar.is_hidden() {
                println!(
                    "{e}: {:.3} holograms/s per viewer, latency p50 {:.0} ms",
                    row.holograms_per_s_per_viewer, row.latency_p50_ms
                );
            }
            done.push(row);
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let rows: Vec<Row> = all.into_iter().map(median_row).collect();
    let reference = rows
        .iter()
        .find(|r| r.method == Method::Fast && !r.gpu)
        .map(|r| r.holograms_per_s_per_viewer);
    let ratio = |r: &Row| reference.map(|f| r.holograms_per_s_per_viewer / f.max(1e-12));
    let mut md = String::new();
    writeln!(
        md,
        "# The live pipeline per CGH engine: {}, {w}x{h} holograms\n\n\
         {:.0} s per engine run, the first {:.0} s left out; medians over {runs} runs per \
         engine, taken in turn. Latency: capture to SLM output, all \
         viewers. PSNR: what viewer 0 was shown at the end (auto: its choice) against the f64 \
         sum's reconstruction on the last fused cloud, {PSNR_CROPS} random crops per \
         wavelength, the worst wavelength. Ratio: holograms per second against the fast CPU \
         engine's in this run. GPU rows ran on the adapter named (Mesa's lavapipe is the CPU).\n",
        rig_name(args),
        args.duration_s,
        args.warmup_s
    )?;
    writeln!(
        md,
        "| engine | on | shown | holograms/s per viewer | ratio to fast | latency p50 ms | p99 ms | dropped | PSNR dB |"
    )?;
    writeln!(md, "|---|---|---|---:|---:|---:|---:|---:|---:|")?;
    let mut csv = String::from(
        "engine,method,gpu,device,shown,holograms_per_s_per_viewer,ratio_to_fast,latency_p50_ms,latency_p99_ms,dropped,psnr_db\n",
    );
    for r in &rows {
        let ratio = ratio(r).map_or("-".into(), |x| format!("{x:.2}"));
        // The figures once, as both the table and the CSV show them.
        let psnr = if r.psnr_db.is_nan() {
            "-".into()
        } else {
            format!("{:.1}", r.psnr_db)
        };
        let figures = format!(
            "{:.3}|{ratio}|{:.0}|{:.0}|{}|{psnr}",
            r.holograms_per_s_per_viewer, r.latency_p50_ms, r.latency_p99_ms, r.dropped
        );
        writeln!(
            md,
            "| {} | {} | {} | {} |",
            r.name,
            r.device,
            r.shown,
            figures.replace('|', " | ")
        )?;
        writeln!(
            csv,
            "{},{},{},{:?},{:?},{}",
            r.name,
            r.method,
            r.gpu,
            r.device,
            r.shown,
            figures.replace('|', ",")
        )?;
    }
    print!("{md}");
    let engines: Vec<serde_json::Value> = rows
        .iter()
        .map(|r| {
            json!({
                "engine": r.name,
                "method": r.method.name(),
                "gpu": r.gpu,
                "adapter": r.device,
                "shown": r.shown,
                "holograms_per_s_per_viewer": r.holograms_per_s_per_viewer,
                "ratio_to_fast": ratio(r),
                "latency_p50_ms": r.latency_p50_ms,
                "latency_p99_ms": r.latency_p99_ms,
                "dropped": r.dropped,
                // Not measured (nothing shown) or infinite (an exact match): null.
                "psnr_db": r.psnr_db.is_finite().then_some(r.psnr_db),
            })
        })
        .collect();
    let summary = json!({
        "rig": rig_name(args),
        "duration_s": args.duration_s,
        "warmup_s": args.warmup_s,
        "runs": runs,
        "hologram": [w, h],
        "viewers": base.viewers.len(),
        "engines": engines,
    });
    crate::write_outputs(
        &args.out,
        &[
            ("run.md", md),
            ("run.csv", csv),
            ("summary.json", serde_json::to_string_pretty(&summary)?),
        ],
    )
}
