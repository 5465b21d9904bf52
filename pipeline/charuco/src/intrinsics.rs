//! Colour camera intrinsics from a file: an Azure Kinect calibration JSON (the colour camera's
//! intrinsics in the mode whose image size is asked for), or an OpenCV FileStorage file (YAML
//! or XML) with a 3x3 camera matrix under `camera_matrix` or `K` and distortion coefficients
//! under `distortion_coefficients`, `dist` or `D` (OpenCV's order: k1, k2, p1, p2[, k3[, k4,
//! k5, k6]]).

use holorig_core::camera::{DEFAULT_METRIC_RADIUS, DistortionModel, Intrinsics};
use holorig_k4a_calibration::{CalibrationError, ColorResolution, DepthMode, RawCalibration};
use opencv::core::{self, FileStorage, Mat};
use opencv::prelude::*;
use std::path::Path;

/// Why intrinsics could not be read.
#[derive(Debug, thiserror::Error)]
pub enum IntrinsicsFileError {
    /// The file does not exist or cannot be read.
    #[error("{path}: cannot read: {message}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        message: String,
    },
    /// The Azure Kinect calibration is malformed.
    #[error(transparent)]
    Kinect(#[from] CalibrationError),
    /// No colour mode of the device gives images of this size.
    #[error("{path}: no Azure Kinect colour mode is {width}x{height}")]
    NoMode {
        /// The file.
        path: String,
        /// Image width, pixels.
        width: u32,
        /// Image height, pixels.
        height: u32,
    },
    /// The OpenCV file is malformed, or a key is missing or wrong.
    #[error("{path}: {key}: {message}")]
    Key {
        /// The file.
        path: String,
        /// The key (or keys tried).
        key: String,
        /// What is wrong.
        message: String,
    },
}

/// Read intrinsics for images of `width x height` pixels from `path` (`.json`: Azure Kinect,
/// whose colour or depth camera mode of that size is taken; otherwise OpenCV FileStorage).
pub fn read_intrinsics(
    path: &Path,
    width: u32,
    height: u32,
) -> Result<Intrinsics, IntrinsicsFileError> {
    let name = path.display().to_string();
    if let Err(e) = std::fs::metadata(path) {
        return Err(IntrinsicsFileError::Io {
            path: name,
            message: e.to_string(),
        });
    }
    let is_json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    if is_json {
        let raw = RawCalibration::from_file(path)?;
        // The colour camera's modes, then the depth camera's (an IR frame): no size is shared.
        let colour = ColorResolution::ALL.into_iter().map(|r| {
            raw.device_calibration(DepthMode::NfovUnbinned, r)
                .color
                .intrinsics
        });
        let depth = DepthMode::ALL.into_iter().map(|m| {
            raw.device_calibration(m, ColorResolution::R720p)
                .depth
                .intrinsics
        });
        return colour
            .chain(depth)
            .find(|k| k.width == width && k.height == height)
            .ok_or(IntrinsicsFileError::NoMode {
                path: name,
                width,
                height,
            });
    }
    read_opencv(path, &name, width, height)
}

