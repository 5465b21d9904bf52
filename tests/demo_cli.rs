//! `holorig demo` end to end: the files it promises exist and make sense.

use holorig_core::ply::read_ply_file;
use std::path::PathBuf;
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("holorig-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

#[test]
fn the_demo_writes_previews_cloud_holograms_and_reconstructions() {
    let dir = scratch("demo");
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        "[sim]\nframes = 3\nreal_time = false\n[fusion]\npoint_budget = 4000\n\
         [hologram]\nwidth = 512\nheight = 512\nwavelengths_m = [520e-9, 638e-9]\ndistance_m = 0.02\n",
    )
    .expect("write config");
    let out = dir.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args(["demo", "--out"])
        .arg(&out)
        .arg("--config")
        .arg(&config)
        .output()
        .expect("run holorig");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "demo failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for k in 0..8 {
        for kind in ["depth", "color"] {
            assert!(
                out.join(format!("camera{k}_{kind}.png")).is_file(),
                "camera{k}_{kind}.png"
            );
        }
    }
    for k in 0..3 {
        for nm in [520, 638] {
            assert!(
                out.join(format!("viewer{k}_hologram_{nm}nm.png")).is_file(),
                "viewer {k} {nm} nm"
            );
        }
        assert!(
            out.join(format!("viewer{k}_reconstruction.png")).is_file(),
            "viewer {k} reconstruction"
        );
    }
    let cloud = read_ply_file(&out.join("fused.ply")).expect("fused.ply reads back");
    assert!(
        cloud.cloud.len() > 1000 && cloud.cloud.len() <= 4000,
        "{} points",
        cloud.cloud.len()
    );
    assert!(cloud.has_colors && cloud.has_normals);
    let (lo, hi) = cloud.cloud.aabb().expect("points");
    assert!(
        lo.z >= 0.03 && hi.z < 1.9 && hi.z > 1.5,
        "a person-sized object above the floor: {lo} .. {hi}"
    );
    // The closing table names every stage with its drops.
    for name in ["group", "fuse", "cgh-0", "display-2"] {
        assert!(
            stdout.lines().any(|l| l.starts_with(name)),
            "table row {name}:\n{stdout}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_rig_file_is_refused_naming_the_key() {
    let dir = scratch("badcfg");
    let config = dir.join("bad.toml");
    std::fs::write(&config, "[hologram]\nzone = \"everywhere\"\n").expect("write config");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args(["demo", "--out"])
        .arg(dir.join("out"))
        .arg("--config")
        .arg(&config)
        .output()
        .expect("run holorig");
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("hologram.zone") && stderr.contains("\"nyquist\""),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_demo_films_a_mesh_given_as_ply() {
    let dir = scratch("mesh");
    let mesh = dir.join("box.ply");
    // A box 0.5 x 0.5 x 1.0 (in centimetres, scaled to metres on the command line).
    let mut text = String::from(
        "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n\
         element face 6\nproperty list uchar int vertex_indices\nend_header\n",
    );
    for i in 0..8 {
        let (x, y, z) = (
            (i & 1) as f32 * 50.0,
            ((i >> 1) & 1) as f32 * 50.0,
            ((i >> 2) & 1) as f32 * 100.0,
        );
        text.push_str(&format!("{x} {y} {z}\n"));
    }
    for f in [
        "4 0 2 3 1",
        "4 4 5 7 6",
        "4 0 1 5 4",
        "4 2 6 7 3",
        "4 0 4 6 2",
        "4 1 3 7 5",
    ] {
        text.push_str(f);
        text.push('\n');
    }
    std::fs::write(&mesh, text).expect("write mesh");
    let config = dir.join("small.toml");
    std::fs::write(&config, "[sim]\nframes = 2\nreal_time = false\nnoise = \"none\"\n[hologram]\nwidth = 256\nheight = 256\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n")
        .expect("write config");
    let out = dir.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args(["demo", "--mesh"])
        .arg(&mesh)
        .args(["--mesh-scale", "0.01", "--out"])
        .arg(&out)
        .arg("--config")
        .arg(&config)
        .output()
        .expect("run holorig");
    assert!(
        run.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    let cloud = read_ply_file(&out.join("fused.ply")).expect("fused.ply");
    let (lo, hi) = cloud.cloud.aabb().expect("points");
    // The box turns about the vertical axis, so its footprint is up to the diagonal wide.
    assert!(hi.z > 0.95 && hi.z < 1.02, "box top at {}", hi.z);
    assert!(
        (hi.x - lo.x) < 0.72 && (hi.x - lo.x) > 0.45,
        "box width {}",
        hi.x - lo.x
    );
    let _ = std::fs::remove_dir_all(&dir);
}
