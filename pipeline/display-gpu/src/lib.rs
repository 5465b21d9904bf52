//! holorig-display-gpu: holograms computed on the GPU and shown by SLM windows drawing with the
//! same GPU, with no round trip through host memory.
//!
//! [`GpuHologramDisplay`] drives one display per viewer (any [`TextureDisplay`] on the same
//! [`Gpu`]: an SLM window of holorig-slm) and runs the GPU CGH
//! (holorig-cgh-gpu) on that GPU's device: per frame, the Fresnel field of every viewer at every
//! wavelength in one dispatch, the phase-only encoding through each wavelength's [`PhaseLut`] on
//! the GPU, the levels copied buffer-to-texture into plane textures and those presented by the
//! window (texture-to-texture into its planes, then drawn). Nothing is read back.

#![warn(missing_docs)]

use holorig_cgh::{
    CghError, CghPoint, CghStats, DeviceDisplay, EngineSettings, HologramGeometry, Method,
    PhaseLut, Wave, Zone,
};
use holorig_cgh_gpu::{GpuCgh, GpuError, GpuStats};
use holorig_core::slm::SlmGeometry;
use holorig_gpu::Gpu;
use holorig_gpu::TextureDisplay;

/// Why the display could not open or show a frame.
#[derive(Debug, thiserror::Error)]
pub enum DisplayError {
    /// The configuration does not fit (counts of windows, LUTs, wavelengths).
    #[error("GPU hologram display: {0}")]
    Config(String),
    /// The GPU CGH failed (bad points are named by view and index).
    #[error("GPU hologram display: {0}")]
    Cgh(#[from] GpuError),
    /// Window `index` could not show its planes.
    #[error("GPU hologram display: window {index}: {source}")]
    Present {
        /// Index of the window (its viewer).
        index: usize,
        /// What the window said.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// One display per viewer and the GPU CGH, all on one GPU (see the module docs).
pub struct GpuHologramDisplay<D: TextureDisplay> {
    cgh: GpuCgh,
    windows: Vec<D>,
    /// One R8Unorm plane per wavelength, the SLM's size, reused for every window in turn.
    planes: Vec<wgpu::Texture>,
    geom: HologramGeometry,
    wavelengths_m: Vec<f64>,
    luts: Vec<PhaseLut>,
    zone: Zone,
    /// The adapter's name, for the user.
    adapter: String,
}

impl<D: TextureDisplay> std::fmt::Debug for GpuHologramDisplay<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuHologramDisplay")
            .field("windows", &self.windows.len())
            .field("geom", &self.geom)
            .field("wavelengths_m", &self.wavelengths_m)
            .finish_non_exhaustive()
    }
}

impl<D: TextureDisplay> GpuHologramDisplay<D> {
    /// Drives `windows` (one per viewer, in viewer order, opened on `gpu` with `geometry`: the
    /// SLM's size, pitch in metres, wavelengths in metres, 8-bit) and builds the CGH on the same
    /// device. `luts[c]` encodes wavelength c's phase into grey levels on the GPU; a window's own
    /// LUTs apply after it, so leave those empty (identity) unless the SLM needs a second table.
    /// `zone` is the CGH's per-point zone.
    ///
    /// Errors: no windows, or not one LUT per wavelength ([`DisplayError::Config`]); the CGH's
    /// shaders refused.
    pub fn open(
        gpu: &Gpu,
        windows: Vec<D>,
        geometry: SlmGeometry,
        luts: Vec<PhaseLut>,
        zone: Zone,
    ) -> Result<Self, DisplayError> {
        if windows.is_empty() {
            return Err(DisplayError::Config("no windows (one per viewer)".into()));
        }
        let n = geometry.wavelengths_m.len();
        if luts.len() != n {
            return Err(DisplayError::Config(format!(
                "{} phase LUTs for {n} wavelengths",
                luts.len()
            )));
        }
        let geom = HologramGeometry {
            width: geometry.width,
            height: geometry.height,
            pitch_m: geometry.pixel_pitch_m,
        };
        let wavelengths_m = geometry.wavelengths_m.clone();
        let cgh = GpuCgh::new(&gpu.device, &gpu.queue)?;
        let planes = (0..n)
            .map(|_| {
                gpu.device.create_texture(&wgpu::TextureDescriptor {
                    label: Some("hologram-plane"),
                    size: wgpu::Extent3d {
                        width: geom.width,
                        height: geom.height,
                        depth_or_array_layers: 1,
                    },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format: wgpu::TextureFormat::R8Unorm,
                    usage: wgpu::TextureUsages::COPY_DST | wgpu::TextureUsages::COPY_SRC,
                    view_formats: &[],
                })
            })
            .collect();
        Ok(Self {
            cgh,
            windows,
            planes,
            geom,
            wavelengths_m,
            luts,
            zone,
            adapter: gpu.adapter_name.clone(),
        })
    }

