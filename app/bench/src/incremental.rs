//! `holorig bench incremental`: a scene where a small object turns in front of a larger static
//! body, over many frames: the hologram recomputed every frame, updated incrementally (the
//! points that came and went), and an unchanged scene; ms and point-pixels per frame, and the
//! incremental field's error against a full recompute (f32) and the f64 reference.

use crate::{Result, median};
use holorig_cgh::{
    CghPoint, Complex32, Complex64, FresnelCgh, HologramGeometry, IncrementalConfig,
    IncrementalField, Model, UpdateKind, Zone, reference_at, relative_l2,
};
use holorig_core::rng::Rng;
use holorig_core::step::Context;
use serde_json::json;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// Options of `holorig bench incremental`.
pub struct Args {
    /// Output directory.
    pub out: PathBuf,
    /// The hologram.
    pub geometry: HologramGeometry,
    /// Points of the static body.
    pub static_points: usize,
    /// Points of the moving object.
    pub moving_points: usize,
    /// Frames per run.
    pub frames: usize,
    /// Timed runs (the median of their per-frame means is reported).
    pub runs: usize,
    /// The incremental field's settings.
    pub incremental: IncrementalConfig,
}

const LAMBDA_M: f64 = 520e-9;
/// Distance of the scene from the hologram, metres.
const DEPTH_M: f64 = 0.02;
/// Turn of the moving object per frame, radians.
const TURN_RAD: f64 = 0.05;
/// Sampled pixels for the f64 reference.
const REF_PIXELS: usize = 400;

/// The scene's frames as hologram-frame points: a static dome (left) and a small ring that
/// turns about its own axis (right). The static points are bit-identical from frame to frame.
struct Scene {
    fixed: Vec<CghPoint>,
    ring: Vec<(f64, f32)>,
    half_w_m: f64,
}

impl Scene {
    fn new(geom: &HologramGeometry, static_points: usize, moving_points: usize) -> Self {
        let mut rng = Rng::new(5);
        let half_w_m = 0.5 * f64::from(geom.width) * geom.pitch_m;
        let half_h_m = 0.5 * f64::from(geom.height) * geom.pitch_m;
        let r = 0.7 * half_h_m;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        // A Fibonacci lattice on the dome facing the hologram.
        let fixed = (0..static_points)
            .map(|i| {
                let c = 1.0 - (i as f64 + 0.5) / static_points as f64;
                let s = (1.0 - c * c).sqrt();
                let phi = golden * i as f64;
                CghPoint {
                    x_m: -0.3 * half_w_m + r * s * phi.cos(),
                    y_m: r * s * phi.sin(),
                    z_m: DEPTH_M - r * c,
                    amplitude: rng.range(0.5, 1.0) as f32,
                }
            })
            .collect();
        let ring = (0..moving_points)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / moving_points as f64;
                (a, rng.range(0.5, 1.0) as f32)
            })
            .collect();
        Self {
            fixed,
            ring,
            half_w_m,
        }
    }

    /// Frame `f`'s points into `out` (the static ones first).
    fn frame(&self, f: usize, out: &mut Vec<CghPoint>) {
        out.clear();
        out.extend_from_slice(&self.fixed);
        let r = 0.15 * self.half_w_m;
        let turn = TURN_RAD * f as f64;
        for &(a, amplitude) in &self.ring {
            // A ring tilted 60 degrees about x, turning about its own axis.
            let (s, c) = (a + turn).sin_cos();
            let (x, y0) = (r * c, r * s);
            out.push(CghPoint {
                x_m: 0.6 * self.half_w_m + x,
                y_m: y0 * 0.5,
                z_m: DEPTH_M - 0.003 + y0 * 0.866,
                amplitude,
            });
        }
    }
}

/// Per-frame figures of one mode over one run.
#[derive(Default)]
struct RunFigures {
    ms_per_frame: f64,
    point_pixels_per_frame: f64,
}

