//! A rig split across processes on loopback (`[distribution]`): two and three `holorig run`
//! processes on the synthetic rig, each CGH host's holograms compared bit for bit with what
//! the one-process pipeline's viewer stage computes for the cloud that crossed (caught by a
//! probe subscribed to the same Zenoh key), and hosts killed with SIGKILL and started again.

use crate::common::{metric_sample, scrape_metrics, scratch};
use holorig_core::slm::SlmFrame;
use holorig_link::{Link, LinkConfig};
use holorig_pipeline::fuse::FusedCloud;
use holorig_pipeline::group::GroupingConfig;
use holorig_pipeline::viewer::HologramWorker;
use holorig_slm::raw::RawReader;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A port nothing listens on now (bound and released).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// One host of the test rig.
struct HostDef {
    name: &'static str,
    fusion: bool,
    port: u16,
    viewers: Vec<usize>,
    metrics: u16,
}

/// The loopback split most tests use, on free ports: the fusion host `fuse` computing
/// `fuse_viewers`, and `cgh-a` computing slots 1 and 2.
fn fuse_and_cgh_a(fuse_viewers: Vec<usize>) -> [HostDef; 2] {
    [
        HostDef {
            name: "fuse",
            fusion: true,
            port: free_port(),
            viewers: fuse_viewers,
            metrics: free_port(),
        },
        HostDef {
            name: "cgh-a",
            fusion: false,
            port: free_port(),
            viewers: vec![1, 2],
            metrics: free_port(),
        },
    ]
}

/// A small synthetic rig (four cameras, one looped frame, 64x64 holograms, three viewers, a
/// raw SLM stream per slot in `dir`) split over `hosts`.
fn rig_file(dir: &Path, rig: &str, hosts: &[HostDef]) -> PathBuf {
    let mut text = format!(
        "[source.sim]\nframes = 0\nloop_frames = 1\nazimuths_deg = [45.0, 225.0]\n\
         [fusion]\nbackground_frames = 0\npoint_budget = 3000\n\
         [hologram]\nwidth = 64\nheight = 64\nwavelengths_m = [520e-9]\n\
         [cgh]\nincremental = false\n\
         [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n\
         [[viewers]]\nposition_m = [0.0, 1.0, 1.0]\n\
         [[viewers]]\nposition_m = [-1.0, 0.0, 1.0]\n\
         [metrics]\nenabled = true\nstatus_line = false\n\
         [distribution]\nrig = \"{rig}\"\nlease_ms = 1000\n"
    );
    for h in hosts {
        text += &format!(
            "[[distribution.hosts]]\nname = \"{}\"\nfusion = {}\nendpoint = \"tcp/127.0.0.1:{}\"\n\
             viewers = {:?}\nmetrics_listen = \"127.0.0.1:{}\"\n",
            h.name, h.fusion, h.port, h.viewers, h.metrics
        );
    }
    for k in 0..3 {
        text += &format!("[[slms]]\noutput = \"raw\"\npath = \"v{k}.raw\"\n");
    }
    let path = dir.join("rig.toml");
    std::fs::write(&path, text).expect("write the rig file");
    path
}

/// `holorig run --host NAME` on `rig`, its output appended to `NAME.log` beside it.
fn spawn_host(rig: &Path, name: &str) -> Child {
    run_host(Command::new(env!("CARGO_BIN_EXE_holorig")), rig, name)
}

/// `holorig run --host NAME` on `rig` as `cmd` starts it (the binary, or a wrapper that runs
/// it), its output appended to `NAME.log` beside the rig file.
fn run_host(mut cmd: Command, rig: &Path, name: &str) -> Child {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(rig.with_file_name(format!("{name}.log")))
        .expect("log");
    cmd.args([
        "run",
        "--no-status",
        "--duration",
        "300",
        "--host",
        name,
        "--config",
    ])
    .arg(rig)
    .env_remove("NOTIFY_SOCKET")
    .env("HOLORIG_LOG", "info")
    .stdout(log.try_clone().expect("log"))
    .stderr(log)
    .spawn()
    .expect("start holorig run")
}

fn log_of(rig: &Path, name: &str) -> String {
    std::fs::read_to_string(rig.with_file_name(format!("{name}.log"))).unwrap_or_default()
}

