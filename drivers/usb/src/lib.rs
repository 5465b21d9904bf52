//! The Azure Kinects on USB (through libusb): where they sit (bus, port path, host controller
//! from sysfs) and at what speed, with warnings for set-ups that drop frames (cameras sharing a
//! host controller, cameras at USB 2 speed); and the hot-plug watcher that turns libusb's
//! arrival and removal events into [`HotplugEvent`]s.

use holorig_core::source::HotplugEvent;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

/// Microsoft's USB vendor id.
pub const MICROSOFT_VID: u16 = 0x045e;
/// The Azure Kinect's depth sensor (its serial is the device's), as the SDK's
/// `usb_device_ids.h` names it.
pub const DEPTH_PID: u16 = 0x097c;
/// The Azure Kinect's colour camera (a UVC device), from the same header.
pub const COLOR_PID: u16 = 0x097d;

/// What part of an Azure Kinect a USB device is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    /// The depth sensor (and IMU): the device's identity.
    Depth,
    /// The colour camera (UVC).
    Color,
}

/// The part a vendor/product id pair is, if an Azure Kinect's camera.
pub fn part_of(vid: u16, pid: u16) -> Option<Part> {
    match (vid, pid) {
        (MICROSOFT_VID, DEPTH_PID) => Some(Part::Depth),
        (MICROSOFT_VID, COLOR_PID) => Some(Part::Color),
        _ => None,
    }
}

/// One Azure Kinect camera function on the bus.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct UsbCamera {
    /// Which part.
    pub part: Part,
    /// Serial number (sysfs's `serial`), when readable.
    pub serial: Option<String>,
    /// USB bus number.
    pub bus: u8,
    /// Port path, e.g. `2-1.3` (sysfs's name for the device).
    pub port_path: String,
    /// Negotiated speed, Mbit/s (0 unknown).
    pub speed_mbps: u32,
    /// The host controller's PCI address (e.g. `0000:00:14.0`), when sysfs shows it.
    pub controller: Option<String>,
}

/// What `holorig devices` found.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// USB devices of any kind seen.
    pub usb_devices_seen: usize,
    /// The Azure Kinects' camera functions.
    pub cameras: Vec<UsbCamera>,
    /// Problems with the set-up.
    pub warnings: Vec<String>,
    /// Why USB could not be enumerated at all (libusb failed to start), if so.
    pub usb_error: Option<String>,
}

/// The sysfs name of a device: `BUS-P1.P2...`.
pub fn port_path(bus: u8, ports: &[u8]) -> String {
    let ports: Vec<String> = ports.iter().map(|p| p.to_string()).collect();
    format!("{bus}-{}", ports.join("."))
}

/// The host controller's PCI address in a device's resolved sysfs path: the last
/// `DDDD:BB:DD.F` component before the `usbN` root hub.
pub fn controller_in_path(path: &str) -> Option<String> {
    let parts: Vec<&str> = path.split('/').collect();
    let root = parts.iter().position(|p| {
        p.strip_prefix("usb")
            .is_some_and(|n| n.parse::<u32>().is_ok())
    })?;
    parts[..root]
        .iter()
        .rev()
        .find(|p| is_pci_address(p))
        .map(|p| p.to_string())
}

fn is_pci_address(s: &str) -> bool {
    let b = s.as_bytes();
    b.len() == 12
        && b[4] == b':'
        && b[7] == b':'
        && b[10] == b'.'
        && s.chars()
            .enumerate()
            .all(|(i, c)| [4, 7, 10].contains(&i) || c.is_ascii_hexdigit())
}

/// Warnings for a set of cameras: depth sensors below USB 3 speed, and controllers serving
/// more than one depth sensor (each streams up to ~1.5 Gbit/s with colour; a shared
/// controller drops frames).
pub fn warnings(cameras: &[UsbCamera]) -> Vec<String> {
    let mut out = Vec::new();
    let name = |c: &UsbCamera| {
        format!(
            "{} ({})",
            c.serial.as_deref().unwrap_or("serial unknown"),
            c.port_path
        )
    };
    for c in cameras.iter().filter(|c| c.part == Part::Depth) {
        if c.speed_mbps != 0 && c.speed_mbps < 5000 {
            out.push(format!(
                "{} runs at USB 2 speed ({} Mbit/s): use a USB 3 port and cable",
                name(c),
                c.speed_mbps
            ));
        }
    }
    let mut by_controller: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    for c in cameras.iter().filter(|c| c.part == Part::Depth) {
        if let Some(ctl) = &c.controller {
            by_controller.entry(ctl).or_default().push(name(c));
        }
    }
    for (ctl, names) in by_controller {
        if names.len() > 1 {
            out.push(format!(
                "{} cameras share host controller {ctl}: {}; give each its own controller",
                names.len(),
                names.join(", ")
            ));
        }
    }
    out
}

