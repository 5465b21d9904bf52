//! The Azure Kinect's raw calibration, as the device stores it (the JSON blob found in
//! recordings as `calibration.json` and returned by `k4a_device_get_raw_calibration`), read into
//! holorig's camera model for a given depth mode and colour resolution.
//!
//! Model parameters are stored normalised to the raw sensor (its `SensorWidth` x `SensorHeight`)
//! in the order cx, cy, fx, fy, k1..k6, codx, cody, p2, p1. A mode's pixel intrinsics are
//! `param * binned_size`, minus the crop and half a pixel for the principal point, as the Azure
//! Kinect SDK's `k4a_calibration_get_from_raw` derives them:
//!
//! - The depth sensor must be 1024x1024 (the SDK refuses any other size); every depth mode is
//!   a binning and crop of it.
//! - The colour sensor must be 4:3 or 16:9 by the SDK's integer test (`width * 3 / 4 == height`,
//!   `width * 9 / 16 == height`, the latter tried first); any other aspect ratio is refused. The
//!   resolutions are cut from a 4:3 frame, so a 16:9 calibration (legacy devices) is first
//!   re-expressed on the 4:3 frame of the same width, the 16:9 image being its middle three
//!   quarters of the rows: `cy' = cy * 3/4 + 1/8`, `fy' = fy * 3/4`, `cx`, `fx` unchanged.
//!   Since the parameters are normalised, the sensor's size beyond its aspect ratio does not
//!   matter.

use holorig_core::camera::{
    CameraCalibration, DEFAULT_METRIC_RADIUS, DeviceCalibration, DistortionModel, Intrinsics,
};
use holorig_core::transform::RigidTransform;
use serde::Deserialize;
use serde_json::Value;
use std::path::Path;

/// Depth camera modes (in rig files by the SDK's names, e.g. `NFOV_UNBINNED`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
pub enum DepthMode {
    /// Narrow field of view, 2x2 binned: 320x288.
    #[serde(rename = "NFOV_2X2BINNED")]
    NfovBinned,
    /// Narrow field of view, unbinned: 640x576 (holorig's default).
    #[default]
    #[serde(rename = "NFOV_UNBINNED")]
    NfovUnbinned,
    /// Wide field of view, 2x2 binned: 512x512.
    #[serde(rename = "WFOV_2X2BINNED")]
    WfovBinned,
    /// Wide field of view, unbinned: 1024x1024 (15 fps at most).
    #[serde(rename = "WFOV_UNBINNED")]
    WfovUnbinned,
}

impl DepthMode {
    /// Every mode, in the SDK's order.
    pub const ALL: [Self; 4] = [
        Self::NfovBinned,
        Self::NfovUnbinned,
        Self::WfovBinned,
        Self::WfovUnbinned,
    ];

    /// The SDK's name (`K4A_DEPTH_MODE_` dropped), e.g. `NFOV_UNBINNED`.
    pub fn sdk_name(self) -> &'static str {
        match self {
            Self::NfovBinned => "NFOV_2X2BINNED",
            Self::NfovUnbinned => "NFOV_UNBINNED",
            Self::WfovBinned => "WFOV_2X2BINNED",
            Self::WfovUnbinned => "WFOV_UNBINNED",
        }
    }

    /// How the mode is cut from the 1024x1024 depth sensor (the only size the SDK accepts;
    /// [`RawCalibration::parse`] refuses others).
    fn geometry(self) -> ModeGeometry {
        let g = |binned, crop, output| ModeGeometry {
            binned: (binned, binned),
            crop,
            output,
        };
        match self {
            Self::NfovBinned => g(512, (96, 90), (320, 288)),
            Self::NfovUnbinned => g(1024, (192, 180), (640, 576)),
            Self::WfovBinned => g(512, (0, 0), (512, 512)),
            Self::WfovUnbinned => g(1024, (0, 0), (1024, 1024)),
        }
    }

    /// Valid operating range of the depth camera in metres (the SDK's documentation).
    pub fn range_m(self) -> (f64, f64) {
        match self {
            Self::NfovUnbinned => (0.5, 3.86),
            Self::NfovBinned => (0.5, 5.46),
            Self::WfovBinned => (0.25, 2.88),
            Self::WfovUnbinned => (0.25, 2.21),
        }
    }

    /// Parse the names used on the command line and in rig files (e.g. `nfov-unbinned`,
    /// `NFOV_UNBINNED`).
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "nfov-binned" | "nfov-2x2binned" => Some(Self::NfovBinned),
            "nfov-unbinned" => Some(Self::NfovUnbinned),
            "wfov-binned" | "wfov-2x2binned" => Some(Self::WfovBinned),
            "wfov-unbinned" => Some(Self::WfovUnbinned),
            _ => None,
        }
    }
}

