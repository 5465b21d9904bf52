//! `[preview]` (or `holorig run --preview DIR`): what the rig saw and showed, written when the
//! run ends. Per camera its depth and colour frame of one capture set, the last fused cloud as
//! PLY, per viewer its last hologram (one PNG per wavelength) and its numerical reconstruction,
//! and `overview.png`, all of it on one labelled picture.
//!
//! The preview taps the live pipeline, it adds no stage: a copy of one capture set (taken
//! once), the shared last fused cloud, and each SLM output wrapped to keep its latest frame.

use crate::{Context, Result};
use glam::DVec3;
use holorig_cgh::{
    AmplitudeLut, Display, Encoding, HologramGeometry, PhaseLut, Reconstructor, ReferenceWave,
    displayed_field,
};
use holorig_config::Rig;
use holorig_core::capture::Capture;
use holorig_core::cloud::PointCloud;
use holorig_core::image_io::{tone_map, write_gray8, write_rgb8};
use holorig_core::ply::{PlyFormat, write_ply_file};
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_pipeline::viewer::channel_of;
use holorig_pipeline::{CaptureSnapshot, RunningPipeline, ViewerSink, ViewerSlotInfo};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The latest frame an SLM output was given, shared with the preview.
type Latest = Arc<Mutex<Option<SlmFrame>>>;

/// An output that keeps a copy of the latest frame it presents (the copy reuses its buffers).
struct Keep {
    inner: Box<dyn SlmOutput>,
    latest: Latest,
}

impl SlmOutput for Keep {
    fn geometry(&self) -> &SlmGeometry {
        self.inner.geometry()
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.inner.present(frame)?;
        // try_lock: the preview reading it at the end never holds the display back.
        if let Ok(mut slot) = self.latest.try_lock() {
            match slot.as_mut() {
                Some(f) => f.clone_from(frame),
                None => *slot = Some(frame.clone()),
            }
        }
        Ok(())
    }
}

/// The preview of one run.
pub struct Preview {
    dir: PathBuf,
    latest: Vec<Latest>,
}

/// What a preview wrote, for the closing lines.
pub struct Written {
    /// One line per file or group of files.
    pub lines: Vec<String>,
}

