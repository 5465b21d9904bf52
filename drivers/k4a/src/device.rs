//! Azure Kinect devices through the SDK: enumeration by serial, open, start/stop, captures into
//! holorig's [`Capture`], calibration, temperature. Every SDK handle is owned by a value that
//! releases it on drop. [`K4aDevice`] is the [`RgbdSource`] of a real camera.
//!
//! The decisions (serial matching, what a failed open means, wait results) are the pure
//! functions at the top, tested without a camera.

use crate::config::{ColorFormat, ConfigError, DeviceConfig, Fps, SyncRole};
use crate::{Grabbed, K4aError, Sdk};
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::{Capture, ColorImage};
use holorig_core::pixel::PixelError;
use holorig_core::source::{RgbdSource, SourceError};
use holorig_k4a_calibration::{CalibrationError, RawCalibration};
use k4a_sys::bindings as ffi;
use std::time::Duration;

/// Why a device operation failed.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// The SDK is missing (the message names the file and where it was looked for) or lacks
    /// a function.
    #[error(transparent)]
    Sdk(#[from] K4aError),
    /// No installed device matches.
    #[error(
        "no device: {installed} Azure Kinect devices installed (looked for {wanted}){}",
        found_list(found)
    )]
    NoDevice {
        /// How many the SDK reports installed.
        installed: u32,
        /// What was asked for, e.g. `serial 000123` or `index 2`.
        wanted: String,
        /// What each installed device turned out to be (its serial, or why it was not read).
        found: Vec<String>,
    },
    /// The device exists but could not be opened (another process holds it, most often).
    #[error(
        "device {index} is busy: k4a_device_open failed with {installed} installed (another process, e.g. k4aviewer, may hold it)"
    )]
    Busy {
        /// Index of the device.
        index: u32,
        /// How many the SDK reports installed.
        installed: u32,
    },
    /// No capture arrived in time; the device is still usable.
    #[error("camera {serial}: no capture within {timeout:?}")]
    Timeout {
        /// Serial of the device.
        serial: String,
        /// The timeout.
        timeout: Duration,
    },
    /// The configuration breaks a rule of the SDK.
    #[error("camera {serial}: {source}")]
    Config {
        /// Serial of the device.
        serial: String,
        /// The rule.
        source: ConfigError,
    },
    /// The wired sync cable is not where the role needs it.
    #[error("camera {serial}: {role:?} needs its sync-{jack} jack connected")]
    SyncCable {
        /// Serial of the device.
        serial: String,
        /// The role asked for.
        role: SyncRole,
        /// `in` or `out`.
        jack: &'static str,
    },
    /// `get_capture` before `start`.
    #[error("camera {serial}: not started")]
    NotStarted {
        /// Serial of the device.
        serial: String,
    },
    /// An SDK function failed.
    #[error("camera {serial}: {function} failed: {context}")]
    Failed {
        /// Serial of the device (`?` before it is known).
        serial: String,
        /// The C function.
        function: &'static str,
        /// What it was asked to do.
        context: String,
    },
    /// The device's calibration blob did not parse.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// A colour frame could not be converted.
    #[error("camera {serial}: {source}")]
    Pixel {
        /// Serial of the device.
        serial: String,
        /// What was wrong with the frame.
        source: PixelError,
    },
}

fn found_list(found: &[String]) -> String {
    if found.is_empty() {
        String::new()
    } else {
        format!("; found: {}", found.join(", "))
    }
}

impl DeviceError {
    /// The same failure as a [`SourceError`] (timeouts stay timeouts: the source is usable).
    pub fn into_source_error(self, serial: &str) -> SourceError {
        match self {
            Self::Timeout { serial, timeout } => SourceError::Timeout { serial, timeout },
            Self::NotStarted { serial } => SourceError::NotStarted { serial },
            other => SourceError::Device {
                serial: serial.to_string(),
                message: other.to_string(),
            },
        }
    }
}

/// A serial as the SDK writes it, for comparison: NULs and blanks trimmed.
pub fn normalize_serial(s: &str) -> &str {
    s.trim_matches(|c: char| c == '\0' || c.is_whitespace())
}

