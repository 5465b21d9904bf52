//! The shared real recording (pyk4a, one capture: MJPG 720p colour, NFOV unbinned depth, IR,
//! IMU) read through every layer: header, raw captures, decoding, calibration, the source.

use holorig_core::capture::Capture;
use holorig_core::source::{RgbdSource, SourceError};
use holorig_k4a_calibration::{ColorResolution, DepthMode, RawCalibration};
use holorig_k4a_record::{
    ColorFormat, Decoder, Pacing, RawCapture, RecordedSource, Recording, TrackKind,
};
use std::path::PathBuf;
use std::time::Duration;

fn real() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/k4a/pyk4a-recording.mkv")
}

#[test]
fn header_tracks_tags_and_attachment() {
    let rec = Recording::open_file(&real()).expect("open");
    let info = rec.info();
    assert_eq!(info.timestamp_scale_ns, 1000);
    let names: Vec<_> = info.tracks.iter().map(|t| t.kind).collect();
    assert_eq!(
        names,
        [
            TrackKind::Color,
            TrackKind::Depth,
            TrackKind::Ir,
            TrackKind::Imu
        ]
    );
    assert_eq!(info.serial, "001514394512");
    assert_eq!(info.depth_mode, Some(DepthMode::NfovUnbinned));
    assert_eq!(info.color_format, Some(ColorFormat::Mjpg));
    assert_eq!(info.color_resolution, Some(ColorResolution::R720p));
    assert_eq!(info.start_offset_ns, 336_277_000);
    let c = info.track(TrackKind::Color).unwrap();
    assert_eq!((c.width, c.height, c.fourcc), (1280, 720, Some(*b"MJPG")));
    let d = info.track(TrackKind::Depth).unwrap();
    assert_eq!((d.width, d.height, d.fourcc), (640, 576, Some(*b"b16g")));
    assert!(info.calibration_json().is_some());
}

#[test]
fn one_capture_with_all_images_and_the_median_depth() {
    let mut rec = Recording::open_file(&real()).expect("open");
    let decoder = Decoder::new(rec.info());
    let mut raw = RawCapture::default();
    let mut cap = Capture::default();
    let mut n = 0;
    while rec.next_raw(&mut raw, true).expect("read") {
        decoder.decode(&raw, &mut cap).expect("decode");
        n += 1;
    }
    assert_eq!(n, 1);
    assert!(rec.imu_samples_read() >= 1);
    // Read again from the start: the same capture.
    rec.rewind();
    assert!(rec.next_raw(&mut raw, true).unwrap());
    decoder.decode(&raw, &mut cap).unwrap();
    assert_eq!((cap.depth.width, cap.depth.height), (640, 576));
    let color = cap.color.as_ref().expect("colour");
    assert_eq!((color.width, color.height), (1280, 720));
    let ir = cap.ir.as_ref().expect("IR");
    assert_eq!((ir.width, ir.height), (640, 576));
    assert_eq!(cap.depth.median_valid_mm(), Some(1491));
    // Not a black image: the JPEG decoded into something.
    assert!(color.bgra.chunks_exact(4).any(|p| p[0] > 30));
}

#[test]
fn calibration_equals_the_parser_on_the_attachment() {
    let rec = Recording::open_file(&real()).expect("open");
    let text = String::from_utf8(rec.info().calibration_json().unwrap().to_vec()).unwrap();
    let want = RawCalibration::parse(&text, "attachment")
        .unwrap()
        .device_calibration(DepthMode::NfovUnbinned, ColorResolution::R720p);
    let got = rec.calibration().unwrap();
    assert_eq!(got.depth.intrinsics, want.depth.intrinsics);
    assert_eq!(got.color.intrinsics, want.color.intrinsics);
    assert_eq!(got.depth.intrinsics.width, 640);
}

#[test]
fn in_memory_reads_the_same() {
    let bytes = std::fs::read(real()).unwrap();
    let mut a = Recording::open(std::io::Cursor::new(bytes)).unwrap();
    let mut b = Recording::open_file(&real()).unwrap();
    let (mut ra, mut rb) = (RawCapture::default(), RawCapture::default());
    assert!(a.next_raw(&mut ra, true).unwrap());
    assert!(b.next_raw(&mut rb, true).unwrap());
    assert_eq!(ra.depth.data, rb.depth.data);
    assert_eq!(ra.color.data, rb.color.data);
}

#[test]
fn source_plays_then_ends() {
    for pacing in [Pacing::RealTime, Pacing::AsFastAsPossible] {
        let mut s = RecordedSource::open_file(&real(), pacing).unwrap();
        assert_eq!(s.serial(), "001514394512");
        assert_eq!(s.calibration().depth.intrinsics.width, 640);
        let mut cap = Capture::default();
        assert!(matches!(
            s.next_capture(Duration::from_millis(10), &mut cap),
            Err(SourceError::NotStarted { .. })
        ));
        s.start().unwrap();
        s.next_capture(Duration::from_secs(1), &mut cap).unwrap();
        assert_eq!(cap.sequence, 0);
        assert_eq!(cap.depth.width, 640);
        let depth_ptr = cap.depth.data_mm.as_ptr();
        assert!(matches!(
            s.next_capture(Duration::from_secs(1), &mut cap),
            Err(SourceError::EndOfStream { .. })
        ));
        // Played again from the start into the same buffers: no new allocation.
        s.start().unwrap();
        s.next_capture(Duration::from_secs(1), &mut cap).unwrap();
        assert_eq!(cap.depth.data_mm.as_ptr(), depth_ptr);
    }
}
