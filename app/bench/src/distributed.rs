//! `holorig bench distributed`: the hop of a split rig, fused clouds from the fusion host's
//! publish stage to the CGH host's decoded ring, per Zenoh setting and cloud size, against the
//! one-process pipeline's handoff (an `Arc` through a stage link) in the same run.
//!
//! Each row sends synthetic fused clouds at the rig's rate through the production path
//! (`holorig_rig::distribute::WireSink` and `WireSource`: encode, Zenoh, decode) between two
//! sessions over TCP; the rows under a rate limit run the same in a network namespace whose
//! loopback is limited with `tc tbf` (and loses packets at random with nftables), in a child
//! process (`ip netns exec`). The latency is the pipeline's own measure: from the capture's
//! origin, stamped as the cloud is handed over, to the decoded cloud, on the same clock.

use crate::{Result, bail, median};
use holorig_core::cloud::PointCloud;
use holorig_core::rng::Rng;
use holorig_core::step::Context as _;
use holorig_link::{Link, LinkConfig, Tuning};
use holorig_pipeline::fuse::FusedCloud;
use holorig_pipeline::remote::{CloudSink, CloudSource};
use holorig_rig::distribute::{WireSink, WireSource};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The benchmark's options.
#[derive(Clone, Debug)]
pub struct Args {
    /// Output directory (distributed.md, distributed.csv, summary.json).
    pub out: PathBuf,
    /// Cloud sizes, points.
    pub points: Vec<usize>,
    /// Seconds each row sends for.
    pub seconds: f64,
    /// Clouds per second offered (the rig's capture rate).
    pub fps: f64,
    /// Runs of every row (medians reported).
    pub runs: usize,
    /// Skip the rows in a network namespace (they need root).
    pub no_netns: bool,
}

/// A link setting: how the clouds cross.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Setting {
    /// The one-process pipeline: an `Arc` through a stage link, no encoding.
    OneProcess,
    /// Zenoh over TCP on loopback with these settings.
    Loopback(Tuning),
    /// The chosen settings in a namespace whose loopback is limited to this many Mbit/s and
    /// loses this many percent of its packets.
    Limited { mbit: u32, loss_pct: u32 },
}

impl Setting {
    fn name(&self) -> String {
        match self {
            Self::OneProcess => "one process (no hop)".into(),
            Self::Loopback(t) if *t == Tuning::default() => "loopback, chosen".into(),
            Self::Loopback(t) => {
                let d = Tuning::default();
                let mut parts = Vec::new();
                if t.cloud_block != d.cloud_block {
                    parts.push("congestion Drop".to_string());
                }
                if t.batch_bytes != d.batch_bytes {
                    parts.push(format!("{} B batches", t.batch_bytes));
                }
                if t.queue_batches != d.queue_batches {
                    parts.push(format!("{}-batch queue", t.queue_batches));
                }
                if t.rx_buffer_bytes != d.rx_buffer_bytes {
                    parts.push(format!("{} KiB rx buffer", t.rx_buffer_bytes / 1024));
                }
                if !t.shared_memory {
                    parts.insert(0, "socket".to_string());
                }
                format!("loopback, {}", parts.join(", "))
            }
            Self::Limited { mbit, loss_pct } => {
                format!("tbf {mbit} Mbit/s, {loss_pct}% loss, socket, chosen")
            }
        }
    }
}

fn settings(netns: bool) -> Vec<Setting> {
    // Shared memory on, as between hosts on one machine; the socket's own settings are compared
    // with it off.
    let shm = Tuning::default();
    let d = Tuning {
        shared_memory: false,
        ..shm
    };
    let mut v = vec![
        Setting::OneProcess,
        Setting::Loopback(shm),
        Setting::Loopback(d),
        Setting::Loopback(Tuning {
            cloud_block: false,
            ..d
        }),
        Setting::Loopback(Tuning {
            batch_bytes: 8192,
            ..d
        }),
        Setting::Loopback(Tuning {
            queue_batches: 2,
            ..d
        }),
        Setting::Loopback(Tuning {
            rx_buffer_bytes: 65_535,
            ..d
        }),
    ];
    if netns {
        v.push(Setting::Limited {
            mbit: 1000,
            loss_pct: 0,
        });
        v.push(Setting::Limited {
            mbit: 1000,
            loss_pct: 1,
        });
    }
    v
}

