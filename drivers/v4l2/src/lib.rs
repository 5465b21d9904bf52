//! A colour-only camera over V4L2: the Azure Kinect's colour camera is a UVC device
//! (`/dev/videoN`), as is any webcam. Frames are streamed through mmap buffers in MJPG or YUY2
//! and converted to BGRA ([`holorig_core::pixel`]).
//!
//! This is a [`ColorSource`], not an `RgbdSource`: a V4L2 camera has no depth and no factory
//! calibration, and an `RgbdSource` must hand out both; pretending would feed fusion empty
//! depth and a made-up camera model.

use holorig_core::capture::ColorImage;
use holorig_core::pixel::{self, PixelError};
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;
use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture as _;
use v4l::{Device, FourCC};

/// Pixel format asked of the camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    /// Motion JPEG (the only format a UVC camera sends at high resolution and rate).
    Mjpg,
    /// YUY2 / YUYV 4:2:2.
    Yuy2,
}

impl PixelFormat {
    /// The V4L2 four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            Self::Mjpg => *b"MJPG",
            Self::Yuy2 => *b"YUYV",
        }
    }
}

/// What to open and how.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct V4l2Config {
    /// The device node, e.g. `/dev/video0`.
    pub path: PathBuf,
    /// Pixel format.
    pub format: PixelFormat,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// mmap buffers queued with the driver.
    pub buffers: u32,
}

impl V4l2Config {
    /// MJPG 1280x720 from `path` with four buffers.
    pub fn mjpg_720p(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            format: PixelFormat::Mjpg,
            width: 1280,
            height: 720,
            buffers: 4,
        }
    }
}

/// Why a V4L2 camera failed.
#[derive(Debug, thiserror::Error)]
pub enum V4l2Error {
    /// No device node at the path.
    #[error("no V4L2 device at {}: no such file", path.display())]
    NotFound {
        /// The path.
        path: PathBuf,
    },
    /// The node exists but could not be opened or queried.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The device node.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The system's error.
        source: io::Error,
    },
    /// The device does not capture video.
    #[error("{} is not a video capture device", path.display())]
    NotCapture {
        /// The device node.
        path: PathBuf,
    },
    /// The driver chose another format or size than the one asked for.
    #[error("{}: asked for {asked}, the driver offers {got}", path.display())]
    FormatRefused {
        /// The device node.
        path: PathBuf,
        /// What was asked, e.g. `MJPG 1280x720`.
        asked: String,
        /// What the driver set instead.
        got: String,
    },
    /// No frame arrived within the timeout.
    #[error("{}: no frame within {timeout:?}", path.display())]
    Timeout {
        /// The device node.
        path: PathBuf,
        /// The timeout.
        timeout: Duration,
    },
    /// A frame did not decode.
    #[error("{}: {source}", path.display())]
    Pixel {
        /// The device node.
        path: PathBuf,
        /// What was wrong with the frame.
        source: PixelError,
    },
}

/// One colour frame.
#[derive(Clone, Debug, Default)]
pub struct ColorFrame {
    /// The image, BGRA.
    pub image: ColorImage,
    /// The driver's frame counter.
    pub sequence: u64,
    /// The driver's capture timestamp, microseconds (monotonic clock on UVC).
    pub timestamp_us: u64,
}

/// A camera that delivers colour only.
pub trait ColorSource: Send {
    /// A name for messages (the device node).
    fn name(&self) -> String;

    /// Wait up to `timeout` for the next frame and write it into `out`, reusing its buffer.
    fn next_frame(&mut self, timeout: Duration, out: &mut ColorFrame) -> Result<(), V4l2Error>;
}

/// Convert one frame of `format` (`stride` bytes a row for YUY2, 0 = packed) into `out`.
pub fn decode(
    format: PixelFormat,
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    out: &mut ColorImage,
) -> Result<(), PixelError> {
    match format {
        PixelFormat::Mjpg => pixel::mjpeg_to_bgra(data, out),
        PixelFormat::Yuy2 => pixel::yuy2_to_bgra(data, width, height, stride, out),
    }
}

/// A V4L2 capture device streaming through mmap buffers.
pub struct V4l2Camera {
    path: PathBuf,
    format: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    // Declared before the device so it is dropped (stream off, buffers unmapped) first.
    stream: Stream<'static>,
    _device: Device,
}

impl V4l2Camera {
    /// Open `config.path`, set the format and size (refusing a substitute), and map the
    /// buffers.
    pub fn open(config: &V4l2Config) -> Result<Self, V4l2Error> {
        let path = config.path.clone();
        if !Path::new(&path).exists() {
            return Err(V4l2Error::NotFound { path });
        }
        let io_err = |what, source| V4l2Error::Io {
            path: path.clone(),
            what,
            source,
        };
        let device = Device::with_path(&path).map_err(|e| io_err("open", e))?;
        let caps = device
            .query_caps()
            .map_err(|e| io_err("VIDIOC_QUERYCAP", e))?;
        if !caps
            .capabilities
            .contains(v4l::capability::Flags::VIDEO_CAPTURE)
        {
            return Err(V4l2Error::NotCapture { path });
        }
        let mut fmt = device.format().map_err(|e| io_err("VIDIOC_G_FMT", e))?;
        fmt.width = config.width;
        fmt.height = config.height;
        fmt.fourcc = FourCC::new(&config.format.fourcc());
        let got = device
            .set_format(&fmt)
            .map_err(|e| io_err("VIDIOC_S_FMT", e))?;
        if got.fourcc != fmt.fourcc || got.width != config.width || got.height != config.height {
            return Err(V4l2Error::FormatRefused {
                path,
                asked: format!("{} {}x{}", fmt.fourcc, config.width, config.height),
                got: format!("{} {}x{}", got.fourcc, got.width, got.height),
            });
        }
        let stream = Stream::with_buffers(&device, Type::VideoCapture, config.buffers.max(2))
            .map_err(|e| io_err("VIDIOC_REQBUFS/mmap", e))?;
        Ok(Self {
            format: config.format,
            width: got.width,
            height: got.height,
            stride: got.stride as usize,
            stream,
            _device: device,
            path,
        })
    }
}

impl ColorSource for V4l2Camera {
    fn name(&self) -> String {
        self.path.display().to_string()
    }

    fn next_frame(&mut self, timeout: Duration, out: &mut ColorFrame) -> Result<(), V4l2Error> {
        self.stream.set_timeout(timeout);
        let (data, meta) = match self.stream.next() {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                return Err(V4l2Error::Timeout {
                    path: self.path.clone(),
                    timeout,
                });
            }
            Err(source) => {
                return Err(V4l2Error::Io {
                    path: self.path.clone(),
                    what: "VIDIOC_DQBUF",
                    source,
                });
            }
        };
        let used = (meta.bytesused as usize).min(data.len());
        decode(
            self.format,
            &data[..used],
            self.width,
            self.height,
            self.stride,
            &mut out.image,
        )
        .map_err(|source| V4l2Error::Pixel {
            path: self.path.clone(),
            source,
        })?;
        out.sequence = meta.sequence as u64;
        out.timestamp_us =
            (meta.timestamp.sec.max(0) as u64) * 1_000_000 + meta.timestamp.usec.max(0) as u64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fourccs_are_v4l2s() {
        assert_eq!(&PixelFormat::Mjpg.fourcc(), b"MJPG");
        assert_eq!(&PixelFormat::Yuy2.fourcc(), b"YUYV");
    }
}