impl Preview {
    /// A preview into `dir` (created).
    pub fn new(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("preview: creating {}", dir.display()))?;
        // Shown to the operator: `config/../demo-out` reads better resolved.
        let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
        Ok(Self {
            dir,
            latest: Vec::new(),
        })
    }

    /// The directory it writes to.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Wrap each SLM output (in slot order) so that its latest frame is kept for the preview.
    /// The wrapper sits outside any LUT: it keeps the pipeline's own phase levels. A sink fed
    /// on the GPU has no host frame to keep ([`crate::slm_sinks`] makes none with a preview).
    pub fn wrap(&mut self, outputs: Vec<ViewerSink>) -> Vec<ViewerSink> {
        outputs
            .into_iter()
            .map(|sink| {
                let latest: Latest = Arc::default();
                self.latest.push(Arc::clone(&latest));
                sink.map_host(|inner| Box::new(Keep { inner, latest }))
            })
            .collect()
    }

    /// Ask the running pipeline for what the preview needs while it runs (a copy of one
    /// capture set).
    pub fn attach(&self, pipeline: &RunningPipeline) {
        pipeline.snapshot_next_set();
    }

    /// Write everything from what the pipeline left: its capture snapshot, last cloud and the
    /// viewers' last frames. A viewer that received no hologram, or a run that fused nothing,
    /// is said so, not an error.
    pub fn write(
        &self,
        rig: &Rig,
        pipeline: &RunningPipeline,
        luts: &[PhaseLut],
    ) -> Result<Written> {
        let mut lines = Vec::new();
        let snapshot = pipeline.capture_snapshot();
        let cameras = match &snapshot {
            Some(s) => {
                let views = camera_views(s);
                for (k, v) in views.iter().enumerate() {
                    if let Some((w, h, grey)) = &v.depth {
                        write_gray8(&self.dir.join(format!("camera{k}_depth.png")), *w, *h, grey)?;
                    }
                    if let Some((w, h, rgb)) = &v.color {
                        write_rgb8(&self.dir.join(format!("camera{k}_color.png")), *w, *h, rgb)?;
                    }
                }
                lines.push(format!(
                    "camera{{K}}_depth.png, camera{{K}}_color.png: the {} cameras' frames of capture set {}",
                    views.len(),
                    s.sequence
                ));
                views
            }
            None => {
                lines.push("no capture set reached the fusion: no camera previews".into());
                Vec::new()
            }
        };
        let Some(fused) = pipeline.latest_cloud() else {
            // A run too short to fuse anything still ends cleanly; the preview says so.
            lines.push(
                "the pipeline fused no capture set (a run too short?): no fused.ply, holograms or overview.png".into(),
            );
            return Ok(Written { lines });
        };
        write_ply_file(
            &self.dir.join("fused.ply"),
            &fused.cloud,
            PlyFormat::BinaryLittleEndian,
        )?;
        lines.push(format!(
            "fused.ply: {} points from capture set {}",
            fused.cloud.len(),
            fused.sequence
        ));
        let h = &rig.hologram;
        let g = HologramGeometry {
            width: h.width,
            height: h.height,
            pitch_m: h.pitch_m,
        };
        let slots = pipeline.viewers();
        let mut viewers = Vec::new();
        let mut recon = Reconstructor::new(&g, 1);
        for (k, latest) in self.latest.iter().enumerate() {
            let frame = latest.lock().ok().and_then(|f| f.clone());
            let name = crate::viewer_name(rig, k);
            let Some(frame) = frame else {
                if slots.get(k).is_some_and(|s| s.active) {
                    lines.push(format!("viewer {k} ({name}): no hologram reached its SLM"));
                }
                continue;
            };
            let rgb = reconstruct(
                &frame,
                &h.wavelengths_m,
                luts,
                rig.cgh.encoding,
                h.distance_m,
                &mut recon,
                &g,
            )?;
            for (plane, &lambda) in frame.planes.iter().zip(&h.wavelengths_m) {
                let nm = (lambda * 1e9).round() as u32;
                write_gray8(
                    &self.dir.join(format!("viewer{k}_hologram_{nm}nm.png")),
                    g.width,
                    g.height,
                    plane,
                )?;
            }
            write_rgb8(
                &self.dir.join(format!("viewer{k}_reconstruction.png")),
                g.width,
                g.height,
                &rgb,
            )?;
            lines.push(format!(
                "viewer {k} ({name}): hologram of capture set {} -> viewer{k}_hologram_<nm>nm.png, reconstruction at {:.1} mm -> viewer{k}_reconstruction.png",
                frame.sequence,
                h.distance_m * 1e3
            ));
            viewers.push(ViewerPanels {
                label: name,
                position_m: slot_position(&slots, k),
                hologram: (
                    g.width,
                    g.height,
                    frame.planes[frame.planes.len() / 2].clone(),
                ),
                reconstruction: (g.width, g.height, rgb),
            });
        }
        let overview = overview(rig, &cameras, &fused.cloud, &viewers);
        write_rgb8(
            &self.dir.join("overview.png"),
            overview.width,
            overview.height,
            &overview.rgb,
        )?;
        lines.push(format!(
            "overview.png: the cameras' views, the fused cloud seen from each viewer, each hologram and its reconstruction ({}x{})",
            overview.width, overview.height
        ));
        Ok(Written { lines })
    }
}

fn slot_position(slots: &[ViewerSlotInfo], k: usize) -> DVec3 {
    slots.get(k).map_or(DVec3::ZERO, |s| s.position_m)
}