/// Index in `found` of the device with serial `wanted` (`None` entries: not readable).
pub fn match_serial(wanted: &str, found: &[Option<String>]) -> Option<usize> {
    let wanted = normalize_serial(wanted);
    found
        .iter()
        .position(|s| s.as_deref().map(normalize_serial) == Some(wanted))
}

/// What a failed `k4a_device_open(index)` means: no such device when the index is beyond
/// the installed count, else the device is busy (the SDK reports nothing finer).
pub fn open_failure(index: u32, installed: u32) -> DeviceError {
    if index >= installed {
        DeviceError::NoDevice {
            installed,
            wanted: format!("index {index}"),
            found: Vec::new(),
        }
    } else {
        DeviceError::Busy { index, installed }
    }
}

/// Outcome of one of the SDK's waits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wait {
    /// Got it.
    Ready,
    /// Nothing within the timeout.
    Timeout,
    /// The device failed (unplugged, stopped).
    Failed,
}

/// Map a `k4a_wait_result_t`; unknown values are failures.
pub fn wait_outcome(r: ffi::k4a_wait_result_t) -> Wait {
    match r {
        ffi::k4a_wait_result_t::K4A_WAIT_RESULT_SUCCEEDED => Wait::Ready,
        ffi::k4a_wait_result_t::K4A_WAIT_RESULT_TIMEOUT => Wait::Timeout,
        _ => Wait::Failed,
    }
}

/// A timeout in the SDK's milliseconds: rounded up (a 0.5 ms wait must not become "poll"),
/// capped below K4A_WAIT_INFINITE's -1.
pub fn timeout_ms(timeout: Duration) -> i32 {
    let ms = timeout.as_micros().div_ceil(1000);
    ms.min(i32::MAX as u128) as i32
}

/// Whether the sync jacks suit a role: `Some(jack)` names the one missing.
pub fn missing_jack(role: SyncRole, sync_in: bool, sync_out: bool) -> Option<&'static str> {
    match role {
        SyncRole::Master if !sync_out => Some("out"),
        SyncRole::Subordinate if !sync_in => Some("in"),
        _ => None,
    }
}

/// The SDK's configuration struct for `config`.
pub fn to_sdk(config: &DeviceConfig) -> ffi::k4a_device_configuration_t {
    use ffi::k4a_color_resolution_t as R;
    use ffi::k4a_depth_mode_t as D;
    use ffi::k4a_fps_t as F;
    use ffi::k4a_image_format_t as I;
    use ffi::k4a_wired_sync_mode_t as W;
    let (format, resolution) = match config.color {
        Some(c) => (
            match c.format {
                ColorFormat::Mjpg => I::K4A_IMAGE_FORMAT_COLOR_MJPG,
                ColorFormat::Nv12 => I::K4A_IMAGE_FORMAT_COLOR_NV12,
                ColorFormat::Yuy2 => I::K4A_IMAGE_FORMAT_COLOR_YUY2,
                ColorFormat::Bgra32 => I::K4A_IMAGE_FORMAT_COLOR_BGRA32,
            },
            crate::calibration::sdk_color_resolution(c.resolution),
        ),
        None => (I::K4A_IMAGE_FORMAT_COLOR_MJPG, R::K4A_COLOR_RESOLUTION_OFF),
    };
    ffi::k4a_device_configuration_t {
        color_format: format,
        color_resolution: resolution,
        depth_mode: config
            .depth
            .map_or(D::K4A_DEPTH_MODE_OFF, crate::calibration::sdk_depth_mode),
        camera_fps: match config.fps {
            Fps::Fps5 => F::K4A_FRAMES_PER_SECOND_5,
            Fps::Fps15 => F::K4A_FRAMES_PER_SECOND_15,
            Fps::Fps30 => F::K4A_FRAMES_PER_SECOND_30,
        },
        synchronized_images_only: config.synchronized_images_only,
        depth_delay_off_color_usec: config.depth_delay_off_color_us,
        wired_sync_mode: match config.sync {
            SyncRole::Standalone => W::K4A_WIRED_SYNC_MODE_STANDALONE,
            SyncRole::Master => W::K4A_WIRED_SYNC_MODE_MASTER,
            SyncRole::Subordinate => W::K4A_WIRED_SYNC_MODE_SUBORDINATE,
        },
        subordinate_delay_off_master_usec: config.subordinate_delay_off_master_us,
        disable_streaming_indicator: config.disable_streaming_indicator,
    }
}

