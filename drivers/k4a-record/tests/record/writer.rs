//! Recordings written by holorig's writer: read back by our reader (identical frames and
//! header), and by the Azure Kinect SDK's own playback (libk4arecord) with identical image
//! bytes, device timestamps, calibration and record configuration. Frames are the sim's.

use crate::common::{sdk, sdk_read};
use holorig_core::capture::{Capture, IrImage};
use holorig_core::scratch::ScratchDir;
use holorig_k4a_calibration::{ColorResolution, DepthMode};
use holorig_k4a_record::{
    ColorFormat, Frames, Image, RawCapture, RecordError, Recording, RecordingHeader,
    RecordingWriter,
};
use k4a_sys::bindings::*;
use std::io::Cursor;
use std::path::{Path, PathBuf};

fn calibration_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/k4a/pyk4a-calibration.json")
}

fn calibration_json() -> Vec<u8> {
    std::fs::read(calibration_path()).expect("the shared calibration JSON")
}

/// `n` captures of sim camera `camera` (depth mode `mode`, 720p colour), with an IR image
/// made from the depth (the sim renders none) so the IR track carries real-sized data.
fn sim_captures(mode: DepthMode, camera: usize, n: u64) -> (Vec<Capture>, String) {
    let raw = holorig_sim::rig::load_default_calibration().expect("the sim's calibration");
    let config = holorig_sim::RigConfig {
        depth_mode: mode,
        pacing: holorig_sim::Pacing::AsFastAsPossible,
        ..Default::default()
    };
    let rig = holorig_sim::SimRig::new(config, holorig_sim::Scene::default_person(), &raw)
        .expect("the sim rig");
    let mut dev = rig.device(camera);
    let caps = (0..n)
        .map(|f| {
            let mut c = Capture::default();
            dev.render(f, &mut c);
            let (w, h) = (c.depth.width, c.depth.height);
            let mut ir = IrImage::default();
            ir.resize(w, h);
            for (o, d) in ir.data.iter_mut().zip(&c.depth.data_mm) {
                *o = d.wrapping_mul(7) ^ 0x5A5A;
            }
            c.ir = Some(ir);
            c
        })
        .collect();
    (caps, rig.cameras[camera].serial.clone())
}

fn header(serial: &str, caps: &[Capture], depth: DepthMode, color: bool) -> RecordingHeader {
    RecordingHeader {
        serial: serial.to_string(),
        depth_mode: Some(depth),
        color: color.then_some((ColorFormat::Bgra32, ColorResolution::R720p)),
        ir: color,
        fps: 30,
        sync: holorig_k4a_record::SyncRole::Subordinate,
        depth_delay_off_color_us: 0,
        subordinate_delay_off_master_us: 320,
        // Non-zero: device timestamps must come back as block time + the offset.
        start_offset_us: caps[0].device_timestamp_us - 1234,
        calibration_json: Some(calibration_json()),
    }
}

fn write(path: &Path, h: &RecordingHeader, caps: &[Capture]) {
    let mut w = RecordingWriter::create_file(path, h).expect("create");
    for c in caps {
        w.write_capture(c).expect("write");
    }
    assert_eq!(w.captures_written(), caps.len() as u64);
    w.finish().expect("finish");
}

/// A recording path `name`.mkv in a scratch directory (removed when the guard drops).
fn tmp(name: &str) -> (ScratchDir, PathBuf) {
    let dir = ScratchDir::new("writer").expect("scratch dir");
    let path = dir.join(format!("{name}.mkv"));
    (dir, path)
}

