//! From a rig file (`holorig_config::Rig`, the schema of config/rig.toml) to what
//! `RunningPipeline::start` takes: the sources and the pipeline's configuration. What the
//! pipeline cannot do is refused by the rig file's validation, so `holorig check-config` and
//! `holorig run` accept the same files.

use crate::{Context, Result, RigError};
use glam::DVec3;
use holorig_cgh::{
    CpuEngines, EngineFactory, EngineSettings, HologramGeometry, IncrementalConfig, Method,
    OcclusionCull,
};
use holorig_cgh_gpu::{Gpu, GpuEngines};
use holorig_config::Rig;
use holorig_config::rig::{CameraSection, Incremental, Noise, SourceKind};
use holorig_core::capture::{Capture, DepthImage};
use holorig_core::ply::read_ply_file;
use holorig_core::source::RgbdSource;
use holorig_core::transform::RigidTransform;
use holorig_fusion::prep::background::WorldBox;
use holorig_fusion::{FusionConfig, PrepConfig};
use holorig_k4a::rig::{RigPlan, start_order};
use holorig_k4a::{ColorConfig, DeviceConfig, Fps};
use holorig_pipeline::PipelineConfig;
use holorig_pipeline::group::GroupingConfig;
use holorig_pipeline::viewer::{HologramConfig, ViewerConfig};
use holorig_sim::scene::{Motion, Scene};
use holorig_sim::{DepthNoise, RigConfig, SimRig};
use rayon::prelude::*;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The default rig file, compiled in: `holorig run` without `--config` runs it from anywhere.
pub const DEFAULT_RIG: &str = include_str!("../../../config/rig.toml");

/// The name the built-in rig file has in messages (its relative paths: the working directory).
pub const DEFAULT_RIG_NAME: &str = "rig.toml (built in)";

/// The rig file at `path`, or the built-in one; every error located (FILE:LINE:COL: key: ...).
pub fn load(path: Option<&Path>) -> Result<Rig> {
    let r = match path {
        Some(p) => Rig::load(p),
        None => Rig::parse(DEFAULT_RIG, Path::new(DEFAULT_RIG_NAME)),
    };
    r.map_err(|errors| {
        let n = errors.0.len();
        RigError::File(format!(
            "{errors}\n{}: {n} error{} in the rig file",
            path.map_or(DEFAULT_RIG_NAME.into(), |p| p.display().to_string()),
            if n == 1 { "" } else { "s" }
        ))
    })
}

/// An error about `key`, located where the file sets it.
pub(crate) fn at(rig: &Rig, key: &str, message: impl Into<String>) -> RigError {
    RigError::Located(rig.error_at(key, message.into()))
}

/// The device configuration of a `[[cameras]]` entry.
pub fn device_config(c: &CameraSection) -> Option<DeviceConfig> {
    Some(DeviceConfig {
        depth: Some(c.depth_mode),
        color: Some(ColorConfig {
            format: c.color_format,
            resolution: c.color_resolution,
        }),
        fps: Fps::from_hz(c.fps)?,
        sync: c.sync,
        depth_delay_off_color_us: c.depth_delay_off_color_us,
        subordinate_delay_off_master_us: c.subordinate_delay_off_master_us,
        ..DeviceConfig::default()
    })
}

/// The `[[cameras]]` as a rig plan: each device with its own modes, role and delays (as the
/// file gives them, not staggered), subordinates started before the master.
pub fn device_plan(rig: &Rig) -> Result<RigPlan> {
    let mut devices = Vec::with_capacity(rig.cameras.len());
    for (i, c) in rig.cameras.iter().enumerate() {
        let config = device_config(c).ok_or_else(|| {
            at(
                rig,
                &format!("cameras[{i}].fps"),
                "allowed values are 5, 15, 30",
            )
        })?;
        config
            .validate()
            .map_err(|e| at(rig, &format!("cameras[{i}]"), e.to_string()))?;
        devices.push((c.serial.clone(), config));
    }
    let roles: Vec<_> = devices.iter().map(|(_, c)| c.sync).collect();
    Ok(RigPlan {
        start_order: start_order(&roles),
        devices,
    })
}