/// The SDK functions this module calls; checked once before the first, so a partial SDK
/// fails with a message instead of the generated table's panic.
fn require(sdk: &Sdk) -> Result<(), K4aError> {
    let api = sdk.raw().api();
    let checks: [(&'static str, bool); 15] = [
        (
            "k4a_device_get_installed_count",
            api.k4a_device_get_installed_count.is_ok(),
        ),
        ("k4a_device_open", api.k4a_device_open.is_ok()),
        ("k4a_device_close", api.k4a_device_close.is_ok()),
        (
            "k4a_device_get_serialnum",
            api.k4a_device_get_serialnum.is_ok(),
        ),
        (
            "k4a_device_get_raw_calibration",
            api.k4a_device_get_raw_calibration.is_ok(),
        ),
        (
            "k4a_device_get_sync_jack",
            api.k4a_device_get_sync_jack.is_ok(),
        ),
        (
            "k4a_device_start_cameras",
            api.k4a_device_start_cameras.is_ok(),
        ),
        (
            "k4a_device_stop_cameras",
            api.k4a_device_stop_cameras.is_ok(),
        ),
        ("k4a_device_get_capture", api.k4a_device_get_capture.is_ok()),
        ("k4a_capture_release", api.k4a_capture_release.is_ok()),
        (
            "k4a_capture_get_depth_image",
            api.k4a_capture_get_depth_image.is_ok(),
        ),
        (
            "k4a_capture_get_color_image",
            api.k4a_capture_get_color_image.is_ok(),
        ),
        (
            "k4a_capture_get_temperature_c",
            api.k4a_capture_get_temperature_c.is_ok(),
        ),
        ("k4a_image_release", api.k4a_image_release.is_ok()),
        ("k4a_image_get_buffer", api.k4a_image_get_buffer.is_ok()),
    ];
    sdk.require(&checks)
}

fn sdk() -> Result<Sdk, DeviceError> {
    let sdk = Sdk::get()?;
    require(&sdk)?;
    Ok(sdk)
}

/// Number of Azure Kinects the SDK sees.
pub fn installed_count() -> Result<u32, DeviceError> {
    let sdk = sdk()?;
    // SAFETY: no arguments; the function only counts USB devices.
    Ok(unsafe { sdk.raw().api().k4a_device_get_installed_count() })
}

/// Serials of the installed devices that could be opened, in the SDK's order; fails with
/// [`DeviceError::NoDevice`] (naming the busy ones) when there is none.
pub fn openable_serials() -> Result<Vec<String>, DeviceError> {
    let all = serials()?;
    let found: Vec<String> = all.iter().flatten().cloned().collect();
    if found.is_empty() {
        return Err(DeviceError::NoDevice {
            installed: all.len() as u32,
            wanted: "any device".into(),
            found: (0..all.len()).map(|i| format!("device {i} busy")).collect(),
        });
    }
    Ok(found)
}

/// Serials of the installed devices by index (`None` where a device could not be opened:
/// busy).
pub fn serials() -> Result<Vec<Option<String>>, DeviceError> {
    let n = installed_count()?;
    Ok((0..n)
        .map(|i| Device::open(i).ok().map(|d| d.serial.clone()))
        .collect())
}

/// An open Azure Kinect. Closed (cameras stopped first) on drop.
pub struct Device {
    sdk: Sdk,
    handle: ffi::k4a_device_t,
    index: u32,
    serial: String,
    running: Option<DeviceConfig>,
    last_temperature_c: Option<f32>,
    sequence: u64,
}

// SAFETY: the SDK's device handle may be used from any thread (the SDK locks internally);
// holorig uses each handle from one thread at a time (`&mut self`).
unsafe impl Send for Device {}

impl std::fmt::Debug for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Device")
            .field("index", &self.index)
            .field("serial", &self.serial)
            .field("running", &self.running)
            .finish()
    }
}

