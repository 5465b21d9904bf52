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

/// Largest text file a rig file names or is (extrinsics, LUTs, the rig file itself), bytes:
/// each is a few KiB, and a path such as /dev/zero must not be read until memory runs out.
pub const MAX_TEXT_FILE_BYTES: u64 = 4 << 20;

/// A text file, read whole if it is at most [`MAX_TEXT_FILE_BYTES`] (an error otherwise).
pub fn read_bounded(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut text = String::new();
    std::fs::File::open(path)?
        .take(MAX_TEXT_FILE_BYTES + 1)
        .read_to_string(&mut text)?;
    if text.len() as u64 > MAX_TEXT_FILE_BYTES {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("larger than {MAX_TEXT_FILE_BYTES} bytes: not a rig's text file"),
        ));
    }
    Ok(text)
}

/// A file's text and its name for messages.
pub(crate) fn read_text(path: &Path) -> Result<(String, String), ConfigError> {
    let name = path.display().to_string();
    let text = read_bounded(path).map_err(|source| ConfigError::Io {
        path: name.clone(),
        source,
    })?;
    Ok((text, name))
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_endless_file_is_refused_not_read_until_memory_runs_out() {
        let e = super::read_bounded(std::path::Path::new("/dev/zero")).unwrap_err();
        assert!(e.to_string().contains("larger than 4194304 bytes"), "{e}");
        let rig = super::read_bounded(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/rig.toml"
        )))
        .expect("the shipped rig file");
        assert!(rig.contains("[pipeline]"));
    }
}
