//! Where the capture sets come from: the synthetic rig, or a directory of saved capture sets
//! (written by `--save-captures`, or by an operator from a real rig's files).

use crate::bail;
use glam::DVec3;
use holorig_charuco::{GreyImage, Target};
use holorig_core::camera::DeviceCalibration;
use holorig_core::capture::{Capture, ColorImage, DepthImage};
use holorig_core::image_io;
use holorig_core::step::Context;
use holorig_core::transform::RigidTransform;
use holorig_k4a_calibration::{ColorResolution, DepthMode, RawCalibration};
use holorig_sim::rig::{default_calibration_paths, load_default_calibration};
use holorig_sim::{Pacing, RigConfig, Scene, SimRig, TexturedBox};
use holorig_sim_target::{centred_pose, sim_box};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Which source `--source` names.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// The standard synthetic rig filming the target.
    Sim,
    /// A directory of saved capture sets.
    Files(PathBuf),
    /// Azure Kinect recordings (.mkv), one per camera in rig order.
    Recording(Vec<PathBuf>),
    /// Connected Azure Kinect devices (not drivable yet).
    Devices,
}

impl Source {
    /// Parse `sim`, `files DIR`, `recording FILE...` or `devices`.
    pub fn parse(words: &[String]) -> crate::Result<Self> {
        let usage = "expected --source sim | files DIR | recording FILE... | devices";
        let Some((kind, rest)) = words.split_first() else {
            bail!("--source: {usage}");
        };
        match (kind.as_str(), rest) {
            ("sim", []) => Ok(Self::Sim),
            ("devices", []) => Ok(Self::Devices),
            ("files", [dir]) => Ok(Self::Files(PathBuf::from(dir))),
            ("recording", files) if !files.is_empty() => {
                Ok(Self::Recording(files.iter().map(PathBuf::from).collect()))
            }
            _ => bail!("--source {}: {usage}", words.join(" ")),
        }
    }
}

/// One frame of one camera.
pub struct Frame {
    /// The colour image's luma (what the detector reads).
    pub grey: GreyImage,
    /// The colour image as RGB bytes, when the source had colour (for saving).
    pub rgb: Option<Vec<u8>>,
    /// Depth, millimetres.
    pub depth: DepthImage,
    /// Where the colour image came from, for messages.
    pub color_name: String,
}

impl Frame {
    /// A frame from a capture's colour image (BGRA) and depth.
    fn from_capture(color: &ColorImage, depth: DepthImage, color_name: String) -> Self {
        Frame {
            grey: GreyImage::from_color(color),
            rgb: Some(
                color
                    .bgra
                    .chunks_exact(4)
                    .flat_map(|p| [p[2], p[1], p[0]])
                    .collect(),
            ),
            depth,
            color_name,
        }
    }
}

/// One camera's calibration and frames.
pub struct CameraCaptures {
    /// Serial number, when known.
    pub serial: Option<String>,
    /// Mode-specific calibration.
    pub calibration: DeviceCalibration,
    /// The Azure Kinect raw calibration JSON it came from (saved with the captures).
    pub calibration_json: String,
    /// One per frame.
    pub frames: Vec<Frame>,
}

impl CameraCaptures {
    /// "camera K (SERIAL)" for messages.
    pub fn name(&self, index: usize) -> String {
        match &self.serial {
            Some(s) => format!("camera {index} ({s})"),
            None => format!("camera {index}"),
        }
    }
}

/// The capture sets of a run.
pub struct Captured {
    /// Per camera, in rig order.
    pub cameras: Vec<CameraCaptures>,
    /// Depth-camera-to-world ground truth, for the sim (or a saved sim set).
    pub truth: Option<Vec<RigidTransform>>,
    /// Depth mode of every camera.
    pub depth_mode: DepthMode,
    /// Colour resolution of every camera.
    pub color_resolution: ColorResolution,
}

