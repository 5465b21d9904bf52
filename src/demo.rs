//! `holorig demo`: the synthetic rig through the whole chain.

use crate::sources::{RigSources, SourceSpec};
use anyhow::{Context, Result, bail};
use glam::DVec3;
use holorig_cgh::{HologramGeometry, PhaseLut, Reconstructor, Zone, field_from_phase_levels};
use holorig_config::RigFile;
use holorig_core::capture::{Capture, DepthImage};
use holorig_core::image_io::{tone_map, write_gray8, write_rgb8};
use holorig_core::ply::{PlyFormat, read_ply_file, write_ply_file};
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_fusion::prep::background::WorldBox;
use holorig_fusion::{FusionConfig, PrepConfig};
use holorig_pipeline::group::GroupingConfig;
use holorig_pipeline::viewer::{HologramConfig, ViewerConfig, channel_of};
use holorig_pipeline::{PipelineConfig, PipelineReport, RunningPipeline};
use holorig_sim::scene::{Motion, Scene};
use holorig_sim::{DepthNoise, Pacing, RigConfig, SimRig};
use holorig_slm::{FileMode, FileSink};
use rayon::prelude::*;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Where a live pipeline's frames come from and the rig file it runs, shared by `holorig demo`
/// and `holorig run`.
#[derive(clap::Args, Clone, Debug)]
pub struct SourceArgs {
    /// A rig file (TOML); the built-in defaults otherwise (see config/demo.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed (overrides the rig file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Point budget of the fused cloud (overrides the rig file).
    #[arg(long)]
    pub points: Option<usize>,
    /// Film this mesh (PLY, with faces) instead of the built-in person.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Scale applied to the mesh's coordinates to get metres.
    #[arg(long, default_value_t = 1.0)]
    pub mesh_scale: f64,
    /// Where the frames come from: `sim`, `recordings FILE...` (one Azure Kinect recording
    /// per camera, in rig order) or `devices` (the Azure Kinects the extrinsics file names).
    #[arg(long, num_args = 1.., default_values_t = ["sim".to_string()])]
    pub source: Vec<String>,
    /// The rig's extrinsics (from `holorig calibrate`), needed by recordings and devices.
    #[arg(long)]
    pub extrinsics: Option<PathBuf>,
    /// Play recordings as fast as the pipeline takes them instead of at recorded speed.
    #[arg(long)]
    pub as_fast_as_possible: bool,
}

/// `holorig demo`'s options.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Frames per camera (overrides the rig file).
    #[arg(long)]
    pub frames: Option<u64>,
    /// The rig file and the source.
    #[command(flatten)]
    pub rig: SourceArgs,
}

/// A file sink that also keeps the latest frame for the reconstruction.
struct Keep {
    sink: FileSink,
    latest: Arc<Mutex<Option<SlmFrame>>>,
}

impl SlmOutput for Keep {
    fn geometry(&self) -> &SlmGeometry {
        self.sink.geometry()
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.sink.present(frame)?;
        if let Ok(mut slot) = self.latest.lock() {
            match slot.as_mut() {
                Some(f) => f.clone_from(frame),
                None => *slot = Some(frame.clone()),
            }
        }
        Ok(())
    }
}

/// `frames` depth frames of the empty room per camera of `rig` (none when 0), rendered in
/// parallel.
pub fn empty_scene_frames(rig: &SimRig, frames: u32) -> Vec<Vec<DepthImage>> {
    if frames == 0 {
        return Vec::new();
    }
    let empty = rig.empty_room();
    (0..rig.cameras.len())
        .into_par_iter()
        .map(|k| {
            let mut dev = empty.device(k);
            (0..frames as u64)
                .map(|n| {
                    let mut c = Capture::default();
                    dev.render(n, &mut c);
                    c.depth
                })
                .collect()
        })
        .collect()
}

/// The pipeline configuration a rig file describes, for the given synthetic rig.
pub fn pipeline_config(file: &RigFile, rig: &SimRig) -> PipelineConfig {
    let mut grouping = GroupingConfig::for_rig(rig.grouping_offsets_us(), rig.config.fps);
    grouping.max_wait = rig.suggested_max_wait();
    pipeline_config_with(file, grouping)
}

