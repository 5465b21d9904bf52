//! Colour pixel formats that cameras deliver (MJPG, YUY2, NV12) converted into holorig's BGRA
//! [`ColorImage`], reusing its buffer.
//!
//! YUV formats use BT.601 with limited ("studio") range, as the Azure Kinect and UVC webcams
//! deliver them.

use crate::capture::ColorImage;

/// Why a frame could not be converted.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum PixelError {
    /// The buffer is shorter than the format needs for its size.
    #[error("{format} frame of {width}x{height}: {got} bytes, expected at least {need}")]
    Short {
        /// The pixel format.
        format: &'static str,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        need: usize,
    },
    /// The size does not suit the format (odd width for YUY2, odd size for NV12, zero).
    #[error("{format} frame of {width}x{height}: {why}")]
    BadSize {
        /// The pixel format.
        format: &'static str,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// What is wrong.
        why: &'static str,
    },
    /// The JPEG decoder refused the frame.
    #[error("MJPG frame: {0}")]
    Jpeg(String),
}

/// BT.601 limited range to RGB, integer arithmetic (16.16 fixed point).
#[inline]
fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = (y as i32 - 16).max(0) * 76_309; // 1.164 * 65536
    let d = u as i32 - 128;
    let e = v as i32 - 128;
    let clamp = |x: i32| ((x + 32_768) >> 16).clamp(0, 255) as u8;
    [
        clamp(c + 104_597 * e),             // 1.596
        clamp(c - 25_675 * d - 53_279 * e), // 0.392, 0.813
        clamp(c + 132_201 * d),             // 2.017
    ]
}

/// RGB to BT.601 limited-range YUV (the inverse of the decoder's conversion; for tests and
/// synthetic frames).
pub fn rgb_to_yuv(rgb: [u8; 3]) -> [u8; 3] {
    let [r, g, b] = rgb.map(|c| c as f64);
    let y = 16.0 + 0.257 * r + 0.504 * g + 0.098 * b;
    let u = 128.0 - 0.148 * r - 0.291 * g + 0.439 * b;
    let v = 128.0 + 0.439 * r - 0.368 * g - 0.071 * b;
    [y, u, v].map(|x| x.round().clamp(0.0, 255.0) as u8)
}

fn check_len(
    format: &'static str,
    width: u32,
    height: u32,
    got: usize,
    need: usize,
) -> Result<(), PixelError> {
    if width == 0 || height == 0 {
        return Err(PixelError::BadSize {
            format,
            width,
            height,
            why: "empty",
        });
    }
    if got < need {
        return Err(PixelError::Short {
            format,
            width,
            height,
            got,
            need,
        });
    }
    Ok(())
}

/// YUY2 (Y0 U Y1 V per two pixels) with `stride` bytes a row (0 = packed) into `out`.
pub fn yuy2_to_bgra(
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    out: &mut ColorImage,
) -> Result<(), PixelError> {
    if !width.is_multiple_of(2) {
        return Err(PixelError::BadSize {
            format: "YUY2",
            width,
            height,
            why: "odd width",
        });
    }
    let row = 2 * width as usize;
    let stride = if stride == 0 { row } else { stride.max(row) };
    let need = stride * (height as usize).saturating_sub(1) + row;
    check_len("YUY2", width, height, data.len(), need)?;
    out.resize(width, height);
    for (v, dst) in out.bgra.chunks_exact_mut(4 * width as usize).enumerate() {
        let src = &data[v * stride..v * stride + row];
        for (s, d) in src.chunks_exact(4).zip(dst.chunks_exact_mut(8)) {
            let (y0, u, y1, vv) = (s[0], s[1], s[2], s[3]);
            for (i, y) in [y0, y1].into_iter().enumerate() {
                let [r, g, b] = yuv_to_rgb(y, u, vv);
                d[4 * i..4 * i + 4].copy_from_slice(&[b, g, r, 255]);
            }
        }
    }
    Ok(())
}