fn speed_mbps(s: rusb::Speed) -> u32 {
    match s {
        rusb::Speed::Low => 1,
        rusb::Speed::Full => 12,
        rusb::Speed::High => 480,
        rusb::Speed::Super => 5000,
        rusb::Speed::SuperPlus => 10_000,
        _ => 0,
    }
}

fn sysfs_serial(port: &str) -> Option<String> {
    let s = std::fs::read_to_string(Path::new("/sys/bus/usb/devices").join(port).join("serial"))
        .ok()?;
    Some(s.trim().to_string()).filter(|s| !s.is_empty())
}

fn sysfs_controller(port: &str) -> Option<String> {
    let p = std::fs::canonicalize(Path::new("/sys/bus/usb/devices").join(port)).ok()?;
    controller_in_path(&p.to_string_lossy())
}

fn describe<T: rusb::UsbContext>(d: &rusb::Device<T>) -> Option<UsbCamera> {
    let desc = d.device_descriptor().ok()?;
    let part = part_of(desc.vendor_id(), desc.product_id())?;
    let ports = d.port_numbers().unwrap_or_default();
    let port = port_path(d.bus_number(), &ports);
    Some(UsbCamera {
        part,
        serial: sysfs_serial(&port),
        bus: d.bus_number(),
        speed_mbps: speed_mbps(d.speed()),
        controller: sysfs_controller(&port),
        port_path: port,
    })
}

/// Enumerate the USB bus. A machine where libusb cannot start (no /dev/bus/usb, as in a
/// container) has no cameras either: that is reported, not an error.
pub fn scan() -> Report {
    use rusb::UsbContext;
    // An own context: rusb's global one panics when libusb cannot start.
    let list = rusb::Context::new().and_then(|c| c.devices());
    match list {
        Ok(list) => {
            let cameras: Vec<UsbCamera> = list.iter().filter_map(|d| describe(&d)).collect();
            Report {
                usb_devices_seen: list.len(),
                warnings: warnings(&cameras),
                cameras,
                usb_error: None,
            }
        }
        Err(e) => Report {
            usb_devices_seen: 0,
            cameras: Vec::new(),
            warnings: Vec::new(),
            usb_error: Some(format!(
                "libusb could not start ({e}){}",
                if Path::new("/dev/bus/usb").exists() {
                    ""
                } else {
                    ": /dev/bus/usb does not exist here"
                }
            )),
        },
    }
}

/// The report as text.
pub fn render(r: &Report) -> String {
    let mut s = String::new();
    if r.cameras.is_empty() {
        s.push_str(&format!(
            "no Azure Kinect found ({} USB devices seen{})\n",
            r.usb_devices_seen,
            r.usb_error
                .as_deref()
                .map(|e| format!("; {e}"))
                .unwrap_or_default()
        ));
    }
    for c in &r.cameras {
        s.push_str(&format!(
            "{:<6} serial {:<14} port {:<10} {:>6} Mbit/s  controller {}\n",
            format!("{:?}", c.part).to_lowercase(),
            c.serial.as_deref().unwrap_or("?"),
            c.port_path,
            c.speed_mbps,
            c.controller.as_deref().unwrap_or("?")
        ));
    }
    for w in &r.warnings {
        s.push_str(&format!("warning: {w}\n"));
    }
    s
}

/// Why USB could not be watched.
#[derive(Debug, thiserror::Error)]
pub enum UsbError {
    /// libusb refused (no USB access, no hot-plug registration).
    #[error("libusb: {0}")]
    Usb(#[from] rusb::Error),
    /// The watcher's thread could not be started.
    #[error("could not start the hot-plug thread: {0}")]
    Thread(std::io::Error),
}

/// Watches libusb's hot-plug events for Azure Kinect depth sensors and sends
/// [`HotplugEvent`]s with their serials. Stops (and joins its thread) on drop.
pub struct HotplugWatcher {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

struct Callback {
    tx: mpsc::Sender<HotplugEvent>,
    /// Serial by port path: a device that left can no longer be asked for its serial.
    known: Arc<Mutex<HashMap<String, String>>>,
}

impl<T: rusb::UsbContext> rusb::Hotplug<T> for Callback {
    fn device_arrived(&mut self, device: rusb::Device<T>) {
        let Some(c) = describe(&device) else { return };
        if let Some(serial) = c.serial {
            if let Ok(mut k) = self.known.lock() {
                k.insert(c.port_path, serial.clone());
            }
            let _ = self.tx.send(HotplugEvent::Arrived { serial });
        }
    }

