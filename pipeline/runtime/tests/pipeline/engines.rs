//! Every CGH engine through the viewer stage's worker, as the live pipeline runs it, judged
//! against the f64 reference engine on the same cloud by what a viewer sees: the PSNR of the
//! phase hologram's numerical reconstruction. The direct sums (fast, GEMM) match the
//! reference; the approximations (WRP, layers) stay within their documented bounds. Occlusion
//! culling drops the far one of two surfaces; the other encodings fill every plane.

use glam::{DVec3, Vec3};
use holorig_cgh::{
    Encoding, EngineSettings, HologramGeometry, Method, OcclusionCull, Reconstructor, Zone,
    field_from_phase_levels, psnr_db,
};
use holorig_core::cloud::PointCloud;
use holorig_core::rng::Rng;
use holorig_core::slm::SlmFrame;
use holorig_pipeline::fuse::FusedCloud;
use holorig_pipeline::viewer::{HologramConfig, HologramWorker, ViewerConfig};

const GEOMETRY: HologramGeometry = HologramGeometry {
    width: 256,
    height: 192,
    pitch_m: 8e-6,
};

/// A ball of `n` points with random colours and outward normals, 0.2 m across, at (0, 0, 1) m.
fn ball(n: usize, seed: u64) -> FusedCloud {
    let mut rng = Rng::new(seed);
    let mut cloud = PointCloud::with_capacity(n);
    while cloud.len() < n {
        let d = DVec3::new(
            2.0 * rng.uniform() - 1.0,
            2.0 * rng.uniform() - 1.0,
            2.0 * rng.uniform() - 1.0,
        );
        if d.length() > 1.0 || d.length() < 0.1 {
            continue;
        }
        let n = d.normalize().as_vec3();
        let c = [0, 1, 2].map(|_| (60.0 + 195.0 * rng.uniform()) as u8);
        cloud.push(Vec3::new(0.0, 0.0, 1.0) + 0.1 * n, c, n);
    }
    FusedCloud {
        cloud,
        ..FusedCloud::default()
    }
}

fn viewer() -> ViewerConfig {
    ViewerConfig {
        position_m: DVec3::new(-2.0, 0.0, 1.0),
        up: DVec3::Z,
    }
}

fn config(engine: EngineSettings) -> HologramConfig {
    let mut c = HologramConfig::new(GEOMETRY, vec![638e-9, 520e-9, 450e-9], 0.03);
    c.engine = engine;
    c
}

fn render(config: HologramConfig, fused: &FusedCloud) -> SlmFrame {
    let mut worker = HologramWorker::new(viewer(), config, fused.cloud.len()).expect("worker");
    let mut frame = SlmFrame::default();
    worker.render(fused, 0, &mut frame).expect("render");
    frame
}

/// Each plane's reconstruction at the object's depth (the hologram frame's 0.03 m).
fn reconstructions(frame: &SlmFrame) -> Vec<Vec<f32>> {
    let mut recon = Reconstructor::new(&GEOMETRY, 1);
    let lut = holorig_cgh::PhaseLut::linear();
    let mut lit = Vec::new();
    frame
        .planes
        .iter()
        .zip([638e-9, 520e-9, 450e-9])
        .map(|(levels, lambda)| {
            field_from_phase_levels(levels, &lut, &mut lit);
            let mut out = Vec::new();
            recon
                .intensity(&lit, lambda, 0.03, &mut out)
                .expect("reconstruct");
            out
        })
        .collect()
}

#[test]
fn every_engine_meets_its_bound_against_the_reference_engine() {
    let fused = ball(400, 7);
    let exact = EngineSettings {
        method: Method::Reference,
        ..EngineSettings::default()
    };
    let reference = reconstructions(&render(config(exact), &fused));
    // Documented in docs/conventions.md ("CGH methods live").
    let cases = [
        (Method::Fast, 40.0),
        (Method::Gemm, 40.0),
        (Method::Wrp, 38.0),
        (Method::Layers, 33.0),
    ];
    // GEMM is a build option (holorig-cgh's gemm feature): checked where it is built.
    for (method, min_db) in cases.into_iter().filter(|(m, _)| m.built()) {
        let settings = EngineSettings {
            method,
            ..EngineSettings::default()
        };
        let frame = render(config(settings), &fused);
        for (k, (got, want)) in reconstructions(&frame).iter().zip(&reference).enumerate() {
            let db = psnr_db(got, want);
            eprintln!("{method}: plane {k}: {db:.1} dB");
            assert!(
                db >= min_db,
                "{method}: plane {k}: {db:.1} dB < {min_db} dB"
            );
        }
    }
}