/// One row's figures.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Measured {
    /// Clouds handed to the link.
    pub sent: u64,
    /// Clouds that arrived whole and decoded.
    pub received: u64,
    /// Clouds dropped whole because a newer one replaced them (either side).
    pub replaced: u64,
    /// Frames refused by the link or the decoder (a torn frame would count here).
    pub failed: u64,
    /// Bytes of one cloud on the wire.
    pub bytes_per_cloud: usize,
    /// Clouds received per second of sending.
    pub clouds_per_s: f64,
    /// Handoff to decoded cloud, median and 99th percentile, ms.
    pub p50_ms: f64,
    /// See `p50_ms`.
    pub p99_ms: f64,
    /// The sender's share: encoding a cloud and handing it over, median ms.
    pub encode_ms: f64,
    /// The receiver's share: decoding a cloud, median ms.
    pub decode_ms: f64,
}

impl Measured {
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "sent": self.sent, "received": self.received, "replaced": self.replaced,
            "failed": self.failed, "bytes_per_cloud": self.bytes_per_cloud,
            "clouds_per_s": self.clouds_per_s, "p50_ms": self.p50_ms, "p99_ms": self.p99_ms,
            "encode_ms": self.encode_ms, "decode_ms": self.decode_ms,
        })
    }

    fn from_json(v: &serde_json::Value) -> Option<Self> {
        let u = |k: &str| v.get(k).and_then(|x| x.as_u64());
        let f = |k: &str| v.get(k).and_then(|x| x.as_f64());
        Some(Self {
            sent: u("sent")?,
            received: u("received")?,
            replaced: u("replaced")?,
            failed: u("failed")?,
            bytes_per_cloud: u("bytes_per_cloud")? as usize,
            clouds_per_s: f("clouds_per_s")?,
            p50_ms: f("p50_ms")?,
            p99_ms: f("p99_ms")?,
            encode_ms: f("encode_ms")?,
            decode_ms: f("decode_ms")?,
        })
    }
}

/// A fused cloud of `n` random points in the rig's 1.4 m box, with unit normals, colours and
/// eight cameras (the wire's cost does not depend on where the points are).
fn synthetic_cloud(n: usize, seed: u64) -> FusedCloud {
    let mut rng = Rng::new(seed);
    let mut cloud = PointCloud::with_capacity(n);
    let mut cams = Vec::with_capacity(n);
    for i in 0..n {
        let p = glam::Vec3::new(
            rng.range(-0.7, 0.7) as f32,
            rng.range(-0.7, 0.7) as f32,
            rng.range(0.03, 2.1) as f32,
        );
        let v = glam::Vec3::new(
            rng.range(-1.0, 1.0) as f32,
            rng.range(-1.0, 1.0) as f32,
            rng.range(-1.0, 1.0) as f32,
        )
        .normalize_or(glam::Vec3::Z);
        cloud.push(p, [(i % 251) as u8, (i % 241) as u8, (i % 239) as u8], v);
        cams.push((i % 8) as u8);
    }
    FusedCloud {
        cloud,
        point_cameras: cams,
        cameras: 8,
        voxel_m: 0.003,
        points_in: n,
        ..FusedCloud::default()
    }
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// A port nothing listens on now.
fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("finding a free port")?
        .port())
}

/// Sends `seconds` of `n`-point clouds at `fps` through `setting`'s path; its figures.
fn measure(setting: Setting, n: usize, seconds: f64, fps: f64) -> Result<Measured> {
    match setting {
        Setting::OneProcess => one_process(n, seconds, fps),
        Setting::Loopback(t) => over_zenoh(t, n, seconds, fps),
        Setting::Limited { mbit, loss_pct } => in_namespace(mbit, loss_pct, n, seconds, fps),
    }
}

