//! holorig's camera model against the Azure Kinect SDK itself (`k4a_calibration_*`), for every
//! depth mode and colour resolution of both real calibrations in the shared data (4:3 colour
//! sensors) and of calibrations built from them here with a 16:9 colour sensor (as legacy
//! devices store it), and on the sensor sizes the SDK refuses. The SDK is the oracle: where these
//! disagree, holorig's model is wrong. Without the SDK the tests fail; they do not skip.
//!
//! Run with `--no-capture` to see the worst errors measured.

use glam::DVec3;
use holorig_core::camera::{DeviceCalibration, Intrinsics};
use holorig_k4a::{Camera, Sdk, SdkCalibration};
use holorig_k4a_calibration::{CalibrationError, ColorResolution, DepthMode, RawCalibration};
use std::path::PathBuf;

const CALIBRATIONS: [&str; 2] = [
    "pyk4a-calibration.json",
    "sdk-test-calibration-rational6kt.json",
];
/// Depths of the grid checks, metres.
const DEPTHS_M: [f64; 4] = [0.3, 1.0, 2.5, 5.0];
const COLOR_PURPOSE: &str = "\"CALIBRATION_CameraPurposePhotoVideo\"";
const DEPTH_PURPOSE: &str = "\"CALIBRATION_CameraPurposeDepth\"";

fn sdk() -> Sdk {
    match Sdk::get() {
        Ok(s) => s,
        Err(e) => panic!(
            "the Azure Kinect SDK is needed for these tests and did not load; run the set-up (./scripts/test installs it into .deps/k4a-sdk):\n{e}"
        ),
    }
}

/// A calibration blob under test.
struct Fixture {
    name: String,
    bytes: Vec<u8>,
    /// Built from a real blob by changing the colour camera only (its depth camera is a real
    /// blob's, already covered).
    color_only: bool,
}

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/k4a")
        .join(name)
}

/// `text` with the number after `key` in the camera entry that `purpose` opens set to `value`.
/// Panics where the blob is not laid out so (the fixtures below check what they built).
fn set_number(text: &str, purpose: &str, key: &str, value: &str) -> String {
    let camera = text.find(purpose).unwrap_or_else(|| panic!("no {purpose}"));
    let quoted = format!("\"{key}\"");
    let at = camera
        + text[camera..]
            .find(&quoted)
            .unwrap_or_else(|| panic!("no {key} after {purpose}"));
    let colon = at + text[at..].find(':').expect("a colon after the key");
    let start = colon + 1 + (text[colon + 1..].len() - text[colon + 1..].trim_start().len());
    let len = text[start..]
        .find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c)))
        .expect("a number ends");
    format!("{}{value}{}", &text[..start], &text[start + len..])
}

/// Real blob `name` with its colour sensor set to `width` x `height` pixels.
fn with_color_sensor(name: &str, width: u32, height: u32) -> Fixture {
    let path = data(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let text = set_number(&text, COLOR_PURPOSE, "SensorWidth", &width.to_string());
    let text = set_number(&text, COLOR_PURPOSE, "SensorHeight", &height.to_string());
    let name = format!("{name} (colour sensor {width}x{height})");
    let raw = RawCalibration::parse(&text, &name).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(raw.color.sensor, (width, height), "{name}: the edit missed");
    assert_eq!(raw.depth.sensor, (1024, 1024), "{name}: the edit missed");
    Fixture {
        name,
        bytes: text.into_bytes(),
        color_only: true,
    }
}

/// The real calibrations (4:3 colour sensors, 4096x3072) and each with a 16:9 colour sensor,
/// 3840x2160.
fn fixtures() -> Vec<Fixture> {
    let mut out: Vec<Fixture> = CALIBRATIONS
        .iter()
        .map(|name| {
            let path = data(name);
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            Fixture {
                name: name.to_string(),
                bytes,
                color_only: false,
            }
        })
        .collect();
    out.extend(
        CALIBRATIONS
            .iter()
            .map(|n| with_color_sensor(n, 3840, 2160)),
    );
    out
}

/// Colour sensors the SDK accepts beyond the fixtures' two: other sizes of both aspect ratios
/// (only the ratio matters, the parameters being normalised), sizes a pixel off the ratios
/// that the SDK's integer test still accepts, and a radius it reads as "not estimated".
fn edge_fixtures() -> Vec<Fixture> {
    let name = CALIBRATIONS[0];
    let mut out: Vec<Fixture> = [(2048, 1536), (1920, 1080), (4097, 3072), (3841, 2160)]
        .into_iter()
        .map(|(w, h)| with_color_sensor(name, w, h))
        .collect();
    let mut f = with_color_sensor(name, 3840, 2160);
    let text = String::from_utf8(f.bytes).expect("UTF-8");
    let text = set_number(&text, COLOR_PURPOSE, "MetricRadius", "0.00005");
    let text = set_number(&text, DEPTH_PURPOSE, "MetricRadius", "0");
    f.name = format!("{name} (16:9, radii 0.00005 and 0)");
    let raw = RawCalibration::parse(&text, &f.name).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        (raw.color.metric_radius, raw.depth.metric_radius),
        (5e-5, 0.0),
        "{}: the edit missed",
        f.name
    );
    f.bytes = text.into_bytes();
    out.push(f);
    out
}

