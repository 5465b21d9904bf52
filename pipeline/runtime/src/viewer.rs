//! Per viewer: the fused cloud mapped into the viewer/hologram frame (paper eq. 6), back-face
//! selection (eq. 6's condition), obliquity weighting (eq. 7), occlusion culling, the CGH
//! (eq. 8) by the configured engine, and the field encoded for the SLM.

use crate::fuse::FusedCloud;
use glam::DVec3;
use holorig_cgh::{
    AmplitudeLut, AutoChoice, CghEngine, CghError, CghPoint, Complex32, CullBuffers, DeviceDisplay,
    Encoding, EngineSettings, HologramGeometry, IncrementalConfig, IncrementalField, Method,
    OcclusionCull, PhaseLut, ReferenceWave, UpdateKind, Wave, cpu_engine, encode_amplitude,
    encode_double_phase, encode_phase_only,
};
use holorig_core::cloud::PointCloud;
use holorig_core::color::srgb_to_linear;
use holorig_core::slm::{MAX_WAVELENGTHS, SlmFrame};
use holorig_core::transform::RigidTransform;
use std::time::Instant;

/// A viewer, in world coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewerConfig {
    /// Position, world metres. The viewer looks at the centre of the object's bounding box.
    pub position_m: DVec3,
    /// The world's up direction for this viewer (its y axis points the other way).
    pub up: DVec3,
}

/// How the hologram is made (shared by all viewers).
#[derive(Clone, Debug, PartialEq)]
pub struct HologramConfig {
    /// The SLM's pixel grid.
    pub geometry: HologramGeometry,
    /// Wavelengths, metres (one hologram plane each; colour channel by wavelength).
    pub wavelengths_m: Vec<f64>,
    /// Distance from the hologram plane to the object's centre after mapping, metres.
    pub distance_m: f64,
    /// Fraction of the aperture's smaller side that the object's larger lateral extent fills.
    pub fill: f64,
    /// Record only points that face the hologram plane (paper eq. 6).
    pub backface_cull: bool,
    /// Weight amplitudes by |nu . N| (paper eq. 7).
    pub angle_weight: bool,
    /// Drop the points hidden behind nearer ones, as this viewer sees them (`None`: keep them).
    pub occlusion: Option<OcclusionCull>,
    /// The method, its zone and knobs.
    pub engine: EngineSettings,
    /// How the field becomes drive levels (amplitude: against the on-axis reference wave).
    pub encoding: Encoding,
    /// One phase lookup table per wavelength (phase and double-phase encodings).
    pub luts: Vec<PhaseLut>,
    /// Keep each viewer's field and update it by the points that came and went (the CGH is
    /// linear in its points) instead of recomputing it; `None` (the default) recomputes every
    /// hologram. The result differs from a recompute by f32 rounding only (bounded by the
    /// periodic full recompute). Kept fields are updated by the fast kernel: only with
    /// [`Method::Fast`].
    pub incremental: Option<IncrementalConfig>,
}

impl HologramConfig {
    /// A configuration with linear LUTs.
    pub fn new(geometry: HologramGeometry, wavelengths_m: Vec<f64>, distance_m: f64) -> Self {
        let luts = wavelengths_m.iter().map(|_| PhaseLut::linear()).collect();
        Self {
            geometry,
            wavelengths_m,
            distance_m,
            fill: 0.8,
            backface_cull: true,
            angle_weight: true,
            occlusion: None,
            engine: EngineSettings::default(),
            encoding: Encoding::Phase,
            luts,
            incremental: None,
        }
    }

