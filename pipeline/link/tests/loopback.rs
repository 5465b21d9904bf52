//! Two hosts of a rig in one process over loopback TCP: cloud frames cross whole, bit for bit
//! and newest-wins; each host sees the other's stages, and a host that goes away is seen gone
//! within the lease.

use glam::Vec3;
use holorig_core::cloud::PointCloud;
use holorig_link::{Link, LinkConfig, Tuning};
use holorig_wire::{FrameMeta, decode, encode};
use std::time::{Duration, Instant};

/// A port nothing listens on now (bound and released).
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr").port()
}

fn pair(rig: &str, lease_ms: u64) -> (Link, Link) {
    pair_with(rig, lease_ms, Tuning::default())
}

fn pair_with(rig: &str, lease_ms: u64, tuning: Tuning) -> (Link, Link) {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cfg = |host: &str, listen: Vec<String>, connect: Vec<String>| LinkConfig {
        rig: rig.into(),
        host: host.into(),
        listen,
        connect,
        lease: Duration::from_millis(lease_ms),
    };
    let a = Link::open_with(&cfg("fusion-host", vec![endpoint.clone()], vec![]), tuning)
        .expect("open a");
    let b = Link::open_with(&cfg("cgh-host", vec![], vec![endpoint]), tuning).expect("open b");
    (a, b)
}

/// A cloud stream between two sessions with `tuning`, once the fusion host sees the CGH host's
/// stage and the route has had a moment: the links (kept open), the sender, the receiver and
/// the CGH host's token.
fn stream(
    rig: &str,
    tuning: Tuning,
) -> (
    (Link, Link),
    holorig_link::CloudSender,
    holorig_link::NewestReceiver,
    holorig_link::Presence,
) {
    let (a, b) = pair_with(rig, 1000, tuning);
    let tx = a.cloud_sender().unwrap();
    let rx = b.cloud_receiver().unwrap();
    let watch = a.watch().unwrap();
    let p = b.announce("cgh-0").unwrap();
    assert!(watch.wait_until(Duration::from_secs(10), |l| l.contains("cgh-host/cgh-0")));
    std::thread::sleep(Duration::from_millis(300));
    ((a, b), tx, rx, p)
}

/// A 100k-point cloud frame of capture set `sequence`.
fn frame(sequence: u64) -> Vec<u8> {
    let n = 100_000;
    let mut c = PointCloud::with_capacity(n);
    for i in 0..n {
        let t = (i as f32 + sequence as f32 * 0.37) * 1e-3;
        c.positions
            .push(Vec3::new(t.sin(), t.cos(), 0.5 + 0.1 * t.sin()));
        c.normals.push(Vec3::new(t.cos(), -t.sin(), 0.0));
        c.colors.push([(i % 251) as u8, sequence as u8, 9]);
    }
    let cams: Vec<u8> = (0..n).map(|i| (i % 8) as u8).collect();
    let meta = FrameMeta {
        sequence,
        time_us: sequence as i64 * 33_333,
        cameras: 8,
        voxel_m: 0.003,
        origin_unix_us: 1_700_000_000_000_000,
    };
    let mut out = Vec::new();
    encode(&meta, &c, &cams, &mut out).expect("encode");
    out
}