/// Colour camera resolutions (in rig files by the SDK's names, e.g. `720P`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
pub enum ColorResolution {
    /// 1280x720 (holorig's default).
    #[default]
    #[serde(rename = "720P")]
    R720p,
    /// 1920x1080.
    #[serde(rename = "1080P")]
    R1080p,
    /// 2560x1440.
    #[serde(rename = "1440P")]
    R1440p,
    /// 2048x1536 (4:3).
    #[serde(rename = "1536P")]
    R1536p,
    /// 3840x2160.
    #[serde(rename = "2160P")]
    R2160p,
    /// 4096x3072 (4:3, 15 fps at most).
    #[serde(rename = "3072P")]
    R3072p,
}

impl ColorResolution {
    /// Every resolution, in the SDK's order.
    pub const ALL: [Self; 6] = [
        Self::R720p,
        Self::R1080p,
        Self::R1440p,
        Self::R1536p,
        Self::R2160p,
        Self::R3072p,
    ];

    /// The SDK's name (`K4A_COLOR_RESOLUTION_` dropped), e.g. `720P`.
    pub fn sdk_name(self) -> &'static str {
        match self {
            Self::R720p => "720P",
            Self::R1080p => "1080P",
            Self::R1440p => "1440P",
            Self::R1536p => "1536P",
            Self::R2160p => "2160P",
            Self::R3072p => "3072P",
        }
    }

    /// How the resolution is cut from the colour sensor's 4:3 frame (a 16:9 sensor's
    /// parameters are first moved onto that frame, see [`ColorAspect`]): the frame binned to the
    /// resolution's width, a 16:9 resolution keeping its middle rows.
    fn geometry(self) -> ModeGeometry {
        let g = |binned, crop_y, output| ModeGeometry {
            binned,
            crop: (0, crop_y),
            output,
        };
        match self {
            Self::R720p => g((1280, 960), 120, (1280, 720)),
            Self::R1080p => g((1920, 1440), 180, (1920, 1080)),
            Self::R1440p => g((2560, 1920), 240, (2560, 1440)),
            Self::R1536p => g((2048, 1536), 0, (2048, 1536)),
            Self::R2160p => g((3840, 2880), 360, (3840, 2160)),
            Self::R3072p => g((4096, 3072), 0, (4096, 3072)),
        }
    }

    /// Parse `720p`, `1080p`, ... (also `RES_720P`).
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().trim_start_matches("res_") {
            "720p" => Some(Self::R720p),
            "1080p" => Some(Self::R1080p),
            "1440p" => Some(Self::R1440p),
            "1536p" => Some(Self::R1536p),
            "2160p" => Some(Self::R2160p),
            "3072p" => Some(Self::R3072p),
            _ => None,
        }
    }
}

