//! `holorig bench ...`: benchmarks that print and save their tables.

pub mod calib;
mod calib_scene;
#[cfg(feature = "gemm")]
pub mod cgh;
pub mod fusion;
pub mod incremental;
pub mod plot;
pub mod soak;
#[cfg(feature = "gemm")]
pub mod workload;

use anyhow::Context as _;

/// Write a benchmark's text outputs (file name, contents) into `dir` and say where.
pub fn write_outputs(dir: &std::path::Path, files: &[(&str, String)]) -> anyhow::Result<()> {
    for (name, text) in files {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    }
    println!("wrote {}", dir.display());
    Ok(())
}