/// The pipeline configuration a rig file describes, grouping as given.
pub fn pipeline_config_with(file: &RigFile, grouping: GroupingConfig) -> PipelineConfig {
    let f = &file.fusion;
    let h = &file.hologram;
    let geometry = HologramGeometry {
        width: h.width,
        height: h.height,
        pitch_m: h.pitch_m,
    };
    let mut hologram = HologramConfig::new(geometry, h.wavelengths_m.clone(), h.distance_m);
    hologram.fill = h.fill;
    hologram.backface_cull = h.backface_cull;
    hologram.angle_weight = h.angle_weight;
    hologram.zone = if h.zone == "full" {
        Zone::Full
    } else {
        Zone::Nyquist
    };
    PipelineConfig {
        grouping,
        fusion: FusionConfig {
            prep: PrepConfig {
                range_m: (f.range_m[0] as f32, f.range_m[1] as f32),
                bounds: Some(WorldBox::from_corners_m(f.roi_min_m, f.roi_max_m)),
                ..PrepConfig::default()
            },
            voxel_m: f.voxel_m as f32,
            point_budget: f.point_budget,
            ..FusionConfig::default()
        },
        backgrounds: Vec::new(),
        hologram,
        viewers: file
            .viewers
            .iter()
            .map(|v| ViewerConfig {
                position_m: DVec3::from_array(v.position_m),
                up: DVec3::Z,
            })
            .collect(),
        idle_slots: 0,
        queue_depth: file.pipeline.queue_depth,
        capture_timeout: Duration::from_millis(100),
        cgh_helper_threads: 0,
        fusion_threads: 0,
        start_order: Vec::new(),
    }
}

/// The synthetic rig a rig file describes, filming `mesh` (scaled to metres) or the person.
pub fn sim_rig(file: &RigFile, mesh: Option<(&Path, f64)>) -> Result<SimRig> {
    let s = &file.sim;
    let config = RigConfig {
        seed: s.seed,
        ring_radius_m: s.ring_radius_m,
        noise: if s.noise == "none" {
            DepthNoise::none()
        } else {
            DepthNoise::kinect()
        },
        pacing: if s.real_time {
            Pacing::RealTime
        } else {
            Pacing::AsFastAsPossible
        },
        frame_limit: Some(s.frames),
        ..RigConfig::default()
    };
    match mesh {
        None => SimRig::standard(config).context("building the synthetic rig"),
        Some((path, scale)) => {
            if !(scale > 0.0 && scale.is_finite()) {
                bail!("--mesh-scale {scale}: must be a positive number");
            }
            let data = read_ply_file(path)?;
            if data.faces.is_empty() {
                bail!(
                    "{}: the mesh has no faces to film (a point cloud is not a surface)",
                    path.display()
                );
            }
            let scene = Scene::from_ply(&data, scale, Motion::default());
            let raw = holorig_sim::rig::load_default_calibration()?;
            SimRig::new(config, scene, &raw).context("building the synthetic rig")
        }
    }
}

fn write_previews(rig: &SimRig, out: &Path) -> Result<()> {
    for k in 0..rig.cameras.len() {
        let mut dev = rig.device(k);
        let mut cap = Capture::default();
        dev.render(0, &mut cap);
        // Depth: near is bright, invalid is black, over the NFOV operating range.
        let (lo, hi) = (500.0, 3860.0);
        let grey: Vec<u8> = cap
            .depth
            .data_mm
            .iter()
            .map(|&d| {
                if d == 0 {
                    0
                } else {
                    (255.0 - 215.0 * ((d as f32 - lo) / (hi - lo)).clamp(0.0, 1.0)) as u8
                }
            })
            .collect();
        write_gray8(
            &out.join(format!("camera{k}_depth.png")),
            cap.depth.width,
            cap.depth.height,
            &grey,
        )?;
        if let Some(c) = &cap.color {
            let rgb: Vec<u8> = c
                .bgra
                .chunks_exact(4)
                .flat_map(|p| [p[2], p[1], p[0]])
                .collect();
            write_rgb8(
                &out.join(format!("camera{k}_color.png")),
                c.width,
                c.height,
                &rgb,
            )?;
        }
    }
    Ok(())
}

