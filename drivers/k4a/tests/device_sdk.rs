//! The device layer through the real SDK on a machine with no Azure Kinect: enumeration
//! counts zero and opening fails with the no-device error, naming what was sought.

#![cfg(not(k4a_headers_missing))]

use holorig_k4a::device::{self, Device, DeviceError};
use holorig_k4a::{DeviceConfig, K4aDevice};

/// Skips (passes) where a camera is attached: these tests are about its absence.
fn no_camera() -> bool {
    match device::installed_count() {
        Ok(0) => true,
        Ok(n) => {
            eprintln!("{n} Azure Kinect(s) attached: skipping the no-device checks");
            false
        }
        Err(e) => panic!("the SDK should load here: {e}"),
    }
}

#[test]
fn enumeration_through_the_sdk_finds_no_device() {
    if !no_camera() {
        return;
    }
    assert_eq!(device::serials().unwrap(), Vec::<Option<String>>::new());
}

#[test]
fn opening_by_serial_or_index_fails_with_no_device() {
    if !no_camera() {
        return;
    }
    let e = Device::open_serial("000123412345").unwrap_err();
    assert!(matches!(e, DeviceError::NoDevice { installed: 0, .. }));
    assert_eq!(
        e.to_string(),
        "no device: 0 Azure Kinect devices installed (looked for serial 000123412345)"
    );
    let e = Device::open(0).unwrap_err();
    assert_eq!(
        e.to_string(),
        "no device: 0 Azure Kinect devices installed (looked for index 0)"
    );
    // The RgbdSource checks the configuration, then fails the same way.
    let e = K4aDevice::open("000123412345", DeviceConfig::default(), 0)
        .err()
        .unwrap();
    assert!(matches!(e, DeviceError::NoDevice { .. }), "{e}");
    let bad = DeviceConfig {
        color: None,
        ..Default::default()
    };
    let e = K4aDevice::open("000123412345", bad, 0).err().unwrap();
    assert!(matches!(e, DeviceError::Config { .. }), "{e}");
}