fn rel_l2_sampled(
    a: &[Complex32],
    width: u32,
    pixels: &[(u32, u32)],
    reference: &[Complex64],
) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (&(u, v), r) in pixels.iter().zip(reference) {
        let x = a[v as usize * width as usize + u as usize];
        let x = Complex64::new(f64::from(x.re), f64::from(x.im));
        num += (x - r).norm_sqr();
        den += r.norm_sqr();
    }
    (num / den.max(f64::MIN_POSITIVE)).sqrt()
}

/// Which way a run brings the field up to date.
#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Full,
    Incremental,
    Static,
    /// A measuring field (`incremental = "auto"`) on the turning scene.
    Auto,
    /// Recomputed every frame, the scene jittered everywhere (depth noise: every point new).
    NoisyFull,
    /// A measuring field on the jittered scene: it stands by.
    NoisyAuto,
}

/// The budget the measuring field holds its drift to (the rig file's default).
const AUTO_MIN_PSNR_DB: f64 = holorig_cgh::DEFAULT_MIN_PSNR_DB;

/// Frame `f`'s points moved by a frame-dependent sub-nanometre depth jitter: the same scene,
/// every point a new one (as a depth camera's noise makes it).
fn jitter(f: usize, points: &mut [CghPoint]) {
    for (i, p) in points.iter_mut().enumerate() {
        p.z_m += 1e-10 * ((f * 7919 + i * 104_729) % 997) as f64;
    }
}

fn time_mode(args: &Args, scene: &Scene, mode: Mode) -> Result<RunFigures> {
    let g = &args.geometry;
    let mut points = Vec::new();
    let mut field = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let mut cgh = FresnelCgh::new();
    let measuring = matches!(mode, Mode::Auto | Mode::NoisyAuto);
    let mut inc = IncrementalField::new(IncrementalConfig {
        min_psnr_db: measuring.then_some(AUTO_MIN_PSNR_DB),
        ..args.incremental
    })?;
    let noisy = matches!(mode, Mode::NoisyFull | Mode::NoisyAuto);
    // Frame 0 outside the clock: every mode starts from a computed field (and warm buffers).
    scene.frame(0, &mut points);
    cgh.compute(&points, g, LAMBDA_M, Zone::Nyquist, &mut field)?;
    inc.update(&points, g, LAMBDA_M, Zone::Nyquist)?;
    let mut pp = 0u64;
    let t0 = Instant::now();
    for f in 1..=args.frames {
        if mode != Mode::Static {
            scene.frame(f, &mut points);
        }
        if noisy {
            jitter(f, &mut points);
        }
        pp += match mode {
            Mode::Full | Mode::NoisyFull => {
                cgh.compute(&points, g, LAMBDA_M, Zone::Nyquist, &mut field)?
                    .point_pixels
            }
            Mode::Incremental | Mode::Static | Mode::Auto | Mode::NoisyAuto => {
                inc.update(&points, g, LAMBDA_M, Zone::Nyquist)?
                    .point_pixels
            }
        };
    }
    let n = args.frames as f64;
    Ok(RunFigures {
        ms_per_frame: t0.elapsed().as_secs_f64() * 1e3 / n,
        point_pixels_per_frame: pp as f64 / n,
    })
}

/// One frame of the untimed error pass.
struct FrameError {
    frame: usize,
    kind: UpdateKind,
    added: usize,
    removed: usize,
    rel_l2_vs_full: f64,
}

