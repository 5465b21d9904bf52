//! holorig-link: the hosts of one rig over Zenoh (peer mode, explicit TCP endpoints, no
//! multicast scouting).
//!
//! * [`CloudSender`] / [`NewestReceiver`]: the fused cloud's frames (`holorig-wire`) from the
//!   fusion host to the CGH hosts. Newest wins on both sides in our own code: the sender keeps
//!   one frame waiting and replaces it when a newer one comes before the link took it, the
//!   receiver keeps the newest frame until its stage takes it. A slow link therefore drops whole
//!   old frames, never blocks a stage, and never delivers a torn one: Zenoh's reliable channel
//!   with congestion control `Block`, on the sender's own thread (under `Drop`, Zenoh discards a
//!   fragmented message whose fragments cannot all be queued within a deadline, and a 1.4 MB
//!   frame is 22 fragments of its 64 KiB batches).
//! * [`ViewerSender`] / a [`NewestReceiver`] ([`Link::viewer_receiver`]): viewer positions the
//!   other way, at Zenoh's real-time priority, express (not batched), droppable: a newer
//!   position replaces a lost one.
//! * [`Link::announce`] and [`HostWatch`]: a liveliness token per host and stage, and the set of
//!   the rig's live tokens, with the losses counted; a link lease of [`LinkConfig::lease`] makes a
//!   host that vanished (killed, cable pulled) seen within about that time.
//!
//! Key expressions: `holorig/<rig>/cloud`, `holorig/<rig>/viewers`, `holorig/<rig>/slm/<K>`
//! (slot K's encoded holograms, where its SLM hangs off another host than the one computing
//! it) and `holorig/<rig>/alive/<host>/<stage>`.

#![warn(missing_docs)]

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

/// Where a host listens and which hosts it dials.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkConfig {
    /// The rig's name: the first part of every key (one rig's hosts never see another's).
    pub rig: String,
    /// This host's name, as the rig file names it.
    pub host: String,
    /// Zenoh endpoints this host listens on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Endpoints of the hosts it connects to, e.g. `tcp/10.0.0.2:7447` (retried until they
    /// answer).
    pub connect: Vec<String>,
    /// Link lease: a peer silent this long is gone (its tokens vanish). Keep-alives go at a
    /// quarter of it.
    pub lease: Duration,
}

/// Zenoh settings the rig chose by measurement (`holorig bench distributed`, which also runs
/// the alternatives): the defaults are what every host uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tuning {
    /// The cloud stream waits when Zenoh's queue is full (true) instead of dropping: with
    /// `Drop`, Zenoh discards a fragmented frame once a fragment cannot be queued, and a
    /// 1.4 MB frame is 22 fragments. Newest wins in [`CloudSender`] either way.
    pub cloud_block: bool,
    /// Zenoh's batch size, bytes (its largest, 65535, by default: the fewest fragments).
    pub batch_bytes: u16,
    /// Batches Zenoh's queue for the cloud stream's priority holds (1 to 16).
    pub queue_batches: u8,
    /// Each link's receive buffer, bytes.
    pub rx_buffer_bytes: u32,
    /// Large frames between two hosts on one machine go through shared memory (Zenoh's
    /// transport optimisation: the frame is copied into a shared segment and only its
    /// descriptor crosses the socket), where both sides enable it; across machines the socket
    /// carries them.
    pub shared_memory: bool,
}

impl Default for Tuning {
    fn default() -> Self {
        Self {
            cloud_block: true,
            batch_bytes: u16::MAX,
            queue_batches: 16,
            rx_buffer_bytes: 1 << 20,
            shared_memory: true,
        }
    }
}

