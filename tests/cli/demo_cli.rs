//! The demo end to end: `holorig run` on a rig file with a preview (as `config/demo.toml`), the
//! files it promises exist and make sense, and the shipped demo rig file is valid.

use crate::common::scratch;
use holorig_core::ply::read_ply_file;
use std::process::Command;

#[test]
fn the_demo_writes_previews_cloud_holograms_and_reconstructions() {
    let dir = scratch("demo");
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        "[source.sim]\nframes = 6\nloop_frames = 2\n[fusion]\npoint_budget = 4000\n\
         [hologram]\nwidth = 512\nheight = 512\nwavelengths_m = [520e-9, 638e-9]\ndistance_m = 0.02\n\
         [metrics]\nenabled = false\n[preview]\ndir = \"out\"\n",
    )
    .expect("write config");
    let out = dir.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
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
    // The overview: as wide as the cameras' row, tall enough for the cameras and 3 viewers.
    let file = std::fs::File::open(out.join("overview.png")).expect("overview.png");
    let info = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .expect("a PNG");
    let (w, h) = (info.info().width, info.info().height);
    assert!(w == 1920 && h > 1000, "overview {w}x{h}");
    // Looped cameras run at a real 30 fps: no fault to report that did not happen.
    assert!(!stdout.contains("faults:"), "{stdout}");
    assert!(stdout.contains("0 incomplete emitted"), "{stdout}");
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
}

#[test]
fn a_bad_rig_file_is_refused_naming_the_key() {
    let dir = scratch("badcfg");
    let config = dir.join("bad.toml");
    std::fs::write(&config, "[cgh]\nzone = \"everywhere\"\n").expect("write config");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
        .arg("--preview")
        .arg(dir.join("out"))
        .arg("--config")
        .arg(&config)
        .output()
        .expect("run holorig");
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("bad.toml:2:8: cgh.zone") && stderr.contains("nyquist"),
        "{stderr}"
    );
    assert!(
        !dir.join("out").exists(),
        "nothing written for a refused file"
    );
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
    std::fs::write(&config, "[source.sim]\nframes = 2\nloop_frames = 0\nreal_time = false\nnoise = \"none\"\n\
        mesh = \"box.ply\"\nmesh_scale = 0.01\n\
        [hologram]\nwidth = 256\nheight = 256\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n[metrics]\nenabled = false\n")
        .expect("write config");
    let out = dir.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
        .arg("--preview")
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
}

#[test]
fn the_shipped_demo_rig_file_checks_and_previews() {
    let demo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/demo.toml");
    let run = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("check-config")
        .arg(&demo)
        .output()
        .expect("run holorig");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let rig = holorig_config::Rig::load(&demo).expect("demo.toml loads");
    assert_eq!(rig.source.kind, holorig_config::rig::SourceKind::Sim);
    assert!(
        rig.source.sim.loop_frames > 0,
        "the demo's cameras are looped"
    );
    assert!(rig.preview.dir.is_some(), "the demo writes its preview");
    assert_eq!(rig.viewers.len(), 3);
}
