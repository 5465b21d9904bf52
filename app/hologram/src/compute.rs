//! The field by the chosen method; with the reference, also the fast path's error against it.

use crate::{HologramError, Job, nm, step};
use holorig_cgh::{
    CghEngine, CghPoint, CghStats, Complex32, EngineSettings, HologramGeometry, Method, Model,
    Wave, cpu_engine, reference_field,
};
use std::time::Instant;

/// Rows per call of the reference sum, so that its progress can be shown.
const REFERENCE_STRIP_ROWS: u32 = 32;

/// What one field cost.
pub(crate) struct Computed {
    /// Points and point-pixel pairs (for the reference: those the fast path evaluates over the
    /// same zones).
    pub stats: CghStats,
    /// The method's own time, seconds.
    pub seconds: f64,
    /// With the reference: the fast path's relative L2 error against it, and its time (s).
    pub fast_check: Option<(f64, f64)>,
}

/// The engine `job`'s method runs on (for the reference, the fast kernel its error is
/// quoted for).
pub(crate) fn engine(job: &Job) -> Result<Box<dyn CghEngine>, HologramError> {
    let settings = EngineSettings {
        method: match job.method {
            Method::Reference => Method::Fast,
            m => m,
        },
        zone: job.zone,
        wrp_distance_m: job.wrp_distance_m,
        layers: job.layers,
        ..EngineSettings::default()
    };
    step(cpu_engine(&settings), "choosing the method")
}

/// The field of `points` at `lambda` by `job.method`, into `field`; `engine` is [`engine`]'s.
pub(crate) fn compute(
    job: &Job,
    engine: &mut dyn CghEngine,
    points: &[CghPoint],
    lambda: f64,
    progress: &indicatif::ProgressBar,
    field: &mut Vec<Complex32>,
    scratch: &mut Vec<Complex32>,
) -> Result<Computed, HologramError> {
    if job.method == Method::Reference {
        return reference(job, engine, points, lambda, progress, field, scratch);
    }
    let t = Instant::now();
    let stats = one_wave(job, engine, points, lambda, field, "computing the hologram")?;
    Ok(Computed {
        stats,
        seconds: t.elapsed().as_secs_f64(),
        fast_check: None,
    })
}

/// One wavelength's field through `engine`.
fn one_wave(
    job: &Job,
    engine: &mut dyn CghEngine,
    points: &[CghPoint],
    lambda: f64,
    field: &mut Vec<Complex32>,
    what: &'static str,
) -> Result<CghStats, HologramError> {
    let wave = Wave {
        wavelength_m: lambda,
        points,
    };
    step(
        engine.compute(&job.geometry, &[wave], std::slice::from_mut(field)),
        what,
    )
}

/// The reference field, then the fast path over the same zones: it counts the point-pixels,
/// and its error against the reference (with its time) is worth quoting.
fn reference(
    job: &Job,
    fast_engine: &mut dyn CghEngine,
    points: &[CghPoint],
    lambda: f64,
    progress: &indicatif::ProgressBar,
    field: &mut [Complex32],
    fast: &mut Vec<Complex32>,
) -> Result<Computed, HologramError> {
    let geom = &job.geometry;
    let t = Instant::now();
    step(
        reference_in_strips(points, geom, lambda, job.zone, progress, field),
        "computing the reference hologram",
    )?;
    let seconds = t.elapsed().as_secs_f64();
    let t_fast = Instant::now();
    let stats = one_wave(
        job,
        fast_engine,
        points,
        lambda,
        fast,
        "computing the fast hologram",
    )?;
    let fast_s = t_fast.elapsed().as_secs_f64();
    Ok(Computed {
        stats,
        seconds,
        fast_check: Some((holorig_cgh::relative_l2(fast, field), fast_s)),
    })
}

/// The reference sum in strips of rows, so that progress can be shown. Each strip is a
/// hologram of its own rows with the points shifted to match, which is the same sum.
fn reference_in_strips(
    points: &[CghPoint],
    geom: &HologramGeometry,
    wavelength_m: f64,
    zone: holorig_cgh::Zone,
    progress: &indicatif::ProgressBar,
    out: &mut [Complex32],
) -> Result<(), holorig_cgh::CghError> {
    let (w, h) = (geom.width as usize, geom.height);
    let mut shifted = points.to_vec();
    let mut v0 = 0u32;
    while v0 < h {
        let rows = REFERENCE_STRIP_ROWS.min(h - v0);
        let strip = HologramGeometry {
            height: rows,
            ..*geom
        };
        // Row r of the strip sits at (r - rows/2) p; in the hologram it is at
        // (v0 + r - h/2) p: shift the points by the difference instead.
        let dy = (f64::from(v0) - f64::from(h) / 2.0 + f64::from(rows) / 2.0) * geom.pitch_m;
        for (s, p) in shifted.iter_mut().zip(points) {
            s.y_m = p.y_m - dy;
        }
        let f = reference_field(&shifted, &strip, wavelength_m, Model::Fresnel, zone)?;
        let dst = &mut out[v0 as usize * w..(v0 + rows) as usize * w];
        for (o, c) in dst.iter_mut().zip(&f) {
            *o = Complex32::new(c.re as f32, c.im as f32);
        }
        v0 += rows;
        progress.set_message(format!("{} nm reference, rows {v0}/{h}", nm(wavelength_m)));
    }
    Ok(())
}
