//! The hologram of a PLY point cloud (`holorig cgh`), encoded for an SLM, with its numerical
//! reconstruction and a report.
//!
//! The cloud is taken in metres in the hologram frame (docs/conventions.md: the plane is
//! z = 0, the viewer looks along +z, points at z > 0) after `x, y, z <- S x, S y, S z + D`. Each
//! point's amplitude for a wavelength is the square root of the linear sRGB value of the colour
//! channel that wavelength drives (>= 590 nm red, >= 495 nm green, else blue), times |n_z| of its
//! unit normal when it has one (paper eq. 7). Back-face culling (paper eq. 6) drops points whose
//! normal does not face the plane (n_z >= 0); occlusion culling drops points hidden behind
//! nearer ones (a splatted z-buffer, [`OcclusionCull`]).
//!
//! Files written to [`Job::out`]: `hologram_<nm>nm.png` per wavelength (the 8-bit SLM image),
//! `reconstruction.png` (the encoded holograms propagated back to the recorded points' mean
//! depth, |U|^2 tone-mapped, one colour channel per wavelength, grey for a single wavelength;
//! a double-phase hologram through the low-pass its display's Fourier filter provides, an
//! amplitude one lit by its reference wave with its zero order blocked), `report.txt`. With
//! [`Job::field`] the unencoded complex field goes to that path as NumPy complex64, shape
//! (height, width), row-major; with several wavelengths one file per wavelength,
//! `<stem>_<nm>nm.npy` beside it.

mod compute;
mod prepare;
mod report;
mod wavelength;

use holorig_cgh::{Cull, Encoding, HologramGeometry, Method, OcclusionCull, Zone};
use holorig_core::image_io::write_rgb8;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub use prepare::Prepared;

/// Why the hologram could not be made. Nothing already written is removed.
#[derive(Debug, thiserror::Error)]
pub enum HologramError {
    /// A setting is out of range (named as the command line names it).
    #[error("{0}")]
    Setting(String),
    /// A point of the cloud is unusable after the transform.
    #[error("point {index}: {message}")]
    Point {
        /// Its index in the file.
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// The cloud could not be read.
    #[error("reading {path}: {source}")]
    Ply {
        /// The file.
        path: PathBuf,
        /// Why.
        source: holorig_core::ply::PlyError,
    },
    /// A file could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file or directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A picture could not be written.
    #[error(transparent)]
    Image(#[from] holorig_core::image_io::ImageError),
    /// A CGH step failed: which, and why.
    #[error("{step}: {source}")]
    Cgh {
        /// The step.
        step: &'static str,
        /// Why.
        source: holorig_cgh::CghError,
    },
}

/// Names the CGH step a failure came from.
pub(crate) fn step<T>(
    r: Result<T, holorig_cgh::CghError>,
    step: &'static str,
) -> Result<T, HologramError> {
    r.map_err(|source| HologramError::Cgh { step, source })
}

/// What to compute and where to write it.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    /// The point cloud (PLY: x y z, optional red green blue and nx ny nz), metres.
    pub input: PathBuf,
    /// Output directory (created if missing).
    pub out: PathBuf,
    /// Field computation.
    pub method: Method,
    /// Point zones.
    pub zone: Zone,
    /// WRP: distance of the recording plane in front of the nearest point, metres.
    pub wrp_distance_m: f64,
    /// Layers: number of depth layers.
    pub layers: usize,
    /// Culling rules.
    pub cull: Cull,
    /// The hologram's grid.
    pub geometry: HologramGeometry,
    /// Wavelengths, metres: one hologram each.
    pub wavelengths_m: Vec<f64>,
    /// Scale S applied to the cloud's coordinates.
    pub scale: f64,
    /// Distance D added to z after scaling, metres.
    pub distance_m: f64,
    /// Also write the complex field as NumPy complex64 (H, W) here.
    pub field: Option<PathBuf>,
    /// SLM encoding.
    pub encoding: Encoding,
    /// Tilt of the amplitude encoding's plane reference wave about y and x, radians ((0, 0):
    /// on axis).
    pub reference_tilt_rad: (f64, f64),
    /// Occlusion z-buffer cell, hologram pixels.
    pub cull_cell_px: f64,
    /// Occlusion depth tolerance, metres (`None`: two cells).
    pub cull_tolerance_m: Option<f64>,
    /// Also write a focal stack of this many reconstructions (first wavelength) over the
    /// recorded points' depth range: `focal_<i>_<depth_um>um.png`.
    pub focal_stack: usize,
}

impl Job {
    /// The defaults of `holorig cgh` for `input` and `out`: the fast method, Nyquist zones,
    /// back-face culling, 1920x1080 at 8 um, 638/520/450 nm, phase encoding.
    pub fn new(input: impl Into<PathBuf>, out: impl Into<PathBuf>) -> Self {
        Self {
            input: input.into(),
            out: out.into(),
            method: Method::Fast,
            zone: Zone::Nyquist,
            wrp_distance_m: 2e-3,
            layers: 32,
            cull: Cull::Backface,
            geometry: HologramGeometry {
                width: 1920,
                height: 1080,
                pitch_m: 8e-6,
            },
            wavelengths_m: vec![638e-9, 520e-9, 450e-9],
            scale: 1.0,
            distance_m: 0.0,
            field: None,
            encoding: Encoding::Phase,
            reference_tilt_rad: (0.0, 0.0),
            cull_cell_px: 4.0,
            cull_tolerance_m: None,
            focal_stack: 0,
        }
    }

