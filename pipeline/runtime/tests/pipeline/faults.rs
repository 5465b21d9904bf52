//! Faults injected through the same traits the real parts implement ([`FaultySource`],
//! [`FaultyOutput`]) into a running four-camera pipeline: for each, the pipeline keeps running,
//! the other cameras' frames keep forming (incomplete) sets, the fault is counted in the
//! report, and once it is over complete sets return. A panicking SLM output is restarted and
//! shows later frames; a blocked one does not hold the other viewer back, and stopping with
//! one blocked returns at the deadline, naming it.

use glam::DVec3;
use holorig_cgh::HologramGeometry;
use holorig_core::capture::Capture;
use holorig_core::scratch::ScratchDir;
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_core::source::RgbdSource;
use holorig_k4a_calibration::DepthMode;
use holorig_k4a_record::{RecordedSource, RecordingHeader, RecordingWriter};
use holorig_pipeline::camera::{Rejection, validate};
use holorig_pipeline::group::{GroupingConfig, IncompletePolicy};
use holorig_pipeline::viewer::HologramConfig;
use holorig_pipeline::{PipelineConfig, PipelineReport, RunningPipeline};
use holorig_sim::faults::{
    Fault, FaultCounter, FaultyOutput, FaultySource, Garbage, OutputFault, Trigger,
};
use holorig_sim::rig::{RigConfig, SimRig};
use holorig_sim::{DepthNoise, Pacing};
use std::sync::Arc;
use std::time::{Duration, Instant};

const FPS: f64 = 5.0;
const SIDE: u32 = 32;
/// The camera that misbehaves.
const BAD: usize = 1;

fn rig(fps: f64) -> SimRig {
    SimRig::standard(RigConfig {
        azimuths_deg: vec![45.0, 225.0],
        depth_mode: DepthMode::NfovBinned,
        color_resolution: None,
        noise: DepthNoise::none(),
        pacing: Pacing::RealTime,
        fps,
        seed: 5,
        ..RigConfig::default()
    })
    .expect("the default calibration (shared/data) is needed")
}

fn config(rig: &SimRig, viewers: usize) -> PipelineConfig {
    let mut grouping = GroupingConfig::for_rig(rig.grouping_offsets_us(), rig.config.fps);
    grouping.max_wait = Duration::from_millis(400);
    grouping.incomplete = IncompletePolicy::Emit { min_cameras: 2 };
    let geometry = HologramGeometry {
        width: SIDE,
        height: SIDE,
        pitch_m: 8e-6,
    };
    let viewers: Vec<DVec3> = (0..viewers)
        .map(|k| DVec3::new(1.0, 0.2 * k as f64, 1.0))
        .collect();
    crate::common::config(
        grouping,
        1000,
        HologramConfig::new(geometry, vec![520e-9], 0.02),
        &viewers,
    )
}

/// An SLM that takes every frame at once.
struct Null(SlmGeometry);

impl SlmOutput for Null {
    fn geometry(&self) -> &SlmGeometry {
        &self.0
    }
    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.check_frame("null", frame)
    }
}

fn null() -> Null {
    Null(SlmGeometry {
        width: SIDE,
        height: SIDE,
        pixel_pitch_m: 8e-6,
        wavelengths_m: vec![520e-9],
        bit_depth: 8,
    })
}

/// A counted output: each viewer's frames shown, with faults at the given frames.
fn output(schedule: Vec<(u64, OutputFault)>) -> (Box<dyn SlmOutput>, Arc<FaultCounter>) {
    let o = FaultyOutput::new(null(), schedule);
    let c = o.counter();
    (Box::new(o), c)
}

/// The rig's sources, camera [`BAD`] wrapped with `schedule`.
fn sources(rig: &SimRig, schedule: Vec<(Trigger, Fault)>) -> Vec<Box<dyn RgbdSource>> {
    (0..rig.cameras.len())
        .map(|k| -> Box<dyn RgbdSource> {
            if k == BAD {
                Box::new(FaultySource::new(rig.device(k), schedule.clone()))
            } else {
                Box::new(rig.device(k))
            }
        })
        .collect()
}

fn start(
    rig: &SimRig,
    sources: Vec<Box<dyn RgbdSource>>,
    outputs: Vec<Box<dyn SlmOutput>>,
) -> RunningPipeline {
    let config = config(rig, outputs.len());
    RunningPipeline::start(sources, &rig.extrinsics(), outputs, &config).expect("start")
}

