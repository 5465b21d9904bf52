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

use holorig_cgh::{CghPoint, HologramGeometry, PhaseLut, Zone};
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
        })
    }

    /// Computes and shows one frame: `views[k]` is viewer k's points (metres, in its hologram
    /// frame), shown on window k, every wavelength's plane (in turn when colour-sequential).
    /// Returns the CGH's statistics. The levels of the frame stay readable through
    /// [`Self::cgh`] (`read_levels(k * wavelengths + c, ..)`) until the next frame.
    ///
    /// Errors: not one point slice per window ([`DisplayError::Config`]); the CGH's errors
    /// (a bad point, named by view and index); a window that cannot present.
    pub fn show(&mut self, views: &[&[CghPoint]]) -> Result<GpuStats, DisplayError> {
        if views.len() != self.windows.len() {
            return Err(DisplayError::Config(format!(
                "{} point sets for {} windows (one per viewer)",
                views.len(),
                self.windows.len()
            )));
        }
        let stats = self
            .cgh
            .compute(views, &self.geom, &self.wavelengths_m, self.zone)?;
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
        Ok(stats)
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
