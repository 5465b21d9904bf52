//! Live viewer positions for `holorig run`: a viewer whose `[[viewers]]` entry has
//! `live = "udp://IP:PORT"` or `live = "unix:PATH"` is moved by a head tracker. Viewer K of
//! `[[viewers]]` is the pipeline's viewer slot K; each feed has its own thread, which applies
//! every good message at once (latest wins, no smoothing).
//!
//! # Messages
//!
//! One message is one UDP datagram, or one line on the Unix stream: three numbers or a JSON
//! object, plain or authenticated with the feed's key (`live_key`); the format is
//! [`holorig_wire::feed`]'s.
//!
//! A message that is not one of these, or whose position is not a viewer's (finite, within
//! 100 m), or whose sequence number does not grow, or (with a key) whose MAC is missing or wrong,
//! is dropped and counted as rejected, with a warning in the log
//! (at most one a second per feed, naming the feed and what was wrong, with the count of the
//! ones not logged since); it never moves the viewer nor stops the feed. A viewer whose feed
//! goes silent stays where it was.
//!
//! # Endpoints
//!
//! * `udp://IP:PORT`: holorig binds the address (port 0 picks a free one, logged). On a
//!   loopback address it takes plain datagrams (or authenticated ones, with a key); on any other
//!   address it needs the feed's key and takes only authenticated datagrams: a feed without
//!   one is refused at start, as `check-config` refuses it.
//! * `unix:PATH`: holorig listens on a stream socket at PATH (relative to the rig file's
//!   directory; mode 0600, this user's only) and a tracker connects to it. A live socket there (another server listening)
//!   is refused, a stale one replaced, and the socket file is removed at exit. One tracker at a
//!   time: a new connection replaces the one before (and its sequence numbers start afresh).
//!
//! # Removed viewers
//!
//! A viewer removed through the control endpoint (its slot idle) ignores its feed: messages are
//! counted as ignored, logged once, until a viewer is added into that slot again, which the
//! feed then moves.
//!
//! The figures per feed (applied, rejected, ignored, age of the last applied update) are in
//! [`ViewerFeeds::figures`], the metrics and the end-of-run report.