fn wait_for(
    what: &str,
    p: &RunningPipeline,
    done: impl Fn(&PipelineReport) -> bool,
) -> PipelineReport {
    // A deadline for failing, not a timing check.
    let t0 = Instant::now();
    loop {
        let r = p.report();
        if done(&r) {
            return r;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "{what}: grouping {:?}, cameras {:?}, stages {:?}",
            r.grouping,
            r.cameras,
            r.stages
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn stage<'a>(r: &'a PipelineReport, name: &str) -> &'a holorig_pipeline::runtime::StageReport {
    r.stages.iter().find(|s| s.name == name).expect("stage")
}

/// The common course of a camera fault: complete sets first; while the fault lasts (until
/// `counted` holds) the other cameras' sets go on incomplete; afterwards complete sets
/// return. Returns the final report.
fn survives(
    schedule: Vec<(Trigger, Fault)>,
    counted: impl Fn(&PipelineReport) -> bool,
) -> PipelineReport {
    survives_with(schedule, 3, counted)
}

/// [`survives`], with at least `min_incomplete` incomplete sets while the fault lasts.
fn survives_with(
    schedule: Vec<(Trigger, Fault)>,
    min_incomplete: u64,
    counted: impl Fn(&PipelineReport) -> bool,
) -> PipelineReport {
    let rig = rig(FPS);
    let (out, shown) = output(Vec::new());
    let p = start(&rig, sources(&rig, schedule), vec![out]);
    let first = wait_for("complete sets first", &p, |r| r.grouping.complete >= 3);
    let during = wait_for("the fault counted, incomplete sets meanwhile", &p, |r| {
        counted(r)
            && r.grouping.incomplete_emitted >= first.grouping.incomplete_emitted + min_incomplete
    });
    let shown_during = shown.delivered();
    let after = wait_for("complete sets again", &p, |r| {
        r.grouping.complete >= during.grouping.complete + 5
    });
    assert!(after.holograms > during.holograms, "holograms go on");
    assert!(
        shown.delivered() > shown_during,
        "frames are shown after the fault"
    );
    let report = p.stop().expect("stops");
    assert!(
        report.stuck_threads.is_empty(),
        "{:?}",
        report.stuck_threads
    );
    for (k, c) in report.cameras.iter().enumerate() {
        if k != BAD {
            assert_eq!(
                (c.errors, c.rejected, c.restarts),
                (0, 0, 0),
                "camera {k}: {c:?}"
            );
        }
    }
    report
}

#[test]
fn a_camera_that_stalls_costs_its_frames_then_its_sets_return() {
    let r = survives(
        vec![(
            Trigger::AtCapture(10),
            Fault::Stall(Duration::from_millis(1500)),
        )],
        |r| r.cameras[BAD].stalls >= 1,
    );
    assert!(r.cameras[BAD].stalls >= 1, "{:?}", r.cameras);
}

#[test]
fn a_camera_that_disappears_and_returns_is_counted_and_rejoins() {
    let r = survives(
        vec![(
            Trigger::AtCapture(10),
            Fault::Disappear(Duration::from_millis(1500)),
        )],
        |r| r.cameras[BAD].errors >= 5,
    );
    assert!(r.cameras[BAD].errors >= 5, "{:?}", r.cameras);
}

#[test]
fn a_panicking_camera_driver_is_restarted() {
    // Under load some of the other cameras' frames around the restarts count as late rather
    // than leave sets incomplete (seen: 2 incomplete and 2 late), so one incomplete set is all
    // that is sure.
    let r = survives_with(
        vec![
            (Trigger::AtCapture(10), Fault::Panic),
            (Trigger::AtCapture(10), Fault::Panic),
            (
                Trigger::AtCapture(10),
                Fault::Stall(Duration::from_millis(800)),
            ),
        ],
        1,
        |r| r.cameras[BAD].restarts >= 2 && r.cameras[BAD].stalls >= 1,
    );
    assert_eq!(r.cameras[BAD].restarts, 2, "{:?}", r.cameras);
}

#[test]
fn garbage_captures_are_rejected_before_fusion() {
    let garbage = [
        Garbage::WrongSize,
        Garbage::RandomDepth,
        Garbage::ZeroTimestamp,
        Garbage::BackwardTimestamp,
    ];
    let mut schedule: Vec<(Trigger, Fault)> = garbage
        .iter()
        .enumerate()
        .map(|(i, &g)| (Trigger::AtCapture(10 + i as u64), Fault::Garbage(g)))
        .collect();
    // Then a pause long enough for incomplete sets.
    schedule.push((
        Trigger::AtCapture(14),
        Fault::Stall(Duration::from_millis(1000)),
    ));
    let r = survives(schedule, |r| {
        r.cameras[BAD].rejected >= 3 && r.cameras[BAD].stalls >= 1
    });
    // Random depth is well-formed (fusion takes it); the other three are not.
    assert_eq!(r.cameras[BAD].rejected, 3, "{:?}", r.cameras);
    assert_eq!(stage(&r, "fuse").panics, 0);
}

#[test]
fn a_jumped_camera_clock_is_resynchronised() {
    // The grouper resynchronises after three frames off the grid; some of those may count
    // as late rather than leave sets incomplete, so one incomplete set is all that is sure.
    let r = survives_with(
        vec![(Trigger::AtCapture(10), Fault::TimestampJump(20_000_000))],
        1,
        |r| r.grouping.resynced >= 1,
    );
    assert_eq!(r.cameras[BAD].rejected, 0, "a forward jump is no garbage");
}

#[test]
fn a_stopped_camera_leaves_the_others_forming_incomplete_sets() {
    let rig = rig(FPS);
    let (out, shown) = output(Vec::new());
    let p = start(
        &rig,
        sources(&rig, vec![(Trigger::AtCapture(10), Fault::Stop)]),
        vec![out],
    );
    let first = wait_for("complete sets first", &p, |r| r.grouping.complete >= 3);
    let r = wait_for("incomplete sets without it", &p, |r| {
        r.grouping.incomplete_emitted >= first.grouping.incomplete_emitted + 10
            && r.cameras[BAD].timeouts >= 10
    });
    let shown_then = shown.delivered();
    wait_for("holograms go on", &p, |s| s.holograms > r.holograms + 3);
    assert!(shown.delivered() > shown_then);
    let last = p.stop().expect("stops");
    assert!(
        last.grouping.complete <= r.grouping.complete + 1,
        "{:?}",
        last.grouping
    );
}

#[test]
fn a_panicking_output_is_restarted_and_shows_later_frames() {
    let rig = rig(FPS);
    let (out, shown) = output(vec![(3, OutputFault::Panic), (5, OutputFault::Error)]);
    let p = start(&rig, sources(&rig, Vec::new()), vec![out]);
    let r = wait_for("frames after the panic", &p, |_| shown.delivered() >= 10);
    let d = stage(&r, "display-0");
    assert_eq!((d.panics, d.errors), (1, 1), "{d:?}");
    p.stop().expect("stops");
}

#[test]
fn an_output_that_panics_on_every_frame_keeps_being_restarted() {
    let rig = rig(FPS);
    let (out, shown) = output((0..1000).map(|n| (n, OutputFault::Panic)).collect());
    let p = start(&rig, sources(&rig, Vec::new()), vec![out]);
    let r = wait_for("panics counted", &p, |r| stage(r, "display-0").panics >= 20);
    assert_eq!(shown.delivered(), 0);
    wait_for("the chain goes on", &p, |s| {
        s.holograms > r.holograms + 3
            && stage(s, "display-0").panics > stage(&r, "display-0").panics
    });
    p.stop().expect("stops");
}

#[test]
fn a_blocked_output_does_not_hold_back_the_other_viewer() {
    let rig = rig(FPS);
    let (slow, blocked) = output(vec![(3, OutputFault::Block(Duration::from_secs(5)))]);
    let (fast, shown) = output(Vec::new());
    let p = start(&rig, sources(&rig, Vec::new()), vec![slow, fast]);
    wait_for("viewer 0 blocked", &p, |_| blocked.fired() == 1);
    let before = shown.delivered();
    wait_for("viewer 1 goes on", &p, |_| shown.delivered() >= before + 10);
    assert_eq!(blocked.delivered(), 3, "viewer 0 is still blocked");
    let r = p.stop().expect("stops");
    assert!(
        stage(&r, "display-0").dropped > 0,
        "viewer 0's queue dropped frames"
    );
}

#[test]
fn stop_returns_at_its_deadline_naming_an_output_blocked_for_a_minute() {
    let rig = rig(FPS);
    let (out, blocked) = output(vec![(2, OutputFault::Block(Duration::from_secs(60)))]);
    let mut p = start(&rig, sources(&rig, Vec::new()), vec![out]);
    p.set_stop_deadline(Duration::from_millis(500));
    wait_for("the output blocked", &p, |_| blocked.fired() == 1);
    let t0 = Instant::now();
    let r = p.stop().expect("stops");
    // Far from the minute the output blocks for: stop did not wait for it.
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());
    assert_eq!(r.stuck_threads, vec!["display-0".to_string()]);
}

