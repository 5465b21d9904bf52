//! `holorig bench cgh`: every CGH method (and every skip) on the standard workloads, timed
//! against its error in the same run. Rates count the point-pixel pairs a method evaluated
//! (the nominal N x W x H figure is labelled as such); a skip's time includes the skip; errors
//! are measured against the benchmark's own f64 yardstick ([`crate::exact`]), written apart
//! from the library; the machine's ceilings (its f32 FMA peak and its complex GEMM) are
//! measured in the same run and every rate is given as a fraction of both. Figures timed on a
//! random subset and scaled up are marked as extrapolated and never reach the summary.

use crate::Result;
use crate::cgh_plot::{PlotPoint, plot_panels};
use crate::exact::{self, Physics};
use crate::workload;
use holorig_cgh::{
    ALayout, CghPoint, Complex32, Complex64, FresnelCgh, GemmCgh, HologramGeometry, LayerCgh,
    LayerParams, Model, OcclusionCull, Reconstructor, WrpCgh, WrpParams, Zone, matmul,
};
use holorig_cgh_gpu::{Gpu, GpuCgh, GpuWrp, measure_f32_flops};
use holorig_core::rng::Rng;
use holorig_core::step::Context;
use holorig_pipeline::viewer::{HologramConfig, ViewerPoints, map_to_viewer};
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
    /// The fast method by its row AXPY alone (no register tiles): the kernel before the tiles.
    FastUntiled,
    /// The fast method in its AVX2 + FMA tiles, shown where the CPU also has AVX-512 (where it
    /// has not, the `fast` row is this one).
    FastAvx2,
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
            Method::FastUntiled => "fast-untiled".into(),
            Method::FastAvx2 => "fast-avx2".into(),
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
            Method::FastUntiled => "fast-untiled",
            Method::FastAvx2 => "fast-avx2",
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
    /// The method's time plus the skip's, seconds (for an extrapolated row, scaled up from
    /// `timed_points`).
    time_s: f64,
    /// The skip's own time (selecting the points), seconds; part of `time_s`.
    skip_s: f64,
    runs: usize,
    /// Points of the random subset that was timed (= `kept` unless extrapolated).
    timed_points: usize,
    /// Point-pixel pairs evaluated (`None`: the method evaluates none; layers propagate by FFT).
    evaluated: Option<u64>,
    /// Relative L2 error against the independent Fresnel-Nyquist f64 sum (the model the methods
    /// implement) over every point of the case (of the subset timed, when extrapolated).
    rel_model: f64,
    /// Relative L2 error against the exact spherical wave over the full hologram.
    rel_exact: f64,
    psnr_db: Option<f64>,
}

impl Row {
    fn extrapolated(&self) -> bool {
        self.timed_points < self.kept
    }

    /// N x W x H per second: a nominal figure, not work done.
    fn nominal(&self) -> f64 {
        self.points as f64 * self.geom.pixels() as f64 / self.time_s
    }

    fn evaluated_rate(&self) -> Option<f64> {
        self.evaluated.map(|e| e as f64 / self.time_s)
    }

    fn case(&self) -> String {
        case_name(self.points, &self.geom)
    }
}

/// The error of a model and zone against the exact wave, per case (not timed: a yardstick).
struct ModelRow {
    points: usize,
    geom: HologramGeometry,
    physics: Physics,
    rel_exact: f64,
}

fn case_name(points: usize, g: &HologramGeometry) -> String {
    format!(
        "{points} points, {}x{} @ {:.2} um",
        g.width,
        g.height,
        g.pitch_m * 1e6
    )
}

/// Pixels an extrapolated row's error is judged on (its subset's own f64 sums).
const SUBSET_PIXELS: usize = 1024;

/// One complex multiply-add: 8 real flops (4 FMAs), the cost model of a point-pixel pair, on
/// the CPU and the GPU alike (the GPU's chirp tables, shared by a tile's rows or columns, are
/// not counted).
const FLOPS_PER_PAIR: f64 = 8.0;