/// Why the link could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// A name that cannot be part of a key expression.
    #[error("{what} {name:?}: use letters, digits, '-' and '_' only")]
    Name {
        /// `rig`, `host` or `stage`.
        what: &'static str,
        /// The name given.
        name: String,
    },
    /// The lease is outside what a rig can use.
    #[error("link lease {0:?}: must be between 100 ms and 60 s")]
    Lease(Duration),
    /// Zenoh refused the configuration or the session (an endpoint that does not parse, a port
    /// in use).
    #[error("zenoh {what}: {source}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's error.
        #[source]
        source: zenoh::Error,
    },
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> LinkError {
    let what = what.into();
    move |source| LinkError::Zenoh { what, source }
}

fn check_name(what: &'static str, name: &str) -> Result<(), LinkError> {
    let ok = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(LinkError::Name {
            what,
            name: name.to_string(),
        })
    }
}

/// An open Zenoh session of one host of the rig.
pub struct Link {
    session: zenoh::Session,
    config: LinkConfig,
    tuning: Tuning,
}

impl Link {
    /// Opens the host's session: peer mode, the configured endpoints only (no multicast or
    /// gossip discovery beyond them), the configured lease.
    pub fn open(config: &LinkConfig) -> Result<Self, LinkError> {
        Self::open_with(config, Tuning::default())
    }

    /// [`Link::open`] with other Zenoh settings (the benchmark's alternatives).
    pub fn open_with(config: &LinkConfig, tuning: Tuning) -> Result<Self, LinkError> {
        check_name("rig", &config.rig)?;
        check_name("host", &config.host)?;
        if config.lease < Duration::from_millis(100) || config.lease > Duration::from_secs(60) {
            return Err(LinkError::Lease(config.lease));
        }
        let mut z = zenoh::Config::default();
        let list = |v: &[String]| {
            let quoted: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
            format!("[{}]", quoted.join(","))
        };
        for (key, value) in [
            ("mode", "\"peer\"".to_string()),
            ("scouting/multicast/enabled", "false".to_string()),
            ("listen/endpoints", list(&config.listen)),
            ("connect/endpoints", list(&config.connect)),
            (
                "transport/link/tx/lease",
                config.lease.as_millis().to_string(),
            ),
            ("transport/link/tx/keep_alive", "4".to_string()),
            (
                "transport/link/tx/batch_size",
                tuning.batch_bytes.max(1024).to_string(),
            ),
            (
                "transport/link/tx/queue/size/data_high",
                tuning.queue_batches.clamp(1, 16).to_string(),
            ),
            // A put blocked this long (the cable pulled mid-frame) closes the session, so that
            // the loss is seen within the lease on the sending side too (Zenoh's default is 5 s).
            (
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                (config.lease.as_micros() as u64).to_string(),
            ),
            (
                "transport/link/rx/buffer_size",
                tuning.rx_buffer_bytes.max(65_535).to_string(),
            ),
            (
                "transport/shared_memory/enabled",
                tuning.shared_memory.to_string(),
            ),
            // Room for a few of the largest frames (300k points: 4.2 MB) in flight.
            (
                "transport/shared_memory/transport_optimization/pool_size",
                (32u32 << 20).to_string(),
            ),
        ] {
            z.insert_json5(key, &value)
                .map_err(zerr(format!("configuration {key} = {value}")))?;
        }
        let session = zenoh::open(z).wait().map_err(zerr("session"))?;
        Ok(Self {
            session,
            config: config.clone(),
            tuning,
        })
    }

    fn key(&self, tail: &str) -> String {
        format!("holorig/{}/{tail}", self.config.rig)
    }

    /// Declares this host's `stage` alive until the returned token is dropped (or the host
    /// goes away).
    pub fn announce(&self, stage: &str) -> Result<Presence, LinkError> {
        check_name("stage", stage)?;
        let key = self.key(&format!("alive/{}/{stage}", self.config.host));
        let token = self
            .session
            .liveliness()
            .declare_token(key.clone())
            .wait()
            .map_err(zerr(format!("liveliness token {key}")))?;
        Ok(Presence { _token: token })
    }

