//! The looped synthetic cameras: frames equal to the live rendering of the same frame numbers,
//! delivered at the rig's rate, and like a real device the newest frame to a late reader.

use holorig_core::capture::Capture;
use holorig_sim::{Pacing, RigConfig, SimRig};
use std::time::{Duration, Instant};

fn rig_at(fps: f64) -> SimRig {
    SimRig::standard(RigConfig {
        seed: 4,
        fps,
        pacing: Pacing::RealTime,
        ..RigConfig::default()
    })
    .expect("rig")
}

fn rig() -> SimRig {
    rig_at(30.0)
}

#[test]
fn looped_frames_are_the_rendered_ones_at_the_rig_rate() {
    let rig = rig();
    let mut sources = rig.looped_sources(3);
    assert_eq!(sources.len(), 8);
    let cam = &mut sources[2];
    // The live rendering of the loop's frames, made before the clock starts (rendering is far
    // slower than a frame period, and a late reader would be given newer frames).
    let mut live = rig.device(2);
    let want: Vec<Capture> = (0..3)
        .map(|n| {
            let mut c = Capture::default();
            live.render(n, &mut c);
            c
        })
        .collect();
    cam.start().expect("start");
    let t0 = Instant::now();
    let mut got: Vec<Capture> = (0..7).map(|_| Capture::default()).collect();
    for c in &mut got {
        cam.next_capture(Duration::from_secs(1), c).expect("frame");
    }
    let elapsed = t0.elapsed();
    // A reader that keeps up gets every frame; on a busy machine one may come more than a
    // period late and be given a newer frame, so each is checked against its own number.
    for c in &got {
        let n = c.sequence;
        // The picture loops every 3 frames; the timestamp goes on.
        assert_eq!(c.depth, want[(n % 3) as usize].depth, "frame {n}'s depth");
        assert_eq!(c.color, want[(n % 3) as usize].color, "frame {n}'s colour");
        assert_eq!(c.device_timestamp_us, live.device_timestamp_us(n));
    }
    assert!(got.windows(2).all(|w| w[1].sequence > w[0].sequence));
    assert!(got[6].sequence >= 6 && got.iter().any(|c| c.sequence % 3 != 0));
    // 7 frames at 30 fps take at least 6 periods after the first.
    assert!(
        elapsed >= Duration::from_secs_f64(5.5 / 30.0),
        "{elapsed:?}"
    );
}

#[test]
fn a_late_reader_gets_the_newest_frame() {
    let rig = rig();
    let mut sources = rig.looped_sources(2);
    let cam = &mut sources[0];
    cam.start().expect("start");
    let mut got = Capture::default();
    cam.next_capture(Duration::from_secs(1), &mut got)
        .expect("frame");
    assert_eq!(got.sequence, 0);
    // Ten periods late: the frames exposed meanwhile are gone, as on a real device.
    std::thread::sleep(Duration::from_secs_f64(10.0 / 30.0));
    cam.next_capture(Duration::from_secs(1), &mut got)
        .expect("frame");
    assert!(got.sequence >= 9, "sequence {}", got.sequence);
}

#[test]
fn a_short_timeout_times_out_before_the_next_frame() {
    // 5 fps: the next frame is 200 ms away, far more than a busy machine's scheduling delay.
    let rig = rig_at(5.0);
    let mut sources = rig.looped_sources(1);
    let cam = &mut sources[1];
    let mut got = Capture::default();
    assert!(
        cam.next_capture(Duration::from_millis(1), &mut got)
            .is_err(),
        "not started"
    );
    cam.start().expect("start");
    cam.next_capture(Duration::from_secs(1), &mut got)
        .expect("frame");
    let r = cam.next_capture(Duration::from_micros(10), &mut got);
    assert!(
        matches!(r, Err(holorig_core::source::SourceError::Timeout { .. })),
        "{r:?}"
    );
}
