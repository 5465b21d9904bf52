//! The GPU CGH shown on the SLM window of the same GPU, for real: an X server (Xvfb), Vulkan
//! (Mesa's lavapipe where there is no GPU), the displayed pixels read back from the X server and
//! compared with the GPU's own levels (pixel-exact) and the CPU's encoding of the CPU reference
//! field (within one level).
//!
//! Needs the Debian packages xvfb and mesa-vulkan-drivers. winit allows one event loop per
//! process, so everything runs in one test on one X server.

use holorig_cgh::{
    CghPoint, Complex32, HologramGeometry, Model, PhaseLut, Zone, encode_phase_only,
    reference_field,
};
use holorig_core::Rng;
use holorig_core::slm::{SlmError, SlmGeometry};
use holorig_display_gpu::{DisplayError, GpuHologramDisplay};
use holorig_gpu::Gpu;
use holorig_slm::window::{
    ColourSequential, LaserSwitch, MonitorSelector, WindowConfig, WindowOutput,
};
use holorig_slm_testing::{Capture, Xvfb};
use std::sync::{Arc, Mutex};

const W: u32 = 128;
const H: u32 = 96;
const PITCH_M: f64 = 8e-6;
const RGB: [f64; 3] = [638e-9, 520e-9, 450e-9];

/// Closes the window's display connection on drop (before the X server goes).
struct DisplayGuard;

impl Drop for DisplayGuard {
    fn drop(&mut self) {
        holorig_slm::window::shutdown_display();
    }
}

fn slm(wavelengths_m: Vec<f64>) -> SlmGeometry {
    SlmGeometry {
        width: W,
        height: H,
        pixel_pitch_m: PITCH_M,
        wavelengths_m,
        bit_depth: 8,
    }
}

/// The windows of `configs` opened on `gpu`, driven by a GPU hologram display.
fn open_display(
    gpu: &Gpu,
    configs: Vec<WindowConfig>,
    geometry: SlmGeometry,
    luts: Vec<PhaseLut>,
    zone: Zone,
) -> Result<GpuHologramDisplay<WindowOutput>, DisplayError> {
    let windows = configs
        .into_iter()
        .map(|c| WindowOutput::open_on(gpu.clone(), c, geometry.clone()).expect("a window opens"))
        .collect();
    GpuHologramDisplay::open(gpu, windows, geometry, luts, zone)
}

fn window(colour_sequential: Option<ColourSequential>) -> WindowConfig {
    WindowConfig {
        name: "slm-cgh".into(),
        monitor: MonitorSelector::Index(0),
        vsync: true,
        luts: Vec::new(),
        colour_sequential,
    }
}

/// `n` points over (and a little beyond) the hologram, 9 to 12 mm from it.
fn cloud(seed: u64, n: usize) -> Vec<CghPoint> {
    let mut rng = Rng::new(seed);
    let half_w = f64::from(W) * PITCH_M * 0.6;
    let half_h = f64::from(H) * PITCH_M * 0.6;
    (0..n)
        .map(|_| CghPoint {
            x_m: rng.range(-half_w, half_w),
            y_m: rng.range(-half_h, half_h),
            z_m: rng.range(9e-3, 12e-3),
            amplitude: rng.range(0.2, 1.0) as f32,
        })
        .collect()
}

/// Invertible, non-identity tables (odd multipliers mod 256), one per colour.
fn luts(n: u8) -> Vec<PhaseLut> {
    (0..n)
        .map(|c| PhaseLut {
            levels: std::array::from_fn(|b| (b as u8).wrapping_mul(2 * c + 3).wrapping_add(40 * c)),
        })
        .collect()
}

