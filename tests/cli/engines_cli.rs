//! Every CGH method, encoding and cull live through `holorig run`, on the CPU and on the GPU
//! (Mesa's lavapipe where there is none), judged on what it showed:
//! the preview's hologram, reconstructed as its display shows it, against the f64 reference
//! method's on the same scene (a still, noise-free synthetic rig whose looped frame fuses to
//! the same cloud every time), by the PSNR of the reconstructions.

use holorig_cgh::{
    AmplitudeLut, Display, Encoding, HologramGeometry, PhaseLut, Reconstructor, ReferenceWave,
    displayed_field, psnr_db,
};
use holorig_core::scratch::ScratchDir;
use std::path::Path;
use std::process::{Command, Stdio};

const GEOMETRY: HologramGeometry = HologramGeometry {
    width: 160,
    height: 120,
    pitch_m: 8e-6,
};

/// One looped, noise-free frame per camera played four times as fast as it is taken (the run
/// ends when the pipeline has taken them all, however loaded the machine), one viewer, one
/// wavelength, a small hologram.
fn rig(cgh: &str, preview: &Path) -> String {
    // `auto` measures on a thread of its own while the holograms go on: endless frames and a
    // run of a fixed length, for its first measurement and trials to be in before the end.
    let frames = if cgh.contains("auto") { 0 } else { 4 };
    format!(
        "[source.sim]\nframes = {frames}\nloop_frames = 1\nazimuths_deg = [45.0, 225.0]\nreal_time = false\nnoise = \"none\"\n\
         [fusion]\nbackground_frames = 0\npoint_budget = 800\n\
         [hologram]\nwidth = {}\nheight = {}\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
         [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n[metrics]\nenabled = false\n\
         [preview]\ndir = {:?}\n[cgh]\n{cgh}\n",
        GEOMETRY.width,
        GEOMETRY.height,
        preview.display().to_string()
    )
}

fn scratch() -> ScratchDir {
    crate::common::scratch("engines")
}

fn grey_png(path: &Path) -> Vec<u8> {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .expect("png header");
    let mut buf = vec![0; reader.output_buffer_size().expect("size")];
    let info = reader.next_frame(&mut buf).expect("png data");
    assert_eq!((info.width, info.height), (GEOMETRY.width, GEOMETRY.height));
    buf.truncate(info.buffer_size());
    buf
}

/// The reconstruction at the object's depth of what a display with `encoding` shows.
fn seen(levels: &[u8], encoding: Encoding) -> Vec<f32> {
    let (phase_lut, amplitude_lut) = (PhaseLut::linear(), AmplitudeLut::linear());
    let display = Display {
        encoding,
        phase_lut: &phase_lut,
        amplitude_lut: &amplitude_lut,
        reference: &ReferenceWave::OnAxis,
    };
    let (mut scratch, mut field, mut out) = (Vec::new(), Vec::new(), Vec::new());
    displayed_field(
        levels,
        &display,
        &GEOMETRY,
        520e-9,
        &mut scratch,
        &mut field,
    )
    .expect("displayed field");
    Reconstructor::new(&GEOMETRY, 1)
        .intensity(&field, 520e-9, 0.02, &mut out)
        .expect("reconstruct");
    out
}

#[test]
fn every_method_encoding_and_cull_runs_live_within_its_bound() {
    let dir = scratch();
    // (name, [cgh] keys, encoding, the reference run to judge against, least PSNR in dB).
    let cases: [(&str, &str, Encoding, &str, f64); 13] = [
        (
            "reference",
            "method = \"reference\"",
            Encoding::Phase,
            "",
            0.0,
        ),
        (
            "fast",
            "method = \"fast\"",
            Encoding::Phase,
            "reference",
            40.0,
        ),
        (
            "gemm",
            "method = \"gemm\"",
            Encoding::Phase,
            "reference",
            40.0,
        ),
        (
            "wrp",
            "method = \"wrp\"",
            Encoding::Phase,
            "reference",
            30.0,
        ),
        (
            "layers",
            "method = \"layers\"",
            Encoding::Phase,
            "reference",
            30.0,
        ),
        // On the GPU (Mesa's lavapipe without one): the fast method, and WRP's sum.
        ("gpu", "gpu = true", Encoding::Phase, "reference", 40.0),
        (
            "gpu-wrp",
            "gpu = true\nmethod = \"wrp\"",
            Encoding::Phase,
            "reference",
            30.0,
        ),
        // The fastest within the default 40 dB, judged (as the approximations are) live.
        (
            "auto",
            "method = \"auto\"",
            Encoding::Phase,
            "reference",
            30.0,
        ),
        ("full", "zone = \"full\"", Encoding::Phase, "", 0.0),
        ("occlusion", "cull = \"all\"", Encoding::Phase, "", 0.0),
        (
            "amplitude-ref",
            "method = \"reference\"\nencoding = \"amplitude\"",
            Encoding::Amplitude,
            "",
            0.0,
        ),
        (
            "amplitude",
            "encoding = \"amplitude\"",
            Encoding::Amplitude,
            "amplitude-ref",
            40.0,
        ),
        (
            "double-phase",
            "encoding = \"double-phase\"",
            Encoding::DoublePhase,
            "",
            0.0,
        ),
    ];
    let mut runs = Vec::new();
    for batch in cases.chunks(4) {
        let children: Vec<_> = batch
            .iter()
            .map(|(name, keys, ..)| {
                let out = dir.join(name);
                let file = dir.join(format!("{name}.toml"));
                std::fs::write(&file, rig(keys, &out)).expect("write rig");
                let duration = if *name == "auto" { "8" } else { "120" };
                Command::new(env!("CARGO_BIN_EXE_holorig"))
                    .args(["run", "--duration", duration, "--no-status", "--config"])
                    .arg(&file)
                    .env_remove("NOTIFY_SOCKET")
                    .stdout(Stdio::piped())
                    .stderr(Stdio::piped())
                    .spawn()
                    .expect("run holorig")
            })
            .collect();
        for child in children {
            runs.push(child.wait_with_output().expect("wait"));
        }
    }
    let mut shown = std::collections::HashMap::new();
    for ((name, keys, encoding, ..), run) in cases.iter().zip(&runs) {
        let stdout = String::from_utf8_lossy(&run.stdout);
        assert!(
            run.status.success(),
            "{keys}:\n{stdout}\n{}",
            String::from_utf8_lossy(&run.stderr)
        );
        let holograms = stdout
            .lines()
            .find_map(|l| l.strip_prefix("CGH: "))
            .and_then(|l| l.split(' ').next())
            .and_then(|n| n.parse::<u64>().ok())
            .unwrap_or(0);
        assert!(holograms >= 1, "{keys}: no hologram\n{stdout}");
        let levels = grey_png(&dir.join(name).join("viewer0_hologram_520nm.png"));
        let mut used = [false; 256];
        levels.iter().for_each(|&l| used[usize::from(l)] = true);
        assert!(
            used.iter().filter(|u| **u).count() > 64,
            "{keys}: a flat hologram"
        );
        if *name == "auto" {
            assert!(
                stdout.contains("CGH auto: v0 ") && stdout.contains(" dB "),
                "{keys}: no choice reported\n{stdout}"
            );
        }
        if *name == "occlusion" {
            assert!(
                !stdout.contains("and 0.0% as hidden"),
                "{keys}: nothing hidden\n{stdout}"
            );
        }
        shown.insert(*name, seen(&levels, *encoding));
    }
    for (name, keys, _, against, min_db) in cases {
        if against.is_empty() {
            continue;
        }
        let db = psnr_db(&shown[name], &shown[against]);
        assert!(
            db >= min_db,
            "{keys}: {db:.1} dB against {against}, less than {min_db} dB"
        );
    }
}