impl Device {
    /// Open the device at `index` (0-based, in the SDK's order).
    pub fn open(index: u32) -> Result<Self, DeviceError> {
        let sdk = sdk()?;
        let api = sdk.raw().api();
        // SAFETY: no arguments.
        let installed = unsafe { api.k4a_device_get_installed_count() };
        if index >= installed {
            return Err(open_failure(index, installed));
        }
        let mut handle: ffi::k4a_device_t = std::ptr::null_mut();
        // SAFETY: `handle` is a valid out pointer; on success the SDK hands us the handle,
        // which `Device`'s drop closes.
        let r = unsafe { api.k4a_device_open(index, &mut handle) };
        if r != ffi::k4a_result_t::K4A_RESULT_SUCCEEDED || handle.is_null() {
            return Err(open_failure(index, installed));
        }
        let mut dev = Self {
            sdk,
            handle,
            index,
            serial: String::from("?"),
            running: None,
            last_temperature_c: None,
            sequence: 0,
        };
        dev.serial = dev.read_serial()?;
        Ok(dev)
    }

    /// Open the device with serial number `serial` (each installed device is opened in turn
    /// to read its serial; the others are closed again).
    pub fn open_serial(serial: &str) -> Result<Self, DeviceError> {
        let installed = installed_count()?;
        let mut found = Vec::new();
        for i in 0..installed {
            match Self::open(i) {
                Ok(d) if match_serial(serial, &[Some(d.serial.clone())]).is_some() => {
                    return Ok(d);
                }
                Ok(d) => found.push(d.serial.clone()),
                Err(e) => found.push(format!("#{i} ({e})")),
            }
        }
        Err(DeviceError::NoDevice {
            installed,
            wanted: format!("serial {}", normalize_serial(serial)),
            found,
        })
    }

    /// Serial number.
    pub fn serial(&self) -> &str {
        &self.serial
    }

    /// Index it was opened at.
    pub fn index(&self) -> u32 {
        self.index
    }

    fn failed(&self, function: &'static str, context: impl Into<String>) -> DeviceError {
        DeviceError::Failed {
            serial: self.serial.clone(),
            function,
            context: context.into(),
        }
    }

    /// A buffer the SDK fills after being asked for its size first.
    fn read_buffer(
        &self,
        function: &'static str,
        call: impl Fn(*mut u8, &mut usize) -> ffi::k4a_buffer_result_t,
    ) -> Result<Vec<u8>, DeviceError> {
        use ffi::k4a_buffer_result_t as B;
        let mut size = 0usize;
        if call(std::ptr::null_mut(), &mut size) != B::K4A_BUFFER_RESULT_TOO_SMALL || size == 0 {
            return Err(self.failed(function, "size query"));
        }
        let mut buf = vec![0u8; size];
        if call(buf.as_mut_ptr(), &mut size) != B::K4A_BUFFER_RESULT_SUCCEEDED {
            return Err(self.failed(function, format!("{size} bytes")));
        }
        buf.truncate(size);
        Ok(buf)
    }

    fn read_serial(&self) -> Result<String, DeviceError> {
        let api = self.sdk.raw().api();
        let buf = self.read_buffer("k4a_device_get_serialnum", |p, size| {
            // SAFETY: `p` is null (size query) or a buffer of `*size` bytes; the handle is open.
            unsafe { api.k4a_device_get_serialnum(self.handle, p.cast(), size) }
        })?;
        Ok(normalize_serial(&String::from_utf8_lossy(&buf)).to_string())
    }

    /// The device's raw calibration blob, parsed (the JSON of `calibration.json`).
    pub fn raw_calibration(&self) -> Result<RawCalibration, DeviceError> {
        let text = self.raw_calibration_json()?;
        Ok(RawCalibration::parse(
            &text,
            &format!("device {}", self.serial),
        )?)
    }

    /// The device's raw calibration blob as the JSON text it stores.
    pub fn raw_calibration_json(&self) -> Result<String, DeviceError> {
        let api = self.sdk.raw().api();
        let buf = self.read_buffer("k4a_device_get_raw_calibration", |p, size| {
            // SAFETY: as in `read_serial`.
            unsafe { api.k4a_device_get_raw_calibration(self.handle, p, size) }
        })?;
        Ok(String::from_utf8_lossy(&buf)
            .trim_end_matches('\0')
            .to_string())
    }