    /// Refuses what no worker could run: an engine's bad settings, LUTs that do not match the
    /// wavelengths, incremental fields with another method than the fast one.
    pub fn validate(&self) -> Result<(), String> {
        self.engine
            .validate()
            .map_err(|e| format!("CGH {}: {e}", self.engine))?;
        if self.wavelengths_m.is_empty() || self.wavelengths_m.len() > MAX_WAVELENGTHS {
            return Err(format!(
                "{} wavelengths: a hologram has 1 to {MAX_WAVELENGTHS}",
                self.wavelengths_m.len()
            ));
        }
        if self.luts.len() != self.wavelengths_m.len() {
            return Err(format!(
                "{} wavelengths but {} LUTs",
                self.wavelengths_m.len(),
                self.luts.len()
            ));
        }
        if let Some(c) = &self.incremental {
            c.validate()
                .map_err(|e| format!("incremental hologram: {e}"))?;
            if self.engine.method != Method::Fast {
                return Err(format!(
                    "incremental hologram: kept fields are updated by the fast kernel, not by {}",
                    self.engine.method
                ));
            }
        }
        Ok(())
    }
}

pub use holorig_core::color::channel_of;

/// A viewer's points in its hologram frame.
#[derive(Default)]
pub struct ViewerPoints {
    /// Sequence number of the capture set.
    pub sequence: u64,
    /// When the capture set's first frame arrived.
    pub origin: Option<Instant>,
    /// Positions in the hologram frame, metres.
    pub positions: Vec<DVec3>,
    /// Amplitude per colour channel (linear intensity's square root, times the eq. 7 weight).
    pub amplitudes: Vec<[f32; 3]>,
    /// Object-to-hologram scale factor applied.
    pub scale: f64,
    /// Points of the fused cloud.
    pub points_in: usize,
    /// Points dropped by back-face selection.
    pub culled_backface: usize,
}

/// Map `cloud` into `viewer`'s hologram frame: the viewer looks at the centre of the cloud's
/// bounding box; the object is scaled uniformly so its lateral extent fills `fill` of the
/// aperture, and its centre is put at `distance_m` on the axis.
pub fn map_to_viewer(
    cloud: &PointCloud,
    viewer: &ViewerConfig,
    cfg: &HologramConfig,
    out: &mut ViewerPoints,
) {
    out.positions.clear();
    out.amplitudes.clear();
    out.points_in = cloud.len();
    out.culled_backface = 0;
    out.scale = 0.0;
    let Some((lo, hi)) = cloud.aabb() else { return };
    let centre = ((lo + hi) * 0.5).as_dvec3();
    // The viewer frame is the look-at camera frame: x right, y down, z toward the object.
    let Some(view_to_world) = RigidTransform::look_at(viewer.position_m, centre, viewer.up) else {
        return;
    };
    let world_to_view = view_to_world.inverse();
    let (r, t) = world_to_view.to_f32();
    let c_view = world_to_view.apply(centre);
    // Lateral extent as seen by this viewer.
    let (mut xmax, mut ymax) = (0.0f64, 0.0f64);
    for p in &cloud.positions {
        let q = (r[0] * p.x + r[1] * p.y + r[2] * p.z + t).as_dvec3() - c_view;
        xmax = xmax.max(q.x.abs());
        ymax = ymax.max(q.y.abs());
    }
    let g = &cfg.geometry;
    let half_w = 0.5 * g.width as f64 * g.pitch_m;
    let half_h = 0.5 * g.height as f64 * g.pitch_m;
    let scale = cfg.fill * (half_w / xmax.max(1e-9)).min(half_h / ymax.max(1e-9));
    out.scale = scale;
    for i in 0..cloud.len() {
        let p = cloud.positions[i];
        let n = cloud.normals[i];
        let nz = if n == glam::Vec3::ZERO {
            None
        } else {
            Some((r[0] * n.x + r[1] * n.y + r[2] * n.z).z)
        };
        // Eq. 6: record the point only if its normal faces the hologram plane (z . N < 0).
        if cfg.backface_cull && nz.is_some_and(|nz| nz >= 0.0) {
            out.culled_backface += 1;
            continue;
        }
        let weight = if cfg.angle_weight {
            nz.map_or(1.0, f32::abs)
        } else {
            1.0
        };
        let q = (r[0] * p.x + r[1] * p.y + r[2] * p.z + t).as_dvec3() - c_view;
        out.positions.push(DVec3::new(
            q.x * scale,
            q.y * scale,
            q.z * scale + cfg.distance_m,
        ));
        let c = cloud.colors[i];
        out.amplitudes
            .push([0, 1, 2].map(|ch| srgb_to_linear(c[ch]).sqrt() * weight));
    }
}

