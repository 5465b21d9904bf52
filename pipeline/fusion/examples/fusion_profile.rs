//! Time the whole fusion of one synthetic capture set, step by step (release build):
//! `cargo run --release -p holorig-fusion --example fusion_profile [-- RUNS [THREADS [MAX_AREA_M2]]]`
//! (THREADS 0 = one per core; MAX_AREA_M2 overrides the regularisation threshold).

use holorig_core::capture::{Capture, DepthImage};
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::{CameraModel, Fusion, FusionConfig};
use holorig_sim::{Pacing, RigConfig, SimRig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let runs: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(20);
    let threads: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(0);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let rig = SimRig::standard(RigConfig {
        pacing: Pacing::AsFastAsPossible,
        ..RigConfig::default()
    })?;
    let empty = rig.empty_room();
    let models: Vec<CameraModel> = rig
        .cameras
        .iter()
        .map(|c| CameraModel::new(&rig.calibration, &c.depth_to_world))
        .collect();
    let mut config = FusionConfig::default();
    if let (Some(reg), Some(a)) = (
        &mut config.regularise,
        args.next().and_then(|a| a.parse().ok()),
    ) {
        reg.max_area_m2 = a;
    }
    let mut fusion = Fusion::new(models.clone(), config);
    let mut captures = Vec::new();
    for k in 0..models.len() {
        let mut c = Capture::default();
        rig.device(k).render(0, &mut c);
        captures.push(c);
        let mut dev = empty.device(k);
        let frames: Vec<DepthImage> = (0..3)
            .map(|n| {
                let mut c = Capture::default();
                dev.render(n, &mut c);
                c.depth
            })
            .collect();
        fusion.learn_background(k, &frames)?;
    }
    let set: Vec<Option<&Capture>> = captures.iter().map(Some).collect();
    let mut out = WorldCloud::default();
    let mut totals = Vec::new();
    let mut cpu = Vec::new();
    pool.install(|| {
        for run in 0..runs {
            let c0 = process_cpu_s();
            let r = fusion.fuse(&set, &mut out);
            cpu.push((process_cpu_s() - c0) * 1e3);
            let t = r.times;
            totals.push(t.total_ms);
            if run < 3 || run + 1 == runs {
                let mut prep = [0.0f64; 7];
                let mut names = [""; 7];
                for c in &r.cameras {
                    for (j, (name, d)) in c.prep.timings.steps().iter().enumerate() {
                        prep[j] += d.as_secs_f64() * 1e3;
                        names[j] = name;
                    }
                }
                let inserted: usize = r.cameras.iter().map(|c| c.inserted).sum();
                println!(
                    "run {run}: total {:.1} ms (phases {:.1?}) | prep {:.1} ({}) | normals {:.1} | illum {:.1} | regularise {:.1} ({inserted} inserted) | integrate {:.1} ({} -> {})",
                    t.total_ms,
                    t.phases_ms,
                    t.prep_ms,
                    names
                        .iter()
                        .zip(prep)
                        .map(|(n, v)| format!("{n} {v:.1}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                    t.normals_ms,
                    t.illumination_ms,
                    t.regularise_ms,
                    t.integrate_ms,
                    r.points_in,
                    r.merge.points_out,
                );
            }
        }
    });
    totals.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    println!(
        "median total {:.1} ms (fastest {:.1}) over {runs} runs on {} threads (process CPU time \
         {:.1} ms: on a loaded machine, with one thread, the steadier measure of the work done)",
        totals[totals.len() / 2],
        totals[0],
        pool.current_num_threads(),
        cpu[cpu.len() / 2],
    );
    Ok(())
}

/// CPU time of the whole process so far, seconds (every thread's, idle spinning included).
fn process_cpu_s() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid timespec for the call to write.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    if rc != 0 {
        return f64::NAN;
    }
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}
