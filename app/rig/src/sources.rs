//! Where a live pipeline's frames come from: recordings played as recorded devices, or the
//! installed Azure Kinects, each reopened by serial when it comes back after a hot-plug. (The
//! synthetic rig is built in `rig_run`: it also renders the backgrounds.)

use crate::{Context, Result, bail};
use holorig_core::camera::DepthCorrection;
use holorig_core::source::RgbdSource;
use holorig_core::transform::RigidTransform;
use holorig_k4a::DeviceConfig;
use holorig_k4a::rig::RigPlan;
use holorig_k4a_calibration::{ColorResolution, DepthMode};
use holorig_k4a_record::{Pacing, RecordedSource, Recording};
use holorig_pipeline::group::{Offsets, WarmUp};
use holorig_pipeline::reacquire::{HotplugDispatcher, Reacquiring};
use holorig_usb::HotplugWatcher;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A rig's sources, ready for `RunningPipeline::start`.
pub struct RigSources {
    /// One per camera, in rig order.
    pub sources: Vec<Box<dyn RgbdSource>>,
    /// Depth camera to world, per camera.
    pub extrinsics: Vec<RigidTransform>,
    /// Each camera's depth error as calibrated (none where the extrinsics file has none).
    pub depth_corrections: Vec<DepthCorrection>,
    /// How the grouper gets its clock offsets.
    pub offsets: Offsets,
    /// Frame rate, frames per second.
    pub fps: f64,
    /// Start order (subordinates before the master).
    pub start_order: Vec<usize>,
    /// Names for messages, per camera.
    pub names: Vec<String>,
    /// The USB watcher and its dispatcher, kept alive while the sources run.
    pub hotplug: Option<(HotplugWatcher, HotplugDispatcher)>,
}

/// A recording opened for playing, with what it says about its modes.
pub struct OpenedRecording {
    /// The recording's serial, when it has one.
    pub serial: Option<String>,
    /// Depth mode and colour resolution.
    pub modes: (DepthMode, ColorResolution),
    /// The calibration attachment (raw JSON).
    pub calibration_json: String,
    /// Its subordinate delay off the master, microseconds (the K4A_SUBORDINATE_DELAY_NS tag).
    pub sync_delay_us: i64,
    /// The recorded device, as camera `k`.
    pub source: RecordedSource<std::io::BufReader<std::fs::File>>,
}

/// Open recording `path` as camera `k` played with `pacing`; every recording of a rig must have
/// the modes of the first (`first`: its path and modes).
pub fn open_recording(
    path: &Path,
    k: usize,
    pacing: Pacing,
    first: Option<(&Path, (DepthMode, ColorResolution))>,
) -> Result<OpenedRecording> {
    let name = path.display();
    let rec = Recording::open_file(path).with_context(|| format!("{name}"))?;
    let info = rec.info();
    let (Some(depth_mode), Some(color_resolution)) = (info.depth_mode, info.color_resolution)
    else {
        bail!("{name}: the recording has no depth track or no colour track");
    };
    if let Some((p, m)) = first
        && m != (depth_mode, color_resolution)
    {
        bail!(
            "{name}: {} with {} colour, but {} is {} with {} colour: every camera must record the same modes",
            depth_mode.sdk_name(),
            color_resolution.sdk_name(),
            p.display(),
            m.0.sdk_name(),
            m.1.sdk_name()
        );
    }
    let calibration_json = info
        .calibration_json()
        .map(|b| String::from_utf8_lossy(b).into_owned())
        .with_context(|| format!("{name}: no calibration.json attachment"))?;
    let serial = Some(info.serial.clone()).filter(|s| !s.is_empty());
    let sync_delay_us = match info.tag("K4A_SUBORDINATE_DELAY_NS") {
        None => 0,
        Some(t) => t
            .trim()
            .parse::<i64>()
            .map(|ns| ns / 1000)
            .with_context(|| {
                format!("{name}: tag K4A_SUBORDINATE_DELAY_NS {t:?} is not a number")
            })?,
    };
    let source = RecordedSource::new(rec, pacing)
        .with_context(|| format!("{name}"))?
        .with_camera_index(k);
    Ok(OpenedRecording {
        serial,
        modes: (depth_mode, color_resolution),
        calibration_json,
        sync_delay_us,
        source,
    })
}

/// The extrinsics file's poses, checked against the rig's camera count.
pub fn poses(path: &Path, cameras: usize) -> Result<holorig_config::extrinsics::Extrinsics> {
    let e = holorig_config::extrinsics::Extrinsics::load(path)?;
    if e.cameras.len() != cameras {
        bail!(
            "{}: {} cameras, but the source has {cameras}",
            path.display(),
            e.cameras.len()
        );
    }
    Ok(e)
}

/// Depth camera to world, per camera of `e`.
pub fn transforms(e: &holorig_config::extrinsics::Extrinsics) -> Vec<RigidTransform> {
    e.cameras
        .iter()
        .map(|c| RigidTransform::from_row_major(c.rotation, c.translation_m))
        .collect()
}