    /// Computes and shows one frame: `views[k]` is viewer k's points (metres, in its hologram
    /// frame), lit by every wavelength with the same amplitudes, shown on window k, every
    /// wavelength's plane (in turn when colour-sequential). Returns the CGH's statistics. The
    /// levels of the frame stay readable through [`Self::cgh`] (`read_levels(k * wavelengths +
    /// c, ..)`) until the next frame.
    ///
    /// Errors: not one point slice per window ([`DisplayError::Config`]); the CGH's errors
    /// (a bad point, named by view and index); a window that cannot present.
    pub fn show(&mut self, views: &[&[CghPoint]]) -> Result<GpuStats, DisplayError> {
        self.check_views(views.len())?;
        let stats = self
            .cgh
            .compute(views, &self.geom, &self.wavelengths_m, self.zone)?;
        self.present_all()?;
        Ok(stats)
    }

    /// Like [`Self::show`], with each viewer's own points per wavelength (a colour's
    /// amplitudes): `views[k][c]` is viewer k's wave at wavelength c, the display's
    /// wavelengths in its order.
    ///
    /// Errors: those of [`Self::show`]; waves of other wavelengths than the display's
    /// ([`DisplayError::Config`]).
    pub fn show_waves(&mut self, views: &[&[Wave<'_>]]) -> Result<GpuStats, DisplayError> {
        self.check_views(views.len())?;
        for (k, waves) in views.iter().enumerate() {
            let ours = waves.len() == self.wavelengths_m.len()
                && waves
                    .iter()
                    .zip(&self.wavelengths_m)
                    .all(|(w, &l)| w.wavelength_m.to_bits() == l.to_bits());
            if !ours {
                return Err(DisplayError::Config(format!(
                    "viewer {k}: waves at {:?} m, the display shows {:?} m",
                    waves.iter().map(|w| w.wavelength_m).collect::<Vec<_>>(),
                    self.wavelengths_m
                )));
            }
        }
        let stats = self.cgh.compute_waves(views, &self.geom, self.zone)?;
        self.present_all()?;
        Ok(stats)
    }

    fn check_views(&self, n: usize) -> Result<(), DisplayError> {
        if n == self.windows.len() {
            return Ok(());
        }
        Err(DisplayError::Config(format!(
            "{n} point sets for {} windows (one per viewer)",
            self.windows.len()
        )))
    }

    /// The computed fields encoded and copied into each window's planes, then shown.
    fn present_all(&mut self) -> Result<(), DisplayError> {
        self.cgh.encode_phase(&self.luts)?;
        let colours = self.wavelengths_m.len();
        for (index, window) in self.windows.iter_mut().enumerate() {
            for (c, plane) in self.planes.iter().enumerate() {
                self.cgh
                    .copy_levels_to_texture(index * colours + c, plane)?;
            }
            // Queued after the copies on the same queue, so the planes hold viewer `index`'s
            // levels when the window copies them; the next viewer's copies queue behind that.
            window
                .present_textures(&self.planes)
                .map_err(|source| DisplayError::Present {
                    index,
                    source: Box::new(source),
                })?;
        }
        Ok(())
    }

    /// The GPU CGH (its last frame's field and levels, for checks and file sinks).
    pub fn cgh(&mut self) -> &mut GpuCgh {
        &mut self.cgh
    }

    /// The windows, in viewer order.
    pub fn windows(&self) -> &[D] {
        &self.windows
    }
}

/// One viewer's SLM window as the pipeline's [`DeviceDisplay`]: a display of one window,
/// computing the fast method on the window's GPU.
impl<D: TextureDisplay + Send> DeviceDisplay for GpuHologramDisplay<D> {
    fn settings(&self) -> EngineSettings {
        EngineSettings {
            method: Method::Fast,
            zone: self.zone,
            ..EngineSettings::default()
        }
    }

    /// Shows on the one window and waits for the GPU, so that a viewer has at most one
    /// hologram in flight and its stage's busy time is the hologram's.
    fn show(
        &mut self,
        geometry: &HologramGeometry,
        waves: &[Wave<'_>],
    ) -> Result<CghStats, CghError> {
        let device = |e: DisplayError| match e {
            DisplayError::Cgh(e) => e.into_cgh(),
            e => CghError::Device(e.to_string()),
        };
        if *geometry != self.geom {
            return Err(CghError::Device(format!(
                "GPU hologram display: a {}x{} hologram for a {}x{} window",
                geometry.width, geometry.height, self.geom.width, self.geom.height
            )));
        }
        let stats = self.show_waves(&[waves]).map_err(device)?;
        self.cgh.wait().map_err(GpuError::into_cgh)?;
        Ok(stats.cgh)
    }

    fn describe(&self) -> String {
        format!("GPU {}, its window's texture", self.adapter)
    }
}
