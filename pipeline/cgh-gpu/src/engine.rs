//! The GPU as a [`holorig_cgh::EngineFactory`]: the fast Fresnel method and WRP's sum on the
//! adapter, the fields read back into the caller's buffers; the methods without a GPU kernel
//! (GEMM, layers, the f64 reference) on the CPU; `auto` chooses among them.

use crate::{Gpu, GpuCgh, GpuError, GpuWrp};
use holorig_cgh::{
    AutoEngine, CghEngine, CghError, CghStats, Complex32, EngineFactory, EngineSettings,
    HologramGeometry, Method, Wave, WrpParams, cpu_engine, per_wave,
};

/// Engines on one GPU (cloning [`Gpu`] shares its device).
#[derive(Debug, Clone)]
pub struct GpuEngines {
    gpu: Gpu,
}

impl GpuEngines {
    /// Engines on `gpu`.
    pub fn new(gpu: Gpu) -> Self {
        Self { gpu }
    }

    /// Whether `method` runs on the GPU (the others run on the CPU).
    pub fn on_gpu(method: Method) -> bool {
        matches!(method, Method::Fast | Method::Wrp)
    }
}

impl EngineFactory for GpuEngines {
    fn engine(&self, settings: &EngineSettings) -> Result<Box<dyn CghEngine>, CghError> {
        if settings.method == Method::Auto {
            // Chooses among this GPU's engines (and the CPU's where the GPU has no kernel).
            return Ok(Box::new(AutoEngine::new(settings, Box::new(self.clone()))?));
        }
        // The CPU engine checks the settings for both (and is the engine where the GPU has
        // no kernel).
        let cpu = cpu_engine(settings)?;
        if !Self::on_gpu(settings.method) {
            return Ok(cpu);
        }
        let cgh = GpuCgh::new(&self.gpu.device, &self.gpu.queue).map_err(GpuError::into_cgh)?;
        Ok(Box::new(OnGpu {
            settings: *settings,
            cgh,
            wrp: GpuWrp::new(),
        }))
    }

    fn device(&self) -> String {
        format!("GPU {}", self.gpu.adapter_name)
    }
}

/// The fast method or WRP with its sum on the GPU.
struct OnGpu {
    settings: EngineSettings,
    cgh: GpuCgh,
    wrp: GpuWrp,
}

impl CghEngine for OnGpu {
    fn settings(&self) -> EngineSettings {
        self.settings
    }

    fn compute(
        &mut self,
        geometry: &HologramGeometry,
        waves: &[Wave<'_>],
        fields: &mut [Vec<Complex32>],
    ) -> Result<CghStats, CghError> {
        let s = self.settings;
        let (cgh, wrp) = (&mut self.cgh, &mut self.wrp);
        if s.method == Method::Wrp {
            return per_wave(geometry, waves, fields, |w, field| {
                let params = WrpParams {
                    wrp_distance_m: s.wrp_distance_m,
                    zone: s.zone,
                    ..WrpParams::default()
                };
                wrp.compute(cgh, w.points, geometry, w.wavelength_m, &params, field)
                    .map_err(GpuError::into_cgh)
            });
        }
        if fields.len() != waves.len() {
            return Err(CghError::BufferSize {
                expected: waves.len(),
                actual: fields.len(),
            });
        }
        // Every wavelength in one dispatch, each read into the caller's buffer (kept at its
        // size: no allocation once warm).
        let g = cgh
            .compute_waves(&[waves], geometry, s.zone)
            .map_err(GpuError::into_cgh)?;
        for (b, field) in fields.iter_mut().enumerate() {
            cgh.read_field(b, field).map_err(GpuError::into_cgh)?;
        }
        Ok(g.cgh)
    }
}