/// Per-viewer worker: fused cloud in, SLM frame out. Buffers reused frame after frame.
pub struct HologramWorker {
    viewer: ViewerConfig,
    config: HologramConfig,
    compute: Compute,
    /// Per wavelength, the points that light it.
    points: Vec<Vec<CghPoint>>,
    /// Per wavelength, the field.
    fields: Vec<Vec<Complex32>>,
    mapped: ViewerPoints,
    /// Per wavelength, the kept field (empty unless [`HologramConfig::incremental`] is set).
    kept: Vec<IncrementalField>,
    cull: CullScratch,
    amplitude_lut: AmplitudeLut,
}

/// Where a worker's fields are computed.
enum Compute {
    /// By an engine into host buffers, then encoded into the SLM frame.
    Host(Box<dyn CghEngine>),
    /// Computed, encoded and shown on a device: nothing comes back.
    Device(Box<dyn DeviceDisplay>),
}

/// The occlusion cull's working buffers.
#[derive(Default)]
struct CullScratch {
    points: Vec<CghPoint>,
    visible: Vec<bool>,
    buffers: CullBuffers,
}

/// How the kept fields were brought up to date ([`HologramConfig::incremental`]), summed over
/// wavelengths.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FieldUpdates {
    /// Fields whose points had not changed (nothing computed).
    pub unchanged: u64,
    /// Fields updated by the points added and removed.
    pub incremental: u64,
    /// Fields recomputed in full (without `incremental`: every hologram plane).
    pub full: u64,
    /// Fields recomputed in full without a diff, the scene changing everywhere (a measuring
    /// kept field on standby: `incremental = "auto"`).
    pub standby: u64,
    /// Points added to the kept fields.
    pub points_added: u64,
    /// Points removed from the kept fields.
    pub points_removed: u64,
}

/// What one hologram cost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HologramStats {
    /// Points of the fused cloud.
    pub points_in: usize,
    /// Points dropped by back-face selection.
    pub culled_backface: usize,
    /// Points dropped as hidden (occlusion culling).
    pub culled_occlusion: usize,
    /// Points with zero amplitude in a channel, summed over wavelengths.
    pub skipped_dark: usize,
    /// Points whose zone misses the hologram, summed over wavelengths.
    pub skipped_outside: usize,
    /// Point-pixel pairs evaluated, summed over wavelengths.
    pub point_pixels: u64,
    /// Object-to-hologram scale.
    pub scale: f64,
    /// How the fields were brought up to date.
    pub updates: FieldUpdates,
    /// With `method = "auto"`: what the engine chose, with its measured error and time.
    pub auto: Option<AutoChoice>,
    /// A measuring kept field's drift, where this hologram measured it: the least PSNR bound
    /// over wavelengths, dB ([`holorig_cgh::UpdateStats::drift_psnr_db`]).
    pub drift_psnr_db: Option<f64>,
}

impl HologramWorker {
    /// A worker for one viewer computing on the CPU ([`holorig_cgh::cpu_engine`]), its
    /// buffers sized for clouds of up to `max_points`. Refused: what
    /// [`HologramConfig::validate`] refuses.
    pub fn new(
        viewer: ViewerConfig,
        config: HologramConfig,
        max_points: usize,
    ) -> Result<Self, String> {
        let engine =
            cpu_engine(&config.engine).map_err(|e| format!("CGH {}: {e}", config.engine))?;
        Self::with_engine(viewer, config, max_points, engine)
    }

