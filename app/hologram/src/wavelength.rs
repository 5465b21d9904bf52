//! One wavelength's hologram: field, encoding, files, reconstruction; the buffers reused
//! across wavelengths.

use crate::compute::compute;
use crate::report::reference_wave;
use crate::{HologramError, Job, Prepared, field_path, nm, step};
use holorig_cgh::npy::write_npy_complex64;
use holorig_cgh::{
    AmplitudeLut, CghEngine, CghPoint, Complex32, Display, Encoding, PhaseLut, Reconstructor,
    ReferenceWave, displayed_field, encode_amplitude, encode_double_phase, encode_phase_only,
};
use holorig_core::color::channel_of;
use holorig_core::image_io::{tone_map, write_gray8};
use std::fmt::Write as _;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::Instant;

/// Buffers and engines shared by the wavelengths.
pub(crate) struct Work {
    phase_lut: PhaseLut,
    amp_lut: AmplitudeLut,
    reference: ReferenceWave,
    engine: Box<dyn CghEngine>,
    recon: Reconstructor,
    recon_depth_m: f64,
    field: Vec<Complex32>,
    scratch: Vec<Complex32>,
    levels: Vec<u8>,
    lit: Vec<Complex32>,
    intensity: Vec<f32>,
    grey: Vec<u8>,
    rgb: Vec<u8>,
    points: Vec<CghPoint>,
}

impl Work {
    pub(crate) fn new(job: &Job, recon_depth_m: f64) -> Result<Self, HologramError> {
        let n = job.geometry.pixels();
        Ok(Self {
            phase_lut: PhaseLut::linear(),
            amp_lut: AmplitudeLut::linear(),
            reference: reference_wave(job),
            engine: crate::compute::engine(job)?,
            recon: Reconstructor::new(&job.geometry, 1),
            recon_depth_m,
            field: vec![Complex32::new(0.0, 0.0); n],
            scratch: Vec::new(),
            levels: vec![0; n],
            lit: Vec::new(),
            intensity: Vec::new(),
            grey: Vec::new(),
            rgb: vec![0; 3 * n],
            points: Vec::new(),
        })
    }

    /// The hologram of wavelength number `k`, `lambda` metres: its files written, its
    /// reconstruction added to the colour picture; returns its report lines.
    pub(crate) fn one(
        &mut self,
        job: &Job,
        prepared: &Prepared,
        k: usize,
        lambda: f64,
        progress: &indicatif::ProgressBar,
    ) -> Result<String, HologramError> {
        let ch = channel_of(lambda);
        prepared.channel_points(ch, &mut self.points);
        let dark = prepared.points.len() - self.points.len();
        let done = compute(
            job,
            self.engine.as_mut(),
            &self.points,
            lambda,
            progress,
            &mut self.field,
            &mut self.scratch,
        )?;
        let t_enc = Instant::now();
        self.encode(job, lambda)?;
        let enc_s = t_enc.elapsed().as_secs_f64();
        let g = &job.geometry;
        let holo_name = format!("hologram_{}nm.png", nm(lambda));
        write_gray8(&job.out.join(&holo_name), g.width, g.height, &self.levels)?;
        let field_file = self.write_field(job, lambda)?;
        self.light(job, lambda)?;
        let mut lines = String::new();
        if k == 0 && job.focal_stack > 0 {
            lines.push_str(&self.focal_stack(job, prepared, lambda)?);
        }
        step(
            self.recon
                .intensity(&self.lit, lambda, self.recon_depth_m, &mut self.intensity),
            "reconstructing",
        )?;
        tone_map(&self.intensity, 0.999, &mut self.grey);
        for (px, &g) in self.rgb.chunks_exact_mut(3).zip(&self.grey) {
            px[ch] = px[ch].max(g);
        }
        let rate = if done.seconds > 0.0 {
            done.stats.point_pixels as f64 / done.seconds
        } else {
            0.0
        };
        let channel = ["red", "green", "blue"][ch];
        let _ = write!(
            lines,
            "wavelength {} nm ({channel}): points {} (dark {dark}, outside zone {}), \
             point-pixels {}, CGH {:.1} ms ({rate:.3e} point-pixels/s), encode {:.1} ms, {holo_name}",
            nm(lambda),
            self.points.len(),
            done.stats.skipped_outside,
            done.stats.point_pixels,
            1e3 * done.seconds,
            1e3 * enc_s
        );
        if let Some(p) = &field_file {
            let _ = write!(lines, ", field {}", p.display());
        }
        let _ = writeln!(lines);
        if let Some((e, fast_s)) = done.fast_check {
            let _ = writeln!(
                lines,
                "wavelength {} nm: fast path {:.1} ms, relative L2 error against the reference: {e:.3e}",
                nm(lambda),
                1e3 * fast_s
            );
        }
        Ok(lines)
    }

