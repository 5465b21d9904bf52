//! The SLM outputs `[[slms]]` describes: null, PNG, raw file or a window on the SLM's monitor,
//! each through its LUTs, with the SLM driver's serial control when it has one.

use crate::assemble::{Prepared, at, viewer_name};
use crate::{Context, Result};
use holorig_cgh::{DeviceDisplay, Encoding, Method};
use holorig_cgh_gpu::Gpu;
use holorig_config::Rig;
use holorig_config::rig::{OutputKind, SlmSpec};
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_display_gpu::GpuHologramDisplay;
use holorig_pipeline::ViewerSink;
use holorig_slm::raw::RawSink;
use holorig_slm::serial::{ControlSwitch, LineControl, LineSettings, SlmControl};
use holorig_slm::window::{ColourSequential, MonitorSelector, WindowConfig, WindowOutput};
use holorig_slm::{FileMode, FileSink, NullOutput};

/// An output that maps every plane through its wavelength's LUT before the inner output gets it
/// (the window applies its LUTs itself, on the GPU). The mapped frame is reused.
struct LutOutput {
    inner: Box<dyn SlmOutput>,
    luts: Vec<[u8; 256]>,
    frame: SlmFrame,
}

impl SlmOutput for LutOutput {
    fn geometry(&self) -> &SlmGeometry {
        self.inner.geometry()
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.frame.clone_from(frame);
        for (plane, lut) in self.frame.planes.iter_mut().zip(&self.luts) {
            for v in plane.iter_mut() {
                *v = lut[*v as usize];
            }
        }
        self.inner.present(&self.frame)
    }
}

/// The SLM geometry of `rig`'s hologram (8-bit levels).
pub fn slm_geometry(rig: &Rig) -> SlmGeometry {
    let h = &rig.hologram;
    SlmGeometry {
        width: h.width,
        height: h.height,
        pixel_pitch_m: h.pitch_m,
        wavelengths_m: h.wavelengths_m.clone(),
        bit_depth: 8,
    }
}

/// The viewers' sinks of `[[slms]]`, in slot order, with one line per slot fed on the GPU for
/// the user. Where `[cgh]` computes on the GPU (`prepared.gpu`) with the fast method, phase
/// encoding and no kept fields, a window SLM gets its levels straight into its texture on that
/// GPU, with no round trip through host memory ([`holorig_display_gpu::GpuHologramDisplay`]),
/// unless `host_frames` (a preview keeps the frames) or a fault drill targets it; every other
/// output is fed host frames, its windows opened on that GPU too (`HOLORIG_GPU_ADAPTER`'s, or the
/// best one, without a GPU CGH).
pub fn slm_sinks(
    rig: &Rig,
    prepared: &Prepared,
    host_frames: bool,
) -> Result<(Vec<ViewerSink>, Vec<String>)> {
    let mut lines = Vec::new();
    let mut sinks = Vec::with_capacity(rig.slms.len());
    for (i, s) in rig.slms.iter().enumerate() {
        // On a split rig this SLM hangs off another host (the slot's holograms are computed
        // there, or cross to it from here).
        if prepared.remote_slots.get(i) == Some(&true) {
            sinks.push(ViewerSink::Remote);
            continue;
        }
        let gpu = prepared.gpu.as_ref();
        let on_gpu = gpu.filter(|_| {
            s.output == OutputKind::Window && !host_frames && feeds_on_gpu(rig, prepared, i)
        });
        let Some(gpu) = on_gpu else {
            sinks.push(ViewerSink::Host(slm_output(rig, i, s, gpu)?));
            continue;
        };
        let geometry = slm_geometry(rig);
        let h = &prepared.config.hologram;
        let window = window(rig, i, s, viewer_name(rig, i), geometry.clone(), Some(gpu))?;
        let display =
            GpuHologramDisplay::open(gpu, vec![window], geometry, h.luts.clone(), h.engine.zone)
                .map_err(|e| at(rig, &format!("slms[{i}].output"), e.to_string()))?;
        lines.push(format!(
            "{}: computed, encoded and shown on {}",
            viewer_name(rig, i),
            display.describe()
        ));
        sinks.push(ViewerSink::Device(Box::new(display)));
    }
    Ok((sinks, lines))
}