use crate::control::{SocketFile, ViewerControl};
use crate::{Context, Result};
use holorig_config::rig::LiveSource;
use holorig_pipeline::ViewerError;
use std::io::{ErrorKind, Read};
use std::net::UdpSocket;
use std::os::unix::net::{UnixListener, UnixStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use holorig_wire::feed::Order;
pub use holorig_wire::feed::{FeedKey, MAX_MESSAGE_BYTES, RESTART_AFTER, Rejected, Update, parse};

/// Shortest time between two warnings of one feed.
const WARN_EVERY: Duration = Duration::from_secs(1);
/// How often a waiting feed thread looks at its stop flag (and a Unix feed for a new tracker).
const POLL: Duration = Duration::from_millis(50);

/// One feed's figures, for the metrics and the report.
#[derive(Clone, Debug, PartialEq)]
pub struct FeedFigures {
    /// The viewer (= slot) it moves.
    pub viewer: usize,
    /// Where it listens (`udp://IP:PORT` with the port bound, or `unix:PATH`).
    pub source: String,
    /// Updates that moved the viewer.
    pub applied: u64,
    /// Messages dropped as bad (malformed, out of range, late or replayed, unauthenticated).
    pub rejected: u64,
    /// Good messages for a removed viewer (an idle slot).
    pub ignored: u64,
    /// Seconds since the last update applied; `None` before the first.
    pub last_update_age_s: Option<f64>,
}

/// What a feed thread and the handle share.
struct Feed {
    viewer: usize,
    source: String,
    applied: AtomicU64,
    rejected: AtomicU64,
    ignored: AtomicU64,
    /// Nanoseconds from `epoch` to the last update applied, plus one; 0 before the first.
    last_applied_ns: AtomicU64,
    epoch: Instant,
}

impl Feed {
    fn figures(&self) -> FeedFigures {
        let ns = self.last_applied_ns.load(Ordering::Relaxed);
        FeedFigures {
            viewer: self.viewer,
            source: self.source.clone(),
            applied: self.applied.load(Ordering::Relaxed),
            rejected: self.rejected.load(Ordering::Relaxed),
            ignored: self.ignored.load(Ordering::Relaxed),
            last_update_age_s: (ns > 0).then(|| {
                let at = self.epoch + Duration::from_nanos(ns - 1);
                at.elapsed().as_secs_f64()
            }),
        }
    }
}

/// A feed thread's side: parses, checks the order, moves the viewer, counts and logs.
struct Applier {
    feed: Arc<Feed>,
    slots: Arc<dyn ViewerControl>,
    order: Order,
    /// The feed's key: only authenticated messages are taken.
    key: Option<FeedKey>,
    /// The last warning and the warnings not logged since.
    warned: Option<Instant>,
    unlogged: u64,
    /// The slot was idle at the last message (logged once).
    idle: bool,
}

impl Applier {
    fn new(feed: Arc<Feed>, slots: Arc<dyn ViewerControl>, key: Option<FeedKey>) -> Self {
        Self {
            feed,
            slots,
            order: if key.is_some() {
                Order::strict()
            } else {
                Order::plain()
            },
            key,
            warned: None,
            unlogged: 0,
            idle: false,
        }
    }

    /// A warning about this feed, at most one per [`WARN_EVERY`].
    fn warn(&mut self, now: Instant, what: impl std::fmt::Display) {
        if self
            .warned
            .is_some_and(|t| now.saturating_duration_since(t) < WARN_EVERY)
        {
            self.unlogged += 1;
            return;
        }
        let more = match std::mem::take(&mut self.unlogged) {
            0 => String::new(),
            n => format!(" ({n} more not logged since the last warning)"),
        };
        tracing::warn!(
            viewer = self.feed.viewer,
            "viewer feed {} ({}): {what}{more}",
            self.feed.viewer,
            self.feed.source
        );
        self.warned = Some(now);
    }

    fn reject(&mut self, now: Instant, why: &Rejected) {
        self.feed.rejected.fetch_add(1, Ordering::Relaxed);
        self.warn(now, format_args!("message dropped: {why}"));
    }

    /// One message received at `now`.
    fn handle(&mut self, msg: &[u8], now: Instant) {
        let parsed = match &self.key {
            Some(k) => k.parse(msg),
            None => parse(msg),
        };
        let update = match parsed.and_then(|u| self.order.take(u.seq, now).map(|()| u)) {
            Ok(u) => u,
            Err(why) => return self.reject(now, &why),
        };
        let k = self.feed.viewer;
        match self.slots.set_position(k, update.position_m) {
            Ok(()) => {
                let ns = now.saturating_duration_since(self.feed.epoch).as_nanos();
                let ns = u64::try_from(ns).unwrap_or(u64::MAX - 1) + 1;
                self.feed.last_applied_ns.store(ns, Ordering::Relaxed);
                self.feed.applied.fetch_add(1, Ordering::Relaxed);
                if std::mem::take(&mut self.idle) {
                    tracing::info!(
                        "viewer feed {k}: slot {k} has a viewer again; the feed moves it"
                    );
                }
            }
            Err(ViewerError::Idle { .. }) => {
                self.feed.ignored.fetch_add(1, Ordering::Relaxed);
                if !std::mem::replace(&mut self.idle, true) {
                    tracing::info!(
                        "viewer feed {k}: viewer {k} was removed; its feed is ignored until a viewer is added into slot {k}"
                    );
                }
            }
            Err(e) => {
                self.feed.rejected.fetch_add(1, Ordering::Relaxed);
                self.warn(now, format_args!("not applied: {e}"));
            }
        }
    }
}

/// The running feeds: their threads stop (and Unix socket files go) when dropped.
pub struct ViewerFeeds {
    slots: Arc<dyn ViewerControl>,
    feeds: Vec<Arc<Feed>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    /// Dropped after the threads have stopped.
    sockets: Vec<SocketFile>,
}

impl ViewerFeeds {
    /// No feeds yet; [`ViewerFeeds::add`] starts them, moving viewers through `slots`.
    pub fn new(slots: Arc<dyn ViewerControl>) -> Self {
        Self {
            slots,
            feeds: Vec::new(),
            stop: Arc::new(AtomicBool::new(false)),
            threads: Vec::new(),
            sockets: Vec::new(),
        }
    }

    /// Start a feed moving viewer (slot) `viewer` from `source`: binds the UDP address or
    /// listens on the Unix socket (see the module docs), taking only messages authenticated
    /// with `key` when given. A UDP feed beyond loopback without a key is refused. Returns
    /// where it listens, a port 0 resolved.
    pub fn add(
        &mut self,
        viewer: usize,
        source: &LiveSource,
        key: Option<FeedKey>,
    ) -> Result<String> {
        if let LiveSource::Udp(a) = source
            && !a.ip().is_loopback()
            && key.is_none()
        {
            crate::bail!(
                "viewer feed udp://{a} is not a loopback address: it needs live_key, and then takes authenticated datagrams only"
            );
        }
        let stop = Arc::clone(&self.stop);
        let feed = |source: String| {
            Arc::new(Feed {
                viewer,
                source,
                applied: AtomicU64::new(0),
                rejected: AtomicU64::new(0),
                ignored: AtomicU64::new(0),
                last_applied_ns: AtomicU64::new(0),
                epoch: Instant::now(),
            })
        };
        let (feed, body): (Arc<Feed>, Box<dyn FnOnce(Applier) + Send>) = match source {
            LiveSource::Udp(addr) => {
                let sock = UdpSocket::bind(addr)
                    .with_context(|| format!("binding the viewer feed udp://{addr}"))?;
                sock.set_read_timeout(Some(POLL))?;
                let at = sock.local_addr()?;
                (
                    feed(format!("udp://{at}")),
                    Box::new(move |a| udp_loop(&sock, a, &stop)),
                )
            }
            LiveSource::Unix(path) => {
                let (listener, file) = SocketFile::bind(path, "viewer feed socket")?;
                listener.set_nonblocking(true)?;
                self.sockets.push(file);
                (
                    feed(format!("unix:{}", path.display())),
                    Box::new(move |a| unix_loop(&listener, a, &stop)),
                )
            }
        };
        let applier = Applier::new(Arc::clone(&feed), Arc::clone(&self.slots), key);
        let thread = std::thread::Builder::new()
            .name(format!("viewer-feed-{viewer}"))
            .spawn(move || body(applier))
            .context("starting a viewer feed thread")?;
        let at = feed.source.clone();
        self.feeds.push(feed);
        self.threads.push(thread);
        Ok(at)
    }

    /// Each feed's figures, in the order added.
    pub fn figures(&self) -> Vec<FeedFigures> {
        self.feeds.iter().map(|f| f.figures()).collect()
    }
}

impl Drop for ViewerFeeds {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn quiet(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
    )
}

fn udp_loop(sock: &UdpSocket, mut a: Applier, stop: &AtomicBool) {
    // One byte more than a message may have: a datagram that fills it was longer.
    let mut buf = [0u8; MAX_MESSAGE_BYTES + 1];
    while !stop.load(Ordering::Acquire) {
        match sock.recv(&mut buf) {
            Ok(n) => a.handle(&buf[..n], Instant::now()),
            Err(e) if quiet(&e) => {}
            Err(e) => {
                a.warn(Instant::now(), format_args!("receiving: {e}"));
                std::thread::sleep(POLL);
            }
        }
    }
}

/// A tracker's connection, read line by line into a fixed buffer.
struct Lines {
    stream: UnixStream,
    buf: Box<[u8; MAX_MESSAGE_BYTES + 1]>,
    len: usize,
    /// Inside a line that was too long, up to its newline.
    skipping: bool,
}

impl Lines {
    fn new(stream: UnixStream) -> std::io::Result<Self> {
        stream.set_nonblocking(false)?;
        stream.set_read_timeout(Some(POLL))?;
        Ok(Self {
            stream,
            buf: Box::new([0; MAX_MESSAGE_BYTES + 1]),
            len: 0,
            skipping: false,
        })
    }

    /// Read what there is (waiting up to [`POLL`]) and hand each whole line to `a`. False once
    /// the tracker has closed the connection (its last line handed over even without a
    /// newline).
    fn pump(&mut self, a: &mut Applier) -> std::io::Result<bool> {
        let n = match self.stream.read(&mut self.buf[self.len..]) {
            Ok(n) => n,
            Err(e) if quiet(&e) => return Ok(true),
            Err(e) => return Err(e),
        };
        let now = Instant::now();
        if n == 0 {
            if self.len > 0 && !self.skipping {
                a.handle(&self.buf[..self.len], now);
            }
            return Ok(false);
        }
        self.len += n;
        let mut start = 0;
        while let Some(i) = self.buf[start..self.len].iter().position(|&b| b == b'\n') {
            if !std::mem::take(&mut self.skipping) {
                a.handle(&self.buf[start..start + i], now);
            }
            start += i + 1;
        }
        self.buf.copy_within(start..self.len, 0);
        self.len -= start;
        if self.len == self.buf.len() {
            // No newline in more than a message's length: drop it, and its rest up to the next.
            if !self.skipping {
                a.reject(now, &Rejected::TooLong);
            }
            self.skipping = true;
            self.len = 0;
        }
        Ok(true)
    }
}

fn unix_loop(listener: &UnixListener, mut a: Applier, stop: &AtomicBool) {
    let k = a.feed.viewer;
    let mut tracker: Option<Lines> = None;
    while !stop.load(Ordering::Acquire) {
        match listener.accept() {
            Ok((s, _)) => match Lines::new(s) {
                Ok(lines) => {
                    tracing::info!(
                        "viewer feed {k} ({}): a tracker connected{}",
                        a.feed.source,
                        if tracker.is_some() {
                            "; it replaces the one before"
                        } else {
                            ""
                        }
                    );
                    tracker = Some(lines);
                    a.order = Order::default();
                }
                Err(e) => a.warn(Instant::now(), format_args!("a tracker's connection: {e}")),
            },
            Err(e) if quiet(&e) => {}
            Err(e) => a.warn(Instant::now(), format_args!("accepting a tracker: {e}")),
        }
        match tracker.as_mut().map(|t| t.pump(&mut a)) {
            None => std::thread::sleep(POLL),
            Some(Ok(true)) => {}
            Some(Ok(false)) => {
                tracing::info!(
                    "viewer feed {k} ({}): the tracker disconnected",
                    a.feed.source
                );
                tracker = None;
            }
            Some(Err(e)) => {
                a.warn(Instant::now(), format_args!("reading the tracker: {e}"));
                tracker = None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use holorig_core::scratch::ScratchDir;
    use std::io::Write;

    fn p(x: f64, y: f64, z: f64) -> DVec3 {
        DVec3::new(x, y, z)
    }

    /// A fresh scratch directory, removed when the guard drops.
    fn temp_dir(name: &str) -> ScratchDir {
        ScratchDir::new(&format!("feed-{name}")).unwrap()
    }

    /// Wait (a bounded time) until `done` holds of the figures of the first feed.
    fn wait_for(
        feeds: &ViewerFeeds,
        what: &str,
        done: impl Fn(&FeedFigures) -> bool,
    ) -> FeedFigures {
        let t0 = Instant::now();
        loop {
            let f = feeds.figures().remove(0);
            if done(&f) {
                return f;
            }
            assert!(t0.elapsed() < Duration::from_secs(20), "{what}: {f:?}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn position(slots: &holorig_pipeline::ViewerSlots, k: usize) -> DVec3 {
        slots.list()[k].position_m
    }

    #[test]
    fn viewer_feed_over_udp_moves_a_real_pipelines_viewer() {
        let (pipeline, _) = crate::control::tests::small_pipeline(0);
        let slots = pipeline.viewer_slots();
        let mut feeds = ViewerFeeds::new(Arc::new(slots.clone()));
        let at = feeds
            .add(0, &LiveSource::Udp("127.0.0.1:0".parse().unwrap()), None)
            .unwrap();
        let addr = at.strip_prefix("udp://").unwrap();
        assert!(!addr.ends_with(":0"), "the port is resolved: {at}");
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        tx.connect(addr).unwrap();
        tx.send(b"0.25 -0.5 1.5").unwrap();
        wait_for(&feeds, "the first update", |f| f.applied == 1);
        assert_eq!(position(&slots, 0), p(0.25, -0.5, 1.5));
        // Bad ones count and move nothing; a late one (by its seq) is dropped too.
        for bad in [
            &b"nan 0 1"[..],
            b"0 0 500",
            b"hello",
            br#"{"position_m":[1,1,1],"seq":9}"#,
        ] {
            tx.send(bad).unwrap();
        }
        wait_for(&feeds, "the bad ones", |f| {
            f.rejected == 3 && f.applied == 2
        });
        tx.send(br#"{"position_m":[0,0,0],"seq":8}"#).unwrap();
        let f = wait_for(&feeds, "the late one", |f| f.rejected == 4);
        assert_eq!(position(&slots, 0), p(1.0, 1.0, 1.0));
        assert_eq!(f.ignored, 0);
        assert!(
            f.last_update_age_s
                .is_some_and(|a| (0.0..20.0).contains(&a)),
            "{f:?}"
        );
        drop(feeds);
        pipeline.stop().unwrap();
    }

    #[test]
    fn a_feed_beyond_loopback_takes_only_authenticated_datagrams_and_refuses_replays() {
        let (pipeline, _) = crate::control::tests::small_pipeline(0);
        let slots = pipeline.viewer_slots();
        let any: std::net::SocketAddr = "0.0.0.0:0".parse().unwrap();
        let mut feeds = ViewerFeeds::new(Arc::new(slots.clone()));
        let e = feeds.add(0, &LiveSource::Udp(any), None).unwrap_err();
        assert!(e.to_string().contains("needs live_key"), "{e}");
        let key = FeedKey::new(&[0x5a; 32]);
        let at = feeds
            .add(0, &LiveSource::Udp(any), Some(key.clone()))
            .unwrap();
        let port = at.rsplit(':').next().unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        tx.connect(format!("127.0.0.1:{port}")).unwrap();
        let good = key.sign("10 0.25 -0.5 1.5");
        tx.send(good.as_bytes()).unwrap();
        wait_for(&feeds, "the signed update", |f| f.applied == 1);
        assert_eq!(position(&slots, 0), p(0.25, -0.5, 1.5));
        // Plain, signed by another key, changed after signing, replayed (even after a
        // silence that a plain feed would take as a restarted tracker).
        let other = FeedKey::new(&[0x5b; 32]);
        tx.send(b"0 0 1").unwrap();
        tx.send(other.sign("11 0 0 1").as_bytes()).unwrap();
        tx.send(good.replace("0.25", "0.75").as_bytes()).unwrap();
        std::thread::sleep(RESTART_AFTER + Duration::from_millis(100));
        tx.send(good.as_bytes()).unwrap();
        let f = wait_for(&feeds, "the refused ones", |f| f.rejected == 4);
        assert_eq!(f.applied, 1);
        assert_eq!(position(&slots, 0), p(0.25, -0.5, 1.5));
        tx.send(key.sign("11 1 1 1").as_bytes()).unwrap();
        wait_for(&feeds, "the next signed update", |f| f.applied == 2);
        assert_eq!(position(&slots, 0), p(1.0, 1.0, 1.0));
        drop(feeds);
        pipeline.stop().unwrap();
    }

    #[test]
    fn viewer_feed_over_a_unix_socket_follows_removal_and_cleans_up() {
        let (pipeline, _) = crate::control::tests::small_pipeline(0);
        let slots = pipeline.viewer_slots();
        let dir = temp_dir("unix");
        let path = dir.join("tracker.sock");
        // A stale socket file (bound, its server gone) is replaced.
        drop(UnixListener::bind(&path).unwrap());
        let mut feeds = ViewerFeeds::new(Arc::new(slots.clone()));
        let at = feeds.add(0, &LiveSource::Unix(path.clone()), None).unwrap();
        assert_eq!(at, format!("unix:{}", path.display()));
        // This user's only, whatever the umask.
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600, "{mode:o}");
        // A second server on the same live socket is refused.
        let mut other = ViewerFeeds::new(Arc::new(slots.clone()));
        let e = other
            .add(0, &LiveSource::Unix(path.clone()), None)
            .unwrap_err();
        assert!(
            format!("{e:#}").contains("another server is listening"),
            "{e:#}"
        );
        drop(other);
        assert!(
            path.exists(),
            "the refused server leaves the live socket alone"
        );

        let mut tracker = UnixStream::connect(&path).unwrap();
        // Two lines in one write, one split across writes, a too-long one, a bad one.
        tracker.write_all(b"1 0 1\n0.5 0.5").unwrap();
        tracker.flush().unwrap();
        std::thread::sleep(Duration::from_millis(20));
        tracker.write_all(b" 1.5\n").unwrap();
        tracker
            .write_all(&vec![b'7'; MAX_MESSAGE_BYTES * 2])
            .unwrap();
        tracker.write_all(b"\n1 2\n").unwrap();
        let f = wait_for(&feeds, "the lines", |f| f.applied == 2 && f.rejected == 2);
        assert_eq!(position(&slots, 0), p(0.5, 0.5, 1.5));
        assert_eq!(f.ignored, 0);

        // Removed: the feed is ignored, the slot stays idle; added back: the feed moves it.
        slots.remove(0).unwrap();
        tracker.write_all(b"2 2 2\n3 3 3\n").unwrap();
        wait_for(&feeds, "ignored", |f| f.ignored == 2);
        assert!(!slots.list()[0].active);
        assert_eq!(slots.add(p(0.0, 1.0, 1.0)).unwrap(), 0);
        tracker
            .write_all(b"{\"position_m\": [0.1, 0.2, 0.3], \"seq\": 1}\n")
            .unwrap();
        wait_for(&feeds, "applied again", |f| f.applied == 3);
        assert_eq!(position(&slots, 0), p(0.1, 0.2, 0.3));

        // A new tracker replaces the first, its sequence numbers afresh.
        let mut second = UnixStream::connect(&path).unwrap();
        second
            .write_all(b"{\"position_m\": [0.4, 0.4, 0.4], \"seq\": 0}\n")
            .unwrap();
        let f = wait_for(&feeds, "the second tracker", |f| f.applied == 4);
        assert_eq!(f.rejected, 2);
        assert_eq!(position(&slots, 0), p(0.4, 0.4, 0.4));
        drop(feeds);
        assert!(!path.exists(), "the socket file goes with the feeds");
        pipeline.stop().unwrap();
    }
}
