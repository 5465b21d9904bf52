//! `holorig cgh` end to end: a small PLY in, holograms, reconstruction, report and .npy out.

use glam::Vec3;
use holorig_core::cloud::PointCloud;
use holorig_core::ply::{PlyFormat, write_ply_file};
use holorig_core::scratch::ScratchDir;
use std::path::Path;
use std::process::{Command, Output};

fn scratch(name: &str) -> ScratchDir {
    crate::common::scratch(&format!("cgh-{name}"))
}

fn holorig(args: &[&str], extra: &[&Path]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_holorig"));
    cmd.arg("cgh").args(extra).args(args);
    cmd.output().expect("run holorig")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// (width, height, colour type) from a PNG's IHDR chunk.
fn png_info(path: &Path) -> (u32, u32, u8) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert_eq!(&b[12..16], b"IHDR");
    let be = |k: usize| u32::from_be_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]]);
    (be(16), be(20), b[25])
}

/// The dict of an .npy header, and the offset of the data.
fn npy_header(bytes: &[u8]) -> (String, usize) {
    assert_eq!(
        &bytes[..8],
        b"\x93NUMPY\x01\x00",
        "npy magic and version 1.0"
    );
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!((10 + len) % 64, 0, "header aligned to 64");
    assert_eq!(bytes[10 + len - 1], b'\n');
    (
        String::from_utf8_lossy(&bytes[10..10 + len])
            .trim_end()
            .to_string(),
        10 + len,
    )
}

/// The integer after `key: ` on the report line that starts with `key`.
fn report_number(report: &str, key: &str) -> u64 {
    let line = report
        .lines()
        .find(|l| l.starts_with(&format!("{key}:")))
        .unwrap_or_else(|| panic!("no {key:?} line in\n{report}"));
    line[key.len() + 1..]
        .split_whitespace()
        .next()
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no number in {line:?}"))
}

/// The test scene, in millimetres (the command scales by 1e-3 and moves it 40 mm out):
/// a 12x12 plane facing the hologram, five back-facing points, one point hidden behind the
/// plane and one beside it.
fn scene() -> PointCloud {
    let mut c = PointCloud::default();
    let facing = Vec3::new(0.0, 0.0, -1.0);
    for k in 0..144 {
        let (i, j) = ((k % 12) as f32, (k / 12) as f32);
        c.push(
            Vec3::new((i - 5.5) * 0.07, (j - 5.5) * 0.07, 0.0),
            [255, 128, 0],
            facing,
        );
    }
    for k in 0..5 {
        c.push(
            Vec3::new(-0.6, 0.1 * k as f32, 2.0),
            [255; 3],
            Vec3::new(0.0, 0.6, 0.8),
        );
    }
    c.push(Vec3::new(0.05, 0.05, 5.0), [255; 3], facing); // hidden
    c.push(Vec3::new(0.8, 0.0, 10.0), [255; 3], facing); // beside
    c
}