/// Pixel format of the colour camera (in rig files by the SDK's names, e.g. `BGRA32`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
pub enum ColorFormat {
    /// Motion JPEG, as the camera produces it (decoded to BGRA on the host).
    #[serde(rename = "MJPG")]
    Mjpg,
    /// NV12: a Y plane, then interleaved UV at half resolution (720p only).
    #[serde(rename = "NV12")]
    Nv12,
    /// YUY2: Y0 U Y1 V per two pixels (720p only).
    #[serde(rename = "YUY2")]
    Yuy2,
    /// 8-bit BGRA, converted by the SDK from MJPG (costs the SDK's CPU time).
    #[default]
    #[serde(rename = "BGRA32")]
    Bgra32,
}

impl ColorFormat {
    /// The SDK's name (`K4A_IMAGE_FORMAT_COLOR_` dropped), e.g. `BGRA32`.
    pub fn sdk_name(self) -> &'static str {
        match self {
            Self::Mjpg => "MJPG",
            Self::Nv12 => "NV12",
            Self::Yuy2 => "YUY2",
            Self::Bgra32 => "BGRA32",
        }
    }
}

/// A device's role on the wired sync cable (in rig files `standalone`, `master`, `subordinate`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SyncRole {
    /// Free running: no sync cable used.
    #[default]
    Standalone,
    /// Drives the sync-out jack; must start last.
    Master,
    /// Triggered through its sync-in jack; must start before the master.
    Subordinate,
}

/// Why a calibration blob could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The text is not JSON.
    #[error("{source_name}: not valid JSON: {message}")]
    Json {
        /// File or stream name.
        source_name: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A field is missing or has the wrong type or value.
    #[error("{source_name}: field {field}: {message}")]
    Field {
        /// File or stream name.
        source_name: String,
        /// JSON path of the field, e.g. `CalibrationInformation.Cameras[1].Rt.Translation`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A sensor size the Azure Kinect SDK refuses (it derives no mode from it).
    #[error("{source_name}: field {field} = {value}: {reason}")]
    SensorSize {
        /// File or stream name.
        source_name: String,
        /// JSON path of the field, e.g. `CalibrationInformation.Cameras[1].SensorHeight`.
        field: String,
        /// Its value, pixels.
        value: u32,
        /// What the SDK accepts instead.
        reason: String,
    },
}

/// How a mode's image is cut from a sensor, pixels: the sensor's frame binned to `binned`
/// (width, height), then `output` (width, height) taken from it at offset `crop` (x, y).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct ModeGeometry {
    binned: (u32, u32),
    crop: (u32, u32),
    output: (u32, u32),
}

/// The depth sensor's size, pixels: the only one the SDK accepts (its mode tables are cut from
/// it).
pub const DEPTH_SENSOR_SIZE: (u32, u32) = (1024, 1024);

/// The aspect ratio of a colour sensor, as the SDK tells them apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColorAspect {
    /// 4:3 (current devices, 4096x3072): the resolutions are cut from it directly.
    FourByThree,
    /// 16:9 (legacy calibrations, e.g. 3840x2160): taken as the middle three quarters of the
    /// rows of the 4:3 frame of the same width, and moved onto that frame first.
    SixteenByNine,
}

impl ColorAspect {
    /// The aspect of a `width` x `height` colour sensor (pixels) by the SDK's own test: in
    /// integers, so a size within a pixel or so of the ratio counts, and 16:9 tried first.
    /// `None` for any other ratio, which the SDK refuses.
    pub fn of(width: u32, height: u32) -> Option<Self> {
        // u64: the products of a u32 cannot overflow it.
        let (w, h) = (u64::from(width), u64::from(height));
        if w * 9 / 16 == h {
            Some(Self::SixteenByNine)
        } else if w * 3 / 4 == h {
            Some(Self::FourByThree)
        } else {
            None
        }
    }
}