#[test]
fn cloud_frames_cross_whole_bit_for_bit_and_in_order() {
    let (a, b) = pair("loop1", 1000);
    let tx = a.cloud_sender().unwrap();
    let rx = b.cloud_receiver().unwrap();
    let (watch_a, watch_b) = (a.watch().unwrap(), b.watch().unwrap());
    let (_pa, _pb) = (a.announce("fusion").unwrap(), b.announce("cgh-0").unwrap());
    let both = |l: &std::collections::BTreeSet<String>| {
        l.contains("fusion-host/fusion") && l.contains("cgh-host/cgh-0")
    };
    assert!(
        watch_a.wait_until(Duration::from_secs(10), both)
            && watch_b.wait_until(Duration::from_secs(10), both),
        "each host sees both: {:?} {:?}",
        watch_a.live(),
        watch_b.live()
    );
    // The subscriber is declared; give the route a moment, then 30 frames at 30 a second.
    std::thread::sleep(Duration::from_millis(300));
    let frames: Vec<Vec<u8>> = (1..=30).map(frame).collect();
    assert_eq!(frames[0].len(), holorig_wire::HEADER_BYTES + 14 * 100_000);
    let (mut cloud, mut cams) = (PointCloud::default(), Vec::new());
    let mut got = Vec::new();
    let t0 = Instant::now();
    for (i, f) in frames.iter().enumerate() {
        tx.send(f.clone());
        std::thread::sleep(Duration::from_millis(33));
        while let Some(r) = rx.take() {
            let r = r.bytes();
            let h = decode(&r, &mut cloud, &mut cams).expect("every frame arrives whole");
            assert_eq!(
                &r[..],
                &frames[h.meta.sequence as usize - 1][..],
                "frame {i}: bit for bit"
            );
            got.push(h.meta.sequence);
        }
    }
    while let Some(r) = rx.take_timeout(Duration::from_secs(2)) {
        let r = r.bytes();
        let h = decode(&r, &mut cloud, &mut cams).expect("whole");
        assert_eq!(&r[..], &frames[h.meta.sequence as usize - 1][..]);
        got.push(h.meta.sequence);
        if h.meta.sequence == 30 {
            break;
        }
    }
    let elapsed = t0.elapsed();
    assert!(got.windows(2).all(|w| w[0] < w[1]), "in order: {got:?}");
    assert_eq!(got.last(), Some(&30), "the newest arrives: {got:?}");
    let (s, r) = (tx.stats(), rx.stats());
    // Every frame was sent or replaced by a newer one; every one sent arrived (reliable), and
    // the receiver saw or replaced each.
    assert_eq!(s.frames + s.replaced, 30, "{s:?}");
    assert_eq!(s.failed, 0);
    assert_eq!(r.frames, s.frames, "{r:?} {s:?}");
    assert_eq!(
        got.len() as u64 + r.replaced,
        r.frames,
        "{r:?} in {elapsed:?}"
    );
    // How many of the 30 keep up is the link's rate, a benchmark's business: a loaded machine
    // replaces some, whole.
}

#[test]
fn a_stage_that_does_not_take_gets_the_newest_frame() {
    let (_links, tx, rx, _p) = stream("loop2", Tuning::default());
    for q in 1..=8 {
        tx.send(frame(q));
        std::thread::sleep(Duration::from_millis(40));
    }
    // Until the sender has sent or replaced all eight and the receiver has every one sent.
    let t0 = Instant::now();
    let settled = || {
        let (s, r) = (tx.stats(), rx.stats());
        s.frames + s.replaced == 8 && r.frames == s.frames
    };
    while !settled() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(settled(), "{:?} {:?}", tx.stats(), rx.stats());
    let newest = rx.take().expect("a frame");
    let (mut c, mut k) = (PointCloud::default(), Vec::new());
    assert_eq!(
        decode(&newest.bytes(), &mut c, &mut k)
            .unwrap()
            .meta
            .sequence,
        8
    );
    assert!(rx.take().is_none(), "taken once");
    let r = rx.stats();
    assert_eq!(
        r.replaced + 1,
        r.frames,
        "the older ones were dropped whole: {r:?}"
    );
}

#[test]
fn a_host_that_goes_away_is_seen_gone_within_the_lease() {
    let (a, b) = pair("loop3", 500);
    let watch = b.watch().unwrap();
    let presence = a.announce("fusion").unwrap();
    assert!(watch.wait_until(Duration::from_secs(10), |l| {
        l.contains("fusion-host/fusion")
    }));
    // A withdrawn stage.
    drop(presence);
    assert!(watch.wait_until(Duration::from_secs(2), |l| l.is_empty()));
    assert_eq!(watch.lost(), 1);
    // A host that vanishes: its session closed without withdrawing anything.
    let _again = a.announce("fusion").unwrap();
    assert!(watch.wait_until(Duration::from_secs(10), |l| {
        l.contains("fusion-host/fusion")
    }));
    let t0 = Instant::now();
    drop(a);
    assert!(
        watch.wait_until(Duration::from_secs(2), |l| l.is_empty()),
        "still live after {:?}: {:?}",
        t0.elapsed(),
        watch.live()
    );
    assert_eq!(watch.lost(), 2);
}