/// A rig ready for `RunningPipeline::start`.
pub struct Prepared {
    /// One per camera, in rig order.
    pub sources: Vec<Box<dyn RgbdSource>>,
    /// Depth camera to world, per camera.
    pub extrinsics: Vec<RigidTransform>,
    /// The pipeline's configuration.
    pub config: PipelineConfig,
    /// What was set up, one line each, for the user.
    pub summary: Vec<String>,
    /// The GPU the holograms are computed on (`[cgh] gpu = true`), where SLM windows open too.
    pub gpu: Option<Gpu>,
    /// The USB watcher and its dispatcher (devices), kept alive while the sources run.
    pub hotplug: Option<(
        holorig_usb::HotplugWatcher,
        holorig_pipeline::reacquire::HotplugDispatcher,
    )>,
    /// Per viewer slot: its SLM hangs off another host of a split rig (not opened here).
    pub remote_slots: Vec<bool>,
}

/// The synthetic rig `[source.sim]` describes, filming its mesh (scaled to metres) or the
/// built-in person; its cameras end after `frames` frames (0: endless).
pub fn sim_rig(rig: &Rig) -> Result<SimRig> {
    let s = &rig.source.sim;
    let config = RigConfig {
        seed: s.seed,
        ring_radius_m: s.ring_radius_m,
        azimuths_deg: s.azimuths_deg.clone(),
        noise: match s.noise {
            Noise::None => DepthNoise::none(),
            Noise::Kinect => DepthNoise::kinect(),
        },
        pacing: if s.real_time {
            holorig_sim::Pacing::RealTime
        } else {
            holorig_sim::Pacing::AsFastAsPossible
        },
        frame_limit: (s.frames > 0).then_some(s.frames),
        ..RigConfig::default()
    };
    let Some(path) = &s.mesh else {
        return Ok(SimRig::standard(config).context("building the synthetic rig")?);
    };
    let data = read_ply_file(path).map_err(|e| at(rig, "source.sim.mesh", e.to_string()))?;
    if data.faces.is_empty() {
        return Err(at(
            rig,
            "source.sim.mesh",
            format!(
                "{}: the mesh has no faces to film (a point cloud is not a surface)",
                path.display()
            ),
        ));
    }
    let scene = Scene::from_ply(&data, s.mesh_scale, Motion::default());
    let raw = holorig_sim::rig::load_default_calibration()?;
    Ok(SimRig::new(config, scene, &raw).context("building the synthetic rig")?)
}

/// `frames` depth frames of the empty room per camera of `rig` (none when 0), rendered in
/// parallel: what each camera's background model is learned from.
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

/// The pipeline configuration `rig` describes, grouping as given.
pub fn pipeline_config(rig: &Rig, grouping: GroupingConfig) -> PipelineConfig {
    let f = &rig.fusion;
    let h = &rig.hologram;
    let g = &rig.cgh;
    let geometry = HologramGeometry {
        width: h.width,
        height: h.height,
        pitch_m: h.pitch_m,
    };
    let mut hologram = HologramConfig::new(geometry, h.wavelengths_m.clone(), h.distance_m);
    hologram.fill = h.fill;
    hologram.backface_cull = g.cull.backface();
    hologram.angle_weight = g.angle_weight;
    hologram.occlusion = g
        .cull
        .occlusion()
        .then(|| OcclusionCull::for_pitch(h.pitch_m, g.cull_cell_px));
    hologram.engine = EngineSettings {
        method: g.method,
        zone: g.zone,
        wrp_distance_m: g.wrp_distance_m,
        layers: g.layers,
        min_psnr_db: g.min_psnr_db,
        auto_refresh_s: g.auto_refresh_s,
    };
    hologram.encoding = g.encoding;
    let kept = |min_psnr_db| IncrementalConfig {
        full_every: g.incremental_full_every,
        min_psnr_db,
        ..IncrementalConfig::default()
    };
    hologram.incremental = match g.incremental {
        Incremental::Off => None,
        Incremental::On => Some(kept(None)),
        // Kept fields are the fast kernel's on the CPU: other engines recompute.
        Incremental::Auto => {
            (g.method == Method::Fast && !g.gpu).then(|| kept(Some(g.min_psnr_db)))
        }
    };
    let p = &rig.pipeline;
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
        depth_corrections: Vec::new(),
        hologram,
        viewers: rig
            .viewers
            .iter()
            .map(|v| ViewerConfig {
                // Validation guarantees a position (fixed, or a live viewer's start).
                position_m: DVec3::from_array(v.position_m.unwrap_or_default()),
                up: DVec3::Z,
            })
            .collect(),
        // SLMs beyond the viewers start idle: slots for viewers added through the control
        // endpoint.
        idle_slots: rig.slms.len().saturating_sub(rig.viewers.len()),
        queue_depth: p.queue_depth,
        capture_timeout: Duration::from_micros(p.capture_timeout_us),
        // The CGH's pool works beside the per-viewer stage threads (its 0 means cores - 1).
        cgh_helper_threads: if p.threads > 0 {
            (p.threads - 1).max(1)
        } else {
            0
        },
        fusion_threads: p.threads,
        start_order: Vec::new(),
        engines: std::sync::Arc::new(holorig_cgh::CpuEngines),
    }
}

