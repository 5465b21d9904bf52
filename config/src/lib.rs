//! The demo's rig file ([`RigFile`]) and the appliance's ([`Rig`], module [`rig`]). The demo's:
//! one TOML document describing a run. Every field has a default, so an empty
//! file is a valid configuration (the synthetic rig with three viewers); `demo.toml` beside this
//! crate spells the defaults out.
//!
//! Units: metres, seconds, frames; wavelengths in metres.

pub mod extrinsics;
pub mod locate;
pub mod rig;

pub use locate::{ConfigErrors, Located};
pub use rig::Rig;

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a rig file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML is malformed or a key is unknown or of the wrong type; the message carries
    /// the line, column and key.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A value is out of range.
    #[error("{path}: {key}: {message}")]
    Value {
        /// The file.
        path: String,
        /// The key, e.g. `hologram.pitch_m`.
        key: String,
        /// What is wrong, with the allowed values.
        message: String,
    },
}

/// A file's text and its name for messages.
pub(crate) fn read_text(path: &Path) -> Result<(String, String), ConfigError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: name.clone(),
        source,
    })?;
    Ok((text, name))
}

/// The synthetic rig.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSection {
    /// Seed of every random draw.
    pub seed: u64,
    /// Frames per camera before the run ends.
    pub frames: u64,
    /// Depth noise model: `kinect` or `none`.
    pub noise: String,
    /// Ring radius, metres.
    pub ring_radius_m: f64,
    /// Deliver frames at 30 fps (true) or as fast as the pipeline takes them.
    pub real_time: bool,
}

impl Default for SimSection {
    fn default() -> Self {
        Self {
            seed: 1,
            frames: 15,
            noise: "kinect".into(),
            ring_radius_m: 1.7,
            real_time: true,
        }
    }
}

/// Fusion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionSection {
    /// Depth range kept, metres.
    pub range_m: [f64; 2],
    /// World box kept, min corner, metres.
    pub roi_min_m: [f64; 3],
    /// World box kept, max corner, metres.
    pub roi_max_m: [f64; 3],
    /// Merge voxel edge, metres.
    pub voxel_m: f64,
    /// Most points in the fused cloud.
    pub point_budget: usize,
    /// Frames of the empty scene each camera's background model is learned from at start
    /// (0 = no background model; the box and the floor fit still apply).
    pub background_frames: u32,
}

impl Default for FusionSection {
    fn default() -> Self {
        Self {
            range_m: [0.1, 2.0],
            roi_min_m: [-0.7, -0.7, 0.03],
            roi_max_m: [0.7, 0.7, 2.1],
            voxel_m: 0.005,
            point_budget: 12_000,
            background_frames: 3,
        }
    }
}

/// The hologram.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HologramSection {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Pixel pitch, metres.
    pub pitch_m: f64,
    /// Wavelengths, metres.
    pub wavelengths_m: Vec<f64>,
    /// Distance of the object's centre from the hologram plane, metres.
    pub distance_m: f64,
    /// Fraction of the aperture the object fills.
    pub fill: f64,
    /// Paper eq. 6.
    pub backface_cull: bool,
    /// Paper eq. 7.
    pub angle_weight: bool,
    /// `nyquist` or `full`.
    pub zone: String,
}

impl Default for HologramSection {
    fn default() -> Self {
        Self {
            width: 1920,
            height: 1080,
            pitch_m: 8e-6,
            wavelengths_m: vec![638e-9, 520e-9, 450e-9],
            distance_m: 0.03,
            fill: 0.85,
            backface_cull: true,
            angle_weight: true,
            zone: "nyquist".into(),
        }
    }
}

/// One viewer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewerSection {
    /// Position, world metres.
    pub position_m: [f64; 3],
}

/// Queues and threads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSection {
    /// Capacity of each link between stages.
    pub queue_depth: usize,
}

impl Default for PipelineSection {
    fn default() -> Self {
        Self { queue_depth: 2 }
    }
}

/// A whole rig file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigFile {
    /// The synthetic rig.
    pub sim: SimSection,
    /// Fusion.
    pub fusion: FusionSection,
    /// The hologram.
    pub hologram: HologramSection,
    /// The viewers.
    pub viewers: Vec<ViewerSection>,
    /// Queues.
    pub pipeline: PipelineSection,
}

impl Default for RigFile {
    fn default() -> Self {
        // Three viewers 1 m from the ring's axis at eye height, 40 degrees apart.
        let viewers = [-40.0f64, 0.0, 40.0]
            .iter()
            .map(|deg| {
                let a = deg.to_radians();
                ViewerSection {
                    position_m: [a.cos(), a.sin(), 1.0],
                }
            })
            .collect();
        Self {
            sim: SimSection::default(),
            fusion: FusionSection::default(),
            hologram: HologramSection::default(),
            viewers,
            pipeline: PipelineSection::default(),
        }
    }
}