    /// A worker computing through `engine` (made for `config.engine`).
    pub fn with_engine(
        viewer: ViewerConfig,
        config: HologramConfig,
        max_points: usize,
        engine: Box<dyn CghEngine>,
    ) -> Result<Self, String> {
        Self::build(viewer, config, max_points, Compute::Host(engine))
    }

    /// A worker whose holograms are computed, encoded and shown by `display` (the viewer's SLM
    /// on the display's device): [`HologramWorker::show`], not `render`. Refused besides what
    /// [`HologramConfig::validate`] refuses: another encoding than phase, kept fields, a method
    /// or zone other than the display's.
    pub fn on_device(
        viewer: ViewerConfig,
        config: HologramConfig,
        max_points: usize,
        display: Box<dyn DeviceDisplay>,
    ) -> Result<Self, String> {
        let d = display.settings();
        let e = &config.engine;
        if (e.method, e.zone) != (d.method, d.zone) {
            return Err(format!(
                "CGH {e}: the display on its device computes {d} ({})",
                display.describe()
            ));
        }
        if config.encoding != Encoding::Phase {
            return Err(format!(
                "{} encoding: a display on its device encodes phase only",
                config.encoding
            ));
        }
        if config.incremental.is_some() {
            return Err(
                "incremental hologram: kept fields live in host memory, and a display on \
                 its device keeps none"
                    .into(),
            );
        }
        Self::build(viewer, config, max_points, Compute::Device(display))
    }

    fn build(
        viewer: ViewerConfig,
        config: HologramConfig,
        max_points: usize,
        compute: Compute,
    ) -> Result<Self, String> {
        config.validate()?;
        let waves = config.wavelengths_m.len();
        // Host fields only where the host computes them.
        let n = match compute {
            Compute::Host(_) => config.geometry.pixels(),
            Compute::Device(_) => 0,
        };
        let kept = match config.incremental {
            Some(c) => (0..waves)
                .map(|_| {
                    let mut f = IncrementalField::new(c).map_err(|e| e.to_string())?;
                    f.reserve(max_points);
                    Ok::<_, String>(f)
                })
                .collect::<Result<_, _>>()?,
            None => Vec::new(),
        };
        let mapped = ViewerPoints {
            positions: Vec::with_capacity(max_points),
            amplitudes: Vec::with_capacity(max_points),
            ..Default::default()
        };
        Ok(Self {
            viewer,
            compute,
            points: (0..waves).map(|_| Vec::with_capacity(max_points)).collect(),
            fields: (0..waves)
                .map(|_| vec![Complex32::new(0.0, 0.0); n])
                .collect(),
            mapped,
            kept,
            cull: CullScratch {
                points: Vec::with_capacity(max_points),
                visible: Vec::with_capacity(max_points),
                buffers: CullBuffers::default(),
            },
            amplitude_lut: AmplitudeLut::linear(),
            config,
        })
    }

    /// Per wavelength, the points (hologram frame) the last hologram was computed from.
    pub fn points(&self) -> &[Vec<CghPoint>] {
        &self.points
    }

    /// The hologram configuration.
    pub fn config(&self) -> &HologramConfig {
        &self.config
    }

    /// The viewer.
    pub fn viewer(&self) -> &ViewerConfig {
        &self.viewer
    }

    /// Move the viewer to `position_m` (world metres) from the next hologram on.
    pub fn set_position(&mut self, position_m: glam::DVec3) {
        self.viewer.position_m = position_m;
    }

    /// Start afresh (a new viewer in this worker's slot): the kept fields are forgotten, so the
    /// next hologram is computed in full, never from the viewer before's points.
    pub fn reset(&mut self) {
        self.kept.iter_mut().for_each(IncrementalField::invalidate);
    }

    /// Whether the holograms are shown on a device ([`HologramWorker::on_device`]).
    pub fn shows_on_device(&self) -> bool {
        matches!(self.compute, Compute::Device(_))
    }

