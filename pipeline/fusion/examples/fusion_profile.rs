//! Time the whole fusion of one synthetic capture set, step by step (release build):
//! `cargo run --release -p holorig-fusion --example fusion_profile [-- RUNS [THREADS [MAX_AREA_M2]]]`
//! (THREADS 0 = one per core; MAX_AREA_M2 overrides the regularisation threshold).

use holorig_core::capture::{Capture, DepthImage};
use holorig_fusion::integrate::WorldCloud;
use holorig_fusion::{CameraModel, Fusion, FusionConfig, PrepTimings};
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
    // Rendering the sim costs far more than fusing it; under an instruction counter (valgrind
    // runs ~50x slower) the frames can come from a file made by an earlier run.
    let cache = std::env::var_os("FUSION_PROFILE_FRAMES").map(std::path::PathBuf::from);
    let (captures, backgrounds) = match cache.as_deref().map(load_frames) {
        Some(Ok(frames)) => frames,
        _ => {
            let mut captures = Vec::new();
            let mut backgrounds = Vec::new();
            for k in 0..models.len() {
                let mut c = Capture::default();
                rig.device(k).render(0, &mut c);
                captures.push(c);
                let mut dev = empty.device(k);
                backgrounds.push(
                    (0..3)
                        .map(|n| {
                            let mut c = Capture::default();
                            dev.render(n, &mut c);
                            c.depth
                        })
                        .collect::<Vec<DepthImage>>(),
                );
            }
            if let Some(path) = &cache {
                save_frames(path, &captures, &backgrounds)?;
            }
            (captures, backgrounds)
        }
    };
    for (k, frames) in backgrounds.iter().enumerate() {
        fusion.learn_background(k, frames)?;
    }
    let set: Vec<Option<&Capture>> = captures.iter().map(Some).collect();
    let mut out = WorldCloud::default();
    let mut totals = Vec::new();
    let mut cpu = Vec::new();
    let mut idle = Vec::new();
    let mut merge = Vec::new();
    let mut cams = Vec::new();
    let mut works = Vec::new();
    // Per set: each preprocessing step summed over the cameras, then normals, regularise and
    // integrate (ms), for their medians.
    const PREP_STEPS: usize = PrepTimings::STEPS;
    let mut steps: Vec<[f64; PREP_STEPS + 3]> = Vec::new();
    pool.install(|| {
        for run in 0..runs {
            let c0 = process_cpu_s();
            let r = fusion.fuse(&set, &mut out);
            cpu.push((process_cpu_s() - c0) * 1e3);
            let t = r.times;
            totals.push(t.total_ms);
            idle.push(r.idle_ms(pool.current_num_threads()));
            works.push(r.work_ms());
            merge.push(t.phases_ms[3]);
            cams.push(t.phases_ms[0]);
            let mut row = [0.0f64; PREP_STEPS + 3];
            for c in &r.cameras {
                for (j, (_, d)) in c.prep.timings.steps().iter().enumerate() {
                    row[j] += d.as_secs_f64() * 1e3;
                }
            }
            row[PREP_STEPS..].copy_from_slice(&[t.normals_ms, t.regularise_ms, t.integrate_ms]);
            steps.push(row);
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
                if run == 0 {
                    // Pixels per status over the set: what each step saw and removed.
                    let mut counts = holorig_fusion::frame::StatusCounts::default();
                    for c in &r.cameras {
                        counts.add(&c.counts);
                    }
                    let by_status: Vec<String> = holorig_fusion::frame::Status::ALL
                        .iter()
                        .map(|s| format!("{s:?} {}", counts.get(*s)))
                        .collect();
                    println!("pixels: {}", by_status.join(", "));
                }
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
    idle.sort_by(f64::total_cmp);
    merge.sort_by(f64::total_cmp);
    let pct = |v: &[f64], q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    println!(
        "total p10 {:.1} / p50 {:.1} / p90 {:.1} ms; phases: cameras p50 {:.1}, merge p50 {:.1}",
        pct(&totals, 0.1),
        pct(&totals, 0.5),
        pct(&totals, 0.9),
        {
            let mut c = cams.clone();
            c.sort_by(f64::total_cmp);
            pct(&c, 0.5)
        },
        pct(&merge, 0.5),
    );
    let names = PrepTimings::default()
        .steps()
        .map(|(name, _)| name)
        .into_iter()
        .chain(["normals", "regularise", "integrate"]);
    let medians: Vec<String> = names
        .enumerate()
        .map(|(j, n)| {
            let mut v: Vec<f64> = steps.iter().map(|r| r[j]).collect();
            v.sort_by(f64::total_cmp);
            format!("{n} {:.2}", pct(&v, 0.5))
        })
        .collect();
    println!(
        "step medians (ms, summed over cameras): {}",
        medians.join(", ")
    );
    works.sort_by(f64::total_cmp);
    println!(
        "cameras' own work, summed: p10 {:.1} / p50 {:.1} ms",
        pct(&works, 0.1),
        pct(&works, 0.5)
    );
    println!(
        "median idle in the cameras' phase {:.1} ms, merge {:.1} ms",
        idle[idle.len() / 2],
        merge[merge.len() / 2]
    );
    println!(
        "median total {:.1} ms (fastest {:.1}) over {runs} runs on {} threads (process CPU time \
         {:.1} ms: on a loaded machine, with one thread, the steadier measure of the work done)",
        totals[totals.len() / 2],
        totals[0],
        pool.current_num_threads(),
        cpu[cpu.len() / 2],
    );
    // A digest of the last fused cloud (every bit of every point): a change meant to make
    // the fusion faster, not different, must leave it as it was.
    let c = &out.cloud;
    let mut digest = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            digest = (digest ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for ((p, n), col) in c.positions.iter().zip(&c.normals).zip(&c.colors) {
        for v in p.to_array().into_iter().chain(n.to_array()) {
            eat(&v.to_bits().to_le_bytes());
        }
        eat(col);
    }
    eat(&out.cameras);
    println!("fused cloud: {} points, digest {digest:016x}", out.len());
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

type Frames = (Vec<Capture>, Vec<Vec<DepthImage>>);

fn put_depth(out: &mut Vec<u8>, d: &DepthImage) {
    out.extend(d.width.to_le_bytes());
    out.extend(d.height.to_le_bytes());
    out.extend(d.data_mm.iter().flat_map(|v| v.to_le_bytes()));
}

/// The frames as raw little-endian arrays: per camera its capture's depth and colour, then
/// its background depths.
fn save_frames(
    path: &std::path::Path,
    captures: &[Capture],
    bg: &[Vec<DepthImage>],
) -> std::io::Result<()> {
    let mut out = Vec::new();
    out.extend((captures.len() as u32).to_le_bytes());
    for (c, b) in captures.iter().zip(bg) {
        put_depth(&mut out, &c.depth);
        let col = c.color.clone().unwrap_or_default();
        out.extend(col.width.to_le_bytes());
        out.extend(col.height.to_le_bytes());
        out.extend(&col.bgra);
        out.extend((b.len() as u32).to_le_bytes());
        for d in b {
            put_depth(&mut out, d);
        }
    }
    std::fs::write(path, out)
}

struct Reader {
    bytes: Vec<u8>,
    at: usize,
}

impl Reader {
    fn take(&mut self, n: usize) -> std::io::Result<&[u8]> {
        let s = self.bytes.get(self.at..self.at + n).ok_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::InvalidData, "short frames file")
        })?;
        self.at += n;
        Ok(s)
    }

    fn u32(&mut self) -> std::io::Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn depth(&mut self) -> std::io::Result<DepthImage> {
        let (w, h) = (self.u32()?, self.u32()?);
        let mut d = DepthImage::new(w, h);
        let raw = self.take(2 * w as usize * h as usize)?;
        for (v, b) in d.data_mm.iter_mut().zip(raw.chunks_exact(2)) {
            *v = u16::from_le_bytes([b[0], b[1]]);
        }
        Ok(d)
    }
}

fn load_frames(path: &std::path::Path) -> std::io::Result<Frames> {
    let mut r = Reader {
        bytes: std::fs::read(path)?,
        at: 0,
    };
    let n = r.u32()? as usize;
    let (mut captures, mut bgs) = (Vec::new(), Vec::new());
    for k in 0..n {
        let depth = r.depth()?;
        let (w, h) = (r.u32()?, r.u32()?);
        let mut col = holorig_core::capture::ColorImage::new(w, h);
        col.bgra
            .copy_from_slice(r.take(4 * w as usize * h as usize)?);
        captures.push(Capture {
            camera_index: k,
            depth,
            color: Some(col),
            ..Capture::default()
        });
        let m = r.u32()? as usize;
        let mut b = Vec::new();
        for _ in 0..m {
            b.push(r.depth()?);
        }
        bgs.push(b);
    }
    Ok((captures, bgs))
}
