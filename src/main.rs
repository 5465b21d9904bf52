//! `holorig`: the command line of the holographic AR rig.

mod args;
mod bench_cmd;
mod bench_run_cmd;
mod calibrate;
mod cgh_cmd;
mod check_config;
mod devices;
mod inspect;
mod record;
mod run;

use clap::{Parser, Subcommand};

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
        what: bench_cmd::BenchWhat,
    },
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
        Command::Bench { what } => bench_cmd::run(what),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("holorig: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
