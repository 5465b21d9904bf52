//! The rig's extrinsics file (TOML), as `holorig calibrate` writes it: every camera's
//! depth-camera-to-world pose, with how well the calibration fitted it.
//!
//! Units: metres for translations and residuals are in millimetres (the `_mm` keys); rotations
//! are row-major 3x3 matrices mapping depth-camera axes into world axes. The world frame is the
//! reference camera's depth-camera frame.

use crate::ConfigError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One camera's pose and fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraExtrinsics {
    /// Index of the camera in the rig, `0..cameras`.
    pub index: usize,
    /// The device's serial number, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial: Option<String>,
    /// Depth-camera-to-world rotation, row-major 3x3.
    pub rotation: [f64; 9],
    /// Depth-camera-to-world translation (the camera's position in the world), metres.
    pub translation_m: [f64; 3],
    /// Mean distance of this camera's matched target points to the other cameras' views of
    /// them after the fit, millimetres.
    pub residual_mean_mm: f64,
    /// Largest such distance, millimetres.
    pub residual_max_mm: f64,
    /// Target points (corners) of this camera the fit used.
    pub corners_used: usize,
    /// The depth camera's systematic error as the marker calibration measured it against
    /// the target's faces (the markerless refinement corrects the depth by it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_correction: Option<DepthCorrection>,
}

/// A depth camera's systematic error: it reports `z * (1 + scale) + offset_mm / 1000` metres
/// for a point at depth `z` metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthCorrection {
    /// Offset, millimetres (within +-50).
    pub offset_mm: f64,
    /// Relative scale error (within +-0.05).
    pub scale: f64,
}

// The file keeps millimetres; the pipeline's type metres. Mapped here, both ways.
impl From<DepthCorrection> for holorig_core::camera::DepthCorrection {
    fn from(d: DepthCorrection) -> Self {
        Self {
            offset_m: d.offset_mm * 1e-3,
            scale: d.scale,
        }
    }
}

impl From<holorig_core::camera::DepthCorrection> for DepthCorrection {
    fn from(d: holorig_core::camera::DepthCorrection) -> Self {
        Self {
            offset_mm: d.offset_m * 1e3,
            scale: d.scale,
        }
    }
}

/// The extrinsics of a whole rig.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extrinsics {
    /// The camera whose depth frame is the world (its pose is the identity).
    pub reference_camera: usize,
    /// What the world frame is, in words.
    pub world_frame: String,
    /// The solver that produced the poses.
    pub solver: String,
    /// Its iterations.
    pub iterations: usize,
    /// When the calibration ran, UTC, RFC 3339.
    pub date: String,
    /// Per camera, in index order.
    #[serde(rename = "camera")]
    pub cameras: Vec<CameraExtrinsics>,
}

/// How far a stored rotation may be from orthonormal: the file keeps 17 digits, so anything
/// larger than rounding means a hand edit gone wrong.
const ORTHONORMAL_TOLERANCE: f64 = 1e-6;

impl Extrinsics {
    /// Every camera's depth correction in index order; none where the file has none.
    pub fn depth_corrections(&self) -> Vec<holorig_core::camera::DepthCorrection> {
        self.cameras
            .iter()
            .map(|c| c.depth_correction.map(Into::into).unwrap_or_default())
            .collect()
    }

    /// Parse and validate TOML text; `path` names it in errors.
    pub fn parse(text: &str, path: &str) -> Result<Self, ConfigError> {
        let file: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        file.validate(path, Some(text))?;
        Ok(file)
    }