/// A frame's planes decoded through the pipeline's LUTs, propagated back to the object's depth
/// and tone-mapped, each wavelength into its colour channel (grey for one wavelength).
fn reconstruct(
    frame: &SlmFrame,
    wavelengths_m: &[f64],
    luts: &[PhaseLut],
    encoding: Encoding,
    distance_m: f64,
    recon: &mut Reconstructor,
    g: &HologramGeometry,
) -> Result<Vec<u8>> {
    let (mut field, mut intensity, mut grey) = (Vec::new(), Vec::new(), Vec::new());
    let mut scratch = Vec::new();
    let mut rgb = vec![0u8; 3 * g.pixels()];
    let (linear, amplitude_lut) = (PhaseLut::linear(), AmplitudeLut::linear());
    for (i, (plane, &lambda)) in frame.planes.iter().zip(wavelengths_m).enumerate() {
        // As the live pipeline encodes: amplitude against the on-axis reference wave.
        let display = Display {
            encoding,
            phase_lut: luts.get(i).unwrap_or(&linear),
            amplitude_lut: &amplitude_lut,
            reference: &ReferenceWave::OnAxis,
        };
        displayed_field(plane, &display, g, lambda, &mut scratch, &mut field)?;
        recon.intensity(&field, lambda, distance_m, &mut intensity)?;
        tone_map(&intensity, 0.999, &mut grey);
        let ch = channel_of(lambda);
        for (px, v) in rgb.chunks_exact_mut(3).zip(&grey) {
            px[ch] = px[ch].max(*v);
        }
    }
    if let [lambda] = wavelengths_m {
        let ch = channel_of(*lambda);
        for px in rgb.chunks_exact_mut(3) {
            let v = px[ch];
            px.fill(v);
        }
    }
    Ok(rgb)
}

/// One camera's frame as pictures: depth grey (near bright, invalid black) and colour RGB.
struct CameraView {
    depth: Option<(u32, u32, Vec<u8>)>,
    color: Option<(u32, u32, Vec<u8>)>,
}

fn camera_views(s: &CaptureSnapshot) -> Vec<CameraView> {
    s.captures
        .iter()
        .map(|c| match c {
            Some(c) => camera_view(c),
            None => CameraView {
                depth: None,
                color: None,
            },
        })
        .collect()
}

fn camera_view(c: &Capture) -> CameraView {
    // Near is bright, invalid black, over the NFOV operating range (millimetres).
    let (lo, hi) = (500.0, 3860.0);
    let grey: Vec<u8> = c
        .depth
        .data_mm
        .iter()
        .map(|&d| {
            if d == 0 {
                0
            } else {
                (255.0 - 215.0 * ((d as f32 - lo) / (hi - lo)).clamp(0.0, 1.0)) as u8
            }
        })
        .collect();
    CameraView {
        depth: (c.depth.width > 0).then_some((c.depth.width, c.depth.height, grey)),
        color: c.color.as_ref().filter(|i| i.width > 0).map(|i| {
            let rgb = i
                .bgra
                .chunks_exact(4)
                .flat_map(|p| [p[2], p[1], p[0]])
                .collect();
            (i.width, i.height, rgb)
        }),
    }
}

struct ViewerPanels {
    label: String,
    position_m: DVec3,
    hologram: (u32, u32, Vec<u8>),
    reconstruction: (u32, u32, Vec<u8>),
}

/// An RGB picture being composed.
struct Canvas {
    width: u32,
    height: u32,
    rgb: Vec<u8>,
}

const BACKGROUND: [u8; 3] = [24, 24, 28];
const PANEL: [u8; 3] = [40, 40, 46];
const TEXT: [u8; 3] = [235, 235, 235];
const GAP: u32 = 8;
/// Text is the 8x8 bitmap font at this scale.
const TEXT_SCALE: u32 = 2;
const LINE: u32 = 8 * TEXT_SCALE + 6;

impl Canvas {
    fn new(width: u32, height: u32) -> Self {
        let mut rgb = vec![0u8; 3 * width as usize * height as usize];
        for px in rgb.chunks_exact_mut(3) {
            px.copy_from_slice(&BACKGROUND);
        }
        Self { width, height, rgb }
    }

