//! `holorig`: the command line of the holographic AR rig.

mod cgh_cmd;
mod demo;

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
    /// Run the whole chain on the synthetic eight-camera rig for three viewers and write
    /// previews, the fused cloud, holograms and their reconstructions.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "demo-out")]
        out: PathBuf,
        /// A rig file (TOML); the built-in defaults otherwise (see config/demo.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Frames per camera (overrides the rig file).
        #[arg(long)]
        frames: Option<u64>,
        /// Seed (overrides the rig file).
        #[arg(long)]
        seed: Option<u64>,
        /// Point budget of the fused cloud (overrides the rig file).
        #[arg(long)]
        points: Option<usize>,
    },
    /// Compute the hologram of a PLY point cloud (metres, hologram frame), encode it for an SLM,
    /// reconstruct it numerically and write PNGs, a report and optionally the field as .npy.
    Cgh(cgh_cmd::CghArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo {
            out,
            config,
            frames,
            seed,
            points,
        } => demo::run(&demo::DemoArgs {
            out,
            config,
            frames,
            seed,
            points,
        }),
        Command::Cgh(args) => cgh_cmd::run(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("holorig: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
