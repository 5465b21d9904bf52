//! `holorig inspect FILE`: what a calibration file (later also a recording) holds, in one depth
//! mode and colour resolution.

use anyhow::Context;
use holorig_core::camera::{DeviceCalibration, Intrinsics};
use holorig_k4a_calibration::{ColorResolution, DepthMode, RawCalibration};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// The command's arguments.
#[derive(clap::Args)]
pub struct InspectArgs {
    /// A device calibration (`calibration.json`, the raw blob of a device or a recording).
    pub file: PathBuf,
    /// Depth mode: NFOV_UNBINNED, NFOV_2X2BINNED, WFOV_2X2BINNED or WFOV_UNBINNED.
    #[arg(long, default_value = "NFOV_UNBINNED")]
    pub depth_mode: String,
    /// Colour resolution: 720P, 1080P, 1440P, 1536P, 2160P or 3072P.
    #[arg(long, default_value = "720P")]
    pub color_resolution: String,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
}

/// The value of `all` whose SDK name is `s` (any case); the error lists the names.
fn by_sdk_name<T: Copy>(
    all: &[T],
    name: fn(T) -> &'static str,
    s: &str,
    what: &str,
) -> anyhow::Result<T> {
    all.iter()
        .copied()
        .find(|x| name(*x).eq_ignore_ascii_case(s))
        .with_context(|| {
            let names: Vec<_> = all.iter().map(|x| name(*x)).collect();
            format!("unknown {what} {s:?}: expected one of {}", names.join(", "))
        })
}