/// NV12 (a Y plane, then interleaved U V at half resolution) with `stride` bytes a row of
/// either plane (0 = packed) into `out`.
pub fn nv12_to_bgra(
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    out: &mut ColorImage,
) -> Result<(), PixelError> {
    if !width.is_multiple_of(2) || !height.is_multiple_of(2) {
        return Err(PixelError::BadSize {
            format: "NV12",
            width,
            height,
            why: "odd width or height",
        });
    }
    let (w, h) = (width as usize, height as usize);
    let stride = if stride == 0 { w } else { stride.max(w) };
    let need = stride * h + stride * (h / 2 - 1) + w;
    check_len("NV12", width, height, data.len(), need)?;
    out.resize(width, height);
    let (luma, chroma) = data.split_at(stride * h);
    for (v, dst) in out.bgra.chunks_exact_mut(4 * w).enumerate() {
        let y_row = &luma[v * stride..v * stride + w];
        let c_row = &chroma[(v / 2) * stride..(v / 2) * stride + w];
        for (u, d) in dst.chunks_exact_mut(4).enumerate() {
            let c = 2 * (u / 2);
            let [r, g, b] = yuv_to_rgb(y_row[u], c_row[c], c_row[c + 1]);
            d.copy_from_slice(&[b, g, r, 255]);
        }
    }
    Ok(())
}

/// Decode one MJPG frame (a baseline JPEG; UVC frames without Huffman tables get the standard
/// ones) into `out`, at the size the frame declares.
pub fn mjpeg_to_bgra(data: &[u8], out: &mut ColorImage) -> Result<(), PixelError> {
    mjpeg_to_bgra_sized(data, None, out)
}