#[test]
fn validation_rejects_empty_colour_and_accepts_a_good_capture() {
    let rig = SimRig::standard(RigConfig {
        azimuths_deg: vec![45.0],
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    })
    .expect("calibration");
    let mut cam = rig.device(0);
    let mut c = Capture::default();
    cam.render(3, &mut c);
    let cal = cam.calibration().clone();
    assert_eq!(validate(&cal, &c, None), Ok(()));
    assert_eq!(
        validate(&cal, &c, Some(c.device_timestamp_us + 2_000_000)),
        Ok(()),
        "a clock restart"
    );
    assert!(matches!(
        validate(&cal, &c, Some(c.device_timestamp_us + 10)),
        Err(Rejection::Backward { back_us: 10, .. })
    ));
    c.color.as_mut().expect("colour").bgra.clear();
    assert!(matches!(
        validate(&cal, &c, None),
        Err(Rejection::ColorSize { len: 0, .. })
    ));
}

/// A recorded camera (a .mkv the sim was filmed into, played at recorded speed) that sends a
/// wrong-size capture and stalls: both counted, the other recorded cameras' sets go on, and
/// complete sets return until the recordings end.
#[test]
fn a_faulty_recorded_camera_is_survived_until_the_recordings_end() {
    let rig = rig(FPS);
    let json = holorig_sim::rig::default_calibration_paths()
        .into_iter()
        .find(|p| p.is_file())
        .map(|p| std::fs::read(p).expect("calibration JSON"))
        .expect("calibration JSON");
    let dir = ScratchDir::new("faults").unwrap();
    let frames = 30;
    let mut sources: Vec<Box<dyn RgbdSource>> = Vec::new();
    for k in 0..rig.cameras.len() {
        let truth = &rig.cameras[k];
        let mut dev = rig.device(k);
        let mut cap = Capture::default();
        dev.render(0, &mut cap);
        let header = RecordingHeader {
            serial: truth.serial.clone(),
            depth_mode: Some(rig.config.depth_mode),
            color: None,
            ir: false,
            fps: FPS as u32,
            sync: if k == 0 {
                holorig_k4a_record::SyncRole::Master
            } else {
                holorig_k4a_record::SyncRole::Subordinate
            },
            subordinate_delay_off_master_us: truth.sync_delay_us as u32,
            start_offset_us: cap.device_timestamp_us,
            calibration_json: Some(json.clone()),
            ..RecordingHeader::default()
        };
        let path = dir.join(format!("cam{k}.mkv"));
        let mut w = RecordingWriter::create_file(&path, &header).expect("create");
        for f in 0..frames {
            dev.render(f, &mut cap);
            w.write_capture(&cap).expect("write");
        }
        w.finish().expect("finish");
        let played = RecordedSource::open_file(&path, holorig_k4a_record::Pacing::RealTime)
            .expect("open")
            .with_camera_index(k);
        sources.push(if k == BAD {
            Box::new(FaultySource::new(
                played,
                vec![
                    (Trigger::AtCapture(8), Fault::Garbage(Garbage::WrongSize)),
                    (
                        Trigger::AtCapture(12),
                        Fault::Stall(Duration::from_millis(800)),
                    ),
                ],
            ))
        } else {
            Box::new(played)
        });
    }
    let (out, shown) = output(Vec::new());
    let p = start(&rig, sources, vec![out]);
    let during = wait_for("the faults counted", &p, |r| {
        r.cameras[BAD].rejected == 1 && r.cameras[BAD].stalls >= 1
    });
    let r = p.wait(Duration::from_secs(60)).expect("ends");
    assert!(r.grouping.incomplete_emitted >= 1, "{:?}", r.grouping);
    assert!(
        r.grouping.complete >= during.grouping.complete + 3,
        "{:?} then {:?}",
        during.grouping,
        r.grouping
    );
    assert!(shown.delivered() > 0);
    assert_eq!(r.cameras[BAD].rejected, 1);
}