/// The paced sender's loop: `send(sequence, cloud)` at `fps` for `seconds`; clouds sent.
fn paced(seconds: f64, fps: f64, mut send: impl FnMut(u64)) -> u64 {
    let period = Duration::from_secs_f64(1.0 / fps);
    let t0 = Instant::now();
    let mut k = 0u64;
    while t0.elapsed().as_secs_f64() < seconds {
        send(k);
        k += 1;
        let next = t0 + period * k as u32;
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    k
}

fn one_process(n: usize, seconds: f64, fps: f64) -> Result<Measured> {
    let link = holorig_pipeline::link::Link::<Arc<FusedCloud>>::new("cgh-0", 2);
    let lat = Arc::new(Mutex::new(Vec::new()));
    let (l, rx) = (Arc::clone(&lat), Arc::clone(&link));
    let consumer = std::thread::spawn(move || {
        while !rx.is_finished() {
            if let Some(c) = rx.pop_timeout(Duration::from_millis(20))
                && let (Some(o), Ok(mut l)) = (c.origin, l.lock())
            {
                l.push(o.elapsed().as_secs_f64() * 1e3);
            }
        }
    });
    let base = synthetic_cloud(n, 1);
    let mut clouds: Vec<Arc<FusedCloud>> = Vec::new();
    let sent = paced(seconds, fps, |k| {
        // A cloud no one holds is refilled, as the fusion's ring does.
        let slot = clouds.iter_mut().find(|c| Arc::strong_count(c) == 1);
        let c = match slot {
            Some(c) => c,
            None => {
                clouds.push(Arc::new(FusedCloud::default()));
                clouds.last_mut().expect("just pushed")
            }
        };
        if let Some(m) = Arc::get_mut(c) {
            m.copy_from(&base);
            m.sequence = k;
            m.origin = Some(Instant::now());
        }
        link.push(Arc::clone(c));
    });
    std::thread::sleep(Duration::from_millis(200));
    link.close();
    let _ = consumer.join();
    let mut v = lat.lock().map(|l| l.clone()).unwrap_or_default();
    let stats = link.stats();
    Ok(Measured {
        sent,
        received: v.len() as u64,
        replaced: stats.dropped,
        failed: 0,
        bytes_per_cloud: n * 28,
        clouds_per_s: v.len() as f64 / seconds,
        p50_ms: quantile(&mut v, 0.5),
        p99_ms: quantile(&mut v, 0.99),
        encode_ms: 0.0,
        decode_ms: 0.0,
    })
}

fn over_zenoh(tuning: Tuning, n: usize, seconds: f64, fps: f64) -> Result<Measured> {
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let config = |host: &str, listen: Vec<String>, connect: Vec<String>| LinkConfig {
        rig: "bench".into(),
        host: host.into(),
        listen,
        connect,
        lease: Duration::from_millis(1000),
    };
    let zerr = |e: holorig_link::LinkError| crate::BenchError::Refused(e.to_string());
    let tx =
        Link::open_with(&config("fusion", vec![endpoint.clone()], vec![]), tuning).map_err(zerr)?;
    let rx = Link::open_with(&config("cgh", vec![], vec![endpoint]), tuning).map_err(zerr)?;
    let mut sink = WireSink::new(&tx).map_err(zerr)?;
    let mut source = WireSource::new(&rx).map_err(zerr)?;
    let base = synthetic_cloud(n, 1);
    let mut cloud = FusedCloud::default();
    cloud.copy_from(&base);

    // Until the subscriber is matched, warm-up clouds (sequence numbers above the row's).
    const WARM: u64 = 1 << 40;
    let mut out = FusedCloud::default();
    let t0 = Instant::now();
    let mut k = WARM;
    loop {
        cloud.sequence = k;
        cloud.origin = Some(Instant::now());
        sink.publish(&cloud).map_err(crate::BenchError::Refused)?;
        k += 1;
        if source.wait(Duration::from_millis(100)) && source.decode(&mut out).is_ok() {
            break;
        }
        if t0.elapsed() > Duration::from_secs(20) {
            bail!("the two Zenoh sessions did not meet within 20 s");
        }
    }
    let before = (sink.stats(), source.stats(), source.failed());
    let stop = Arc::new(AtomicBool::new(false));
    let s = Arc::clone(&stop);
    // Each side in a pool of its own, as the publish and receive stages run.
    let pool = || {
        rayon::ThreadPoolBuilder::new()
            .num_threads(
                std::thread::available_parallelism()
                    .map_or(1, |p| p.get())
                    .min(4),
            )
            .build()
            .map_err(|e| crate::BenchError::Refused(format!("thread pool: {e}")))
    };
    let (tx_pool, rx_pool) = (pool()?, pool()?);
    let receiver = std::thread::spawn(move || {
        rx_pool.install(|| {
            let (mut lat, mut dec) = (Vec::new(), Vec::new());
            let mut out = FusedCloud::default();
            while !s.load(Ordering::Acquire) {
                if !source.wait(Duration::from_millis(20)) {
                    continue;
                }
                let t = Instant::now();
                if source.decode(&mut out).is_ok()
                    && out.sequence < WARM
                    && let Some(o) = out.origin
                {
                    lat.push(o.elapsed().as_secs_f64() * 1e3);
                    dec.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            (lat, dec, source)
        })
    });
    let mut failed = 0;
    let mut enc = Vec::new();
    let sent = tx_pool.install(|| {
        paced(seconds, fps, |k| {
            cloud.sequence = k;
            let t = Instant::now();
            cloud.origin = Some(t);
            if sink.publish(&cloud).is_err() {
                failed += 1;
            }
            enc.push(t.elapsed().as_secs_f64() * 1e3);
        })
    });
    // Stragglers: the newest frame may still be on its way.
    std::thread::sleep(Duration::from_millis(500));
    stop.store(true, Ordering::Release);
    let (mut lat, mut dec, source) = receiver
        .join()
        .map_err(|_| crate::BenchError::Refused("the receiver panicked".into()))?;
    let (s, r) = (sink.stats(), source.stats());
    Ok(Measured {
        sent,
        received: lat.len() as u64,
        replaced: (s.replaced - before.0.replaced) + (r.replaced - before.1.replaced),
        failed: failed + (s.failed - before.0.failed) + (source.failed() - before.2),
        bytes_per_cloud: holorig_wire::frame_bytes(n),
        clouds_per_s: lat.len() as f64 / seconds,
        p50_ms: quantile(&mut lat, 0.5),
        p99_ms: quantile(&mut lat, 0.99),
        encode_ms: quantile(&mut enc, 0.5),
        decode_ms: quantile(&mut dec, 0.5),
    })
}

/// Runs `holorig bench distributed --child` in a namespace made here, its loopback limited to
/// `mbit` and losing `loss_pct` percent of its packets; the child's figures.
fn in_namespace(mbit: u32, loss_pct: u32, n: usize, seconds: f64, fps: f64) -> Result<Measured> {
    let ns = format!("hrbench-{}", std::process::id());
    let run = |args: &[&str]| -> Result<()> {
        let out = std::process::Command::new(args[0])
            .args(&args[1..])
            .output()
            .with_context(|| format!("running {}", args[0]))?;
        if !out.status.success() {
            bail!(
                "`{}` failed (the limited rows need root, iproute2 and nftables): {}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        Ok(())
    };
    run(&["ip", "netns", "add", &ns])?;
    let result = (|| {
        run(&["ip", "-n", &ns, "link", "set", "lo", "up"])?;
        let rate = format!("{mbit}mbit");
        run(&[
            "ip", "netns", "exec", &ns, "tc", "qdisc", "add", "dev", "lo", "root", "tbf", "rate",
            &rate, "burst", "1mb", "latency", "50ms",
        ])?;
        if loss_pct > 0 {
            let nft = |rest: &[&str]| {
                let mut a = vec!["ip", "netns", "exec", &ns, "nft"];
                a.extend_from_slice(rest);
                run(&a)
            };
            nft(&["add", "table", "inet", "loss"])?;
            nft(&[
                "add", "chain", "inet", "loss", "in", "{", "type", "filter", "hook", "input",
                "priority", "0", ";", "}",
            ])?;
            let lt = loss_pct.to_string();
            nft(&[
                "add", "rule", "inet", "loss", "in", "numgen", "random", "mod", "100", "<", &lt,
                "drop",
            ])?;
        }
        let json = std::env::temp_dir().join(format!("{ns}-{n}.json"));
        let exe = std::env::current_exe().context("finding this program")?;
        let status = std::process::Command::new("ip")
            .args(["netns", "exec", &ns])
            .arg(&exe)
            .args(["bench", "distributed", "--child-json"])
            .arg(&json)
            .args([
                "--points",
                &n.to_string(),
                "--seconds",
                &seconds.to_string(),
                "--fps",
                &fps.to_string(),
            ])
            .status()
            .context("running the namespace's half of the benchmark")?;
        if !status.success() {
            bail!("the benchmark in namespace {ns} failed ({status})");
        }
        let text = std::fs::read_to_string(&json)
            .with_context(|| format!("reading {}", json.display()))?;
        let _ = std::fs::remove_file(&json);
        let v: serde_json::Value = serde_json::from_str(&text)?;
        Measured::from_json(&v)
            .ok_or_else(|| crate::BenchError::Refused(format!("{}: not a row", json.display())))
    })();
    let _ = run(&["ip", "netns", "del", &ns]);
    result
}

/// The namespace's half: the chosen setting over its (limited) loopback, the row as JSON. The
/// socket carries the frames (shared memory would pass the limit by).
pub fn run_child(json: &Path, points: usize, seconds: f64, fps: f64) -> Result<()> {
    let tuning = Tuning {
        shared_memory: false,
        ..Tuning::default()
    };
    let m = over_zenoh(tuning, points, seconds, fps)?;
    std::fs::write(json, m.to_json().to_string())
        .with_context(|| format!("writing {}", json.display()))?;
    Ok(())
}

/// The median row of several runs (each figure's median on its own).
fn median_of(runs: &[Measured]) -> Measured {
    let f = |g: fn(&Measured) -> f64| median(runs.iter().map(g).collect());
    Measured {
        sent: f(|m| m.sent as f64) as u64,
        received: f(|m| m.received as f64) as u64,
        replaced: f(|m| m.replaced as f64) as u64,
        failed: runs.iter().map(|m| m.failed).max().unwrap_or(0),
        bytes_per_cloud: runs.first().map_or(0, |m| m.bytes_per_cloud),
        clouds_per_s: f(|m| m.clouds_per_s),
        p50_ms: f(|m| m.p50_ms),
        p99_ms: f(|m| m.p99_ms),
        encode_ms: f(|m| m.encode_ms),
        decode_ms: f(|m| m.decode_ms),
    }
}

/// Runs every row, prints the table and writes distributed.md, distributed.csv and
/// summary.json into `args.out`.
pub fn run(args: &Args) -> Result<()> {
    if args.points.is_empty() || args.points.iter().any(|&n| n == 0 || n > 2_000_000) {
        bail!(
            "--points {:?}: 1 to 2,000,000 points per cloud",
            args.points
        );
    }
    if !((0.5..=600.0).contains(&args.seconds) && (1.0..=240.0).contains(&args.fps)) {
        bail!("--seconds must be 0.5 to 600 and --fps 1 to 240");
    }
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let rows = settings(!args.no_netns);
    let mut table: Vec<(Setting, usize, Result<Measured, String>)> = Vec::new();
    for &n in &args.points {
        for &s in &rows {
            let mut runs = Vec::new();
            let mut error = None;
            for r in 0..args.runs {
                eprintln!("{} at {n} points, run {}/{}", s.name(), r + 1, args.runs);
                match measure(s, n, args.seconds, args.fps) {
                    Ok(m) => runs.push(m),
                    Err(e) => {
                        error = Some(e.to_string());
                        break;
                    }
                }
            }
            let row = match error {
                Some(e) => Err(e),
                None => Ok(median_of(&runs)),
            };
            table.push((s, n, row));
        }
    }
    let baseline = |n: usize| {
        table.iter().find_map(|(s, m, r)| match (s, r) {
            (Setting::OneProcess, Ok(r)) if *m == n => Some(r.clone()),
            _ => None,
        })
    };
    let mut md = format!(
        "# The hop of a split rig: fused clouds from the fusion host's publish stage to the CGH host's decoded ring\n\n\
         Command: `holorig bench distributed --out {} --points {} --seconds {} --fps {} --runs {}`.\n\
         Synthetic fused clouds offered at {} per second for {} s per run; each figure is the median of {} runs. \
         Latency: from the handoff (the capture's origin stamped there) to the decoded cloud, on one clock; \
         \"added\" is the row's p99 less the one-process pipeline's p99 at the same size, in the same run. \
         Received counts whole clouds only; a torn frame would count as failed.\n\n\
         | setting | points | bytes per cloud | sent | received whole | clouds/s | replaced (newest wins) | failed | encode ms | decode ms | p50 ms | p99 ms | p99 added by the hop, ms |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        args.out.display(),
        args.points
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(","),
        args.seconds,
        args.fps,
        args.runs,
        args.fps,
        args.seconds,
        args.runs
    );
    let mut csv = String::from(
        "setting,points,bytes_per_cloud,sent,received,clouds_per_s,replaced,failed,encode_ms,decode_ms,p50_ms,p99_ms,p99_added_ms\n",
    );
    println!(
        "{:<44} {:>7} {:>10} {:>5} {:>8} {:>8} {:>8} {:>6} {:>6} {:>6} {:>8} {:>8} {:>9}",
        "setting",
        "points",
        "bytes",
        "sent",
        "received",
        "clouds/s",
        "replaced",
        "failed",
        "enc ms",
        "dec ms",
        "p50 ms",
        "p99 ms",
        "added ms"
    );
    for (s, n, r) in &table {
        match r {
            Ok(m) => {
                let added = baseline(*n).map_or(f64::NAN, |b| m.p99_ms - b.p99_ms);
                // One row's cells, each at the precision it is quoted to.
                let cells = [
                    m.bytes_per_cloud.to_string(),
                    m.sent.to_string(),
                    m.received.to_string(),
                    format!("{:.1}", m.clouds_per_s),
                    m.replaced.to_string(),
                    m.failed.to_string(),
                    format!("{:.2}", m.encode_ms),
                    format!("{:.2}", m.decode_ms),
                    format!("{:.2}", m.p50_ms),
                    format!("{:.2}", m.p99_ms),
                    format!("{added:.2}"),
                ];
                let widths = [10, 5, 8, 8, 8, 6, 6, 6, 8, 8, 9];
                let mut line = format!("{:<44} {n:>7}", s.name());
                for (c, w) in cells.iter().zip(widths) {
                    let _ = write!(line, " {c:>w$}");
                }
                println!("{line}");
                let _ = writeln!(md, "| {} | {n} | {} |", s.name(), cells.join(" | "));
                let _ = writeln!(csv, "\"{}\",{n},{}", s.name(), cells.join(","));
            }
            Err(e) => {
                println!("{:<44} {:>7} not run: {e}", s.name(), n);
                let _ = writeln!(
                    md,
                    "| {} | {n} | not run: {e} | | | | | | | | | | |",
                    s.name()
                );
            }
        }
    }
    // The headline: the chosen settings over loopback at 100k points (or the nearest size).
    let head_n = args
        .points
        .iter()
        .copied()
        .min_by_key(|&n| n.abs_diff(100_000))
        .unwrap_or(100_000);
    let find = |want: &dyn Fn(&Setting) -> bool| {
        table.iter().find_map(|(s, n, r)| match r {
            Ok(m) if *n == head_n && want(s) => Some(m.clone()),
            _ => None,
        })
    };
    let Some(head) = find(&|s| *s == Setting::Loopback(Tuning::default())) else {
        bail!("the loopback row did not run");
    };
    let base = baseline(head_n);
    let limited = find(&|s| matches!(s, Setting::Limited { loss_pct: 0, .. }));
    let socket = find(&|s| {
        *s == Setting::Loopback(Tuning {
            shared_memory: false,
            ..Tuning::default()
        })
    });
    let summary = serde_json::json!({
        "points": head_n,
        "fps_offered": args.fps,
        "clouds_per_s": head.clouds_per_s,
        "bytes_per_cloud": head.bytes_per_cloud,
        "hop_latency_p50_ms": head.p50_ms,
        "hop_latency_p99_ms": head.p99_ms,
        "one_process_p99_ms": base.as_ref().map(|b| b.p99_ms),
        "hop_added_p99_ms": base.as_ref().map(|b| head.p99_ms - b.p99_ms),
        "received": head.received,
        "sent": head.sent,
        "failed": head.failed,
        "socket_hop_latency_p99_ms": socket.as_ref().map(|m| m.p99_ms),
        "socket_clouds_per_s": socket.as_ref().map(|m| m.clouds_per_s),
        "tbf_1gbit_clouds_per_s": limited.as_ref().map(|m| m.clouds_per_s),
        "tbf_1gbit_hop_latency_p99_ms": limited.as_ref().map(|m| m.p99_ms),
        "runs": args.runs,
    });
    let _ = writeln!(
        md,
        "\nHeadline (summary.json): the chosen settings over loopback at {head_n} points: {:.1} clouds/s of {} offered, {} bytes a cloud, hop p99 {:.2} ms ({:.2} ms over the one-process handoff).",
        head.clouds_per_s,
        args.fps,
        head.bytes_per_cloud,
        head.p99_ms,
        base.as_ref().map_or(f64::NAN, |b| head.p99_ms - b.p99_ms)
    );
    crate::write_outputs(
        &args.out,
        &[
            ("distributed.md", md),
            ("distributed.csv", csv),
            ("summary.json", serde_json::to_string_pretty(&summary)?),
        ],
    )
}