/// The GPU's levels against the CPU's phase-only encoding of the CPU reference (f64) field:
/// the same phase bin or the next one (a phase on a bin edge), on >= 99.9 % of pixels the same.
fn check_against_cpu(what: &str, points: &[CghPoint], lambda_m: f64, lut: &PhaseLut, gpu: &[u8]) {
    let geom = HologramGeometry {
        width: W,
        height: H,
        pitch_m: PITCH_M,
    };
    let field: Vec<Complex32> =
        reference_field(points, &geom, lambda_m, Model::Fresnel, Zone::Nyquist)
            .expect("reference")
            .iter()
            .map(|z| Complex32::new(z.re as f32, z.im as f32))
            .collect();
    let mut cpu = vec![0; field.len()];
    encode_phase_only(&field, lut, &mut cpu).expect("cpu encode");
    let bin_of = |l: u8| {
        lut.levels
            .iter()
            .position(|&x| x == l)
            .expect("invertible LUT")
    };
    let mut off = 0;
    for (k, (&g, &c)) in gpu.iter().zip(&cpu).enumerate() {
        if g != c {
            let d = bin_of(g).abs_diff(bin_of(c));
            assert_eq!(d.min(256 - d), 1, "{what}: pixel {k}: GPU {g}, CPU {c}");
            off += 1;
        }
    }
    assert!(
        off * 1000 <= gpu.len(),
        "{what}: {off} of {} pixels a bin off",
        gpu.len()
    );
}

/// Records the laser switch calls and checks at each that the previous sub-frame is on screen.
struct Recorder {
    calls: Arc<Mutex<Vec<usize>>>,
    capture: Capture,
    /// The GPU levels each sub-frame should show; empty until known.
    expected: Arc<Mutex<Vec<Vec<u8>>>>,
    problems: Arc<Mutex<Vec<String>>>,
}

impl LaserSwitch for Recorder {
    fn select(&mut self, index: usize, _wavelength_m: f64) -> Result<(), SlmError> {
        let expected = self.expected.lock().expect("expected");
        if index > 0
            && let Some(previous) = expected.get(index - 1)
            && let Err(e) = self.capture.wait_for(W, H, previous)
        {
            self.problems.lock().expect("problems").push(format!(
                "before sub-frame {index}, sub-frame {} was not shown: {e}",
                index - 1
            ));
        }
        self.calls.lock().expect("calls").push(index);
        Ok(())
    }
}

