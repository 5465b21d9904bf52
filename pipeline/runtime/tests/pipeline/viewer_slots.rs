//! Viewer slots of a running pipeline: a viewer added into an idle slot makes that slot's SLM
//! output receive holograms, a moved one changes them, a removed one makes them stop, and a
//! slot's kept incremental field never outlives its viewer.

use glam::DVec3;
use holorig_cgh::{HologramGeometry, IncrementalConfig};
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_k4a_calibration::DepthMode;
use holorig_pipeline::group::GroupingConfig;
use holorig_pipeline::viewer::HologramConfig;
use holorig_pipeline::{PipelineConfig, RunningPipeline, ViewerError, ViewerSlotInfo};
use holorig_sim::scene::{Motion, ObjectGeometry, Scene, person};
use holorig_sim::{DepthNoise, Pacing, RigConfig, SimRig};
use std::hash::{DefaultHasher, Hash, Hasher};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const SIDE: u32 = 48;

/// What one output has shown: frames, the last frame's viewer index, and per capture set
/// (sequence) a hash of the frame's planes.
#[derive(Clone, Debug, Default)]
struct Shown {
    frames: u64,
    viewer: usize,
    hashes: Vec<(u64, u64)>,
}

impl Shown {
    /// A capture set after `after` (a sequence number) both outputs showed: its sequence and
    /// the two frames' hashes.
    fn common(&self, other: &Shown, after: u64) -> Option<(u64, u64, u64)> {
        self.hashes.iter().find_map(|&(q, h)| {
            let g = other.hashes.iter().find(|(p, _)| *p == q)?.1;
            (q > after).then_some((q, h, g))
        })
    }
}

struct Recording {
    geometry: SlmGeometry,
    shown: Arc<Mutex<Shown>>,
}

impl SlmOutput for Recording {
    fn geometry(&self) -> &SlmGeometry {
        &self.geometry
    }

    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.check_frame("recording", frame)?;
        let mut h = DefaultHasher::new();
        frame.planes.hash(&mut h);
        let mut s = self.shown.lock().unwrap();
        s.frames += 1;
        s.viewer = frame.viewer;
        s.hashes.push((frame.sequence, h.finish()));
        Ok(())
    }
}

/// A still, noise-free person (every capture set fuses to the same cloud), one viewer in slot
/// 0 and `idle` idle slots after it.
fn start(
    idle: usize,
    incremental: Option<IncrementalConfig>,
) -> (RunningPipeline, Vec<Arc<Mutex<Shown>>>) {
    let raw = holorig_sim::rig::load_default_calibration().expect("calibration");
    let rig = SimRig::new(
        RigConfig {
            depth_mode: DepthMode::NfovBinned,
            color_resolution: None,
            noise: DepthNoise::none(),
            pacing: Pacing::AsFastAsPossible,
            seed: 3,
            // Four cameras: enough for a person, quick to render.
            azimuths_deg: vec![0.0, 180.0],
            ..RigConfig::default()
        },
        Scene::new(
            ObjectGeometry::Primitives(person()),
            Motion::still(0.4),
            2.2,
            2.8,
        ),
        &raw,
    )
    .expect("rig");
    let mut grouping = GroupingConfig::for_rig(rig.grouping_offsets_us(), rig.config.fps);
    grouping.max_wait = rig.suggested_max_wait();
    let geometry = HologramGeometry {
        width: SIDE,
        height: SIDE,
        pitch_m: 8e-6,
    };
    let mut hologram = HologramConfig::new(geometry, vec![520e-9], 0.02);
    hologram.incremental = incremental;
    let config = PipelineConfig {
        idle_slots: idle,
        ..crate::common::config(grouping, 1500, hologram, &[DVec3::new(1.0, 0.0, 1.0)])
    };
    let shown: Vec<_> = (0..=idle).map(|_| Arc::default()).collect();
    let outputs = shown
        .iter()
        .map(|s| {
            Box::new(Recording {
                geometry: SlmGeometry {
                    width: SIDE,
                    height: SIDE,
                    pixel_pitch_m: 8e-6,
                    wavelengths_m: vec![520e-9],
                    bit_depth: 8,
                },
                shown: Arc::clone(s),
            }) as Box<dyn SlmOutput>
        })
        .collect();
    let pipeline =
        RunningPipeline::start(rig.sources(), &rig.extrinsics(), outputs, &config).expect("start");
    (pipeline, shown)
}

fn get(s: &Arc<Mutex<Shown>>) -> Shown {
    s.lock().unwrap().clone()
}

