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

    /// Read a camera image: a JPEG (what the Azure Kinect's colour camera delivers) or a PNG of
    /// 8 or 16 bits per channel (grey, grey+alpha, RGB or RGBA). Colour becomes luma; a 16-bit
    /// grey image (an IR or depth frame) is stretched to 8 bits between its 0.5th and 99.5th
    /// percentiles, so that the IR camera's dim frames keep their contrast. The format is read
    /// from the file's first bytes, not its name.
    pub fn read(path: &Path) -> Result<Self, ImageReadError> {
        let name = path.display().to_string();
        let mut head = [0u8; 8];
        let n = std::fs::File::open(path)
            .and_then(|mut f| std::io::Read::read(&mut f, &mut head))
            .map_err(|source| ImageReadError::Io {
                path: name.clone(),
                source,
            })?;
        if head[..n].starts_with(&[0xFF, 0xD8, 0xFF]) {
            return Self::read_jpeg(path);
        }
        if head[..n].starts_with(&[0x89, b'P', b'N', b'G']) {
            return Self::read_png(path);
        }
        Err(ImageReadError::Decode {
            path: name,
            message: "neither a PNG nor a JPEG (by its first bytes)".into(),
        })
    }

    /// Read a JPEG (baseline or progressive, grey or colour) as its luma.
    pub fn read_jpeg(path: &Path) -> Result<Self, ImageReadError> {
        use zune_jpeg::zune_core::bytestream::ZCursor;
        use zune_jpeg::zune_core::colorspace::ColorSpace;
        use zune_jpeg::zune_core::options::DecoderOptions;
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| ImageReadError::Io {
            path: name.clone(),
            source,
        })?;
        let dec_err = |message: String| ImageReadError::Decode {
            path: name.clone(),
            message,
        };
        let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::Luma);
        let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(&bytes), options);
        dec.decode_headers()
            .map_err(|e| dec_err(format!("not a readable JPEG: {e:?}")))?;
        let (width, height) = dec
            .info()
            .map(|i| (i.width as u32, i.height as u32))
            .ok_or_else(|| dec_err("not a readable JPEG: no frame header".into()))?;
        let data = dec
            .decode()
            .map_err(|e| dec_err(format!("not a readable JPEG: {e:?}")))?;
        if width == 0 || height == 0 || data.len() != (width * height) as usize {
            return Err(dec_err(format!(
                "decoded {} grey samples for a {width}x{height} frame",
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Read a PNG of 8 or 16 bits per channel (see [`Self::read`]).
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
        let bytes_per_sample = match info.bit_depth {
            png::BitDepth::Eight => 1,
            png::BitDepth::Sixteen => 2,
            other => {
                return Err(dec_err(format!(
                    "{other:?} bits per channel; 8 and 16 are read"
                )));
            }
        };
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => {
                return Err(dec_err("indexed colour is not read".into()));
            }
        };
        let stride = channels * bytes_per_sample;
        let pixels = (info.width * info.height) as usize;
        if info.data.len() < pixels * stride {
            return Err(dec_err(format!(
                "{} bytes of samples for a {}x{} image",
                info.data.len(),
                info.width,
                info.height
            )));
        }
        let px = &info.data[..pixels * stride];
        let data = if bytes_per_sample == 2 && channels < 3 {
            // PNG stores 16-bit samples big-endian.
            let grey: Vec<u16> = px
                .chunks_exact(stride)
                .map(|p| u16::from_be_bytes([p[0], p[1]]))
                .collect();
            stretch(&grey)
        } else {
            // 8 bits, or the high byte of each 16-bit channel.
            px.chunks_exact(stride)
                .map(|p| {
                    let c = |i: usize| p[i * bytes_per_sample];
                    if channels < 3 {
                        c(0)
                    } else {
                        luma(c(0), c(1), c(2))
                    }
                })
                .collect()
        };
        Ok(Self {
            width: info.width,
            height: info.height,
            data,
        })
    }
}

/// 16-bit samples to 8 bits, linearly between their 0.5th and 99.5th percentiles (zeros, the
/// depth camera's invalid pixels, left out of the percentiles and kept black).
fn stretch(samples: &[u16]) -> Vec<u8> {
    let mut valid: Vec<u16> = samples.iter().copied().filter(|v| *v > 0).collect();
    if valid.is_empty() {
        return vec![0; samples.len()];
    }
    valid.sort_unstable();
    let at = |q: f64| valid[((valid.len() - 1) as f64 * q).round() as usize] as f64;
    let (lo, hi) = (at(0.005), at(0.995));
    let span = (hi - lo).max(1.0);
    samples
        .iter()
        .map(|&v| {
            if v == 0 {
                0
            } else {
                ((v as f64 - lo) / span * 255.0).round().clamp(0.0, 255.0) as u8
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scratch file under the temporary folder, removed when dropped.
    struct Scratch(std::path::PathBuf);
    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }
    fn scratch(name: &str) -> Scratch {
        Scratch(std::env::temp_dir().join(format!("holorig-image-{}-{name}", std::process::id())))
    }

    fn write_png(
        path: &Path,
        w: u32,
        h: u32,
        colour: png::ColorType,
        depth: png::BitDepth,
        data: &[u8],
    ) {
        let file = std::fs::File::create(path).expect("create");
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
        enc.set_color(colour);
        enc.set_depth(depth);
        let mut writer = enc.write_header().expect("header");
        writer.write_image_data(data).expect("data");
    }

    #[test]
    fn a_16_bit_ir_png_is_stretched_and_a_16_bit_rgb_png_keeps_its_high_bytes() {
        let f = scratch("ir16.png");
        // A dim IR frame: 100..=1100 over the row, one invalid (zero) pixel.
        let samples: Vec<u16> = (0..1001u16)
            .map(|i| if i == 0 { 0 } else { 100 + i })
            .collect();
        let bytes: Vec<u8> = samples.iter().flat_map(|v| v.to_be_bytes()).collect();
        write_png(
            &f.0,
            1001,
            1,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &bytes,
        );
        let img = GreyImage::read(&f.0).expect("a 16-bit grey PNG");
        assert_eq!((img.width, img.height), (1001, 1));
        assert_eq!(img.data[0], 0, "invalid stays black");
        assert_eq!(img.data[1000], 255);
        assert!(
            img.data[500] > 100 && img.data[500] < 155,
            "{}",
            img.data[500]
        );
        let rgb: Vec<u8> = [[0x1234u16, 0xFF00, 0x0100], [0xFFFF, 0xFFFF, 0xFFFF]]
            .iter()
            .flatten()
            .flat_map(|v| v.to_be_bytes())
            .collect();
        let g = scratch("rgb16.png");
        write_png(
            &g.0,
            2,
            1,
            png::ColorType::Rgb,
            png::BitDepth::Sixteen,
            &rgb,
        );
        let img = GreyImage::read(&g.0).expect("a 16-bit RGB PNG");
        assert_eq!(img.data, vec![luma(0x12, 0xFF, 0x01), 255]);
    }

    #[test]
    fn a_jpeg_reads_as_its_luma_and_other_files_are_named() {
        let f = scratch("card.jpg");
        let (w, h) = (64u16, 32u16);
        let rgb: Vec<u8> = (0..h)
            .flat_map(|y| (0..w).flat_map(move |x| [(x * 4) as u8, (y * 8) as u8, 128]))
            .collect();
        jpeg_encoder::Encoder::new_file(&f.0, 95)
            .expect("create")
            .encode(&rgb, w, h, jpeg_encoder::ColorType::Rgb)
            .expect("encode");
        let img = GreyImage::read(&f.0).expect("a JPEG");
        assert_eq!((img.width, img.height), (64, 32));
        let worst = rgb
            .chunks_exact(3)
            .zip(&img.data)
            .map(|(p, g)| (luma(p[0], p[1], p[2]) as i32 - *g as i32).abs())
            .max()
            .unwrap_or(0);
        assert!(worst <= 6, "luma off by {worst}");
        let bad = scratch("not-an-image.png");
        std::fs::write(&bad.0, b"GIF89a......").expect("write");
        let e = GreyImage::read(&bad.0).expect_err("not an image");
        assert!(
            e.to_string().contains("not-an-image.png")
                && e.to_string().contains("neither a PNG nor a JPEG"),
            "{e}"
        );
        let truncated = scratch("truncated.jpg");
        let bytes = std::fs::read(&f.0).expect("read");
        std::fs::write(&truncated.0, &bytes[..40]).expect("write");
        let e = GreyImage::read(&truncated.0).expect_err("a cut JPEG");
        assert!(e.to_string().contains("truncated.jpg"), "{e}");
    }
}