#[test]
fn bad_names_and_endpoints_are_refused_by_name() {
    let cfg = LinkConfig {
        rig: "rig 1".into(),
        host: "a".into(),
        listen: vec![],
        connect: vec![],
        lease: Duration::from_secs(1),
    };
    let e = Link::open(&cfg).err().expect("refused");
    assert_eq!(
        e.to_string(),
        "rig \"rig 1\": use letters, digits, '-' and '_' only"
    );
    let e = Link::open(&LinkConfig {
        rig: "r".into(),
        listen: vec!["nonsense".into()],
        ..cfg.clone()
    })
    .err()
    .expect("refused");
    assert!(e.to_string().starts_with("zenoh "), "{e}");
    let e = Link::open(&LinkConfig {
        rig: "r".into(),
        lease: Duration::from_millis(5),
        ..cfg
    })
    .err()
    .expect("refused");
    assert!(e.to_string().contains("link lease"), "{e}");
}

/// The child side of [`a_killed_host_is_seen_gone_within_the_lease`]: run by the test binary
/// itself with `HOLORIG_LINK_CHILD` set to the endpoint to dial; announces a stage and waits to
/// be killed.
fn child_host(endpoint: &str) -> ! {
    let link = Link::open(&LinkConfig {
        rig: "loop4".into(),
        host: "doomed".into(),
        listen: vec![],
        connect: vec![endpoint.into()],
        lease: Duration::from_millis(500),
    })
    .expect("child link");
    let _p = link.announce("cgh-0").expect("child token");
    println!("announced");
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

#[test]
fn a_killed_host_is_seen_gone_within_the_lease() {
    if let Ok(endpoint) = std::env::var("HOLORIG_LINK_CHILD") {
        child_host(&endpoint);
    }
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let link = Link::open(&LinkConfig {
        rig: "loop4".into(),
        host: "fusion-host".into(),
        listen: vec![endpoint.clone()],
        connect: vec![],
        lease: Duration::from_millis(500),
    })
    .expect("open");
    let watch = link.watch().unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().expect("test binary"))
        .args([
            "--exact",
            "a_killed_host_is_seen_gone_within_the_lease",
            "--nocapture",
        ])
        .env("HOLORIG_LINK_CHILD", &endpoint)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("spawn the child host");
    let up = watch.wait_until(Duration::from_secs(20), |l| l.contains("doomed/cgh-0"));
    if !up {
        let _ = child.kill();
        panic!("the child host never appeared: {:?}", watch.live());
    }
    // SIGKILL: nothing is withdrawn; the host is gone when its link is.
    let t0 = Instant::now();
    child.kill().expect("kill -9");
    let _ = child.wait();
    assert!(
        watch.wait_until(Duration::from_secs(2), |l| !l.contains("doomed/cgh-0")),
        "the killed host is still live after {:?}",
        t0.elapsed()
    );
    assert_eq!(watch.lost(), 1);
}

/// Two sessions on one machine: with shared memory on (the default) large frames come through
/// a shared segment once Zenoh has made its pool (on the first), with it off through the
/// socket; bit for bit either way.
#[test]
fn large_frames_on_one_machine_come_through_shared_memory_unless_it_is_off() {
    for shm in [true, false] {
        let rig = if shm { "loopshm" } else { "loopsock" };
        let tuning = Tuning {
            shared_memory: shm,
            ..Tuning::default()
        };
        let (_links, tx, rx, _p) = stream(rig, tuning);
        let mut via = Vec::new();
        let t0 = Instant::now();
        while via.len() < 5 && t0.elapsed() < Duration::from_secs(20) {
            let sent = frame(via.len() as u64 + 1);
            tx.send(sent.clone());
            if let Some(got) = rx.take_timeout(Duration::from_millis(500)) {
                assert_eq!(
                    &got.bytes()[..],
                    &sent[..],
                    "shared memory {shm}: bit for bit"
                );
                via.push(got.in_shared_memory());
            }
        }
        assert_eq!(via.len(), 5, "shared memory {shm}: {via:?}");
        // The first may cross the socket while Zenoh makes its pool.
        assert!(
            via[1..].iter().all(|&v| v == shm),
            "shared memory {shm}: {via:?}"
        );
    }
}
