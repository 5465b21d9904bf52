//! Preprocessing on the synthetic rig: accuracy against ground truth and time per step.
//!
//! `cargo run --release -p holorig-fusion --example prep_eval [-- repeats]`

#[path = "../tests/common/mod.rs"]
mod common;

use holorig_core::capture::Capture;
use holorig_fusion::CameraFrame;
use holorig_fusion::prep::illumination::{self, seam_levels};
use holorig_fusion::prep::{
    CorrespondenceFinder, IlluminationConfig, PrepConfig, PrepTimings, Preprocessor, camera_view,
};
use rayon::prelude::*;
use std::time::{Duration, Instant};

fn main() {
    let repeats: u32 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(30);
    let rig = common::rig();
    let models = common::models(&rig);
    let cams = models.len();
    let cfg = PrepConfig::default();
    let t = Instant::now();
    let mut preps: Vec<Preprocessor> = (0..cams).map(Preprocessor::new).collect();
    let mut captures: Vec<Capture> = Vec::new();
    let mut truths = Vec::new();
    for (k, p) in preps.iter_mut().enumerate() {
        p.set_background(Some(common::background(&rig, k, 5)));
        let (c, gt) = common::live(&rig, k, 0);
        captures.push(c);
        truths.push(gt);
    }
    println!("rendered in {:.1} s", t.elapsed().as_secs_f64());

    let mut frames = vec![CameraFrame::default(); cams];
    let mut score = common::Score::default();
    for k in 0..cams {
        let r = *preps[k].run(&models[k], &captures[k], &cfg, &mut frames[k]);
        score.add(&frames[k], &truths[k]);
        println!(
            "camera {k}: kept {} of {}; floor {:?}; colour {:?}; issues {:?}",
            r.counts.get(holorig_fusion::Status::Kept),
            r.counts.total(),
            preps[k].floor().map(|p| (p.normal, p.offset_m)),
            r.colour,
            frames[k].issues
        );
    }
    println!("{}", score.describe());

    // Time per step, each camera alone on one thread: the mean, and the mean over cameras of
    // each camera's best run (robust to other load on the machine).
    let mut sum = [Duration::ZERO; 7];
    let mut best = vec![[Duration::MAX; 7]; cams];
    for _ in 0..repeats {
        for k in 0..cams {
            let r = preps[k].run(&models[k], &captures[k], &cfg, &mut frames[k]);
            for (j, (_, d)) in r.timings.steps().into_iter().enumerate() {
                sum[j] += d;
                best[k][j] = best[k][j].min(d);
            }
        }
    }
    let ms = |d: Duration, n: u32| d.as_secs_f64() * 1e3 / n as f64;
    println!("ms per camera per step ({repeats} runs x {cams} cameras, one thread): mean, best");
    let names = PrepTimings::default().steps().map(|(n, _)| n);
    let (mut total_mean, mut total_best) = (0.0, 0.0);
    for (j, name) in names.iter().enumerate() {
        let mean = ms(sum[j], repeats * cams as u32);
        let b = ms(best.iter().map(|b| b[j]).sum(), cams as u32);
        total_mean += mean;
        total_best += b;
        println!("  {name:<10} {mean:>7.3} {b:>7.3}");
    }
    println!("  {:<10} {total_mean:>7.3} {total_best:>7.3}", "total");

    // The whole set as the caller runs it: cameras in parallel on two threads.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("thread pool");
    let mut best = Duration::MAX;
    let mut total = Duration::ZERO;
    for _ in 0..repeats {
        let start = Instant::now();
        pool.install(|| {
            preps
                .par_iter_mut()
                .zip(frames.par_iter_mut())
                .enumerate()
                .for_each(|(k, (p, f))| {
                    p.run(&models[k], &captures[k], &cfg, f);
                });
        });
        let d = start.elapsed();
        best = best.min(d);
        total += d;
    }
    println!(
        "8 cameras on 2 threads: mean {:.2} ms, best {:.2} ms per set",
        total.as_secs_f64() * 1e3 / repeats as f64,
        best.as_secs_f64() * 1e3
    );

    // Illumination compensation across the set.
    let icfg = IlluminationConfig::default();
    let mut finder = CorrespondenceFinder::default();
    let mut corr = Vec::new();
    let start = Instant::now();
    for _ in 0..repeats {
        let views: Vec<_> = (0..cams)
            .map(|k| camera_view(&models[k], &frames[k], Some(preps[k].colour_sources())))
            .collect();
        finder.collect(views.iter().copied(), &icfg, &mut corr);
    }
    let collect_ms = start.elapsed().as_secs_f64() * 1e3 / repeats as f64;
    let start = Instant::now();
    let mut gains = Vec::new();
    for _ in 0..repeats {
        gains = illumination::solve(&corr, cams, &icfg);
    }
    let solve_ms = start.elapsed().as_secs_f64() * 1e3 / repeats as f64;
    println!(
        "illumination: {} correspondences (collect {collect_ms:.2} ms, solve {solve_ms:.2} ms per set); seam {:.2} -> {:.2} levels",
        corr.len(),
        seam_levels(&corr, None),
        seam_levels(&corr, Some(&gains))
    );
    let (before, after) = common::colour_error_vs_reference(&rig, &gains);
    println!(
        "colour error against the reference camera (truth, levels 40-160): {:.2} -> {:.2} levels",
        before, after
    );
    let g0 = rig.cameras[0].bias.color_gain;
    for (k, g) in gains.iter().enumerate() {
        let truth = rig.cameras[k].bias.color_gain;
        let rel: Vec<String> = (0..3)
            .map(|c| format!("{:+.3}", g.gain[c] as f64 * truth[c] / g0[c] - 1.0))
            .collect();
        println!(
            "  camera {k}: gain {:?} offset {:?}; gain x true gain / reference's - 1 = {}",
            g.gain,
            g.offset,
            rel.join(" ")
        );
    }
}