/// Where [`target_rig`] stands `target` (target frame to the sim's world), `None` for a planar
/// board.
pub fn sim_target_pose(target: &Target) -> Option<RigidTransform> {
    let size = target.cuboid_size_m?;
    Some(centred_pose(
        size,
        DVec3::new(0.0, 0.0, RigConfig::default().target_height_m),
    ))
}

/// The standard synthetic rig (Kinect depth noise, seed `seed`, as fast as it renders)
/// filming `target` at the rig's centre in the calibration room.
pub fn target_rig(target: &Target, seed: u64) -> crate::Result<SimRig> {
    let Some(pose) = sim_target_pose(target) else {
        bail!("the sim films a cuboid target; the board file describes a planar board");
    };
    calibration_room_rig(sim_box(target, pose, 0.001)?, seed)
}

/// The standard synthetic rig (Kinect depth noise, seed `seed`, as fast as it renders)
/// filming `object` in the calibration room.
fn calibration_room_rig(object: TexturedBox, seed: u64) -> crate::Result<SimRig> {
    let config = RigConfig {
        seed,
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    };
    let raw = load_default_calibration()?;
    Ok(SimRig::new(config, Scene::calibration_room(object), &raw)?)
}

/// The Azure Kinect raw calibration JSON the sim's cameras use, as text.
pub fn sim_calibration_json() -> crate::Result<String> {
    let json_path = default_calibration_paths()
        .into_iter()
        .find(|p| p.is_file())
        .context("the Azure Kinect calibration the sim uses")?;
    Ok(std::fs::read_to_string(&json_path)
        .with_context(|| format!("{}: cannot read", json_path.display()))?)
}

/// Render `frames` capture sets of the standard synthetic rig (Kinect depth noise, seed
/// `seed`) filming `target` at the rig's centre.
pub fn sim(target: &Target, frames: usize, seed: u64) -> crate::Result<Captured> {
    render(&target_rig(target, seed).context("--source sim")?, frames)
}

/// Render `frames` capture sets of the standard synthetic rig (Kinect depth noise, seed
/// `seed`) filming a scene with no target for markerless calibration: the noise-textured box
/// of `holorig_sim_target::markerless_scene_box` in the calibration room.
pub fn sim_scene(frames: usize, seed: u64) -> crate::Result<Captured> {
    let object = holorig_sim_target::markerless_scene_box().context("the textured scene box")?;
    render(&calibration_room_rig(object, seed)?, frames)
}

/// `frames` capture sets of every camera of `rig`, rendered in parallel.
fn render(rig: &SimRig, frames: usize) -> crate::Result<Captured> {
    let depth_mode = rig.config.depth_mode;
    let color_resolution = rig.config.color_resolution.unwrap_or_default();
    let calibration_json = sim_calibration_json()?;
    let n = rig.cameras.len();
    eprintln!("source sim: rendering {n} cameras x {frames} frame(s)");
    let bar = holorig_rig::report::progress_bar((n * frames) as u64, "rendering: frames");
    let cameras = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut device = rig.device(i);
            let frames = (0..frames as u64)
                .map(|f| {
                    let mut cap = Capture::default();
                    device.render(f, &mut cap);
                    bar.inc(1);
                    let color = cap.color.unwrap_or_default();
                    Frame::from_capture(&color, cap.depth, format!("sim camera {i} frame {f}"))
                })
                .collect();
            CameraCaptures {
                serial: Some(rig.cameras[i].serial.clone()),
                calibration: rig.calibration.clone(),
                calibration_json: calibration_json.clone(),
                frames,
            }
        })
        .collect();
    bar.finish_and_clear();
    Ok(Captured {
        cameras,
        truth: Some(rig.extrinsics()),
        depth_mode,
        color_resolution,
    })
}

