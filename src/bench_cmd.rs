//! `holorig bench ...`: the options of each benchmark, handed to `holorig-bench`.

use clap::Subcommand;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum BenchWhat {
    /// The shipped rig file's whole live pipeline once per CGH engine, side by side:
    /// holograms per second per viewer, latency, drops and the PSNR of what was shown.
    Run(crate::bench_run_cmd::RunBench),
    /// Every CGH method and skip on the standard workloads (docs/conventions.md), against the f64
    /// reference.
    Cgh(CghBench),
    /// Extrinsic calibration solvers on the standard synthetic rig with 0, 1 and 5 % wrong
    /// correspondences, and the markerless ones (ICP, feature start) on the rendered rig:
    /// held-out and pose errors against ground truth, ms per solve.
    Calib {
        /// Output directory for calib.md, calib.csv, summary.json and the plot.
        #[arg(long, default_value = "bench-out/calib")]
        out: PathBuf,
        /// Timed solves per case for the fast solvers (the median is reported).
        #[arg(long, default_value_t = 25)]
        runs: usize,
        /// Seed of the synthetic data.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// A quick run: the paper's gradient descent stops at 2,000 iterations instead of
        /// 200,000; the rendered rig's rows use smaller clouds, fewer features and ICP iterations.
        #[arg(long)]
        quick: bool,
    },
    /// Fusion of one capture set of the standard synthetic rig, noisy and noise-free: ms per
    /// step, points, removal against ground truth, normal errors, density uniformity.
    Fusion {
        /// Output directory for fusion.md, fusion.csv and summary.json.
        #[arg(long, default_value = "bench-out/fusion")]
        out: PathBuf,
        /// Timed fusions per case (the median is reported).
        #[arg(long, default_value_t = 15)]
        runs: usize,
        /// Rig seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Point budget of the fused cloud.
        #[arg(long, default_value_t = 200_000)]
        points: usize,
    },
    /// A small object turning in front of a larger static body: the hologram recomputed every
    /// frame, updated incrementally, and over an unchanged scene; ms, point-pixels, and the
    /// incremental field's error against a full recompute and the f64 reference.
    Incremental {
        /// Output directory for incremental.md, incremental.csv and summary.json.
        #[arg(long, default_value = "bench-out/incremental")]
        out: PathBuf,
        /// Frames per run.
        #[arg(long, default_value_t = 60)]
        frames: usize,
        /// Timed runs (the median is reported).
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Incremental updates between full recomputes.
        #[arg(long, default_value_t = 50)]
        full_every: u32,
        /// A quick run: 480x270 @ 8 um, 2000 static and 100 moving points, 12 frames, 1 run,
        /// a full recompute every 5 updates (replaces --frames, --runs and --full-every).
        #[arg(long)]
        quick: bool,
    },
    /// The standard synthetic rig (8 cameras, 30 fps) through the live pipeline for a long
    /// time: resident memory, queues, drops and capture-to-SLM latency window by window.
    Soak {
        /// Output directory for soak.md, soak.csv and summary.json.
        #[arg(long, default_value = "bench-out/soak")]
        out: PathBuf,
        /// Length of the run, seconds.
        #[arg(long, default_value_t = 600.0)]
        duration_s: f64,
        /// Seconds at the start left out of the figures.
        #[arg(long, default_value_t = 30.0)]
        warmup_s: f64,
        /// Length of one reported window, seconds.
        #[arg(long, default_value_t = 60.0)]
        window_s: f64,
        /// Viewers, one null SLM output each.
        #[arg(long, default_value_t = 3)]
        viewers: usize,
        /// Hologram size, WIDTHxHEIGHT pixels (8 um pitch, the rig file's wavelengths).
        #[arg(long, default_value = "1920x1080", value_parser = crate::args::resolution)]
        hologram: (u32, u32),
        /// Point budget of the fused cloud.
        #[arg(long, default_value_t = 12_000)]
        points: usize,
        /// Seed of the synthetic rig.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Frames each camera renders first and then plays in a loop at 30 fps (0: render
        /// every frame live, which a small machine does far slower than 30 fps).
        #[arg(long, default_value_t = 8)]
        loop_frames: usize,
        /// The progress watchdog's limit, seconds (0: off): a stage with work that finishes
        /// nothing this long is reported, and its thread dump written into --out.
        #[arg(long, default_value_t = 30.0)]
        stage_stall_s: f64,
    },
    /// The hop of a split rig ([distribution]): fused clouds from the fusion host's publish
    /// stage to a CGH host's decoded ring over Zenoh, per link setting (loopback; a 1 Gbit/s
    /// limit with and without loss in a network namespace, as root), against the one-process
    /// pipeline's handoff: clouds per second, bytes per cloud, p50/p99 latency and drops.
    Distributed(DistributedBench),
}

/// `holorig bench distributed`'s options.
#[derive(clap::Args)]
pub struct DistributedBench {
    /// Output directory for distributed.md, distributed.csv and summary.json.
    #[arg(long, default_value = "bench-out/distributed")]
    pub out: PathBuf,
    /// Cloud sizes, points, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "100000,300000")]
    pub points: Vec<usize>,
    /// Seconds each row sends for.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Clouds per second offered.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Runs of every row (medians reported).
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Leave out the rows in a network namespace (they need root, iproute2, nftables).
    #[arg(long)]
    pub no_netns: bool,
    /// Internal: run the namespace's half of a limited row and write its figures here.
    #[arg(long, hide = true)]
    pub child_json: Option<PathBuf>,
}

