//! `holorig bench cgh`: every CGH method (and every skip) on the standard workloads, timed
//! against its error in the same run, with this machine's complex GEMM rate for scale.

use crate::Result;
use crate::plot::{Curve, plot_time_vs_error};
use crate::workload;
use holorig_cgh::{
    ALayout, CghPoint, Complex32, Complex64, FresnelCgh, GemmCgh, HologramGeometry, LayerCgh,
    LayerParams, Model, OcclusionCull, Reconstructor, WrpCgh, WrpParams, Zone, matmul,
    reference_at, reference_field,
};
use holorig_cgh_gpu::{Gpu, GpuCgh, GpuWrp, measure_f32_flops};
use holorig_core::rng::Rng;
use holorig_core::step::Context;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// Options of `holorig bench cgh`.
pub struct Args {
    pub out: PathBuf,
    pub points: Vec<usize>,
    pub geometries: Vec<HologramGeometry>,
    pub budget_s: f64,
    pub runs: usize,
    pub wavelength_m: f64,
    pub distance_m: f64,
    /// Also run the GPU methods (holorig-cgh-gpu) on the adapter `HOLORIG_GPU_ADAPTER` names.
    pub gpu: bool,
}

/// Viewers and colours of the batched GPU row.
const GPU_VIEWS: usize = 3;
const GPU_COLOURS: usize = 3;

/// The GPU, its CGH and its WRP, for the GPU rows.
struct GpuBench {
    adapter: String,
    cgh: GpuCgh,
    wrp: GpuWrp,
}

/// The standard geometries: a PLUTO-class and a GAEA-class SLM.
pub fn standard_geometries() -> Vec<HologramGeometry> {
    vec![
        HologramGeometry {
            width: 1920,
            height: 1080,
            pitch_m: 8e-6,
        },
        HologramGeometry {
            width: 3840,
            height: 2160,
            pitch_m: 3.74e-6,
        },
    ]
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Method {
    Fast,
    Gemm,
    Reference,
    /// Wavefront recording plane at this distance (metres) in front of the nearest point.
    Wrp(f64),
    /// Layer-based angular spectrum with this many layers.
    Layers(usize),
    /// The fast exact method on the GPU, one hologram per dispatch.
    GpuFast,
    /// The same, 3 viewers x 3 colours in one dispatch; times are per hologram.
    GpuBatch,
    /// WRP with its sum on the GPU (the FFT on the CPU), at this distance (metres).
    GpuWrp(f64),
}

impl Method {
    fn name(self) -> String {
        match self {
            Method::Fast => "fast".into(),
            Method::Gemm => "gemm".into(),
            Method::Reference => "reference".into(),
            Method::Wrp(d) => format!("wrp-{}mm", d * 1e3),
            Method::Layers(l) => format!("layers-{l}"),
            Method::GpuFast => "gpu-fast".into(),
            Method::GpuBatch => format!("gpu-fast-{GPU_VIEWS}x{GPU_COLOURS}"),
            Method::GpuWrp(d) => format!("gpu-wrp-{}mm", d * 1e3),
        }
    }

    /// The curve this method's points belong to in the plot.
    fn family(self) -> &'static str {
        match self {
            Method::Fast => "fast",
            Method::Gemm => "gemm",
            Method::Reference => "reference",
            Method::Wrp(_) => "wrp",
            Method::Layers(_) => "layers",
            Method::GpuFast => "gpu-fast",
            Method::GpuBatch => "gpu-batch",
            Method::GpuWrp(_) => "gpu-wrp",
        }
    }
}

const APPROXIMATE: [Method; 5] = [
    Method::Wrp(1e-3),
    Method::Wrp(5e-3),
    Method::Layers(8),
    Method::Layers(32),
    Method::Layers(128),
];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Skip {
    None,
    Backface,
    Occlusion,
    Amplitude,
    All,
}

impl Skip {
    fn name(self) -> &'static str {
        match self {
            Skip::None => "none",
            Skip::Backface => "backface",
            Skip::Occlusion => "occlusion",
            Skip::Amplitude => "amplitude",
            Skip::All => "all",
        }
    }
}