/// Incremental and full side by side, untimed: the error after every frame, and against the
/// f64 reference on sampled pixels after the last one.
fn errors(args: &Args, scene: &Scene) -> Result<(Vec<FrameError>, f64, f64)> {
    let g = &args.geometry;
    let mut points = Vec::new();
    let mut field = vec![Complex32::new(0.0, 0.0); g.pixels()];
    let mut cgh = FresnelCgh::new();
    let mut inc = IncrementalField::new(args.incremental)?;
    let mut out = Vec::new();
    for f in 0..=args.frames {
        scene.frame(f, &mut points);
        let s = inc.update(&points, g, LAMBDA_M, Zone::Nyquist)?;
        cgh.compute(&points, g, LAMBDA_M, Zone::Nyquist, &mut field)?;
        out.push(FrameError {
            frame: f,
            kind: s.kind,
            added: s.added,
            removed: s.removed,
            rel_l2_vs_full: relative_l2(inc.field(), &field),
        });
    }
    let mut rng = Rng::new(11);
    let pixels: Vec<(u32, u32)> = (0..REF_PIXELS)
        .map(|_| {
            (
                (rng.uniform() * f64::from(g.width)) as u32 % g.width,
                (rng.uniform() * f64::from(g.height)) as u32 % g.height,
            )
        })
        .collect();
    let reference = reference_at(&points, g, LAMBDA_M, Model::Fresnel, Zone::Nyquist, &pixels)?;
    Ok((
        out,
        rel_l2_sampled(inc.field(), g.width, &pixels, &reference),
        rel_l2_sampled(&field, g.width, &pixels, &reference),
    ))
}

