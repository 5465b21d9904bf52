//! The SLM window for real: an X server (Xvfb), Vulkan (Mesa's lavapipe where there is no GPU),
//! known patterns presented and the displayed pixels read back from the X server, pixel-exact.
//!
//! Needs the Debian packages xvfb and mesa-vulkan-drivers (libvulkan1 comes with it). winit
//! allows one event loop per process, so everything runs in one test on one X server.

use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_slm::window::{
    ColourSequential, LaserSwitch, MonitorSelector, WindowConfig, WindowError, WindowOutput,
    monitors,
};
use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use x11rb::connection::Connection;
use x11rb::protocol::randr::ConnectionExt as _;
use x11rb::protocol::xproto::{ConnectionExt as _, ImageFormat};
use x11rb::rust_connection::RustConnection;

const W: u32 = 320;
const H: u32 = 240;

/// An Xvfb server on a free display, killed on drop.
struct Xvfb {
    child: Child,
    display: String,
}

impl Xvfb {
    fn start(width: u32, height: u32) -> Self {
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
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Closes the window's display connection on drop.
struct DisplayGuard;

impl Drop for DisplayGuard {
    fn drop(&mut self) {
        holorig_slm::window::shutdown_display();
    }
}

/// Reads what the X server shows.
struct Capture {
    conn: RustConnection,
    root: u32,
}

impl Capture {
    fn new(display: &str) -> Self {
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

    /// The screen's pixels in the rectangle, as grey levels; `None` where a pixel is not grey.
    fn grey(&self, x: i16, y: i16, w: u32, h: u32) -> Vec<Option<u8>> {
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

    /// Wait (presentation is asynchronous) until the screen shows `expected` over the whole
    /// monitor; the first mismatch otherwise.
    fn wait_for(&self, expected: &[u8]) -> Result<(), String> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let got = self.grey(0, 0, W, H);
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
                        i as u32 % W,
                        i as u32 / W
                    ));
                }
                Some(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }
}

fn geometry(width: u32, height: u32, wavelengths_m: Vec<f64>) -> SlmGeometry {
    SlmGeometry {
        width,
        height,
        pixel_pitch_m: 8e-6,
        wavelengths_m,
        bit_depth: 8,
    }
}

fn config(monitor: MonitorSelector) -> WindowConfig {
    WindowConfig {
        name: "slm-test".into(),
        monitor,
        vsync: true,
        luts: Vec::new(),
        colour_sequential: None,
    }
}

fn gradient() -> Vec<u8> {
    (0..W * H).map(|i| ((i % W + i / W) % 256) as u8).collect()
}

fn checkerboard() -> Vec<u8> {
    (0..W * H)
        .map(|i| {
            if ((i % W) / 8 + (i / W) / 8).is_multiple_of(2) {
                0
            } else {
                255
            }
        })
        .collect()
}

fn random(seed: u64) -> Vec<u8> {
    let mut rng = holorig_core::rng::Rng::new(seed);
    (0..W * H).map(|_| (rng.next_u64() >> 56) as u8).collect()
}

/// Records the laser switch calls, and checks at each that the previous sub-frame is on screen.
struct Recorder {
    calls: Arc<Mutex<Vec<usize>>>,
    capture: Capture,
    /// What each sub-frame should show (the plane through its LUT).
    expected: Vec<Vec<u8>>,
    problems: Arc<Mutex<Vec<String>>>,
}

impl LaserSwitch for Recorder {
    fn select(&mut self, index: usize, wavelength_m: f64) -> Result<(), SlmError> {
        let mut calls = self.calls.lock().expect("calls");
        if index > 0
            && let Err(e) = self.capture.wait_for(&self.expected[index - 1])
        {
            self.problems.lock().expect("problems").push(format!(
                "before sub-frame {index} ({} nm), sub-frame {} was not shown: {e}",
                wavelength_m * 1e9,
                index - 1
            ));
        }
        calls.push(index);
        Ok(())
    }
}

#[test]
fn patterns_are_shown_pixel_exact_on_the_named_monitor() {
    let xvfb = Xvfb::start(W, H);
    // Dropped before the server: the display connection closes first, also when a check fails.
    let _display = DisplayGuard;
    // SAFETY: set before the window thread starts; no other thread of this process reads the
    // environment concurrently (this is the binary's only test).
    unsafe { std::env::set_var("DISPLAY", &xvfb.display) };
    let capture = Capture::new(&xvfb.display);

    // The monitor list is what RandR reports.
    let listed = monitors().expect("monitors");
    // GetMonitors is RandR 1.5: announce the version first, as the protocol asks.
    capture
        .conn
        .randr_query_version(1, 5)
        .expect("RandR QueryVersion")
        .reply()
        .expect("RandR version");
    let randr = capture
        .conn
        .randr_get_monitors(capture.root, true)
        .expect("RandR GetMonitors")
        .reply()
        .expect("GetMonitors reply");
    let reported: Vec<(String, i16, i16, u16, u16)> = randr
        .monitors
        .iter()
        .map(|m| {
            let name = capture
                .conn
                .get_atom_name(m.name)
                .expect("atom")
                .reply()
                .expect("name");
            (
                String::from_utf8_lossy(&name.name).into_owned(),
                m.x,
                m.y,
                m.width,
                m.height,
            )
        })
        .collect();
    let ours: Vec<(String, i16, i16, u16, u16)> = listed
        .iter()
        .map(|m| {
            (
                m.name.clone(),
                m.x as i16,
                m.y as i16,
                m.width as u16,
                m.height as u16,
            )
        })
        .collect();
    assert!(!ours.is_empty(), "no monitors listed");
    assert_eq!(ours, reported, "the monitors listed are RandR's");
    let name = listed[0].name.clone();

    // Wrong monitors and sizes are refused with what the display has.
    let one = || geometry(W, H, vec![532e-9]);
    let e = WindowOutput::open(config(MonitorSelector::Name("DP-7".into())), one())
        .map(drop)
        .expect_err("no such monitor");
    assert!(matches!(e, WindowError::NoMonitor { .. }), "{e}");
    let text = e.to_string();
    assert!(
        text.contains("'DP-7'") && text.contains(&format!("'{name}' {W}x{H}+0+0")),
        "{text}"
    );
    let e = WindowOutput::open(config(MonitorSelector::Index(listed.len())), one())
        .map(drop)
        .expect_err("index past the list");
    assert!(matches!(e, WindowError::NoMonitor { .. }), "{e}");
    let e = WindowOutput::open(
        config(MonitorSelector::Name(name.clone())),
        geometry(300, 200, vec![532e-9]),
    )
    .map(drop)
    .expect_err("wrong size");
    let text = e.to_string();
    assert!(
        text.contains(&format!("{W}x{H}")) && text.contains("300x200"),
        "{text}"
    );
    let e = WindowOutput::open(
        config(MonitorSelector::Primary),
        geometry(W, H, vec![638e-9, 520e-9]),
    )
    .map(drop)
    .expect_err("two planes, not colour-sequential");
    assert!(e.to_string().contains("colour-sequential"), "{e}");

    // Patterns from host memory.
    let mut out = WindowOutput::open(config(MonitorSelector::Name(name.clone())), one())
        .expect("open the window");
    assert_eq!(out.monitor(), &listed[0]);
    assert!(out.x11_window().is_some());
    let mut frame = SlmFrame {
        width: W,
        height: H,
        ..Default::default()
    };
    for (what, plane) in [
        ("gradient", gradient()),
        ("checkerboard", checkerboard()),
        ("random", random(7)),
    ] {
        frame.planes = vec![plane];
        out.present(&frame).expect("present");
        capture
            .wait_for(&frame.planes[0])
            .unwrap_or_else(|e| panic!("{what}: {e}"));
    }
    let bad = SlmFrame {
        width: W,
        height: H - 1,
        planes: vec![vec![0; (W * (H - 1)) as usize]],
        ..Default::default()
    };
    assert!(matches!(out.present(&bad), Err(SlmError::Geometry { .. })));

    // A plane that is already a texture on the window's device goes GPU to GPU.
    let texture = out.device().create_texture(&wgpu::TextureDescriptor {
        label: Some("cgh"),
        size: wgpu::Extent3d {
            width: W,
            height: H,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::R8Unorm,
        usage: wgpu::TextureUsages::COPY_SRC | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    let on_gpu = random(99);
    out.queue().write_texture(
        texture.as_image_copy(),
        &on_gpu,
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(W),
            rows_per_image: Some(H),
        },
        texture.size(),
    );
    let wrong = out.device().create_texture(&wgpu::TextureDescriptor {
        label: Some("rgba"),
        size: texture.size(),
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba8Unorm,
        usage: wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    });
    let e = out.present_textures(&[&wrong]).expect_err("not R8Unorm");
    assert!(e.to_string().contains("Rgba8Unorm"), "{e}");
    out.present_textures(&[&texture])
        .expect("present a texture");
    capture
        .wait_for(&on_gpu)
        .unwrap_or_else(|e| panic!("texture: {e}"));
    let presented = out.presented();
    assert_eq!(presented, 4);
    drop(out);

    // Colour-sequential: R, G, B in turn, each through its LUT, the laser switched before each.
    let luts: Vec<[u8; 256]> = vec![
        std::array::from_fn(|i| i as u8),
        std::array::from_fn(|i| 255 - i as u8),
        std::array::from_fn(|i| (i as u8 / 2) + 64),
    ];
    let planes = vec![gradient(), checkerboard(), random(3)];
    let expected: Vec<Vec<u8>> = planes
        .iter()
        .zip(&luts)
        .map(|(p, lut)| p.iter().map(|&v| lut[v as usize]).collect())
        .collect();
    let calls = Arc::new(Mutex::new(Vec::new()));
    let problems = Arc::new(Mutex::new(Vec::new()));
    let mut cfg = config(MonitorSelector::Index(0));
    // Without vsync too: presentation is immediate but still complete and in order.
    cfg.vsync = false;
    cfg.luts = luts;
    cfg.colour_sequential = Some(ColourSequential {
        laser_switch: Box::new(Recorder {
            calls: Arc::clone(&calls),
            capture: Capture::new(&xvfb.display),
            expected: expected.clone(),
            problems: Arc::clone(&problems),
        }),
    });
    let mut out = WindowOutput::open(cfg, geometry(W, H, vec![638e-9, 520e-9, 450e-9]))
        .expect("open colour-sequential");
    let frame = SlmFrame {
        width: W,
        height: H,
        planes,
        ..Default::default()
    };
    for _ in 0..2 {
        out.present(&frame).expect("present");
        capture
            .wait_for(&expected[2])
            .unwrap_or_else(|e| panic!("last sub-frame: {e}"));
    }
    assert_eq!(*calls.lock().expect("calls"), [0, 1, 2, 0, 1, 2]);
    let problems = problems.lock().expect("problems");
    assert!(problems.is_empty(), "{problems:?}");
}