impl RigFile {
    /// Parse and validate TOML text; `path` names it in errors.
    pub fn parse(text: &str, path: &str) -> Result<Self, ConfigError> {
        let file: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        file.validate(path)?;
        Ok(file)
    }

    /// Read, parse and validate a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let (text, name) = read_text(path)?;
        Self::parse(&text, &name)
    }

    /// Check every value's range.
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        let bad = |key: &str, message: String| {
            Err(ConfigError::Value {
                path: path.into(),
                key: key.into(),
                message,
            })
        };
        if !matches!(self.sim.noise.as_str(), "kinect" | "none") {
            return bad(
                "sim.noise",
                format!(
                    "{:?}: allowed values are \"kinect\", \"none\"",
                    self.sim.noise
                ),
            );
        }
        if !matches!(self.hologram.zone.as_str(), "nyquist" | "full") {
            return bad(
                "hologram.zone",
                format!(
                    "{:?}: allowed values are \"nyquist\", \"full\"",
                    self.hologram.zone
                ),
            );
        }
        let h = &self.hologram;
        if h.width == 0 || h.height == 0 || h.width > 16384 || h.height > 16384 {
            return bad(
                "hologram.width",
                format!(
                    "{}x{}: each side must be 1..=16384 pixels",
                    h.width, h.height
                ),
            );
        }
        if !(h.pitch_m > 0.0 && h.pitch_m < 1e-3) {
            return bad(
                "hologram.pitch_m",
                format!("{}: must be in (0, 1e-3) m", h.pitch_m),
            );
        }
        if h.wavelengths_m.is_empty() || h.wavelengths_m.iter().any(|l| !(*l > 100e-9 && *l < 2e-6))
        {
            return bad(
                "hologram.wavelengths_m",
                format!(
                    "{:?}: one or more wavelengths in (100e-9, 2e-6) m",
                    h.wavelengths_m
                ),
            );
        }
        if !(h.distance_m > 0.0 && h.distance_m.is_finite()) {
            return bad(
                "hologram.distance_m",
                format!("{}: must be positive", h.distance_m),
            );
        }
        if !(h.fill > 0.0 && h.fill <= 1.0) {
            return bad("hologram.fill", format!("{}: must be in (0, 1]", h.fill));
        }
        let f = &self.fusion;
        if !(f.range_m[0] >= 0.0 && f.range_m[0] < f.range_m[1]) {
            return bad(
                "fusion.range_m",
                format!("{:?}: need 0 <= min < max", f.range_m),
            );
        }
        if (0..3).any(|i| f.roi_min_m[i] >= f.roi_max_m[i]) {
            return bad(
                "fusion.roi_min_m",
                format!("{:?} is not below roi_max_m {:?}", f.roi_min_m, f.roi_max_m),
            );
        }
        if f.voxel_m.is_nan() || f.voxel_m <= 0.0 || f.point_budget == 0 {
            return bad(
                "fusion.voxel_m",
                format!(
                    "voxel {} m and budget {}: both must be positive",
                    f.voxel_m, f.point_budget
                ),
            );
        }
        if f.background_frames > 100 {
            return bad(
                "fusion.background_frames",
                format!("{}: at most 100", f.background_frames),
            );
        }
        if self.viewers.is_empty() {
            return bad("viewers", "at least one [[viewers]] entry is needed".into());
        }
        if self.pipeline.queue_depth == 0 {
            return bad("pipeline.queue_depth", "must be at least 1".into());
        }
        if self.sim.frames == 0 {
            return bad("sim.frames", "must be at least 1".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_demo_file_spells_out_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("demo.toml");
        let file = RigFile::load(&path).expect("demo.toml parses");
        assert_eq!(file, RigFile::default());
    }

    #[test]
    fn an_empty_file_is_the_default() {
        assert_eq!(
            RigFile::parse("", "e.toml").expect("parses"),
            RigFile::default()
        );
    }

    #[test]
    fn errors_name_the_key_line_and_allowed_values() {
        let e = RigFile::parse("[hologram]\nzone = \"wide\"\n", "a.toml").expect_err("bad zone");
        assert_eq!(
            e.to_string(),
            "a.toml: hologram.zone: \"wide\": allowed values are \"nyquist\", \"full\""
        );
        let e = RigFile::parse("[hologram]\npitch = 8e-6\n", "b.toml").expect_err("unknown key");
        let msg = e.to_string();
        assert!(msg.contains("line 2") && msg.contains("pitch"), "{msg}");
        let e = RigFile::parse("[fusion]\nvoxel_m = \"big\"\n", "c.toml").expect_err("wrong type");
        assert!(e.to_string().contains("line 2"), "{e}");
    }
}
