//! One interface to every way of computing a hologram: a [`CghEngine`] takes one viewer's
//! points per wavelength and writes its fields into the caller's (pooled) buffers, saying what
//! it evaluated and what it skipped. The CPU engines are here ([`cpu_engine`]); the GPU one is
//! holorig-cgh-gpu's.

use crate::{
    AutoChoice, AutoEngine, CghError, CghPoint, CghStats, Complex32, FresnelCgh, HologramGeometry,
    LayerCgh, LayerParams, Method, Model, ReferenceCgh, WrpCgh, WrpParams, Zone,
};

/// One wavelength of a viewer's hologram: its points (amplitudes for this wavelength's colour)
/// in the hologram frame, metres.
#[derive(Clone, Copy, Debug)]
pub struct Wave<'a> {
    /// Wavelength, metres.
    pub wavelength_m: f64,
    /// The points.
    pub points: &'a [CghPoint],
}

/// How a hologram is computed: the method and its knobs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EngineSettings {
    /// The method.
    pub method: Method,
    /// Point zones (WRP takes only [`Zone::Nyquist`]).
    pub zone: Zone,
    /// WRP: distance of the recording plane in front of the nearest point, metres, > 0.
    pub wrp_distance_m: f64,
    /// Layers: depth planes, 1 to [`crate::MAX_LAYERS`].
    pub layers: usize,
    /// Auto: the least PSNR, dB, of a hologram's reconstruction against the exact field's
    /// (finite, > 0).
    pub min_psnr_db: f64,
    /// Auto: seconds between measurement rounds (finite, > 0).
    pub auto_refresh_s: f64,
}

impl Default for EngineSettings {
    fn default() -> Self {
        Self {
            method: Method::Fast,
            zone: Zone::Nyquist,
            wrp_distance_m: WrpParams::default().wrp_distance_m,
            layers: LayerParams::default().layers,
            min_psnr_db: crate::auto::DEFAULT_MIN_PSNR_DB,
            auto_refresh_s: crate::auto::DEFAULT_REFRESH_S,
        }
    }
}

impl EngineSettings {
    /// Refuses what no engine computes: WRP with the full zone, a WRP distance that is not a
    /// positive number of metres, a layer count out of range, a method this build lacks, an
    /// auto budget or refresh that is not a positive number.
    pub fn validate(&self) -> Result<(), CghError> {
        if !self.method.built() {
            return Err(CghError::NotBuilt {
                method: self.method.name(),
            });
        }
        match self.method {
            Method::Wrp if self.zone != Zone::Nyquist => Err(CghError::UnsupportedZone {
                method: "wrp",
                zone: self.zone,
            }),
            Method::Wrp if !(self.wrp_distance_m.is_finite() && self.wrp_distance_m > 0.0) => {
                Err(CghError::InvalidParameter {
                    name: "wrp_distance_m",
                    value: self.wrp_distance_m,
                })
            }
            Method::Layers if !(1..=crate::MAX_LAYERS).contains(&self.layers) => {
                Err(CghError::InvalidParameter {
                    name: "layers",
                    value: self.layers as f64,
                })
            }
            Method::Auto if !(self.min_psnr_db.is_finite() && self.min_psnr_db > 0.0) => {
                Err(CghError::InvalidParameter {
                    name: "min_psnr_db",
                    value: self.min_psnr_db,
                })
            }
            Method::Auto if !(self.auto_refresh_s.is_finite() && self.auto_refresh_s > 0.0) => {
                Err(CghError::InvalidParameter {
                    name: "auto_refresh_s",
                    value: self.auto_refresh_s,
                })
            }
            _ => Ok(()),
        }
    }
}

impl std::fmt::Display for EngineSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({} zone", self.method, self.zone)?;
        match self.method {
            Method::Wrp => write!(f, ", WRP {:.2} mm)", self.wrp_distance_m * 1e3),
            Method::Layers => write!(f, ", {} layers)", self.layers),
            Method::Auto => write!(f, ", at least {:.1} dB)", self.min_psnr_db),
            _ => f.write_str(")"),
        }
    }
}

/// Computes a viewer's fields. Implementations keep their working buffers between calls, so
/// that a warm call on the same geometry and no more points allocates nothing.
pub trait CghEngine: Send {
    /// What this engine computes.
    fn settings(&self) -> EngineSettings;