#[test]
fn the_gpu_hologram_reaches_the_window_exact_and_matches_the_cpu() {
    // The GPU first: it needs no display (the window's surface is made by its instance later).
    let gpu = Gpu::from_env()
        .unwrap_or_else(|e| panic!("the test needs a Vulkan adapter (lavapipe will do): {e}"));
    // SAFETY: this binary's only test, before any window thread: nothing else reads the
    // environment meanwhile.
    let xvfb = unsafe { Xvfb::start_as_display(W, H) };
    let _display = DisplayGuard;
    let capture = Capture::new(&xvfb.display);

    // Refused by the display (the window opened for it closes again).
    let e = open_display(
        &gpu,
        vec![window(None)],
        slm(vec![532e-9]),
        luts(2),
        Zone::Nyquist,
    )
    .expect_err("two LUTs, one wavelength");
    assert!(matches!(e, DisplayError::Config(_)), "{e}");
    let e = open_display(&gpu, Vec::new(), slm(vec![532e-9]), luts(1), Zone::Nyquist)
        .expect_err("no windows");
    assert!(e.to_string().contains("no windows"), "{e}");

    // One wavelength, one viewer.
    let points = cloud(11, 500);
    let lut = luts(1);
    let mut display = open_display(
        &gpu,
        vec![window(None)],
        slm(vec![532e-9]),
        lut.clone(),
        Zone::Nyquist,
    )
    .expect("open");
    let e = display
        .show(&[&points, &points])
        .expect_err("two viewers, one window");
    assert!(matches!(e, DisplayError::Config(_)), "{e}");
    let mut bad = points.clone();
    bad[17].z_m = f64::NAN;
    let e = display.show(&[&bad]).expect_err("NaN depth");
    assert!(e.to_string().contains("17"), "{e}");
    let stats = display.show(&[&points]).expect("show");
    assert_eq!((stats.batches, stats.cgh.points), (1, 500));
    let mut levels = Vec::new();
    display.cgh().read_levels(0, &mut levels).expect("levels");
    capture
        .wait_for(W, H, &levels)
        .unwrap_or_else(|e| panic!("one wavelength: {e}"));
    check_against_cpu("532 nm", &points, 532e-9, &lut[0], &levels);
    // A new frame replaces the old one.
    let other = cloud(12, 500);
    display.show(&[&other]).expect("show another");
    let mut next = Vec::new();
    display.cgh().read_levels(0, &mut next).expect("levels");
    assert_ne!(next, levels);
    capture
        .wait_for(W, H, &next)
        .unwrap_or_else(|e| panic!("second frame: {e}"));
    assert_eq!(display.windows()[0].presented(), 2);
    drop(display);

    // Two viewers, one batch: window k shows viewer k's hologram. Both windows cover the one
    // monitor and the later one is on top, so the screen shows viewer 1's levels, not viewer 0's.
    let mut display = open_display(
        &gpu,
        vec![window(None), window(None)],
        slm(vec![532e-9]),
        lut.clone(),
        Zone::Nyquist,
    )
    .expect("open two windows");
    let stats = display.show(&[&points, &other]).expect("show two viewers");
    assert_eq!(stats.batches, 2);
    let (mut first, mut second) = (Vec::new(), Vec::new());
    display.cgh().read_levels(0, &mut first).expect("levels");
    display.cgh().read_levels(1, &mut second).expect("levels");
    assert_eq!((first, &second), (levels, &next));
    capture
        .wait_for(W, H, &second)
        .unwrap_or_else(|e| panic!("viewer 1: {e}"));
    assert!(display.windows().iter().all(|w| w.presented() == 1));
    drop(display);

    // Colour-sequential, three wavelengths: each plane in turn, the laser switched before each.
    let calls = Arc::new(Mutex::new(Vec::new()));
    let expected = Arc::new(Mutex::new(Vec::new()));
    let problems = Arc::new(Mutex::new(Vec::new()));
    let recorder = Recorder {
        calls: Arc::clone(&calls),
        capture: Capture::new(&xvfb.display),
        expected: Arc::clone(&expected),
        problems: Arc::clone(&problems),
    };
    let luts = luts(3);
    let mut display = open_display(
        &gpu,
        vec![window(Some(ColourSequential {
            laser_switch: Box::new(recorder),
        }))],
        slm(RGB.to_vec()),
        luts.clone(),
        Zone::Nyquist,
    )
    .expect("open colour-sequential");
    display.show(&[&points]).expect("show");
    let mut planes = Vec::new();
    for (c, (&lambda, lut)) in RGB.iter().zip(&luts).enumerate() {
        let mut plane = Vec::new();
        display.cgh().read_levels(c, &mut plane).expect("levels");
        check_against_cpu(
            &format!("{} nm", lambda * 1e9),
            &points,
            lambda,
            lut,
            &plane,
        );
        planes.push(plane);
    }
    assert!(planes[0] != planes[1] && planes[1] != planes[2]);
    capture
        .wait_for(W, H, &planes[2])
        .unwrap_or_else(|e| panic!("last sub-frame: {e}"));
    // Now that the planes are known, the next frame (the same points) is checked sub-frame by
    // sub-frame at each laser switch.
    *expected.lock().expect("expected") = planes.clone();
    display.show(&[&points]).expect("show again");
    capture
        .wait_for(W, H, &planes[2])
        .unwrap_or_else(|e| panic!("last sub-frame again: {e}"));
    assert_eq!(*calls.lock().expect("calls"), [0, 1, 2, 0, 1, 2]);
    let problems = problems.lock().expect("problems");
    assert!(problems.is_empty(), "{problems:?}");
}