struct Case {
    name: String,
    depth: DepthMode,
    color: ColorResolution,
    color_only: bool,
    ours: DeviceCalibration,
    sdk: SdkCalibration,
}

/// Every fixture in every depth mode and colour resolution.
fn cases_of(fixtures: Vec<Fixture>) -> Vec<Case> {
    let sdk = sdk();
    let mut out = Vec::new();
    for f in fixtures {
        let text = std::str::from_utf8(&f.bytes).expect("UTF-8");
        let raw = RawCalibration::parse(text, &f.name).unwrap_or_else(|e| panic!("{e}"));
        for depth in DepthMode::ALL {
            for color in ColorResolution::ALL {
                let s = SdkCalibration::from_raw(&sdk, &f.bytes, depth, color)
                    .unwrap_or_else(|e| panic!("{} {depth:?} {color:?}: {e}", f.name));
                out.push(Case {
                    name: f.name.clone(),
                    depth,
                    color,
                    color_only: f.color_only,
                    ours: raw.device_calibration(depth, color),
                    sdk: s,
                });
            }
        }
    }
    out
}

fn cases() -> Vec<Case> {
    cases_of(fixtures())
}

/// One case per real calibration and depth mode (the colour camera does not change the depth
/// camera).
fn depth_cases() -> Vec<Case> {
    cases()
        .into_iter()
        .filter(|c| c.color == ColorResolution::R720p && !c.color_only)
        .collect()
}

/// How far the SDK's `f32` parameters may lie from holorig's `f64` ones, in `f32` steps
/// (relative, and absolute below 1): the SDK parses the blob into `f32` and rounds again at
/// each step of its mode arithmetic.
const TOLERANCE_F32_STEPS: f64 = 2.0;

fn close_f32(ours: f64, sdk: f64) -> bool {
    (ours - sdk).abs() <= TOLERANCE_F32_STEPS * f32::EPSILON as f64 * ours.abs().max(1.0)
}