/// Whether slot `i`'s window can be fed on the GPU: the CGH runs there with the fast method
/// (the one the GPU encodes), phase encoding, no kept fields (they are updated on the CPU), and
/// no fault drill wraps the output's host frames.
fn feeds_on_gpu(rig: &Rig, prepared: &Prepared, i: usize) -> bool {
    let h = &prepared.config.hologram;
    prepared.gpu.is_some()
        && h.engine.method == Method::Fast
        && h.encoding == Encoding::Phase
        && h.incremental.is_none()
        && !rig.faults.iter().any(|f| f.slm == Some(i))
}

/// The LUTs of `slms[i]`, one per wavelength (empty: the identity).
fn luts(rig: &Rig, i: usize, s: &SlmSpec) -> Result<Vec<[u8; 256]>> {
    if !s.luts.is_empty() {
        return s
            .luts
            .iter()
            .enumerate()
            .map(|(j, p)| {
                holorig_config::lut::read_lut(p)
                    .map_err(|e| at(rig, &format!("slms[{i}].luts[{j}]"), e))
            })
            .collect();
    }
    match s.gamma {
        None => Ok(Vec::new()),
        Some(g) => {
            let lut =
                gamma_lut(g).map_err(|e| at(rig, &format!("slms[{i}].gamma"), e.to_string()))?;
            Ok(vec![lut; rig.hologram.wavelengths_m.len()])
        }
    }
}

/// The LUT of a phase SLM whose phase at grey `g` is `2 pi ((g + 0.5) / 256)^gamma` radians
/// (gamma 1: the identity).
pub fn gamma_lut(gamma: f64) -> Result<[u8; 256], holorig_cgh::CghError> {
    if !(gamma.is_finite() && gamma > 0.0) {
        return Err(holorig_cgh::CghError::BadGamma { gamma });
    }
    let response: [f64; 256] =
        std::array::from_fn(|g| std::f64::consts::TAU * ((g as f64 + 0.5) / 256.0).powf(gamma));
    Ok(holorig_cgh::PhaseLut::from_phase_response(&response)?.levels)
}

/// The wavelength in nanometres a controller is told.
fn nanometres(wavelength_m: f64) -> u32 {
    (wavelength_m * 1e9).round() as u32
}

fn slm_output(rig: &Rig, i: usize, s: &SlmSpec, gpu: Option<&Gpu>) -> Result<Box<dyn SlmOutput>> {
    let key = |k: &str| format!("slms[{i}].{k}");
    let name = viewer_name(rig, i);
    let geometry = slm_geometry(rig);
    if s.output == OutputKind::Window {
        return Ok(Box::new(window(rig, i, s, name, geometry, gpu)?));
    }
    // Bit depth, wavelengths, LUTs and the window's colour sequence are validated with the
    // rig file (holorig_config::rig), so the checker refuses what this would.
    let luts = luts(rig, i, s)?;
    // A file output's controller is set up (told its wavelength) like a window's.
    serial_control(rig, i, s, &name, &geometry)?;
    let out: Box<dyn SlmOutput> = match s.output {
        OutputKind::Null => Box::new(NullOutput::new(geometry)),
        OutputKind::Png => {
            let dir = s.path.as_deref().context("validated: png has a path")?;
            std::fs::create_dir_all(dir)
                .map_err(|e| at(rig, &key("path"), format!("{}: {e}", dir.display())))?;
            Box::new(
                FileSink::new(&name, dir, geometry, FileMode::Sequence)
                    .map_err(|e| at(rig, &key("path"), e.to_string()))?,
            )
        }
        OutputKind::Raw => {
            let file = s.path.as_deref().context("validated: raw has a path")?;
            if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .map_err(|e| at(rig, &key("path"), format!("{}: {e}", dir.display())))?;
            }
            Box::new(
                RawSink::create(&name, file, geometry)
                    .map_err(|e| at(rig, &key("path"), e.to_string()))?,
            )
        }
        OutputKind::Window => unreachable!("windows returned above"),
    };
    Ok(if luts.is_empty() {
        out
    } else {
        Box::new(LutOutput {
            inner: out,
            luts,
            frame: SlmFrame::default(),
        })
    })
}