/// One camera's entry of the blob, before a mode is applied.
#[derive(Clone, Debug, PartialEq)]
pub struct RawCamera {
    /// Normalised parameters cx, cy, fx, fy, k1..k6, codx, cody, p2, p1 (principal point and
    /// focal lengths as fractions of the sensor's width and height, the rest unitless).
    pub params: [f64; 14],
    /// Distortion model.
    pub model: DistortionModel,
    /// Metric radius: the radius on the z = 1 plane beyond which the lens model is invalid
    /// (dimensionless; at most 0.0001, 0 included, means the SDK's default 1.7).
    pub metric_radius: f64,
    /// Transform from the depth camera's frame into this camera's frame.
    pub rt: RigidTransform,
    /// Sensor size in pixels (`SensorWidth`, `SensorHeight`). [`RawCalibration::parse`] accepts
    /// only what the SDK does: [`DEPTH_SENSOR_SIZE`] for the depth camera, a [`ColorAspect`]
    /// for the colour camera; a colour sensor that is not 16:9 by [`ColorAspect::of`] is
    /// treated as 4:3.
    pub sensor: (u32, u32),
}

impl RawCamera {
    /// The parameters normalised to the colour sensor's 4:3 frame: a 16:9 sensor's image is
    /// the middle 3/4 of that frame's rows (2304 of 3072 at 4096 wide, 1/8 of them above it),
    /// so its vertical fractions shrink by 3/4 and shift by 1/8.
    fn params_on_4x3_frame(&self) -> [f64; 14] {
        let mut p = self.params;
        if ColorAspect::of(self.sensor.0, self.sensor.1) == Some(ColorAspect::SixteenByNine) {
            p[1] = p[1] * 0.75 + 0.125;
            p[3] *= 0.75;
        }
        p
    }

    /// The intrinsics, pixels, of the mode cut from normalised parameters `p` by `geom`.
    fn intrinsics(&self, p: [f64; 14], geom: ModeGeometry) -> Intrinsics {
        let (bw, bh) = (f64::from(geom.binned.0), f64::from(geom.binned.1));
        let (crop_x, crop_y) = (f64::from(geom.crop.0), f64::from(geom.crop.1));
        Intrinsics {
            width: geom.output.0,
            height: geom.output.1,
            // The blob's principal point has (0, 0) at the first pixel's corner; holorig's
            // (and the SDK's output) at its centre.
            cx: p[0] * bw - crop_x - 0.5,
            cy: p[1] * bh - crop_y - 0.5,
            fx: p[2] * bw,
            fy: p[3] * bh,
            k: [p[4], p[5], p[6], p[7], p[8], p[9]],
            codx: p[10],
            cody: p[11],
            p2: p[12],
            p1: p[13],
            // The SDK reads a radius of at most 0.0001 (in f32) as "not estimated" and puts
            // its default in; do the same.
            metric_radius: if self.metric_radius as f32 > 0.0001_f32 {
                self.metric_radius
            } else {
                DEFAULT_METRIC_RADIUS
            },
            model: self.model,
        }
    }
}

/// The depth and colour cameras of one device's blob.
#[derive(Clone, Debug, PartialEq)]
pub struct RawCalibration {
    /// The depth camera.
    pub depth: RawCamera,
    /// The colour (PhotoVideo) camera.
    pub color: RawCamera,
}

