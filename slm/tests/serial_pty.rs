//! The serial SLM control against a device played on the master side of a real pseudo-terminal.

use holorig_slm::serial::{ControlSwitch, LineControl, LineSettings, SerialError, SlmControl};
use holorig_slm::window::LaserSwitch;
use std::io::{BufRead, BufReader, Write};
use std::os::fd::{FromRawFd, OwnedFd};
use std::sync::mpsc::{Sender, channel};
use std::time::Duration;

/// A pty pair: the master (the device's end) and the slave's path (the host's port).
struct Pty {
    master: std::fs::File,
    /// Held open so the pair lives while the port is reopened.
    _slave: OwnedFd,
    path: String,
}

fn openpty() -> Pty {
    let (mut master, mut slave) = (-1, -1);
    // SAFETY: openpty writes two fds into the out-pointers; name, termios and winsize are optional.
    let rc = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: the buffer is 128 bytes and ttyname_r NUL-terminates within it.
    let rc = unsafe { libc::ttyname_r(slave, name.as_mut_ptr(), name.len()) };
    assert_eq!(rc, 0, "ttyname_r");
    // SAFETY: NUL-terminated by ttyname_r.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: both fds are fresh from openpty and owned here alone.
    unsafe {
        Pty {
            master: std::fs::File::from_raw_fd(master),
            _slave: OwnedFd::from_raw_fd(slave),
            path,
        }
    }
}

/// How the played device answers the n-th line it receives (0-based).
type Script = fn(usize, &str) -> Vec<(Duration, String)>;

/// Play a device on the master: every received line is reported on `seen`, then answered by the
/// script (each answer after its delay). Ends when the host side closes.
fn device(
    master: std::fs::File,
    script: Script,
    seen: Sender<String>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut out = master.try_clone().expect("clone master");
        let mut lines = BufReader::new(master);
        let mut line = String::new();
        let mut n = 0;
        // EIO once every slave fd is closed ends the loop.
        while lines.read_line(&mut line).map(|r| r > 0).unwrap_or(false) {
            let received = line.trim_end().to_string();
            for (delay, answer) in script(n, &received) {
                std::thread::sleep(delay);
                if out.write_all(answer.as_bytes()).is_err() {
                    return;
                }
            }
            let _ = seen.send(received);
            n += 1;
            line.clear();
        }
    })
}

fn settings(tries: u32) -> LineSettings {
    LineSettings {
        timeout: Duration::from_millis(300),
        tries,
        ..Default::default()
    }
}

fn keyword(line: &str) -> &str {
    line.split(' ').next().unwrap_or("")
}

#[test]
fn commands_go_out_in_the_documented_form_and_replies_are_parsed() {
    let pty = openpty();
    let (tx, rx) = channel();
    let dev = device(
        pty.master,
        |_, line| {
            let reply = match keyword(line) {
                "STATUS?" => "OK STATUS? wl=532 gamma=2.200 temp_c=31.5\r\n".to_string(),
                "WL" if line == "WL 9999" => {
                    "ERR WL wavelength 9999 nm out of range 400..1100\n".into()
                }
                k => format!("OK {k}\n"),
            };
            vec![(Duration::ZERO, reply)]
        },
        tx,
    );
    let mut slm = LineControl::open(&pty.path, settings(3)).expect("open the pty");
    slm.set_wavelength_nm(532).expect("WL");
    let lut: [u8; 256] = std::array::from_fn(|i| 255 - i as u8);
    slm.load_lut(&lut).expect("LUT");
    slm.set_gamma(2.2).expect("GAMMA");
    let status = slm.status().expect("STATUS");
    assert_eq!(status.get("wl"), Some("532"));
    assert_eq!(status.get("temp_c"), Some("31.5"));
    assert_eq!(status.fields.len(), 3);
    let e = slm.set_wavelength_nm(9999).expect_err("refused");
    match &e {
        SerialError::Device {
            command, message, ..
        } => {
            assert_eq!(command, "WL");
            assert!(message.contains("out of range"), "{e}");
        }
        other => panic!("expected a device error, got {other}"),
    }
    assert!(matches!(
        slm.set_gamma(f64::NAN),
        Err(SerialError::Argument(_))
    ));
    assert_eq!(slm.sends(), 5, "no retries on clean replies or refusals");
    drop(slm);
    drop(pty._slave);
    dev.join().expect("device thread");
    let seen: Vec<String> = rx.iter().collect();
    assert_eq!(seen[0], "WL 532");
    assert_eq!(seen[1].len(), 4 + 512);
    assert!(seen[1].starts_with("LUT FFFEFD"), "{}", &seen[1][..12]);
    assert!(seen[1].ends_with("020100"));
    assert_eq!(seen[2], "GAMMA 2.200");
    assert_eq!(seen[3], "STATUS?");
    assert_eq!(seen[4], "WL 9999");
}