/// What `corrections` (from the extrinsics file `path`) take out of each camera's depth, for
/// the start-up summary; `None` when they correct nothing.
pub fn depth_summary(path: &Path, corrections: &[DepthCorrection]) -> Option<String> {
    if corrections.iter().all(DepthCorrection::is_none) {
        return None;
    }
    let each: Vec<String> = corrections
        .iter()
        .enumerate()
        .map(|(k, c)| {
            format!(
                "{k}: {:+.2} mm, {:+.3} %",
                c.offset_m * 1e3,
                c.scale * 100.0
            )
        })
        .collect();
    Some(format!(
        "depth corrected per camera as {} measured it (offset, scale): {}",
        path.display(),
        each.join("; ")
    ))
}

/// Offsets for `delays`: nothing to estimate for one camera.
fn offsets(delays: Vec<i64>, fps: f64) -> Offsets {
    if delays.len() < 2 {
        Offsets::Given(delays)
    } else {
        Offsets::Estimate(WarmUp::for_rig(delays, fps))
    }
}

/// The recordings `files` (camera k = `files[k]`) with the poses of `extrinsics`.
pub fn recordings(files: &[PathBuf], extrinsics: &Path, pacing: Pacing) -> Result<RigSources> {
    let e = poses(extrinsics, files.len())?;
    let mut first = None;
    let (mut sources, mut delays, mut names) = (Vec::new(), Vec::new(), Vec::new());
    for (k, path) in files.iter().enumerate() {
        let r = open_recording(
            path,
            k,
            pacing,
            first.map(|(p, m): (&PathBuf, _)| (p.as_path(), m)),
        )?;
        first.get_or_insert((path, r.modes));
        delays.push(r.sync_delay_us);
        names.push(format!(
            "camera {k}: {} ({})",
            path.display(),
            r.serial.as_deref().unwrap_or("no serial")
        ));
        sources.push(Box::new(r.source) as Box<dyn RgbdSource>);
    }
    // Recordings are made at the Azure Kinect's 30 fps unless their tracks say otherwise;
    // the estimate only needs the period to snap to the trigger grid.
    let fps = 30.0;
    Ok(RigSources {
        sources,
        extrinsics: transforms(&e),
        depth_corrections: e.depth_corrections(),
        offsets: offsets(delays, fps),
        fps,
        start_order: Vec::new(),
        names,
        hotplug: None,
    })
}

/// The Azure Kinects of `rig` (serials, modes, sync roles and delays as planned), with the poses
/// of `e` (one per device, in rig order); each opened through the SDK and wrapped to be
/// reopened when a hot-plug event brings it back.
pub fn open_devices(
    rig: &RigPlan,
    e: &holorig_config::extrinsics::Extrinsics,
) -> Result<RigSources> {
    let n = rig.devices.len();
    if e.cameras.len() != n {
        bail!(
            "the extrinsics have {} cameras, but the rig has {n} devices",
            e.cameras.len()
        );
    }
    let serials: Vec<String> = rig.devices.iter().map(|(s, _)| s.clone()).collect();
    let (tx, rx) = std::sync::mpsc::channel();
    let watcher = match HotplugWatcher::start(tx) {
        Ok(w) => w,
        Err(err) => {
            // Without USB events a lost camera is still retried every second.
            tracing::warn!("no hot-plug events: {err:#}");
            None
        }
    };
    let (dispatcher, mut receivers) = HotplugDispatcher::spawn(rx, &serials)?;
    let mut sources: Vec<Option<Box<dyn RgbdSource>>> = (0..n).map(|_| None).collect();
    // Opened in the start order, so a failure names the first device the rig would need.
    for &k in &rig.start_order {
        let (serial, config) = rig.devices[k].clone();
        let events = std::mem::replace(&mut receivers[k], std::sync::mpsc::channel().1);
        let open = Box::new(move |s: &str| holorig_k4a::open_source(s, config, k));
        let source = Reacquiring::new(&serial, open, Some(events), Duration::from_secs(1))
            .with_context(|| format!("camera {k} (serial {serial})"))?;
        sources[k] = Some(Box::new(source));
    }
    let delays = rig.trigger_offsets_us();
    let fps = rig
        .devices
        .first()
        .map_or(DeviceConfig::default().fps, |(_, c)| c.fps)
        .hz() as f64;
    Ok(RigSources {
        sources: sources.into_iter().flatten().collect(),
        extrinsics: transforms(e),
        depth_corrections: e.depth_corrections(),
        offsets: offsets(delays, fps),
        fps,
        start_order: rig.start_order.clone(),
        names: serials
            .iter()
            .enumerate()
            .map(|(k, s)| format!("camera {k}: Azure Kinect {s}"))
            .collect(),
        hotplug: watcher.map(|w| (w, dispatcher)),
    })
}
