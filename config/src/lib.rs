//! The rig file ([`Rig`], module [`rig`]): the one description of a rig, for `holorig run`,
//! `holorig check-config` and the demo alike (`rig.toml` beside this crate shows every key with
//! its default; `demo.toml` is the demo's), and the extrinsics file `holorig calibrate` writes
//! (module [`extrinsics`]).
//!
//! Units: metres, microseconds, frames; wavelengths in metres.

pub mod distribution;
pub mod extrinsics;
pub mod locate;
pub mod lut;
pub mod rig;

pub use locate::{ConfigErrors, Located};
pub use rig::Rig;

use std::path::Path;

/// Why an extrinsics file was refused.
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