    /// The calibration in `config`'s depth mode and colour resolution, in holorig's model.
    pub fn calibration(&self, config: &DeviceConfig) -> Result<DeviceCalibration, DeviceError> {
        Ok(self.raw_calibration()?.device_calibration(
            config.depth.unwrap_or_default(),
            config.color.map(|c| c.resolution).unwrap_or_default(),
        ))
    }

    /// Sync jacks connected: (in, out).
    pub fn sync_jacks(&self) -> Result<(bool, bool), DeviceError> {
        let (mut sync_in, mut sync_out) = (false, false);
        // SAFETY: valid out pointers; the handle is open.
        let r = unsafe {
            self.sdk
                .raw()
                .api()
                .k4a_device_get_sync_jack(self.handle, &mut sync_in, &mut sync_out)
        };
        if r != ffi::k4a_result_t::K4A_RESULT_SUCCEEDED {
            return Err(self.failed("k4a_device_get_sync_jack", ""));
        }
        Ok((sync_in, sync_out))
    }

    /// Start both cameras with `config` (validated first; the sync cable checked for the
    /// role). Stops a running configuration first.
    pub fn start(&mut self, config: &DeviceConfig) -> Result<(), DeviceError> {
        config.validate().map_err(|source| DeviceError::Config {
            serial: self.serial.clone(),
            source,
        })?;
        let (sync_in, sync_out) = self.sync_jacks()?;
        if let Some(jack) = missing_jack(config.sync, sync_in, sync_out) {
            return Err(DeviceError::SyncCable {
                serial: self.serial.clone(),
                role: config.sync,
                jack,
            });
        }
        self.stop();
        let raw = to_sdk(config);
        // SAFETY: `raw` is a valid configuration that lives for the call; the handle is open.
        let r = unsafe {
            self.sdk
                .raw()
                .api()
                .k4a_device_start_cameras(self.handle, &raw)
        };
        if r != ffi::k4a_result_t::K4A_RESULT_SUCCEEDED {
            return Err(self.failed("k4a_device_start_cameras", format!("{config:?}")));
        }
        self.running = Some(*config);
        self.sequence = 0;
        Ok(())
    }

    /// Stop the cameras (nothing if they are not running).
    pub fn stop(&mut self) {
        if self.running.take().is_some() {
            // SAFETY: the handle is open and its cameras were started.
            unsafe { self.sdk.raw().api().k4a_device_stop_cameras(self.handle) };
        }
    }

    /// Sensor temperature of the last capture, degrees Celsius (`None` before the first or
    /// where the SDK reports NaN).
    pub fn last_temperature_c(&self) -> Option<f32> {
        self.last_temperature_c
    }