    /// The field of each wave into `fields[k]` (`geometry.pixels()` values each, row-major,
    /// overwritten); returns the points given, those skipped (zone off the hologram) and the
    /// point-pixel pairs evaluated, summed over waves. On an error nothing is promised about
    /// `fields`.
    fn compute(
        &mut self,
        geometry: &HologramGeometry,
        waves: &[Wave<'_>],
        fields: &mut [Vec<Complex32>],
    ) -> Result<CghStats, CghError>;

    /// What an engine that chooses its method ([`Method::Auto`]) computes with now; `None` for
    /// the others.
    fn choice(&self) -> Option<AutoChoice> {
        None
    }
}

/// A viewer's hologram computed, phase-encoded and shown on one device: a GPU whose window is
/// the viewer's SLM. Neither the field nor the levels come back to host memory, so the SLM's
/// frame exists only there (file outputs and the preview need a [`CghEngine`] instead).
pub trait DeviceDisplay: Send {
    /// What it computes (the method it runs, its zone).
    fn settings(&self) -> EngineSettings;

    /// Computes the field of each wave, encodes it with that wavelength's LUT and shows the
    /// planes on the SLM (in turn when colour-sequential); returns the points given, those
    /// skipped (zone off the hologram) and the point-pixel pairs evaluated, summed over waves.
    /// The waves are the SLM's wavelengths, in its order.
    fn show(
        &mut self,
        geometry: &HologramGeometry,
        waves: &[Wave<'_>],
    ) -> Result<CghStats, CghError>;

    /// Where it computes and shows, for the user ("GPU NAME, window NAME").
    fn describe(&self) -> String;
}

/// Adds `s` to `total`.
fn add(total: &mut CghStats, s: CghStats) {
    total.points += s.points;
    total.skipped_outside += s.skipped_outside;
    total.point_pixels += s.point_pixels;
}

/// Runs `one` per wave, each into its own field (resized to the geometry), checking that there
/// is one field per wave; returns the statistics summed. The loop every engine computing one
/// wave at a time shares.
pub fn per_wave(
    geometry: &HologramGeometry,
    waves: &[Wave<'_>],
    fields: &mut [Vec<Complex32>],
    mut one: impl FnMut(&Wave<'_>, &mut Vec<Complex32>) -> Result<CghStats, CghError>,
) -> Result<CghStats, CghError> {
    if fields.len() != waves.len() {
        return Err(CghError::BufferSize {
            expected: waves.len(),
            actual: fields.len(),
        });
    }
    let mut total = CghStats::default();
    for (wave, field) in waves.iter().zip(fields.iter_mut()) {
        field.resize(geometry.pixels(), Complex32::new(0.0, 0.0));
        add(&mut total, one(wave, field)?);
    }
    Ok(total)
}

/// A CPU method's kernel, with its buffers.
enum Kernel {
    /// The separable f32 Fresnel kernel.
    Fast(FresnelCgh),
    /// The same field as tiled complex matrix products.
    #[cfg(feature = "gemm")]
    Gemm(crate::GemmCgh),
    /// Wavefront recording plane.
    Wrp(Box<WrpCgh>),
    /// Layer-based angular spectrum.
    Layers(LayerCgh),
    /// The f64 direct sum, rounded to f32.
    Reference(ReferenceCgh),
}

/// An engine on the CPU: one kernel, its settings.
struct Cpu {
    settings: EngineSettings,
    kernel: Kernel,
}

impl CghEngine for Cpu {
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
        let wrp = WrpParams {
            wrp_distance_m: s.wrp_distance_m,
            zone: s.zone,
            ..WrpParams::default()
        };
        let layers = LayerParams {
            layers: s.layers,
            zone: s.zone,
            ..LayerParams::default()
        };
        let kernel = &mut self.kernel;
        per_wave(geometry, waves, fields, |w, f| {
            let (p, l) = (w.points, w.wavelength_m);
            match kernel {
                Kernel::Fast(k) => k.compute(p, geometry, l, s.zone, f),
                #[cfg(feature = "gemm")]
                Kernel::Gemm(k) => k.compute(p, geometry, l, s.zone, f),
                Kernel::Wrp(k) => k.compute(p, geometry, l, &wrp, f),
                Kernel::Layers(k) => k.compute(p, geometry, l, &layers, f),
                Kernel::Reference(k) => k.compute(p, geometry, l, Model::Fresnel, s.zone, f),
            }
        })
    }
}

/// The CPU engine `settings` describe; refused: what [`EngineSettings::validate`] refuses.
pub fn cpu_engine(settings: &EngineSettings) -> Result<Box<dyn CghEngine>, CghError> {
    settings.validate()?;
    let kernel = match settings.method {
        Method::Fast => Kernel::Fast(FresnelCgh::new()),
        #[cfg(feature = "gemm")]
        Method::Gemm => Kernel::Gemm(crate::GemmCgh::default()),
        #[cfg(not(feature = "gemm"))]
        Method::Gemm => return Err(CghError::NotBuilt { method: "gemm" }),
        Method::Wrp => Kernel::Wrp(Box::new(WrpCgh::new())),
        Method::Layers => Kernel::Layers(LayerCgh::new()),
        Method::Reference => Kernel::Reference(ReferenceCgh::new()),
        Method::Auto => {
            return Ok(Box::new(AutoEngine::new(settings, Box::new(CpuEngines))?));
        }
    };
    Ok(Box::new(Cpu {
        settings: *settings,
        kernel,
    }))
}

/// Makes engines: the pipeline asks it for one per viewer, so that where the engines run (the
/// CPU, a GPU) is chosen by whoever assembles the pipeline.
pub trait EngineFactory: Send + Sync + std::fmt::Debug {
    /// An engine computing what `settings` describe.
    fn engine(&self, settings: &EngineSettings) -> Result<Box<dyn CghEngine>, CghError>;

    /// Where the engines run, for reports (e.g. `CPU`, or the GPU adapter's name).
    fn device(&self) -> String;
}

/// The CPU engines ([`cpu_engine`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuEngines;

impl EngineFactory for CpuEngines {
    fn engine(&self, settings: &EngineSettings) -> Result<Box<dyn CghEngine>, CghError> {
        cpu_engine(settings)
    }

    fn device(&self) -> String {
        "CPU".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points() -> Vec<CghPoint> {
        (0..20)
            .map(|k| CghPoint {
                x_m: 1e-5 * f64::from(k) - 1e-4,
                y_m: 5e-6 * f64::from(k % 7),
                z_m: 0.02 + 1e-4 * f64::from(k % 5),
                amplitude: 1.0,
            })
            .collect()
    }

    #[test]
    fn every_cpu_engine_fills_its_fields_and_counts_its_work() {
        let g = HologramGeometry {
            width: 64,
            height: 48,
            pitch_m: 8e-6,
        };
        let pts = points();
        let waves = [
            Wave {
                wavelength_m: 638e-9,
                points: &pts,
            },
            Wave {
                wavelength_m: 450e-9,
                points: &pts[..10],
            },
        ];
        for method in Method::ALL.iter().copied().filter(|m| m.built()) {
            let settings = EngineSettings {
                method,
                ..EngineSettings::default()
            };
            let mut e = CpuEngines.engine(&settings).expect("engine");
            assert_eq!(e.settings(), settings);
            let mut fields = vec![Vec::new(), Vec::new()];
            let s = e.compute(&g, &waves, &mut fields).expect("compute");
            assert_eq!(s.points, 30, "{method}");
            assert!(s.point_pixels > 0, "{method}");
            for f in &fields {
                assert_eq!(f.len(), g.pixels());
                assert!(f.iter().any(|c| c.norm() > 0.0), "{method}: a dark field");
                assert!(f.iter().all(|c| c.re.is_finite() && c.im.is_finite()));
            }
            // A wave without a field to write into is refused.
            assert!(e.compute(&g, &waves, &mut fields[..1]).is_err());
        }
    }

    #[test]
    fn the_fast_engine_matches_the_reference_sum_to_f32_rounding() {
        let g = HologramGeometry {
            width: 96,
            height: 64,
            pitch_m: 8e-6,
        };
        let pts = points();
        let waves = [Wave {
            wavelength_m: 520e-9,
            points: &pts,
        }];
        let field = |method| {
            let settings = EngineSettings {
                method,
                ..EngineSettings::default()
            };
            let mut fields = vec![Vec::new()];
            cpu_engine(&settings)
                .and_then(|mut e| e.compute(&g, &waves, &mut fields))
                .expect("compute");
            fields.remove(0)
        };
        let (fast, exact) = (field(Method::Fast), field(Method::Reference));
        let (num, den) = fast
            .iter()
            .zip(&exact)
            .fold((0.0f64, 0.0f64), |(n, d), (a, b)| {
                (
                    n + f64::from((a - b).norm_sqr()),
                    d + f64::from(b.norm_sqr()),
                )
            });
        let rel = (num / den).sqrt();
        // Two code paths (f32 separable kernel, f64 direct sum): close, not identical.
        assert!(rel > 0.0 && rel < 1e-4, "relative L2 {rel:e}");
    }

    #[test]
    fn settings_out_of_range_are_refused() {
        let wrp_full = EngineSettings {
            method: Method::Wrp,
            zone: Zone::Full,
            ..EngineSettings::default()
        };
        assert!(matches!(
            cpu_engine(&wrp_full).err(),
            Some(CghError::UnsupportedZone { .. })
        ));
        let no_layers = EngineSettings {
            method: Method::Layers,
            layers: 0,
            ..EngineSettings::default()
        };
        assert!(cpu_engine(&no_layers).is_err());
        assert_eq!(
            EngineSettings {
                method: Method::Wrp,
                ..EngineSettings::default()
            }
            .to_string(),
            "wrp (nyquist zone, WRP 2.00 mm)"
        );
    }
}