    /// Watches the rig's liveliness tokens: every host and stage announced, live now or lost.
    pub fn watch(&self) -> Result<HostWatch, LinkError> {
        let state = Arc::new(WatchState::default());
        let s = Arc::clone(&state);
        let prefix = self.key("alive/");
        let p = prefix.clone();
        let subscriber = self
            .session
            .liveliness()
            .declare_subscriber(format!("{prefix}**"))
            .history(true)
            .callback(move |sample| {
                let Some(name) = sample.key_expr().as_str().strip_prefix(&p) else {
                    return;
                };
                let mut live = lock(&s.live);
                match sample.kind() {
                    SampleKind::Put => {
                        live.insert(name.to_string());
                    }
                    SampleKind::Delete => {
                        if live.remove(name) {
                            s.lost.fetch_add(1, Ordering::Relaxed);
                            tracing::debug!(token = name, "a host's stage is gone");
                        }
                    }
                }
                s.changed.notify_all();
            })
            .wait()
            .map_err(zerr("liveliness subscriber"))?;
        Ok(HostWatch {
            state,
            _subscriber: subscriber,
        })
    }

    /// The fusion host's side of the cloud stream.
    pub fn cloud_sender(&self) -> Result<CloudSender, LinkError> {
        self.frame_sender("cloud")
    }

    /// The sending side of the encoded holograms of viewer slot `k`, for the host its SLM
    /// hangs off (newest wins, as the clouds).
    pub fn hologram_sender(&self, k: usize) -> Result<CloudSender, LinkError> {
        self.frame_sender(&format!("slm/{k}"))
    }

    /// The receiving side of slot `k`'s encoded holograms.
    pub fn hologram_receiver(&self, k: usize) -> Result<NewestReceiver, LinkError> {
        self.newest_wins(&format!("slm/{k}"))
    }

    /// A newest-wins sender of large frames on `holorig/<rig>/<tail>`.
    fn frame_sender(&self, tail: &str) -> Result<CloudSender, LinkError> {
        let key = self.key(tail);
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(if self.tuning.cloud_block {
                CongestionControl::Block
            } else {
                CongestionControl::Drop
            })
            .priority(Priority::DataHigh)
            .wait()
            .map_err(zerr(format!("publisher {key}")))?;
        let shared = Arc::new(SendSlot::default());
        let s = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("link-cloud-tx".into())
            .spawn(move || {
                while let Some(frame) = s.next() {
                    // Zenoh holds the buffer until it has gone; then it comes back to the pool.
                    let owned = Recycled {
                        buf: frame,
                        pool: Arc::clone(&s),
                    };
                    match publisher
                        .put(ZBytes::from(bytes::Bytes::from_owner(owned)))
                        .wait()
                    {
                        Ok(()) => s.sent.fetch_add(1, Ordering::Relaxed),
                        Err(e) => {
                            tracing::warn!(error = %e, "cloud frame not sent");
                            s.failed.fetch_add(1, Ordering::Relaxed)
                        }
                    };
                }
            })
            .map_err(|e| LinkError::Zenoh {
                what: "sender thread".into(),
                source: Box::new(e),
            })?;
        Ok(CloudSender {
            shared,
            thread: Some(thread),
        })
    }

    /// A CGH host's side of the cloud stream.
    pub fn cloud_receiver(&self) -> Result<NewestReceiver, LinkError> {
        self.newest_wins("cloud")
    }