/// Every intrinsic parameter, the resolution and the model of both cameras, and the extrinsics,
/// against `k4a_calibration_get_from_raw`, within [`close_f32`].
#[test]
fn intrinsics_and_extrinsics_match_the_sdk() {
    let mut worst: f64 = 0.0;
    let cases: Vec<Case> = cases_of(fixtures().into_iter().chain(edge_fixtures()).collect());
    let n = cases.len();
    for c in cases {
        for (cam, ours) in [
            (Camera::Depth, c.ours.depth.intrinsics),
            (Camera::Color, c.ours.color.intrinsics),
        ] {
            let s = c.sdk.intrinsics(cam).expect("a model holorig implements");
            let what = format!("{} {:?} {:?} {cam:?}", c.name, c.depth, c.color);
            assert_eq!((ours.width, ours.height), (s.width, s.height), "{what}");
            assert_eq!(ours.model, s.model, "{what}");
            let pairs = [
                ("cx", ours.cx, s.cx),
                ("cy", ours.cy, s.cy),
                ("fx", ours.fx, s.fx),
                ("fy", ours.fy, s.fy),
                ("k1", ours.k[0], s.k[0]),
                ("k2", ours.k[1], s.k[1]),
                ("k3", ours.k[2], s.k[2]),
                ("k4", ours.k[3], s.k[3]),
                ("k5", ours.k[4], s.k[4]),
                ("k6", ours.k[5], s.k[5]),
                ("codx", ours.codx, s.codx),
                ("cody", ours.cody, s.cody),
                ("p1", ours.p1, s.p1),
                ("p2", ours.p2, s.p2),
                ("metric radius", ours.metric_radius, s.metric_radius),
            ];
            for (field, a, b) in pairs {
                assert!(close_f32(a, b), "{what} {field}: ours {a}, SDK {b}");
                worst = worst.max((a - b).abs() / a.abs().max(1.0));
            }
        }
        let ours = c.ours.depth_to_color;
        let s = c.sdk.extrinsics(Camera::Depth, Camera::Color);
        let (ro, rs) = (ours.rotation_row_major(), s.rotation_row_major());
        for i in 0..9 {
            assert!(
                close_f32(ro[i], rs[i]),
                "{} rotation[{i}]: {} vs {}",
                c.name,
                ro[i],
                rs[i]
            );
        }
        let (to, ts) = (ours.translation_m, s.translation_m);
        for (a, b) in [(to.x, ts.x), (to.y, ts.y), (to.z, ts.z)] {
            // Compare in the SDK's millimetres, where its f32 sits.
            assert!(
                close_f32(a * 1e3, b * 1e3),
                "{} translation: {a} m vs {b} m",
                c.name
            );
        }
    }
    println!(
        "intrinsics and extrinsics: worst relative difference {worst:.2e} ({n} cases, both cameras; tolerance {:.2e})",
        TOLERANCE_F32_STEPS * f32::EPSILON as f64
    );
}

/// What holorig refuses the SDK refuses too, in every depth mode and colour resolution: depth
/// sensors other than 1024x1024 and colour sensors neither 4:3 nor 16:9 by its integer test.
#[test]
fn sensor_sizes_refused_alike() {
    let sdk = sdk();
    let real = CALIBRATIONS[0];
    let path = data(real);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let blob = |purpose: &str, w: u32, h: u32| {
        let t = set_number(&text, purpose, "SensorWidth", &w.to_string());
        set_number(&t, purpose, "SensorHeight", &h.to_string())
    };
    let bad = [
        (
            blob(COLOR_PURPOSE, 4096, 2048),
            "Cameras[1].SensorHeight",
            2048,
        ),
        (
            blob(COLOR_PURPOSE, 3840, 2161),
            "Cameras[1].SensorHeight",
            2161,
        ),
        (
            blob(COLOR_PURPOSE, 1024, 1024),
            "Cameras[1].SensorHeight",
            1024,
        ),
        (blob(DEPTH_PURPOSE, 512, 512), "Cameras[0].SensorWidth", 512),
        (
            blob(DEPTH_PURPOSE, 1024, 576),
            "Cameras[0].SensorHeight",
            576,
        ),
    ];
    for (text, field, value) in bad {
        match RawCalibration::parse(&text, real) {
            Err(CalibrationError::SensorSize {
                field: f, value: v, ..
            }) => {
                assert!(f.ends_with(field) && v == value, "{field}: got {f} = {v}")
            }
            other => panic!("{field} = {value}: holorig gave {other:?}"),
        }
        for depth in DepthMode::ALL {
            for color in ColorResolution::ALL {
                let r = SdkCalibration::from_raw(&sdk, text.as_bytes(), depth, color);
                assert!(
                    r.is_err(),
                    "{field} = {value}: the SDK accepts it in {depth:?} {color:?}"
                );
            }
        }
    }
}