impl RawCalibration {
    /// Parse the JSON text; `source_name` names it in errors.
    pub fn parse(text: &str, source_name: &str) -> Result<Self, CalibrationError> {
        // Blobs may start with a UTF-8 BOM and, straight from a device, end in NUL padding.
        let text = text.trim_start_matches('\u{feff}').trim_end_matches('\0');
        let root: Value = serde_json::from_str(text).map_err(|e| CalibrationError::Json {
            source_name: source_name.to_string(),
            message: e.to_string(),
        })?;
        let ctx = Ctx { source_name };
        let info = ctx.get(&root, "CalibrationInformation", "CalibrationInformation")?;
        let cams = ctx.get(info, "Cameras", "CalibrationInformation.Cameras")?;
        let cams = cams.as_array().ok_or_else(|| {
            ctx.err(
                "CalibrationInformation.Cameras",
                "expected an array of cameras",
            )
        })?;
        let mut depth = None;
        let mut color = None;
        for (i, cam) in cams.iter().enumerate() {
            let path = format!("CalibrationInformation.Cameras[{i}]");
            let purpose = ctx.string(cam, "Purpose", &path)?;
            let (slot, role) = match purpose {
                "CALIBRATION_CameraPurposeDepth" => (&mut depth, Role::Depth),
                "CALIBRATION_CameraPurposePhotoVideo" => (&mut color, Role::Color),
                _ => continue,
            };
            // The SDK, too, takes the first camera of each purpose.
            if slot.is_none() {
                let camera = ctx.camera(cam, &path)?;
                ctx.check_sensor(camera.sensor, role, &path)?;
                *slot = Some(camera);
            }
        }
        let missing = |what: &str| {
            ctx.err(
                "CalibrationInformation.Cameras",
                &format!("no camera with Purpose {what}"),
            )
        };
        Ok(Self {
            depth: depth.ok_or_else(|| missing("CALIBRATION_CameraPurposeDepth"))?,
            color: color.ok_or_else(|| missing("CALIBRATION_CameraPurposePhotoVideo"))?,
        })
    }

    /// Read and parse a calibration file.
    pub fn from_file(path: &Path) -> Result<Self, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The calibration in one depth mode and colour resolution.
    pub fn device_calibration(
        &self,
        depth: DepthMode,
        color: ColorResolution,
    ) -> DeviceCalibration {
        DeviceCalibration {
            depth: CameraCalibration {
                intrinsics: self.depth.intrinsics(self.depth.params, depth.geometry()),
            },
            color: CameraCalibration {
                intrinsics: self
                    .color
                    .intrinsics(self.color.params_on_4x3_frame(), color.geometry()),
            },
            // Each camera's Rt maps from the depth camera's frame; compose for depth -> colour.
            depth_to_color: self.color.rt.compose(&self.depth.rt.inverse()),
        }
    }
}

struct Ctx<'a> {
    source_name: &'a str,
}

/// Which camera an entry is, for the sensor sizes the SDK accepts.
#[derive(Clone, Copy)]
enum Role {
    Depth,
    Color,
}

