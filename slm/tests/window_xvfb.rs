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
use holorig_slm_testing::{Capture, Xvfb};
use std::sync::{Arc, Mutex};
use x11rb::protocol::randr::ConnectionExt as _;
use x11rb::protocol::xproto::ConnectionExt as _;

const W: u32 = 320;
const H: u32 = 240;

/// Closes the window's display connection on drop.
struct DisplayGuard;

impl Drop for DisplayGuard {
    fn drop(&mut self) {
        holorig_slm::window::shutdown_display();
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
            && let Err(e) = self.capture.wait_for(W, H, &self.expected[index - 1])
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
    // SAFETY: this binary's only test, before any window thread: nothing else reads the
    // environment meanwhile.
    let xvfb = unsafe { Xvfb::start_as_display(W, H) };
    // Dropped before the server: the display connection closes first, also when a check fails.
    let _display = DisplayGuard;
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
            .wait_for(W, H, &frame.planes[0])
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
        .wait_for(W, H, &on_gpu)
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
            .wait_for(W, H, &expected[2])
            .unwrap_or_else(|e| panic!("last sub-frame: {e}"));
    }
    assert_eq!(*calls.lock().expect("calls"), [0, 1, 2, 0, 1, 2]);
    let problems = problems.lock().expect("problems");
    assert!(problems.is_empty(), "{problems:?}");
}