/// Ours back into ours: header fields, and every frame identical to what was written.
fn read_back_ours(bytes: Vec<u8>, h: &RecordingHeader, caps: &[Capture]) {
    let mut rec = Recording::open(Cursor::new(bytes)).expect("ours opens ours");
    let info = rec.info().clone();
    assert_eq!(info.serial, h.serial);
    assert_eq!(info.depth_mode, h.depth_mode);
    assert_eq!(info.color_format, h.color.map(|c| c.0));
    assert_eq!(info.color_resolution, h.color.map(|c| c.1));
    assert_eq!(info.start_offset_ns, h.start_offset_us * 1000);
    assert_eq!(info.calibration_json(), h.calibration_json.as_deref());
    assert_eq!(info.tag("K4A_WIRED_SYNC_MODE"), Some("SUBORDINATE"));
    let dec = holorig_k4a_record::Decoder::new(&info);
    let mut raw = RawCapture::default();
    let mut got = Capture::default();
    for (i, c) in caps.iter().enumerate() {
        assert!(rec.next_raw(&mut raw, true).expect("reads"), "capture {i}");
        dec.decode(&raw, &mut got).expect("decodes");
        assert_eq!(
            got.device_timestamp_us, c.device_timestamp_us,
            "capture {i}"
        );
        assert!(got.depth.data_mm == c.depth.data_mm, "capture {i}: depth");
        if h.color.is_some() {
            assert!(got.color == c.color, "capture {i}: colour");
            assert!(got.ir == c.ir, "capture {i}: IR");
        } else {
            assert!(got.color.is_none() && got.ir.is_none());
        }
    }
    assert!(!rec.next_raw(&mut raw, true).expect("end"));
    // The calibration attached is the one the reader builds from the JSON.
    let text = String::from_utf8(calibration_json()).unwrap();
    let raw_cal = holorig_k4a_calibration::RawCalibration::parse(&text, "test").unwrap();
    let want = raw_cal.device_calibration(h.depth_mode.unwrap(), ColorResolution::R720p);
    let ours = rec.calibration().unwrap();
    assert_eq!(ours.depth.intrinsics.fx, want.depth.intrinsics.fx);
    assert_eq!(ours.color.intrinsics.cy, want.color.intrinsics.cy);
}

#[test]
fn ours_round_trip_is_identical() {
    let (caps, serial) = sim_captures(DepthMode::NfovBinned, 3, 3);
    for color in [true, false] {
        let h = header(&serial, &caps, DepthMode::NfovBinned, color);
        let mut w = RecordingWriter::create(Cursor::new(Vec::new()), &h).unwrap();
        for c in &caps {
            w.write_capture(c).unwrap();
        }
        let bytes = w.finish().unwrap().into_inner();
        read_back_ours(bytes, &h, &caps);
    }
}

/// The SDK's calibration of `json` in the given modes.
fn sdk_calibration(
    sdk: &k4a_sys::Sdk,
    json: &[u8],
    depth: k4a_depth_mode_t,
    color: k4a_color_resolution_t,
) -> k4a_calibration_t {
    let mut text = json.to_vec();
    text.push(0);
    let mut c = k4a_calibration_t::default();
    // SAFETY: a NUL-terminated buffer of the given size and a valid out-pointer.
    let r = unsafe {
        sdk.api().k4a_calibration_get_from_raw(
            text.as_mut_ptr().cast(),
            text.len(),
            depth,
            color,
            &mut c,
        )
    };
    assert_eq!(r, k4a_result_t::K4A_RESULT_SUCCEEDED);
    c
}

/// `c` with the intrinsic parameters past each camera's `parameter_count` zeroed: the SDK
/// leaves those slots as it found them (stack garbage in its playback), so they carry nothing.
fn used_parameters_only(mut c: k4a_calibration_t) -> k4a_calibration_t {
    for cam in [
        &mut c.depth_camera_calibration,
        &mut c.color_camera_calibration,
    ] {
        let used = cam.intrinsics.parameter_count as usize;
        // SAFETY: both union views are 15 plain f32s.
        let v = unsafe { &mut cam.intrinsics.parameters.v };
        for x in v.iter_mut().skip(used) {
            *x = 0.0;
        }
    }
    c
}

fn calibration_bytes(c: &k4a_calibration_t) -> &[u8] {
    // SAFETY: k4a_calibration_t is plain old data (floats, ints, enums); read as bytes.
    unsafe {
        std::slice::from_raw_parts(
            (c as *const k4a_calibration_t).cast::<u8>(),
            std::mem::size_of::<k4a_calibration_t>(),
        )
    }
}