/// One method's kernel, kept across its runs so that they are timed warm, as the live pipeline
/// computes: its scratch sized by an untimed first call.
#[derive(Default)]
struct Kernels {
    fast: Option<FresnelCgh>,
    gemm: Option<GemmCgh>,
    wrp: Option<WrpCgh>,
    layers: Option<LayerCgh>,
    reference: Option<holorig_cgh::ReferenceCgh>,
}

/// Runs `method`, its field into `out`, on its kernel in `k` (made on the first call); the
/// point-pixels evaluated and, for the GPU methods, the seconds the GPU took (dispatch to
/// completion, without the read-back of the field).
fn run_method(
    method: Method,
    k: &mut Kernels,
    pts: &[CghPoint],
    g: &HologramGeometry,
    lambda: f64,
    out: &mut Vec<Complex32>,
    gpu: &mut Option<GpuBench>,
) -> Result<(Option<u64>, Option<f64>)> {
    out.resize(g.pixels(), Complex32::new(0.0, 0.0));
    if let (Method::GpuFast | Method::GpuBatch | Method::GpuWrp(_), Some(gb)) = (method, &mut *gpu)
    {
        let (e, t) = run_gpu(method, pts, g, lambda, out, gb)?;
        return Ok((Some(e), t));
    }
    Ok((
        Some(match method {
            Method::Fast | Method::FastUntiled | Method::FastAvx2 => {
                let kernel = match (&mut k.fast, method) {
                    (Some(f), _) => f,
                    (none, Method::FastUntiled) => none.insert(FresnelCgh::untiled()),
                    (none, Method::FastAvx2) => match FresnelCgh::avx2_tiles() {
                        Some(f) => none.insert(f),
                        None => crate::bail!("fast-avx2 needs a CPU with AVX2 and FMA"),
                    },
                    (none, _) => none.insert(FresnelCgh::new()),
                };
                kernel
                    .compute(pts, g, lambda, Zone::Nyquist, out)?
                    .point_pixels
            }
            Method::Wrp(d) => {
                let params = WrpParams {
                    wrp_distance_m: d,
                    ..WrpParams::default()
                };
                k.wrp
                    .get_or_insert_with(WrpCgh::new)
                    .compute(pts, g, lambda, &params, out)?
                    .point_pixels
            }
            Method::Layers(l) => {
                let params = LayerParams {
                    layers: l,
                    ..LayerParams::default()
                };
                // Its statistics count the pairs an equivalent direct sum would evaluate; the
                // method evaluates none (it splats the points and propagates by FFT).
                k.layers
                    .get_or_insert_with(LayerCgh::new)
                    .compute(pts, g, lambda, &params, out)?;
                return Ok((None, None));
            }
            Method::Gemm => {
                k.gemm
                    .get_or_insert_with(|| GemmCgh::new(128))
                    .compute(pts, g, lambda, Zone::Nyquist, out)?
                    .point_pixels
            }
            Method::Reference => {
                k.reference
                    .get_or_insert_with(holorig_cgh::ReferenceCgh::new)
                    .compute(pts, g, lambda, Model::Fresnel, Zone::Nyquist, out)?
                    .point_pixels
            }
            Method::GpuFast | Method::GpuBatch | Method::GpuWrp(_) => {
                crate::bail!("{} needs --gpu", method.name())
            }
        }),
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

/// Time `method` on `pts` (the kept points in a random order), within `budget_s`: the full set
/// `runs` times (median), or, when that would take too long, its first `n` points (a random
/// subset) with the time scaled up by the point count. Every timed call is on a warm kernel (an
/// untimed call on the same points first), as the live pipeline computes. Returns the time, the
/// runs, the points timed and the pairs evaluated (scaled up like the time).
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
) -> Result<(f64, usize, usize, Option<u64>)> {
    // Two probes give a line a + b N: a fixed cost (an FFT's) is not scaled up with the points.
    let small = if method == Method::Reference { 50 } else { 500 };
    let n1 = pts.len().min(small);
    let n2 = pts.len().min(4 * small);
    let mut kernels = Kernels::default();
    let mut time_of = |n: usize, out: &mut Vec<Complex32>| -> Result<(f64, Option<u64>)> {
        let t = Instant::now();
        let (evaluated, own) = run_method(method, &mut kernels, &pts[..n], g, lambda, out, gpu)?;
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
        // Warm: the first full call sizes the kernel's scratch (untimed).
        time_of(pts.len(), out)?;
        let mut times = Vec::new();
        let mut evaluated = None;
        for _ in 0..runs.max(1) {
            let (t, e) = time_of(pts.len(), out)?;
            evaluated = e;
            times.push(t);
            if times.iter().sum::<f64>() > budget_s {
                break;
            }
        }
        let n = times.len();
        Ok((crate::median(times), n, pts.len(), evaluated))
    } else {
        // The largest subset that fits the budget, then the line through it and the probe.
        let n = if slope > 0.0 {
            (n2 as f64 + (budget_s - t2) / slope) as usize
        } else {
            pts.len()
        };
        let n = n.clamp(n2, pts.len());
        time_of(n, out)?;
        let (t_n, evaluated) = time_of(n, out)?;
        let time = if n > n2 {
            t_n + (t_n - t2).max(0.0) / (n - n2) as f64 * (pts.len() - n) as f64
        } else {
            t_n
        };
        let scale = pts.len() as f64 / n as f64;
        Ok((time, 1, n, evaluated.map(|e| (e as f64 * scale) as u64)))
    }
}

/// The f32 field at the sampled pixels, in f64.
fn sampled(a: &[Complex32], pixels: &[(u32, u32)], width: u32) -> Vec<Complex64> {
    pixels
        .iter()
        .map(|&(u, v)| {
            let x = a[v as usize * width as usize + u as usize];
            Complex64::new(f64::from(x.re), f64::from(x.im))
        })
        .collect()
}

/// The median time of `runs` calls of `f`, seconds.
fn time_median(runs: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut times = Vec::with_capacity(runs.max(1));
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64());
    }
    Ok(crate::median(times))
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
    // The two ceilings, measured now, on this run's machine.
    let fma_peak = crate::peak::fma_peak_flops(5);
    println!(
        "f32 FMA peak ({}, register-only loop, best of 5): {fma_peak:.3e} flop/s = {:.3e} pairs/s at {FLOPS_PER_PAIR} flops a pair",
        crate::peak::vector_unit(),
        fma_peak / FLOPS_PER_PAIR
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
    let mut models: Vec<ModelRow> = Vec::new();
    let mut field = Vec::new();
    let bar = crate::progress_bar(
        (args.geometries.len() * args.points.len()) as u64,
        "holorig bench cgh: cases",
    );
    for g in &args.geometries {
        for &n in &args.points {
            bar.set_message(format!("{}x{}, {n} points", g.width, g.height));
            let cloud = workload::resample(&person, n, 0.001, n as u64);
            let (mapped, mapped_faces) = workload::to_hologram(&cloud, *g, lambda, args.distance_m);
            // A seeded random order: every timed subset (a prefix) is a random sample.
            let mut order: Vec<usize> = (0..mapped.len()).collect();
            Rng::new(0x5eed ^ n as u64).shuffle(&mut order);
            let all: Vec<CghPoint> = order.iter().map(|&i| mapped[i]).collect();
            let faces: Vec<bool> = order.iter().map(|&i| mapped_faces[i]).collect();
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
            let ref_model = exact::field_at(&all, g, lambda, &pixels, Physics::FresnelNyquist);
            let ref_exact = exact::field_at(&all, g, lambda, &pixels, Physics::Exact);
            let exact_nyquist = exact::field_at(&all, g, lambda, &pixels, Physics::ExactNyquist);
            for (physics, f) in [
                (Physics::FresnelNyquist, &ref_model),
                (Physics::ExactNyquist, &exact_nyquist),
            ] {
                models.push(ModelRow {
                    points: n,
                    geom: *g,
                    physics,
                    rel_exact: exact::rel_l2(f, &ref_exact),
                });
            }
            println!(
                "case {}: independent f64 sums at {samples} random pixels in {:.1} s; the Fresnel-Nyquist model is {:.2e} from the exact wave",
                case_name(n, g),
                t.elapsed().as_secs_f64(),
                models[models.len() - 2].rel_exact
            );
            // The reconstruction's PSNR against the yardstick's whole field, where affordable.
            let mut full_ref = if n as f64 * g.pixels() as f64 <= 2e9 {
                let every: Vec<(u32, u32)> = (0..g.height)
                    .flat_map(|v| (0..g.width).map(move |u| (u, v)))
                    .collect();
                let f32s: Vec<Complex32> =
                    exact::field_at(&all, g, lambda, &every, Physics::FresnelNyquist)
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
            let mut visible = Vec::new();
            let occlusion = OcclusionCull::for_pitch(g.pitch_m, 4.0);
            occlusion.visible(&all, &mut visible)?;
            // The skips' own costs: each selection as the pipeline makes it.
            let mut culling = HologramConfig::new(*g, vec![lambda], args.distance_m);
            culling.backface_cull = true;
            let backface_s = time_median(args.runs, || {
                let mut out = ViewerPoints::default();
                map_to_viewer(&cloud, &workload::standard_viewer(), &culling, &mut out);
                std::hint::black_box(&out);
                Ok(())
            })?;
            let occlusion_s = time_median(args.runs, || {
                let mut v = Vec::new();
                occlusion.visible(&all, &mut v)?;
                std::hint::black_box(&v);
                Ok(())
            })?;
            let amplitude_s = time_median(args.runs, || {
                let kept = all.iter().filter(|p| p.amplitude >= 0.05 * max_a).count();
                std::hint::black_box(kept);
                Ok(())
            })?;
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
                let skip_s = match skip {
                    Skip::None => 0.0,
                    Skip::Backface => backface_s,
                    Skip::Occlusion => occlusion_s,
                    Skip::Amplitude => amplitude_s,
                    Skip::All => backface_s + occlusion_s + amplitude_s,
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
                    methods.push(Method::FastUntiled);
                    if crate::peak::vector_unit() == "AVX-512F"
                        && FresnelCgh::avx2_tiles().is_some()
                    {
                        methods.push(Method::FastAvx2);
                    }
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
                    let (method_s, runs, timed, evaluated) = time_method(
                        method,
                        &pts,
                        g,
                        lambda,
                        args.runs,
                        args.budget_s,
                        &mut field,
                        &mut gpu,
                    )?;
                    // Against every point of the case, skipped or not, so that a skip's error
                    // shows; a timed subset against every point up to its last one (a random
                    // sample of the case, skipped points included).
                    let (rel_model, rel_exact) = if timed == pts.len() {
                        let got = sampled(&field, &pixels, g.width);
                        (
                            exact::rel_l2(&got, &ref_model),
                            exact::rel_l2(&got, &ref_exact),
                        )
                    } else {
                        // The subset's own sums, at the first (random) pixels only: they cost
                        // as much as the case's.
                        let px = &pixels[..pixels.len().min(SUBSET_PIXELS)];
                        let got = sampled(&field, px, g.width);
                        let end = kept_index.get(timed.max(1) - 1).map_or(0, |i| i + 1);
                        let sub = &all[..end];
                        (
                            exact::rel_l2(
                                &got,
                                &exact::field_at(sub, g, lambda, px, Physics::FresnelNyquist),
                            ),
                            exact::rel_l2(
                                &got,
                                &exact::field_at(sub, g, lambda, px, Physics::Exact),
                            ),
                        )
                    };
                    let psnr_db = match (&mut full_ref, timed == pts.len()) {
                        (Some((recon, img)), true) => {
                            let mut test = Vec::new();
                            recon.intensity(&field, lambda, args.distance_m, &mut test)?;
                            Some(holorig_cgh::psnr_db(&test, img))
                        }
                        _ => None,
                    };
                    let row = Row {
                        method,
                        skip,
                        points: n,
                        kept: pts.len(),
                        geom: *g,
                        time_s: method_s + skip_s,
                        skip_s,
                        runs,
                        timed_points: timed,
                        evaluated,
                        rel_model,
                        rel_exact,
                        psnr_db,
                    };
                    println!(
                        "  {:<9} skip {:<9} kept {:>8}: {:>10.1} ms{} {} evaluated pairs/s, rel L2 {:.2e} (Fresnel-Nyquist), {:.2e} (exact){}",
                        method.name(),
                        skip.name(),
                        row.kept,
                        row.time_s * 1e3,
                        if row.extrapolated() {
                            format!(" (extrapolated from {timed} points)")
                        } else {
                            String::new()
                        },
                        row.evaluated_rate()
                            .map_or("no".to_string(), |r| format!("{r:.3e}")),
                        rel_model,
                        rel_exact,
                        psnr_db.map_or(String::new(), |p| format!(", PSNR {p:.1} dB"))
                    );
                    rows.push(row);
                }
            }
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    // Measured again at the end, the better of the two kept: a shared machine's neighbours
    // can hold a ceiling down for a while, and a low ceiling would flatter every fraction.
    let fma_end = crate::peak::fma_peak_flops(5);
    let gemm_end = gemm_rate();
    println!(
        "ceilings at the end: FMA peak {fma_end:.3e} flop/s, GEMM {gemm_end:.3e} complex MAC/s (the better of start and end is used)"
    );
    let ceilings = Ceilings {
        fma_peak_flops: fma_peak.max(fma_end),
        gemm_macs: gemm_macs.max(gemm_end),
    };
    write_outputs(args, &rows, &models, &ceilings, adapter.zip(gpu_flops))
}

/// The machine's ceilings, measured in the same run.
struct Ceilings {
    /// f32 FMA peak of all threads, flop/s.
    fma_peak_flops: f64,
    /// Complex f32 GEMM, complex multiply-adds per second.
    gemm_macs: f64,
}

impl Ceilings {
    /// A pair rate as a fraction of the FMA peak (at [`FLOPS_PER_PAIR`]) and of the GEMM.
    fn fractions(&self, pairs_per_s: f64) -> (f64, f64) {
        (
            pairs_per_s * FLOPS_PER_PAIR / self.fma_peak_flops,
            pairs_per_s / self.gemm_macs,
        )
    }
}

fn opt(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map_or("-".to_string(), f)
}

fn write_outputs(
    args: &Args,
    rows: &[Row],
    models: &[ModelRow],
    ceilings: &Ceilings,
    gpu: Option<(String, f64)>,
) -> Result<()> {
    let mut csv = String::from(
        "method,skip,points,kept,width,height,pitch_um,time_ms,skip_ms,runs,extrapolated,timed_points,evaluated_point_pixels_per_s,fraction_of_fma_peak,fraction_of_gemm,nominal_point_pixels_per_s,rel_l2_fresnel_nyquist,rel_l2_exact,psnr_db\n",
    );
    let mut md = String::from(
        "| method | skip | points | kept | hologram | time ms | skip ms | runs | evaluated pairs/s | of FMA peak | of GEMM | nominal N·W·H/s | rel L2 vs Fresnel-Nyquist | rel L2 vs exact | PSNR dB |\n|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        let rate = r.evaluated_rate();
        let fr = rate.map(|x| ceilings.fractions(x));
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{:.2},{:.3},{:.3},{},{},{},{},{},{},{:.4e},{:.4e},{:.4e},{}",
            r.method.name(),
            r.skip.name(),
            r.points,
            r.kept,
            r.geom.width,
            r.geom.height,
            r.geom.pitch_m * 1e6,
            r.time_s * 1e3,
            r.skip_s * 1e3,
            r.runs,
            r.extrapolated(),
            r.timed_points,
            rate.map_or(String::new(), |x| format!("{x:.4e}")),
            fr.map_or(String::new(), |f| format!("{:.4}", f.0)),
            fr.map_or(String::new(), |f| format!("{:.4}", f.1)),
            r.nominal(),
            r.rel_model,
            r.rel_exact,
            r.psnr_db.map_or(String::new(), |p| format!("{p:.2}"))
        );
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {}x{} @ {:.2} um | {:.1}{} | {:.2} | {} | {} | {} | {} | {:.2e} | {:.2e} | {:.2e} | {} |",
            r.method.name(),
            r.skip.name(),
            r.points,
            r.kept,
            r.geom.width,
            r.geom.height,
            r.geom.pitch_m * 1e6,
            r.time_s * 1e3,
            if r.extrapolated() {
                format!(" (extrapolated from {} points)", r.timed_points)
            } else {
                String::new()
            },
            r.skip_s * 1e3,
            r.runs,
            opt(rate, |x| format!("{x:.2e}")),
            opt(fr.map(|f| f.0), |x| format!("{:.1} %", 100.0 * x)),
            opt(fr.map(|f| f.1), |x| format!("{:.1} %", 100.0 * x)),
            r.nominal(),
            r.rel_model,
            r.rel_exact,
            opt(r.psnr_db, |p| format!("{p:.1}"))
        );
    }
    let _ = writeln!(
        md,
        "\nThe models the methods implement, against the exact spherical wave over the full hologram (the benchmark's own f64 sums at the same random pixels):\n\n| model and zone | points | hologram | rel L2 vs exact |\n|---|---:|---|---:|"
    );
    let mut models_csv = String::from("model,points,width,height,pitch_um,rel_l2_exact\n");
    for m in models {
        let (name, g) = (m.physics.name(), &m.geom);
        let (w, h, um) = (g.width, g.height, g.pitch_m * 1e6);
        let _ = writeln!(
            md,
            "| {name} | {} | {w}x{h} @ {um:.2} um | {:.2e} |",
            m.points, m.rel_exact
        );
        let _ = writeln!(
            models_csv,
            "{name},{},{w},{h},{um:.2},{:.4e}",
            m.points, m.rel_exact
        );
    }
    let _ = writeln!(
        md,
        "\nCeilings, measured in this run at its start and its end (the better of the two): f32 FMA peak {:.3e} flop/s ({}, all threads; a pair is one complex multiply-add, {FLOPS_PER_PAIR} flops); complex f32 GEMM {:.3e} complex MAC/s. Evaluated pairs are those a method actually computed; the nominal N·W·H figure is not work done. A skip's time includes the skip's own (its column). Extrapolated rows were timed on a seeded random subset of the points (its size given) and scaled up; they are left out of the summary. Layers evaluate no pairs (they propagate by FFT).",
        ceilings.fma_peak_flops,
        crate::peak::vector_unit(),
        ceilings.gemm_macs
    );
    if let Some((adapter, flops)) = &gpu {
        let _ = writeln!(
            md,
            "GPU rows (gpu-*) on adapter {adapter}: measured f32 rate {flops:.3e} flop/s; gpu-fast-{GPU_VIEWS}x{GPU_COLOURS} is {GPU_VIEWS} viewers x {GPU_COLOURS} colours in one dispatch, its times per hologram; gpu-wrp does its FFT on the CPU"
        );
    }

    // The summary: figures timed in full only.
    let timed: Vec<&Row> = rows.iter().filter(|r| !r.extrapolated()).collect();
    let largest = |m: Method| {
        timed
            .iter()
            .filter(|r| r.method == m && r.skip == Skip::None)
            .max_by_key(|r| r.points * r.geom.pixels())
            .copied()
    };
    let max_err = |m: Method, f: fn(&Row) -> f64| {
        timed
            .iter()
            .filter(|r| r.method == m && r.skip == Skip::None)
            .map(|r| f(r))
            .reduce(f64::max)
    };
    let head = largest(Method::Fast);
    // The untiled kernel and the AVX2 tiles on the fast row's own case.
    let same_case = |m: Method| {
        head.and_then(|h| {
            timed.iter().copied().find(|r| {
                r.method == m && r.skip == Skip::None && (r.points, r.geom) == (h.points, h.geom)
            })
        })
    };
    let untiled = same_case(Method::FastUntiled);
    let avx2 = same_case(Method::FastAvx2);
    let gemm_head = largest(Method::Gemm);
    let fast_rate = head.and_then(Row::evaluated_rate);
    let gemm_rate_ = gemm_head.and_then(Row::evaluated_rate);
    let model_err = models
        .iter()
        .filter(|m| m.physics == Physics::FresnelNyquist)
        .map(|m| m.rel_exact)
        .reduce(f64::max);
    let mut summary = serde_json::json!({
        "threads": rayon::current_num_threads(),
        "vector_unit": crate::peak::vector_unit(),
        "fma_peak_flops": ceilings.fma_peak_flops,
        "gemm_point_pixels_per_s": ceilings.gemm_macs,
        "fast_evaluated_point_pixels_per_s": fast_rate,
        "fast_fraction_of_fma_peak": fast_rate.map(|r| ceilings.fractions(r).0),
        "fast_fraction_of_gemm": fast_rate.map(|r| ceilings.fractions(r).1),
        "fast_case": head.map(Row::case),
        "fast_untiled_evaluated_point_pixels_per_s": untiled.and_then(Row::evaluated_rate),
        "fast_speedup_over_untiled": head.zip(untiled).map(|(f, u)| u.time_s / f.time_s),
        "fast_avx2_evaluated_point_pixels_per_s": avx2.and_then(Row::evaluated_rate),
        "fast_rel_l2_error": max_err(Method::Fast, |r| r.rel_model),
        "fast_rel_l2_error_vs_exact": max_err(Method::Fast, |r| r.rel_exact),
        "reference_rel_l2_error": max_err(Method::Reference, |r| r.rel_model),
        "fresnel_nyquist_model_rel_l2_vs_exact": model_err,
        "tiled_gemm_evaluated_point_pixels_per_s": gemm_rate_,
        "tiled_gemm_fraction_of_gemm": gemm_rate_.map(|r| ceilings.fractions(r).1),
        "tiled_gemm_case": gemm_head.map(Row::case),
        "tiled_gemm_rel_l2_error": max_err(Method::Gemm, |r| r.rel_model),
        "extrapolated_rows_left_out": rows.len() - timed.len(),
    });
    if let Some((adapter, flops)) = &gpu {
        let gpu_head = largest(Method::GpuBatch);
        let gpu_single = largest(Method::GpuFast);
        let gpu_rate = gpu_head.and_then(Row::evaluated_rate);
        let extra = serde_json::json!({
            "adapter": adapter,
            "gpu_f32_flops_measured": flops,
            "gpu_evaluated_point_pixels_per_s": gpu_rate,
            "gpu_fraction_of_f32": gpu_rate.map(|r| r * FLOPS_PER_PAIR / flops),
            "gpu_single_evaluated_point_pixels_per_s": gpu_single.and_then(Row::evaluated_rate),
            "gpu_case": gpu_head.map(|r| format!("{}, {GPU_VIEWS} viewers x {GPU_COLOURS} colours", r.case())),
            "gpu_colour_holograms_per_s_per_viewer": gpu_head.map(|r| 1.0 / (r.time_s * (GPU_VIEWS * GPU_COLOURS) as f64)),
            "gpu_rel_l2_error": max_err(Method::GpuFast, |r| r.rel_model).into_iter().chain(max_err(Method::GpuBatch, |r| r.rel_model)).reduce(f64::max),
            "gpu_wrp_rel_l2_error": max_err(Method::GpuWrp(1e-3), |r| r.rel_model),
        });
        if let (Some(m), serde_json::Value::Object(e)) = (summary.as_object_mut(), extra) {
            m.extend(e);
        }
    }
    let summary_text = serde_json::to_string_pretty(&summary)?;

    // One panel per workload: time against error, extrapolated points hollow.
    let mut panels: Vec<(String, Vec<PlotPoint>)> = Vec::new();
    for r in rows {
        let case = r.case();
        let at = match panels.iter().position(|(c, _)| *c == case) {
            Some(i) => i,
            None => {
                panels.push((case, Vec::new()));
                panels.len() - 1
            }
        };
        let series = if r.skip == Skip::None {
            r.method.family().to_string()
        } else {
            format!("fast+{}", r.skip.name())
        };
        panels[at].1.push(PlotPoint {
            series,
            time_s: r.time_s,
            error: r.rel_model,
            hollow: r.extrapolated(),
        });
    }
    plot_panels(
        &args.out.join("cgh_time_vs_error.png"),
        "relative L2 error vs Fresnel-Nyquist f64",
        &panels,
    )?;
    crate::write_outputs(
        &args.out,
        &[
            ("cgh.csv", csv),
            ("cgh-models.csv", models_csv),
            ("cgh.md", md.clone()),
            ("summary.json", summary_text.clone()),
        ],
    )?;
    print!("\n{md}");
    println!("{summary_text}");
    Ok(())
}
