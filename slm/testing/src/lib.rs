//! Test support for the SLM window tests (holorig-slm's and holorig-display-gpu's): a real X
//! server (Xvfb, the Debian package xvfb) on a free display, and captures of the pixels it shows.
//! Panics on failure: it is used by tests only.

#![warn(missing_docs)]

use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use x11rb::connection::Connection;
use x11rb::protocol::xproto::{ConnectionExt as _, ImageFormat};
use x11rb::rust_connection::RustConnection;

/// An Xvfb server on a free display, killed on drop.
pub struct Xvfb {
    child: Child,
    /// Its display name (":N"), for `DISPLAY`.
    pub display: String,
}

impl Xvfb {
    /// Starts a server with one `width x height` screen of depth 24 and waits until it accepts
    /// connections.
    pub fn start(width: u32, height: u32) -> Self {
        // -displayfd: the server picks a free display and writes its number once it accepts
        // connections, so there is no socket polling.
        let mut child = Command::new("Xvfb")
            .args([
                "-displayfd",
                "1",
                "-nolisten",
                "tcp",
                "-noreset",
                "-screen",
                "0",
            ])
            .arg(format!("{width}x{height}x24"))
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| {
                panic!("cannot run Xvfb ({e}): the window tests need the Debian package xvfb")
            });
        let mut line = String::new();
        let stdout = child.stdout.take().expect("piped stdout");
        let read = std::io::BufReader::new(stdout).read_line(&mut line);
        let number = line.trim();
        if read.is_err() || number.is_empty() {
            let _ = child.kill();
            let status = child.wait();
            panic!("Xvfb did not report a display (exit: {status:?}); see its messages above");
        }
        Self {
            display: format!(":{number}"),
            child,
        }
    }

    /// [`Xvfb::start`], then `DISPLAY` set to it for this process (the windows open there).
    ///
    /// # Safety
    ///
    /// No other thread of the process may read or write the environment meanwhile: call it
    /// before any window or display thread starts (first thing in a binary's only test).
    pub unsafe fn start_as_display(width: u32, height: u32) -> Self {
        let server = Self::start(width, height);
        // SAFETY: the caller guarantees no concurrent access to the environment.
        unsafe { std::env::set_var("DISPLAY", &server.display) };
        server
    }
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Reads what the X server shows on its root window.
pub struct Capture {
    /// The connection (for further requests of a test's own, e.g. RandR).
    pub conn: RustConnection,
    /// The root window of the default screen.
    pub root: u32,
}

impl Capture {
    /// Connects to `display`; the screen must be 24-bit colour in 32-bit LSB-first pixels (Xvfb's).
    pub fn new(display: &str) -> Self {
        let (conn, screen) = x11rb::connect(Some(display)).expect("connect to Xvfb");
        let setup = conn.setup();
        let format = setup
            .pixmap_formats
            .iter()
            .find(|f| f.depth == 24)
            .expect("a depth-24 pixmap format");
        assert_eq!(format.bits_per_pixel, 32, "capture expects 32-bit pixels");
        assert_eq!(
            setup.image_byte_order,
            x11rb::protocol::xproto::ImageOrder::LSB_FIRST
        );
        let root = setup.roots[screen].root;
        Self { conn, root }
    }

    /// The screen's pixels in the rectangle (pixels), row-major, as grey levels; `None` where a
    /// pixel is not grey.
    pub fn grey(&self, x: i16, y: i16, w: u32, h: u32) -> Vec<Option<u8>> {
        let image = self
            .conn
            .get_image(
                ImageFormat::Z_PIXMAP,
                self.root,
                x,
                y,
                w as u16,
                h as u16,
                !0,
            )
            .expect("GetImage")
            .reply()
            .expect("GetImage reply");
        // LSB-first 32-bit pixels: B, G, R, pad.
        image
            .data
            .chunks_exact(4)
            .map(|p| (p[0] == p[1] && p[1] == p[2]).then_some(p[0]))
            .collect()
    }

    /// Waits (presentation is asynchronous, up to 10 s) until the `w x h` pixels at the screen's
    /// top left show the grey levels `expected` (row-major); the mismatch otherwise.
    pub fn wait_for(&self, w: u32, h: u32, expected: &[u8]) -> Result<(), String> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let got = self.grey(0, 0, w, h);
            let bad = got
                .iter()
                .zip(expected)
                .enumerate()
                .find(|(_, (g, e))| **g != Some(**e));
            match bad {
                None => return Ok(()),
                Some((i, (g, e))) if Instant::now() > deadline => {
                    let n = got
                        .iter()
                        .zip(expected)
                        .filter(|(g, e)| **g != Some(**e))
                        .count();
                    return Err(format!(
                        "{n} pixels differ; first at ({}, {}): shown {g:?}, expected {e}",
                        i as u32 % w,
                        i as u32 / w
                    ));
                }
                Some(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }
}