#[test]
fn the_occlusion_cull_drops_the_hidden_surface() {
    // Two sheets facing the viewer (on the -x side): the far one is hidden behind the near one.
    let mut cloud = PointCloud::default();
    for i in 0..20 {
        for j in 0..20 {
            let (y, z) = (-0.1 + 0.01 * i as f32, 0.9 + 0.01 * j as f32);
            cloud.push(Vec3::new(-0.05, y, z), [200; 3], -Vec3::X);
            cloud.push(Vec3::new(0.05, y, z), [200; 3], -Vec3::X);
        }
    }
    let fused = FusedCloud {
        cloud,
        ..FusedCloud::default()
    };
    let mut c = config(EngineSettings::default());
    c.occlusion = Some(OcclusionCull::for_pitch(GEOMETRY.pitch_m, 4.0));
    let mut worker = HologramWorker::new(viewer(), c, 800).expect("worker");
    let mut frame = SlmFrame::default();
    let stats = worker.render(&fused, 0, &mut frame).expect("render");
    // The far sheet goes (its edge rows may peek past the near one's splat); the near stays.
    assert!(
        (360..=400).contains(&stats.culled_occlusion),
        "{} culled",
        stats.culled_occlusion
    );
}

#[test]
fn every_encoding_fills_every_plane_and_full_zones_run() {
    let fused = ball(200, 3);
    for encoding in Encoding::ALL {
        for zone in Zone::ALL {
            let mut c = config(EngineSettings {
                zone: *zone,
                ..EngineSettings::default()
            });
            c.encoding = *encoding;
            let frame = render(c, &fused);
            assert_eq!(frame.planes.len(), 3);
            for p in &frame.planes {
                assert_eq!(p.len(), GEOMETRY.pixels());
                // A hologram, not a constant: many levels in use.
                let mut used = [false; 256];
                p.iter().for_each(|&l| used[usize::from(l)] = true);
                let n = used.iter().filter(|u| **u).count();
                assert!(n > 64, "{encoding} {zone}: {n} levels");
            }
        }
    }
}

#[test]
fn settings_no_engine_runs_are_refused_with_the_reason() {
    let bad = [
        EngineSettings {
            method: Method::Wrp,
            zone: Zone::Full,
            ..EngineSettings::default()
        },
        EngineSettings {
            method: Method::Layers,
            layers: 0,
            ..EngineSettings::default()
        },
    ];
    for s in bad {
        let e = HologramWorker::new(viewer(), config(s), 10)
            .err()
            .expect("refused");
        assert!(e.starts_with("CGH "), "{e}");
    }
    let mut c = config(EngineSettings {
        method: Method::Wrp,
        ..EngineSettings::default()
    });
    c.incremental = Some(holorig_cgh::IncrementalConfig::default());
    let e = HologramWorker::new(viewer(), c, 10).err().expect("refused");
    assert!(e.contains("fast kernel"), "{e}");
}

/// Phase levels that differ by more than one (around the circle of 256).
fn levels_apart(a: &SlmFrame, b: &SlmFrame) -> usize {
    a.planes
        .iter()
        .zip(&b.planes)
        .flat_map(|(p, q)| p.iter().zip(q))
        .filter(|&(&x, &y)| {
            let d = u16::from(x.abs_diff(y));
            d.min(256 - d) > 1
        })
        .count()
}

#[test]
fn measuring_kept_fields_skip_a_still_scene_and_stand_by_when_it_changes_everywhere() {
    let mut kept_config = config(EngineSettings::default());
    kept_config.incremental = Some(holorig_cgh::IncrementalConfig {
        min_psnr_db: Some(40.0),
        ..holorig_cgh::IncrementalConfig::default()
    });
    let plain_config = config(EngineSettings::default());
    let mut kept = HologramWorker::new(viewer(), kept_config, 1500).expect("worker");
    let mut plain = HologramWorker::new(viewer(), plain_config, 1500).expect("worker");
    let (mut a, mut b) = (SlmFrame::default(), SlmFrame::default());
    let total = 3 * GEOMETRY.pixels();
    // A still scene: computed once, then nothing; what it shows is what a recompute shows.
    let still = ball(1500, 11);
    for k in 0..4 {
        let s = kept.render(&still, 0, &mut a).expect("render");
        plain.render(&still, 0, &mut b).expect("render");
        let expect = if k == 0 { (0, 3) } else { (3, 0) };
        assert_eq!(
            (s.updates.unchanged, s.updates.full),
            expect,
            "hologram {k}"
        );
        assert!(levels_apart(&a, &b) * 1000 <= total, "hologram {k}");
    }
    // A scene new everywhere every frame: three recomputes forced by the diff, then standby
    // (no diff), each as accurate as a recompute.
    for k in 0..6 {
        let cloud = ball(1500, 100 + k);
        let s = kept.render(&cloud, 0, &mut a).expect("render");
        plain.render(&cloud, 0, &mut b).expect("render");
        let standby = if k < 3 { 0 } else { 3 };
        assert_eq!(s.updates.standby, standby, "hologram {k}: {:?}", s.updates);
        assert!(levels_apart(&a, &b) * 1000 <= total, "hologram {k}");
    }
}