/// Capture sets fused so far.
pub fn fused_sets(r: &PipelineReport) -> u64 {
    r.stages
        .iter()
        .find(|s| s.name == "fuse")
        .map_or(0, |s| s.processed)
}

/// One line of progress: time, captures, sets fused, holograms, drops.
pub fn status_line(r: &PipelineReport) -> String {
    let sets = fused_sets(r);
    let captured: u64 = r
        .stages
        .iter()
        .filter(|s| s.name.starts_with("camera-"))
        .map(|s| s.processed)
        .sum();
    let dropped: u64 = r.stages.iter().map(|s| s.dropped).sum();
    let mut line = format!(
        "{:5.1} s  captures {captured:4}  capture sets fused {sets:3}  holograms {:3}  dropped {dropped:4}",
        r.elapsed_s, r.holograms
    );
    // Faults only when there are any, so a healthy rig's line stays short.
    let faults = fault_summary(r);
    if !faults.is_empty() {
        line += "  faults: ";
        line += &faults;
    }
    line
}

/// The faults of a report in a few words (`camera 1: 3 errors 2 stalls; display-0: 1 panic`),
/// empty when none occurred.
pub fn fault_summary(r: &PipelineReport) -> String {
    let mut parts = Vec::new();
    for (k, c) in r.cameras.iter().enumerate() {
        let counts = [
            (c.errors, "errors"),
            (c.timeouts, "timeouts"),
            (c.rejected, "rejected"),
            (c.stalls, "stalls"),
            (c.restarts, "restarts"),
        ];
        let said: Vec<String> = counts
            .iter()
            .filter(|(n, _)| *n > 0)
            .map(|(n, what)| format!("{n} {what}"))
            .collect();
        if !said.is_empty() {
            parts.push(format!("camera {k}: {}", said.join(" ")));
        }
    }
    for s in r.stages.iter().filter(|s| s.panics > 0) {
        parts.push(format!("{}: {} panics", s.name, s.panics));
    }
    if !r.stuck_threads.is_empty() {
        parts.push(format!("stuck at stop: {}", r.stuck_threads.join(", ")));
    }
    parts.join("; ")
}

/// The per-stage table of a report, on stdout.
pub fn print_table(r: &PipelineReport) {
    println!();
    println!(
        "{:<12} {:>9} {:>8} {:>9} {:>7} {:>10} {:>10} {:>11} {:>11} {:>7}",
        "stage",
        "processed",
        "dropped",
        "discarded",
        "errors",
        "p50 ms",
        "p99 ms",
        "lat p50 ms",
        "lat p99 ms",
        "queue"
    );
    for s in &r.stages {
        println!(
            "{:<12} {:>9} {:>8} {:>9} {:>7} {:>10.2} {:>10.2} {:>11.1} {:>11.1} {:>4}/{}",
            s.name,
            s.processed,
            s.dropped,
            s.discarded,
            s.errors,
            s.process_ms.0,
            s.process_ms.1,
            s.latency_ms.0,
            s.latency_ms.1,
            s.queue_max.0,
            s.queue_max.1
        );
        if let Some(e) = &s.last_error {
            println!("             last error: {e}");
        }
    }
    let faults = fault_summary(r);
    if !faults.is_empty() {
        println!("faults: {faults}");
    }
    let g = &r.grouping;
    println!(
        "capture sets: {} complete, {} incomplete emitted, {} incomplete dropped, {} late frames",
        g.complete, g.incomplete_emitted, g.incomplete_dropped, g.late
    );
    let rate = if r.cgh_busy_s > 0.0 {
        r.point_pixels as f64 / r.cgh_busy_s
    } else {
        0.0
    };
    println!(
        "CGH: {} holograms, {:.3e} point-pixels, {:.2e} point-pixels/s per busy stage, back-face culled {:.1}% of points",
        r.holograms,
        r.point_pixels as f64,
        rate,
        100.0 * r.culled_backface as f64 / (r.viewer_points_in.max(1)) as f64
    );
}