    /// Compute the hologram of `fused` for this viewer into `frame` (one plane per wavelength).
    /// A worker [`HologramWorker::on_device`] has no frame to fill: an error.
    pub fn render(
        &mut self,
        fused: &FusedCloud,
        viewer_index: usize,
        frame: &mut SlmFrame,
    ) -> Result<HologramStats, CghError> {
        if let Compute::Device(d) = &self.compute {
            return Err(CghError::Device(format!(
                "the hologram is shown on {}: no host frame to render",
                d.describe()
            )));
        }
        let g = self.config.geometry;
        frame.width = g.width;
        frame.height = g.height;
        frame.viewer = viewer_index;
        frame.sequence = fused.sequence;
        frame
            .planes
            .resize_with(self.config.wavelengths_m.len(), Vec::new);
        let mut stats = self.points_of(fused)?;
        if self.kept.is_empty() {
            self.compute_fields(&mut stats)?;
        } else {
            self.update_kept(&mut stats)?;
        }
        for (w, &lambda) in self.config.wavelengths_m.iter().enumerate() {
            let field = match self.kept.get(w) {
                Some(kept) => kept.field(),
                None => &self.fields[w][..],
            };
            let plane = &mut frame.planes[w];
            plane.resize(g.pixels(), 0);
            let lut = &self.config.luts[w];
            match self.config.encoding {
                Encoding::Phase => encode_phase_only(field, lut, plane)?,
                Encoding::DoublePhase => encode_double_phase(field, &g, lut, plane)?,
                Encoding::Amplitude => encode_amplitude(
                    field,
                    &ReferenceWave::OnAxis,
                    &g,
                    lambda,
                    &self.amplitude_lut,
                    plane,
                )?,
            }
        }
        Ok(stats)
    }

    /// Compute the hologram of `fused` for this viewer and show it on the worker's device
    /// ([`HologramWorker::on_device`]); a host worker has nowhere to show it: an error.
    pub fn show(&mut self, fused: &FusedCloud) -> Result<HologramStats, CghError> {
        if !self.shows_on_device() {
            return Err(CghError::Device(
                "the hologram is computed on the host: render it into a frame".into(),
            ));
        }
        let mut stats = self.points_of(fused)?;
        self.compute_fields(&mut stats)?;
        Ok(stats)
    }

    /// The viewer's points per wavelength (`self.points`): mapped, culled, split by colour.
    fn points_of(&mut self, fused: &FusedCloud) -> Result<HologramStats, CghError> {
        map_to_viewer(&fused.cloud, &self.viewer, &self.config, &mut self.mapped);
        let culled_occlusion = self.occlusion_cull()?;
        let mut stats = HologramStats {
            points_in: self.mapped.points_in,
            culled_backface: self.mapped.culled_backface,
            culled_occlusion,
            scale: self.mapped.scale,
            ..Default::default()
        };
        for (w, &lambda) in self.config.wavelengths_m.iter().enumerate() {
            let ch = channel_of(lambda);
            let points = &mut self.points[w];
            points.clear();
            for (p, a) in self.mapped.positions.iter().zip(&self.mapped.amplitudes) {
                if a[ch] > 0.0 {
                    points.push(CghPoint {
                        x_m: p.x,
                        y_m: p.y,
                        z_m: p.z,
                        amplitude: a[ch],
                    });
                } else {
                    stats.skipped_dark += 1;
                }
            }
        }
        Ok(stats)
    }