/// One row of the table.
struct Row {
    method: Method,
    skip: Skip,
    points: usize,
    kept: usize,
    geom: HologramGeometry,
    time_s: f64,
    runs: usize,
    extrapolated: bool,
    evaluated: u64,
    rel_l2: f64,
    psnr_db: Option<f64>,
}

impl Row {
    fn nominal(&self) -> f64 {
        self.points as f64 * self.geom.pixels() as f64 / self.time_s
    }

    fn evaluated_rate(&self) -> f64 {
        self.evaluated as f64 / self.time_s
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { 0.0 } else { v[v.len() / 2] }
}

/// Runs `method`, its field into `out`; the point-pixels evaluated and, for the GPU methods, the
/// seconds the GPU took (dispatch to completion, without the read-back of the field).
fn run_method(
    method: Method,
    pts: &[CghPoint],
    g: &HologramGeometry,
    lambda: f64,
    out: &mut Vec<Complex32>,
    gpu: &mut Option<GpuBench>,
) -> Result<(u64, Option<f64>)> {
    out.resize(g.pixels(), Complex32::new(0.0, 0.0));
    if let (Method::GpuFast | Method::GpuBatch | Method::GpuWrp(_), Some(gb)) = (method, &mut *gpu)
    {
        return run_gpu(method, pts, g, lambda, out, gb);
    }
    Ok((
        match method {
            Method::Fast => {
                FresnelCgh::new()
                    .compute(pts, g, lambda, Zone::Nyquist, out)?
                    .point_pixels
            }
            Method::Wrp(d) => {
                let params = WrpParams {
                    wrp_distance_m: d,
                    ..WrpParams::default()
                };
                WrpCgh::new()
                    .compute(pts, g, lambda, &params, out)?
                    .point_pixels
            }
            Method::Layers(l) => {
                let params = LayerParams {
                    layers: l,
                    ..LayerParams::default()
                };
                LayerCgh::new()
                    .compute(pts, g, lambda, &params, out)?
                    .point_pixels
            }
            Method::Gemm => {
                GemmCgh::new(128)
                    .compute(pts, g, lambda, Zone::Nyquist, out)?
                    .point_pixels
            }
            Method::Reference => {
                let f = reference_field(pts, g, lambda, Model::Fresnel, Zone::Nyquist)?;
                for (o, v) in out.iter_mut().zip(&f) {
                    *o = Complex32::new(v.re as f32, v.im as f32);
                }
                0
            }
            Method::GpuFast | Method::GpuBatch | Method::GpuWrp(_) => {
                crate::bail!("{} needs --gpu", method.name())
            }
        },
        None,
    ))
}

fn run_gpu(
    method: Method,
    pts: &[CghPoint],
    g: &HologramGeometry,
    lambda: f64,
    out: &mut Vec<Complex32>,
    gb: &mut GpuBench,
) -> Result<(u64, Option<f64>)> {
    let t = Instant::now();
    match method {
        Method::GpuWrp(d) => {
            let params = WrpParams {
                wrp_distance_m: d,
                ..WrpParams::default()
            };
            let s = gb.wrp.compute(&mut gb.cgh, pts, g, lambda, &params, out)?;
            Ok((s.point_pixels, Some(t.elapsed().as_secs_f64())))
        }
        _ => {
            // The batch: every viewer sees the same cloud; colours at the DESIGN ratios around
            // the benchmark's wavelength, which is entry 1 (viewer 0), the one checked.
            let (views, lambdas): (usize, Vec<f64>) = if method == Method::GpuBatch {
                (
                    GPU_VIEWS,
                    vec![lambda * 638.0 / 520.0, lambda, lambda * 450.0 / 520.0],
                )
            } else {
                (1, vec![lambda])
            };
            let slices = vec![pts; views];
            let s = gb.cgh.compute(&slices, g, &lambdas, Zone::Nyquist)?;
            gb.cgh.wait()?;
            let entries = s.batches as f64;
            let time = t.elapsed().as_secs_f64() / entries;
            gb.cgh.read_field(usize::from(views > 1), out)?;
            Ok(((s.cgh.point_pixels as f64 / entries) as u64, Some(time)))
        }
    }
}

/// Time `method` on `pts`, within `budget_s`: the full cloud `runs` times (median), or, when
/// that would take too long, a subset whose time is scaled up by the point count (marked).
#[allow(clippy::too_many_arguments)]
fn time_method(
    method: Method,
    pts: &[CghPoint],
    g: &HologramGeometry,
    lambda: f64,
    runs: usize,
    budget_s: f64,
    out: &mut Vec<Complex32>,
    gpu: &mut Option<GpuBench>,
) -> Result<(f64, usize, bool, u64, usize)> {
    // Two probes give a line a + b N: a fixed cost (an FFT's) is not scaled up with the points.
    let small = if method == Method::Reference { 50 } else { 500 };
    let n1 = pts.len().min(small);
    let n2 = pts.len().min(4 * small);
    let mut time_of = |n: usize, out: &mut Vec<Complex32>| -> Result<(f64, u64)> {
        let t = Instant::now();
        let (evaluated, own) = run_method(method, &pts[..n], g, lambda, out, gpu)?;
        Ok((own.unwrap_or(t.elapsed().as_secs_f64()), evaluated))
    };
    let (t1, _) = time_of(n1, out)?;
    let (t2, _) = time_of(n2, out)?;
    let slope = if n2 > n1 {
        ((t2 - t1) / (n2 - n1) as f64).max(0.0)
    } else {
        t2 / n2.max(1) as f64
    };
    let estimate = |n: usize| t2 + slope * (n as f64 - n2 as f64);
    if estimate(pts.len()) <= budget_s || n2 == pts.len() {
        let mut times = Vec::new();
        let mut evaluated = 0;
        for _ in 0..runs.max(1) {
            let (t, e) = time_of(pts.len(), out)?;
            evaluated = e;
            times.push(t);
            if times.iter().sum::<f64>() > budget_s {
                break;
            }
        }
        let n = times.len();
        Ok((median(times), n, false, evaluated, pts.len()))
    } else {
        // The largest subset that fits the budget, then the line through it and the probe.
        let n = if slope > 0.0 {
            (n2 as f64 + (budget_s - t2) / slope) as usize
        } else {
            pts.len()
        };
        let n = n.clamp(n2, pts.len());
        let (t_n, evaluated) = time_of(n, out)?;
        let time = if n > n2 {
            t_n + (t_n - t2).max(0.0) / (n - n2) as f64 * (pts.len() - n) as f64
        } else {
            t_n
        };
        let scale = pts.len() as f64 / n as f64;
        Ok((time, 1, n < pts.len(), (evaluated as f64 * scale) as u64, n))
    }
}

fn rel_l2(a: &[Complex32], pixels: &[(u32, u32)], width: u32, reference: &[Complex64]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (&(u, v), r) in pixels.iter().zip(reference) {
        let x = a[v as usize * width as usize + u as usize];
        num += (x.re as f64 - r.re).powi(2) + (x.im as f64 - r.im).powi(2);
        den += r.norm_sqr();
    }
    if den > 0.0 { (num / den).sqrt() } else { 0.0 }
}

fn psnr(reference: &[f32], test: &[f32]) -> f64 {
    let peak = reference.iter().copied().fold(0.0f32, f32::max) as f64;
    let mse = reference
        .iter()
        .zip(test)
        .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
        .sum::<f64>()
        / reference.len().max(1) as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (peak * peak / mse).log10()
    }
}

