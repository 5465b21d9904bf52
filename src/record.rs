//! `holorig record`: Azure Kinect recordings (k4arecorder's .mkv layout, one file per camera)
//! from the synthetic rig or from every installed Azure Kinect, so that anything that reads
//! recordings can run from files.

use anyhow::{Context, Result, anyhow, bail};
use holorig_calibrate::source;
use holorig_k4a_record::{ColorFormat, RecordingHeader, SyncRole, record_file};
use rayon::prelude::*;
use std::path::PathBuf;

/// Options of `holorig record`.
#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// `sim` (the synthetic rig) or `devices` (Azure Kinects on a wired-sync chain: subordinates
    /// started before the master, 160 us apart).
    #[arg(long, value_parser = ["sim", "devices"])]
    pub source: String,
    /// Directory for the recordings, `camK-SERIAL.mkv` (created when missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Captures per camera.
    #[arg(long, conflicts_with = "duration")]
    pub frames: Option<u64>,
    /// Seconds per camera (captures = seconds x frame rate, rounded up).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Rig file for the sim (the demo's; its seed, ring and noise).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the sim (overrides the rig file's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Film this calibration target (a board file) in the calibration room instead of the
    /// person: the scene `holorig calibrate --source sim` uses, with the same seed.
    #[arg(long)]
    pub board: Option<PathBuf>,
    /// Devices to record, by serial, comma separated, in rig order (the first is the wired-sync
    /// master); every installed Azure Kinect when absent.
    #[arg(long, value_delimiter = ',')]
    pub serials: Option<Vec<String>>,
}

/// Captures per camera when neither --frames nor --duration is given.
const DEFAULT_FRAMES: u64 = 30;

/// Run `holorig record`.
pub fn run(args: &RecordArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    match args.source.as_str() {
        "sim" => record_sim(args),
        _ => record_devices(args),
    }
}

/// Captures for `--frames` / `--duration` at `fps`.
fn frame_count(args: &RecordArgs, fps: f64) -> Result<u64> {
    let n = match (args.frames, args.duration) {
        (Some(n), _) => n,
        // Less a nanosecond of slack: 0.1 s at 30 fps is 3 captures, not 4 from rounding.
        (None, Some(s)) if s > 0.0 && s.is_finite() => (s * fps - 1e-9).ceil() as u64,
        (None, Some(s)) => bail!("--duration {s}: must be a positive number of seconds"),
        (None, None) => DEFAULT_FRAMES,
    };
    if n == 0 {
        bail!("--frames must be at least 1");
    }
    Ok(n)
}

/// The file of camera `index`: `camK-SERIAL.mkv` (characters outside [A-Za-z0-9_-] of the
/// serial as `_`).
pub fn file_name(index: usize, serial: &str) -> String {
    let s: String = serial
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    format!("cam{index}-{s}.mkv")
}

fn record_sim(args: &RecordArgs) -> Result<()> {
    let rig = match &args.board {
        Some(board) => {
            let target = holorig_charuco::Target::from_file(board)?;
            source::target_rig(&target, args.seed.unwrap_or(1))?
        }
        None => {
            let mut rig = holorig_rig::load(args.config.as_deref())?;
            if let Some(s) = args.seed {
                rig.source.sim.seed = s;
            }
            holorig_rig::sim_rig(&rig)?
        }
    };
    let frames = frame_count(args, rig.config.fps)?;
    let json = source::sim_calibration_json()?.into_bytes();
    let n = rig.cameras.len();
    let color = rig
        .config
        .color_resolution
        .map(|r| (ColorFormat::Bgra32, r));
    eprintln!(
        "holorig record: {n} synthetic cameras x {frames} capture(s) into {}",
        args.out.display()
    );
    let bar = holorig_rig::report::progress_bar((n as u64) * frames, "recording: captures");
    let results: Vec<Result<(PathBuf, u64)>> = (0..n)
        .into_par_iter()
        .map(|k| {
            let truth = &rig.cameras[k];
            let path = args.out.join(file_name(k, &truth.serial));
            // Camera 0 is the rig's master; the others its subordinates, staggered.
            let (sync, delay) = match (k, truth.sync_delay_us) {
                (0, _) => (SyncRole::Master, 0),
                (_, d) => (SyncRole::Subordinate, u32::try_from(d)?),
            };
            let header = RecordingHeader {
                serial: truth.serial.clone(),
                depth_mode: Some(rig.config.depth_mode),
                color,
                ir: false,
                fps: rig.config.fps.round() as u32,
                sync,
                depth_delay_off_color_us: 0,
                subordinate_delay_off_master_us: delay,
                start_offset_us: 0,
                calibration_json: Some(json.clone()),
            };
            let mut device = rig.device(k);
            let mut f = 0;
            let written = record_file::<anyhow::Error>(&path, header, |cap| {
                if f == frames {
                    return Ok(false);
                }
                device.render(f, cap);
                f += 1;
                bar.inc(1);
                Ok(true)
            })
            .with_context(|| path.display().to_string())?;
            eprintln!(
                "  camera {k} ({}): {written} capture(s) -> {}",
                truth.serial,
                path.display()
            );
            Ok((path, written))
        })
        .collect();
    bar.finish_and_clear();
    for r in results {
        r?;
    }
    let truth = source::truth_extrinsics(&rig);
    let path = args.out.join("extrinsics.toml");
    truth.save(&path)?;
    eprintln!(
        "  the sim's true poses -> {} (for demo --source recordings)",
        path.display()
    );
    Ok(())
}

