//! `[cgh] gpu = true` with two window SLMs, assembled as `holorig run` assembles it, for real:
//! an X server (Xvfb), Vulkan (Mesa's lavapipe where there is no GPU), the synthetic rig. Each
//! viewer's hologram is computed, encoded and copied into its own window's texture on the GPU
//! (no host frame is made), and the pixels the X server shows for each window are the CPU f64
//! reference's phase encoding of that viewer's points, within one level on >= 99.9 % of pixels.
//!
//! Needs the Debian packages xvfb and mesa-vulkan-drivers. winit allows one event loop per
//! process, so everything runs in one test on one X server.

use holorig_cgh::Method;
use holorig_core::slm::SlmFrame;
use holorig_pipeline::viewer::HologramWorker;
use holorig_pipeline::{RunningPipeline, ViewerSink};
use holorig_slm_testing::{Capture, Xvfb};
use std::time::{Duration, Instant};
use x11rb::connection::Connection;
use x11rb::protocol::xproto::{AtomEnum, ConfigureWindowAux, ConnectionExt as _, StackMode};

const W: u32 = 128;
const H: u32 = 96;

/// Closes the windows' display connection on drop (before the X server goes).
struct DisplayGuard;

impl Drop for DisplayGuard {
    fn drop(&mut self) {
        holorig_slm::window::shutdown_display();
    }
}

/// The X window titled `title` under `parent` (depth first).
fn window_titled(capture: &Capture, parent: u32, title: &str) -> Option<u32> {
    let tree = capture.conn.query_tree(parent).ok()?.reply().ok()?;
    tree.children.into_iter().find_map(|w| {
        let named = capture
            .conn
            .get_property(false, w, AtomEnum::WM_NAME, AtomEnum::ANY, 0, 64)
            .ok()
            .and_then(|c| c.reply().ok())
            .is_some_and(|p| p.value == title.as_bytes());
        if named {
            Some(w)
        } else {
            window_titled(capture, w, title)
        }
    })
}

/// Pixels of `shown` that differ from `expected` by more than one phase level (levels wrap),
/// and those that differ at all; a pixel that is not grey counts as far off.
fn differences(shown: &[Option<u8>], expected: &[u8]) -> (usize, usize) {
    let (mut far, mut off) = (0, 0);
    for (s, &e) in shown.iter().zip(expected) {
        match s {
            Some(s) if *s == e => {}
            Some(s) => {
                off += 1;
                let d = u16::from(s.abs_diff(e));
                if d.min(256 - d) > 1 {
                    far += 1;
                }
            }
            None => {
                off += 1;
                far += 1;
            }
        }
    }
    (far, off)
}

#[test]
fn each_viewers_gpu_hologram_reaches_its_own_window_as_the_cpu_reference_encodes_it() {
    // SAFETY: this binary's only test, before any window or pipeline thread: nothing else
    // reads the environment meanwhile.
    let xvfb = unsafe { Xvfb::start_as_display(W, H) };
    let _display = DisplayGuard;
    let capture = Capture::new(&xvfb.display);

    let dir = holorig_core::scratch::ScratchDir::new("gpu-windows").expect("scratch directory");
    let path = dir.join("rig.toml");
    // A light rig: two cameras looping one noise-free frame, so that every fused cloud is the
    // same and the windows keep showing one hologram per viewer.
    std::fs::write(
        &path,
        format!(
            "[source.sim]\nframes = 0\nloop_frames = 1\nazimuths_deg = [45.0, 225.0]\nnoise = \"none\"\n\
             [fusion]\nbackground_frames = 0\npoint_budget = 1500\n\
             [hologram]\nwidth = {W}\nheight = {H}\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
             [cgh]\nmethod = \"fast\"\ngpu = true\n\
             [[viewers]]\nname = \"left\"\nposition_m = [1.0, 0.0, 1.0]\n\
             [[viewers]]\nname = \"right\"\nposition_m = [0.0, 1.0, 1.2]\n\
             [[slms]]\noutput = \"window\"\n[[slms]]\noutput = \"window\"\n\
             [metrics]\nenabled = false\n"
        ),
    )
    .expect("rig file");
    let rig = holorig_rig::load(Some(&path)).expect("the rig file loads");
    let mut prepared = holorig_rig::prepare(&rig).expect("the rig is assembled");
    let (sinks, lines) = holorig_rig::slm_sinks(&rig, &prepared, false).expect("the SLMs open");
    assert_eq!(lines.len(), 2, "{lines:?}");
    assert!(
        sinks.iter().all(|s| matches!(s, ViewerSink::Device(_))),
        "{sinks:?}"
    );
    let sources = std::mem::take(&mut prepared.sources);
    let pipeline = RunningPipeline::start(sources, &prepared.extrinsics, sinks, &prepared.config)
        .expect("the pipeline starts");
    let t0 = Instant::now();
    while pipeline.holograms() < 6 {
        assert!(
            t0.elapsed() < Duration::from_secs(120) && !pipeline.is_finished(),
            "holograms: {:?}",
            pipeline.report().stages
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // No round trip: the device slots have no host frames at all.
    assert_eq!(pipeline.pool_stats().frames_created, 0);
    let cloud = pipeline.latest_cloud().expect("a fused cloud");

    // What each viewer should see: its points through the CPU's f64 reference, encoded by the
    // same LUTs on the CPU.
    let config = &prepared.config;
    let mut reference = config.hologram.clone();
    reference.engine.method = Method::Reference;
    let expected: Vec<Vec<u8>> = (0..2)
        .map(|k| {
            let mut worker =
                HologramWorker::new(config.viewers[k].clone(), reference.clone(), 4096)
                    .expect("reference worker");
            let mut frame = SlmFrame::default();
            worker.render(&cloud, k, &mut frame).expect("reference");
            frame.planes.swap_remove(0)
        })
        .collect();
    assert_ne!(
        expected[0], expected[1],
        "the viewers see different holograms"
    );

    // Both windows cover the one monitor: raise each in turn and read what the screen shows
    // (its next hologram redraws it).
    for (k, title) in ["left", "right"].into_iter().enumerate() {
        let id = window_titled(&capture, capture.root, title)
            .unwrap_or_else(|| panic!("no window titled {title}"));
        capture
            .conn
            .configure_window(id, &ConfigureWindowAux::new().stack_mode(StackMode::ABOVE))
            .expect("raise");
        capture.conn.flush().expect("flush");
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let shown = capture.grey(0, 0, W, H);
            let (far, off) = differences(&shown, &expected[k]);
            if far == 0 && off * 1000 <= expected[k].len() {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "viewer {k} ({title}): {far} pixels more than one level off, {off} off, of {}",
                expected[k].len()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let report = pipeline.stop().expect("the pipeline stops");
    for s in &report.stages {
        assert_eq!(s.errors, 0, "{s:?}");
    }
    assert!(report.point_pixels > 0, "the GPU's work is counted");
    // No display stages: the CGH stages show the holograms, and their latency is the
    // capture-to-SLM latency.
    assert!(!report.stages.iter().any(|s| s.name.starts_with("display-")));
    assert_eq!(report.shown_latency().count(), report.holograms);
}