    fn put(&mut self, x: u32, y: u32, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = 3 * (y as usize * self.width as usize + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn fill(&mut self, x0: u32, y0: u32, w: u32, h: u32, c: [u8; 3]) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// `text` at (x, y), clipped to `max_w` pixels.
    fn text(&mut self, x: u32, y: u32, text: &str, max_w: u32) {
        use font8x8::UnicodeFonts;
        let advance = 8 * TEXT_SCALE;
        for (i, ch) in text.chars().enumerate() {
            let cx = x + i as u32 * advance;
            if cx + advance > x + max_w {
                break;
            }
            let glyph = font8x8::BASIC_FONTS.get(ch).unwrap_or([0; 8]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        let (px, py) = (cx + col * TEXT_SCALE, y + row as u32 * TEXT_SCALE);
                        self.fill(px, py, TEXT_SCALE, TEXT_SCALE, TEXT);
                    }
                }
            }
        }
    }

    /// An RGB image scaled (box filter) to fit a `w` x `h` panel at (x, y), centred, with its
    /// label above it.
    fn panel(&mut self, x: u32, y: u32, w: u32, h: u32, label: &str, img: Option<Image<'_>>) {
        self.text(x, y, label, w);
        let y = y + LINE;
        self.fill(x, y, w, h, PANEL);
        let Some(img) = img else {
            self.text(x + 8, y + h / 2 - 8, "(none)", w - 8);
            return;
        };
        if img.width == 0 || img.height == 0 {
            return;
        }
        let s = (w as f64 / img.width as f64).min(h as f64 / img.height as f64);
        let (dw, dh) = (
            ((img.width as f64 * s) as u32).max(1),
            ((img.height as f64 * s) as u32).max(1),
        );
        let (ox, oy) = (x + (w - dw.min(w)) / 2, y + (h - dh.min(h)) / 2);
        for ty in 0..dh.min(h) {
            let (sy0, sy1) = box_span(ty, dh, img.height);
            for tx in 0..dw.min(w) {
                let (sx0, sx1) = box_span(tx, dw, img.width);
                let mut sum = [0u32; 3];
                let mut n = 0u32;
                for sy in sy0..sy1 {
                    for sx in sx0..sx1 {
                        let p = img.pixel(sx, sy);
                        for c in 0..3 {
                            sum[c] += p[c] as u32;
                        }
                        n += 1;
                    }
                }
                let n = n.max(1);
                self.put(ox + tx, oy + ty, sum.map(|v| (v / n) as u8));
            }
        }
    }
}

/// The source pixels `[lo, hi)` that target pixel `t` of `target` covers out of `source`.
fn box_span(t: u32, target: u32, source: u32) -> (u32, u32) {
    let lo = (t as u64 * source as u64 / target as u64) as u32;
    let hi = ((t as u64 + 1) * source as u64).div_ceil(target as u64) as u32;
    (lo.min(source - 1), hi.clamp(lo + 1, source))
}

/// A borrowed picture: grey (1 byte a pixel) or RGB.
struct Image<'a> {
    width: u32,
    height: u32,
    data: &'a [u8],
    channels: usize,
}

impl Image<'_> {
    fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = y as usize * self.width as usize + x as usize;
        if self.channels == 1 {
            [self.data[i]; 3]
        } else {
            [self.data[3 * i], self.data[3 * i + 1], self.data[3 * i + 2]]
        }
    }
}

fn rgb((w, h, data): &(u32, u32, Vec<u8>)) -> Image<'_> {
    Image {
        width: *w,
        height: *h,
        data,
        channels: 3,
    }
}

fn grey((w, h, data): &(u32, u32, Vec<u8>)) -> Image<'_> {
    Image {
        width: *w,
        height: *h,
        data,
        channels: 1,
    }
}