    fn encode(&mut self, job: &Job, lambda: f64) -> Result<(), HologramError> {
        let (f, g, l) = (&self.field, &job.geometry, &mut self.levels);
        step(
            match job.encoding {
                Encoding::Phase => encode_phase_only(f, &self.phase_lut, l),
                Encoding::Amplitude => {
                    encode_amplitude(f, &self.reference, g, lambda, &self.amp_lut, l)
                }
                Encoding::DoublePhase => encode_double_phase(f, g, &self.phase_lut, l),
            },
            "encoding",
        )
    }

    /// The SLM's field, not the ideal one, as a viewer is lit by it.
    fn light(&mut self, job: &Job, lambda: f64) -> Result<(), HologramError> {
        let display = Display {
            encoding: job.encoding,
            phase_lut: &self.phase_lut,
            amplitude_lut: &self.amp_lut,
            reference: &self.reference,
        };
        step(
            displayed_field(
                &self.levels,
                &display,
                &job.geometry,
                lambda,
                &mut self.scratch,
                &mut self.lit,
            ),
            "lighting",
        )
    }

    fn write_field(&self, job: &Job, lambda: f64) -> Result<Option<PathBuf>, HologramError> {
        let Some(base) = &job.field else {
            return Ok(None);
        };
        let path = field_path(base, lambda, job.wavelengths_m.len() > 1);
        let g = &job.geometry;
        let written = std::fs::File::create(&path).and_then(|file| {
            write_npy_complex64(
                BufWriter::new(file),
                g.height as usize,
                g.width as usize,
                &self.field,
            )
        });
        match written {
            Ok(()) => Ok(Some(path)),
            Err(source) => Err(HologramError::Write { path, source }),
        }
    }

    /// A focal stack over the depth range of the recorded points, written as PNGs.
    fn focal_stack(
        &mut self,
        job: &Job,
        prepared: &Prepared,
        lambda: f64,
    ) -> Result<String, HologramError> {
        let (lo, hi) = prepared
            .points
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), r| {
                (a.min(r.z_m), b.max(r.z_m))
            });
        let (lo, hi) = if lo.is_finite() {
            (lo, hi)
        } else {
            (job.distance_m, job.distance_m)
        };
        let n = job.focal_stack;
        let planes: Vec<f64> = (0..n)
            .map(|i| match n {
                1 => 0.5 * (lo + hi),
                _ => lo + (hi - lo) * i as f64 / (n - 1) as f64,
            })
            .filter(|z| *z > 0.0)
            .collect();
        let mut stack = Vec::new();
        step(
            self.recon
                .focal_stack(&self.lit, lambda, &planes, &mut stack),
            "focal stack",
        )?;
        let g = &job.geometry;
        for (i, (img, z)) in stack.iter().zip(&planes).enumerate() {
            tone_map(img, 0.999, &mut self.grey);
            let name = format!("focal_{i:02}_{:.0}um.png", z * 1e6);
            write_gray8(&job.out.join(&name), g.width, g.height, &self.grey)?;
        }
        Ok(format!(
            "focal stack: {} planes from {lo:.6} m to {hi:.6} m (focal_*.png)\n",
            planes.len()
        ))
    }

    /// The colour reconstruction (grey for one wavelength, rather than one channel).
    pub(crate) fn finish(mut self, job: &Job) -> Vec<u8> {
        if let [only] = job.wavelengths_m[..] {
            let ch = channel_of(only);
            for px in self.rgb.chunks_exact_mut(3) {
                let v = px[ch];
                px.fill(v);
            }
        }
        self.rgb
    }
}
