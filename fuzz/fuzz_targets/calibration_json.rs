//! `calibration_json`: any bytes, as UTF-8 text, through
//! `holorig_k4a_calibration::RawCalibration::parse` (the Azure Kinect's calibration blob, as
//! recordings and devices hand it over) and, when it parses, the mode-specific calibration
//! (`RawCalibration::device_calibration`) for every depth mode and colour resolution, with the
//! corners and centre of the depth image unprojected, moved into the colour camera and projected
//! there, as turning a depth image into coloured points does. Errors are fine; panics, hangs
//! and huge allocations are not.
#![no_main]

use holorig_core::camera::DeviceCalibration;
use holorig_k4a_calibration::{ColorResolution, DepthMode, RawCalibration};
use libfuzzer_sys::fuzz_target;

/// The mode-specific calibration, whether `device_calibration` returns it or a `Result` of it
/// (a mode the sensor cannot give being an error).
trait ModeCalibration {
    fn calibration(self) -> Option<DeviceCalibration>;
}

impl ModeCalibration for DeviceCalibration {
    fn calibration(self) -> Option<DeviceCalibration> {
        Some(self)
    }
}

impl<E: std::fmt::Display> ModeCalibration for Result<DeviceCalibration, E> {
    fn calibration(self) -> Option<DeviceCalibration> {
        self.map_err(|e| std::hint::black_box(e.to_string())).ok()
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let raw = match RawCalibration::parse(text, "fuzz.json") {
        Ok(raw) => raw,
        Err(e) => {
            std::hint::black_box(e.to_string());
            return;
        }
    };
    for depth in DepthMode::ALL {
        for color in ColorResolution::ALL {
            let Some(cal) = raw.device_calibration(depth, color).calibration() else {
                continue;
            };
            let d = &cal.depth.intrinsics;
            let (w, h) = (f64::from(d.width), f64::from(d.height));
            for uv in [
                [0.0, 0.0],
                [w - 1.0, 0.0],
                [0.0, h - 1.0],
                [w - 1.0, h - 1.0],
                [w / 2.0, h / 2.0],
            ] {
                if let Some(p) = d.unproject_depth(uv, 1.0) {
                    let q = cal.depth_to_color.apply(p);
                    std::hint::black_box(cal.color.intrinsics.project_to_image(q));
                }
            }
        }
    }
});