/// The capture-set grouping of the synthetic rig's cameras, `looped` or rendered live.
pub fn sim_grouping(sim: &SimRig, looped: bool) -> GroupingConfig {
    let fps = sim.config.fps;
    let mut grouping = GroupingConfig::for_rig(sim.grouping_offsets_us(), fps);
    // Looped cameras deliver on time, as a real rig's do: a set waits for its late frames a few
    // periods, not the seconds live rendering needs.
    grouping.max_wait = if looped {
        Duration::from_secs_f64(4.0 / fps)
    } else {
        sim.suggested_max_wait()
    };
    grouping
}

/// The sources, extrinsics and pipeline configuration of `rig`.
/// The sources and the pipeline's configuration, computing on the CPU.
fn prepare_sources(rig: &Rig) -> Result<Prepared> {
    let h = &rig.hologram;
    if rig.source.kind == SourceKind::Sim {
        let sim = sim_rig(rig)?;
        let s = &rig.source.sim;
        let fps = sim.config.fps;
        let mut config = pipeline_config(rig, sim_grouping(&sim, s.loop_frames > 0));
        let started = Instant::now();
        config.backgrounds = empty_scene_frames(&sim, rig.fusion.background_frames);
        let sources = if s.loop_frames > 0 {
            sim.looped_sources(s.loop_frames as usize)
        } else {
            sim.sources()
        };
        let mut summary = vec![format!(
            "{} synthetic Azure Kinects ({}x{} depth, {}x{} colour), {}, {}; {} viewers, {}x{} holograms at {} um, {} wavelengths",
            sim.cameras.len(),
            sim.calibration.depth.intrinsics.width,
            sim.calibration.depth.intrinsics.height,
            sim.calibration.color.intrinsics.width,
            sim.calibration.color.intrinsics.height,
            if s.frames > 0 {
                format!("{} frames each", s.frames)
            } else {
                "endless".to_string()
            },
            if s.loop_frames > 0 {
                format!(
                    "{} frames pre-rendered and looped at {fps} fps",
                    s.loop_frames
                )
            } else {
                "rendered live".to_string()
            },
            rig.viewers.len(),
            h.width,
            h.height,
            h.pitch_m * 1e6,
            h.wavelengths_m.len()
        )];
        if !config.backgrounds.is_empty() || s.loop_frames > 0 {
            summary.push(format!(
                "rendered {} empty-room frames (background model) and {} looped frames per camera in {:.1} s",
                rig.fusion.background_frames,
                s.loop_frames,
                started.elapsed().as_secs_f64()
            ));
        }
        let extrinsics = match &rig.extrinsics {
            None => sim.extrinsics(),
            Some(path) => {
                summary.push(format!(
                    "camera poses from {} instead of the ground truth",
                    path.display()
                ));
                let e = crate::sources::poses(path, sim.cameras.len())?;
                config.depth_corrections = e.depth_corrections();
                summary.extend(crate::sources::depth_summary(
                    path,
                    &config.depth_corrections,
                ));
                crate::sources::transforms(&e)
            }
        };
        return Ok(Prepared {
            sources,
            extrinsics,
            config,
            summary,
            gpu: None,
            hotplug: None,
            remote_slots: Vec::new(),
        });
    }
    let path = rig
        .extrinsics
        .as_deref()
        .context("validated: recordings and devices have an extrinsics file")?;
    let opened = match rig.source.kind {
        SourceKind::Recordings => crate::sources::recordings(
            &rig.source.recordings.files,
            path,
            rig.source.recordings.pacing,
        )?,
        _ => {
            let devices = device_plan(rig)?;
            crate::sources::open_devices(
                &devices,
                &crate::sources::poses(path, devices.devices.len())?,
            )
            .context("source.kind = \"devices\"")?
        }
    };
    let grouping = GroupingConfig::with_offsets(opened.offsets.clone(), opened.fps);
    let mut config = pipeline_config(rig, grouping);
    config.start_order = opened.start_order.clone();
    config.depth_corrections = opened.depth_corrections.clone();
    let mut summary = vec![format!(
        "{} cameras ({}); {} viewers, {}x{} holograms",
        opened.sources.len(),
        opened.names.join("; "),
        rig.viewers.len(),
        h.width,
        h.height
    )];
    summary.extend(crate::sources::depth_summary(
        path,
        &config.depth_corrections,
    ));
    Ok(Prepared {
        sources: opened.sources,
        extrinsics: opened.extrinsics,
        config,
        summary,
        gpu: None,
        hotplug: opened.hotplug,
        remote_slots: Vec::new(),
    })
}

