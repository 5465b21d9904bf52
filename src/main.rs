//! `holorig`: the command line of the holographic AR rig.

mod bench;
mod calibrate;
mod cgh_cmd;
mod check_config;
mod devices;
mod inspect;
mod record;
mod rig_calib;
mod run;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "holorig",
    version,
    about = "Holographic AR from eight RGB-D cameras: fusion, per-viewer CGH, SLM output"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the live pipeline (sim, recordings or devices to the SLM outputs) until SIGTERM,
    /// SIGINT or --duration: sd_notify and journald under systemd, SIGHUP re-reads the rig
    /// file, Prometheus metrics on localhost, a status line on a terminal; with `[preview]` or
    /// --preview DIR, pictures of what it saw and showed (the demo: --config config/demo.toml).
    Run(run::RunArgs),
    /// Compute the hologram of a PLY point cloud (metres, hologram frame), encode it for an SLM,
    /// reconstruct it numerically and write PNGs, a report and optionally the field as .npy.
    Cgh(cgh_cmd::CghArgs),
    /// Show a device calibration's mode-specific intrinsics of both cameras and the depth to
    /// colour extrinsics (metres).
    Inspect(inspect::InspectArgs),
    /// Extrinsic calibration with the ChArUco target: the whole rig (`calibrate --source sim
    /// --board BOARD.toml --out extrinsics.toml`), or detection in single images (`detect`).
    Calibrate(calibrate::CalibrateArgs),
    /// Check a rig file (TOML): print a summary, or every error with its file, line, column and
    /// key, and fail.
    CheckConfig(check_config::CheckConfigArgs),
    /// Record Azure Kinect recordings (.mkv, one per camera) from the sim or the devices.
    Record(record::RecordArgs),
    /// The Azure Kinects on USB: serial, port path, speed, host controller, and warnings for
    /// cameras that share a controller or run at USB 2 speed.
    Devices {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Benchmarks: run time against error, compared in the same run; tables printed and saved.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Every CGH method and skip on the standard workloads (docs/conventions.md), against the f64
    /// reference.
    Cgh {
        /// Output directory for cgh.csv, cgh.md, summary.json and the plot.
        #[arg(long, default_value = "bench-out/cgh")]
        out: PathBuf,
        /// Point counts, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "10000,100000,1000000")]
        points: Vec<usize>,
        /// Holograms as WIDTHxHEIGHT@PITCH_M, comma separated (default: 1920x1080@8e-6 and
        /// 3840x2160@3.74e-6).
        #[arg(long, value_delimiter = ',')]
        geometry: Vec<String>,
        /// Seconds a case may take before it is timed on a subset and extrapolated.
        #[arg(long, default_value_t = 60.0)]
        budget_s: f64,
        /// Timed runs per case (the median is reported).
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Wavelength, metres.
        #[arg(long, default_value_t = 520e-9)]
        wavelength: f64,
        /// Distance of the object's centre from the hologram, metres.
        #[arg(long, default_value_t = 0.05)]
        distance: f64,
        /// Also run the GPU methods (wgpu, Vulkan) on the adapter that HOLORIG_GPU_ADAPTER names
        /// (part of its name; unset: the best one), with the adapter's measured f32 rate.
        #[arg(long)]
        gpu: bool,
        /// A quick run: 2000 points on a 960x540 @ 8 um hologram, 20 s per case, 2 runs
        /// (replaces --points, --geometry, --budget-s and --runs).
        #[arg(long)]
        quick: bool,
    },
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
        #[arg(long, default_value = "1920x1080", value_parser = parse_size)]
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
    },
}

/// `WIDTHxHEIGHT` in pixels.
fn parse_size(s: &str) -> anyhow::Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("size {s:?}: expected WIDTHxHEIGHT in pixels, e.g. 1920x1080");
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    let size = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if size.0 == 0 || size.1 == 0 {
        return Err(bad());
    }
    Ok(size)
}

