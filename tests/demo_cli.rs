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