/// The overview: a title, the cameras' colour and depth frames in two rows, then per viewer
/// the fused cloud seen from its position, its hologram (the middle wavelength's phase levels)
/// and its reconstruction.
fn overview(
    rig: &Rig,
    cameras: &[CameraView],
    cloud: &PointCloud,
    viewers: &[ViewerPanels],
) -> Canvas {
    const WIDTH: u32 = 1920;
    let cols = cameras.len().max(1) as u32;
    let cam_w = (WIDTH - GAP * (cols + 1)) / cols;
    let (cam_h, depth_h) = (cam_w * 9 / 16, cam_w * 9 / 10);
    let view_w = (WIDTH - GAP * 4) / 3;
    let view_h = view_w * 9 / 16;
    let height = GAP
        + LINE
        + (LINE + cam_h + GAP)
        + (LINE + depth_h + GAP)
        + viewers.len() as u32 * (LINE + view_h + GAP)
        + GAP;
    let mut c = Canvas::new(WIDTH, height);
    let h = &rig.hologram;
    c.text(
        GAP,
        GAP,
        &format!(
            "holorig - {} cameras, {} points fused, {} viewers, {}x{} holograms at {} nm",
            cameras.len(),
            cloud.len(),
            viewers.len(),
            h.width,
            h.height,
            h.wavelengths_m
                .iter()
                .map(|l| format!("{:.0}", l * 1e9))
                .collect::<Vec<_>>()
                .join("/")
        ),
        WIDTH - 2 * GAP,
    );
    let mut y = GAP + LINE;
    for (k, v) in cameras.iter().enumerate() {
        let x = GAP + k as u32 * (cam_w + GAP);
        let colour = v.color.as_ref().map(rgb);
        c.panel(x, y, cam_w, cam_h, &format!("camera {k}"), colour);
        let depth = v.depth.as_ref().map(grey);
        let below = y + LINE + cam_h + GAP;
        c.panel(x, below, cam_w, depth_h, &format!("depth {k}"), depth);
    }
    y += LINE + cam_h + GAP;
    y += LINE + depth_h + GAP;
    let mid = h
        .wavelengths_m
        .get(h.wavelengths_m.len() / 2)
        .copied()
        .unwrap_or(0.0);
    for v in viewers {
        let view = render_cloud(cloud, v.position_m, view_w, view_h);
        let p = v.position_m;
        c.panel(
            GAP,
            y,
            view_w,
            view_h,
            &format!(
                "{}: cloud from ({:.2}, {:.2}, {:.2}) m",
                v.label, p.x, p.y, p.z
            ),
            Some(rgb(&view)),
        );
        c.panel(
            2 * GAP + view_w,
            y,
            view_w,
            view_h,
            &format!("{}: hologram, {:.0} nm phase", v.label, mid * 1e9),
            Some(grey(&v.hologram)),
        );
        c.panel(
            3 * GAP + 2 * view_w,
            y,
            view_w,
            view_h,
            &format!(
                "{}: reconstruction at {:.0} mm",
                v.label,
                h.distance_m * 1e3
            ),
            Some(rgb(&v.reconstruction)),
        );
        y += LINE + view_h + GAP;
    }
    c
}

