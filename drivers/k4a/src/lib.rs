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
pub use device::{Device, DeviceError, K4aDevice, grab};
pub use sdk::Sdk;

/// One device's frames taken by `grab`, for offline jobs (calibration).
#[derive(Debug)]
pub struct Grabbed {
    /// Serial number.
    pub serial: String,
    /// The raw calibration JSON the device stores.
    pub calibration_json: String,
    /// Its calibration in the grab's modes.
    pub calibration: holorig_core::camera::DeviceCalibration,
    /// The captures, in order.
    pub captures: Vec<holorig_core::capture::Capture>,
}

/// Built without the SDK's headers no device function is bound: the stand-in of `grab`
/// reports why (loading the SDK says where the headers were looked for).
#[cfg(k4a_headers_missing)]
pub fn grab(
    _config: &DeviceConfig,
    _frames: usize,
    _timeout: std::time::Duration,
) -> Result<Vec<Grabbed>, K4aError> {
    match Sdk::get() {
        Err(e) => Err(e),
        Ok(sdk) => Err(K4aError::MissingFunction {
            library: sdk.k4a_path().to_string(),
            function: "k4a_device_open",
        }),
    }
}

/// Open the camera with `serial` to stream with `config` as camera `camera_index` of a rig, as
/// a boxed [`holorig_core::source::RgbdSource`] (what a live pipeline and its reacquiring
/// wrapper take); the failure names what the SDK found instead.
#[cfg(not(k4a_headers_missing))]
pub fn open_source(
    serial: &str,
    config: DeviceConfig,
    camera_index: usize,
) -> Result<Box<dyn holorig_core::source::RgbdSource>, holorig_core::source::SourceError> {
    K4aDevice::open(serial, config, camera_index)
        .map(|d| Box::new(d) as Box<dyn holorig_core::source::RgbdSource>)
        .map_err(|e| e.into_source_error(serial))
}

/// [`open_source`] with the calibration blob the device stores, for writing recordings.
#[cfg(not(k4a_headers_missing))]
pub fn open_recordable(
    serial: &str,
    config: DeviceConfig,
    camera_index: usize,
) -> Result<(Box<dyn holorig_core::source::RgbdSource>, String), holorig_core::source::SourceError>
{
    let d =
        K4aDevice::open(serial, config, camera_index).map_err(|e| e.into_source_error(serial))?;
    let json = d.raw_calibration_json().to_string();
    Ok((Box::new(d), json))
}

/// Serials of the installed devices that can be opened, in the SDK's order; the failure
/// (none installed, all busy, no SDK) says what was found.
#[cfg(not(k4a_headers_missing))]
pub fn installed_serials() -> Result<Vec<String>, String> {
    device::openable_serials().map_err(|e| e.to_string())
}

/// Built without the SDK's headers no device can be listed: the stand-in says why.
#[cfg(k4a_headers_missing)]
pub fn installed_serials() -> Result<Vec<String>, String> {
    Err(missing_device_functions())
}

/// Built without the SDK's headers no device can be opened: the stand-in says why.
#[cfg(k4a_headers_missing)]
pub fn open_recordable(
    serial: &str,
    config: DeviceConfig,
    camera_index: usize,
) -> Result<(Box<dyn holorig_core::source::RgbdSource>, String), holorig_core::source::SourceError>
{
    open_source(serial, config, camera_index).map(|s| (s, String::new()))
}

/// Why nothing can be done with devices in a build without the SDK's headers.
#[cfg(k4a_headers_missing)]
fn missing_device_functions() -> String {
    match Sdk::get() {
        Err(e) => e.to_string(),
        Ok(sdk) => K4aError::MissingFunction {
            library: sdk.k4a_path().to_string(),
            function: "k4a_device_open",
        }
        .to_string(),
    }
}

/// Built without the SDK's headers no device can be opened: the stand-in says why.
#[cfg(k4a_headers_missing)]
pub fn open_source(
    serial: &str,
    _config: DeviceConfig,
    _camera_index: usize,
) -> Result<Box<dyn holorig_core::source::RgbdSource>, holorig_core::source::SourceError> {
    Err(holorig_core::source::SourceError::Device {
        serial: serial.to_string(),
        message: missing_device_functions(),
    })
}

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
    /// holorig's camera model and the SDK's disagree on whether a pixel unprojects.
    #[error(
        "validity differs from the SDK at pixel {pixel:?}: holorig {ours:?}, the SDK {theirs:?} (metres)"
    )]
    Disagrees {
        /// The depth pixel (u, v).
        pixel: [f64; 2],
        /// holorig's point at 1 m, metres.
        ours: Option<[f64; 3]>,
        /// The SDK's point at 1 m, metres.
        theirs: Option<[f64; 3]>,
    },
    /// The SDK returned a lens model holorig's camera model does not implement.
    #[error("the SDK reports lens distortion model {0}, which holorig does not implement")]
    UnsupportedModel(i32),
}
