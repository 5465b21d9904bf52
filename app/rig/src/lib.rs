//! The appliance assembled from its rig file: a [`holorig_config::Rig`] turned into sources
//! (the synthetic rig, recordings or Azure Kinects), the pipeline's configuration, SLM outputs
//! and fault drills ([`prepare`], [`slm_sinks`], [`inject_faults`]), what changes live on a
//! reload ([`reload::diff_rig`]), the preview of a run ([`preview`]) and its report to the
//! operator ([`report`]). `holorig run` and the end-to-end tests call it the same way.

mod assemble;
pub mod distribute;
mod faults;
mod outputs;
pub mod preview;
pub mod reload;
pub mod report;
pub mod sources;

pub use assemble::{
    DEFAULT_RIG, DEFAULT_RIG_NAME, Prepared, device_config, device_plan, empty_scene_frames, load,
    pipeline_config, prepare, prepare_for, sim_grouping, sim_rig, viewer_name,
};
pub use faults::inject_faults;
pub use outputs::{gamma_lut, slm_geometry, slm_sinks};

/// Why a rig could not be assembled.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The rig file does not load: every error, located.
    #[error("{0}")]
    File(String),
    /// A value of the rig file that cannot be used, located where the file sets it.
    #[error("{0}")]
    Located(holorig_config::Located),
    /// The extrinsics file does not load.
    #[error(transparent)]
    Extrinsics(#[from] holorig_config::ConfigError),
    /// The synthetic rig could not be built (its calibration missing or unreadable).
    #[error(transparent)]
    Sim(#[from] holorig_sim::rig::RigError),
    /// A preview picture or cloud could not be written.
    #[error(transparent)]
    Image(#[from] holorig_core::image_io::ImageError),
    /// The preview's cloud could not be written.
    #[error(transparent)]
    Ply(#[from] holorig_core::ply::PlyError),
    /// The preview's reconstruction failed.
    #[error(transparent)]
    Cgh(#[from] holorig_cgh::CghError),
    /// A thread or file call failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A step failed: what it was, and why.
    #[error(transparent)]
    Step(#[from] holorig_core::step::StepError),
    /// Refused as it stands.
    #[error("{0}")]
    Refused(String),
}

impl From<holorig_config::Located> for RigError {
    fn from(l: holorig_config::Located) -> Self {
        Self::Located(l)
    }
}

/// The assembly's result.
pub type Result<T, E = RigError> = std::result::Result<T, E>;

pub(crate) use holorig_core::step::Context;

/// Return a [`RigError::Refused`] with a formatted message.
macro_rules! bail {
    ($($t:tt)*) => {
        return Err($crate::RigError::Refused(format!($($t)*)))
    };
}
pub(crate) use bail;

/// A fresh scratch directory of this test process, `name` in its name, removed when the
/// guard drops (a failing test's too).
#[cfg(test)]
pub(crate) fn scratch(name: &str) -> holorig_core::scratch::ScratchDir {
    holorig_core::scratch::ScratchDir::new(&format!("rig-{name}")).expect("scratch directory")
}
