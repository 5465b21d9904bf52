//! Stored images to the pipeline's: colour (MJPG, NV12, YUY2, BGRA) to BGRA, b16g depth to
//! millimetres, b16g IR to intensities.

use crate::RecordError;
use crate::recording::{ColorFormat, RawCapture, RawFrame, RecordingInfo, TrackKind};
use holorig_core::capture::{Capture, ColorImage, DepthImage, IrImage};

/// Decodes raw captures of one recording into [`Capture`]s, reusing the output's buffers.
#[derive(Clone, Debug)]
pub struct Decoder {
    color: Option<(ColorFormat, u32, u32)>,
    depth: Option<(u32, u32)>,
    ir: Option<(u32, u32)>,
}

impl Decoder {
    /// A decoder for the tracks of `info`.
    pub fn new(info: &RecordingInfo) -> Self {
        let size = |k| info.track(k).map(|t| (t.width, t.height));
        Self {
            color: info
                .color_format
                .zip(size(TrackKind::Color))
                .map(|(f, (w, h))| (f, w, h)),
            depth: size(TrackKind::Depth),
            ir: size(TrackKind::Ir),
        }
    }

    /// Decode `raw` (read with payloads) into `out`: depth (left at 0x0 when absent), colour and
    /// IR (`None` when absent). Sets `device_timestamp_us`; leaves `camera_index` and `sequence`.
    pub fn decode(&self, raw: &RawCapture, out: &mut Capture) -> Result<(), RecordError> {
        if let Some(t) = raw.device_timestamp_us() {
            out.device_timestamp_us = t;
        }
        match (raw.depth.present, self.depth) {
            (true, Some((w, h))) => depth_into(&raw.depth, w, h, &mut out.depth, "DEPTH")?,
            _ => out.depth.resize(0, 0),
        }
        match (raw.ir.present, self.ir) {
            (true, Some((w, h))) => {
                let ir = out.ir.get_or_insert_with(IrImage::default);
                ir.resize(w, h);
                b16g_into(&raw.ir, w, h, &mut ir.data, "IR")?;
            }
            _ => out.ir = None,
        }
        match (raw.color.present, self.color) {
            (true, Some((fmt, w, h))) => {
                let img = out.color.get_or_insert_with(ColorImage::default);
                color_into(&raw.color, fmt, w, h, img)?;
            }
            _ => out.color = None,
        }
        Ok(())
    }
}

fn depth_into(
    f: &RawFrame,
    w: u32,
    h: u32,
    out: &mut DepthImage,
    track: &'static str,
) -> Result<(), RecordError> {
    out.resize(w, h);
    b16g_into(f, w, h, &mut out.data_mm, track)
}

/// Big-endian 16-bit pixels into `out` (already `w * h` long).
fn b16g_into(
    f: &RawFrame,
    w: u32,
    h: u32,
    out: &mut [u16],
    track: &'static str,
) -> Result<(), RecordError> {
    let want = 2 * w as usize * h as usize;
    if f.data.len() != want {
        return Err(RecordError::Image {
            offset: f.offset,
            track,
            reason: format!("{} bytes, expected {want} for {w}x{h} b16g", f.data.len()),
        });
    }
    for (o, b) in out.iter_mut().zip(f.data.chunks_exact(2)) {
        *o = u16::from_be_bytes([b[0], b[1]]);
    }
    Ok(())
}