/// A Zenoh peer of the rig that keeps every cloud frame that crosses, by sequence.
struct Probe {
    frames: Arc<Mutex<HashMap<u64, Vec<u8>>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Probe {
    fn start(rig: &str, fusion_port: u16) -> Self {
        let frames = Arc::new(Mutex::new(HashMap::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (f, s) = (Arc::clone(&frames), Arc::clone(&stop));
        let rig = rig.to_string();
        let thread = std::thread::spawn(move || {
            let link = Link::open(&LinkConfig {
                rig,
                host: "probe".into(),
                listen: vec![],
                connect: vec![format!("tcp/127.0.0.1:{fusion_port}")],
                lease: Duration::from_millis(1000),
            })
            .expect("probe link");
            let rx = link.cloud_receiver().expect("probe subscriber");
            while !s.load(Ordering::Acquire) {
                if let Some(frame) = rx.take_timeout(Duration::from_millis(20)) {
                    let frame = frame.bytes().into_owned();
                    let h = holorig_wire::header(&frame).expect("a whole frame");
                    f.lock().unwrap().insert(h.meta.sequence, frame);
                }
            }
        });
        Self {
            frames,
            stop,
            thread: Some(thread),
        }
    }

    fn frame(&self, sequence: u64) -> Option<Vec<u8>> {
        self.frames.lock().unwrap().get(&sequence).cloned()
    }

    /// How many of the frames in slot `k`'s raw stream in `dir` the probe caught the cloud of
    /// (it may join after the first ones).
    fn covered(&self, dir: &Path, k: usize) -> usize {
        let frames = self.frames.lock().unwrap();
        raw_frames(&dir.join(format!("v{k}.raw")))
            .iter()
            .filter(|f| frames.contains_key(&f.sequence))
            .count()
    }
}

impl Drop for Probe {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The whole records of a raw SLM stream (one being written may end mid-record).
fn raw_frames(path: &Path) -> Vec<SlmFrame> {
    let Ok(mut r) = RawReader::open(path) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut f = SlmFrame::default();
    while let Ok(true) = r.read_into(&mut f) {
        out.push(f.clone());
    }
    out
}

fn wait_for(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) -> Duration {
    let t0 = Instant::now();
    while !ok() {
        assert!(t0.elapsed() < limit, "{what}: not within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
    t0.elapsed()
}

/// Every frame slot `k`'s raw stream holds, against the one-process viewer stage's hologram of
/// the decoded cloud it came from: the frames compared (at least `least`).
fn assert_bit_identical(rig_path: &Path, probe: &Probe, k: usize, least: usize) -> usize {
    let rig = holorig_config::Rig::load(rig_path).expect("the rig file");
    let config = holorig_rig::pipeline_config(&rig, GroupingConfig::for_rig(Vec::new(), 30.0));
    let mut worker = HologramWorker::new(
        config.viewers[k].clone(),
        config.hologram.clone(),
        config.fusion.point_budget,
    )
    .expect("a CPU worker");
    let shown = raw_frames(&rig_path.with_file_name(format!("v{k}.raw")));
    let mut compared = 0;
    let mut reference = SlmFrame {
        width: 64,
        height: 64,
        planes: vec![vec![0; 64 * 64]],
        ..Default::default()
    };
    for f in &shown {
        let Some(bytes) = probe.frame(f.sequence) else {
            continue;
        };
        let mut cloud = FusedCloud::default();
        let h = holorig_wire::decode(&bytes, &mut cloud.cloud, &mut cloud.point_cameras)
            .expect("the probe's frame decodes");
        cloud.sequence = h.meta.sequence;
        // Each hologram is computed afresh (no kept field), so the worker's history is moot.
        worker.reset();
        worker
            .render(&cloud, k, &mut reference)
            .expect("the reference hologram");
        assert_eq!(f.viewer, k, "slot {k}'s stream holds viewer {}", f.viewer);
        assert!(
            f.planes == reference.planes,
            "slot {k}, capture set {}: the CGH host's hologram differs from the one-process pipeline's for the same cloud ({} of {} levels differ)",
            f.sequence,
            f.planes[0]
                .iter()
                .zip(&reference.planes[0])
                .filter(|(a, b)| a != b)
                .count(),
            f.planes[0].len()
        );
        compared += 1;
    }
    assert!(
        compared >= least,
        "slot {k}: {compared} of {} frames compared (the probe missed the others)",
        shown.len()
    );
    compared
}

fn kill9(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

fn sigterm(child: Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let out = child.wait_with_output().expect("wait");
    assert!(out.status.success(), "{:?}", out.status);
}

fn host_up(metrics_port: u16, host: &str) -> Option<f64> {
    let addr = format!("127.0.0.1:{metrics_port}");
    std::net::TcpStream::connect(&addr).ok()?;
    metric_sample(
        &scrape_metrics(&addr),
        &format!("holorig_host_up{{host=\"{host}\"}}"),
    )
}

#[test]
fn two_hosts_show_bit_for_bit_what_one_process_computes_for_the_cloud_that_crossed() {
    let dir = scratch("dist2");
    let hosts = fuse_and_cgh_a(vec![0]);
    let fport = hosts[0].port;
    let rig = rig_file(&dir, "dist2", &hosts);
    let check = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .args(["check-config"])
        .arg(&rig)
        .output()
        .expect("check-config");
    assert!(check.status.success(), "{check:?}");
    let probe = Probe::start("dist2", fport);
    let cgh = spawn_host(&rig, "cgh-a");
    let fusion = spawn_host(&rig, "fuse");
    let enough = || (1..3).all(|k| probe.covered(&dir, k) >= 4);
    wait_for(
        "four holograms per CGH viewer whose clouds the probe caught",
        Duration::from_secs(120),
        enough,
    );
    sigterm(fusion);
    sigterm(cgh);
    for k in 1..3 {
        assert_bit_identical(&rig, &probe, k, 4);
    }
    let flog = log_of(&rig, "fuse");
    assert!(flog.contains("link fuse:"), "{flog}");
    let alog = log_of(&rig, "cgh-a");
    assert!(alog.contains("receive"), "{alog}");
    // The CGH host opened no SLM of the fusion host's slot, and the fusion host none of its.
    assert!(raw_frames(&dir.join("v0.raw")).len() >= 4);
    drop(probe);
}

#[test]
fn three_hosts_survive_a_killed_cgh_host_and_a_killed_fusion_host() {
    let dir = scratch("dist3");
    let (fport, aport, bport) = (free_port(), free_port(), free_port());
    let (fm, am) = (free_port(), free_port());
    let rig = rig_file(
        &dir,
        "dist3",
        &[
            HostDef {
                name: "fuse",
                fusion: true,
                port: fport,
                viewers: vec![0],
                metrics: fm,
            },
            HostDef {
                name: "cgh-a",
                fusion: false,
                port: aport,
                viewers: vec![1],
                metrics: am,
            },
            HostDef {
                name: "cgh-b",
                fusion: false,
                port: bport,
                viewers: vec![2],
                metrics: free_port(),
            },
        ],
    );
    let probe = Probe::start("dist3", fport);
    let mut fusion = spawn_host(&rig, "fuse");
    let a = spawn_host(&rig, "cgh-a");
    let mut b = spawn_host(&rig, "cgh-b");
    let frames = |k: usize| raw_frames(&dir.join(format!("v{k}.raw"))).len();
    wait_for(
        "holograms on both CGH hosts",
        Duration::from_secs(120),
        || probe.covered(&dir, 1) >= 2 && probe.covered(&dir, 2) >= 2,
    );
    assert_bit_identical(&rig, &probe, 1, 2);
    assert_bit_identical(&rig, &probe, 2, 2);

    // A CGH host killed: the fusion host reports it within the lease, the other goes on.
    wait_for(
        "the fusion host sees cgh-b",
        Duration::from_secs(10),
        || host_up(fm, "cgh-b") == Some(1.0),
    );
    kill9(&mut b);
    let seen = wait_for("cgh-b reported lost", Duration::from_secs(10), || {
        host_up(fm, "cgh-b") == Some(0.0)
    });
    assert!(
        seen <= Duration::from_secs(2),
        "cgh-b's loss seen after {seen:?}"
    );
    let before = frames(1);
    wait_for("cgh-a goes on", Duration::from_secs(30), || {
        frames(1) > before + 2
    });

    // It comes back without a restart of the others.
    let b = spawn_host(&rig, "cgh-b");
    wait_for("cgh-b back", Duration::from_secs(60), || frames(2) >= 2);
    wait_for(
        "the fusion host sees cgh-b back",
        Duration::from_secs(10),
        || host_up(fm, "cgh-b") == Some(1.0),
    );

    // The fusion host killed: the CGH hosts keep their last hologram and report it.
    kill9(&mut fusion);
    let seen = wait_for(
        "the fusion host reported lost",
        Duration::from_secs(10),
        || host_up(am, "fuse") == Some(0.0),
    );
    assert!(
        seen <= Duration::from_secs(2),
        "the fusion host's loss seen after {seen:?}"
    );
    let held = frames(1);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(frames(1), held, "no new hologram without the fusion host");
    // Started again, it feeds the CGH hosts, which reconnect by themselves.
    let fusion = spawn_host(&rig, "fuse");
    wait_for("cgh-a resumes", Duration::from_secs(120), || {
        frames(1) > held + 2
    });
    // Its holograms may come before its token reaches cgh-a's metrics (sampled every 200 ms).
    wait_for(
        "cgh-a sees the fusion host back",
        Duration::from_secs(10),
        || host_up(am, "fuse") == Some(1.0),
    );
    sigterm(fusion);
    sigterm(a);
    sigterm(b);
    let flog = log_of(&rig, "fuse");
    assert!(flog.contains("host cgh-b lost"), "{flog}");
    let alog = log_of(&rig, "cgh-a");
    assert!(alog.contains("host fuse lost"), "{alog}");
    assert!(alog.contains("host fuse is back"), "{alog}");
    drop(probe);
}

/// Two network namespaces joined by a veth pair, made for one test and removed after it.
struct Netns {
    fusion: String,
    cgh: String,
    /// The veth end in the fusion host's namespace.
    veth_f: String,
    /// The two ends' addresses.
    ip_f: String,
    ip_c: String,
}

fn sh(what: &str, args: &[&str]) {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .unwrap_or_else(|e| panic!("{what}: {} cannot run: {e}", args[0]));
    assert!(
        out.status.success(),
        "{what}: `{}` failed (this test needs root, network namespaces, iproute2 and nftables): {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Netns {
    /// Namespaces and a veth pair between them, the cloud's direction rate-limited to
    /// `rate` (tc tbf, both ends) with `loss_pct` percent of the packets into the CGH host's
    /// namespace dropped at random (nftables).
    fn new(rate: &str, loss_pct: u32) -> Self {
        let id = std::process::id();
        let net = 20 + id % 200;
        let n = Self {
            fusion: format!("hrf-{id}"),
            cgh: format!("hrc-{id}"),
            veth_f: format!("vf{id}"),
            ip_f: format!("10.77.{net}.1"),
            ip_c: format!("10.77.{net}.2"),
        };
        let veth_c = format!("vc{id}");
        sh("namespace", &["ip", "netns", "add", &n.fusion]);
        sh("namespace", &["ip", "netns", "add", &n.cgh]);
        sh(
            "veth pair",
            &[
                "ip", "link", "add", &n.veth_f, "netns", &n.fusion, "type", "veth", "peer", "name",
                &veth_c, "netns", &n.cgh,
            ],
        );
        for (ns, dev, ip) in [(&n.fusion, &n.veth_f, &n.ip_f), (&n.cgh, &veth_c, &n.ip_c)] {
            let cidr = format!("{ip}/24");
            sh(
                "address",
                &["ip", "-n", ns, "addr", "add", &cidr, "dev", dev],
            );
            sh("link up", &["ip", "-n", ns, "link", "set", dev, "up"]);
            sh("loopback up", &["ip", "-n", ns, "link", "set", "lo", "up"]);
            sh(
                "rate limit",
                &[
                    "ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "tbf",
                    "rate", rate, "burst", "1mb", "latency", "50ms",
                ],
            );
        }
        let nft = |args: &[&str]| {
            let mut all = vec!["ip", "netns", "exec", &n.cgh, "nft"];
            all.extend_from_slice(args);
            sh("random loss", &all);
        };
        nft(&["add", "table", "inet", "holorig_loss"]);
        nft(&[
            "add",
            "chain",
            "inet",
            "holorig_loss",
            "input",
            "{",
            "type",
            "filter",
            "hook",
            "input",
            "priority",
            "0",
            ";",
            "}",
        ]);
        let lt = loss_pct.to_string();
        nft(&[
            "add",
            "rule",
            "inet",
            "holorig_loss",
            "input",
            "iifname",
            &veth_c,
            "numgen",
            "random",
            "mod",
            "100",
            "<",
            &lt,
            "drop",
        ]);
        n
    }

    /// `holorig run --host NAME` inside namespace `ns`, its output appended to `NAME.log`.
    fn spawn(&self, ns: &str, rig: &Path, name: &str) -> Child {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", ns, env!("CARGO_BIN_EXE_holorig")]);
        run_host(cmd, rig, name)
    }

    /// The fusion host's end of the pair up or down (the cable pulled and put back).
    fn link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        sh(
            "link state",
            &["ip", "-n", &self.fusion, "link", "set", &self.veth_f, state],
        );
    }

    /// The sample `series` of the metrics at `addr`, scraped from inside namespace `ns` (a
    /// thread moved there: a socket belongs to its creating thread's namespace).
    fn metric(&self, ns: &str, addr: &str, series: &str) -> Option<f64> {
        let (ns, addr, series) = (ns.to_string(), addr.to_string(), series.to_string());
        std::thread::spawn(move || {
            let f = std::fs::File::open(format!("/var/run/netns/{ns}")).expect("netns file");
            use std::os::fd::AsRawFd;
            // SAFETY: setns on this thread only, with a namespace file we hold open.
            let r = unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) };
            assert_eq!(r, 0, "setns into {ns}: {}", std::io::Error::last_os_error());
            std::net::TcpStream::connect(&addr).ok()?;
            metric_sample(&scrape_metrics(&addr), &series)
        })
        .join()
        .expect("scrape thread")
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        // Removing a namespace removes its veth end and the pair with it.
        for ns in [&self.fusion, &self.cgh] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

#[test]
fn over_a_veth_pair_with_a_rate_limit_loss_and_a_pulled_cable_the_hosts_reconnect() {
    let dir = scratch("distns");
    let net = Netns::new("1gbit", 2);
    let mut text = std::fs::read_to_string(rig_file(
        &dir,
        "distns",
        &[
            HostDef {
                name: "fuse",
                fusion: true,
                port: 7447,
                viewers: vec![0],
                metrics: 9187,
            },
            HostDef {
                name: "cgh",
                fusion: false,
                port: 7447,
                viewers: vec![1, 2],
                metrics: 9188,
            },
        ],
    ))
    .expect("rig file");
    // Each host at its namespace's address (the helper writes loopback ones).
    text = text.replacen("tcp/127.0.0.1:7447", &format!("tcp/{}:7447", net.ip_f), 1);
    text = text.replacen("tcp/127.0.0.1:7447", &format!("tcp/{}:7447", net.ip_c), 1);
    text = text.replace("127.0.0.1:9187", &format!("{}:9187", net.ip_f));
    text = text.replace("127.0.0.1:9188", &format!("{}:9188", net.ip_c));
    // The frames through the veth pair and its limits, not a shared segment of this machine.
    text = text.replace(
        "lease_ms = 1000\n",
        "lease_ms = 1000\nshared_memory = false\n",
    );
    assert!(text.contains("shared_memory = false"));
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, text).expect("rig file");
    let (fm, cm) = (format!("{}:9187", net.ip_f), format!("{}:9188", net.ip_c));
    let fusion = net.spawn(&net.fusion, &rig, "fuse");
    let cgh = net.spawn(&net.cgh, &rig, "cgh");
    let frames = |k: usize| raw_frames(&dir.join(format!("v{k}.raw"))).len();
    wait_for(
        "holograms across the pair",
        Duration::from_secs(120),
        || frames(1) >= 4 && frames(2) >= 4,
    );
    let cgh_sees = |series: &str| net.metric(&net.cgh, &cm, series);
    let fusion_sees = |series: &str| net.metric(&net.fusion, &fm, series);
    wait_for(
        "the CGH host sees the fusion host",
        Duration::from_secs(10),
        || cgh_sees("holorig_host_up{host=\"fuse\"}") == Some(1.0),
    );

    // The cable pulled for three seconds: both sides report the other lost, and find each
    // other again by themselves once it is back.
    net.link(false);
    let pulled = Instant::now();
    let lost = wait_for(
        "the CGH host reports the loss",
        Duration::from_secs(10),
        || cgh_sees("holorig_host_up{host=\"fuse\"}") == Some(0.0),
    );
    wait_for(
        "the fusion host reports the loss",
        Duration::from_secs(10),
        || fusion_sees("holorig_host_up{host=\"cgh\"}") == Some(0.0),
    );
    let both = pulled.elapsed();
    // Within the 1 s lease and a sampling period or two on each side.
    assert!(
        lost <= Duration::from_millis(2500) && both <= Duration::from_millis(2500),
        "loss seen after {lost:?} (CGH host), {both:?} (both)"
    );
    std::thread::sleep(Duration::from_secs(3).saturating_sub(pulled.elapsed()));
    let held = frames(1);
    net.link(true);
    wait_for("the hosts reconnect", Duration::from_secs(60), || {
        cgh_sees("holorig_host_up{host=\"fuse\"}") == Some(1.0)
    });
    wait_for("holograms again", Duration::from_secs(60), || {
        frames(1) > held + 3
    });
    // Nothing torn: every frame that reached the CGH host decoded.
    assert_eq!(
        cgh_sees("holorig_link_failed_total{host=\"cgh\"}"),
        Some(0.0),
        "a cloud frame arrived torn"
    );
    // The metrics are sampled every 200 ms: they may lag the streams on disk a little.
    wait_for("clouds counted", Duration::from_secs(10), || {
        cgh_sees("holorig_link_clouds_total{host=\"cgh\"}").unwrap_or(0.0) >= 8.0
    });
    sigterm(cgh);
    sigterm(fusion);
    drop(net);
}

#[test]
fn a_split_rig_needs_its_host_named_and_one_process_refuses_a_host() {
    let dir = scratch("disthost");
    let rig = rig_file(&dir, "disthost", &fuse_and_cgh_a(vec![]));
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_holorig"))
            .args(["run", "--no-status", "--duration", "0.2"])
            .args(args)
            .output()
            .expect("holorig run");
        assert!(!out.status.success(), "{args:?} must be refused");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let path = rig.display().to_string();
    let e = run(&["--config", &path]);
    assert!(e.contains("--host NAME (fuse, cgh-a)"), "{e}");
    let e = run(&["--config", &path, "--host", "cgh-z"]);
    assert!(
        e.contains(&format!("{path}:"))
            && e.contains(
                "distribution.hosts: --host cgh-z: no host of that name; the hosts are fuse, cgh-a"
            ),
        "{e}"
    );
    // Without [distribution], --host is refused: one process opens no network session.
    let e = run(&["--host", "fuse"]);
    assert!(e.contains("has no [distribution] section"), "{e}");
}

#[test]
fn a_hologram_crosses_to_the_host_its_slm_hangs_off_and_that_slm_is_told_when_its_host_goes() {
    let dir = scratch("distslm");
    let hosts = fuse_and_cgh_a(vec![0]);
    let (fport, fm) = (hosts[0].port, hosts[0].metrics);
    let rig = rig_file(&dir, "distslm", &hosts);
    // Slot 2 is computed on cgh-a, its SLM hangs off the fusion host.
    let text = std::fs::read_to_string(&rig).expect("rig file");
    let text = text.replace(
        "path = \"v2.raw\"\n",
        "path = \"v2.raw\"\nhost = \"fuse\"\n",
    );
    std::fs::write(&rig, text).expect("rig file");
    let probe = Probe::start("distslm", fport);
    let mut cgh = spawn_host(&rig, "cgh-a");
    let fusion = spawn_host(&rig, "fuse");
    wait_for(
        "holograms of slot 2 on the fusion host's SLM",
        Duration::from_secs(120),
        || probe.covered(&dir, 2) >= 3,
    );
    assert_bit_identical(&rig, &probe, 2, 3);
    let relayed = "holorig_link_holograms_relayed_total{host=\"fuse\"}";
    let addr = format!("127.0.0.1:{fm}");
    wait_for("the relay counted", Duration::from_secs(10), || {
        metric_sample(&scrape_metrics(&addr), relayed).unwrap_or(0.0) >= 3.0
    });
    kill9(&mut cgh);
    wait_for("the SLM told", Duration::from_secs(10), || {
        log_of(&rig, "fuse").contains("viewer slot 2: its holograms' host cgh-a is gone")
    });
    let held = raw_frames(&dir.join("v2.raw")).len();
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        raw_frames(&dir.join("v2.raw")).len(),
        held,
        "it keeps the last one"
    );
    sigterm(fusion);
    drop(probe);
}
