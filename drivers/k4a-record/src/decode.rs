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
    use holorig_core::pixel;
    let bad = |reason: String| RecordError::Image {
        offset: f.offset,
        track: "COLOR",
        reason,
    };
    let converted = match fmt {
        // Bounded by the track's size: a corrupt header cannot make the decoder allocate more.
        ColorFormat::Mjpg => pixel::mjpeg_to_bgra_sized(&f.data, Some((w, h)), out),
        ColorFormat::Nv12 => pixel::nv12_to_bgra(&f.data, w, h, 0, out),
        ColorFormat::Yuy2 => pixel::yuy2_to_bgra(&f.data, w, h, 0, out),
        ColorFormat::Bgra32 => {
            let n = 4 * w as usize * h as usize;
            if f.data.len() < n {
                return Err(bad(format!(
                    "{} bytes, expected {n} for {w}x{h} BGRA",
                    f.data.len()
                )));
            }
            out.resize(w, h);
            out.bgra.copy_from_slice(&f.data[..n]);
            Ok(())
        }
    };
    converted.map_err(|e| bad(e.to_string()))
}