/// [`mjpeg_to_bgra`] of a frame that must be `width` x `height` when `size` is given: the
/// decoder then allocates no more than that, whatever a damaged header claims.
pub fn mjpeg_to_bgra_sized(
    data: &[u8],
    size: Option<(u32, u32)>,
    out: &mut ColorImage,
) -> Result<(), PixelError> {
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let mut options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::BGRA);
    if let Some((w, h)) = size {
        options = options
            .set_max_width(w.max(1) as usize)
            .set_max_height(h.max(1) as usize);
    }
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), options);
    dec.decode_headers()
        .map_err(|e| PixelError::Jpeg(format!("{e:?}")))?;
    let info = dec
        .info()
        .ok_or_else(|| PixelError::Jpeg("no frame header".into()))?;
    let (w, h) = (info.width as u32, info.height as u32);
    if w == 0 || h == 0 {
        return Err(PixelError::Jpeg(format!("frame of {w}x{h}")));
    }
    if let Some((ew, eh)) = size
        && (w, h) != (ew, eh)
    {
        return Err(PixelError::Jpeg(format!(
            "frame of {w}x{h}, expected {ew}x{eh}"
        )));
    }
    out.resize(w, h);
    dec.decode_into(&mut out.bgra)
        .map_err(|e| PixelError::Jpeg(format!("{e:?}")))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 16x8 test card: a horizontal ramp in red, vertical in green, a constant blue.
    fn card(w: u32, h: u32) -> Vec<[u8; 3]> {
        (0..h)
            .flat_map(|v| {
                (0..w).map(move |u| [(u * 255 / (w - 1)) as u8, (v * 255 / (h - 1)) as u8, 90])
            })
            .collect()
    }

    fn max_error(img: &ColorImage, rgb: &[[u8; 3]]) -> i32 {
        let mut worst = 0;
        for (i, p) in rgb.iter().enumerate() {
            let got = [img.bgra[4 * i + 2], img.bgra[4 * i + 1], img.bgra[4 * i]];
            assert_eq!(img.bgra[4 * i + 3], 255);
            for c in 0..3 {
                worst = worst.max((got[c] as i32 - p[c] as i32).abs());
            }
        }
        worst
    }

    #[test]
    fn yuv_round_trip_of_primaries_and_greys_is_within_two_levels() {
        for rgb in [
            [0, 0, 0],
            [255, 255, 255],
            [255, 0, 0],
            [0, 255, 0],
            [0, 0, 255],
            [128, 128, 128],
            [30, 200, 90],
        ] {
            let [y, u, v] = rgb_to_yuv(rgb);
            let back = yuv_to_rgb(y, u, v);
            for c in 0..3 {
                assert!(
                    (back[c] as i32 - rgb[c] as i32).abs() <= 2,
                    "{rgb:?} -> {back:?}"
                );
            }
        }
    }

    #[test]
    fn yuy2_of_a_known_card_decodes_to_it_with_padding_rows() {
        let (w, h) = (16u32, 8u32);
        let rgb = card(w, h);
        // Pairs share chroma: make the card's pairs equal in colour so 4:2:2 loses nothing
        // but luma rounding.
        let stride = 2 * w as usize + 6;
        let mut data = vec![0xAB; stride * h as usize];
        for v in 0..h as usize {
            for pair in 0..w as usize / 2 {
                let a = rgb_to_yuv(rgb[v * w as usize + 2 * pair]);
                let b = rgb_to_yuv(rgb[v * w as usize + 2 * pair + 1]);
                let o = v * stride + 4 * pair;
                let avg = |x: u8, y: u8| ((x as u16 + y as u16) / 2) as u8;
                data[o..o + 4].copy_from_slice(&[a[0], avg(a[1], b[1]), b[0], avg(a[2], b[2])]);
            }
        }
        let mut img = ColorImage::default();
        yuy2_to_bgra(&data, w, h, stride, &mut img).unwrap();
        assert_eq!((img.width, img.height), (w, h));
        // The ramp changes by 17 levels a pixel; shared chroma costs a few levels at most.
        assert!(max_error(&img, &rgb) <= 12, "{}", max_error(&img, &rgb));
    }

    #[test]
    fn nv12_of_a_flat_colour_decodes_exactly_to_within_rounding() {
        let (w, h) = (8u32, 4u32);
        let yuv = rgb_to_yuv([200, 40, 120]);
        let mut data = vec![yuv[0]; (w * h) as usize];
        for _ in 0..(w * h / 4) {
            data.extend_from_slice(&[yuv[1], yuv[2]]);
        }
        let mut img = ColorImage::default();
        nv12_to_bgra(&data, w, h, 0, &mut img).unwrap();
        assert!(max_error(&img, &vec![[200, 40, 120]; (w * h) as usize]) <= 2);
    }

    #[test]
    fn short_and_odd_frames_are_refused_not_read_past() {
        let mut img = ColorImage::default();
        assert!(matches!(
            yuy2_to_bgra(&[0; 10], 4, 2, 0, &mut img),
            Err(PixelError::Short { need: 16, .. })
        ));
        assert!(matches!(
            yuy2_to_bgra(&[0; 64], 3, 2, 0, &mut img),
            Err(PixelError::BadSize { .. })
        ));
        assert!(matches!(
            nv12_to_bgra(&[0; 64], 4, 3, 0, &mut img),
            Err(PixelError::BadSize { .. })
        ));
        assert!(matches!(
            mjpeg_to_bgra(b"not a jpeg", &mut img),
            Err(PixelError::Jpeg(_))
        ));
    }

    #[test]
    fn mjpg_encoded_from_a_known_card_decodes_close_to_it() {
        let (w, h) = (64u32, 48u32);
        let rgb = card(w, h);
        let flat: Vec<u8> = rgb.iter().flatten().copied().collect();
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 95)
            .encode(&flat, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        let mut img = ColorImage::default();
        mjpeg_to_bgra(&jpeg, &mut img).unwrap();
        assert_eq!((img.width, img.height), (w, h));
        let err = max_error(&img, &rgb);
        assert!(err <= 12, "quality 95 JPEG off by {err} levels");
        // Truncated frames fail cleanly.
        assert!(mjpeg_to_bgra(&jpeg[..jpeg.len() / 3], &mut img).is_err());
    }
}