#[test]
fn cgh_writes_holograms_reconstruction_report_and_fields() {
    let dir = scratch("full");
    let ply = dir.join("scene.ply");
    write_ply_file(&ply, &scene(), PlyFormat::BinaryLittleEndian).expect("write ply");
    let out = dir.join("out");
    let field = dir.join("field.npy");
    let run = holorig(
        &[
            "--resolution",
            "256x256",
            "--wavelength",
            "638e-9",
            "--wavelength",
            "520e-9",
            "--scale",
            "1e-3",
            "--distance",
            "0.04",
            "--cull",
            "all",
            "--cull-cell",
            "8",
            "--encoding",
            "double-phase",
        ],
        &[&ply, Path::new("--out"), &out, Path::new("--field"), &field],
    );
    assert!(run.status.success(), "{}", text(&run));
    assert!(
        run.stderr.is_empty(),
        "progress goes to a terminal only: {}",
        text(&run)
    );
    for nm in [638, 520] {
        let (w, h, ct) = png_info(&out.join(format!("hologram_{nm}nm.png")));
        assert_eq!(
            (w, h, ct),
            (256, 256, 0),
            "{nm} nm hologram: 8-bit grey 256x256"
        );
    }
    assert_eq!(png_info(&out.join("reconstruction.png")), (256, 256, 2));
    let report = std::fs::read_to_string(out.join("report.txt")).expect("report.txt");
    assert_eq!(report_number(&report, "points read"), 151, "{report}");
    assert_eq!(report_number(&report, "culled back-face"), 5, "{report}");
    assert_eq!(report_number(&report, "culled occlusion"), 1, "{report}");
    assert_eq!(report_number(&report, "points recorded"), 145, "{report}");
    assert!(report.contains("method: fast"), "{report}");
    assert!(report.contains("zone: nyquist"), "{report}");
    assert!(report.contains("encoding: double-phase"), "{report}");
    assert!(report.contains("mean depth: 0.04"), "{report}");
    for nm in [638, 520] {
        let line = report
            .lines()
            .find(|l| l.starts_with(&format!("wavelength {nm} nm")))
            .unwrap_or_else(|| panic!("no {nm} nm line in\n{report}"));
        assert!(line.contains("points 145 (dark 0"), "{line}");
        assert!(!line.contains("point-pixels 0,"), "{line}");
    }
    // Several wavelengths: one field file each, complex64 (H, W), non-zero.
    assert!(
        !field.exists(),
        "the bare name is not used with several wavelengths"
    );
    for nm in [638, 520] {
        let path = dir.join(format!("field_{nm}nm.npy"));
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let (dict, data) = npy_header(&bytes);
        assert_eq!(
            dict,
            "{'descr': '<c8', 'fortran_order': False, 'shape': (256, 256), }"
        );
        assert_eq!(bytes.len() - data, 256 * 256 * 8);
        assert!(
            bytes[data..].iter().any(|&b| b != 0),
            "{nm} nm field is zero"
        );
    }
}

#[test]
fn reference_method_amplitude_encoding_and_field_shape() {
    let dir = scratch("reference");
    let ply = dir.join("three.ply");
    let mut c = PointCloud::default();
    for (x, y, z) in [(0.0, 0.0, 0.03), (1e-4, -5e-5, 0.032), (-8e-5, 6e-5, 0.035)] {
        c.push(Vec3::new(x, y, z), [200, 200, 200], Vec3::ZERO);
    }
    write_ply_file(&ply, &c, PlyFormat::Ascii).expect("write ply");
    let out = dir.join("out");
    let field = dir.join("f.npy");
    let run = holorig(
        &[
            "--method",
            "reference",
            "--resolution",
            "64x48",
            "--wavelength",
            "532e-9",
            "--encoding",
            "amplitude",
            "--reference-tilt",
            "1,0",
        ],
        &[&ply, Path::new("--out"), &out, Path::new("--field"), &field],
    );
    assert!(run.status.success(), "{}", text(&run));
    assert_eq!(png_info(&out.join("hologram_532nm.png")), (64, 48, 0));
    assert_eq!(png_info(&out.join("reconstruction.png")), (64, 48, 2));
    let bytes = std::fs::read(&field).expect("one wavelength: the field goes to --field as named");
    let (dict, data) = npy_header(&bytes);
    assert!(dict.contains("'shape': (48, 64)"), "(H, W): {dict}");
    assert_eq!(bytes.len() - data, 48 * 64 * 8);
    let report = std::fs::read_to_string(out.join("report.txt")).expect("report.txt");
    assert!(report.contains("method: reference"), "{report}");
    assert_eq!(report_number(&report, "culled back-face"), 0, "{report}");
    let err_line = report
        .lines()
        .find(|l| l.contains("relative L2 error against the reference"))
        .unwrap_or_else(|| panic!("no error line in\n{report}"));
    let e: f64 = err_line
        .rsplit(' ')
        .next()
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("{err_line}"));
    assert!(e < 1e-4, "fast vs reference {e}");
}