    /// Read, parse and validate a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let (text, name) = crate::read_text(path)?;
        Self::parse(&text, &name)
    }

    /// The TOML text (validated first, so no NaN or broken rotation is ever written).
    pub fn to_toml(&self, path: &str) -> Result<String, ConfigError> {
        self.validate(path, None)?;
        toml::to_string(self).map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })
    }

    /// Validate and write to `path`.
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        let name = path.display().to_string();
        let text = self.to_toml(&name)?;
        std::fs::write(path, text).map_err(|source| ConfigError::Io { path: name, source })
    }

    /// Check every value: camera indices are `0..cameras` in order, the reference is one of
    /// them, every number is finite, every rotation is orthonormal with determinant +1.
    /// `text`, when given, is searched for the line of the offending key.
    pub fn validate(&self, path: &str, text: Option<&str>) -> Result<(), ConfigError> {
        let bad = |camera: Option<usize>, key: &str, message: String| {
            let full = match camera {
                Some(c) => format!("camera[{c}].{key}"),
                None => key.to_string(),
            };
            // The line, when found, leads the message (the rig file's errors put it there too).
            let message = match text.and_then(|t| line_of(t, camera, key)) {
                Some(l) => format!("line {l}: {message}"),
                None => message,
            };
            ConfigError::Value {
                path: path.to_string(),
                key: full,
                message,
            }
        };
        if self.cameras.is_empty() {
            return Err(bad(None, "camera", "no camera".into()));
        }
        if self.reference_camera >= self.cameras.len() {
            return Err(bad(
                None,
                "reference_camera",
                format!(
                    "{} is not one of the {} cameras",
                    self.reference_camera,
                    self.cameras.len()
                ),
            ));
        }
        for (k, c) in self.cameras.iter().enumerate() {
            if c.index != k {
                return Err(bad(
                    Some(k),
                    "index",
                    format!("{}: cameras must be listed in index order from 0", c.index),
                ));
            }
            if !c.translation_m.iter().all(|v| v.is_finite()) {
                return Err(bad(Some(k), "translation_m", "not finite".into()));
            }
            for (key, v) in [
                ("residual_mean_mm", c.residual_mean_mm),
                ("residual_max_mm", c.residual_max_mm),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(bad(Some(k), key, format!("{v}: must be finite and >= 0")));
                }
            }
            if let Some(d) = c.depth_correction {
                if !(d.offset_mm.is_finite() && d.offset_mm.abs() <= 50.0) {
                    return Err(bad(
                        Some(k),
                        "depth_correction.offset_mm",
                        format!("{}: must be finite, within +-50", d.offset_mm),
                    ));
                }
                if !(d.scale.is_finite() && d.scale.abs() <= 0.05) {
                    return Err(bad(
                        Some(k),
                        "depth_correction.scale",
                        format!("{}: must be finite, within +-0.05", d.scale),
                    ));
                }
            }
            if let Some(why) = rotation_problem(&c.rotation) {
                return Err(bad(Some(k), "rotation", why));
            }
        }
        Ok(())
    }
}