/// Pixels of a grid over the image and half a pixel beyond it, `steps` per side.
fn pixel_grid(k: &Intrinsics, steps: u32) -> Vec<[f64; 2]> {
    let (w, h) = (k.width as f64, k.height as f64);
    let mut out = Vec::new();
    for j in 0..=steps {
        for i in 0..=steps {
            out.push([
                -0.5 + (w * i as f64) / steps as f64,
                -0.5 + (h * j as f64) / steps as f64,
            ]);
        }
    }
    out
}

#[derive(Default)]
struct Tally {
    worst: f64,
    compared: usize,
    invalid: usize,
    mismatched: Vec<String>,
}

impl Tally {
    fn add<const N: usize>(
        &mut self,
        what: impl Fn() -> String,
        ours: Option<[f64; N]>,
        sdk: Option<[f64; N]>,
    ) {
        match (ours, sdk) {
            (Some(a), Some(b)) => {
                self.compared += 1;
                let e = a
                    .iter()
                    .zip(&b)
                    .map(|(x, y)| (x - y).powi(2))
                    .sum::<f64>()
                    .sqrt();
                self.worst = self.worst.max(e);
            }
            (None, None) => self.invalid += 1,
            _ => self
                .mismatched
                .push(format!("{}: ours {ours:?}, SDK {sdk:?}", what())),
        }
    }

    fn check(&self, what: &str, limit: f64, unit: &str, scale: f64) {
        println!(
            "{what}: worst {:.4} {unit} over {} valid, {} invalid in both, {} validity mismatches",
            self.worst * scale,
            self.compared,
            self.invalid,
            self.mismatched.len()
        );
        assert!(self.compared > 0, "{what}: nothing compared");
        assert!(
            self.mismatched.is_empty(),
            "{what}: validity differs at {} points, e.g.\n{}",
            self.mismatched.len(),
            self.mismatched
                .iter()
                .take(10)
                .cloned()
                .collect::<Vec<_>>()
                .join("\n")
        );
        assert!(
            self.worst <= limit,
            "{what}: worst {} {unit} > {} {unit}",
            self.worst * scale,
            limit * scale
        );
    }
}

/// How far the SDK's own `f32` answer is from exact: its point, reprojected through holorig's
/// `f64` model (which matches the SDK's projection, see `projection_matches_3d_to_2d`), misses the
/// pixel by `residual` px; at depth `z` that is `residual / f * z` metres of the 3D point.
fn sdk_slack_m(k: &Intrinsics, uv: [f64; 2], sdk: [f64; 3]) -> f64 {
    let Some(r) = k.project(DVec3::from_array(sdk)) else {
        return 0.0;
    };
    let residual = (r[0] - uv[0]).hypot(r[1] - uv[1]);
    // Through the distortion a pixel step can be up to a few times a pinhole step at the rim.
    4.0 * residual / k.fx.min(k.fy) * sdk[2].abs()
}

/// Differences of holorig against the SDK, in metres: raw, and beyond the SDK's own `f32`
/// imprecision.
#[derive(Default)]
struct Metres {
    raw: f64,
    beyond_sdk: f64,
    within_1um: usize,
    n: usize,
}

impl Metres {
    fn add(&mut self, k: &Intrinsics, uv: [f64; 2], ours: [f64; 3], sdk: [f64; 3]) {
        let e = DVec3::from_array(ours).distance(DVec3::from_array(sdk));
        self.raw = self.raw.max(e);
        self.beyond_sdk = self.beyond_sdk.max(e - sdk_slack_m(k, uv, sdk));
        self.within_1um += usize::from(e <= 1e-6);
        self.n += 1;
    }

    fn report(&self, what: &str) {
        self.report_within(what, 1e-6);
    }

    fn report_within(&self, what: &str, limit_m: f64) {
        println!(
            "{what}: worst {:.3} um raw ({:.2}% within 1 um), {:.3} um beyond the SDK's own f32 error",
            self.raw * 1e6,
            100.0 * self.within_1um as f64 / self.n.max(1) as f64,
            self.beyond_sdk * 1e6
        );
        assert!(self.n > 0, "{what}: nothing compared");
        assert!(
            self.beyond_sdk <= limit_m,
            "{what}: {} um beyond the SDK's own error",
            self.beyond_sdk * 1e6
        );
    }
}