#[test]
fn late_and_garbled_replies_are_retried_and_stale_ones_skipped() {
    let pty = openpty();
    let (tx, rx) = channel();
    let dev = device(
        pty.master,
        |n, line| match n {
            // The first WL is answered after the host's 300 ms timeout: the late OK lands while
            // the host waits for the retry's answer, which comes promptly.
            0 => vec![(Duration::from_millis(450), "OK WL\n".into())],
            // Garbage to the first GAMMA, then a proper answer to its retry.
            2 => vec![(Duration::ZERO, "\u{7}#!%\n".into())],
            // A stale answer to another command, then the real one.
            4 => vec![
                (Duration::ZERO, "OK WL\n".into()),
                (Duration::ZERO, "OK STATUS? ready=1\n".into()),
            ],
            _ => vec![(Duration::ZERO, format!("OK {}\n", keyword(line)))],
        },
        tx,
    );
    let mut slm = LineControl::open(&pty.path, settings(3)).expect("open");
    slm.set_wavelength_nm(633).expect("WL after a retry");
    slm.set_gamma(1.0).expect("GAMMA after a garbled reply");
    let status = slm.status().expect("STATUS past a stale line");
    assert_eq!(status.get("ready"), Some("1"));
    assert_eq!(slm.sends(), 5);
    drop(slm);
    drop(pty._slave);
    dev.join().expect("device");
    let seen: Vec<String> = rx.iter().collect();
    assert_eq!(
        seen,
        ["WL 633", "WL 633", "GAMMA 1.000", "GAMMA 1.000", "STATUS?"]
    );
}

#[test]
fn a_silent_device_times_out_after_every_try() {
    let pty = openpty();
    let (tx, rx) = channel();
    let dev = device(pty.master, |_, _| Vec::new(), tx);
    let mut slm = LineControl::open(&pty.path, settings(3)).expect("open");
    let e = slm.status().expect_err("never answered");
    match &e {
        SerialError::Timeout {
            command,
            tries,
            timeout_ms,
            last,
            ..
        } => {
            assert_eq!((command.as_str(), *tries, *timeout_ms), ("STATUS?", 3, 300));
            assert_eq!(last, "no reply");
        }
        other => panic!("expected a timeout, got {other}"),
    }
    assert!(e.to_string().contains(&pty.path), "{e}");
    drop(slm);
    drop(pty._slave);
    dev.join().expect("device");
    assert_eq!(rx.iter().count(), 3, "sent once per try");
}

#[test]
fn a_missing_or_busy_port_is_named() {
    let e = LineControl::open("/dev/holorig-no-such-port", settings(1))
        .map(drop)
        .expect_err("missing");
    assert!(
        matches!(&e, SerialError::Missing { path } if path == "/dev/holorig-no-such-port"),
        "{e}"
    );
    let pty = openpty();
    let _first = LineControl::open(&pty.path, settings(1)).expect("first open");
    let e = LineControl::open(&pty.path, settings(1))
        .map(drop)
        .expect_err("busy");
    assert!(
        matches!(&e, SerialError::Busy { path, .. } if *path == pty.path),
        "{e}"
    );
}

#[test]
fn the_control_switch_sends_each_sub_frames_wavelength() {
    let pty = openpty();
    let (tx, rx) = channel();
    let dev = device(
        pty.master,
        |_, line| {
            let reply = if line == "WL 450" {
                "ERR WL no blue laser\n".to_string()
            } else {
                format!("OK {}\n", keyword(line))
            };
            vec![(Duration::ZERO, reply)]
        },
        tx,
    );
    let mut switch = ControlSwitch {
        control: LineControl::open(&pty.path, settings(2)).expect("open"),
        output: "viewer0".into(),
    };
    switch.select(0, 638e-9).expect("red");
    switch.select(1, 520.2e-9).expect("green");
    let e = switch.select(2, 450e-9).expect_err("refused");
    assert!(
        e.to_string().contains("viewer0") && e.to_string().contains("no blue laser"),
        "{e}"
    );
    assert!(switch.select(0, f64::NAN).is_err());
    drop(switch);
    drop(pty._slave);
    dev.join().expect("device");
    let seen: Vec<String> = rx.iter().collect();
    assert_eq!(seen, ["WL 638", "WL 520", "WL 450"]);
}
