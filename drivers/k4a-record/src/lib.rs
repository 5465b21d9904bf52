//! A pure-Rust reader of Azure Kinect recordings (the .mkv files of k4arecorder and
//! libk4arecord): tracks COLOR, DEPTH, IR (`V_MS/VFW/FOURCC`; depth and IR `b16g`, 16-bit
//! big-endian) and IMU (`S_K4A/IMU`), the `calibration.json` attachment and the `K4A_*` tags.
//!
//! [`Recording`] reads over any `Read + Seek` (a file, an in-memory buffer) and assembles the
//! blocks of one capture (colour, depth and IR sharing a timestamp) into a [`RawCapture`];
//! [`Decoder`] turns one into a [`holorig_core::capture::Capture`] (BGRA colour, depth in
//! millimetres, IR). [`RecordedSource`] plays a recording as an
//! [`holorig_core::source::RgbdSource`]. [`RecordingWriter`] writes recordings in the same
//! layout (BGRA, MJPG, NV12 or YUY2 colour, b16g depth and IR, the calibration attachment, the
//! tags libk4arecord's playback reads).
//!
//! Damaged files give a [`RecordError`] with the byte offset and the element; captures before
//! the damage are still delivered. Element sizes are checked against their parent and the file's
//! length before anything is allocated.

pub mod decode;
pub mod ebml;
mod recording;
mod source;
mod summary;
mod writer;

pub use decode::Decoder;
pub use holorig_core::source::Pacing;
pub use holorig_k4a_calibration::SyncRole;
pub use recording::{
    ColorFormat, ImuSample, RawCapture, RawFrame, Recording, RecordingInfo, TrackInfo, TrackKind,
    color_mode_name,
};
pub use source::RecordedSource;
pub use summary::Summary;
pub use writer::{Frames, Image, RecordingHeader, RecordingWriter, record_file};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The stream failed.
    #[error("I/O error at byte {offset}: {source}")]
    Io {
        /// Byte offset of the read.
        offset: u64,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file ends inside an element (a cut-short recording).
    #[error("truncated at byte {offset}: the file ends inside a {element}")]
    Truncated {
        /// Byte offset of the read that ran past the end.
        offset: u64,
        /// The element being read.
        element: &'static str,
    },
    /// An element is malformed.
    #[error("corrupt {element} at byte {offset}: {reason}")]
    Corrupt {
        /// Byte offset of the element (or of the bad field).
        offset: u64,
        /// The element.
        element: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Not a recording this reader knows (not EBML, no K4A tracks, an unknown image format).
    #[error("unsupported recording: {0}")]
    Unsupported(String),
    /// A frame's image could not be decoded.
    #[error("{track} frame at byte {offset}: {reason}")]
    Image {
        /// Byte offset of the frame's payload.
        offset: u64,
        /// COLOR, DEPTH or IR.
        track: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A capture handed to the writer does not fit the recording (wrong size, a track the
    /// header has not, a timestamp before the start offset or not after the previous one).
    #[error("{track} image of capture {index}: {reason}")]
    Frame {
        /// COLOR, DEPTH or IR (or `capture` for the capture as a whole).
        track: &'static str,
        /// Index of the capture in the recording being written, from 0.
        index: u64,
        /// What is wrong.
        reason: String,
    },
    /// The header given to the writer is not one the Azure Kinect records.
    #[error("recording header: {0}")]
    Header(String),
    /// The recording has no calibration attachment.
    #[error("the recording has no calibration attachment")]
    NoCalibration,
    /// The calibration attachment does not parse.
    #[error(transparent)]
    Calibration(#[from] holorig_k4a_calibration::CalibrationError),
}

impl RecordError {
    pub(crate) fn corrupt(offset: u64, element: &'static str, reason: String) -> Self {
        Self::Corrupt {
            offset,
            element,
            reason,
        }
    }

    /// The byte offset the error is about, when it has one.
    pub fn offset(&self) -> Option<u64> {
        match self {
            Self::Io { offset, .. }
            | Self::Truncated { offset, .. }
            | Self::Corrupt { offset, .. }
            | Self::Image { offset, .. } => Some(*offset),
            _ => None,
        }
    }
}