    fn device_left(&mut self, device: rusb::Device<T>) {
        let port = port_path(
            device.bus_number(),
            &device.port_numbers().unwrap_or_default(),
        );
        let serial = self.known.lock().ok().and_then(|mut k| k.remove(&port));
        if let Some(serial) = serial {
            let _ = self.tx.send(HotplugEvent::Left { serial });
        }
    }
}

impl HotplugWatcher {
    /// Start watching; `None` where libusb has no hot-plug support here.
    pub fn start(tx: mpsc::Sender<HotplugEvent>) -> Result<Option<Self>, UsbError> {
        use rusb::UsbContext;
        // An own context first: rusb's capability check uses the global one, which panics
        // when libusb cannot start.
        let context = rusb::Context::new()?;
        if !rusb::has_hotplug() {
            return Ok(None);
        }
        let callback = Callback {
            tx,
            known: Arc::new(Mutex::new(HashMap::new())),
        };
        let mut builder = rusb::HotplugBuilder::new();
        builder
            .vendor_id(MICROSOFT_VID)
            .product_id(DEPTH_PID)
            .enumerate(true);
        let registration: rusb::Registration<rusb::Context> =
            builder.register(&context, Box::new(callback))?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("usb-hotplug".into())
            .spawn(move || {
                let _registration = registration;
                while !flag.load(Ordering::Relaxed) {
                    if context
                        .handle_events(Some(Duration::from_millis(100)))
                        .is_err()
                    {
                        std::thread::sleep(Duration::from_millis(100));
                    }
                }
            })
            .map_err(UsbError::Thread)?;
        Ok(Some(Self {
            stop,
            thread: Some(thread),
        }))
    }
}

impl Drop for HotplugWatcher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(serial: &str, port: &str, mbps: u32, ctl: &str) -> UsbCamera {
        UsbCamera {
            part: Part::Depth,
            serial: Some(serial.into()),
            bus: 2,
            port_path: port.into(),
            speed_mbps: mbps,
            controller: Some(ctl.into()),
        }
    }

    #[test]
    fn ids_ports_and_controllers_are_read_as_sysfs_writes_them() {
        assert_eq!(part_of(0x045e, 0x097c), Some(Part::Depth));
        assert_eq!(part_of(0x045e, 0x097d), Some(Part::Color));
        assert_eq!(part_of(0x045e, 0x0001), None);
        assert_eq!(port_path(2, &[1, 3, 4]), "2-1.3.4");
        assert_eq!(
            controller_in_path("/sys/devices/pci0000:00/0000:00:14.0/usb2/2-1/2-1.3"),
            Some("0000:00:14.0".into())
        );
        // Behind a PCIe bridge: the controller is the address nearest the root hub.
        assert_eq!(
            controller_in_path("/sys/devices/pci0000:00/0000:00:1c.0/0000:03:00.0/usb4/4-2"),
            Some("0000:03:00.0".into())
        );
        assert_eq!(controller_in_path("/sys/devices/platform/usb1/1-1"), None);
    }

    #[test]
    fn the_hotplug_watcher_starts_or_says_why_not() {
        // This machine may lack USB entirely (no /dev/bus/usb): then libusb refuses to start
        // and the watcher reports it; where it starts, it stops cleanly on drop.
        let (tx, _rx) = mpsc::channel();
        match HotplugWatcher::start(tx) {
            Ok(w) => drop(w),
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    }

    #[test]
    fn shared_controllers_and_usb2_speed_are_warned_about() {
        let cams = [
            cam("000111", "2-1", 5000, "0000:00:14.0"),
            cam("000222", "2-2", 5000, "0000:00:14.0"),
            cam("000333", "4-1", 480, "0000:03:00.0"),
            UsbCamera {
                part: Part::Color,
                ..cam("000111", "2-1.1", 480, "0000:00:14.0")
            },
        ];
        let w = warnings(&cams);
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w[0].contains("000333") && w[0].contains("USB 2"), "{w:?}");
        assert!(
            w[1].contains("2 cameras share host controller 0000:00:14.0"),
            "{w:?}"
        );
        assert!(warnings(&cams[..1]).is_empty());
        let text = render(&Report {
            usb_devices_seen: 7,
            cameras: Vec::new(),
            warnings: Vec::new(),
            usb_error: None,
        });
        assert_eq!(text, "no Azure Kinect found (7 USB devices seen)\n");
    }
}