/// The rig file `args` names (the defaults without one), with the command line's overrides
/// (`frames`: frames per camera of the sim), validated.
pub fn load_rig(args: &SourceArgs, frames: Option<u64>) -> Result<RigFile> {
    let mut file = match &args.config {
        Some(p) => RigFile::load(p)?,
        None => RigFile::default(),
    };
    if let Some(n) = frames {
        file.sim.frames = n;
    }
    if let Some(s) = args.seed {
        file.sim.seed = s;
    }
    if let Some(p) = args.points {
        file.fusion.point_budget = p;
    }
    file.validate("command line")?;
    Ok(file)
}

/// A rig ready for `RunningPipeline::start`: the config -> pipeline step of `holorig demo` and
/// `holorig run`.
pub struct Prepared {
    /// One per camera, in rig order.
    pub sources: Vec<Box<dyn holorig_core::source::RgbdSource>>,
    /// Depth camera to world, per camera.
    pub extrinsics: Vec<holorig_core::transform::RigidTransform>,
    /// The pipeline's configuration.
    pub config: PipelineConfig,
    /// What was set up, one line each, for the user.
    pub summary: Vec<String>,
    /// The synthetic rig, when the source is the sim.
    pub sim: Option<SimRig>,
    /// The USB watcher and its dispatcher (devices), kept alive while the sources run.
    pub hotplug: Option<(
        crate::devices::HotplugWatcher,
        holorig_pipeline::reacquire::HotplugDispatcher,
    )>,
}

/// Where a pipeline's frames come from, from the command line (`demo`) or a rig file (`run`).
pub struct SourcePlan {
    /// Which source.
    pub spec: SourceSpec,
    /// The extrinsics file: required for recordings and devices; with the sim it replaces the
    /// ground-truth poses.
    pub extrinsics: Option<PathBuf>,
    /// How recordings are played.
    pub pacing: holorig_k4a_record::Pacing,
    /// The sim films this mesh (PLY with faces) scaled by the factor to metres, not the person.
    pub mesh: Option<(PathBuf, f64)>,
    /// Devices: serials, modes, sync roles and delays; `None` plans a chain from the extrinsics
    /// file's serials.
    pub devices: Option<holorig_k4a::rig::RigPlan>,
}

impl SourcePlan {
    /// The source the command line names (`--extrinsics` is read for recordings and devices only).
    pub fn from_args(args: &SourceArgs) -> Result<Self> {
        let spec = SourceSpec::parse(&args.source)?;
        Ok(Self {
            extrinsics: (spec != SourceSpec::Sim)
                .then(|| args.extrinsics.clone())
                .flatten(),
            spec,
            pacing: if args.as_fast_as_possible {
                holorig_k4a_record::Pacing::AsFastAsPossible
            } else {
                holorig_k4a_record::Pacing::Recorded
            },
            mesh: args.mesh.clone().map(|p| (p, args.mesh_scale)),
            devices: None,
        })
    }
}

/// The sources, extrinsics and pipeline configuration of `file` for the source `args` names.
/// `frame_limit`: frames per sim camera before its stream ends (`None`: endless, paced as the
/// rig file says).
pub fn prepare(file: &RigFile, args: &SourceArgs, frame_limit: Option<u64>) -> Result<Prepared> {
    prepare_plan(file, &SourcePlan::from_args(args)?, frame_limit)
}