/// The cloud seen from `eye` (world metres, looking at the cloud's centroid, world up +z):
/// points splatted 2x2 with a depth buffer, fitted to `w` x `h` pixels.
fn render_cloud(cloud: &PointCloud, eye: DVec3, w: u32, h: u32) -> (u32, u32, Vec<u8>) {
    let mut rgb = vec![0u8; 3 * w as usize * h as usize];
    for px in rgb.chunks_exact_mut(3) {
        px.copy_from_slice(&PANEL);
    }
    if cloud.is_empty() {
        return (w, h, rgb);
    }
    let n = cloud.len() as f64;
    let centroid = cloud
        .positions
        .iter()
        .fold(DVec3::ZERO, |a, p| a + p.as_dvec3())
        / n;
    let forward = (centroid - eye).normalize_or(DVec3::X);
    let right = forward.cross(DVec3::Z).normalize_or(DVec3::Y);
    let down = forward.cross(right);
    // Camera coordinates (x right, y down, z forward) and the tangent-plane extent.
    let cam: Vec<(f64, f64, f64)> = cloud
        .positions
        .iter()
        .map(|p| {
            let d = p.as_dvec3() - eye;
            let z = d.dot(forward);
            (d.dot(right) / z, d.dot(down) / z, z)
        })
        .collect();
    let front: Vec<&(f64, f64, f64)> = cam.iter().filter(|c| c.2 > 1e-3).collect();
    if front.is_empty() {
        return (w, h, rgb);
    }
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for c in &front {
        lo = (lo.0.min(c.0), lo.1.min(c.1));
        hi = (hi.0.max(c.0), hi.1.max(c.1));
    }
    let scale = 0.9 * (w as f64 / (hi.0 - lo.0).max(1e-9)).min(h as f64 / (hi.1 - lo.1).max(1e-9));
    let (cx, cy) = ((lo.0 + hi.0) / 2.0, (lo.1 + hi.1) / 2.0);
    let mut depth = vec![f64::INFINITY; w as usize * h as usize];
    for (i, c) in cam.iter().enumerate() {
        if c.2 <= 1e-3 {
            continue;
        }
        let u = (w as f64 / 2.0 + (c.0 - cx) * scale) as i64;
        let v = (h as f64 / 2.0 + (c.1 - cy) * scale) as i64;
        let colour = cloud.colors.get(i).copied().unwrap_or([200, 200, 200]);
        for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let (x, y) = (u + du, v + dv);
            if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                continue;
            }
            let j = y as usize * w as usize + x as usize;
            if c.2 < depth[j] {
                depth[j] = c.2;
                rgb[3 * j..3 * j + 3].copy_from_slice(&colour);
            }
        }
    }
    (w, h, rgb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn box_spans_cover_the_source_without_gaps() {
        for (target, source) in [(240, 1280), (480, 1920), (7, 3), (1, 1), (5, 5)] {
            let mut next = 0;
            for t in 0..target {
                let (lo, hi) = box_span(t, target, source);
                assert!(
                    lo < hi && hi <= source,
                    "{t}/{target} of {source}: {lo}..{hi}"
                );
                assert!(lo <= next, "no gap before {t}");
                next = hi;
            }
            assert_eq!(next, source);
        }
    }

    #[test]
    fn a_cloud_is_drawn_in_its_colours_and_the_nearer_point_wins() {
        let mut cloud = PointCloud::default();
        // Two points on the line of sight from +x, the nearer red, and two far apart in y
        // that set the extent.
        for (p, c) in [
            (Vec3::new(0.0, 0.0, 1.0), [255, 0, 0]),
            (Vec3::new(-0.5, 0.0, 1.0), [0, 0, 255]),
            (Vec3::new(0.0, -0.3, 1.0), [0, 255, 0]),
            (Vec3::new(0.0, 0.3, 1.0), [0, 255, 0]),
        ] {
            cloud.positions.push(p);
            cloud.colors.push(c);
            cloud.normals.push(Vec3::ZERO);
        }
        let (w, h, img) = render_cloud(&cloud, DVec3::new(2.0, 0.0, 1.0), 64, 36);
        let colours: Vec<[u8; 3]> = img.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        assert_eq!(colours.len(), (w * h) as usize);
        assert!(colours.contains(&[255, 0, 0]), "the nearer point shows");
        assert!(
            !colours.contains(&[0, 0, 255]),
            "the farther one is hidden behind it"
        );
        assert_eq!(colours.iter().filter(|c| **c == [0, 255, 0]).count(), 8);
    }

    #[test]
    fn text_is_drawn_inside_its_width() {
        let mut c = Canvas::new(100, 30);
        c.text(0, 0, "holorig holorig holorig", 50);
        let lit = |x0: u32, x1: u32| {
            (0..30).any(|y| (x0..x1).any(|x| c.rgb[3 * (y * 100 + x) as usize] == TEXT[0]))
        };
        assert!(lit(0, 48), "some text drawn");
        assert!(!lit(50, 100), "clipped at its width");
    }
}