/// The manifest of a capture directory (`captures.json`).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always `holorig-captures`.
    pub format: String,
    /// Format version, 1.
    pub version: u32,
    /// Depth mode of every camera, e.g. `NFOV_UNBINNED`.
    pub depth_mode: String,
    /// Colour resolution of every camera, e.g. `720P`.
    pub color_resolution: String,
    /// Capture sets (frames per camera).
    pub frames: usize,
    /// Cameras in rig order (camera 0 first).
    pub cameras: Vec<ManifestCamera>,
}

/// One camera of a manifest; paths are relative to the manifest's directory.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestCamera {
    /// Serial number, when known.
    #[serde(default)]
    pub serial: Option<String>,
    /// Azure Kinect raw calibration JSON.
    pub calibration: String,
    /// Colour image per frame: JPEG, or PNG of 8 or 16 bits (grey, RGB or RGBA).
    pub color: Vec<String>,
    /// Depth PNG per frame (16-bit grey, millimetres).
    pub depth: Vec<String>,
    /// Ground-truth depth-camera-to-world pose, for synthetic sets only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<ManifestPose>,
}

/// A pose in a manifest: row-major rotation and translation in metres.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestPose {
    /// Row-major 3x3.
    pub rotation: [f64; 9],
    /// Metres.
    pub translation_m: [f64; 3],
}

/// The first `frames` captures of each recording (`files[k]` from camera k), with the
/// calibration each recording carries. Every recording must have the same depth mode and
/// colour resolution, colour and depth in every capture used.
pub fn recordings(files: &[PathBuf], frames: usize) -> crate::Result<Captured> {
    use holorig_core::source::RgbdSource;
    let mut cameras = Vec::new();
    let mut modes = None;
    eprintln!(
        "source recording: {} file(s) x {frames} frame(s)",
        files.len()
    );
    for (k, path) in files.iter().enumerate() {
        let name = path.display();
        let first = modes.map(|m| (files[0].as_path(), m));
        let opened = holorig_rig::sources::open_recording(
            path,
            k,
            holorig_k4a_record::Pacing::AsFastAsPossible,
            first,
        )?;
        modes.get_or_insert(opened.modes);
        let (serial, calibration_json, mut source) =
            (opened.serial, opened.calibration_json, opened.source);
        let calibration = source.calibration().clone();
        source.start()?;
        let mut out = Vec::new();
        for f in 0..frames {
            let mut cap = Capture::default();
            source
                .next_capture(std::time::Duration::from_secs(10), &mut cap)
                .with_context(|| format!("{name}: capture {f}"))?;
            let Some(color) = cap.color.as_ref() else {
                bail!("{name}: capture {f} has no colour image");
            };
            let color_name = format!("{name} capture {f}");
            out.push(Frame::from_capture(color, cap.depth, color_name));
        }
        eprintln!("  camera {k}: {name}: {} frame(s)", out.len());
        cameras.push(CameraCaptures {
            serial,
            calibration,
            calibration_json,
            frames: out,
        });
    }
    let (depth_mode, color_resolution) = modes.context("--source recording: no file given")?;
    Ok(Captured {
        cameras,
        truth: None,
        depth_mode,
        color_resolution,
    })
}

/// `frames` captures from every Azure Kinect installed, each streaming standalone in the
/// default modes (NFOV unbinned depth, 720p BGRA colour, 30 fps), in the SDK's device order.
pub fn devices(frames: usize) -> crate::Result<Captured> {
    let config = holorig_k4a::DeviceConfig::default();
    let depth_mode = config.depth.unwrap_or_default();
    let color_resolution = config.color.map(|c| c.resolution).unwrap_or_default();
    eprintln!("source devices: opening every installed Azure Kinect, {frames} frame(s) each");
    let grabbed = holorig_k4a::grab(&config, frames, std::time::Duration::from_secs(2))
        .context("--source devices")?;
    let mut cameras = Vec::new();
    for (k, g) in grabbed.into_iter().enumerate() {
        let mut out = Vec::new();
        for (f, cap) in g.captures.into_iter().enumerate() {
            let Some(color) = cap.color.as_ref() else {
                bail!(
                    "device {} (camera {k}): capture {f} has no colour image",
                    g.serial
                );
            };
            let color_name = format!("device {} capture {f}", g.serial);
            out.push(Frame::from_capture(color, cap.depth, color_name));
        }
        eprintln!("  camera {k}: device {}: {} frame(s)", g.serial, out.len());
        cameras.push(CameraCaptures {
            serial: Some(g.serial),
            calibration: g.calibration,
            calibration_json: g.calibration_json,
            frames: out,
        });
    }
    Ok(Captured {
        cameras,
        truth: None,
        depth_mode,
        color_resolution,
    })
}