/// [`prepare`] for a resolved source.
pub fn prepare_plan(
    file: &RigFile,
    plan: &SourcePlan,
    frame_limit: Option<u64>,
) -> Result<Prepared> {
    let spec = &plan.spec;
    if *spec == SourceSpec::Sim {
        let mut rig = sim_rig(file, plan.mesh.as_ref().map(|(p, s)| (p.as_path(), *s)))?;
        rig.config.frame_limit = frame_limit;
        let mut summary = vec![format!(
            "{} synthetic Azure Kinects ({}x{} depth, {}x{} colour), {} each; {} viewers, {}x{} holograms at {} um, {} wavelengths",
            rig.cameras.len(),
            rig.calibration.depth.intrinsics.width,
            rig.calibration.depth.intrinsics.height,
            rig.calibration.color.intrinsics.width,
            rig.calibration.color.intrinsics.height,
            frame_limit.map_or("endless".to_string(), |n| format!("{n} frames")),
            file.viewers.len(),
            file.hologram.width,
            file.hologram.height,
            file.hologram.pitch_m * 1e6,
            file.hologram.wavelengths_m.len()
        )];
        let mut config = pipeline_config(file, &rig);
        config.backgrounds = empty_scene_frames(&rig, file.fusion.background_frames);
        if !config.backgrounds.is_empty() {
            summary.push(format!(
                "learned each camera's background from {} frames of the empty room",
                file.fusion.background_frames
            ));
        }
        let extrinsics = match &plan.extrinsics {
            None => rig.extrinsics(),
            Some(path) => {
                summary.push(format!(
                    "camera poses from {} instead of the ground truth",
                    path.display()
                ));
                crate::sources::transforms(&crate::sources::poses(path, rig.cameras.len())?)
            }
        };
        return Ok(Prepared {
            sources: rig.sources(),
            extrinsics,
            config,
            summary,
            sim: Some(rig),
            hotplug: None,
        });
    }
    let Some(path) = plan.extrinsics.as_deref() else {
        bail!(
            "--source recordings and --source devices need --extrinsics FILE (from holorig calibrate)"
        );
    };
    let rig = match (spec, &plan.devices) {
        (SourceSpec::Recordings(files), _) => crate::sources::recordings(files, path, plan.pacing)?,
        (_, Some(devices)) => crate::sources::open_devices(
            devices,
            &crate::sources::poses(path, devices.devices.len())?,
        )
        .context("source.kind = \"devices\"")?,
        _ => crate::sources::devices(path).context("--source devices")?,
    };
    let grouping = GroupingConfig::with_offsets(rig.offsets.clone(), rig.fps);
    let mut config = pipeline_config_with(file, grouping);
    config.start_order = rig.start_order.clone();
    let RigSources {
        sources,
        extrinsics,
        names,
        hotplug,
        ..
    } = rig;
    let summary = vec![format!(
        "{} cameras ({}); {} viewers, {}x{} holograms",
        sources.len(),
        names.join("; "),
        file.viewers.len(),
        file.hologram.width,
        file.hologram.height
    )];
    Ok(Prepared {
        sources,
        extrinsics,
        config,
        summary,
        sim: None,
        hotplug,
    })
}