    /// Wait up to `timeout` for a capture; write depth (mm), colour (BGRA, converted from
    /// MJPG/YUY2/NV12 as configured) and the depth frame's device timestamp into `out`.
    pub fn get_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), DeviceError> {
        let Some(config) = self.running else {
            return Err(DeviceError::NotStarted {
                serial: self.serial.clone(),
            });
        };
        let api = self.sdk.raw().api();
        let mut raw: ffi::k4a_capture_t = std::ptr::null_mut();
        // SAFETY: valid out pointer; on success the capture is ours to release (CaptureGuard).
        let w = unsafe { api.k4a_device_get_capture(self.handle, &mut raw, timeout_ms(timeout)) };
        match wait_outcome(w) {
            Wait::Ready if !raw.is_null() => {}
            Wait::Timeout => {
                return Err(DeviceError::Timeout {
                    serial: self.serial.clone(),
                    timeout,
                });
            }
            _ => return Err(self.failed("k4a_device_get_capture", "device lost or stopped")),
        }
        let capture = CaptureGuard {
            sdk: &self.sdk,
            raw,
        };
        // SAFETY: the capture is live.
        let t = unsafe { api.k4a_capture_get_temperature_c(capture.raw) };
        self.last_temperature_c = (!t.is_nan()).then_some(t);
        let mut timestamp = None;
        // SAFETY: the capture is live; a returned image is a new reference (ImageGuard).
        let depth = ImageGuard::new(&self.sdk, unsafe {
            api.k4a_capture_get_depth_image(capture.raw)
        });
        match depth {
            Some(img) => {
                let (w, h, stride, data) = img.view();
                out.depth.resize(w, h);
                for (v, row) in out.depth.data_mm.chunks_exact_mut(w as usize).enumerate() {
                    let src = data
                        .get(v * stride..v * stride + 2 * w as usize)
                        .ok_or_else(|| self.failed("k4a_image_get_buffer", "short depth image"))?;
                    for (d, s) in row.iter_mut().zip(src.chunks_exact(2)) {
                        *d = u16::from_le_bytes([s[0], s[1]]);
                    }
                }
                timestamp = Some(img.timestamp_us());
            }
            None => out.depth.resize(0, 0),
        }
        // SAFETY: as for the depth image.
        let color = ImageGuard::new(&self.sdk, unsafe {
            api.k4a_capture_get_color_image(capture.raw)
        });
        match (color, config.color) {
            (Some(img), Some(c)) => {
                let (w, h, stride, data) = img.view();
                let dst = out.color.get_or_insert_with(ColorImage::default);
                let pixel = |source| DeviceError::Pixel {
                    serial: self.serial.clone(),
                    source,
                };
                match c.format {
                    ColorFormat::Bgra32 => {
                        dst.resize(w, h);
                        let row = 4 * w as usize;
                        for (v, d) in dst.bgra.chunks_exact_mut(row).enumerate() {
                            let s = data.get(v * stride..v * stride + row).ok_or_else(|| {
                                self.failed("k4a_image_get_buffer", "short colour image")
                            })?;
                            d.copy_from_slice(s);
                        }
                    }
                    ColorFormat::Mjpg => {
                        holorig_core::pixel::mjpeg_to_bgra(data, dst).map_err(pixel)?
                    }
                    ColorFormat::Yuy2 => {
                        holorig_core::pixel::yuy2_to_bgra(data, w, h, stride, dst).map_err(pixel)?
                    }
                    ColorFormat::Nv12 => {
                        holorig_core::pixel::nv12_to_bgra(data, w, h, stride, dst).map_err(pixel)?
                    }
                }
                timestamp = timestamp.or(Some(img.timestamp_us()));
            }
            _ => out.color = None,
        }
        out.sequence = self.sequence;
        self.sequence += 1;
        out.device_timestamp_us = timestamp.unwrap_or(0);
        Ok(())
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        self.stop();
        // SAFETY: the handle was opened by `open` and is closed exactly once, here.
        unsafe { self.sdk.raw().api().k4a_device_close(self.handle) };
    }
}

/// A capture handle, released on drop.
struct CaptureGuard<'a> {
    sdk: &'a Sdk,
    raw: ffi::k4a_capture_t,
}

impl Drop for CaptureGuard<'_> {
    fn drop(&mut self) {
        // SAFETY: the handle came from k4a_device_get_capture and is released once.
        unsafe { self.sdk.raw().api().k4a_capture_release(self.raw) };
    }
}

/// An image handle, released on drop.
struct ImageGuard<'a> {
    sdk: &'a Sdk,
    raw: ffi::k4a_image_t,
}

impl<'a> ImageGuard<'a> {
    fn new(sdk: &'a Sdk, raw: ffi::k4a_image_t) -> Option<Self> {
        (!raw.is_null()).then_some(Self { sdk, raw })
    }

    /// (width, height, stride in bytes, the buffer).
    fn view(&self) -> (u32, u32, usize, &[u8]) {
        let api = self.sdk.raw().api();
        // SAFETY: the image is live; the buffer holds `size` bytes for as long as the image
        // (borrowed from `self`).
        unsafe {
            let w = api.k4a_image_get_width_pixels(self.raw).max(0) as u32;
            let h = api.k4a_image_get_height_pixels(self.raw).max(0) as u32;
            let stride = api.k4a_image_get_stride_bytes(self.raw).max(0) as usize;
            let size = api.k4a_image_get_size(self.raw);
            let p = api.k4a_image_get_buffer(self.raw);
            let data = if p.is_null() {
                &[][..]
            } else {
                std::slice::from_raw_parts(p, size)
            };
            (w, h, stride, data)
        }
    }