/// Ours into the SDK's playback: configuration, calibration, and every image and timestamp.
fn sdk_reads_ours(path: &Path, h: &RecordingHeader, caps: &[Capture]) {
    let sdk = sdk();
    let theirs = sdk_read(&sdk, path);
    let cfg = theirs.config;
    let depth_mode = match h.depth_mode.unwrap() {
        DepthMode::NfovBinned => k4a_depth_mode_t::K4A_DEPTH_MODE_NFOV_2X2BINNED,
        DepthMode::NfovUnbinned => k4a_depth_mode_t::K4A_DEPTH_MODE_NFOV_UNBINNED,
        DepthMode::WfovBinned => k4a_depth_mode_t::K4A_DEPTH_MODE_WFOV_2X2BINNED,
        DepthMode::WfovUnbinned => k4a_depth_mode_t::K4A_DEPTH_MODE_WFOV_UNBINNED,
    };
    assert_eq!(cfg.depth_mode, depth_mode);
    assert!(cfg.depth_track_enabled);
    assert_eq!(cfg.camera_fps, k4a_fps_t::K4A_FRAMES_PER_SECOND_30);
    assert_eq!(
        cfg.wired_sync_mode,
        k4a_wired_sync_mode_t::K4A_WIRED_SYNC_MODE_SUBORDINATE
    );
    assert_eq!(
        cfg.subordinate_delay_off_master_usec,
        h.subordinate_delay_off_master_us
    );
    assert_eq!(cfg.depth_delay_off_color_usec, h.depth_delay_off_color_us);
    assert_eq!(
        u64::from(cfg.start_timestamp_offset_usec),
        h.start_offset_us
    );
    assert!(!cfg.imu_track_enabled);
    assert_eq!(theirs.serial.as_deref(), Some(h.serial.as_str()));
    let color_res = if h.color.is_some() {
        assert!(cfg.color_track_enabled && cfg.ir_track_enabled);
        assert_eq!(
            cfg.color_format,
            k4a_image_format_t::K4A_IMAGE_FORMAT_COLOR_BGRA32
        );
        assert_eq!(
            cfg.color_resolution,
            k4a_color_resolution_t::K4A_COLOR_RESOLUTION_720P
        );
        k4a_color_resolution_t::K4A_COLOR_RESOLUTION_720P
    } else {
        assert!(!cfg.color_track_enabled && !cfg.ir_track_enabled);
        k4a_color_resolution_t::K4A_COLOR_RESOLUTION_OFF
    };
    let want = used_parameters_only(sdk_calibration(
        &sdk,
        &calibration_json(),
        depth_mode,
        color_res,
    ));
    let got = used_parameters_only(
        theirs
            .calibration
            .expect("k4a_playback_get_calibration succeeds"),
    );
    assert!(
        calibration_bytes(&got) == calibration_bytes(&want),
        "the playback's calibration differs from k4a_calibration_get_from_raw's"
    );

    assert_eq!(theirs.captures.len(), caps.len());
    let ne = |px: &[u16]| -> Vec<u8> { px.iter().flat_map(|v| v.to_ne_bytes()).collect() };
    for (i, (t, c)) in theirs.captures.iter().zip(caps).enumerate() {
        let d = t.depth.as_ref().expect("depth");
        assert_eq!(
            d.timestamp_us, c.device_timestamp_us,
            "capture {i}: depth time"
        );
        assert!(d.bytes == ne(&c.depth.data_mm), "capture {i}: depth bytes");
        if h.color.is_some() {
            let col = t.color.as_ref().expect("colour");
            assert_eq!(col.timestamp_us, c.device_timestamp_us, "capture {i}");
            assert!(
                col.bytes == c.color.as_ref().unwrap().bgra,
                "capture {i}: colour"
            );
            let ir = t.ir.as_ref().expect("IR");
            assert_eq!(ir.timestamp_us, c.device_timestamp_us, "capture {i}");
            assert!(
                ir.bytes == ne(&c.ir.as_ref().unwrap().data),
                "capture {i}: IR"
            );
        } else {
            assert!(t.color.is_none() && t.ir.is_none());
        }
    }
}

