//! The fault wrappers misbehave exactly as scheduled, around a synthetic camera and a plain
//! SLM output, and pass everything else through unchanged.

use holorig_core::capture::Capture;
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_core::source::{RgbdSource, SourceError};
use holorig_sim::faults::{
    BACKWARD_STEP_US, Fault, FaultyOutput, FaultySource, Garbage, OutputFault, Trigger,
};
use holorig_sim::{Pacing, RigConfig, SimRig};
use std::panic::AssertUnwindSafe;
use std::time::{Duration, Instant};

fn camera() -> holorig_sim::SimCamera {
    let rig = SimRig::standard(RigConfig {
        azimuths_deg: vec![45.0],
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    })
    .expect("the default calibration (shared/data) is needed");
    rig.device(0)
}

const T: Duration = Duration::from_millis(5);

#[test]
fn garbage_jumps_disappearance_and_stop_come_as_scheduled() {
    let mut plain = camera();
    let cal = plain.calibration().clone();
    let (dw, dh) = (cal.depth.intrinsics.width, cal.depth.intrinsics.height);
    let mut src = FaultySource::new(
        camera(),
        vec![
            (Trigger::AtCapture(1), Fault::Garbage(Garbage::WrongSize)),
            (Trigger::AtCapture(2), Fault::Garbage(Garbage::EmptyColor)),
            (
                Trigger::AtCapture(3),
                Fault::Garbage(Garbage::ZeroTimestamp),
            ),
            (
                Trigger::AtCapture(4),
                Fault::Garbage(Garbage::BackwardTimestamp),
            ),
            (Trigger::AtCapture(5), Fault::TimestampJump(5_000_000)),
            (
                Trigger::AtCapture(6),
                Fault::Disappear(Duration::from_millis(50)),
            ),
            (Trigger::AtCapture(7), Fault::Stop),
        ],
    );
    let counter = src.counter();
    src.start().unwrap();
    plain.start().unwrap();
    let (mut c, mut want) = (Capture::default(), Capture::default());
    src.next_capture(T, &mut c).unwrap();
    plain.next_capture(T, &mut want).unwrap();
    assert_eq!(
        c.device_timestamp_us, want.device_timestamp_us,
        "no fault: passed unchanged"
    );
    assert!(
        c.depth == want.depth && c.color == want.color,
        "no fault: passed unchanged"
    );
    src.next_capture(T, &mut c).unwrap();
    assert_eq!((c.depth.width, c.depth.height), (dw / 2, dh / 2));
    src.next_capture(T, &mut c).unwrap();
    let color = c.color.as_ref().expect("colour");
    assert!(color.bgra.is_empty() && color.width > 0);
    src.next_capture(T, &mut c).unwrap();
    assert_eq!(c.device_timestamp_us, 0);
    let before = plain.device_timestamp_us(3);
    src.next_capture(T, &mut c).unwrap();
    assert_eq!(c.device_timestamp_us, before - BACKWARD_STEP_US);
    src.next_capture(T, &mut c).unwrap();
    assert_eq!(
        c.device_timestamp_us,
        plain.device_timestamp_us(5) + 5_000_000
    );
    let t0 = Instant::now();
    let mut lost = 0;
    loop {
        match src.next_capture(T, &mut c) {
            Err(SourceError::Device { .. }) => lost += 1,
            Ok(()) => break,
            Err(e) => panic!("unexpected {e}"),
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(lost >= 1 && t0.elapsed() >= Duration::from_millis(50));
    assert_eq!(
        c.device_timestamp_us,
        plain.device_timestamp_us(6) + 5_000_000,
        "the jump stays"
    );
    for _ in 0..3 {
        assert!(matches!(
            src.next_capture(T, &mut c),
            Err(SourceError::Timeout { .. })
        ));
    }
    assert_eq!((counter.fired(), counter.delivered()), (7, 7));
}

#[test]
fn a_scheduled_panic_fires_once_and_a_stall_blocks() {
    let mut src = FaultySource::new(
        camera(),
        vec![
            (Trigger::AtCapture(1), Fault::Panic),
            (
                Trigger::AtCapture(1),
                Fault::Stall(Duration::from_millis(30)),
            ),
        ],
    );
    src.start().unwrap();
    let mut c = Capture::default();
    src.next_capture(T, &mut c).unwrap();
    let r = std::panic::catch_unwind(AssertUnwindSafe(|| src.next_capture(T, &mut c)));
    assert!(r.is_err(), "the second call panics");
    let t0 = Instant::now();
    src.next_capture(T, &mut c).unwrap();
    assert!(
        t0.elapsed() >= Duration::from_millis(30),
        "then it stalls once"
    );
    src.next_capture(T, &mut c).unwrap();
    assert_eq!(src.counter().fired(), 2);
}

struct Plain(SlmGeometry);

impl SlmOutput for Plain {
    fn geometry(&self) -> &SlmGeometry {
        &self.0
    }
    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.check_frame("plain", frame)
    }
}

#[test]
fn an_output_panics_fails_and_blocks_at_its_frames() {
    let g = SlmGeometry {
        width: 4,
        height: 2,
        pixel_pitch_m: 8e-6,
        wavelengths_m: vec![520e-9],
        bit_depth: 8,
    };
    let mut out = FaultyOutput::new(
        Plain(g),
        vec![
            (3, OutputFault::Block(Duration::from_millis(30))),
            (1, OutputFault::Panic),
            (2, OutputFault::Error),
        ],
    );
    let frame = SlmFrame {
        width: 4,
        height: 2,
        planes: vec![vec![0; 8]],
        ..Default::default()
    };
    out.present(&frame).unwrap();
    let r = std::panic::catch_unwind(AssertUnwindSafe(|| out.present(&frame)));
    assert!(r.is_err());
    assert!(matches!(out.present(&frame), Err(SlmError::Io { .. })));
    let t0 = Instant::now();
    out.present(&frame).unwrap();
    assert!(t0.elapsed() >= Duration::from_millis(30));
    out.present(&frame).unwrap();
    let bad = SlmFrame::default();
    assert!(
        matches!(out.present(&bad), Err(SlmError::Geometry { .. })),
        "the inner output still checks"
    );
    assert_eq!((out.counter().fired(), out.counter().delivered()), (3, 3));
}
