//! `holorig cgh`: the options of the hologram of a PLY point cloud; the work is
//! `holorig_hologram::run` (its documentation lists the files written).

use crate::args::{named, resolution};
use anyhow::Result;
use holorig_cgh::{Cull, Encoding, HologramGeometry, Method, Zone};
use holorig_hologram::Job;
use std::path::PathBuf;

/// Arguments of `holorig cgh`.
#[derive(clap::Args, Debug)]
pub struct CghArgs {
    /// The point cloud (PLY: x y z, optional red green blue and nx ny nz), metres.
    pub input: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Field computation: reference (the f64 direct sum, slow; the report quotes the fast
    /// path's error against it), fast (the live pipeline's separable f32 Fresnel CGH), gemm
    /// (the same as tiled complex matrix products), wrp (wavefront recording plane, knob
    /// --wrp-distance), layers (layer-based angular spectrum, knob --layers).
    #[arg(long, default_value = "fast", value_parser = named::<Method>(Method::NAMES))]
    pub method: Method,
    /// Point zones: nyquist (only each point's alias-free zone) or full (every pixel, the
    /// paper's literal sum).
    #[arg(long, default_value = "nyquist", value_parser = named::<Zone>(Zone::NAMES))]
    pub zone: Zone,
    /// WRP method: distance of the recording plane in front of the nearest point, metres.
    #[arg(long, default_value_t = 2e-3)]
    pub wrp_distance: f64,
    /// Layers method: number of depth layers.
    #[arg(long, default_value_t = 32)]
    pub layers: usize,
    /// Culling: none, backface (normals with n_z >= 0), occlusion (points hidden behind nearer
    /// ones) or all.
    #[arg(long, default_value = "backface", value_parser = named::<Cull>(Cull::NAMES))]
    pub cull: Cull,
    /// Hologram size, WIDTHxHEIGHT pixels.
    #[arg(long, default_value = "1920x1080", value_parser = resolution)]
    pub resolution: (u32, u32),
    /// Pixel pitch, metres.
    #[arg(long, default_value_t = 8e-6)]
    pub pitch: f64,
    /// Wavelength, metres; repeat the option (or give a comma list) for one hologram each.
    #[arg(long = "wavelength", value_delimiter = ',', default_values_t = [638e-9, 520e-9, 450e-9])]
    pub wavelengths: Vec<f64>,
    /// Scale S applied to the cloud's coordinates.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    pub scale: f64,
    /// Distance D added to z after scaling, metres.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub distance: f64,
    /// Also write the complex field as NumPy complex64 (H, W) here (per wavelength
    /// `<stem>_<nm>nm.npy` when there are several).
    #[arg(long)]
    pub field: Option<PathBuf>,
    /// SLM encoding: phase (arg of the field), amplitude (against a plane reference wave) or
    /// double-phase (two phases per sample on a checkerboard).
    #[arg(long, default_value = "phase", value_parser = named::<Encoding>(Encoding::NAMES))]
    pub encoding: Encoding,
    /// Tilt of the amplitude encoding's plane reference wave, degrees, "AX,AY" (0,0: on axis).
    #[arg(long, default_value = "0,0", value_parser = parse_tilt, allow_hyphen_values = true)]
    pub reference_tilt: (f64, f64),
    /// Occlusion z-buffer cell, in hologram pixels.
    #[arg(long, default_value_t = 4.0)]
    pub cull_cell: f64,
    /// Occlusion depth tolerance, metres (default: two cells).
    #[arg(long)]
    pub cull_tolerance: Option<f64>,
    /// Also write a focal stack of this many reconstructions (first wavelength) spanning the
    /// recorded points' depth range: focal_<i>_<depth_um>um.png.
    #[arg(long, default_value_t = 0)]
    pub focal_stack: usize,
}

/// "AX,AY" degrees to radians.
fn parse_tilt(s: &str) -> Result<(f64, f64), String> {
    let bad = || format!("bad reference tilt {s:?}: expected AX,AY in degrees, e.g. 1.5,0");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let a: f64 = a.trim().parse().map_err(|_| bad())?;
    let b: f64 = b.trim().parse().map_err(|_| bad())?;
    if !(a.is_finite() && b.is_finite() && a.abs() < 90.0 && b.abs() < 90.0) {
        return Err(bad());
    }
    Ok((a.to_radians(), b.to_radians()))
}

impl CghArgs {
    fn job(&self) -> Job {
        Job {
            input: self.input.clone(),
            out: self.out.clone(),
            method: self.method,
            zone: self.zone,
            wrp_distance_m: self.wrp_distance,
            layers: self.layers,
            cull: self.cull,
            geometry: HologramGeometry {
                width: self.resolution.0,
                height: self.resolution.1,
                pitch_m: self.pitch,
            },
            wavelengths_m: self.wavelengths.clone(),
            scale: self.scale,
            distance_m: self.distance,
            field: self.field.clone(),
            encoding: self.encoding,
            reference_tilt_rad: self.reference_tilt,
            cull_cell_px: self.cull_cell,
            cull_tolerance_m: self.cull_tolerance,
            focal_stack: self.focal_stack,
        }
    }
}

/// Runs `holorig cgh`.
pub fn run(args: &CghArgs) -> Result<()> {
    let job = args.job();
    let progress = holorig_rig::report::progress_bar(
        job.wavelengths_m.len() as u64,
        "holorig cgh: wavelengths",
    );
    let report = holorig_hologram::run(&job, &progress);
    progress.finish_and_clear();
    print!("{}", report?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tilt_strings() {
        let (a, b) = parse_tilt("1.5,-2").expect("valid");
        assert!((a - 1.5f64.to_radians()).abs() < 1e-15 && (b + 2f64.to_radians()).abs() < 1e-15);
        for bad in ["", "1", "1,x", "90,0", "nan,0"] {
            assert!(parse_tilt(bad).is_err(), "{bad:?}");
        }
    }
}