/// Slot `i`'s SLM controller (`[slms.serial]`), checked and, without colour sequence, told the
/// one wavelength it is lit with.
fn serial_control(
    rig: &Rig,
    i: usize,
    s: &SlmSpec,
    name: &str,
    geometry: &SlmGeometry,
) -> Result<Option<LineControl>> {
    let key = |k: &str| format!("slms[{i}].{k}");
    let mut control = match &s.serial {
        None => None,
        Some(p) => {
            let settings = LineSettings {
                baud: p.baud,
                ..LineSettings::default()
            };
            let mut c = LineControl::open(&p.port.display().to_string(), settings)
                .map_err(|e| at(rig, &key("serial.port"), e.to_string()))?;
            match c.status() {
                Ok(st) => tracing::info!("{name}: SLM controller {}: {st:?}", p.port.display()),
                Err(e) => return Err(at(rig, &key("serial.port"), e.to_string())),
            }
            Some(c)
        }
    };
    if !s.colour_sequential
        && let Some(c) = &mut control
    {
        if let [w] = geometry.wavelengths_m[..] {
            c.set_wavelength_nm(nanometres(w))
                .map_err(|e| at(rig, &key("serial.port"), e.to_string()))?;
            tracing::info!("{name}: SLM controller set to {} nm", nanometres(w));
        } else {
            tracing::warn!(
                "{name}: {} wavelengths shown at once: the SLM controller's wavelength is left as it is",
                geometry.wavelengths_m.len()
            );
        }
    }
    Ok(control)
}

/// Slot `i`'s window (its LUTs applied on the GPU, its controller switching the lasers when
/// colour-sequential), opened on `gpu` or on the one `HOLORIG_GPU_ADAPTER` names.
fn window(
    rig: &Rig,
    i: usize,
    s: &SlmSpec,
    name: String,
    geometry: SlmGeometry,
    gpu: Option<&Gpu>,
) -> Result<WindowOutput> {
    let key = |k: &str| format!("slms[{i}].{k}");
    let luts = luts(rig, i, s)?;
    let control = serial_control(rig, i, s, &name, &geometry)?;
    let colour_sequential = match (s.colour_sequential, control) {
        (true, Some(control)) => Some(ColourSequential {
            laser_switch: Box::new(ControlSwitch {
                control,
                output: name.clone(),
            }),
        }),
        (true, None) => {
            return Err(at(
                rig,
                &key("colour_sequential"),
                "validated: a colour-sequential window has [slms.serial]",
            ));
        }
        (false, _) => None,
    };
    let config = WindowConfig {
        name,
        monitor: s.monitor.clone().unwrap_or(MonitorSelector::Primary),
        vsync: s.vsync,
        luts,
        colour_sequential,
    };
    let key = if s.monitor.is_some() {
        key("monitor")
    } else {
        key("output")
    };
    let w = match gpu {
        Some(gpu) => WindowOutput::open_on(gpu.clone(), config, geometry),
        None => WindowOutput::open(config, geometry),
    }
    .map_err(|e| at(rig, &key, e.to_string()))?;
    tracing::info!("slms[{i}]: window on {}", w.monitor());
    Ok(w)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::scratch;

    #[test]
    fn file_outputs_get_the_planes_through_their_luts() {
        let dir = scratch("lutout");
        let text = format!(
            "[hologram]\nwidth = 4\nheight = 2\nwavelengths_m = [520e-9]\n\
             [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n\
             [[slms]]\noutput = \"raw\"\npath = \"{}\"\ngamma = 2.0\n",
            dir.join("v.raw").display()
        );
        let rig = Rig::parse(&text, &dir.join("rig.toml")).expect("valid");
        let mut out = slm_output(&rig, 0, &rig.slms[0], None).expect("output");
        let mut frame = SlmFrame {
            width: 4,
            height: 2,
            viewer: 0,
            sequence: 3,
            planes: vec![vec![0, 10, 64, 128, 200, 255, 1, 2]],
        };
        out.present(&frame).unwrap();
        drop(out);
        let lut = gamma_lut(2.0).unwrap();
        assert_eq!(
            gamma_lut(1.0).unwrap(),
            holorig_cgh::PhaseLut::linear().levels
        );
        let mut r = holorig_slm::raw::RawReader::open(&dir.join("v.raw")).unwrap();
        let sent = frame.planes[0].clone();
        assert!(r.read_into(&mut frame).unwrap());
        let want: Vec<u8> = sent.iter().map(|&v| lut[v as usize]).collect();
        assert_eq!(frame.planes[0], want);
        assert_ne!(want, sent, "gamma 2 changes mid levels");
    }
}