#[test]
fn unprojection_matches_2d_to_3d() {
    let mut t = Tally::default();
    let mut m = Metres::default();
    for c in depth_cases() {
        let k = c.ours.depth.intrinsics;
        for uv in pixel_grid(&k, 160) {
            for d in DEPTHS_M {
                let ours = k.unproject_depth(uv, d).map(|p| p.to_array());
                let sdk = c
                    .sdk
                    .point_2d_to_3d(Camera::Depth, uv, d * 1e3, Camera::Depth)
                    .expect("call");
                if let (Some(a), Some(b)) = (ours, sdk) {
                    m.add(&k, uv, a, b);
                }
                t.add(
                    || format!("{} {:?} {uv:?} at {d} m", c.name, c.depth),
                    ours,
                    sdk,
                );
            }
        }
    }
    t.check(
        "2d_to_3d (depth camera, 4 depths)",
        f64::INFINITY,
        "um",
        1e6,
    );
    m.report("2d_to_3d (depth camera, 0.3 to 5 m)");
}

/// Points in the camera's frame: rays over +-2.5 on the z = 1 plane (well beyond the metric
/// radius and the image), at the grid depths, plus points behind and on the camera plane.
fn point_grid() -> Vec<DVec3> {
    let mut out = Vec::new();
    let n = 60;
    for j in 0..=n {
        for i in 0..=n {
            let x = -2.5 + 5.0 * i as f64 / n as f64;
            let y = -2.5 + 5.0 * j as f64 / n as f64;
            for z in DEPTHS_M {
                out.push(DVec3::new(x * z, y * z, z));
            }
            out.push(DVec3::new(x, y, -1.0));
            out.push(DVec3::new(x, y, 0.0));
        }
    }
    out
}

#[test]
fn projection_matches_3d_to_2d() {
    let points = point_grid();
    let mut cams: Vec<(String, Intrinsics, SdkCalibration, Camera)> = Vec::new();
    for c in cases() {
        if c.color == ColorResolution::R720p && !c.color_only {
            cams.push((
                format!("{} {:?}", c.name, c.depth),
                c.ours.depth.intrinsics,
                c.sdk.clone(),
                Camera::Depth,
            ));
        }
        if c.depth == DepthMode::NfovUnbinned {
            cams.push((
                format!("{} {:?}", c.name, c.color),
                c.ours.color.intrinsics,
                c.sdk,
                Camera::Color,
            ));
        }
    }
    let mut t = Tally::default();
    let mut outside_image = 0;
    for (name, k, sdk, cam) in &cams {
        for p in &points {
            let ours = k.project(*p);
            let s = sdk.point_3d_to_2d(*cam, p.to_array(), *cam).expect("call");
            t.add(|| format!("{name} {p}"), ours, s);
            // project_to_image is project with the image's bounds on top.
            let inside = k.project_to_image(*p);
            if let Some(uv) = ours {
                let bounded = uv[0] >= -0.5
                    && uv[1] >= -0.5
                    && uv[0] < k.width as f64 - 0.5
                    && uv[1] < k.height as f64 - 0.5;
                assert_eq!(inside.is_some(), bounded, "{name} {p}");
                outside_image += usize::from(!bounded);
            } else {
                assert!(inside.is_none());
            }
        }
    }
    println!(
        "3d_to_2d: {outside_image} valid projections fall outside the image (the SDK does not bound them)"
    );
    let what = format!(
        "3d_to_2d ({} cameras: depth modes of the real calibrations, colour resolutions of all)",
        cams.len()
    );
    t.check(&what, 0.01, "px", 1.0);
}