/// The manifest's file name inside a capture directory.
pub const MANIFEST: &str = "captures.json";

/// Read a capture directory.
pub fn files(dir: &Path) -> crate::Result<Captured> {
    let mpath = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&mpath)
        .with_context(|| format!("{}: cannot read the capture manifest", mpath.display()))?;
    let m: Manifest = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a valid capture manifest", mpath.display()))?;
    let mname = mpath.display();
    if m.format != "holorig-captures" || m.version != 1 {
        bail!(
            "{mname}: format {:?} version {}: expected \"holorig-captures\" version 1",
            m.format,
            m.version
        );
    }
    let depth_mode = DepthMode::parse(&m.depth_mode)
        .with_context(|| format!("{mname}: depth_mode {:?} is unknown", m.depth_mode))?;
    let color_resolution = ColorResolution::parse(&m.color_resolution).with_context(|| {
        format!(
            "{mname}: color_resolution {:?} is unknown",
            m.color_resolution
        )
    })?;
    if m.cameras.is_empty() || m.frames == 0 {
        bail!("{mname}: no camera or no frame");
    }
    eprintln!(
        "source files: {} cameras x {} frame(s) from {}",
        m.cameras.len(),
        m.frames,
        dir.display()
    );
    let mut cameras = Vec::new();
    let mut truth = Some(Vec::new());
    for (k, c) in m.cameras.iter().enumerate() {
        if c.color.len() != m.frames || c.depth.len() != m.frames {
            bail!(
                "{mname}: cameras[{k}] lists {} colour and {} depth images; frames is {}",
                c.color.len(),
                c.depth.len(),
                m.frames
            );
        }
        let cal_path = dir.join(&c.calibration);
        let calibration_json = std::fs::read_to_string(&cal_path)
            .with_context(|| format!("{}: cannot read the calibration", cal_path.display()))?;
        let raw = RawCalibration::parse(&calibration_json, &cal_path.display().to_string())?;
        let calibration = raw.device_calibration(depth_mode, color_resolution);
        let mut frames = Vec::new();
        for (cn, dn) in c.color.iter().zip(&c.depth) {
            let cp = dir.join(cn);
            let grey = GreyImage::read(&cp)?;
            let ck = calibration.color.intrinsics;
            if (grey.width, grey.height) != (ck.width, ck.height) {
                bail!(
                    "{}: {}x{} pixels, but the calibration's {} colour mode is {}x{}",
                    cp.display(),
                    grey.width,
                    grey.height,
                    color_resolution.sdk_name(),
                    ck.width,
                    ck.height
                );
            }
            let dp = dir.join(dn);
            let (w, h, data_mm) = image_io::read_gray16(&dp)?;
            let dk = calibration.depth.intrinsics;
            if (w, h) != (dk.width, dk.height) {
                bail!(
                    "{}: {w}x{h} pixels, but the calibration's {} depth mode is {}x{}",
                    dp.display(),
                    depth_mode.sdk_name(),
                    dk.width,
                    dk.height
                );
            }
            frames.push(Frame {
                grey,
                rgb: None,
                depth: DepthImage {
                    width: w,
                    height: h,
                    data_mm,
                },
                color_name: cp.display().to_string(),
            });
        }
        truth = match (truth, &c.truth) {
            (Some(mut v), Some(t)) => {
                v.push(RigidTransform::from_row_major(t.rotation, t.translation_m));
                Some(v)
            }
            _ => None,
        };
        cameras.push(CameraCaptures {
            serial: c.serial.clone(),
            calibration,
            calibration_json,
            frames,
        });
    }
    Ok(Captured {
        cameras,
        truth,
        depth_mode,
        color_resolution,
    })
}

