//! PNG output for previews, holograms and reconstructions.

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