/// This machine's complex f32 GEMM rate through the same crate, in complex multiply-adds per
/// second: tile-shaped products in parallel (as the tiled CGH uses it) and one large product
/// across all threads; the better of the two.
pub fn gemm_rate() -> f64 {
    let tile = |m: usize, n: usize, k: usize, reps: usize| {
        let a = vec![Complex32::new(0.5, 0.25); m * k];
        let b = vec![Complex32::new(0.25, -0.5); k * n];
        let threads = rayon::current_num_threads();
        let t = Instant::now();
        use rayon::prelude::*;
        (0..threads * reps).into_par_iter().for_each(|_| {
            let mut c = vec![Complex32::new(0.0, 0.0); m * n];
            matmul(m, n, k, &a, ALayout::RowMajor, &b, &mut c, false, 1).expect("sizes match");
            std::hint::black_box(&c);
        });
        (threads * reps * m * n * k) as f64 / t.elapsed().as_secs_f64()
    };
    let big = || {
        let n = 1024;
        let a = vec![Complex32::new(0.5, 0.25); n * n];
        let b = vec![Complex32::new(0.25, -0.5); n * n];
        let mut c = vec![Complex32::new(0.0, 0.0); n * n];
        let t = Instant::now();
        let threads = rayon::current_num_threads();
        matmul(n, n, n, &a, ALayout::RowMajor, &b, &mut c, false, threads).expect("sizes match");
        std::hint::black_box(&c);
        (n * n * n) as f64 / t.elapsed().as_secs_f64()
    };
    let mut best: f64 = 0.0;
    for _ in 0..3 {
        best = best.max(tile(128, 128, 1024, 8)).max(big());
    }
    best
}