fn read_opencv(
    path: &Path,
    name: &str,
    width: u32,
    height: u32,
) -> Result<Intrinsics, IntrinsicsFileError> {
    let key_err = |key: &str, message: String| IntrinsicsFileError::Key {
        path: name.to_string(),
        key: key.to_string(),
        message,
    };
    let fs = FileStorage::new(path, core::FileStorage_READ, "").map_err(|e| {
        key_err(
            "(file)",
            format!("not an OpenCV FileStorage file: {}", e.message),
        )
    })?;
    if !fs.is_opened().unwrap_or(false) {
        return Err(key_err("(file)", "not an OpenCV FileStorage file".into()));
    }
    let values = |keys: &[&str]| -> Result<Option<(String, Vec<f64>)>, IntrinsicsFileError> {
        for key in keys {
            let node = fs.get(key).map_err(|e| key_err(key, e.message.clone()))?;
            if node.empty().unwrap_or(true) || node.is_none().unwrap_or(true) {
                continue;
            }
            let m = node
                .mat()
                .map_err(|e| key_err(key, format!("not a matrix: {}", e.message)))?;
            let mut d = Mat::default();
            m.convert_to(&mut d, core::CV_64F, 1.0, 0.0)
                .map_err(|e| key_err(key, format!("not a numeric matrix: {}", e.message)))?;
            let n = d.total();
            let v = (0..n)
                .map(|i| d.at::<f64>(i as i32).copied())
                .collect::<Result<Vec<f64>, _>>()
                .map_err(|e| key_err(key, e.message))?;
            return Ok(Some((key.to_string(), v)));
        }
        Ok(None)
    };
    let (kkey, k) = values(&["camera_matrix", "K"])?
        .ok_or_else(|| key_err("camera_matrix (or K)", "missing".into()))?;
    if k.len() != 9 || k.iter().any(|v| !v.is_finite()) || k[0] <= 0.0 || k[4] <= 0.0 {
        return Err(key_err(
            &kkey,
            format!("expected a 3x3 matrix with positive focal lengths, got {k:?}"),
        ));
    }
    let (dkey, d) = values(&["distortion_coefficients", "dist", "D"])?
        .unwrap_or(("distortion_coefficients".into(), Vec::new()));
    if !matches!(d.len(), 0 | 4 | 5 | 8) || d.iter().any(|v| !v.is_finite()) {
        return Err(key_err(
            &dkey,
            format!(
                "expected 4, 5 or 8 finite coefficients (k1, k2, p1, p2, k3, k4, k5, k6), got {}",
                d.len()
            ),
        ));
    }
    let c = |i: usize| d.get(i).copied().unwrap_or(0.0);
    Ok(Intrinsics {
        width,
        height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        k: [c(0), c(1), c(4), c(5), c(6), c(7)],
        codx: 0.0,
        cody: 0.0,
        p1: c(2),
        p2: c(3),
        metric_radius: DEFAULT_METRIC_RADIUS,
        model: DistortionModel::BrownConrady,
    })
}

/// Write `k` as an OpenCV YAML file (`camera_matrix`, `distortion_coefficients`,
/// `image_width`, `image_height`), as OpenCV's calibration tools do.
pub fn opencv_yaml(k: &Intrinsics) -> String {
    let d = [k.k[0], k.k[1], k.p1, k.p2, k.k[2], k.k[3], k.k[4], k.k[5]];
    let list = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:e}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {} ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 8\n   dt: d\n   data: [ {} ]\n",
        k.width,
        k.height,
        list(&[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]),
        list(&d)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_round_trips_and_bad_keys_are_named() {
        let dir = holorig_core::scratch::ScratchDir::new("intr").expect("dir");
        let mut k = Intrinsics::pinhole(1280, 720, 605.5, 604.25, 639.1, 366.7);
        k.k = [0.5, -2.5, 1.5, 0.4, -2.4, 1.4];
        k.p1 = 1e-4;
        k.p2 = -2e-4;
        let good = dir.join("cam.yml");
        std::fs::write(&good, opencv_yaml(&k)).expect("write");
        let back = read_intrinsics(&good, 1280, 720).expect("read");
        assert_eq!(back, k);
        let bad = dir.join("bad.yml");
        std::fs::write(
            &bad,
            opencv_yaml(&k).replace("camera_matrix", "camera_matrx"),
        )
        .expect("write");
        let e = read_intrinsics(&bad, 1280, 720)
            .expect_err("no matrix")
            .to_string();
        assert!(e.contains("bad.yml") && e.contains("camera_matrix"), "{e}");
        let short = dir.join("short.yml");
        std::fs::write(
            &short,
            opencv_yaml(&k)
                .replace("cols: 8", "cols: 6")
                .replace(&format!(", {:e}, {:e} ]", k.k[4], k.k[5]), " ]"),
        )
        .expect("write");
        let e = read_intrinsics(&short, 1280, 720)
            .expect_err("six")
            .to_string();
        assert!(e.contains("distortion_coefficients"), "{e}");
        let e = read_intrinsics(&dir.join("none.yml"), 1280, 720)
            .expect_err("missing")
            .to_string();
        assert!(e.contains("none.yml"), "{e}");
    }
}