#[test]
fn empty_cloud_still_writes_files() {
    let dir = scratch("empty");
    let ply = dir.join("empty.ply");
    write_ply_file(&ply, &PointCloud::default(), PlyFormat::Ascii).expect("write ply");
    let out = dir.join("out");
    let run = holorig(
        &["--resolution", "32x16", "--wavelength", "450e-9"],
        &[&ply, Path::new("--out"), &out],
    );
    assert!(run.status.success(), "{}", text(&run));
    assert_eq!(png_info(&out.join("hologram_450nm.png")), (32, 16, 0));
    let report = std::fs::read_to_string(out.join("report.txt")).expect("report.txt");
    assert_eq!(report_number(&report, "points read"), 0);
    assert!(report.contains("no point recorded"), "{report}");
}

#[test]
fn bad_input_fails_with_a_clear_message() {
    let dir = scratch("errors");
    let ply = dir.join("behind.ply");
    let mut c = PointCloud::default();
    for z in [0.05, 0.05, 0.05, -0.01, 0.05] {
        c.push(Vec3::new(0.0, 0.0, z), [255; 3], Vec3::ZERO);
    }
    write_ply_file(&ply, &c, PlyFormat::Ascii).expect("write ply");
    let out = dir.join("out");

    let run = holorig(
        &["--resolution", "32x32", "--wavelength", "532e-9"],
        &[&ply, Path::new("--out"), &out],
    );
    assert!(!run.status.success(), "{}", text(&run));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("point 3") && stderr.contains("z ="),
        "{stderr}"
    );
    assert!(!out.join("report.txt").exists(), "no output on error");

    // The same cloud moved out by 2 cm is fine.
    let ok = holorig(
        &[
            "--resolution",
            "32x32",
            "--wavelength",
            "532e-9",
            "--distance",
            "0.02",
        ],
        &[&ply, Path::new("--out"), &out],
    );
    assert!(ok.status.success(), "{}", text(&ok));

    let run = holorig(
        &["--resolution", "256by256"],
        &[&ply, Path::new("--out"), &out],
    );
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("resolution"), "{stderr}");

    let run = holorig(
        &["--resolution", "32x32", "--wavelength", "532e-9"],
        &[&dir.join("missing.ply"), Path::new("--out"), &out],
    );
    assert!(!run.status.success());
    assert!(
        String::from_utf8_lossy(&run.stderr).contains("missing.ply"),
        "{}",
        text(&run)
    );
}

#[test]
fn every_method_runs_and_a_focal_stack_is_written() {
    let dir = scratch("methods");
    let ply = dir.join("scene.ply");
    write_ply_file(&ply, &scene(), PlyFormat::BinaryLittleEndian).expect("write ply");
    for method in ["fast", "gemm", "wrp", "layers"] {
        let out = dir.join(method);
        let mut args = vec![
            "--resolution",
            "192x128",
            "--wavelength",
            "520e-9",
            "--scale",
            "1e-3",
            "--distance",
            "0.03",
            "--method",
            method,
        ];
        if method == "fast" {
            args.extend(["--focal-stack", "3"]);
        }
        let run = holorig(&args, &[&ply, Path::new("--out"), &out]);
        assert!(run.status.success(), "{method}: {}", text(&run));
        let report = std::fs::read_to_string(out.join("report.txt")).expect("report");
        assert!(report.contains(&format!("method: {method}\n")), "{report}");
        assert_eq!(png_info(&out.join("hologram_520nm.png")).0, 192);
    }
    let focal: Vec<_> = std::fs::read_dir(dir.join("fast"))
        .expect("out dir")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("focal_"))
        .collect();
    assert_eq!(focal.len(), 3, "three focal planes");
}