/// Why `r` (row-major) is not a proper rotation, if it is not.
fn rotation_problem(r: &[f64; 9]) -> Option<String> {
    if !r.iter().all(|v| v.is_finite()) {
        return Some("not finite".into());
    }
    let row = |i: usize| [r[3 * i], r[3 * i + 1], r[3 * i + 2]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    for i in 0..3 {
        for j in i..3 {
            let want = if i == j { 1.0 } else { 0.0 };
            let got = dot(row(i), row(j));
            if (got - want).abs() > ORTHONORMAL_TOLERANCE {
                return Some(format!(
                    "not orthonormal: rows {i} and {j} have dot product {got}"
                ));
            }
        }
    }
    let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
        + r[2] * (r[3] * r[7] - r[4] * r[6]);
    if det < 0.0 {
        return Some(format!("determinant {det}: a reflection, not a rotation"));
    }
    None
}

/// 1-based line of `key` at the top level (`camera` None) or within the `camera`-th
/// `[[camera]]` table.
fn line_of(text: &str, camera: Option<usize>, key: &str) -> Option<usize> {
    let mut seen: Option<usize> = None;
    for (n, line) in text.lines().enumerate() {
        let t = line.trim_start();
        if t.starts_with("[[camera]]") {
            seen = Some(seen.map_or(0, |s| s + 1));
            continue;
        }
        let here = match camera {
            None => seen.is_none(),
            Some(c) => seen == Some(c),
        };
        let is_key = t
            .strip_prefix(key)
            .is_some_and(|rest| rest.trim_start().starts_with('='));
        if here && is_key {
            return Some(n + 1);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Extrinsics {
        let (s, c) = (0.3f64.sin(), 0.3f64.cos());
        Extrinsics {
            reference_camera: 0,
            world_frame: "camera 0 depth camera".into(),
            solver: "joint".into(),
            iterations: 7,
            date: "2025-01-02T03:04:05Z".into(),
            cameras: vec![
                CameraExtrinsics {
                    index: 0,
                    serial: Some("000123".into()),
                    rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    translation_m: [0.0; 3],
                    residual_mean_mm: 0.8,
                    residual_max_mm: 2.1,
                    corners_used: 40,
                    depth_correction: None,
                },
                CameraExtrinsics {
                    index: 1,
                    serial: None,
                    rotation: [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0],
                    translation_m: [0.1234567890123, -1.7, 0.25],
                    residual_mean_mm: 1.1,
                    residual_max_mm: 3.0,
                    corners_used: 35,
                    depth_correction: Some(DepthCorrection {
                        offset_mm: -1.2,
                        scale: 0.0003,
                    }),
                },
            ],
        }
    }

    #[test]
    fn save_then_load_gives_the_same_values_bit_for_bit() {
        let dir = holorig_core::scratch::ScratchDir::new("extr").expect("dir");
        let path = dir.join("extrinsics.toml");
        let e = sample();
        e.save(&path).expect("save");
        assert_eq!(Extrinsics::load(&path).expect("load"), e);
    }

    #[test]
    fn depth_corrections_come_out_in_metres_per_camera() {
        let d = sample().depth_corrections();
        assert_eq!(d.len(), 2);
        assert!(d[0].is_none());
        assert!((d[1].offset_m + 0.0012).abs() < 1e-15 && d[1].scale == 0.0003);
        // And back into the file's millimetres.
        let back = DepthCorrection::from(d[1]);
        assert!((back.offset_mm + 1.2).abs() < 1e-12 && back.scale == 0.0003);
    }

    #[test]
    fn errors_name_the_file_line_and_key() {
        let text = sample().to_toml("x").expect("text");
        // A rotation scaled by 2 in its second camera.
        let broken = text.replacen(
            "rotation = [",
            "rotation = [2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 2.0, ",
            1,
        );
        let e = Extrinsics::parse(&broken, "r.toml").expect_err("wrong length");
        assert!(
            e.to_string().contains("r.toml") && e.to_string().contains("line"),
            "{e}"
        );
        let mut bad = sample();
        bad.cameras[1].rotation = [2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let text = toml::to_string(&bad).expect("serialise");
        let e = Extrinsics::parse(&text, "b.toml").expect_err("not orthonormal");
        let line = text
            .lines()
            .enumerate()
            .filter(|(_, l)| l.starts_with("rotation"))
            .nth(1)
            .map(|(n, _)| n + 1)
            .expect("second rotation");
        assert_eq!(
            e.to_string(),
            format!(
                "b.toml: camera[1].rotation: line {line}: not orthonormal: rows 0 and 0 have dot product 4"
            )
        );
        let e = Extrinsics::parse(&text.replace("solver", "solvr"), "c.toml").expect_err("key");
        assert!(e.to_string().contains("solvr"), "{e}");
        let mut nan = sample();
        nan.cameras[1].residual_mean_mm = f64::NAN;
        let e = nan.to_toml("n.toml").expect_err("NaN is never written");
        assert!(e.to_string().contains("camera[1].residual_mean_mm"), "{e}");
        let mut bias = sample();
        bias.cameras[1].depth_correction = Some(DepthCorrection {
            offset_mm: 80.0,
            scale: 0.0,
        });
        let e = bias.to_toml("d.toml").expect_err("an offset of 8 cm");
        assert!(
            e.to_string()
                .contains("camera[1].depth_correction.offset_mm"),
            "{e}"
        );
        let mut far = sample();
        far.reference_camera = 5;
        assert!(far.to_toml("f.toml").is_err());
        let mut mirror = sample();
        mirror.cameras[0].rotation[8] = -1.0;
        let e = mirror.to_toml("m.toml").expect_err("reflection");
        assert!(e.to_string().contains("reflection"), "{e}");
    }
}
