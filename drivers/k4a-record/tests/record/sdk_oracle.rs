//! The Azure Kinect SDK's own playback (libk4arecord, loaded at run time through holorig-k4a-sys)
//! as the oracle: the real recording and recordings libk4arecord writes here (with no device)
//! must read identically in ours: depth pixel-exact, colour bytes, IR, device timestamps,
//! calibration intrinsics.

use crate::common::{sdk, sdk_read};
use holorig_k4a_record::{RawCapture, Recording};
use k4a_sys::bindings::*;
use std::ffi::CString;
use std::path::{Path, PathBuf};

/// Our reader against the SDK's, capture by capture.
fn compare(path: &Path) -> usize {
    let sdk = sdk();
    let theirs = sdk_read(&sdk, path);
    let mut rec = Recording::open_file(path).expect("ours opens it");
    assert_eq!(
        rec.info().start_offset_ns / 1000,
        u64::from(theirs.config.start_timestamp_offset_usec)
    );
    let mut raw = RawCapture::default();
    let mut n = 0;
    while rec.next_raw(&mut raw, true).expect("ours reads it") {
        let t = theirs
            .captures
            .get(n)
            .expect("the SDK has as many captures");
        for (name, ours, sdk) in [
            ("colour", &raw.color, &t.color),
            ("depth", &raw.depth, &t.depth),
            ("IR", &raw.ir, &t.ir),
        ] {
            let Some(sdk) = sdk else {
                assert!(!ours.present, "capture {n}: {name} only in ours");
                continue;
            };
            assert!(ours.present, "capture {n}: {name} only in the SDK's");
            assert_eq!(ours.device_timestamp_us, sdk.timestamp_us, "{name} {n}");
            if name == "colour" {
                // MJPG, NV12, YUY2: the SDK hands the stored bytes back unchanged.
                assert!(ours.data == sdk.bytes, "capture {n}: colour bytes differ");
            } else {
                // The SDK's 16-bit images are native-endian; the file's b16g is big-endian.
                let mine: Vec<u8> = ours
                    .data
                    .chunks_exact(2)
                    .flat_map(|b| u16::from_be_bytes([b[0], b[1]]).to_ne_bytes())
                    .collect();
                assert!(mine == sdk.bytes, "capture {n}: {name} pixels differ");
            }
        }
        n += 1;
    }
    assert_eq!(n, theirs.captures.len());

    // Intrinsics of the recorded modes, as the SDK computes them.
    let Some(calibration) = theirs.calibration else {
        assert!(matches!(
            rec.calibration(),
            Err(holorig_k4a_record::RecordError::NoCalibration)
        ));
        return n;
    };
    let ours = rec.calibration().unwrap();
    for (k, c) in [
        (
            &ours.depth.intrinsics,
            &calibration.depth_camera_calibration,
        ),
        (
            &ours.color.intrinsics,
            &calibration.color_camera_calibration,
        ),
    ] {
        assert_eq!(
            (k.width as i32, k.height as i32),
            (c.resolution_width, c.resolution_height)
        );
        // SAFETY: `param` and `v` are two views of the same 15 floats.
        let p = unsafe { c.intrinsics.parameters.param };
        for (name, a, b) in [
            ("cx", k.cx, p.cx),
            ("cy", k.cy, p.cy),
            ("fx", k.fx, p.fx),
            ("fy", k.fy, p.fy),
            ("k1", k.k[0], p.k1),
            ("k6", k.k[5], p.k6),
            ("p1", k.p1, p.p1),
            ("p2", k.p2, p.p2),
        ] {
            assert!(
                (a - f64::from(b)).abs() <= 1e-4 * a.abs().max(1.0),
                "{name}: ours {a}, SDK {b}"
            );
        }
    }
    n
}

fn real() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/k4a/pyk4a-recording.mkv")
}

#[test]
fn real_recording_reads_as_the_sdk_reads_it() {
    assert_eq!(compare(&real()), 1);
}