/// Run the benchmark, print the table and write incremental.md, incremental.csv and
/// summary.json into `args.out`.
pub fn run(args: &Args) -> Result<()> {
    crate::ensure!(
        args.frames > 0 && args.runs > 0,
        "frames and runs must be > 0"
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let scene = Scene::new(&args.geometry, args.static_points, args.moving_points);
    let modes = [
        (Mode::Full, "full recompute"),
        (Mode::Incremental, "incremental"),
        (Mode::Static, "unchanged scene"),
        (Mode::Auto, "auto"),
        (Mode::NoisyFull, "full recompute (noisy scene)"),
        (Mode::NoisyAuto, "auto (noisy scene)"),
    ];
    let mut ms = vec![Vec::new(); modes.len()];
    let mut pp = vec![0.0; modes.len()];
    let bar = crate::progress_bar(
        (args.runs * modes.len()) as u64,
        "holorig bench incremental: runs",
    );
    for _ in 0..args.runs {
        for (k, (mode, name)) in modes.iter().enumerate() {
            bar.set_message(*name);
            let r = time_mode(args, &scene, *mode)?;
            ms[k].push(r.ms_per_frame);
            pp[k] = r.point_pixels_per_frame;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let ms: Vec<f64> = ms.into_iter().map(median).collect();
    let (per_frame, inc_vs_ref, full_vs_ref) = errors(args, &scene)?;
    let max_err = per_frame
        .iter()
        .map(|e| e.rel_l2_vs_full)
        .fold(0.0, f64::max);
    let last_err = per_frame.last().map_or(0.0, |e| e.rel_l2_vs_full);
    let fulls = per_frame
        .iter()
        .skip(1)
        .filter(|e| e.kind == UpdateKind::Full)
        .count();

    let g = &args.geometry;
    let mut md = String::new();
    writeln!(
        md,
        "# Incremental CGH\n\n{}x{} hologram at {} um, {} nm, Nyquist zones; {} static points (a dome) and {} moving ones (a ring turning {} rad per frame), {} frames, median of {} runs, {} threads. Incremental: full recompute every {} updates or above {} of the points changed ({} periodic recomputes in these frames). Auto: a measuring field (the rig file's `incremental = \"auto\"`, drift held above {} dB): the cheaper of a diff and a recompute as timed, standby while the scene changes everywhere. The noisy scene: the same scene with every point's depth jittered by under 0.1 nm each frame (as depth noise makes every point new).\n",
        g.width,
        g.height,
        g.pitch_m * 1e6,
        LAMBDA_M * 1e9,
        args.static_points,
        args.moving_points,
        TURN_RAD,
        args.frames,
        args.runs,
        rayon::current_num_threads(),
        args.incremental.full_every,
        args.incremental.max_change_fraction,
        fulls,
        AUTO_MIN_PSNR_DB
    )?;
    writeln!(
        md,
        "| mode | ms per frame | point-pixels per frame | speed-up vs full (noisy rows: vs the noisy scene's) | rel. L2 vs full f32 (max over frames) | rel. L2 vs f64 reference (last frame, {REF_PIXELS} pixels) |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    let errs = [
        (0.0, full_vs_ref),
        (max_err, inc_vs_ref),
        (0.0, f64::NAN),
        (f64::NAN, f64::NAN),
        (0.0, f64::NAN),
        (f64::NAN, f64::NAN),
    ];
    let mut csv = String::from(
        "mode,ms_per_frame,point_pixels_per_frame,speedup_vs_full,rel_l2_vs_full_max,rel_l2_vs_reference\n",
    );
    let dash = |e: f64| {
        if e.is_nan() {
            "-".to_string()
        } else {
            format!("{e:.2e}")
        }
    };
    for (k, (mode, name)) in modes.iter().enumerate() {
        // The noisy scene's rows against its own recompute.
        let reference = if matches!(mode, Mode::NoisyFull | Mode::NoisyAuto) {
            ms[4]
        } else {
            ms[0]
        };
        let speedup = reference / ms[k];
        let (e_full, e_ref) = errs[k];
        writeln!(
            md,
            "| {name} | {:.3} | {:.3e} | {speedup:.2}x | {} | {} |",
            ms[k],
            pp[k],
            dash(e_full),
            dash(e_ref)
        )?;
        writeln!(
            csv,
            "{name},{:.4},{:.0},{speedup:.3},{e_full:.3e},{e_ref:.3e}",
            ms[k], pp[k]
        )?;
    }
    writeln!(
        md,
        "\nThe incremental field's relative L2 error against a full f32 recompute, per frame (0 = a full recompute):\n"
    )?;
    writeln!(md, "| frame | update | added | removed | rel. L2 vs full |")?;
    writeln!(md, "|---|---|---|---|---|")?;
    csv.push_str("\nframe,update,added,removed,rel_l2_vs_full\n");
    for e in &per_frame {
        let kind = format!("{:?}", e.kind).to_lowercase();
        writeln!(
            csv,
            "{},{kind},{},{},{:.3e}",
            e.frame, e.added, e.removed, e.rel_l2_vs_full
        )?;
        // The table shows every 10th frame and every recompute; the CSV holds them all.
        if e.frame % 10 == 0 || e.kind == UpdateKind::Full || e.frame == args.frames {
            writeln!(
                md,
                "| {} | {kind} | {} | {} | {:.2e} |",
                e.frame, e.added, e.removed, e.rel_l2_vs_full
            )?;
        }
    }
    print!("{md}");
    let summary = json!({
        "threads": rayon::current_num_threads(),
        "width": g.width,
        "height": g.height,
        "pitch_m": g.pitch_m,
        "static_points": args.static_points,
        "moving_points": args.moving_points,
        "frames": args.frames,
        "runs": args.runs,
        "full_every": args.incremental.full_every,
        "max_change_fraction": args.incremental.max_change_fraction,
        "full_ms": ms[0],
        "incremental_ms": ms[1],
        "static_scene_ms": ms[2],
        "incremental_speedup": ms[0] / ms[1],
        "point_pixels_full": pp[0],
        "point_pixels_incremental": pp[1],
        "point_pixels_static": pp[2],
        "auto_ms": ms[3],
        "auto_speedup": ms[0] / ms[3],
        "noisy_full_ms": ms[4],
        "noisy_auto_ms": ms[5],
        "noisy_auto_over_full": ms[5] / ms[4],
        "point_pixels_noisy_full": pp[4],
        "point_pixels_noisy_auto": pp[5],
        "incremental_rel_l2_error": max_err,
        "incremental_rel_l2_error_last": last_err,
        "incremental_rel_l2_vs_reference": inc_vs_ref,
        "full_rel_l2_vs_reference": full_vs_ref,
    });
    crate::write_outputs(
        &args.out,
        &[
            ("incremental.md", md),
            ("incremental.csv", csv),
            ("summary.json", serde_json::to_string_pretty(&summary)?),
        ],
    )
}
