//! Timings and accuracy of the normals and the regularisation on real sim frames (release):
//!
//! `cargo run --release -p holorig-fusion --example normals_profile [-- --noise-free] [--paper]`
//!
//! Renders frame 0 of the eight sim cameras, unprojects them, removes the background with the
//! ground truth (standing in for the preprocessing), then per camera and for the whole set
//! (cameras in parallel on two threads): grid normals and regularisation times, normal errors
//! against the truth, density uniformity before and after; with `--paper`, the paper's normals
//! on the fused world cloud too.

use glam::Vec3;
use holorig_core::capture::Capture;
use holorig_fusion::density::{DensityScratch, density};
use holorig_fusion::frame::{CameraFrame, Status};
use holorig_fusion::normals::{
    GridNormalConfig, GridNormalScratch, PaperNormalConfig, PaperNormals, View, grid_normals,
};
use holorig_fusion::regularise::{Regularised, Regulariser};
use holorig_fusion::unproject::{CameraModel, unproject};
use holorig_sim::scene::ID_OBJECT;
use holorig_sim::{DepthNoise, Pacing, RigConfig, SimRig};
use rayon::prelude::*;
use std::time::Instant;

/// One camera's data and its reused state.
struct Cam {
    model: CameraModel,
    frame: CameraFrame,
    /// True unit normals, world frame (zero off the object).
    truth: Vec<Vec3>,
    scratch: GridNormalScratch,
    reg: Regulariser,
    out: Regularised,
}

fn median_ms(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2] * 1e3
}

/// Time this thread has spent on a CPU, seconds (Linux; `None` elsewhere). On a machine shared
/// with other work this is what the code costs, where the wall clock also counts the waits.
fn cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(s.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
}

/// Median wall milliseconds of `f` over `reps` runs (after one warm-up run), and its mean
/// on-CPU milliseconds (the counter ticks coarsely: measured over all the runs).
fn time(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    f();
    let mut wall = Vec::new();
    let c = cpu_s();
    for _ in 0..reps {
        let t = Instant::now();
        f();
        wall.push(t.elapsed().as_secs_f64());
    }
    let cpu = cpu_s().zip(c).map_or(f64::NAN, |(b, a)| b - a);
    (median_ms(wall), cpu * 1e3 / reps as f64)
}