/// Write `captured` as a capture directory that [`files`] reads back.
pub fn save(captured: &Captured, dir: &Path) -> crate::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut cams = Vec::new();
    for (k, c) in captured.cameras.iter().enumerate() {
        let sub = format!("camera{k}");
        std::fs::create_dir_all(dir.join(&sub))
            .with_context(|| format!("{}: cannot create", dir.join(&sub).display()))?;
        let calibration = format!("{sub}/calibration.json");
        std::fs::write(dir.join(&calibration), &c.calibration_json)
            .with_context(|| format!("{}: cannot write", dir.join(&calibration).display()))?;
        let (mut color, mut depth) = (Vec::new(), Vec::new());
        for (f, fr) in c.frames.iter().enumerate() {
            let cn = format!("{sub}/color-{f:03}.png");
            let (w, h) = (fr.grey.width, fr.grey.height);
            match &fr.rgb {
                Some(rgb) => image_io::write_rgb8(&dir.join(&cn), w, h, rgb)?,
                None => image_io::write_gray8(&dir.join(&cn), w, h, &fr.grey.data)?,
            }
            let dn = format!("{sub}/depth-{f:03}.png");
            image_io::write_gray16(
                &dir.join(&dn),
                fr.depth.width,
                fr.depth.height,
                &fr.depth.data_mm,
            )?;
            color.push(cn);
            depth.push(dn);
        }
        cams.push(ManifestCamera {
            serial: c.serial.clone(),
            calibration,
            color,
            depth,
            truth: captured
                .truth
                .as_ref()
                .and_then(|t| t.get(k))
                .map(|p| ManifestPose {
                    rotation: p.rotation_row_major(),
                    translation_m: p.translation_m.to_array(),
                }),
        });
    }
    let m = Manifest {
        format: "holorig-captures".into(),
        version: 1,
        depth_mode: captured.depth_mode.sdk_name().into(),
        color_resolution: captured.color_resolution.sdk_name().into(),
        frames: captured.cameras.first().map_or(0, |c| c.frames.len()),
        cameras: cams,
    };
    let path = dir.join(MANIFEST);
    std::fs::write(&path, serde_json::to_string_pretty(&m)?)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    eprintln!("saved the capture sets to {}", dir.display());
    Ok(())
}

/// The sim's true depth-camera-to-world poses as an extrinsics file, so that its recordings
/// play through anything that takes recordings and extrinsics (a rig file with `source.kind = "recordings"`).
pub fn truth_extrinsics(rig: &holorig_sim::SimRig) -> holorig_config::extrinsics::Extrinsics {
    use holorig_config::extrinsics::{CameraExtrinsics, Extrinsics};
    Extrinsics {
        reference_camera: 0,
        world_frame: "the synthetic rig's world (z up, metres)".into(),
        solver: "ground truth of the synthetic rig".into(),
        iterations: 0,
        date: crate::utc_now(),
        cameras: rig
            .cameras
            .iter()
            .enumerate()
            .map(|(k, c)| CameraExtrinsics {
                index: k,
                serial: Some(c.serial.clone()),
                rotation: c.depth_to_world.rotation_row_major(),
                translation_m: c.depth_to_world.translation_m.to_array(),
                residual_mean_mm: 0.0,
                residual_max_mm: 0.0,
                corners_used: 0,
                depth_correction: None,
            })
            .collect(),
    }
}
