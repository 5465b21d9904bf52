//! `holorig bench run`: its options, handed to `holorig_bench::live`.

use std::path::PathBuf;

/// Options of `holorig bench run`.
#[derive(clap::Args)]
pub struct RunBench {
    /// Output directory for run.md, run.csv and summary.json.
    #[arg(long, default_value = "bench-out/run")]
    out: PathBuf,
    /// Seconds each engine runs, the warm-up included.
    #[arg(long, default_value_t = 40.0)]
    duration_s: f64,
    /// Seconds at the start of each engine's run left out of the figures.
    #[arg(long, default_value_t = 10.0)]
    warmup_s: f64,
    /// The engines, comma-separated: METHOD on the CPU or gpu-METHOD on the GPU (the adapter
    /// `HOLORIG_GPU_ADAPTER` names, else the best one); `fast`, the reference, first.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "fast,auto,wrp,layers,gpu-fast,gpu-auto"
    )]
    engines: Vec<String>,
    /// The hologram's size, WIDTHxHEIGHT (default: the rig file's).
    #[arg(long, value_parser = crate::args::resolution)]
    hologram: Option<(u32, u32)>,
    /// The rig file (default: the shipped one); its synthetic cameras are made endless.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Runs per engine, in turn; the medians are reported.
    #[arg(long, default_value_t = 3)]
    runs: usize,
}

/// Runs `holorig bench run`.
pub fn run(args: RunBench) -> anyhow::Result<()> {
    Ok(holorig_bench::live::run(&holorig_bench::live::Args {
        out: args.out,
        duration_s: args.duration_s,
        warmup_s: args.warmup_s,
        engines: args.engines,
        hologram: args.hologram,
        config: args.config,
        runs: args.runs,
    })?)
}