/// Write a recording with libk4arecord and no device: depth, IR and NV12 colour images made
/// with k4a_image_create, `n` captures 33.333 ms apart.
fn sdk_write(sdk: &k4a_sys::Sdk, path: &Path, n: u64) {
    let api = sdk.api();
    let cpath = CString::new(path.to_str().unwrap()).unwrap();
    let config = k4a_device_configuration_t {
        color_format: k4a_image_format_t::K4A_IMAGE_FORMAT_COLOR_NV12,
        color_resolution: k4a_color_resolution_t::K4A_COLOR_RESOLUTION_720P,
        depth_mode: k4a_depth_mode_t::K4A_DEPTH_MODE_NFOV_2X2BINNED,
        camera_fps: k4a_fps_t::K4A_FRAMES_PER_SECOND_30,
        ..Default::default()
    };
    // SAFETY: valid C strings and out-pointers; each image and capture is released after use.
    unsafe {
        let mut rec: k4a_record_t = std::ptr::null_mut();
        assert_eq!(
            api.k4a_record_create(cpath.as_ptr(), std::ptr::null_mut(), config, &mut rec),
            k4a_result_t::K4A_RESULT_SUCCEEDED,
            "k4a_record_create with no device"
        );
        let tag = CString::new("HOLORIG_TEST").unwrap();
        let val = CString::new("sdk-written").unwrap();
        api.k4a_record_add_tag(rec, tag.as_ptr(), val.as_ptr());
        assert_eq!(
            api.k4a_record_write_header(rec),
            k4a_result_t::K4A_RESULT_SUCCEEDED
        );
        for i in 0..n {
            let mut cap: k4a_capture_t = std::ptr::null_mut();
            assert_eq!(
                api.k4a_capture_create(&mut cap),
                k4a_result_t::K4A_RESULT_SUCCEEDED
            );
            let ts = 1_000_000 + i * 33_333;
            let make = |fmt, w: i32, h: i32, stride: i32, fill: &dyn Fn(usize) -> u8| {
                let mut img: k4a_image_t = std::ptr::null_mut();
                assert_eq!(
                    api.k4a_image_create(fmt, w, h, stride, &mut img),
                    k4a_result_t::K4A_RESULT_SUCCEEDED
                );
                let len = api.k4a_image_get_size(img);
                let buf = std::slice::from_raw_parts_mut(api.k4a_image_get_buffer(img), len);
                for (j, b) in buf.iter_mut().enumerate() {
                    *b = fill(j);
                }
                api.k4a_image_set_device_timestamp_usec(img, ts);
                img
            };
            let k = i as usize;
            let depth = make(
                k4a_image_format_t::K4A_IMAGE_FORMAT_DEPTH16,
                320,
                288,
                640,
                &|j| ((j * 7 + k * 13) % 251) as u8,
            );
            let ir = make(
                k4a_image_format_t::K4A_IMAGE_FORMAT_IR16,
                320,
                288,
                640,
                &|j| ((j * 3 + k) % 253) as u8,
            );
            let color = make(
                k4a_image_format_t::K4A_IMAGE_FORMAT_COLOR_NV12,
                1280,
                720,
                1280,
                &|j| ((j / 5 + k) % 256) as u8,
            );
            api.k4a_capture_set_depth_image(cap, depth);
            api.k4a_capture_set_ir_image(cap, ir);
            api.k4a_capture_set_color_image(cap, color);
            assert_eq!(
                api.k4a_record_write_capture(rec, cap),
                k4a_result_t::K4A_RESULT_SUCCEEDED
            );
            api.k4a_image_release(depth);
            api.k4a_image_release(ir);
            api.k4a_image_release(color);
            api.k4a_capture_release(cap);
        }
        assert_eq!(
            api.k4a_record_flush(rec),
            k4a_result_t::K4A_RESULT_SUCCEEDED
        );
        api.k4a_record_close(rec);
    }
}

#[test]
fn recordings_libk4arecord_writes_read_in_ours() {
    let sdk = sdk();
    let dir = holorig_core::scratch::ScratchDir::new("sdk-written").expect("scratch dir");
    let path = dir.join("sdk-written.mkv");
    sdk_write(&sdk, &path, 5);
    let rec = Recording::open_file(&path).unwrap();
    assert_eq!(rec.info().tag("HOLORIG_TEST"), Some("sdk-written"));
    assert_eq!(
        rec.info().depth_mode,
        Some(holorig_k4a_calibration::DepthMode::NfovBinned)
    );
    assert_eq!(
        rec.info().color_format,
        Some(holorig_k4a_record::ColorFormat::Nv12)
    );
    let n = compare(&path);
    // Decoded: NV12 to BGRA at the track's size, depth as millimetres.
    let mut rec = Recording::open_file(&path).unwrap();
    let dec = holorig_k4a_record::Decoder::new(rec.info());
    let mut raw = RawCapture::default();
    let mut cap = holorig_core::capture::Capture::default();
    assert!(rec.next_raw(&mut raw, true).unwrap());
    dec.decode(&raw, &mut cap).unwrap();
    assert_eq!(
        cap.color.as_ref().map(|c| (c.width, c.height)),
        Some((1280, 720))
    );
    assert_eq!((cap.depth.width, cap.depth.height), (320, 288));
    assert_eq!(n, 5);
}