    /// Drops the mapped points hidden behind nearer ones; returns how many.
    fn occlusion_cull(&mut self) -> Result<usize, CghError> {
        let Some(cull) = &self.config.occlusion else {
            return Ok(0);
        };
        let c = &mut self.cull;
        c.points.clear();
        c.points
            .extend(self.mapped.positions.iter().map(|p| CghPoint {
                x_m: p.x,
                y_m: p.y,
                z_m: p.z,
                amplitude: 1.0,
            }));
        let culled = cull.visible_with(&c.points, &mut c.buffers, &mut c.visible)?;
        if culled > 0 {
            let mut keep = c.visible.iter();
            self.mapped
                .positions
                .retain(|_| keep.next().copied().unwrap_or(true));
            let mut keep = c.visible.iter();
            self.mapped
                .amplitudes
                .retain(|_| keep.next().copied().unwrap_or(true));
        }
        Ok(culled)
    }

    /// Every wavelength's field by the engine.
    fn compute_fields(&mut self, stats: &mut HologramStats) -> Result<(), CghError> {
        // At most a handful of wavelengths: an array, not a per-frame Vec.
        let mut waves = [Wave {
            wavelength_m: 0.0,
            points: &[],
        }; MAX_WAVELENGTHS];
        let n = self.config.wavelengths_m.len().min(MAX_WAVELENGTHS);
        for (w, (&lambda, pts)) in self
            .config
            .wavelengths_m
            .iter()
            .zip(&self.points)
            .take(n)
            .enumerate()
        {
            waves[w] = Wave {
                wavelength_m: lambda,
                points: pts,
            };
        }
        let g = &self.config.geometry;
        let s = match &mut self.compute {
            Compute::Host(engine) => {
                let s = engine.compute(g, &waves[..n], &mut self.fields[..n])?;
                stats.auto = engine.choice();
                s
            }
            Compute::Device(display) => display.show(g, &waves[..n])?,
        };
        stats.skipped_outside += s.skipped_outside;
        stats.point_pixels += s.point_pixels;
        stats.updates.full += n as u64;
        Ok(())
    }