/// The SLM geometry of the rig file's hologram (8-bit levels).
pub fn slm_geometry(file: &RigFile) -> SlmGeometry {
    SlmGeometry {
        width: file.hologram.width,
        height: file.hologram.height,
        pixel_pitch_m: file.hologram.pitch_m,
        wavelengths_m: file.hologram.wavelengths_m.clone(),
        bit_depth: 8,
    }
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let t0 = Instant::now();
    let file = load_rig(&args.rig, args.frames)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let out = &args.out;
    let Prepared {
        sources,
        extrinsics,
        config,
        summary,
        sim,
        hotplug,
    } = prepare(&file, &args.rig, Some(file.sim.frames))?;
    for line in &summary {
        println!("holorig demo: {line}");
    }
    if let Some(rig) = &sim {
        write_previews(rig, out)?;
        println!("wrote per-camera depth and colour previews of frame 0");
    }
    let devices = SourceSpec::parse(&args.rig.source)? == SourceSpec::Devices;
    let live = sim
        .is_none()
        .then_some((hotplug, devices.then_some(file.sim.frames)));
    let geometry = slm_geometry(&file);
    let mut latest = Vec::new();
    let mut outputs: Vec<Box<dyn SlmOutput>> = Vec::new();
    for k in 0..file.viewers.len() {
        let slot = Arc::new(Mutex::new(None));
        latest.push(Arc::clone(&slot));
        let sink = FileSink::new(
            &format!("viewer{k}_hologram"),
            out,
            geometry.clone(),
            FileMode::Latest,
        )?;
        outputs.push(Box::new(Keep { sink, latest: slot }));
    }
    let pipeline = RunningPipeline::start(sources, &extrinsics, outputs, &config)?;
    let stop_after = live.as_ref().and_then(|l| l.1);
    let tty = std::io::stdout().is_terminal();
    let budget = Duration::from_secs(600);
    let started = Instant::now();
    let mut last_print = Instant::now() - Duration::from_secs(1);
    while !pipeline.is_finished() && started.elapsed() < budget {
        if let Some(n) = stop_after
            && fused_sets(&pipeline.report()) >= n
        {
            break;
        }
        if last_print.elapsed() >= Duration::from_millis(if tty { 250 } else { 2000 }) {
            let line = status_line(&pipeline.report());
            if tty {
                print!("\r{line}");
                let _ = std::io::stdout().flush();
            } else {
                println!("{line}");
            }
            last_print = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let cloud = pipeline.latest_cloud();
    let report = pipeline.wait(Duration::from_secs(30))?;
    println!("\r{}", status_line(&report));
    print_table(&report);
    if live.is_some() {
        match &report.clock {
            Some(Ok(c)) => {
                println!("clock offsets to camera 0, estimated from the first frames: {c}")
            }
            Some(Err(e)) => println!("clock offsets not estimated ({e}): sync delays used"),
            None => {}
        }
        println!("cameras reacquired after a loss: {:?}", report.reacquired);
    }
    drop(live);

    let Some((sequence, cloud)) = cloud else {
        bail!("the pipeline fused no capture set")
    };
    write_ply_file(
        &out.join("fused.ply"),
        &cloud,
        PlyFormat::BinaryLittleEndian,
    )?;
    println!(
        "wrote fused.ply: {} points from capture set {sequence}",
        cloud.len()
    );

    let g = HologramGeometry {
        width: file.hologram.width,
        height: file.hologram.height,
        pitch_m: file.hologram.pitch_m,
    };
    let mut recon = Reconstructor::new(&g, 1);
    let lut = PhaseLut::linear();
    let (mut field, mut intensity, mut grey) = (Vec::new(), Vec::new(), Vec::new());
    for (k, slot) in latest.iter().enumerate() {
        let Some(frame) = slot.lock().ok().and_then(|s| s.clone()) else {
            bail!("viewer {k} received no hologram")
        };
        let mut rgb = vec![0u8; 3 * g.pixels()];
        for (plane, &lambda) in frame.planes.iter().zip(&file.hologram.wavelengths_m) {
            field_from_phase_levels(plane, &lut, &mut field);
            recon.intensity(&field, lambda, file.hologram.distance_m, &mut intensity)?;
            tone_map(&intensity, 0.999, &mut grey);
            let ch = channel_of(lambda);
            for (i, v) in grey.iter().enumerate() {
                rgb[3 * i + ch] = rgb[3 * i + ch].max(*v);
            }
        }
        if file.hologram.wavelengths_m.len() == 1 {
            let ch = channel_of(file.hologram.wavelengths_m[0]);
            for px in rgb.chunks_exact_mut(3) {
                let v = px[ch];
                px.fill(v);
            }
        }
        write_rgb8(
            &out.join(format!("viewer{k}_reconstruction.png")),
            g.width,
            g.height,
            &rgb,
        )?;
        println!(
            "viewer {k}: hologram of capture set {} -> viewer{k}_hologram_<nm>nm.png, reconstruction at {:.1} mm -> viewer{k}_reconstruction.png",
            frame.sequence,
            file.hologram.distance_m * 1e3
        );
    }
    println!(
        "done in {:.1} s; output in {}",
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}
