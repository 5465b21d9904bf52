//! `holorig inspect FILE`: what a calibration file (later also a recording) holds, in one depth
//! mode and colour resolution.

use anyhow::Context;
use holorig_core::camera::Intrinsics;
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
    let sdk = sdk_check(bytes, depth, color, &cal.depth.intrinsics);
    if as_json {
        let v = json!({
            "file": path.display().to_string(),
            "depth_mode": depth.sdk_name(),
            "color_resolution": color.sdk_name(),
            "depth": intrinsics_json(&cal.depth.intrinsics),
            "color": intrinsics_json(&cal.color.intrinsics),
            "depth_to_color": { "rotation": r, "translation_m": tr },
            "sdk_max_2d_to_3d_difference_um": sdk.as_ref().ok(),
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
    let fields: [Field; 15] = [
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
    for (name, get) in fields {
        row(name, format!("{:.9}", get(d)), format!("{:.9}", get(c)));
    }
    println!("depth to colour: rotation (row-major), translation (m)");
    print_transform(&r, &tr);
    match sdk {
        Ok(um) => println!("SDK agrees: max 2d_to_3d difference {um:.3} um (depth camera, 1 m)"),
        Err(e) => println!("SDK cross-check skipped: {e}"),
    }
    Ok(())
}

/// The largest difference between holorig's unprojection and the SDK's, micrometres.
fn sdk_check(
    bytes: &[u8],
    depth: DepthMode,
    color: ColorResolution,
    k: &Intrinsics,
) -> anyhow::Result<f64> {
    let sdk = holorig_k4a::Sdk::get()?;
    let s = holorig_k4a::SdkCalibration::from_raw(&sdk, bytes, depth, color)?;
    Ok(s.unprojection_difference_um(k, 8)?)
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