/// Mean angle error (deg) over kept object pixels with a normal, and their coverage.
fn error(normals: &[Vec3], truth: &[Vec3], status: &[Status]) -> (f64, f64, usize) {
    let (mut sum, mut with, mut all) = (0.0, 0, 0);
    for ((n, t), s) in normals.iter().zip(truth).zip(status) {
        if *s == Status::Kept && *t != Vec3::ZERO {
            all += 1;
            if *n != Vec3::ZERO {
                with += 1;
                sum += (n.dot(*t).clamp(-1.0, 1.0) as f64).acos().to_degrees();
            }
        }
    }
    (
        sum / with.max(1) as f64,
        with as f64 / all.max(1) as f64,
        all,
    )
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let noise_free = args.iter().any(|a| a == "--noise-free");
    let paper = args.iter().any(|a| a == "--paper");
    let config = RigConfig {
        noise: if noise_free {
            DepthNoise::none()
        } else {
            DepthNoise::kinect()
        },
        pacing: Pacing::AsFastAsPossible,
        color_resolution: None,
        ..RigConfig::default()
    };
    let rig = SimRig::standard(config)?;
    let t = Instant::now();
    let mut cams: Vec<Cam> = (0..rig.cameras.len())
        .into_par_iter()
        .map(|i| {
            let mut dev = rig.device(i);
            let mut cap = Capture::default();
            dev.render(0, &mut cap);
            let gt = dev.ground_truth(0);
            let model = CameraModel::new(&rig.calibration, &rig.cameras[i].depth_to_world);
            let mut frame = CameraFrame::default();
            unproject(&model, i, &cap.depth, (0.1, 2.5), &mut frame);
            // Compared in the world frame (the tests compare in the camera frame).
            let object = |id: &u16| *id == ID_OBJECT;
            let truth = gt
                .ids
                .iter()
                .zip(&gt.normals_world)
                .map(|(id, n)| if object(id) { n.as_vec3() } else { Vec3::ZERO })
                .collect();
            for (s, id) in frame.status.iter_mut().zip(&gt.ids) {
                if !object(id) && *s == Status::Kept {
                    *s = Status::Background;
                }
            }
            Cam {
                model,
                frame,
                truth,
                scratch: GridNormalScratch::default(),
                reg: Regulariser::default(),
                out: Regularised::default(),
            }
        })
        .collect();
    println!(
        "noise: {}; rendered {} cameras in {:.1} s",
        if noise_free { "none" } else { "kinect" },
        cams.len(),
        t.elapsed().as_secs_f64()
    );

    let gcfg = GridNormalConfig::default();
    let mut dens = DensityScratch::default();
    let mut kept_all = 0;
    println!(
        "cam   kept  normals_ms wall/cpu  reg_ms wall/cpu  inserted  err_deg  cover  cv1 before/after  cv4 before/after  holes4 before/after"
    );
    let (mut cpu_n, mut cpu_r) = (0.0, 0.0);
    for c in cams.iter_mut() {
        let tn = time(200, || grid_normals(&mut c.frame, &gcfg, &mut c.scratch));
        let tr = time(200, || c.reg.run(&c.frame, &mut c.out));
        let world: Vec<Vec3> = c
            .frame
            .normals
            .iter()
            .map(|n| c.model.rotate_to_world(*n))
            .collect();
        let (err, cover, kept) = error(&world, &c.truth, &c.frame.status);
        cpu_n += tn.1;
        cpu_r += tr.1;
        kept_all += kept;
        let before: Vec<Vec3> = (0..c.frame.len())
            .filter(|&i| c.frame.status[i] == Status::Kept)
            .map(|i| c.frame.points[i])
            .collect();
        let mut after = before.clone();
        after.extend_from_slice(&c.out.cloud.positions);
        let (b1, a1) = (
            density(&before, 1, &mut dens),
            density(&after, 1, &mut dens),
        );
        let (b4, a4) = (
            density(&before, 4, &mut dens),
            density(&after, 4, &mut dens),
        );
        println!(
            "{:>3} {:>6} {:>8.3}/{:<8.3} {:>6.3}/{:<6.3} {:>9} {:>8.2} {:>6.4}  {:.3}/{:.3}  {:.3}/{:.3}  {:.4}/{:.4}",
            c.frame.camera,
            kept,
            tn.0,
            tn.1,
            tr.0,
            tr.1,
            c.out.cloud.len(),
            err,
            cover,
            b1.cv,
            a1.cv,
            b4.cv,
            a4.cv,
            b4.hole_fraction,
            a4.hole_fraction
        );
    }

    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build()?;
    let set = pool.install(|| {
        time(30, || {
            cams.par_iter_mut().for_each(|c| {
                grid_normals(&mut c.frame, &gcfg, &mut c.scratch);
                c.reg.run(&c.frame, &mut c.out);
            })
        })
    });
    println!(
        "8-camera set ({kept_all} object pixels): on-CPU sum normals {cpu_n:.2} ms + regularisation {cpu_r:.2} ms; on 2 threads, wall {:.2} ms",
        set.0
    );

    if paper {
        // The fused world cloud (grid points only), each point with its camera's centre.
        let (mut pts, mut eye, mut truth) = (Vec::new(), Vec::new(), Vec::new());
        for c in &cams {
            for i in 0..c.frame.len() {
                if c.frame.status[i] == Status::Kept {
                    pts.push(c.model.to_world(c.frame.points[i]));
                    eye.push(c.model.centre_world());
                    truth.push(c.truth[i]);
                }
            }
        }
        let mut est = PaperNormals::new();
        let mut out = Vec::new();
        let pcfg = PaperNormalConfig::default();
        let tp = pool
            .install(|| {
                time(3, || {
                    est.compute(&pts, View::PerPoint(&eye), &pcfg, &mut out)
                })
            })
            .0;
        let kept = vec![Status::Kept; pts.len()];
        let (err, cover, _) = error(&out, &truth, &kept);
        // The same cloud's grid normals, for comparison on the same points.
        let mut grid = Vec::new();
        for c in &cams {
            for i in 0..c.frame.len() {
                if c.frame.status[i] == Status::Kept {
                    grid.push(c.model.rotate_to_world(c.frame.normals[i]));
                }
            }
        }
        let (gerr, _, _) = error(&grid, &truth, &kept);
        println!(
            "paper normals on the fused cloud ({} points, 2 threads): {tp:.1} ms, mean error {err:.2} deg, coverage {cover:.4} (grid normals on the same points: {gerr:.2} deg)",
            pts.len()
        );
    }
    Ok(())
}