#[test]
fn depth_to_color_matches_2d_to_2d() {
    let mut t = Tally::default();
    let cases = cases();
    let n = cases.len();
    for c in cases {
        let k = c.ours.depth.intrinsics;
        let kc = c.ours.color.intrinsics;
        for uv in pixel_grid(&k, 40) {
            for d in DEPTHS_M {
                let ours = k
                    .unproject_depth(uv, d)
                    .and_then(|p| kc.project(c.ours.depth_to_color.apply(p)));
                let sdk = c
                    .sdk
                    .point_2d_to_2d(Camera::Depth, uv, d * 1e3, Camera::Color)
                    .expect("call");
                t.add(
                    || format!("{} {:?} {:?} {uv:?} at {d} m", c.name, c.depth, c.color),
                    ours,
                    sdk,
                );
            }
        }
    }
    t.check(
        &format!("2d_to_2d (depth to colour, {n} cases, 4 depths)"),
        0.01,
        "px",
        1.0,
    );
}

#[test]
fn ray_table_matches_2d_to_3d_over_whole_images() {
    use rayon::prelude::*;
    // Depth cycles over the pixels up to 4 m (NFOV unbinned's range ends at 3.86 m).
    const DEPTHS_MM: [u16; 5] = [500, 1000, 2000, 3000, 4000];
    for c in depth_cases() {
        let k = c.ours.depth.intrinsics;
        let rays = c.ours.depth_ray_table();
        let w = k.width as usize;
        let rows: Vec<(Metres, f64, Vec<String>)> = rays
            .par_chunks(w)
            .enumerate()
            .map(|(v, row)| {
                let mut m = Metres::default();
                let mut table_vs_f64: f64 = 0.0;
                let mut bad = Vec::new();
                for (u, ray) in row.iter().enumerate() {
                    let uv = [u as f64, v as f64];
                    let d_mm = DEPTHS_MM[(u + v) % DEPTHS_MM.len()];
                    let z = d_mm as f32 * 1e-3;
                    // Exactly what the fusion stage does: f32 ray times f32 depth.
                    let ours = ray.map(|r| [(r[0] * z) as f64, (r[1] * z) as f64, z as f64]);
                    let sdk = c
                        .sdk
                        .point_2d_to_3d(Camera::Depth, uv, d_mm as f64, Camera::Depth)
                        .expect("call");
                    match (ours, sdk) {
                        (Some(a), Some(b)) => {
                            m.add(&k, uv, a, b);
                            if let Some(exact) = k.unproject_depth(uv, d_mm as f64 * 1e-3) {
                                table_vs_f64 =
                                    table_vs_f64.max(exact.distance(DVec3::from_array(a)));
                            }
                        }
                        (None, None) => {}
                        _ => bad.push(format!("({u}, {v}): ours {ours:?}, SDK {sdk:?}")),
                    }
                }
                (m, table_vs_f64, bad)
            })
            .collect();
        let mut m = Metres::default();
        let mut table_vs_f64: f64 = 0.0;
        let mut bad = Vec::new();
        for (r, t, b) in rows {
            m.raw = m.raw.max(r.raw);
            m.beyond_sdk = m.beyond_sdk.max(r.beyond_sdk);
            m.within_1um += r.within_1um;
            m.n += r.n;
            table_vs_f64 = table_vs_f64.max(t);
            bad.extend(b);
        }
        let what = format!(
            "ray table {} {:?} ({}x{}, 0.5 to 4 m)",
            c.name, c.depth, k.width, k.height
        );
        println!(
            "{what}: f32 table against holorig's f64 unprojection: worst {:.3} um; {} validity mismatches with the SDK",
            table_vs_f64 * 1e6,
            bad.len()
        );
        assert!(
            bad.is_empty(),
            "{what}: {} mismatches, e.g. {:?}",
            bad.len(),
            &bad[..bad.len().min(5)]
        );
        assert!(
            table_vs_f64 <= 1e-6,
            "{what}: the f32 table is {} um off",
            table_vs_f64 * 1e6
        );
        // Beyond the SDK's error sit here both holorig's exact unprojection and the table's f32
        // rounding (bounded above by 1 um on its own).
        m.report_within(&what, 2e-6);
    }
}