/// A CGH host of a split rig: no cameras, the pipeline's configuration for the holograms.
fn prepare_cgh_host(rig: &Rig, split: &crate::distribute::Split) -> Prepared {
    let h = &rig.hologram;
    let fusion = split.spec.fusion_host().map_or("?", |f| f.name.as_str());
    let local = split.local_slots(rig.slms.len());
    Prepared {
        sources: Vec::new(),
        extrinsics: Vec::new(),
        config: pipeline_config(rig, GroupingConfig::for_rig(Vec::new(), 30.0)),
        summary: vec![format!(
            "host {} of rig {:?}: clouds from host {fusion}; viewer slots {local:?} of {}, {}x{} holograms",
            split.host.name,
            split.spec.rig,
            rig.slms.len(),
            h.width,
            h.height
        )],
        gpu: None,
        hotplug: None,
        remote_slots: Vec::new(),
    }
}

/// A rig ready for `RunningPipeline::start` (see [`Prepared`]): its sources, and the
/// holograms computed where `[cgh]` says (`gpu = true`: on the adapter `gpu_adapter` or
/// `HOLORIG_GPU_ADAPTER` names, or the best one).
pub fn prepare(rig: &Rig) -> Result<Prepared> {
    prepare_for(rig, None)
}

/// [`prepare`] for this host's part of a split rig (`split`; `None`: the whole rig): a CGH
/// host gets no cameras, and every host's slots computed elsewhere are marked remote.
pub fn prepare_for(rig: &Rig, split: Option<&crate::distribute::Split>) -> Result<Prepared> {
    let mut p = match split {
        Some(s) if !s.is_fusion() => prepare_cgh_host(rig, s),
        _ => prepare_sources(rig)?,
    };
    if let Some(s) = split {
        p.remote_slots = (0..rig.slms.len()).map(|k| !s.slm_here(k)).collect();
        if s.is_fusion() {
            p.summary.push(format!(
                "host {} of rig {:?}: cameras and fusion here, viewer slots {:?} here, the others on {}",
                s.host.name,
                s.spec.rig,
                s.local_slots(rig.slms.len()),
                s.peers()
                    .iter()
                    .map(|h| format!("{} {:?}", h.name, h.viewers))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
    let g = &rig.cgh;
    let engines: Arc<dyn EngineFactory> = if g.gpu {
        let gpu = match &g.gpu_adapter {
            Some(name) => Gpu::open(Some(name)),
            None => Gpu::from_env(),
        }
        .map_err(|e| at(rig, "cgh.gpu", e.to_string()))?;
        p.gpu = Some(gpu.clone());
        Arc::new(GpuEngines::new(gpu))
    } else {
        Arc::new(CpuEngines)
    };
    let on = if g.gpu && g.method == Method::Auto {
        format!("{} (fast, wrp) and the CPU (the others)", engines.device())
    } else if g.gpu && !GpuEngines::on_gpu(g.method) {
        format!("CPU (the GPU has no {} kernel)", g.method)
    } else {
        engines.device()
    };
    p.summary.push(format!(
        "CGH {} on {on}, {} encoding, cull {}",
        p.config.hologram.engine, g.encoding, g.cull
    ));
    p.config.engines = engines;
    Ok(p)
}

/// A viewer's name: its `name`, or `viewerK`.
pub fn viewer_name(rig: &Rig, k: usize) -> String {
    rig.viewers
        .get(k)
        .and_then(|v| v.name.clone())
        .unwrap_or_else(|| format!("viewer{k}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::scratch;

    #[test]
    fn cameras_become_a_plan_with_their_modes_roles_and_delays() {
        let dir = scratch("plan");
        let ext = dir.join("extrinsics.toml");
        let e = holorig_config::extrinsics::Extrinsics {
            reference_camera: 0,
            world_frame: "camera 0's depth frame".into(),
            solver: "test".into(),
            iterations: 0,
            date: "2026-01-01T00:00:00Z".into(),
            cameras: (0..2)
                .map(|k| holorig_config::extrinsics::CameraExtrinsics {
                    index: k,
                    serial: Some(format!("00000{k}")),
                    rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    translation_m: [k as f64, 0.0, 0.0],
                    residual_mean_mm: 0.0,
                    residual_max_mm: 0.0,
                    corners_used: 0,
                    depth_correction: None,
                })
                .collect(),
        };
        e.save(&ext).unwrap();
        let text = "extrinsics = \"extrinsics.toml\"\n[source]\nkind = \"devices\"\n\
            [[cameras]]\nserial = \"000000\"\nsync = \"master\"\nfps = 15\n\
            depth_mode = \"WFOV_UNBINNED\"\n\
            [[cameras]]\nserial = \"000001\"\nsync = \"subordinate\"\nfps = 15\n\
            subordinate_delay_off_master_us = 500\ncolor_format = \"MJPG\"\n";
        let rig = Rig::parse(text, &dir.join("rig.toml")).expect("valid");
        let plan = device_plan(&rig).unwrap();
        assert_eq!(plan.start_order, vec![1, 0]);
        let (s0, c0) = &plan.devices[0];
        let (s1, c1) = &plan.devices[1];
        assert_eq!((s0.as_str(), s1.as_str()), ("000000", "000001"));
        assert_eq!(c0.sync, holorig_k4a::SyncRole::Master);
        assert_eq!(c0.fps, Fps::Fps15);
        assert_eq!(c0.depth, Some(holorig_k4a::config::DepthMode::WfovUnbinned));
        assert_eq!(c1.sync, holorig_k4a::SyncRole::Subordinate);
        assert_eq!(c1.subordinate_delay_off_master_us, 500);
        assert_eq!(
            c1.color.map(|c| c.format),
            Some(holorig_k4a::ColorFormat::Mjpg)
        );
        assert_eq!(plan.trigger_offsets_us()[1], 500);
    }

    /// The extrinsics file's depth corrections reach the fusion's configuration, camera by
    /// camera, and the start-up summary says what they take out.
    #[test]
    fn the_extrinsics_depth_corrections_reach_the_pipeline() {
        let dir = scratch("depth");
        let text = "[source.sim]\nframes = 0\nazimuths_deg = [45.0]\n\
            [fusion]\nbackground_frames = 0\n[metrics]\nenabled = false\n";
        let path = dir.join("rig.toml");
        // The sim's own poses first, then the same rig with them in an extrinsics file.
        let sim = sim_rig(&Rig::parse(text, &path).expect("valid")).expect("sim rig");
        let cameras = sim
            .extrinsics()
            .iter()
            .enumerate()
            .map(|(k, t)| holorig_config::extrinsics::CameraExtrinsics {
                index: k,
                serial: None,
                rotation: t.rotation_row_major(),
                translation_m: t.translation_m.to_array(),
                residual_mean_mm: 0.0,
                residual_max_mm: 0.0,
                corners_used: 0,
                depth_correction: (k == 1).then_some(holorig_config::extrinsics::DepthCorrection {
                    offset_mm: 1.5,
                    scale: -0.0004,
                }),
            })
            .collect();
        holorig_config::extrinsics::Extrinsics {
            reference_camera: 0,
            world_frame: "camera 0's depth frame".into(),
            solver: "test".into(),
            iterations: 0,
            date: "2026-01-01T00:00:00Z".into(),
            cameras,
        }
        .save(&dir.join("extrinsics.toml"))
        .unwrap();
        let rig =
            Rig::parse(&format!("extrinsics = \"extrinsics.toml\"\n{text}"), &path).expect("valid");
        let p = prepare(&rig).expect("prepared");
        let d = &p.config.depth_corrections;
        assert_eq!(d.len(), 2);
        assert!(d[0].is_none());
        assert!((d[1].offset_m - 0.0015).abs() < 1e-12 && (d[1].scale + 0.0004).abs() < 1e-15);
        assert!(
            p.summary
                .iter()
                .any(|l| l.contains("depth corrected") && l.contains("1: +1.50 mm, -0.040 %")),
            "{:?}",
            p.summary
        );
    }
}