/// Wait (at most two minutes: the synthetic cameras render slowly on a busy machine) until output `s` has shown
/// `n` more frames than `from`.
fn wait_frames(what: &str, s: &Arc<Mutex<Shown>>, from: u64, n: u64) -> Shown {
    let t0 = Instant::now();
    loop {
        let now = get(s);
        if now.frames >= from + n {
            return now;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "{what}: {} frames, waited for {}",
            now.frames,
            from + n
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_viewer_added_moved_and_removed_starts_changes_and_stops_its_outputs_frames() {
    let (pipeline, shown) = start(1, None);
    let p0 = DVec3::new(1.0, 0.0, 1.0);
    assert_eq!(
        pipeline.viewers(),
        vec![
            ViewerSlotInfo {
                slot: 0,
                active: true,
                position_m: p0,
                generation: 0,
                auto: None,
            },
            ViewerSlotInfo {
                slot: 1,
                active: false,
                position_m: DVec3::ZERO,
                generation: 0,
                auto: None,
            },
        ]
    );
    assert_eq!(pipeline.viewer_count(), 1);
    let s0 = wait_frames("slot 0 at start", &shown[0], 0, 3);
    assert_eq!(get(&shown[1]).frames, 0, "an idle slot shows nothing");
    // The idle slot's CGH stage got no cloud (it costs no point-pixels).
    let report = pipeline.report();
    let cgh1 = report.stages.iter().find(|s| s.name == "cgh-1").unwrap();
    assert_eq!((cgh1.received, cgh1.processed), (0, 0), "{cgh1:?}");
    assert!(report.holograms >= s0.frames);

    let p1 = DVec3::new(-0.5, 1.0, 1.2);
    assert_eq!(pipeline.add_viewer(p1), Ok(1));
    assert_eq!(
        pipeline.add_viewer(p1),
        Err(ViewerError::NoFreeSlot { slots: 2 })
    );
    let first = wait_frames("slot 1 after the add", &shown[1], 0, 2);
    assert_eq!(first.viewer, 1, "slot 1's frames are viewer 1's");
    // Same capture set, another position: another hologram.
    let (q, h1, h0) = first
        .common(&get(&shown[0]), 0)
        .expect("both outputs showed a capture set");
    assert_ne!(
        h1, h0,
        "capture set {q}: viewer 1 at p1 sees what viewer 0 sees"
    );

    // Moved onto viewer 0: from then on the same capture set makes the same hologram.
    pipeline.set_viewer_position(1, p0).unwrap();
    let at_move = get(&shown[1]).frames;
    // Frames of the old position may still come: up to one being computed, two queued for the
    // CGH, two queued for the output and one being shown; the 7th on is the new position's.
    let moved = wait_frames("slot 1 after the move", &shown[1], at_move, 8);
    let after = moved.hashes[moved.hashes.len() - 3].0;
    let t0 = Instant::now();
    let (q, h1, h0) = loop {
        if let Some(c) = get(&shown[1]).common(&get(&shown[0]), after) {
            break c;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no common capture set"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(
        h1, h0,
        "capture set {q}: the moved viewer sees what viewer 0 sees"
    );
    let nan = DVec3::new(f64::NAN, 0.0, 1.0);
    assert!(matches!(
        pipeline.set_viewer_position(1, nan),
        Err(ViewerError::Position { .. })
    ));
    assert!(matches!(
        pipeline.add_viewer(nan),
        Err(ViewerError::Position { .. })
    ));
    // The same rule as the rig file's and the feeds': within 100 m of the origin.
    let far = DVec3::new(0.0, 250.0, 1.0);
    let e = pipeline.add_viewer(far).unwrap_err();
    assert_eq!(
        e.to_string(),
        "position [0, 250, 1] m: coordinate 1 (y) is 250 m, beyond 100 m of the world origin"
    );
    assert_eq!(
        pipeline.set_viewer_position(7, p1),
        Err(ViewerError::NoSuchSlot { slot: 7, slots: 2 })
    );

    pipeline.remove_viewer(1).unwrap();
    assert_eq!(
        pipeline.remove_viewer(1),
        Err(ViewerError::Idle { slot: 1 })
    );
    assert_eq!(
        pipeline.set_viewer_position(1, p1),
        Err(ViewerError::Idle { slot: 1 })
    );
    assert_eq!(pipeline.viewer_count(), 1);
    // Frames in flight when it was removed drain; then slot 1 shows nothing new while slot 0
    // goes on.
    let s0 = get(&shown[0]);
    let s0 = wait_frames("slot 0 after the remove", &shown[0], s0.frames, 3);
    let stopped = get(&shown[1]).frames;
    wait_frames("slot 0 later", &shown[0], s0.frames, 5);
    assert_eq!(
        get(&shown[1]).frames,
        stopped,
        "a removed viewer's slot shows nothing new"
    );

    let report = pipeline.stop().expect("stop");
    assert_eq!((report.viewers_added, report.viewers_removed), (1, 1));
}

#[test]
fn a_new_viewer_in_a_slot_starts_from_a_full_field() {
    let incremental = IncrementalConfig {
        full_every: 1_000_000,
        ..IncrementalConfig::default()
    };
    let (pipeline, shown) = start(0, Some(incremental));
    assert_eq!(
        pipeline.add_viewer(DVec3::ONE),
        Err(ViewerError::NoFreeSlot { slots: 1 })
    );
    let s = wait_frames("at start", &shown[0], 0, 4);
    // A still scene's field is kept. On a loaded machine a camera can miss a capture set's
    // window, and that set's cloud (one camera short) is a real change: wait until two sets in
    // a row fused alike rather than counting on the first four.
    let t0 = Instant::now();
    let before = loop {
        let u = pipeline.report().field_updates;
        if u.unchanged >= 2 {
            break u;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "a still scene's field is kept: {u:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    // The same position again: without a reset the kept field would count as up to date.
    pipeline.remove_viewer(0).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let stopped = get(&shown[0]).frames;
    assert_eq!(pipeline.add_viewer(DVec3::new(1.0, 0.0, 1.0)), Ok(0));
    wait_frames("after the re-add", &shown[0], stopped.max(s.frames), 2);
    let after = pipeline.report().field_updates;
    assert!(
        after.full > before.full,
        "the new viewer's field was computed in full: {before:?} then {after:?}"
    );
    pipeline.stop().expect("stop");
}