/// `holorig bench cgh`'s options.
#[derive(clap::Args)]
pub struct CghBench {
    /// Output directory for cgh.csv, cgh.md, summary.json and the plot.
    #[arg(long, default_value = "bench-out/cgh")]
    pub out: PathBuf,
    /// Point counts, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "10000,100000,1000000")]
    pub points: Vec<usize>,
    /// Holograms as WIDTHxHEIGHT@PITCH_M, comma separated (default: 1920x1080@8e-6 and
    /// 3840x2160@3.74e-6).
    #[arg(long, value_delimiter = ',', value_parser = crate::args::geometry)]
    pub geometry: Vec<holorig_cgh::HologramGeometry>,
    /// Seconds a case may take before it is timed on a subset and extrapolated.
    #[arg(long, default_value_t = 60.0)]
    pub budget_s: f64,
    /// Timed runs per case (the median is reported).
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Wavelength, metres.
    #[arg(long, default_value_t = 520e-9)]
    pub wavelength: f64,
    /// Distance of the object's centre from the hologram, metres.
    #[arg(long, default_value_t = 0.05)]
    pub distance: f64,
    /// Also run the GPU methods (wgpu, Vulkan) on the adapter that HOLORIG_GPU_ADAPTER names
    /// (part of its name; unset: the best one), with the adapter's measured f32 rate.
    #[arg(long)]
    pub gpu: bool,
    /// A quick run: 2000 points on a 960x540 @ 8 um hologram, 20 s per case, 2 runs
    /// (replaces --points, --geometry, --budget-s and --runs).
    #[arg(long)]
    pub quick: bool,
}

/// Run the benchmark `what` names.
pub fn run(what: BenchWhat) -> anyhow::Result<()> {
    match what {
        BenchWhat::Calib {
            out,
            runs,
            seed,
            quick,
        } => Ok(holorig_bench::calib::run(&holorig_bench::calib::Args {
            out,
            runs,
            seed,
            gd_iterations: if quick { 2_000 } else { 200_000 },
            quick,
        })?),
        BenchWhat::Fusion {
            out,
            runs,
            seed,
            points,
        } => Ok(holorig_bench::fusion::run(&holorig_bench::fusion::Args {
            out,
            runs,
            seed,
            point_budget: points,
        })?),
        BenchWhat::Soak {
            out,
            duration_s,
            warmup_s,
            window_s,
            viewers,
            hologram,
            points,
            seed,
            loop_frames,
            stage_stall_s,
        } => Ok(holorig_bench::soak::run(&holorig_bench::soak::Args {
            out,
            duration_s,
            warmup_s,
            window_s,
            viewers,
            hologram,
            point_budget: points,
            seed,
            loop_frames,
            stage_stall_s,
        })?),
        BenchWhat::Incremental {
            out,
            frames,
            runs,
            full_every,
            quick,
        } => incremental(out, frames, runs, full_every, quick),
        BenchWhat::Distributed(a) => {
            if let Some(json) = &a.child_json {
                let n = a.points.first().copied().unwrap_or(100_000);
                return Ok(holorig_bench::distributed::run_child(
                    json, n, a.seconds, a.fps,
                )?);
            }
            Ok(holorig_bench::distributed::run(
                &holorig_bench::distributed::Args {
                    out: a.out,
                    points: a.points,
                    seconds: a.seconds,
                    fps: a.fps,
                    runs: a.runs,
                    no_netns: a.no_netns,
                },
            )?)
        }
        BenchWhat::Cgh(args) => cgh(args),
        BenchWhat::Run(args) => crate::bench_run_cmd::run(args),
    }
}

/// `holorig bench incremental`, `--quick` replacing the sizes.
fn incremental(
    out: PathBuf,
    frames: usize,
    runs: usize,
    full_every: u32,
    quick: bool,
) -> anyhow::Result<()> {
    let (geometry, static_points, moving_points) = if quick {
        ((480, 270), 2000, 100)
    } else {
        ((960, 540), 10_000, 500)
    };
    let (frames, runs, full_every) = if quick {
        (12, 1, 5)
    } else {
        (frames, runs, full_every)
    };
    holorig_bench::incremental::run(&holorig_bench::incremental::Args {
        out,
        geometry: holorig_cgh::HologramGeometry {
            width: geometry.0,
            height: geometry.1,
            pitch_m: 8e-6,
        },
        static_points,
        moving_points,
        frames,
        runs,
        incremental: holorig_cgh::IncrementalConfig {
            full_every,
            ..holorig_cgh::IncrementalConfig::default()
        },
    })?;
    Ok(())
}

/// `holorig bench cgh`, `--quick` replacing the workloads; refused without the gemm feature.
fn cgh(args: CghBench) -> anyhow::Result<()> {
    let CghBench {
        out,
        points,
        geometry,
        budget_s,
        runs,
        wavelength,
        distance,
        gpu,
        quick,
    } = args;
    #[cfg(feature = "gemm")]
    {
        let geometries = if quick {
            vec![holorig_cgh::HologramGeometry {
                width: 960,
                height: 540,
                pitch_m: 8e-6,
            }]
        } else if geometry.is_empty() {
            holorig_bench::cgh::standard_geometries()
        } else {
            geometry
        };
        let (points, budget_s, runs) = if quick {
            (vec![2000], 20.0, 2)
        } else {
            (points, budget_s, runs)
        };
        holorig_bench::cgh::run(&holorig_bench::cgh::Args {
            out,
            points,
            geometries,
            budget_s,
            runs,
            wavelength_m: wavelength,
            distance_m: distance,
            gpu,
        })?;
        Ok(())
    }
    #[cfg(not(feature = "gemm"))]
    {
        let _ = (
            out, points, geometry, budget_s, runs, wavelength, distance, gpu, quick,
        );
        Err(anyhow::anyhow!(
            "this holorig was built without the gemm feature, which the CGH benchmark needs: build it with `cargo build --release`"
        ))
    }
}