fn color_into(
    f: &RawFrame,
    fmt: ColorFormat,
    w: u32,
    h: u32,
    out: &mut ColorImage,
) -> Result<(), RecordError> {
    let bad = |reason: String| RecordError::Image {
        offset: f.offset,
        track: "COLOR",
        reason,
    };
    let (wu, hu) = (w as usize, h as usize);
    let need = |n: usize| {
        if f.data.len() < n {
            Err(bad(format!(
                "{} bytes, expected {n} for {w}x{h} {}",
                f.data.len(),
                fmt.name()
            )))
        } else {
            Ok(())
        }
    };
    match fmt {
        ColorFormat::Mjpg => return jpeg_into(f, w, h, out),
        ColorFormat::Bgra => {
            need(4 * wu * hu)?;
            out.resize(w, h);
            out.bgra.copy_from_slice(&f.data[..4 * wu * hu]);
        }
        ColorFormat::Nv12 => {
            need(wu * hu + 2 * wu.div_ceil(2) * hu.div_ceil(2))?;
            out.resize(w, h);
            let (y, uv) = f.data.split_at(wu * hu);
            let uv_stride = 2 * wu.div_ceil(2);
            for v in 0..hu {
                for u in 0..wu {
                    let c = (v / 2) * uv_stride + (u / 2) * 2;
                    let px = bt601_to_bgra(y[v * wu + u], uv[c], uv[c + 1]);
                    out.bgra[4 * (v * wu + u)..4 * (v * wu + u) + 4].copy_from_slice(&px);
                }
            }
        }
        ColorFormat::Yuy2 => {
            let stride = 2 * 2 * wu.div_ceil(2);
            need(stride * hu)?;
            out.resize(w, h);
            for v in 0..hu {
                let row = &f.data[v * stride..(v + 1) * stride];
                for u in 0..wu {
                    let q = (u / 2) * 4;
                    let (y, cb, cr) = (row[q + 2 * (u % 2)], row[q + 1], row[q + 3]);
                    let px = bt601_to_bgra(y, cb, cr);
                    out.bgra[4 * (v * wu + u)..4 * (v * wu + u) + 4].copy_from_slice(&px);
                }
            }
        }
    }
    Ok(())
}

/// One BT.601 limited-range YCbCr pixel to opaque BGRA (the conversion the SDK applies to
/// NV12 and YUY2), in 8-bit fixed point.
#[inline]
pub fn bt601_to_bgra(y: u8, cb: u8, cr: u8) -> [u8; 4] {
    let c = (i32::from(y) - 16) * 298;
    let d = i32::from(cb) - 128;
    let e = i32::from(cr) - 128;
    let clip = |x: i32| ((x + 128) >> 8).clamp(0, 255) as u8;
    [
        clip(c + 516 * d),
        clip(c - 100 * d - 208 * e),
        clip(c + 409 * e),
        255,
    ]
}

fn jpeg_into(f: &RawFrame, w: u32, h: u32, out: &mut ColorImage) -> Result<(), RecordError> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;
    let bad = |reason: String| RecordError::Image {
        offset: f.offset,
        track: "COLOR",
        reason,
    };
    // Bound the decoder's allocation by the track's size (a corrupt header cannot ask for more).
    let opts = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::BGRA)
        .set_max_width(w.max(1) as usize)
        .set_max_height(h.max(1) as usize);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(&f.data[..]), opts);
    dec.decode_headers()
        .map_err(|e| bad(format!("JPEG: {e:?}")))?;
    let info = dec.info().ok_or_else(|| bad("JPEG: no header".into()))?;
    let (jw, jh) = (u32::from(info.width), u32::from(info.height));
    if (jw, jh) != (w, h) {
        return Err(bad(format!("JPEG is {jw}x{jh}, the track says {w}x{h}")));
    }
    out.resize(w, h);
    dec.decode_into(&mut out.bgra)
        .map_err(|e| bad(format!("JPEG: {e:?}")))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bt601_grey_and_primaries() {
        assert_eq!(bt601_to_bgra(16, 128, 128), [0, 0, 0, 255]);
        assert_eq!(bt601_to_bgra(235, 128, 128), [255, 255, 255, 255]);
        // Pure red in BT.601 limited range: Y 81, Cb 90, Cr 240.
        let [b, g, r, _] = bt601_to_bgra(81, 90, 240);
        assert!(r >= 250 && g <= 5 && b <= 5, "{r} {g} {b}");
    }
}
