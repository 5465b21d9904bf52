//! `holorig devices` through the real libusb and sysfs of this machine: with no Azure Kinect
//! attached it says so and counts the USB devices it saw; `--json` says the same in JSON.
//! Where USB cannot be enumerated at all (no /dev/bus/usb in a container) the line also says
//! why.

use std::process::Command;

fn devices(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("devices")
        .args(args)
        .output()
        .expect("run holorig");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn no_kinect_is_reported_with_the_usb_count() {
    let (ok, out, err) = devices(&[]);
    assert!(ok, "{out}{err}");
    if out.contains("depth ") {
        eprintln!("an Azure Kinect is attached: {out}");
        return;
    }
    assert!(
        out.starts_with("no Azure Kinect found (") && out.contains(" USB devices seen"),
        "{out}"
    );
    let (ok, out, _) = devices(&["--json"]);
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert!(v["usb_devices_seen"].is_u64());
    if !std::path::Path::new("/dev/bus/usb").exists() {
        assert!(
            v["usb_error"].as_str().unwrap().contains("/dev/bus/usb"),
            "{out}"
        );
    }
    assert_eq!(v["cameras"], serde_json::json!([]));
}
