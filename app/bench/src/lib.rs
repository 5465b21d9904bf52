//! The benchmarks of `holorig bench ...`: every stage measured as run time against error, each
//! against a reference in the same run, tables printed and saved (Markdown, CSV, a JSON summary
//! and plots).

pub mod calib;
mod calib_scene;
#[cfg(feature = "gemm")]
pub mod cgh;
#[cfg(feature = "gemm")]
mod cgh_plot;
pub mod distributed;
pub mod exact;
pub mod fusion;
pub mod incremental;
pub mod live;
pub mod peak;
pub mod plot;
pub mod soak;
#[cfg(feature = "gemm")]
pub mod workload;

use holorig_core::step::Context as _;

/// Why a benchmark could not run or finish.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A step failed: what it was, and why.
    #[error(transparent)]
    Step(#[from] holorig_core::step::StepError),
    /// A table or report could not be formatted.
    #[error("formatting a table: {0}")]
    Format(#[from] std::fmt::Error),
    /// A file could not be written.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A summary could not be serialised.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// A CGH method failed.
    #[error(transparent)]
    Cgh(#[from] holorig_cgh::CghError),
    /// The GPU could not be opened or failed.
    #[error(transparent)]
    Gpu(#[from] holorig_cgh_gpu::GpuError),
    /// A calibration solver failed.
    #[error(transparent)]
    Calib(#[from] holorig_calib::CalibError),
    /// The markerless start failed.
    #[error(transparent)]
    Markerless(#[from] holorig_charuco::markerless::MarkerlessError),
    /// The calibration target's textures could not be made.
    #[error(transparent)]
    Texture(#[from] holorig_sim::target::TextureError),
    /// A picture could not be written.
    #[error(transparent)]
    Image(#[from] holorig_core::image_io::ImageError),
    /// The pipeline did not start.
    #[error(transparent)]
    Pipeline(#[from] holorig_pipeline::PipelineError),
    /// The rig file could not be assembled.
    #[error(transparent)]
    Rig(#[from] holorig_rig::RigError),
    /// A calibration from rendered images failed.
    #[error(transparent)]
    Calibrate(#[from] holorig_calibrate::CalibrateError),
    /// The benchmark's own check failed, or its options are out of range.
    #[error("{0}")]
    Refused(String),
}

/// A benchmark's result.
pub type Result<T, E = BenchError> = std::result::Result<T, E>;

/// Return a [`BenchError::Refused`] with a formatted message.
macro_rules! bail {
    ($($t:tt)*) => {
        return Err($crate::BenchError::Refused(format!($($t)*)))
    };
}
pub(crate) use bail;

/// [`bail!`] unless `cond` holds.
macro_rules! ensure {
    ($cond:expr, $($t:tt)*) => {
        if !$cond {
            $crate::bail!($($t)*);
        }
    };
}
pub(crate) use ensure;

pub(crate) use holorig_rig::report::progress_bar;

/// The median of `v`, its upper middle for an even count (NaN when empty).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The median of `v`, the mean of the two middle values for an even count (NaN when empty).
pub(crate) fn median_midpoint(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Write a benchmark's text outputs (file name, contents) into `dir` and say where.
pub fn write_outputs(dir: &std::path::Path, files: &[(&str, String)]) -> Result<()> {
    for (name, text) in files {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    }
    println!("wrote {}", dir.display());
    Ok(())
}