    /// A newest-wins subscriber of `holorig/<rig>/<tail>`.
    fn newest_wins(&self, tail: &str) -> Result<NewestReceiver, LinkError> {
        let key = self.key(tail);
        let slot = Arc::new(RecvSlot::default());
        let s = Arc::clone(&slot);
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| s.put(sample.payload().clone()))
            .wait()
            .map_err(zerr(format!("subscriber {key}")))?;
        Ok(NewestReceiver {
            slot,
            _subscriber: subscriber,
        })
    }

    /// A CGH host's side of the viewer positions: real-time priority, express, droppable.
    pub fn viewer_sender(&self) -> Result<ViewerSender, LinkError> {
        let key = self.key("viewers");
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::RealTime)
            .express(true)
            .wait()
            .map_err(zerr(format!("publisher {key}")))?;
        Ok(ViewerSender { publisher })
    }

    /// The fusion host's side of the viewer positions (the newest message wins).
    pub fn viewer_receiver(&self) -> Result<NewestReceiver, LinkError> {
        self.newest_wins("viewers")
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicking callback leaves its data consistent (each update is one statement).
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A stage announced alive; dropping it withdraws the token.
pub struct Presence {
    _token: zenoh::liveliness::LivelinessToken,
}

#[derive(Default)]
struct WatchState {
    live: Mutex<BTreeSet<String>>,
    changed: Condvar,
    lost: AtomicU64,
}

/// The rig's live hosts and stages, as `host/stage`.
pub struct HostWatch {
    state: Arc<WatchState>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl HostWatch {
    /// The live `host/stage` names, sorted.
    pub fn live(&self) -> Vec<String> {
        lock(&self.state.live).iter().cloned().collect()
    }

    /// Tokens lost so far (a host or stage that went away).
    pub fn lost(&self) -> u64 {
        self.state.lost.load(Ordering::Relaxed)
    }

    /// Waits at most `timeout` until `pred` holds for the live set; whether it did.
    pub fn wait_until(&self, timeout: Duration, pred: impl Fn(&BTreeSet<String>) -> bool) -> bool {
        let live = lock(&self.state.live);
        let (live, _) = self
            .state
            .changed
            .wait_timeout_while(live, timeout, |l| !pred(l))
            .unwrap_or_else(|e| e.into_inner());
        pred(&live)
    }
}

#[derive(Default)]
struct SendSlot {
    next: Mutex<(Option<Vec<u8>>, bool)>,
    ready: Condvar,
    sent: AtomicU64,
    replaced: AtomicU64,
    failed: AtomicU64,
    /// Frame buffers Zenoh is done with, for [`CloudSender::buffer`].
    spare: Mutex<Vec<Vec<u8>>>,
}

/// Buffers kept for reuse: the one being written, one waiting, one Zenoh is sending, one
/// spare.
const SPARE_BUFFERS: usize = 4;

impl SendSlot {
    fn recycle(&self, mut buf: Vec<u8>) {
        let mut spare = lock(&self.spare);
        if spare.len() < SPARE_BUFFERS {
            buf.clear();
            spare.push(buf);
        }
    }
}

/// A frame buffer lent to Zenoh, given back to its sender's pool when Zenoh drops it.
struct Recycled {
    buf: Vec<u8>,
    pool: Arc<SendSlot>,
}

impl AsRef<[u8]> for Recycled {
    fn as_ref(&self) -> &[u8] {
        &self.buf
    }
}

impl Drop for Recycled {
    fn drop(&mut self) {
        self.pool.recycle(std::mem::take(&mut self.buf));
    }
}

impl SendSlot {
    /// The next frame to send, waiting for one; `None` once closed.
    fn next(&self) -> Option<Vec<u8>> {
        let mut g = lock(&self.next);
        loop {
            if let Some(f) = g.0.take() {
                return Some(f);
            }
            if g.1 {
                return None;
            }
            g = self.ready.wait(g).unwrap_or_else(|e| e.into_inner());
        }
    }
}

/// Counters of one side of a stream.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Frames sent (sender) or received (receiver).
    pub frames: u64,
    /// Whole frames dropped because a newer one replaced them before they went (sender) or
    /// before the stage took them (receiver).
    pub replaced: u64,
    /// Frames the link refused (sender).
    pub failed: u64,
}

/// Sends cloud frames, newest wins: [`CloudSender::send`] never waits for the network.
pub struct CloudSender {
    shared: Arc<SendSlot>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl CloudSender {
    /// An empty buffer to encode the next frame into: one Zenoh has finished sending (its
    /// memory reused, no allocation once the pool is warm), else a new one.
    pub fn buffer(&self) -> Vec<u8> {
        lock(&self.shared.spare).pop().unwrap_or_default()
    }

    /// Queues `frame` (a `holorig-wire` frame) in place of one still waiting.
    pub fn send(&self, frame: Vec<u8>) {
        let replaced = lock(&self.shared.next).0.replace(frame);
        self.shared.ready.notify_one();
        if let Some(old) = replaced {
            self.shared.replaced.fetch_add(1, Ordering::Relaxed);
            self.shared.recycle(old);
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> StreamStats {
        StreamStats {
            frames: self.shared.sent.load(Ordering::Relaxed),
            replaced: self.shared.replaced.load(Ordering::Relaxed),
            failed: self.shared.failed.load(Ordering::Relaxed),
        }
    }
}

impl Drop for CloudSender {
    fn drop(&mut self) {
        lock(&self.shared.next).1 = true;
        self.shared.ready.notify_one();
        if let Some(t) = self.thread.take() {
            // The thread ends after its current put (bounded by the link's block timeout).
            let _ = t.join();
        }
    }
}

#[derive(Default)]
struct RecvSlot {
    newest: Mutex<Option<ZBytes>>,
    arrived: Condvar,
    received: AtomicU64,
    replaced: AtomicU64,
}

impl RecvSlot {
    fn put(&self, frame: ZBytes) {
        self.received.fetch_add(1, Ordering::Relaxed);
        if lock(&self.newest).replace(frame).is_some() {
            self.replaced.fetch_add(1, Ordering::Relaxed);
        }
        self.arrived.notify_all();
    }
}

/// Receives the frames (cloud frames or viewer messages) of one key, newest wins: the stage
/// takes the newest one that arrived since it last took one.
pub struct NewestReceiver {
    slot: Arc<RecvSlot>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl NewestReceiver {
    /// The newest frame, if one arrived since the last take.
    pub fn take(&self) -> Option<Frame> {
        lock(&self.slot.newest).take().map(Frame)
    }

    /// The newest frame, waiting at most `timeout` for one.
    pub fn take_timeout(&self, timeout: Duration) -> Option<Frame> {
        let g = lock(&self.slot.newest);
        let (mut g, _) = self
            .slot
            .arrived
            .wait_timeout_while(g, timeout, |f| f.is_none())
            .unwrap_or_else(|e| e.into_inner());
        g.take().map(Frame)
    }

    /// Counters so far.
    pub fn stats(&self) -> StreamStats {
        StreamStats {
            frames: self.slot.received.load(Ordering::Relaxed),
            replaced: self.slot.replaced.load(Ordering::Relaxed),
            failed: 0,
        }
    }
}

/// A frame as it arrived: Zenoh's own buffer, not copied.
pub struct Frame(ZBytes);

impl Frame {
    /// The frame's bytes: borrowed where Zenoh holds them in one piece (a reassembled frame
    /// does), else gathered into one copy.
    pub fn bytes(&self) -> std::borrow::Cow<'_, [u8]> {
        self.0.to_bytes()
    }

    /// Whether it came through shared memory (a host on the same machine).
    pub fn in_shared_memory(&self) -> bool {
        self.0.as_shm().is_some()
    }

    /// Its length, bytes.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether it is empty.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// Sends viewer positions (the caller's encoding), droppable at real-time priority.
pub struct ViewerSender {
    publisher: zenoh::pubsub::Publisher<'static>,
}

impl ViewerSender {
    /// Sends one message now; an error only if the session is closed.
    pub fn send(&self, message: Vec<u8>) -> Result<(), LinkError> {
        self.publisher
            .put(message)
            .wait()
            .map_err(zerr("viewer position"))
    }
}