impl Ctx<'_> {
    fn err(&self, field: &str, message: &str) -> CalibrationError {
        CalibrationError::Field {
            source_name: self.source_name.to_string(),
            field: field.to_string(),
            message: message.to_string(),
        }
    }

    fn get<'v>(&self, v: &'v Value, key: &str, path: &str) -> Result<&'v Value, CalibrationError> {
        v.get(key).ok_or_else(|| self.err(path, "missing"))
    }

    fn string<'v>(
        &self,
        v: &'v Value,
        key: &str,
        parent: &str,
    ) -> Result<&'v str, CalibrationError> {
        let path = format!("{parent}.{key}");
        self.get(v, key, &path)?
            .as_str()
            .ok_or_else(|| self.err(&path, "expected a string"))
    }

    fn number(&self, v: &Value, path: &str) -> Result<f64, CalibrationError> {
        let x = v
            .as_f64()
            .ok_or_else(|| self.err(path, &format!("expected a number, found {v}")))?;
        if !x.is_finite() {
            return Err(self.err(path, "not finite"));
        }
        Ok(x)
    }

    fn numbers<const N: usize>(
        &self,
        v: &Value,
        key: &str,
        parent: &str,
    ) -> Result<[f64; N], CalibrationError> {
        let path = format!("{parent}.{key}");
        let arr = self
            .get(v, key, &path)?
            .as_array()
            .ok_or_else(|| self.err(&path, "expected an array of numbers"))?;
        if arr.len() < N {
            return Err(self.err(&path, &format!("expected {N} numbers, found {}", arr.len())));
        }
        let mut out = [0.0; N];
        for (i, x) in arr.iter().take(N).enumerate() {
            out[i] = self.number(x, &format!("{path}[{i}]"))?;
        }
        Ok(out)
    }

    fn camera(&self, cam: &Value, path: &str) -> Result<RawCamera, CalibrationError> {
        let ipath = format!("{path}.Intrinsics");
        let intr = self.get(cam, "Intrinsics", &ipath)?;
        let model = match self.string(intr, "ModelType", &ipath)? {
            "CALIBRATION_LensDistortionModelBrownConrady" => DistortionModel::BrownConrady,
            "CALIBRATION_LensDistortionModelRational6KT" => DistortionModel::Rational6Kt,
            other => {
                return Err(self.err(
                    &format!("{ipath}.ModelType"),
                    &format!(
                        "unsupported model {other:?} (expected CALIBRATION_LensDistortionModelBrownConrady or CALIBRATION_LensDistortionModelRational6KT)"
                    ),
                ));
            }
        };
        let params: [f64; 14] = self.numbers(intr, "ModelParameters", &ipath)?;
        for (i, name) in ["fx", "fy"].iter().enumerate() {
            if params[2 + i] <= 0.0 {
                return Err(self.err(
                    &format!("{ipath}.ModelParameters[{}]", 2 + i),
                    &format!(
                        "focal length {name} must be positive, found {}",
                        params[2 + i]
                    ),
                ));
            }
        }
        let metric_radius = self.number(
            self.get(cam, "MetricRadius", &format!("{path}.MetricRadius"))?,
            &format!("{path}.MetricRadius"),
        )?;
        let rtpath = format!("{path}.Rt");
        let rt = self.get(cam, "Rt", &rtpath)?;
        let rotation: [f64; 9] = self.numbers(rt, "Rotation", &rtpath)?;
        let translation: [f64; 3] = self.numbers(rt, "Translation", &rtpath)?;
        let rt = RigidTransform::from_row_major(rotation, translation);
        let det = rt.rotation.determinant();
        if (det - 1.0).abs() > 1e-3 {
            return Err(self.err(
                &format!("{rtpath}.Rotation"),
                &format!("not a rotation (determinant {det})"),
            ));
        }
        let dim = |key: &str| -> Result<u32, CalibrationError> {
            let p = format!("{path}.{key}");
            let x = self.number(self.get(cam, key, &p)?, &p)?;
            // The SDK keeps sizes in a C int.
            if x < 1.0 || x.fract() != 0.0 || x > f64::from(i32::MAX) {
                return Err(self.err(
                    &p,
                    &format!("expected a positive whole number of pixels, found {x}"),
                ));
            }
            Ok(x as u32)
        };
        Ok(RawCamera {
            params,
            model,
            metric_radius,
            rt,
            sensor: (dim("SensorWidth")?, dim("SensorHeight")?),
        })
    }

    /// Refuse a sensor size the SDK refuses: its modes are cut from a 1024x1024 depth sensor
    /// and from a 4:3 or 16:9 colour sensor only.
    fn check_sensor(
        &self,
        (width, height): (u32, u32),
        role: Role,
        path: &str,
    ) -> Result<(), CalibrationError> {
        let refuse = |key: &str, value: u32, reason: String| CalibrationError::SensorSize {
            source_name: self.source_name.to_string(),
            field: format!("{path}.{key}"),
            value,
            reason,
        };
        match role {
            Role::Depth => {
                let (w, h) = DEPTH_SENSOR_SIZE;
                let reason = || {
                    format!(
                        "the Azure Kinect SDK accepts only a {w}x{h} depth sensor (this one is {width}x{height})"
                    )
                };
                if width != w {
                    return Err(refuse("SensorWidth", width, reason()));
                }
                if height != h {
                    return Err(refuse("SensorHeight", height, reason()));
                }
            }
            Role::Color => {
                if ColorAspect::of(width, height).is_none() {
                    let w = u64::from(width);
                    return Err(refuse(
                        "SensorHeight",
                        height,
                        format!(
                            "with SensorWidth {width} the colour sensor is neither 4:3 (height {}) nor 16:9 (height {}), the only aspect ratios the Azure Kinect SDK accepts",
                            w * 3 / 4,
                            w * 9 / 16
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data/k4a")
            .join(name)
    }

    #[test]
    fn reads_the_retail_device_blob() {
        let raw = RawCalibration::from_file(&shared("pyk4a-calibration.json")).expect("parses");
        assert_eq!(raw.depth.model, DistortionModel::BrownConrady);
        assert_eq!(raw.depth.sensor, (1024, 1024));
        assert_eq!(raw.color.sensor, (4096, 3072));
        let cal = raw.device_calibration(DepthMode::NfovUnbinned, ColorResolution::R720p);
        let d = cal.depth.intrinsics;
        assert_eq!((d.width, d.height), (640, 576));
        assert!((d.cx - (0.5129697918891907 * 1024.0 - 192.5)).abs() < 1e-9);
        assert!((d.fx - 0.4927808940410614 * 1024.0).abs() < 1e-9);
        // p1/p2 come from the last two parameters, in the order p2, p1.
        assert_eq!(d.p2, -7.210415787994862e-05);
        assert_eq!(d.p1, 2.0557534298859537e-05);
        let c = cal.color.intrinsics;
        assert_eq!((c.width, c.height), (1280, 720));
        assert!((c.cy - (0.5066176056861877 * 960.0 - 120.5)).abs() < 1e-9);
        assert!((cal.depth_to_color.translation_m.x - -0.032083429396152496).abs() < 1e-12);
    }

    #[test]
    fn reads_the_rational6kt_blob() {
        let raw = RawCalibration::from_file(&shared("sdk-test-calibration-rational6kt.json"))
            .expect("parses");
        assert_eq!(raw.depth.model, DistortionModel::Rational6Kt);
    }

    #[test]
    fn errors_name_the_field() {
        let text = std::fs::read_to_string(shared("pyk4a-calibration.json")).expect("read");
        let broken = text.replacen("\"ModelParameters\"", "\"ModelParameterz\"", 1);
        let e = RawCalibration::parse(&broken, "x.json").expect_err("must fail");
        let msg = e.to_string();
        assert!(
            msg.contains("CalibrationInformation.Cameras[0].Intrinsics.ModelParameters"),
            "{msg}"
        );
        let e = RawCalibration::parse("{", "y.json").expect_err("must fail");
        assert!(e.to_string().starts_with("y.json: not valid JSON"), "{e}");
    }

    /// The retail blob with each edit (camera index, key, value) made: a fixture built here.
    fn retail_with(edits: &[(usize, &str, Value)]) -> String {
        let text = std::fs::read_to_string(shared("pyk4a-calibration.json")).expect("read");
        let mut v: Value = serde_json::from_str(&text).expect("JSON");
        for (index, key, value) in edits {
            v["CalibrationInformation"]["Cameras"][*index][*key] = value.clone();
        }
        v.to_string()
    }

    #[test]
    fn colour_aspect_follows_the_sdks_integer_test() {
        use ColorAspect::*;
        for (w, h, want) in [
            (4096, 3072, Some(FourByThree)),
            (2048, 1536, Some(FourByThree)),
            (3840, 2160, Some(SixteenByNine)),
            (1920, 1080, Some(SixteenByNine)),
            // Integer division: a pixel off the ratio still counts, as in the SDK.
            (4097, 3072, Some(FourByThree)),
            (3841, 2160, Some(SixteenByNine)),
            (4096, 2048, None),
            (1024, 1024, None),
            (4096, 3073, None),
        ] {
            assert_eq!(ColorAspect::of(w, h), want, "{w}x{h}");
        }
    }

    #[test]
    fn a_16x9_colour_sensor_is_cut_from_its_4x3_frame() {
        let four_three = RawCalibration::from_file(&shared("pyk4a-calibration.json")).expect("4:3");
        let text = retail_with(&[
            (1, "SensorWidth", 3840.into()),
            (1, "SensorHeight", 2160.into()),
        ]);
        let raw = RawCalibration::parse(&text, "16x9.json").expect("16:9 parses");
        assert_eq!(raw.color.sensor, (3840, 2160));
        let p = raw.color.params;
        let cal = raw.device_calibration(DepthMode::NfovUnbinned, ColorResolution::R720p);
        let c = cal.color.intrinsics;
        // 16:9 out of a 16:9 sensor is a plain scaling: 720 rows for the sensor's height.
        assert_eq!((c.width, c.height), (1280, 720));
        assert!((c.fx - p[2] * 1280.0).abs() < 1e-9, "{}", c.fx);
        assert!((c.fy - p[3] * 720.0).abs() < 1e-9, "{}", c.fy);
        assert!((c.cx - (p[0] * 1280.0 - 0.5)).abs() < 1e-9, "{}", c.cx);
        assert!((c.cy - (p[1] * 720.0 - 0.5)).abs() < 1e-9, "{}", c.cy);
        // The 4:3 sensor's 720P keeps the middle 720 of 960 rows: fy is 4/3 of the above.
        let old = four_three.device_calibration(DepthMode::NfovUnbinned, ColorResolution::R720p);
        assert!((old.color.intrinsics.fy / c.fy - 4.0 / 3.0).abs() < 1e-12);
        // 4:3 out of a 16:9 sensor: its image is the middle 1152 of 1536 rows.
        let c = raw
            .device_calibration(DepthMode::NfovUnbinned, ColorResolution::R1536p)
            .color
            .intrinsics;
        assert_eq!((c.width, c.height), (2048, 1536));
        assert!((c.fy - p[3] * 1152.0).abs() < 1e-9, "{}", c.fy);
        assert!(
            (c.cy - (p[1] * 1152.0 + 192.0 - 0.5)).abs() < 1e-9,
            "{}",
            c.cy
        );
        // The depth camera does not change.
        assert_eq!(cal.depth, old.depth);
    }

    #[test]
    fn sensor_sizes_the_sdk_refuses_are_refused() {
        for (edits, field, value) in [
            (
                vec![(1, "SensorHeight", 2048.into())],
                "CalibrationInformation.Cameras[1].SensorHeight",
                2048,
            ),
            (
                vec![
                    (0, "SensorWidth", 512.into()),
                    (0, "SensorHeight", 512.into()),
                ],
                "CalibrationInformation.Cameras[0].SensorWidth",
                512,
            ),
            (
                vec![(0, "SensorHeight", 576.into())],
                "CalibrationInformation.Cameras[0].SensorHeight",
                576,
            ),
        ] {
            let text = retail_with(&edits);
            let e = RawCalibration::parse(&text, "bad.json").expect_err(field);
            let CalibrationError::SensorSize {
                field: f, value: v, ..
            } = &e
            else {
                panic!("{field}: expected a sensor size error, got {e:?}");
            };
            assert_eq!((f.as_str(), *v), (field, value), "{e}");
            let msg = e.to_string();
            assert!(msg.contains(&format!("{field} = {value}")), "{msg}");
            assert!(msg.contains("Azure Kinect SDK accepts"), "{msg}");
        }
        let text = retail_with(&[(1, "SensorWidth", 4096.5.into())]);
        let e = RawCalibration::parse(&text, "bad.json").expect_err("half a pixel");
        assert!(e.to_string().contains("Cameras[1].SensorWidth"), "{e}");
    }

    #[test]
    fn a_radius_the_sdk_calls_unestimated_is_the_default() {
        for (radius, want) in [(0.0, DEFAULT_METRIC_RADIUS), (5e-5, DEFAULT_METRIC_RADIUS)] {
            let text = retail_with(&[(0, "MetricRadius", radius.into())]);
            let raw = RawCalibration::parse(&text, "r.json").expect("parses");
            let k = raw
                .device_calibration(DepthMode::NfovUnbinned, ColorResolution::R720p)
                .depth
                .intrinsics;
            assert_eq!(k.metric_radius, want, "{radius}");
        }
    }
}