#[test]
fn sdk_playback_reads_ours_bgra_depth_ir() {
    let (caps, serial) = sim_captures(DepthMode::NfovUnbinned, 5, 3);
    let h = header(&serial, &caps, DepthMode::NfovUnbinned, true);
    let (_dir, path) = tmp("bgra");
    write(&path, &h, &caps);
    sdk_reads_ours(&path, &h, &caps);
}

#[test]
fn sdk_playback_reads_ours_depth_only() {
    let (caps, serial) = sim_captures(DepthMode::NfovBinned, 0, 4);
    let h = header(&serial, &caps, DepthMode::NfovBinned, false);
    let (_dir, path) = tmp("depth");
    write(&path, &h, &caps);
    sdk_reads_ours(&path, &h, &caps);
}

#[test]
fn libk4arecord_opens_a_recording_split_across_clusters() {
    // Colour and depth 40 ms apart: more than a block's 16-bit relative time, so the capture
    // spans two clusters; the SDK must still see one capture with both images.
    let (caps, serial) = sim_captures(DepthMode::NfovBinned, 1, 2);
    let mut h = header(&serial, &caps, DepthMode::NfovBinned, true);
    h.ir = false;
    let (_dir, path) = tmp("split");
    let mut w = RecordingWriter::create_file(&path, &h).unwrap();
    for c in &caps {
        let t = c.device_timestamp_us;
        w.write_frames(&Frames {
            color: Some(Image {
                data: &c.color.as_ref().unwrap().bgra,
                device_timestamp_us: t,
            }),
            depth: Some(Image {
                data: &c.depth.data_mm,
                device_timestamp_us: t + 40_000,
            }),
            ir: None,
        })
        .unwrap();
    }
    w.finish().unwrap();
    let mut rec = Recording::open_file(&path).unwrap();
    let mut raw = RawCapture::default();
    let mut n = 0;
    let mut times = Vec::new();
    while rec.next_raw(&mut raw, false).unwrap() {
        for f in [&raw.color, &raw.depth] {
            if f.present {
                times.push(f.device_timestamp_us);
            }
        }
        n += 1;
    }
    assert!(n >= 2);
    let mut want: Vec<u64> = caps
        .iter()
        .flat_map(|c| [c.device_timestamp_us, c.device_timestamp_us + 40_000])
        .collect();
    want.sort();
    times.sort();
    assert_eq!(times, want);
    let theirs = sdk_read(&sdk(), &path);
    let mut sdk_times: Vec<u64> = theirs
        .captures
        .iter()
        .flat_map(|c| [&c.color, &c.depth])
        .flatten()
        .map(|i| i.timestamp_us)
        .collect();
    sdk_times.sort();
    assert_eq!(sdk_times, want);
}