/// Run the command.
pub fn run(args: &InspectArgs) -> anyhow::Result<()> {
    let depth = by_sdk_name(
        &DepthMode::ALL,
        DepthMode::sdk_name,
        &args.depth_mode,
        "depth mode",
    )?;
    let color = by_sdk_name(
        &ColorResolution::ALL,
        ColorResolution::sdk_name,
        &args.color_resolution,
        "colour resolution",
    )?;
    let bytes =
        std::fs::read(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    // Matroska (EBML) files start with 1A 45 DF A3.
    if bytes.starts_with(&[0x1a, 0x45, 0xdf, 0xa3]) {
        return recording(&args.file, bytes, args.json);
    }
    calibration(&args.file, &bytes, depth, color, args.json)
}

/// An Azure Kinect recording: tracks, modes, serial, start offset, captures and duration,
/// calibration, depth statistics of the first capture.
fn recording(path: &Path, bytes: Vec<u8>, as_json: bool) -> anyhow::Result<()> {
    let name = path.display().to_string();
    let summary = holorig_k4a_record::Summary::read(std::io::Cursor::new(bytes))
        .with_context(|| name.clone())?;
    let holorig_k4a_record::Summary {
        info,
        captures,
        duration_us,
        imu_samples,
        calibration,
        first_depth_valid_mm: valid,
        read_error,
    } = summary;
    let median = valid.get(valid.len() / 2).copied();
    let tracks: Vec<Value> = info
        .tracks
        .iter()
        .map(|t| {
            json!({
                "number": t.number, "name": t.name, "codec": t.codec,
                "fourcc": t.fourcc.map(|f| String::from_utf8_lossy(&f).into_owned()),
                "width": t.width, "height": t.height,
            })
        })
        .collect();
    let v = json!({
        "file": name,
        "serial": info.serial,
        "captures": captures,
        "duration_us": duration_us,
        "depth_mode": info.depth_mode.map(|m| m.sdk_name()),
        "color_format": info.color_format.map(holorig_k4a_record::color_mode_name),
        "color_resolution": info.color_resolution.map(|r| r.sdk_name()),
        "start_offset_us": info.start_offset_ns / 1000,
        "has_calibration": calibration.is_some(),
        "has_ir": info.track(holorig_k4a_record::TrackKind::Ir).is_some(),
        "has_imu": info.track(holorig_k4a_record::TrackKind::Imu).is_some(),
        "imu_samples": imu_samples,
        "first_depth_valid_pixels": valid.len(),
        "first_depth_median_mm": median,
        "first_depth_min_mm": valid.first(),
        "first_depth_max_mm": valid.last(),
        "tracks": tracks,
        "tags": info.tags.iter().map(|(n, v)| json!([n, v])).collect::<Vec<_>>(),
        "read_error": read_error,
    });
    if as_json {
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    print_recording(
        &name,
        &info,
        &v,
        calibration.as_ref(),
        &valid,
        read_error.as_deref(),
    );
    Ok(())
}

/// The text form of `holorig inspect RECORDING.mkv`.
fn print_recording(
    name: &str,
    info: &holorig_k4a_record::RecordingInfo,
    v: &Value,
    calibration: Option<&holorig_core::camera::DeviceCalibration>,
    valid: &[u16],
    read_error: Option<&str>,
) {
    println!("{name}: Azure Kinect recording, serial {}", info.serial);
    for t in &info.tracks {
        let fourcc = t.fourcc.map(|f| String::from_utf8_lossy(&f).into_owned());
        println!(
            "  track {} {:<6} {} {} {}x{}",
            t.number,
            t.name,
            t.codec,
            fourcc.unwrap_or_default(),
            t.width,
            t.height
        );
    }
    let opt = |x: &Value| x.as_str().unwrap_or("none").to_string();
    println!(
        "depth mode {}, colour {} {}",
        opt(&v["depth_mode"]),
        opt(&v["color_format"]),
        opt(&v["color_resolution"])
    );
    println!("start offset {} us", info.start_offset_ns / 1000);
    println!(
        "{} captures over {:.3} s, {} IMU samples",
        v["captures"],
        v["duration_us"].as_f64().unwrap_or(0.0) * 1e-6,
        v["imu_samples"]
    );
    match calibration {
        Some(c) => println!(
            "calibration: depth {}x{} fx {:.3}, colour {}x{} fx {:.3}",
            c.depth.intrinsics.width,
            c.depth.intrinsics.height,
            c.depth.intrinsics.fx,
            c.color.intrinsics.width,
            c.color.intrinsics.height,
            c.color.intrinsics.fx
        ),
        None => println!("calibration: none"),
    }
    match valid.get(valid.len() / 2) {
        Some(m) => println!(
            "first depth frame: {} valid pixels, median {m} mm, min {} mm, max {} mm",
            valid.len(),
            valid[0],
            valid[valid.len() - 1]
        ),
        None => println!("first depth frame: no valid pixels"),
    }
    if let Some(e) = read_error {
        println!("read stopped early: {e}");
    }
}

/// A row of the table: its name and how to read it from a camera's intrinsics.
type Field = (&'static str, fn(&Intrinsics) -> f64);

/// The intrinsics' parameters: focal lengths and principal point in pixels, the rest unitless.
const INTRINSIC_FIELDS: [Field; 15] = [
    ("fx", |k| k.fx),
    ("fy", |k| k.fy),
    ("cx", |k| k.cx),
    ("cy", |k| k.cy),
    ("k1", |k| k.k[0]),
    ("k2", |k| k.k[1]),
    ("k3", |k| k.k[2]),
    ("k4", |k| k.k[3]),
    ("k5", |k| k.k[4]),
    ("k6", |k| k.k[5]),
    ("codx", |k| k.codx),
    ("cody", |k| k.cody),
    ("p1", |k| k.p1),
    ("p2", |k| k.p2),
    ("metric radius", |k| k.metric_radius),
];

fn intrinsics_json(k: &Intrinsics) -> Value {
    json!({
        "model": k.model.sdk_name(),
        "width": k.width, "height": k.height,
        "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
        "k1": k.k[0], "k2": k.k[1], "k3": k.k[2], "k4": k.k[3], "k5": k.k[4], "k6": k.k[5],
        "codx": k.codx, "cody": k.cody, "p1": k.p1, "p2": k.p2,
        "metric_radius": k.metric_radius,
    })
}

fn calibration(
    path: &Path,
    bytes: &[u8],
    depth: DepthMode,
    color: ColorResolution,
    as_json: bool,
) -> anyhow::Result<()> {
    let text = std::str::from_utf8(bytes)
        .with_context(|| format!("{}: not UTF-8 text", path.display()))?;
    let raw = RawCalibration::parse(text, &path.display().to_string())?;
    let cal = raw.device_calibration(depth, color);
    let t = &cal.depth_to_color;
    let r = t.rotation_row_major();
    let tr = [t.translation_m.x, t.translation_m.y, t.translation_m.z];
    let sdk = sdk_check(bytes, depth, color, &cal);
    if as_json {
        let v = json!({
            "file": path.display().to_string(),
            "depth_mode": depth.sdk_name(),
            "color_resolution": color.sdk_name(),
            "depth": intrinsics_json(&cal.depth.intrinsics),
            "color": intrinsics_json(&cal.color.intrinsics),
            "depth_to_color": { "rotation": r, "translation_m": tr },
            "sdk_max_2d_to_3d_difference_um":
                sdk.as_ref().ok().and_then(|c| c.unprojection_um.as_ref().ok().copied()),
            "sdk_check": match &sdk {
                Ok(c) => c.to_json(),
                Err(e) => json!({ "skipped": format!("{e:#}") }),
            },
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{}: depth mode {}, colour resolution {}",
        path.display(),
        depth.sdk_name(),
        color.sdk_name()
    );
    let (d, c) = (&cal.depth.intrinsics, &cal.color.intrinsics);
    println!("{:<14} {:>22} {:>22}", "", "depth", "colour");
    let row = |name: &str, a: String, b: String| println!("{name:<14} {a:>22} {b:>22}");
    row(
        "model",
        d.model.sdk_name().into(),
        c.model.sdk_name().into(),
    );
    row("width", d.width.to_string(), c.width.to_string());
    row("height", d.height.to_string(), c.height.to_string());
    for (name, get) in INTRINSIC_FIELDS {
        row(name, format!("{:.9}", get(d)), format!("{:.9}", get(c)));
    }
    println!("depth to colour: rotation (row-major), translation (m)");
    print_transform(&r, &tr);
    match sdk {
        Ok(c) => println!("{}", c.text()),
        Err(e) => println!("SDK cross-check skipped: {e:#}"),
    }
    Ok(())
}

/// The most a parameter may differ from the SDK's for `inspect` to say they agree: relative to
/// the value, absolute below 1 (the SDK rounds to `f32`, steps of 1.2e-7, a few times over).
const PARAMETER_TOLERANCE: f64 = 1e-6;
/// The most the depth camera's unprojection at 1 m may differ from the SDK's `2d_to_3d` for
/// `inspect` to say they agree, micrometres (the SDK's own `f32` error reaches a few um).
const UNPROJECTION_TOLERANCE_UM: f64 = 10.0;
/// Every how many pixels, across and down, the unprojection is compared.
const UNPROJECTION_STEP_PX: u32 = 8;

/// One compared value: holorig's, the SDK's, and the most they may differ by.
#[derive(Clone, Debug, PartialEq)]
struct Compared {
    /// Which value, e.g. `colour fy`.
    what: String,
    ours: f64,
    sdk: f64,
    tolerance: f64,
}

impl Compared {
    fn new(what: String, ours: f64, sdk: f64) -> Self {
        Self {
            what,
            ours,
            sdk,
            tolerance: PARAMETER_TOLERANCE * ours.abs().max(1.0),
        }
    }

    fn difference(&self) -> f64 {
        (self.ours - self.sdk).abs()
    }

    fn agrees(&self) -> bool {
        self.difference() <= self.tolerance
    }

    fn to_json(&self) -> Value {
        json!({
            "what": self.what, "ours": self.ours, "sdk": self.sdk,
            "difference": self.difference(), "tolerance": self.tolerance,
        })
    }

    fn describe(&self) -> String {
        format!(
            "{}: ours {}, SDK {}, difference {:.3e} (tolerance {:.3e})",
            self.what,
            self.ours,
            self.sdk,
            self.difference(),
            self.tolerance
        )
    }
}

/// Every value of holorig's calibration against the SDK's: both cameras' resolutions, models
/// and intrinsic parameters, and the depth-to-colour rotation and translation
/// (millimetres, the SDK's unit).
fn compare(ours: &DeviceCalibration, sdk: &DeviceCalibration) -> Vec<Compared> {
    let mut out = Vec::new();
    for (camera, a, b) in [
        ("depth", &ours.depth.intrinsics, &sdk.depth.intrinsics),
        ("colour", &ours.color.intrinsics, &sdk.color.intrinsics),
    ] {
        let exact = |what: &str, x: f64, y: f64| Compared {
            what: format!("{camera} {what}"),
            ours: x,
            sdk: y,
            tolerance: 0.0,
        };
        out.push(exact("width", a.width.into(), b.width.into()));
        out.push(exact("height", a.height.into(), b.height.into()));
        // Models are names: compared as 1 where they differ.
        out.push(exact(
            &format!(
                "model (ours {}, SDK {}; 1 = they differ)",
                a.model.sdk_name(),
                b.model.sdk_name()
            ),
            0.0,
            f64::from(u8::from(a.model != b.model)),
        ));
        for (what, get) in INTRINSIC_FIELDS {
            out.push(Compared::new(format!("{camera} {what}"), get(a), get(b)));
        }
    }
    let (ra, rb) = (
        ours.depth_to_color.rotation_row_major(),
        sdk.depth_to_color.rotation_row_major(),
    );
    for i in 0..9 {
        out.push(Compared::new(
            format!("depth to colour rotation[{i}]"),
            ra[i],
            rb[i],
        ));
    }
    let (ta, tb) = (
        ours.depth_to_color.translation_m,
        sdk.depth_to_color.translation_m,
    );
    for (axis, x, y) in [("x", ta.x, tb.x), ("y", ta.y, tb.y), ("z", ta.z, tb.z)] {
        out.push(Compared::new(
            format!("depth to colour translation {axis} (mm)"),
            x * 1e3,
            y * 1e3,
        ));
    }
    out
}

/// holorig's calibration against the SDK's from the same blob and modes.
#[derive(Debug)]
struct SdkCheck {
    /// Every value compared.
    values: Vec<Compared>,
    /// The largest distance between the depth camera's unprojections at 1 m, micrometres; or
    /// why there is none (a pixel one unprojects and the other not).
    unprojection_um: Result<f64, String>,
}

impl SdkCheck {
    fn disagreements(&self) -> impl Iterator<Item = &Compared> {
        self.values.iter().filter(|c| !c.agrees())
    }

    fn unprojection_agrees(&self) -> bool {
        self.unprojection_um
            .as_ref()
            .is_ok_and(|um| *um <= UNPROJECTION_TOLERANCE_UM)
    }

    fn agrees(&self) -> bool {
        self.disagreements().next().is_none() && self.unprojection_agrees()
    }

    /// The worst parameter's difference, relative as [`PARAMETER_TOLERANCE`] is (the exactly
    /// compared resolutions and models left out: they either agree or are listed).
    fn worst_relative(&self) -> f64 {
        self.values
            .iter()
            .filter(|c| c.tolerance > 0.0)
            .map(|c| c.difference() / c.ours.abs().max(1.0))
            .fold(0.0, f64::max)
    }

    fn unprojection_text(&self) -> String {
        match &self.unprojection_um {
            Ok(um) => format!(
                "max 2d_to_3d difference {um:.3} um (tolerance {UNPROJECTION_TOLERANCE_UM} um; depth camera, 1 m)"
            ),
            Err(e) => format!("2d_to_3d: {e}"),
        }
    }

    /// The verdict, for the table's last lines: "SDK agrees" only within the tolerances, else
    /// "SDK disagrees" and each difference beyond them with its tolerance.
    fn text(&self) -> String {
        if self.agrees() {
            return format!(
                "SDK agrees: worst parameter difference {:.2e} relative (tolerance {PARAMETER_TOLERANCE:.0e}, absolute below 1), resolutions and models equal, {}",
                self.worst_relative(),
                self.unprojection_text()
            );
        }
        let mut out = "SDK disagrees:".to_string();
        for c in self.disagreements() {
            out.push_str(&format!("\n  {}", c.describe()));
        }
        if !self.unprojection_agrees() {
            out.push_str(&format!("\n  {}", self.unprojection_text()));
        }
        out
    }

    fn to_json(&self) -> Value {
        json!({
            "agrees": self.agrees(),
            "parameter_tolerance_relative": PARAMETER_TOLERANCE,
            "unprojection_tolerance_um": UNPROJECTION_TOLERANCE_UM,
            "max_parameter_difference_relative": self.worst_relative(),
            "max_2d_to_3d_difference_um": self.unprojection_um.as_ref().ok(),
            "unprojection_error": self.unprojection_um.as_ref().err(),
            "disagreements": self.disagreements().map(Compared::to_json).collect::<Vec<_>>(),
        })
    }
}

/// holorig's calibration `ours` against the SDK's `k4a_calibration_get_from_raw` on the same
/// blob; an error where the SDK cannot be asked (not loaded, or it refuses the blob).
fn sdk_check(
    bytes: &[u8],
    depth: DepthMode,
    color: ColorResolution,
    ours: &DeviceCalibration,
) -> anyhow::Result<SdkCheck> {
    let sdk = holorig_k4a::Sdk::get()?;
    let s = holorig_k4a::SdkCalibration::from_raw(&sdk, bytes, depth, color)?;
    let theirs = s.device_calibration()?;
    // A pixel valid for one and not the other is a disagreement, not a reason to skip.
    let unprojection_um =
        match s.unprojection_difference_um(&ours.depth.intrinsics, UNPROJECTION_STEP_PX) {
            Ok(um) => Ok(um),
            Err(e @ holorig_k4a::K4aError::Disagrees { .. }) => Err(e.to_string()),
            Err(e) => return Err(e.into()),
        };
    Ok(SdkCheck {
        values: compare(ours, &theirs),
        unprojection_um,
    })
}

/// Print a rigid transform as three rows: rotation row, then translation (metres).
pub fn print_transform(r: &[f64; 9], t: &[f64; 3]) {
    for i in 0..3 {
        println!(
            "  [{:>12.9} {:>12.9} {:>12.9}]   {:>12.9}",
            r[3 * i],
            r[3 * i + 1],
            r[3 * i + 2],
            t[i]
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/k4a")
            .join(name)
    }

    /// The retail blob, its colour sensor set to `width` x `height` (a fixture built here).
    fn retail_with_color_sensor(width: u32, height: u32) -> String {
        let text = std::fs::read_to_string(shared("pyk4a-calibration.json")).expect("read");
        let mut v: Value = serde_json::from_str(&text).expect("JSON");
        let camera = &mut v["CalibrationInformation"]["Cameras"][1];
        assert_eq!(camera["Purpose"], "CALIBRATION_CameraPurposePhotoVideo");
        camera["SensorWidth"] = width.into();
        camera["SensorHeight"] = height.into();
        v.to_string()
    }

    fn retail(depth: DepthMode, color: ColorResolution) -> DeviceCalibration {
        RawCalibration::from_file(&shared("pyk4a-calibration.json"))
            .expect("parses")
            .device_calibration(depth, color)
    }

    fn check(values: Vec<Compared>, unprojection_um: Result<f64, String>) -> SdkCheck {
        SdkCheck {
            values,
            unprojection_um,
        }
    }

    #[test]
    fn agrees_only_within_the_tolerances() {
        let ours = retail(DepthMode::NfovUnbinned, ColorResolution::R720p);
        let same = check(compare(&ours, &ours), Ok(0.5));
        assert!(same.agrees());
        assert!(
            same.text().starts_with(
                "SDK agrees: worst parameter difference 0.00e0 relative (tolerance 1e-6"
            ),
            "{}",
            same.text()
        );

        // The 16:9 sensor's error this check missed: colour fy 4/3 of the SDK's.
        let mut sdk = ours.clone();
        sdk.color.intrinsics.fy *= 0.75;
        let c = check(compare(&ours, &sdk), Ok(0.5));
        assert!(!c.agrees());
        let text = c.text();
        println!("{text}");
        assert!(text.starts_with("SDK disagrees"), "{text}");
        assert!(!text.contains("SDK agrees"), "{text}");
        let fy = ours.color.intrinsics.fy;
        assert!(
            text.contains(&format!("colour fy: ours {fy}, SDK {}", fy * 0.75)),
            "{text}"
        );
        assert!(
            text.contains(&format!("difference {:.3e}", fy * 0.25)),
            "{text}"
        );
        assert!(
            text.contains(&format!("tolerance {:.3e}", fy * PARAMETER_TOLERANCE)),
            "{text}"
        );
        assert_eq!(c.disagreements().count(), 1, "{text}");

        // Just inside and just beyond a tolerance.
        let mut near = ours.clone();
        near.color.intrinsics.cy += 0.5 * PARAMETER_TOLERANCE * ours.color.intrinsics.cy;
        assert!(check(compare(&ours, &near), Ok(0.5)).agrees());
        near.color.intrinsics.cy += PARAMETER_TOLERANCE * ours.color.intrinsics.cy;
        assert!(!check(compare(&ours, &near), Ok(0.5)).agrees());

        // A resolution is compared exactly.
        let mut wide = ours.clone();
        wide.depth.intrinsics.width += 1;
        let text = check(compare(&ours, &wide), Ok(0.5)).text();
        assert!(text.contains("depth width: ours 640, SDK 641"), "{text}");

        // The unprojection: beyond its tolerance, or valid for one only.
        let far = check(compare(&ours, &ours), Ok(12.5));
        assert!(!far.agrees());
        assert!(
            far.text().contains("max 2d_to_3d difference 12.500 um"),
            "{}",
            far.text()
        );
        assert!(
            far.text().contains("(tolerance 10 um; depth camera, 1 m)"),
            "{}",
            far.text()
        );
        let invalid = check(compare(&ours, &ours), Err("validity differs".into()));
        assert!(!invalid.agrees());
        assert!(invalid.text().starts_with("SDK disagrees"));
        let j = far.to_json();
        assert_eq!(j["agrees"], false);
        assert_eq!(j["unprojection_tolerance_um"], UNPROJECTION_TOLERANCE_UM);
    }

    /// Through the SDK itself (it must be installed): the real blob and one with a 16:9
    /// colour sensor agree in every mode.
    #[test]
    fn the_sdk_agrees_on_4x3_and_16x9_colour_sensors() {
        let blobs = [
            std::fs::read_to_string(shared("pyk4a-calibration.json")).expect("read"),
            retail_with_color_sensor(3840, 2160),
        ];
        for text in &blobs {
            let raw = RawCalibration::parse(text, "blob").expect("parses");
            for depth in DepthMode::ALL {
                for color in ColorResolution::ALL {
                    let ours = raw.device_calibration(depth, color);
                    let c = sdk_check(text.as_bytes(), depth, color, &ours)
                        .unwrap_or_else(|e| panic!("the SDK must load for this test: {e:#}"));
                    assert!(
                        c.agrees(),
                        "{:?} {depth:?} {color:?}: {}",
                        raw.color.sensor,
                        c.text()
                    );
                }
            }
        }
    }
}