    fn timestamp_us(&self) -> u64 {
        // SAFETY: the image is live.
        unsafe {
            self.sdk
                .raw()
                .api()
                .k4a_image_get_device_timestamp_usec(self.raw)
        }
    }
}

impl Drop for ImageGuard<'_> {
    fn drop(&mut self) {
        // SAFETY: the handle was returned to us with a reference, released once.
        unsafe { self.sdk.raw().api().k4a_image_release(self.raw) };
    }
}

/// A real Azure Kinect as an [`RgbdSource`]: opened by serial, its calibration read in the
/// configured modes at open.
pub struct K4aDevice {
    device: Device,
    config: DeviceConfig,
    calibration: DeviceCalibration,
    calibration_json: String,
    camera_index: usize,
}

impl K4aDevice {
    /// Open the camera with `serial`, to stream with `config` as camera `camera_index` of a
    /// rig.
    pub fn open(
        serial: &str,
        config: DeviceConfig,
        camera_index: usize,
    ) -> Result<Self, DeviceError> {
        config.validate().map_err(|source| DeviceError::Config {
            serial: serial.to_string(),
            source,
        })?;
        let device = Device::open_serial(serial)?;
        let calibration = device.calibration(&config)?;
        let calibration_json = device.raw_calibration_json()?;
        Ok(Self {
            device,
            config,
            calibration,
            calibration_json,
            camera_index,
        })
    }

    /// The calibration blob the device stores (what a recording attaches).
    pub fn raw_calibration_json(&self) -> &str {
        &self.calibration_json
    }

    /// The underlying device (temperature, sync jacks).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The configuration it streams with.
    pub fn config(&self) -> &DeviceConfig {
        &self.config
    }
}

impl RgbdSource for K4aDevice {
    fn serial(&self) -> &str {
        self.device.serial()
    }

    fn calibration(&self) -> &DeviceCalibration {
        &self.calibration
    }

    fn start(&mut self) -> Result<(), SourceError> {
        let config = self.config;
        self.device
            .start(&config)
            .map_err(|e| e.into_source_error(&self.device.serial))
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.device.stop();
        Ok(())
    }

    fn next_capture(&mut self, timeout: Duration, out: &mut Capture) -> Result<(), SourceError> {
        self.device
            .get_capture(timeout, out)
            .map_err(|e| e.into_source_error(&self.device.serial))?;
        out.camera_index = self.camera_index;
        Ok(())
    }
}