#[test]
fn bad_frames_are_refused_naming_track_and_index() {
    let (caps, serial) = sim_captures(DepthMode::NfovBinned, 2, 2);
    let h = header(&serial, &caps, DepthMode::NfovBinned, true);
    let mut w = RecordingWriter::create(Cursor::new(Vec::new()), &h).unwrap();
    w.write_capture(&caps[0]).unwrap();
    // Depth of the wrong size at capture 1.
    let mut bad = caps[1].clone();
    bad.depth.data_mm.truncate(100);
    let e = w.write_capture(&bad).unwrap_err();
    assert!(
        matches!(
            e,
            RecordError::Frame {
                track: "DEPTH",
                index: 1,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("200 bytes, expected 184320"), "{e}");
    // A timestamp that goes back.
    let mut back = caps[1].clone();
    back.device_timestamp_us = caps[0].device_timestamp_us;
    let e = w.write_capture(&back).unwrap_err();
    assert!(matches!(e, RecordError::Frame { index: 1, .. }), "{e}");
    assert!(e.to_string().contains("does not follow"), "{e}");
    // Before the start offset.
    let mut early = caps[1].clone();
    early.device_timestamp_us = h.start_offset_us - 1;
    let e = w.write_capture(&early).unwrap_err();
    assert!(
        e.to_string()
            .contains("before the recording's start offset"),
        "{e}"
    );
    // The good capture still goes in, and the file reads back with both.
    w.write_capture(&caps[1]).unwrap();
    let bytes = w.finish().unwrap().into_inner();
    read_back_ours(bytes, &h, &caps);

    // Colour of the wrong size.
    let mut w = RecordingWriter::create(Cursor::new(Vec::new()), &h).unwrap();
    let mut c = caps[0].clone();
    c.color.as_mut().unwrap().bgra.pop();
    let e = w.write_capture(&c).unwrap_err();
    assert!(
        matches!(
            e,
            RecordError::Frame {
                track: "COLOR",
                index: 0,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn bad_headers_are_refused() {
    let mut h = RecordingHeader {
        fps: 25,
        ..Default::default()
    };
    let e = RecordingWriter::create(Cursor::new(Vec::new()), &h)
        .err()
        .unwrap();
    assert!(e.to_string().contains("fps 25"), "{e}");
    h.fps = 30;
    h.depth_mode = None;
    let e = RecordingWriter::create(Cursor::new(Vec::new()), &h)
        .err()
        .unwrap();
    assert!(e.to_string().contains("IR track needs a depth mode"), "{e}");
    h.ir = false;
    h.depth_delay_off_color_us = 40_000;
    let e = RecordingWriter::create(Cursor::new(Vec::new()), &h)
        .err()
        .unwrap();
    assert!(e.to_string().contains("within one frame period"), "{e}");
}

/// A stream that fails after `left` bytes.
struct Full {
    left: usize,
    inner: Cursor<Vec<u8>>,
}

impl std::io::Write for Full {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        if b.len() > self.left {
            return Err(std::io::Error::other("disk full"));
        }
        self.left -= b.len();
        self.inner.write(b)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl std::io::Seek for Full {
    fn seek(&mut self, p: std::io::SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(p)
    }
}

#[test]
fn a_failing_stream_gives_the_byte_offset_and_a_cut_file_still_reads() {
    let (caps, serial) = sim_captures(DepthMode::NfovBinned, 4, 3);
    let h = header(&serial, &caps, DepthMode::NfovBinned, false);
    // Room for the header and one capture's cluster, not two.
    let mut probe = RecordingWriter::create(Cursor::new(Vec::new()), &h).unwrap();
    probe.write_capture(&caps[0]).unwrap();
    let one = probe.finish().unwrap().into_inner().len();
    let full = Full {
        left: one + 1000,
        inner: Cursor::new(Vec::new()),
    };
    let mut w = RecordingWriter::create(full, &h).unwrap();
    w.write_capture(&caps[0]).unwrap();
    let e = w.write_capture(&caps[1]).unwrap_err();
    let RecordError::Io { offset, .. } = e else {
        panic!("{e}")
    };
    assert!(offset > 0 && (offset as usize) < one + 1000, "{offset}");
    // Unfinished (the Segment's size still unknown) and cut inside capture 1's cluster: the
    // reader delivers capture 0, then reports the cut.
    let mut w2 = RecordingWriter::create(Cursor::new(Vec::new()), &h).unwrap();
    w2.write_capture(&caps[0]).unwrap();
    w2.write_capture(&caps[1]).unwrap();
    let mut bytes = w2.get_ref().get_ref().clone();
    bytes.truncate(one + 1000);
    let mut rec = Recording::open(Cursor::new(bytes)).unwrap();
    let mut raw = RawCapture::default();
    assert!(rec.next_raw(&mut raw, true).unwrap());
    assert_eq!(raw.depth.device_timestamp_us, caps[0].device_timestamp_us);
    let e = rec.next_raw(&mut raw, true).unwrap_err();
    assert!(matches!(e, RecordError::Truncated { .. }), "{e}");
}

/// Stored colour bytes of `format` at 720p for capture `k`: a JPEG of a gradient (MJPG), or a
/// pattern of the format's exact size (NV12: 1.5 bytes per pixel, YUY2: 2).
fn colour_bytes(format: ColorFormat, k: usize) -> Vec<u8> {
    let (w, h) = (1280usize, 720usize);
    match format {
        ColorFormat::Mjpg => {
            let rgb: Vec<u8> = (0..w * h)
                .flat_map(|i| [(i % w) as u8, (i / w) as u8, (k * 40) as u8])
                .collect();
            let mut jpeg = Vec::new();
            jpeg_encoder::Encoder::new(&mut jpeg, 90)
                .encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
                .expect("encode");
            jpeg
        }
        ColorFormat::Nv12 => (0..w * h * 3 / 2).map(|i| (i * 7 + k) as u8).collect(),
        ColorFormat::Yuy2 => (0..w * h * 2).map(|i| (i * 5 + k) as u8).collect(),
        ColorFormat::Bgra32 => unreachable!("BGRA is covered with the sim's frames"),
    }
}

/// MJPG, NV12 and YUY2 colour, as a camera streams them, written by ours: the SDK's playback
/// reports the format and returns the stored bytes and timestamps unchanged, and our reader
/// decodes them to 720p BGRA.
#[test]
fn sdk_playback_reads_ours_in_every_stored_colour_format() {
    let sdk = sdk();
    for (format, sdk_format) in [
        (
            ColorFormat::Mjpg,
            k4a_image_format_t::K4A_IMAGE_FORMAT_COLOR_MJPG,
        ),
        (
            ColorFormat::Nv12,
            k4a_image_format_t::K4A_IMAGE_FORMAT_COLOR_NV12,
        ),
        (
            ColorFormat::Yuy2,
            k4a_image_format_t::K4A_IMAGE_FORMAT_COLOR_YUY2,
        ),
    ] {
        let h = RecordingHeader {
            serial: "000555000555".into(),
            depth_mode: None,
            color: Some((format, ColorResolution::R720p)),
            ir: false,
            start_offset_us: 500,
            calibration_json: Some(calibration_json()),
            ..Default::default()
        };
        let frames: Vec<Vec<u8>> = (0..3).map(|k| colour_bytes(format, k)).collect();
        let (_dir, path) = tmp(&format!(
            "colour-{}",
            holorig_k4a_record::color_mode_name(format)
        ));
        let mut w = RecordingWriter::create_file(&path, &h).expect("create");
        for (k, bytes) in frames.iter().enumerate() {
            w.write_frames(&Frames {
                color: Some(Image {
                    data: bytes,
                    device_timestamp_us: 500 + 33_333 * k as u64,
                }),
                ..Default::default()
            })
            .expect("write");
        }
        w.finish().expect("finish");
        let theirs = sdk_read(&sdk, &path);
        assert_eq!(
            theirs.config.color_format,
            sdk_format,
            "{}",
            holorig_k4a_record::color_mode_name(format)
        );
        assert_eq!(
            theirs.captures.len(),
            3,
            "{}",
            holorig_k4a_record::color_mode_name(format)
        );
        for (k, (c, bytes)) in theirs.captures.iter().zip(&frames).enumerate() {
            let img = c.color.as_ref().expect("a colour image");
            assert!(
                img.bytes == *bytes,
                "{} capture {k}: bytes differ",
                holorig_k4a_record::color_mode_name(format)
            );
            assert_eq!(img.timestamp_us, 500 + 33_333 * k as u64);
        }
        let mut rec = Recording::open_file(&path).expect("ours opens it");
        let dec = holorig_k4a_record::Decoder::new(rec.info());
        let mut raw = RawCapture::default();
        let mut cap = Capture::default();
        let mut n = 0;
        while rec.next_raw(&mut raw, true).expect("read") {
            dec.decode(&raw, &mut cap).expect("decode");
            let c = cap.color.as_ref().expect("colour");
            assert_eq!((c.width, c.height), (1280, 720));
            n += 1;
        }
        assert_eq!(n, 3);
    }
}