#[cfg(feature = "gemm")]
fn parse_geometry(s: &str) -> anyhow::Result<holorig_cgh::HologramGeometry> {
    let bad =
        || anyhow::anyhow!("geometry {s:?}: expected WIDTHxHEIGHT@PITCH_M, e.g. 1920x1080@8e-6");
    let (size, pitch) = s.split_once('@').ok_or_else(bad)?;
    let (w, h) = size.split_once('x').ok_or_else(bad)?;
    let g = holorig_cgh::HologramGeometry {
        width: w.trim().parse().map_err(|_| bad())?,
        height: h.trim().parse().map_err(|_| bad())?,
        pitch_m: pitch.trim().parse().map_err(|_| bad())?,
    };
    if g.width == 0 || g.height == 0 || !(g.pitch_m > 0.0 && g.pitch_m < 1e-3) {
        return Err(bad());
    }
    Ok(g)
}

fn main() -> std::process::ExitCode {
    if std::env::var_os("K4A_ENABLE_LOG_TO_STDOUT").is_none() {
        // SAFETY: first thing in main, before any thread exists. The SDK's own logger would
        // write to stdout (holorig routes its messages to stderr); an explicit setting wins.
        unsafe { std::env::set_var("K4A_ENABLE_LOG_TO_STDOUT", "0") };
    }
    let cli = Cli::parse();
    // `holorig run` installs its logger itself, at its rig file's level and journal setting.
    if !matches!(cli.command, Command::Run(_)) {
        holorig_services::systemd::init_logging();
    }
    let result = match cli.command {
        Command::Run(args) => run::run(&args),
        Command::Cgh(args) => cgh_cmd::run(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Calibrate(args) => calibrate::run(&args),
        Command::Record(args) => record::run(&args),
        Command::CheckConfig(args) => check_config::run(&args),
        Command::Devices { json } => devices::run(json),
        Command::Bench {
            what:
                BenchWhat::Calib {
                    out,
                    runs,
                    seed,
                    quick,
                },
        } => bench::calib::run(&bench::calib::Args {
            out,
            runs,
            seed,
            gd_iterations: if quick { 2_000 } else { 200_000 },
            quick,
        }),
        Command::Bench {
            what:
                BenchWhat::Fusion {
                    out,
                    runs,
                    seed,
                    points,
                },
        } => bench::fusion::run(&bench::fusion::Args {
            out,
            runs,
            seed,
            point_budget: points,
        }),
        Command::Bench {
            what:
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
                },
        } => bench::soak::run(&bench::soak::Args {
            out,
            duration_s,
            warmup_s,
            window_s,
            viewers,
            hologram,
            point_budget: points,
            seed,
            loop_frames,
        }),
        Command::Bench {
            what:
                BenchWhat::Incremental {
                    out,
                    frames,
                    runs,
                    full_every,
                    quick,
                },
        } => {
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
            bench::incremental::run(&bench::incremental::Args {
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
            })
        }
        Command::Bench {
            what:
                BenchWhat::Cgh {
                    out,
                    points,
                    geometry,
                    budget_s,
                    runs,
                    wavelength,
                    distance,
                    gpu,
                    quick,
                },
        } => {
            #[cfg(feature = "gemm")]
            {
                geometry
                    .iter()
                    .map(|g| parse_geometry(g))
                    .collect::<anyhow::Result<Vec<_>>>()
                    .and_then(|parsed| {
                        let geometries = if quick {
                            vec![holorig_cgh::HologramGeometry {
                                width: 960,
                                height: 540,
                                pitch_m: 8e-6,
                            }]
                        } else if parsed.is_empty() {
                            bench::cgh::standard_geometries()
                        } else {
                            parsed
                        };
                        let (points, budget_s, runs) = if quick {
                            (vec![2000], 20.0, 2)
                        } else {
                            (points, budget_s, runs)
                        };
                        bench::cgh::run(&bench::cgh::Args {
                            out,
                            points,
                            geometries,
                            budget_s,
                            runs,
                            wavelength_m: wavelength,
                            distance_m: distance,
                            gpu,
                        })
                    })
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
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("holorig: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
