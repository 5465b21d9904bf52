//! The Azure Kinect SDK's playback (libk4arecord, loaded at run time), shared by the tests
//! that use it as the oracle.
#![allow(dead_code)]

use k4a_sys::bindings::*;
use std::ffi::CString;
use std::path::Path;

/// The SDK, loaded (the tests need it: ./scripts/test fetches it).
pub fn sdk() -> k4a_sys::Sdk {
    k4a_sys::Sdk::load().expect("the Azure Kinect SDK loads (./scripts/test fetches it)")
}

/// One image of an SDK capture: bytes and device timestamp (microseconds).
#[derive(Debug, Default, PartialEq)]
pub struct SdkImage {
    pub bytes: Vec<u8>,
    pub timestamp_us: u64,
}

#[derive(Debug, Default)]
pub struct SdkCapture {
    pub color: Option<SdkImage>,
    pub depth: Option<SdkImage>,
    pub ir: Option<SdkImage>,
}

/// What the SDK's playback reads from one recording.
pub struct SdkRecording {
    /// Every capture, in order.
    pub captures: Vec<SdkCapture>,
    /// `k4a_playback_get_calibration`, when it succeeds.
    pub calibration: Option<k4a_calibration_t>,
    /// `k4a_playback_get_record_configuration`.
    pub config: k4a_record_configuration_t,
    /// `k4a_playback_get_tag` of K4A_DEVICE_SERIAL_NUMBER.
    pub serial: Option<String>,
}

/// Everything the SDK's playback gives for `path`.
pub fn sdk_read(sdk: &k4a_sys::Sdk, path: &Path) -> SdkRecording {
    let api = sdk.api();
    let cpath = CString::new(path.to_str().unwrap()).unwrap();
    let mut pb: k4a_playback_t = std::ptr::null_mut();
    // SAFETY: a valid C string and out-pointer; every handle obtained is released below.
    unsafe {
        assert_eq!(
            api.k4a_playback_open(cpath.as_ptr(), &mut pb),
            k4a_result_t::K4A_RESULT_SUCCEEDED
        );
        let mut c = k4a_calibration_t::default();
        // A recording written without a device has no calibration: the SDK fails here.
        let calibration = (api.k4a_playback_get_calibration(pb, &mut c)
            == k4a_result_t::K4A_RESULT_SUCCEEDED)
            .then_some(c);
        let mut config = k4a_record_configuration_t::default();
        assert_eq!(
            api.k4a_playback_get_record_configuration(pb, &mut config),
            k4a_result_t::K4A_RESULT_SUCCEEDED
        );
        let tag = CString::new("K4A_DEVICE_SERIAL_NUMBER").unwrap();
        let mut buf = [0 as std::ffi::c_char; 64];
        let mut len = buf.len();
        let serial = (api.k4a_playback_get_tag(pb, tag.as_ptr(), buf.as_mut_ptr(), &mut len)
            == k4a_buffer_result_t::K4A_BUFFER_RESULT_SUCCEEDED)
            .then(|| {
                std::ffi::CStr::from_ptr(buf.as_ptr())
                    .to_string_lossy()
                    .into_owned()
            });
        let mut captures = Vec::new();
        loop {
            let mut cap: k4a_capture_t = std::ptr::null_mut();
            let r = api.k4a_playback_get_next_capture(pb, &mut cap);
            if r != k4a_stream_result_t::K4A_STREAM_RESULT_SUCCEEDED {
                break;
            }
            let get = |img: k4a_image_t| {
                if img.is_null() {
                    return None;
                }
                let n = api.k4a_image_get_size(img);
                let p = api.k4a_image_get_buffer(img);
                let bytes = std::slice::from_raw_parts(p, n).to_vec();
                let timestamp_us = api.k4a_image_get_device_timestamp_usec(img);
                api.k4a_image_release(img);
                Some(SdkImage {
                    bytes,
                    timestamp_us,
                })
            };
            captures.push(SdkCapture {
                color: get(api.k4a_capture_get_color_image(cap)),
                depth: get(api.k4a_capture_get_depth_image(cap)),
                ir: get(api.k4a_capture_get_ir_image(cap)),
            });
            api.k4a_capture_release(cap);
        }
        api.k4a_playback_close(pb);
        SdkRecording {
            captures,
            calibration,
            config,
            serial,
        }
    }
}
