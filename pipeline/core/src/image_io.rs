//! PNG output for previews, holograms and reconstructions, and 16-bit depth images both ways.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// Why an image could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The file could not be created or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The PNG encoder refused the data.
    #[error("{path}: PNG encoding failed: {message}")]
    Encode {
        /// The file.
        path: String,
        /// The encoder's message.
        message: String,
    },
    /// The file is not a PNG of the expected kind.
    #[error("{path}: {message}")]
    Decode {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The buffer does not match the stated size.
    #[error("{path}: buffer holds {got} bytes, {width}x{height}x{channels} needs {need}")]
    Size {
        /// The file.
        path: String,
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        need: usize,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Channels per pixel.
        channels: u32,
    },
}

fn write(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    data: &[u8],
) -> Result<(), ImageError> {
    let name = path.display().to_string();
    let channels = match color {
        png::ColorType::Grayscale => 1,
        png::ColorType::Rgb => 3,
        _ => 4,
    };
    let need = (width * height * channels) as usize;
    if data.len() != need {
        return Err(ImageError::Size {
            path: name,
            got: data.len(),
            need,
            width,
            height,
            channels,
        });
    }
    let file = File::create(path).map_err(|source| ImageError::Io {
        path: name.clone(),
        source,
    })?;
    let mut enc = png::Encoder::new(BufWriter::new(file), width, height);
    enc.set_color(color);
    enc.set_depth(png::BitDepth::Eight);
    // Holograms are noise-like: strong compression costs seconds and saves little.
    enc.set_compression(png::Compression::Fast);
    let enc_err = |e: png::EncodingError| ImageError::Encode {
        path: name.clone(),
        message: e.to_string(),
    };
    let mut w = enc.write_header().map_err(enc_err)?;
    w.write_image_data(data).map_err(enc_err)?;
    w.finish().map_err(enc_err)?;
    Ok(())
}

/// Write an 8-bit grey PNG.
pub fn write_gray8(path: &Path, width: u32, height: u32, data: &[u8]) -> Result<(), ImageError> {
    write(path, width, height, png::ColorType::Grayscale, data)
}

/// Write an 8-bit RGB PNG.
pub fn write_rgb8(path: &Path, width: u32, height: u32, data: &[u8]) -> Result<(), ImageError> {
    write(path, width, height, png::ColorType::Rgb, data)
}

/// Write a 16-bit grey PNG (e.g. a depth image in millimetres), losslessly.
pub fn write_gray16(path: &Path, width: u32, height: u32, data: &[u16]) -> Result<(), ImageError> {
    let name = path.display().to_string();
    let need = width as usize * height as usize;
    if data.len() != need {
        return Err(ImageError::Size {
            path: name,
            got: data.len() * 2,
            need: need * 2,
            width,
            height,
            channels: 1,
        });
    }
    let file = File::create(path).map_err(|source| ImageError::Io {
        path: name.clone(),
        source,
    })?;
    let mut enc = png::Encoder::new(BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    enc.set_compression(png::Compression::Fast);
    let enc_err = |e: png::EncodingError| ImageError::Encode {
        path: name.clone(),
        message: e.to_string(),
    };
    let mut w = enc.write_header().map_err(enc_err)?;
    // PNG stores 16-bit samples big-endian.
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
    w.write_image_data(&bytes).map_err(enc_err)?;
    w.finish().map_err(enc_err)?;
    Ok(())
}

/// A decoded PNG as stored: samples of `bit_depth` bits (16-bit ones big-endian), row-major.
pub struct DecodedPng {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bits per sample.
    pub bit_depth: png::BitDepth,
    /// Channels and their meaning.
    pub color_type: png::ColorType,
    /// The samples, `width * height * channels * bytes per sample` bytes.
    pub data: Vec<u8>,
}

/// Read and decode a PNG without converting it (the caller checks the kind it needs).
pub fn decode_png(path: &Path) -> Result<DecodedPng, ImageError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|source| ImageError::Io {
        path: name.clone(),
        source,
    })?;
    let dec_err = |message: String| ImageError::Decode {
        path: name.clone(),
        message,
    };
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .map_err(|e| dec_err(format!("not a readable PNG: {e}")))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| dec_err("image too large".into()))?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| dec_err(format!("not a readable PNG: {e}")))?;
    buf.truncate(info.buffer_size());
    Ok(DecodedPng {
        width: info.width,
        height: info.height,
        bit_depth: info.bit_depth,
        color_type: info.color_type,
        data: buf,
    })
}

/// Read a 16-bit grey PNG written by [`write_gray16`]: (width, height, row-major samples).
/// Any other kind of PNG is refused, since a depth image squeezed to 8 bits is not millimetres.
pub fn read_gray16(path: &Path) -> Result<(u32, u32, Vec<u16>), ImageError> {
    let d = decode_png(path)?;
    if d.bit_depth != png::BitDepth::Sixteen || d.color_type != png::ColorType::Grayscale {
        return Err(ImageError::Decode {
            path: path.display().to_string(),
            message: format!(
                "{:?} {:?}: a depth image must be 16-bit greyscale (millimetres)",
                d.color_type, d.bit_depth
            ),
        });
    }
    let data = d
        .data
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    Ok((d.width, d.height, data))
}

/// Tone-map a non-negative intensity image to 8 bits: scale so that the given quantile (e.g.
/// 0.999) maps to 255, then apply a display gamma of 1/2.2. Non-finite values become 0.
pub fn tone_map(intensity: &[f32], quantile: f64, out: &mut Vec<u8>) {
    out.clear();
    let mut finite: Vec<f32> = intensity
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    let top = if finite.is_empty() {
        1.0
    } else {
        let k = ((finite.len() - 1) as f64 * quantile.clamp(0.0, 1.0)) as usize;
        let (_, v, _) = finite.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
        if *v > 0.0 { *v } else { 1.0 }
    };
    out.extend(intensity.iter().map(|&x| {
        if !x.is_finite() || x <= 0.0 {
            0
        } else {
            ((x / top).min(1.0).powf(1.0 / 2.2) * 255.0 + 0.5) as u8
        }
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_16_bit_image_round_trips_and_an_8_bit_one_is_refused_as_depth() {
        let dir = crate::scratch::ScratchDir::new("io16").expect("dir");
        let path = dir.join("d.png");
        let data: Vec<u16> = (0..12u16).map(|i| i * 5461).collect();
        write_gray16(&path, 4, 3, &data).expect("write");
        assert_eq!(read_gray16(&path).expect("read"), (4, 3, data));
        let grey = dir.join("g.png");
        write_gray8(&grey, 2, 2, &[1, 2, 3, 4]).expect("write");
        let e = read_gray16(&grey).expect_err("8-bit");
        assert!(
            e.to_string().contains("g.png") && e.to_string().contains("16-bit"),
            "{e}"
        );
    }
}
