//! The safe layer over the Azure Kinect SDK (through `holorig-k4a-sys`): lengths in metres at
//! this crate's boundary, typed errors, the SDK loaded once per process.
//!
//! - [`sdk`]: loading and the shared handle.
//! - [`calibration`]: the SDK's own calibration from a raw blob, and its point conversions
//!   (the oracle that holorig's camera model is tested against).
//!
//! - [`config`]: a device's streaming configuration, typed, with the SDK's rules checked.
//! - `device`: open devices by serial, stream captures, read calibration and temperature
//!   (built only with the SDK's headers: it is SDK calls throughout).
//! - [`rig`]: up to nine devices on a wired sync cable: roles, staggered delays, start order.

pub mod calibration;
pub mod config;
#[cfg(not(k4a_headers_missing))]
pub mod device;
pub mod rig;
pub mod sdk;

pub use calibration::{Camera, SdkCalibration};
pub use config::{ColorConfig, ColorFormat, DeviceConfig, Fps, SyncRole};
#[cfg(not(k4a_headers_missing))]
pub use device::{Device, DeviceError, K4aDevice};
pub use sdk::Sdk;

/// Why an SDK operation failed.
#[derive(Debug, thiserror::Error)]
pub enum K4aError {
    /// The SDK could not be loaded (the message says where it was looked for).
    #[error(transparent)]
    Load(#[from] k4a_sys::LoadError),
    /// The loaded SDK lacks a function holorig needs.
    #[error("the Azure Kinect SDK loaded from {library} lacks the function {function}")]
    MissingFunction {
        /// The library's path.
        library: String,
        /// The C function.
        function: &'static str,
    },
    /// An SDK function returned K4A_RESULT_FAILED.
    #[error("{function} failed: {context}")]
    Failed {
        /// The C function.
        function: &'static str,
        /// What it was asked to do.
        context: String,
    },
    /// The SDK returned a lens model holorig's camera model does not implement.
    #[error("the SDK reports lens distortion model {0}, which holorig does not implement")]
    UnsupportedModel(i32),
}