    /// The kept fields brought up to date by the points that came and went. A moved viewer or
    /// a rescaled object moves every point in the hologram frame: the diff then holds them all
    /// and the field is recomputed in full.
    fn update_kept(&mut self, stats: &mut HologramStats) -> Result<(), CghError> {
        let (g, zone) = (self.config.geometry, self.config.engine.zone);
        for ((kept, &lambda), pts) in self
            .kept
            .iter_mut()
            .zip(&self.config.wavelengths_m)
            .zip(&self.points)
        {
            let s = kept.update(pts, &g, lambda, zone)?;
            stats.skipped_outside += s.skipped_outside;
            stats.point_pixels += s.point_pixels;
            if let Some(db) = s.drift_psnr_db {
                stats.drift_psnr_db = Some(stats.drift_psnr_db.map_or(db, |d: f64| d.min(db)));
            }
            let u = &mut stats.updates;
            match s.kind {
                UpdateKind::Unchanged => u.unchanged += 1,
                UpdateKind::Incremental => u.incremental += 1,
                UpdateKind::Full => u.full += 1,
                UpdateKind::Standby => u.standby += 1,
            }
            u.points_added += s.added as u64;
            u.points_removed += s.removed as u64;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn cfg() -> HologramConfig {
        HologramConfig::new(
            HologramGeometry {
                width: 200,
                height: 100,
                pitch_m: 8e-6,
            },
            vec![638e-9, 520e-9, 450e-9],
            0.05,
        )
    }

    #[test]
    fn the_object_is_centred_scaled_and_back_faces_are_dropped() {
        let mut cloud = PointCloud::default();
        // Two points facing a viewer on the -x side, one facing away, and one without normal.
        cloud.push(Vec3::new(0.0, -0.5, 1.0), [255, 255, 255], -Vec3::X);
        cloud.push(
            Vec3::new(0.0, 0.5, 2.0),
            [255, 0, 0],
            (-Vec3::X + Vec3::Y).normalize(),
        );
        cloud.push(Vec3::new(0.0, 0.0, 1.5), [255, 255, 255], Vec3::X);
        cloud.push(Vec3::new(0.0, 0.0, 1.5), [0, 0, 255], Vec3::ZERO);
        let viewer = ViewerConfig {
            position_m: DVec3::new(-2.0, 0.0, 1.5),
            up: DVec3::Z,
        };
        let c = cfg();
        let mut out = ViewerPoints::default();
        map_to_viewer(&cloud, &viewer, &c, &mut out);
        assert_eq!(out.culled_backface, 1);
        assert_eq!(out.positions.len(), 3);
        // Lateral half extents are 0.5 (x) and 0.5 (y); the aperture's half height 0.4 mm binds.
        assert!(
            (out.scale - 0.8 * 0.4e-3 / 0.5).abs() < 1e-9,
            "scale {}",
            out.scale
        );
        // World y = -0.5 is on the viewer's right (+x); world z up is the viewer's -y.
        assert!(out.positions[0].x > 0.0 && out.positions[0].y > 0.0);
        assert!(
            (out.positions[2].z - 0.05).abs() < 1e-9,
            "centre at the distance"
        );
        // Eq. 7: the oblique normal has |N.z| = cos 45 deg.
        assert!((out.amplitudes[1][0] - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-5);
        assert_eq!(out.amplitudes[1][1], 0.0);
        assert!(
            (out.amplitudes[2][2] - 1.0).abs() < 1e-6,
            "no normal: weight 1"
        );
    }

    #[test]
    fn kept_fields_match_recomputed_ones_and_an_unchanged_cloud_costs_nothing() {
        let mut cloud = PointCloud::default();
        for k in 0..60 {
            let t = k as f32 * 0.1;
            cloud.push(
                Vec3::new(0.1 * t.cos(), 0.1 * t.sin(), 1.0 + 0.01 * t),
                [200, 150, 100],
                Vec3::ZERO,
            );
        }
        let viewer = ViewerConfig {
            position_m: DVec3::new(-2.0, 0.0, 1.0),
            up: DVec3::Z,
        };
        let mut inc_cfg = cfg();
        inc_cfg.incremental = Some(IncrementalConfig::default());
        let mut full = HologramWorker::new(viewer.clone(), cfg(), 100).unwrap();
        let mut inc = HologramWorker::new(viewer, inc_cfg, 100).unwrap();
        let mut fused = FusedCloud {
            cloud,
            ..FusedCloud::default()
        };
        let (mut a, mut b) = (SlmFrame::default(), SlmFrame::default());
        let s = inc.render(&fused, 0, &mut b).unwrap();
        assert_eq!(s.updates.full, 3);
        let s = inc.render(&fused, 0, &mut b).unwrap();
        assert_eq!((s.updates.unchanged, s.point_pixels), (3, 0));
        // One point moves within the bounding box: the mapping stays, two points change.
        fused.cloud.positions[10].z += 0.002;
        let s = inc.render(&fused, 0, &mut b).unwrap();
        assert_eq!(s.updates.incremental, 3);
        assert_eq!((s.updates.points_added, s.updates.points_removed), (3, 3));
        full.render(&fused, 0, &mut a).unwrap();
        for (pa, pb) in a.planes.iter().zip(&b.planes) {
            // Phase levels of a rounding-level difference differ by at most one level, and
            // rarely (only where a phase sits on a level boundary).
            let off = pa.iter().zip(pb).filter(|(x, y)| x != y).count();
            // Levels wrap (phase): 255 and 0 are neighbours.
            let worst = pa
                .iter()
                .zip(pb)
                .map(|(&x, &y)| {
                    let d = (i16::from(x) - i16::from(y)).rem_euclid(256);
                    d.min(256 - d)
                })
                .max();
            assert!(
                worst <= Some(1) && off * 100 < pa.len(),
                "{off} differ, worst {worst:?}"
            );
        }
    }

    #[test]
    fn channels_follow_wavelength() {
        assert_eq!(
            [638e-9, 520e-9, 450e-9, 532e-9].map(channel_of),
            [0, 1, 2, 1]
        );
    }
}
