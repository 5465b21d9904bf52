//! The grey image the detectors take, and conversions into it.

use holorig_core::capture::ColorImage;
use std::path::Path;

/// An 8-bit grey image, row-major, row 0 at the top.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct GreyImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` grey levels.
    pub data: Vec<u8>,
}

/// Why an image could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ImageReadError {
    /// The file could not be opened.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a PNG this reader takes (8-bit grey, grey+alpha, RGB or RGBA).
    #[error("{path}: {message}")]
    Decode {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

/// ITU-R BT.601 luma of 8-bit (r, g, b), what OpenCV's colour-to-grey conversion computes.
fn luma(r: u8, g: u8, b: u8) -> u8 {
    (0.299 * r as f32 + 0.587 * g as f32 + 0.114 * b as f32)
        .round()
        .clamp(0.0, 255.0) as u8
}

impl GreyImage {
    /// The luma of a BGRA colour image.
    pub fn from_color(img: &ColorImage) -> Self {
        Self {
            width: img.width,
            height: img.height,
            data: img
                .bgra
                .chunks_exact(4)
                .map(|p| luma(p[2], p[1], p[0]))
                .collect(),
        }
    }

    /// Read an 8-bit PNG (grey, grey+alpha, RGB or RGBA; colour is converted to luma).
    pub fn read_png(path: &Path) -> Result<Self, ImageReadError> {
        let name = path.display().to_string();
        let info = holorig_core::image_io::decode_png(path).map_err(|e| match e {
            holorig_core::image_io::ImageError::Io { path, source } => {
                ImageReadError::Io { path, source }
            }
            holorig_core::image_io::ImageError::Decode { path, message } => {
                ImageReadError::Decode { path, message }
            }
            other => ImageReadError::Decode {
                path: name.clone(),
                message: other.to_string(),
            },
        })?;
        let dec_err = |message: String| ImageReadError::Decode {
            path: name.clone(),
            message,
        };
        if info.bit_depth != png::BitDepth::Eight {
            return Err(dec_err(format!(
                "{:?} bits per channel; only 8 is read",
                info.bit_depth
            )));
        }
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => {
                return Err(dec_err("indexed colour is not read".into()));
            }
        };
        let px = &info.data;
        let data = px
            .chunks_exact(channels)
            .map(|p| {
                if channels < 3 {
                    p[0]
                } else {
                    luma(p[0], p[1], p[2])
                }
            })
            .collect();
        Ok(Self {
            width: info.width,
            height: info.height,
            data,
        })
    }
}