pub fn run(args: &Args) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let lambda = args.wavelength_m;
    println!(
        "holorig bench cgh: {} threads, budget {:.0} s per case, {} runs",
        rayon::current_num_threads(),
        args.budget_s,
        args.runs
    );
    let gemm_macs = gemm_rate();
    println!("complex f32 GEMM (gemm crate) on this machine: {gemm_macs:.3e} complex MAC/s");
    let gpu = if args.gpu {
        let ctx = Gpu::from_env().context("--gpu")?;
        let cgh = GpuCgh::new(&ctx.device, &ctx.queue)?;
        // About 1.3e10 flops: long enough to time on a real GPU, a few seconds on a CPU
        // rasteriser.
        let flops = measure_f32_flops(&ctx.device, &ctx.queue, 1 << 16, 3072)?;
        println!(
            "GPU adapter {}: measured f32 rate {flops:.3e} flop/s (FMA kernel)",
            ctx.adapter_name
        );
        Some((
            GpuBench {
                adapter: ctx.adapter_name.clone(),
                cgh,
                wrp: GpuWrp::new(),
            },
            flops,
        ))
    } else {
        None
    };
    let gpu_flops = gpu.as_ref().map(|(_, f)| *f);
    let adapter = gpu.as_ref().map(|(b, _)| b.adapter.clone());
    let mut gpu = gpu.map(|(b, _)| b);
    let person = workload::person_cloud(1)?;
    println!(
        "workload: synthetic person, {} fused points, resampled per case",
        person.len()
    );

    let mut rows: Vec<Row> = Vec::new();
    let mut field = Vec::new();
    let bar = crate::progress_bar(
        (args.geometries.len() * args.points.len()) as u64,
        "holorig bench cgh: cases",
    );
    for g in &args.geometries {
        for &n in &args.points {
            bar.set_message(format!("{}x{}, {n} points", g.width, g.height));
            let cloud = workload::resample(&person, n, 0.001, n as u64);
            let (all, faces) = workload::to_hologram(&cloud, *g, lambda, args.distance_m);
            let max_a = all.iter().map(|p| p.amplitude).fold(0.0f32, f32::max);
            // Sampled pixels for the error: more for small clouds, fewer for large ones.
            let samples = (4e9 / n as f64).clamp(256.0, 4096.0) as usize;
            let mut rng = Rng::new(7);
            let pixels: Vec<(u32, u32)> = (0..samples)
                .map(|_| {
                    (
                        (rng.next_u64() % g.width as u64) as u32,
                        (rng.next_u64() % g.height as u64) as u32,
                    )
                })
                .collect();
            let t = Instant::now();
            let reference = reference_at(&all, g, lambda, Model::Fresnel, Zone::Nyquist, &pixels)?;
            println!(
                "case {}x{} p={:.2} um, {n} points: f64 reference at {samples} pixels in {:.1} s",
                g.width,
                g.height,
                g.pitch_m * 1e6,
                t.elapsed().as_secs_f64()
            );
            // A full reference (for the reconstruction PSNR) only where it is affordable.
            let zone_px = (lambda * args.distance_m / (g.pitch_m * g.pitch_m)).powi(2);
            let full_ref = if n as f64 * zone_px <= 2e9 {
                let f = reference_field(&all, g, lambda, Model::Fresnel, Zone::Nyquist)?;
                let f32s: Vec<Complex32> = f
                    .iter()
                    .map(|c| Complex32::new(c.re as f32, c.im as f32))
                    .collect();
                let mut recon = Reconstructor::new(g, 1);
                let mut img = Vec::new();
                recon.intensity(&f32s, lambda, args.distance_m, &mut img)?;
                Some((recon, img))
            } else {
                None
            };
            let mut full_ref = full_ref;
            let mut visible = Vec::new();
            OcclusionCull::for_pitch(g.pitch_m, 4.0).visible(&all, &mut visible)?;
            for skip in [
                Skip::None,
                Skip::Backface,
                Skip::Occlusion,
                Skip::Amplitude,
                Skip::All,
            ] {
                let keep = |i: usize, p: &CghPoint| {
                    let (b, o, a) = (faces[i], visible[i], p.amplitude >= 0.05 * max_a);
                    match skip {
                        Skip::None => true,
                        Skip::Backface => b,
                        Skip::Occlusion => o,
                        Skip::Amplitude => a,
                        Skip::All => b && o && a,
                    }
                };
                let kept_index: Vec<usize> = all
                    .iter()
                    .enumerate()
                    .filter(|(i, p)| keep(*i, p))
                    .map(|(i, _)| i)
                    .collect();
                let pts: Vec<CghPoint> = kept_index.iter().map(|&i| all[i]).collect();
                let mut methods = vec![Method::Fast];
                if skip == Skip::None {
                    methods.extend([Method::Gemm, Method::Reference]);
                    methods.extend(APPROXIMATE);
                    if gpu.is_some() {
                        methods.extend([Method::GpuFast, Method::GpuBatch, Method::GpuWrp(1e-3)]);
                    }
                }
                for method in methods {
                    if method == Method::Reference && n > 20_000 {
                        continue;
                    }
                    let (time_s, runs, extrapolated, evaluated, used) = time_method(
                        method,
                        &pts,
                        g,
                        lambda,
                        args.runs,
                        args.budget_s,
                        &mut field,
                        &mut gpu,
                    )?;
                    // Error against the reference of every point (so a skip's error shows);
                    // for an extrapolated case the field is that of the subset timed.
                    let subset_ref;
                    let err_ref = if used == pts.len() {
                        &reference
                    } else {
                        // Against every point up to the last one timed, skipped or not, so
                        // that a skip's error still shows on a subset.
                        let end = kept_index.get(used.max(1) - 1).map_or(0, |i| i + 1);
                        subset_ref = reference_at(
                            &all[..end],
                            g,
                            lambda,
                            Model::Fresnel,
                            Zone::Nyquist,
                            &pixels,
                        )?;
                        &subset_ref
                    };
                    let rel = rel_l2(&field, &pixels, g.width, err_ref);
                    let psnr_db = match (&mut full_ref, used == pts.len()) {
                        (Some((recon, img)), true) => {
                            let mut test = Vec::new();
                            recon.intensity(&field, lambda, args.distance_m, &mut test)?;
                            Some(psnr(img, &test))
                        }
                        _ => None,
                    };
                    let row = Row {
                        method,
                        skip,
                        points: n,
                        kept: pts.len(),
                        geom: *g,
                        time_s,
                        runs,
                        extrapolated,
                        evaluated,
                        rel_l2: rel,
                        psnr_db,
                    };
                    println!(
                        "  {:<9} skip {:<9} kept {:>8}: {:>10.1} ms{} {:.3e} nominal pp/s, {:.3e} evaluated pp/s, rel L2 {:.2e}{}",
                        method.name(),
                        skip.name(),
                        row.kept,
                        time_s * 1e3,
                        if extrapolated { " (extrapolated)" } else { "" },
                        row.nominal(),
                        row.evaluated_rate(),
                        rel,
                        psnr_db.map_or(String::new(), |p| format!(", PSNR {p:.1} dB"))
                    );
                    rows.push(row);
                }
            }
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    write_outputs(args, &rows, gemm_macs, adapter.zip(gpu_flops))
}

/// Flops of one evaluated point-pixel in the GPU kernel: one complex multiply-add (the chirp
/// tables are shared by a tile's 16 rows or columns and not counted).
const GPU_FLOPS_PER_POINT_PIXEL: f64 = 8.0;

fn write_outputs(
    args: &Args,
    rows: &[Row],
    gemm_macs: f64,
    gpu: Option<(String, f64)>,
) -> Result<()> {
    let mut csv = String::from(
        "method,skip,points,kept,width,height,pitch_um,time_ms,runs,extrapolated,nominal_point_pixels_per_s,evaluated_point_pixels_per_s,rel_l2,psnr_db\n",
    );
    let mut md = String::from(
        "| method | skip | points | kept | hologram | time ms | runs | nominal pp/s | evaluated pp/s | rel L2 | PSNR dB |\n|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{:.2},{:.3},{},{},{:.4e},{:.4e},{:.4e},{}",
            r.method.name(),
            r.skip.name(),
            r.points,
            r.kept,
            r.geom.width,
            r.geom.height,
            r.geom.pitch_m * 1e6,
            r.time_s * 1e3,
            r.runs,
            r.extrapolated,
            r.nominal(),
            r.evaluated_rate(),
            r.rel_l2,
            r.psnr_db.map_or(String::new(), |p| format!("{p:.2}"))
        );
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {}x{} @ {:.2} um | {:.1}{} | {} | {:.2e} | {:.2e} | {:.2e} | {} |",
            r.method.name(),
            r.skip.name(),
            r.points,
            r.kept,
            r.geom.width,
            r.geom.height,
            r.geom.pitch_m * 1e6,
            r.time_s * 1e3,
            if r.extrapolated {
                " (extrapolated)"
            } else {
                ""
            },
            r.runs,
            r.nominal(),
            r.evaluated_rate(),
            r.rel_l2,
            r.psnr_db.map_or("-".to_string(), |p| format!("{p:.1}"))
        );
    }
    let _ = writeln!(
        md,
        "\ncomplex f32 GEMM on this machine: {gemm_macs:.3e} complex MAC/s (point-pixel equivalents per second)"
    );
    if let Some((adapter, flops)) = &gpu {
        let _ = writeln!(
            md,
            "GPU rows (gpu-*) on adapter {adapter}: measured f32 rate {flops:.3e} flop/s; gpu-fast-{GPU_VIEWS}x{GPU_COLOURS} is {GPU_VIEWS} viewers x {GPU_COLOURS} colours in one dispatch, its times per hologram; gpu-wrp does its FFT on the CPU"
        );
    }
    std::fs::write(args.out.join("cgh.csv"), &csv)?;
    std::fs::write(args.out.join("cgh.md"), &md)?;

    // Headline figures: the fast method on its largest case that was timed in full.
    let fast: Vec<&Row> = rows
        .iter()
        .filter(|r| r.method == Method::Fast && r.skip == Skip::None)
        .collect();
    let head = fast
        .iter()
        .filter(|r| !r.extrapolated)
        .max_by_key(|r| r.points * r.geom.pixels())
        .or(fast.first());
    let gemm_rows: Vec<&Row> = rows.iter().filter(|r| r.method == Method::Gemm).collect();
    let gemm_head = gemm_rows
        .iter()
        .filter(|r| !r.extrapolated)
        .max_by_key(|r| r.points * r.geom.pixels())
        .or(gemm_rows.first());
    let max_err = |m: Method| {
        rows.iter()
            .filter(|r| r.method == m && r.skip == Skip::None)
            .map(|r| r.rel_l2)
            .fold(0.0, f64::max)
    };
    let largest = |m: Method| {
        let all: Vec<&Row> = rows.iter().filter(|r| r.method == m).collect();
        all.iter()
            .filter(|r| !r.extrapolated)
            .max_by_key(|r| r.points * r.geom.pixels())
            .or(all.first())
            .copied()
    };
    let gpu_head = largest(Method::GpuBatch);
    let gpu_single = largest(Method::GpuFast);
    let mut summary = serde_json::json!({
        "threads": rayon::current_num_threads(),
        "gemm_point_pixels_per_s": gemm_macs,
        "fast_point_pixels_per_s": head.map(|r| r.nominal()),
        "fast_evaluated_point_pixels_per_s": head.map(|r| r.evaluated_rate()),
        "fast_fraction_of_gemm": head.map(|r| r.evaluated_rate() / gemm_macs),
        "fast_nominal_fraction_of_gemm": head.map(|r| r.nominal() / gemm_macs),
        "fast_case": head.map(|r| format!("{} points, {}x{} @ {:.2} um", r.points, r.geom.width, r.geom.height, r.geom.pitch_m * 1e6)),
        "fast_rel_l2_error": max_err(Method::Fast),
        "tiled_gemm_evaluated_point_pixels_per_s": gemm_head.map(|r| r.evaluated_rate()),
        "tiled_gemm_fraction_of_gemm": gemm_head.map(|r| r.evaluated_rate() / gemm_macs),
        "tiled_gemm_rel_l2_error": max_err(Method::Gemm),
    });
    if let Some((adapter, flops)) = &gpu {
        let extra = serde_json::json!({
            "adapter": adapter,
            "gpu_f32_flops_measured": flops,
            "gpu_point_pixels_per_s": gpu_head.map(|r| r.nominal()),
            "gpu_evaluated_point_pixels_per_s": gpu_head.map(|r| r.evaluated_rate()),
            "gpu_fraction_of_f32": gpu_head.map(|r| r.evaluated_rate() * GPU_FLOPS_PER_POINT_PIXEL / flops),
            "gpu_single_point_pixels_per_s": gpu_single.map(|r| r.nominal()),
            "gpu_case": gpu_head.map(|r| format!("{} points, {}x{} @ {:.2} um, {GPU_VIEWS} viewers x {GPU_COLOURS} colours", r.points, r.geom.width, r.geom.height, r.geom.pitch_m * 1e6)),
            "gpu_colour_holograms_per_s_per_viewer": gpu_head.map(|r| 1.0 / (r.time_s * (GPU_VIEWS * GPU_COLOURS) as f64)),
            "gpu_rel_l2_error": max_err(Method::GpuFast).max(max_err(Method::GpuBatch)),
            "gpu_wrp_rel_l2_error": max_err(Method::GpuWrp(1e-3)),
        });
        if let (Some(m), serde_json::Value::Object(e)) = (summary.as_object_mut(), extra) {
            m.extend(e);
        }
    }
    std::fs::write(
        args.out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;

    let mut curves: Vec<Curve> = Vec::new();
    let mut families: Vec<(String, &'static str, Skip)> = Vec::new();
    for r in rows {
        let label = if r.skip == Skip::None {
            r.method.family().to_string()
        } else {
            format!("fast+{}", r.skip.name())
        };
        if !families.iter().any(|(l, _, _)| *l == label) {
            families.push((label, r.method.family(), r.skip));
        }
    }
    for (label, family, skip) in families {
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.method.family() == family && r.skip == skip)
            .map(|r| (r.time_s, r.rel_l2.max(1e-12)))
            .collect();
        curves.push(Curve { label, points: pts });
    }
    plot_time_vs_error(&args.out.join("cgh_time_vs_error.png"), &curves)?;
    print!("\n{md}");
    println!(
        "\nwrote cgh.csv, cgh.md, summary.json and cgh_time_vs_error.png to {}",
        args.out.display()
    );
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}