/// Open every installed device (in the SDK's order), stream each standalone with `config`,
/// take `frames` captures from each (waiting up to `timeout` for each) and stop it. Fails
/// with [`DeviceError::NoDevice`] when none is installed.
pub fn grab(
    config: &DeviceConfig,
    frames: usize,
    timeout: Duration,
) -> Result<Vec<Grabbed>, DeviceError> {
    let installed = installed_count()?;
    if installed == 0 {
        return Err(DeviceError::NoDevice {
            installed,
            wanted: "any device".into(),
            found: Vec::new(),
        });
    }
    let mut out = Vec::new();
    for index in 0..installed {
        let mut device = Device::open(index)?;
        let calibration_json = device.raw_calibration_json()?;
        let calibration = device.calibration(config)?;
        device.start(config)?;
        let mut captures = Vec::with_capacity(frames);
        for _ in 0..frames {
            let mut cap = Capture::default();
            device.get_capture(timeout, &mut cap)?;
            captures.push(cap);
        }
        device.stop();
        out.push(Grabbed {
            serial: device.serial().to_string(),
            calibration_json,
            calibration,
            captures,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ColorConfig, ColorResolution, DepthMode};

    #[test]
    fn serials_match_after_trimming_what_the_sdk_leaves() {
        let found = [
            Some("000111222333".to_string()),
            None,
            Some("000444555666\0".to_string()),
        ];
        assert_eq!(match_serial(" 000444555666 ", &found), Some(2));
        assert_eq!(match_serial("000111222333", &found), Some(0));
        assert_eq!(match_serial("000999", &found), None);
    }

    #[test]
    fn a_failed_open_is_no_device_beyond_the_count_and_busy_within_it() {
        assert!(matches!(
            open_failure(0, 0),
            DeviceError::NoDevice { installed: 0, .. }
        ));
        assert!(matches!(
            open_failure(1, 2),
            DeviceError::Busy {
                index: 1,
                installed: 2
            }
        ));
        let e = DeviceError::NoDevice {
            installed: 2,
            wanted: "serial 1".into(),
            found: vec!["000123".into(), "#1 (busy)".into()],
        };
        assert_eq!(
            e.to_string(),
            "no device: 2 Azure Kinect devices installed (looked for serial 1); found: 000123, #1 (busy)"
        );
    }

    #[test]
    fn wait_results_timeouts_and_jacks_map_as_documented() {
        use ffi::k4a_wait_result_t as W;
        assert_eq!(wait_outcome(W::K4A_WAIT_RESULT_SUCCEEDED), Wait::Ready);
        assert_eq!(wait_outcome(W::K4A_WAIT_RESULT_TIMEOUT), Wait::Timeout);
        assert_eq!(wait_outcome(W::K4A_WAIT_RESULT_FAILED), Wait::Failed);
        assert_eq!(wait_outcome(W(77)), Wait::Failed);
        assert_eq!(timeout_ms(Duration::from_micros(500)), 1);
        assert_eq!(timeout_ms(Duration::from_millis(100)), 100);
        assert_eq!(timeout_ms(Duration::from_secs(u64::MAX / 4)), i32::MAX);
        assert_eq!(missing_jack(SyncRole::Master, true, false), Some("out"));
        assert_eq!(missing_jack(SyncRole::Subordinate, false, true), Some("in"));
        assert_eq!(missing_jack(SyncRole::Standalone, false, false), None);
        let t = DeviceError::Timeout {
            serial: "X".into(),
            timeout: Duration::from_millis(5),
        };
        assert!(matches!(
            t.into_source_error("X"),
            SourceError::Timeout { .. }
        ));
    }

    #[test]
    fn configs_convert_into_the_sdks_struct() {
        use ffi::k4a_color_resolution_t as R;
        use ffi::k4a_depth_mode_t as D;
        let c = DeviceConfig {
            depth: Some(DepthMode::WfovBinned),
            color: Some(ColorConfig {
                format: ColorFormat::Mjpg,
                resolution: ColorResolution::R1536p,
            }),
            fps: Fps::Fps15,
            sync: SyncRole::Subordinate,
            depth_delay_off_color_us: -80,
            subordinate_delay_off_master_us: 320,
            synchronized_images_only: true,
            disable_streaming_indicator: true,
        };
        let raw = to_sdk(&c);
        assert_eq!(raw.depth_mode, D::K4A_DEPTH_MODE_WFOV_2X2BINNED);
        assert_eq!(raw.color_resolution, R::K4A_COLOR_RESOLUTION_1536P);
        assert_eq!(
            raw.color_format,
            ffi::k4a_image_format_t::K4A_IMAGE_FORMAT_COLOR_MJPG
        );
        assert_eq!(raw.camera_fps, ffi::k4a_fps_t::K4A_FRAMES_PER_SECOND_15);
        assert_eq!(
            raw.wired_sync_mode,
            ffi::k4a_wired_sync_mode_t::K4A_WIRED_SYNC_MODE_SUBORDINATE
        );
        assert_eq!(raw.subordinate_delay_off_master_usec, 320);
        assert_eq!(raw.depth_delay_off_color_usec, -80);
        assert!(raw.synchronized_images_only && raw.disable_streaming_indicator);
        let off = to_sdk(&DeviceConfig {
            depth: None,
            color: None,
            ..c
        });
        assert_eq!(off.depth_mode, D::K4A_DEPTH_MODE_OFF);
        assert_eq!(off.color_resolution, R::K4A_COLOR_RESOLUTION_OFF);
    }
}
