//! Time unprojection and integration of one synthetic capture set (release build):
//! `cargo run --release -p holorig-fusion --example integrate_profile`.

use holorig_core::capture::Capture;
use holorig_fusion::CameraFrame;
use holorig_fusion::integrate::{VoxelMerger, WorldCloud};
use holorig_fusion::unproject::{CameraModel, unproject};
use holorig_sim::{Pacing, RigConfig, SimRig};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let rig = SimRig::standard(RigConfig {
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    })?;
    let models: Vec<CameraModel> = rig
        .cameras
        .iter()
        .map(|c| CameraModel::new(&rig.calibration, &c.depth_to_world))
        .collect();
    let captures: Vec<Capture> = (0..models.len())
        .map(|k| {
            let mut c = Capture::default();
            rig.device(k).render(0, &mut c);
            c
        })
        .collect();
    let mut frames = vec![CameraFrame::default(); models.len()];
    let (mut raw, mut out, mut merger) = (
        WorldCloud::default(),
        WorldCloud::default(),
        VoxelMerger::default(),
    );
    for run in 0..5 {
        let t0 = Instant::now();
        for ((m, c), f) in models.iter().zip(&captures).zip(frames.iter_mut()) {
            unproject(m, c.camera_index, &c.depth, (0.1, 2.0), f);
        }
        let t1 = Instant::now();
        raw.clear();
        for (m, f) in models.iter().zip(&frames) {
            raw.push_frame(m, f);
        }
        let t2 = Instant::now();
        let r = merger.merge_within_budget(&[&raw], 0.005, 200_000, &mut out);
        let t3 = Instant::now();
        println!(
            "run {run}: unproject {:.2} ms, to world {:.2} ms ({} pts), merge {:.2} ms -> {} pts ({} passes)",
            (t1 - t0).as_secs_f64() * 1e3,
            (t2 - t1).as_secs_f64() * 1e3,
            raw.len(),
            (t3 - t2).as_secs_f64() * 1e3,
            r.points_out,
            r.passes
        );
    }
    Ok(())
}