    /// The occlusion cull these settings describe.
    pub fn occlusion(&self) -> OcclusionCull {
        let mut o = OcclusionCull::for_pitch(self.geometry.pitch_m, self.cull_cell_px);
        if let Some(t) = self.cull_tolerance_m {
            o.depth_tolerance_m = t;
        }
        o
    }

    /// Refuses settings out of range, naming the option.
    pub fn check(&self) -> Result<(), HologramError> {
        let bad = |m: String| Err(HologramError::Setting(m));
        let g = &self.geometry;
        if !(g.pitch_m.is_finite() && g.pitch_m > 0.0) {
            return bad(format!(
                "--pitch {} is not a positive number of metres",
                g.pitch_m
            ));
        }
        if g.width == 0 || g.height == 0 || g.pixels() > 1 << 28 {
            return bad(format!(
                "--resolution {}x{} is not a hologram this command makes (1 to 2^28 pixels)",
                g.width, g.height
            ));
        }
        if self.wavelengths_m.is_empty() {
            return bad("no --wavelength given".into());
        }
        for (i, &l) in self.wavelengths_m.iter().enumerate() {
            if !(l.is_finite() && l > 0.0 && l < 1e-5) {
                return bad(format!(
                    "--wavelength {l} is not a wavelength in metres (e.g. 532e-9)"
                ));
            }
            if self.wavelengths_m[..i].iter().any(|&m| nm(m) == nm(l)) {
                return bad(format!("--wavelength {} nm given twice", nm(l)));
            }
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return bad(format!("--scale {} must be a positive number", self.scale));
        }
        if !self.distance_m.is_finite() {
            return bad(format!("--distance {} is not a number", self.distance_m));
        }
        if !(self.cull_cell_px.is_finite() && self.cull_cell_px > 0.0) {
            return bad(format!(
                "--cull-cell {} must be a positive number of pixels",
                self.cull_cell_px
            ));
        }
        if let Some(t) = self.cull_tolerance_m
            && !(t.is_finite() && t >= 0.0)
        {
            return bad(format!(
                "--cull-tolerance {t} must be a non-negative number of metres"
            ));
        }
        let (ax, ay) = self.reference_tilt_rad;
        let right = std::f64::consts::FRAC_PI_2;
        if !(ax.is_finite() && ay.is_finite() && ax.abs() < right && ay.abs() < right) {
            return bad("--reference-tilt must be under 90 degrees on both axes".into());
        }
        Ok(())
    }
}

/// Wavelength in whole nanometres, for file names.
pub fn nm(wavelength_m: f64) -> u64 {
    (wavelength_m * 1e9).round() as u64
}

/// The field file for one wavelength: `base` itself for one, `<stem>_<nm>nm.npy` beside it
/// for several.
pub fn field_path(base: &Path, wavelength_m: f64, several: bool) -> PathBuf {
    if !several {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map_or_else(|| "field".into(), |s| s.to_string_lossy().into_owned());
    base.with_file_name(format!("{stem}_{}nm.npy", nm(wavelength_m)))
}

/// Makes the hologram `job` describes, writes its files and returns the report (also in
/// `report.txt`). `progress` is advanced once per wavelength and carries the reference's rows.
pub fn run(job: &Job, progress: &indicatif::ProgressBar) -> Result<String, HologramError> {
    let t0 = Instant::now();
    job.check()?;
    let prepared = prepare::prepare(job)?;
    std::fs::create_dir_all(&job.out).map_err(|source| HologramError::Write {
        path: job.out.clone(),
        source,
    })?;
    let mean_depth = prepared.mean_depth_m();
    // With no point there is nothing to focus on; the transform's distance is as good as any.
    let recon_depth = mean_depth.unwrap_or(job.distance_m);
    let mut report = report::header(job, &prepared, mean_depth);
    let mut work = wavelength::Work::new(job, recon_depth)?;
    for (k, &lambda) in job.wavelengths_m.iter().enumerate() {
        let line = work.one(job, &prepared, k, lambda, progress)?;
        report.push_str(&line);
        progress.set_message("");
        progress.inc(1);
    }
    let rgb = work.finish(job);
    let g = &job.geometry;
    write_rgb8(&job.out.join("reconstruction.png"), g.width, g.height, &rgb)?;
    report.push_str(&format!(
        "reconstruction: reconstruction.png at {recon_depth:.6} m\ntime: {:.3} s\n",
        t0.elapsed().as_secs_f64()
    ));
    let report_path = job.out.join("report.txt");
    std::fs::write(&report_path, &report).map_err(|source| HologramError::Write {
        path: report_path,
        source,
    })?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_paths() {
        let b = Path::new("/tmp/out/field.npy");
        assert_eq!(field_path(b, 638e-9, false), b);
        assert_eq!(
            field_path(b, 638e-9, true),
            Path::new("/tmp/out/field_638nm.npy")
        );
    }

    #[test]
    fn settings_out_of_range_are_named() {
        let mut j = Job::new("a.ply", "out");
        assert!(j.check().is_ok());
        j.wavelengths_m = vec![520e-9, 520.2e-9];
        assert_eq!(
            j.check().unwrap_err().to_string(),
            "--wavelength 520 nm given twice"
        );
        let mut j = Job::new("a.ply", "out");
        j.geometry.pitch_m = 0.0;
        assert!(j.check().unwrap_err().to_string().starts_with("--pitch 0"));
        let mut j = Job::new("a.ply", "out");
        j.cull_tolerance_m = Some(-1.0);
        assert!(
            j.check()
                .unwrap_err()
                .to_string()
                .starts_with("--cull-tolerance -1")
        );
    }
}