/// Opened cameras, in rig order.
type Sources = Vec<Box<dyn holorig_core::source::RgbdSource>>;

/// The installed (or named) Azure Kinects opened as a wired-sync chain and started,
/// subordinates first; with each device's calibration blob.
fn open_devices(args: &RecordArgs) -> Result<(holorig_k4a::rig::RigPlan, Sources, Vec<String>)> {
    use holorig_k4a::DeviceConfig;
    use holorig_k4a::rig::{chain, plan, start_all};
    let serials = match &args.serials {
        Some(list) => list.clone(),
        None => holorig_k4a::installed_serials().map_err(|e| anyhow!("--source devices: {e}"))?,
    };
    // One camera streams alone; a rig is a wired-sync chain whose first camera is the master.
    let rig = plan(&chain(&serials, Some(0)), &DeviceConfig::default())
        .context("--source devices: the rig's sync plan")?;
    let (mut sources, mut jsons) = (Vec::new(), Vec::new());
    for (k, (serial, config)) in rig.devices.iter().enumerate() {
        let (source, json) = holorig_k4a::open_recordable(serial, *config, k)
            .with_context(|| format!("--source devices: camera {k} ({serial})"))?;
        sources.push(source);
        jsons.push(json);
    }
    // Subordinates first: each waits for the master's trigger, which starts last.
    start_all(&mut sources, &rig.start_order).context("--source devices: starting the rig")?;
    Ok((rig, sources, jsons))
}

fn record_devices(args: &RecordArgs) -> Result<()> {
    let fps = f64::from(holorig_k4a::DeviceConfig::default().fps.hz());
    let frames = frame_count(args, fps)?;
    let (rig, mut sources, jsons) = open_devices(args)?;
    eprintln!(
        "holorig record: {} Azure Kinect(s) x {frames} capture(s) into {}",
        sources.len(),
        args.out.display()
    );
    let timeout = std::time::Duration::from_secs(2);
    // One writer per device, each streaming its captures to disk as they come.
    let results: Vec<Result<u64>> = std::thread::scope(|scope| {
        let handles: Vec<_> = sources
            .iter_mut()
            .zip(jsons)
            .enumerate()
            .map(|(k, (source, json))| {
                let (serial, config) = rig.devices[k].clone();
                let path = args.out.join(file_name(k, &serial));
                let header = device_header(&serial, &config, json);
                scope.spawn(move || {
                    let mut taken = 0;
                    let written = record_file::<anyhow::Error>(&path, header, |cap| {
                        if taken == frames {
                            return Ok(false);
                        }
                        source
                            .next_capture(timeout, cap)
                            .with_context(|| format!("camera {k} ({serial}), capture {taken}"))?;
                        taken += 1;
                        Ok(true)
                    })
                    .with_context(|| path.display().to_string())?;
                    eprintln!(
                        "  camera {k} ({serial}): {written} capture(s) -> {}",
                        path.display()
                    );
                    Ok(written)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow!("a recording thread panicked")))
            })
            .collect()
    });
    for source in &mut sources {
        // Stopping cannot lose what was written; a failure here is only reported.
        if let Err(e) = source.stop() {
            tracing::warn!("stopping {}: {e}", source.serial());
        }
    }
    for r in results {
        r?;
    }
    Ok(())
}

/// The recording header of a device with `config`, its calibration `json` attached.
fn device_header(
    serial: &str,
    config: &holorig_k4a::DeviceConfig,
    json: String,
) -> RecordingHeader {
    RecordingHeader {
        serial: serial.to_string(),
        depth_mode: config.depth,
        // The device layer hands colour over as BGRA whatever the camera streams.
        color: config.color.map(|c| (ColorFormat::Bgra32, c.resolution)),
        ir: config.depth.is_some(),
        fps: config.fps.hz(),
        sync: config.sync,
        depth_delay_off_color_us: config.depth_delay_off_color_us,
        subordinate_delay_off_master_us: config.subordinate_delay_off_master_us,
        start_offset_us: 0,
        calibration_json: Some(json.into_bytes()),
    }
}
