//! A rig split across hosts (`[distribution]`): this host's part of it started, the fused
//! clouds crossing in `holorig-wire` frames over the rig's Zenoh link (`holorig-link`), the
//! viewer slots' states following the fusion host, and the other hosts watched.
//!
//! The fusion host runs the cameras, the fusion, the control endpoint and the viewer feeds; it
//! publishes every fused cloud and the table of viewer slots. A CGH host decodes the clouds in
//! place of cameras and fusion, mirrors the slot table, and computes and shows its own slots.
//! Every host announces itself (`HOST/host`, and `HOST/cgh-K` per slot it computes) and watches
//! the hosts it depends on or serves: a loss is logged, counted and shown in the status line
//! and the metrics within the link lease.

use crate::{Prepared, Result, RigError, bail};
use holorig_config::Rig;
use holorig_config::distribution::{DistributionSpec, HostSpec};
use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use holorig_link::{CloudSender, Frame, HostWatch, Link, LinkConfig, NewestReceiver, Presence};
use holorig_pipeline::fuse::FusedCloud;
use holorig_pipeline::remote::{CloudSink, CloudSource, Front, LinkReport, LinkStatus, PeerReport};
use holorig_pipeline::{RunningPipeline, ViewerSink, ViewerSlots};
use holorig_wire::{FrameMeta, SlotState};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// This host's part of a split rig.
#[derive(Clone, Debug)]
pub struct Split {
    /// The rig file's `[distribution]`.
    pub spec: DistributionSpec,
    /// This host.
    pub host: HostSpec,
    /// Per viewer slot, the host its SLM hangs off.
    pub slm_hosts: Vec<String>,
}

impl Split {
    /// The part of `rig` that host `name` runs: `None` for a rig in one process (no
    /// `[distribution]` and no name). A name the section does not list, a split rig without a
    /// name, or a name without the section is refused, naming the hosts there are.
    pub fn resolve(rig: &Rig, name: Option<&str>) -> Result<Option<Split>> {
        match (&rig.distribution, name) {
            (None, None) => Ok(None),
            (None, Some(n)) => bail!(
                "--host {n}: {} has no [distribution] section (without it the whole rig runs in this one process)",
                rig.path.display()
            ),
            (Some(d), None) => bail!(
                "{}: the rig is split across hosts ([distribution]): say which one this is with --host NAME ({})",
                rig.path.display(),
                d.names().join(", ")
            ),
            (Some(d), Some(n)) => match d.host(n) {
                Some(h) => Ok(Some(Split {
                    spec: d.clone(),
                    host: h.clone(),
                    // Validation makes every slot's host exist.
                    slm_hosts: rig
                        .slms
                        .iter()
                        .enumerate()
                        .map(|(k, s)| {
                            d.slm_host(k, s.host.as_deref())
                                .unwrap_or_default()
                                .to_string()
                        })
                        .collect(),
                })),
                None => Err(RigError::Located(rig.error_at(
                    "distribution.hosts",
                    format!(
                        "--host {n}: no host of that name; the hosts are {}",
                        d.names().join(", ")
                    ),
                ))),
            },
        }
    }

    /// Whether this host runs the cameras and the fusion.
    pub fn is_fusion(&self) -> bool {
        self.host.fusion
    }

    /// Whether viewer slot `k` is computed on another host.
    pub fn is_remote(&self, k: usize) -> bool {
        self.spec
            .host_of_slot(k)
            .is_none_or(|h| h.name != self.host.name)
    }

    /// Whether viewer slot `k`'s SLM hangs off this host.
    pub fn slm_here(&self, k: usize) -> bool {
        self.slm_hosts.get(k) == Some(&self.host.name)
    }

    /// The slots this host computes, of `slots`.
    pub fn local_slots(&self, slots: usize) -> Vec<usize> {
        (0..slots).filter(|&k| !self.is_remote(k)).collect()
    }

    /// The hosts this one watches: every other host from the fusion host; from a CGH host the
    /// fusion host, and the hosts its holograms cross to or come from.
    pub fn peers(&self) -> Vec<&HostSpec> {
        let me = &self.host.name;
        let crosses = |h: &HostSpec| {
            (0..self.slm_hosts.len()).any(|k| {
                let computer = self.spec.host_of_slot(k).map(|c| &c.name);
                let slm = &self.slm_hosts[k];
                (computer == Some(me) && slm == &h.name) || (slm == me && computer == Some(&h.name))
            })
        };
        self.spec
            .hosts
            .iter()
            .filter(|h| &h.name != me && (self.is_fusion() || h.fusion || crosses(h)))
            .collect()
    }

    /// The link's Zenoh settings: the chosen ones, shared memory as the file says.
    pub fn tuning(&self) -> holorig_link::Tuning {
        holorig_link::Tuning {
            shared_memory: self.spec.shared_memory,
            ..holorig_link::Tuning::default()
        }
    }

    /// The link's configuration: listen where the file says, dial the hosts it watches.
    pub fn link_config(&self) -> LinkConfig {
        LinkConfig {
            rig: self.spec.rig.clone(),
            host: self.host.name.clone(),
            listen: vec![self.host.listen_endpoint().to_string()],
            connect: self.peers().iter().map(|h| h.endpoint.clone()).collect(),
            lease: Duration::from_millis(self.spec.lease_ms),
        }
    }
}

/// Microseconds since the Unix epoch now, on this host's wall clock.
fn unix_now_us() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as i64)
}

/// What this host's link has done, shared by its sink or source and its report.
#[derive(Default)]
struct Traffic {
    clouds: AtomicU64,
    bytes: AtomicU64,
    failed: AtomicU64,
    /// Nanoseconds after `started` of the last cloud (0: none yet).
    last_ns: AtomicU64,
}

impl Traffic {
    fn count(&self, bytes: usize, started: Instant) {
        self.clouds.fetch_add(1, Ordering::Relaxed);
        self.bytes.fetch_add(bytes as u64, Ordering::Relaxed);
        let ns = (started.elapsed().as_nanos() as u64).max(1);
        self.last_ns.store(ns, Ordering::Relaxed);
    }
}

/// The fusion host's sink: each cloud encoded (`holorig-wire`) and handed to the link's
/// cloud stream (newest wins there).
pub struct WireSink {
    sender: Arc<CloudSender>,
    traffic: Arc<Traffic>,
    started: Instant,
}

impl WireSink {
    /// The cloud stream's sending side on `link`.
    pub fn new(link: &Link) -> Result<Self, holorig_link::LinkError> {
        Ok(Self {
            sender: Arc::new(link.cloud_sender()?),
            traffic: Arc::default(),
            started: Instant::now(),
        })
    }

    /// Frames sent, replaced before they went (newest wins) and refused, so far.
    pub fn stats(&self) -> holorig_link::StreamStats {
        self.sender.stats()
    }
}

impl CloudSink for WireSink {
    fn publish(&mut self, cloud: &FusedCloud) -> std::result::Result<(), String> {
        let origin_unix_us = cloud.origin.map_or(0, |o| {
            unix_now_us().saturating_sub(o.elapsed().as_micros() as i64)
        });
        let meta = FrameMeta {
            sequence: cloud.sequence,
            time_us: cloud.time_us,
            cameras: cloud.cameras.min(u8::MAX as usize) as u8,
            voxel_m: cloud.voxel_m,
            origin_unix_us,
        };
        // A buffer Zenoh has finished with: no allocation once the link is warm.
        let mut frame = self.sender.buffer();
        holorig_wire::encode(&meta, &cloud.cloud, &cloud.point_cameras, &mut frame).map_err(
            |e| {
                self.traffic.failed.fetch_add(1, Ordering::Relaxed);
                format!("capture set {}: not sent: {e}", cloud.sequence)
            },
        )?;
        self.traffic.count(frame.len(), self.started);
        self.sender.send(frame);
        Ok(())
    }
}

/// A CGH host's source: the newest cloud frame from the link's stream, decoded.
pub struct WireSource {
    receiver: Arc<NewestReceiver>,
    frame: Option<Frame>,
    traffic: Arc<Traffic>,
    started: Instant,
}

impl WireSource {
    /// The cloud stream's receiving side on `link`.
    pub fn new(link: &Link) -> Result<Self, holorig_link::LinkError> {
        Ok(Self {
            receiver: Arc::new(link.cloud_receiver()?),
            frame: None,
            traffic: Arc::default(),
            started: Instant::now(),
        })
    }

    /// Frames received and replaced before they were taken (newest wins), so far.
    pub fn stats(&self) -> holorig_link::StreamStats {
        self.receiver.stats()
    }

    /// Frames that did not decode, so far.
    pub fn failed(&self) -> u64 {
        self.traffic.failed.load(Ordering::Relaxed)
    }
}

impl CloudSource for WireSource {
    fn wait(&mut self, timeout: Duration) -> bool {
        self.frame = self.receiver.take_timeout(timeout);
        self.frame.is_some()
    }

    fn decode(&mut self, out: &mut FusedCloud) -> std::result::Result<(), String> {
        let Some(frame) = self.frame.take() else {
            return Err("no frame".into());
        };
        let bytes = frame.bytes();
        let h =
            holorig_wire::decode(&bytes, &mut out.cloud, &mut out.point_cameras).map_err(|e| {
                self.traffic.failed.fetch_add(1, Ordering::Relaxed);
                format!("cloud frame of {} bytes: {e}", frame.len())
            })?;
        let now = Instant::now();
        // The capture's arrival on the fusion host, where the clocks agree; a time ahead of
        // this host's clock (clocks apart) counts from now.
        let age_us = (unix_now_us() - h.meta.origin_unix_us).max(0) as u64;
        out.origin = if h.meta.origin_unix_us > 0 {
            now.checked_sub(Duration::from_micros(age_us)).or(Some(now))
        } else {
            Some(now)
        };
        out.sequence = h.meta.sequence;
        out.time_us = h.meta.time_us;
        out.cameras = usize::from(h.meta.cameras);
        out.voxel_m = h.meta.voxel_m;
        out.points_in = h.points as usize;
        self.traffic.count(frame.len(), self.started);
        Ok(())
    }
}

/// One watched host's state.
struct Peer {
    name: String,
    /// Its liveliness token, `NAME/host`.
    token: String,
    up: bool,
    seen: bool,
    losses: u64,
    down_since: Option<Instant>,
}

/// The link's report: traffic, the stream's newest-wins counters, the peers.
struct HostStatus {
    host: String,
    traffic: Arc<Traffic>,
    sender: Option<Arc<CloudSender>>,
    receiver: Option<Arc<NewestReceiver>>,
    peers: Mutex<Vec<Peer>>,
    started: Instant,
    relayed: AtomicU64,
}

impl HostStatus {
    /// Whether host `name` was seen and is away now.
    fn lost(&self, name: &str) -> bool {
        self.peers
            .lock()
            .map(|p| p.iter().any(|p| p.name == name && p.seen && !p.up))
            .unwrap_or(false)
    }
}

impl LinkStatus for HostStatus {
    fn report(&self) -> LinkReport {
        let t = &self.traffic;
        let stream = self
            .sender
            .as_ref()
            .map(|s| s.stats())
            .or_else(|| self.receiver.as_ref().map(|r| r.stats()))
            .unwrap_or_default();
        let last = t.last_ns.load(Ordering::Relaxed);
        let peers = self
            .peers
            .lock()
            .map(|p| {
                p.iter()
                    .map(|p| PeerReport {
                        host: p.name.clone(),
                        up: p.up,
                        losses: p.losses,
                        down_for_s: p.down_since.map(|d| d.elapsed().as_secs_f64()),
                    })
                    .collect()
            })
            .unwrap_or_default();
        LinkReport {
            host: self.host.clone(),
            clouds: t.clouds.load(Ordering::Relaxed),
            bytes: t.bytes.load(Ordering::Relaxed),
            replaced: stream.replaced,
            failed: t.failed.load(Ordering::Relaxed) + stream.failed,
            last_cloud_age_s: (last > 0)
                .then(|| (self.started.elapsed().as_secs_f64() - last as f64 * 1e-9).max(0.0)),
            holograms_relayed: self.relayed.load(Ordering::Relaxed),
            peers,
        }
    }
}

/// This host's side of a split rig while it runs: the link, its announcements and threads.
/// Dropping it withdraws the announcements and closes the link.
pub struct Distributed {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    _presence: Vec<Presence>,
    _link: Arc<Link>,
}

impl Drop for Distributed {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// How often the fusion host sends the slot table when nothing changed (a CGH host that
/// joins late learns it within this), and how often it looks for a change.
const TABLE_EVERY: Duration = Duration::from_millis(100);
const TABLE_POLL: Duration = Duration::from_millis(5);

/// Starts this host's part of the rig: the link, the pipeline from `prepared` (its cameras and
/// fusion on the fusion host, the link's clouds on a CGH host) with `outputs` (remote slots'
/// outputs are [`ViewerSink::Remote`]), the slot table's sender or follower, and the watch on
/// the other hosts.
pub fn start(
    rig: &Rig,
    split: &Split,
    prepared: &mut Prepared,
    outputs: Vec<ViewerSink>,
) -> Result<(RunningPipeline, Distributed)> {
    let link = Arc::new(
        Link::open_with(&split.link_config(), split.tuning())
            .map_err(|e| RigError::Refused(format!("host {}: link: {e}", split.host.name)))?,
    );
    let linked = |e: holorig_link::LinkError| {
        RigError::Refused(format!("host {}: link: {e}", split.host.name))
    };
    let (front, sender, receiver, traffic, started) = if split.is_fusion() {
        let sink = WireSink::new(&link).map_err(linked)?;
        let (sender, traffic, started) = (
            Arc::clone(&sink.sender),
            Arc::clone(&sink.traffic),
            sink.started,
        );
        let front = Front::Cameras {
            sources: std::mem::take(&mut prepared.sources),
            extrinsics: prepared.extrinsics.clone(),
            publish: Some(Box::new(sink)),
        };
        (front, Some(sender), None, traffic, started)
    } else {
        let source = WireSource::new(&link).map_err(linked)?;
        let (receiver, traffic, started) = (
            Arc::clone(&source.receiver),
            Arc::clone(&source.traffic),
            source.started,
        );
        (
            Front::Clouds(Box::new(source)),
            None,
            Some(receiver),
            traffic,
            started,
        )
    };
    // Slots computed here whose SLM hangs off another host send their frames there; slots
    // computed elsewhere whose SLM hangs off this host get theirs relayed to it.
    let geometry = crate::slm_geometry(rig);
    let mut outputs = outputs;
    let mut relays = Vec::new();
    for (k, sink) in outputs.iter_mut().enumerate() {
        match (!split.is_remote(k), split.slm_here(k)) {
            (true, false) => {
                let to = split.slm_hosts.get(k).cloned().unwrap_or_default();
                *sink = ViewerSink::Host(Box::new(LinkSlmOutput {
                    sender: link.hologram_sender(k).map_err(linked)?,
                    geometry: geometry.clone(),
                    name: format!("slot {k} on host {to}"),
                }));
            }
            (false, true) => match std::mem::replace(sink, ViewerSink::Remote) {
                ViewerSink::Host(output) => {
                    relays.push((k, output, link.hologram_receiver(k).map_err(linked)?))
                }
                _ => bail!(
                    "slms[{k}]: its holograms come from another host as frames: it cannot be fed on the GPU here"
                ),
            },
            _ => {}
        }
    }
    let mut pipeline = RunningPipeline::start_front(front, outputs, &prepared.config)
        .map_err(|e| RigError::Refused(format!("host {}: {e}", split.host.name)))?;
    let status = Arc::new(HostStatus {
        host: split.host.name.clone(),
        traffic,
        sender,
        receiver,
        peers: Mutex::new(
            split
                .peers()
                .iter()
                .map(|h| Peer {
                    name: h.name.clone(),
                    token: format!("{}/host", h.name),
                    up: false,
                    seen: false,
                    losses: 0,
                    down_since: None,
                })
                .collect(),
        ),
        started,
        relayed: AtomicU64::new(0),
    });
    pipeline.attach_link(Arc::clone(&status) as Arc<dyn LinkStatus>);

    let mut presence = vec![link.announce("host").map_err(linked)?];
    let slots = pipeline.viewer_slots();
    for k in split.local_slots(slots.slot_count()) {
        presence.push(link.announce(&format!("cgh-{k}")).map_err(linked)?);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let mut threads = Vec::new();
    let watch = link.watch().map_err(linked)?;
    let (s, st) = (Arc::clone(&stop), Arc::clone(&status));
    let lease = Duration::from_millis(split.spec.lease_ms);
    let name = split.host.name.clone();
    threads.push(spawn("link-watch", move || {
        watch_peers(&watch, &st, &s, lease, &name)
    })?);
    for (k, output, rx) in relays {
        let (s, st) = (Arc::clone(&stop), Arc::clone(&status));
        let from = split
            .spec
            .host_of_slot(k)
            .map_or(String::new(), |h| h.name.clone());
        threads.push(spawn(&format!("slm-relay-{k}"), move || {
            relay(k, output, &rx, &s, &st, &from)
        })?);
    }
    if split.is_fusion() {
        let tx = link.viewer_sender().map_err(linked)?;
        let s = Arc::clone(&stop);
        threads.push(spawn("link-viewers-tx", move || {
            send_table(&slots, &tx, &s)
        })?);
    } else {
        let rx = link.viewer_receiver().map_err(linked)?;
        let s = Arc::clone(&stop);
        threads.push(spawn("link-viewers-rx", move || {
            follow_table(&slots, &rx, &s)
        })?);
    }
    Ok((
        pipeline,
        Distributed {
            stop,
            threads,
            _presence: presence,
            _link: link,
        },
    ))
}

/// Slot K's SLM on another host: each frame encoded and sent there (newest wins).
struct LinkSlmOutput {
    sender: CloudSender,
    geometry: SlmGeometry,
    name: String,
}

impl SlmOutput for LinkSlmOutput {
    fn geometry(&self) -> &SlmGeometry {
        &self.geometry
    }

    fn present(&mut self, frame: &SlmFrame) -> std::result::Result<(), SlmError> {
        self.check_frame(&self.name, frame)?;
        let mut bytes = self.sender.buffer();
        holorig_wire::encode_slm_frame(frame, &mut bytes).map_err(|e| SlmError::Io {
            output: self.name.clone(),
            message: e.to_string(),
        })?;
        self.sender.send(bytes);
        Ok(())
    }
}

/// Slot `k`'s holograms from host `from` shown on this host's SLM `output`; the SLM is told
/// (logged once) when that host goes away, and keeps showing the last hologram.
fn relay(
    k: usize,
    mut output: Box<dyn SlmOutput>,
    rx: &NewestReceiver,
    stop: &AtomicBool,
    status: &HostStatus,
    from: &str,
) {
    let mut frame = SlmFrame::default();
    let (mut told, mut failures) = (false, 0u64);
    while !stop.load(Ordering::Acquire) {
        if let Some(f) = rx.take_timeout(Duration::from_millis(50)) {
            let shown = holorig_wire::decode_slm_frame(&f.bytes(), &mut frame)
                .map_err(|e| e.to_string())
                .and_then(|()| output.present(&frame).map_err(|e| e.to_string()));
            match shown {
                Ok(()) => {
                    status.relayed.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    failures += 1;
                    if failures.is_power_of_two() {
                        tracing::warn!(
                            failures,
                            "viewer slot {k}: a hologram from {from} not shown: {e}"
                        );
                    }
                }
            }
        }
        let lost = status.lost(from);
        if lost && !told {
            tracing::error!(
                "viewer slot {k}: its holograms' host {from} is gone: its SLM keeps showing the last one"
            );
        } else if !lost && told {
            tracing::warn!("viewer slot {k}: holograms from {from} again");
        }
        told = lost;
    }
}

fn spawn(name: &str, body: impl FnOnce() + Send + 'static) -> Result<JoinHandle<()>> {
    Ok(std::thread::Builder::new().name(name.into()).spawn(body)?)
}

/// The fusion host's slot table to the CGH hosts: at once on a change, else every
/// [`TABLE_EVERY`].
fn send_table(slots: &ViewerSlots, tx: &holorig_link::ViewerSender, stop: &AtomicBool) {
    let mut last: Vec<SlotState> = Vec::new();
    let mut sent_at: Option<Instant> = None;
    let mut sequence = 0u64;
    let mut bytes = Vec::new();
    while !stop.load(Ordering::Acquire) {
        let now: Vec<SlotState> = slots
            .list()
            .iter()
            .map(|s| SlotState {
                active: s.active,
                generation: s.generation,
                position_m: s.position_m.to_array(),
            })
            .collect();
        if now != last || sent_at.is_none_or(|t| t.elapsed() >= TABLE_EVERY) {
            sequence += 1;
            // Positions are validated finite where they are set: encoding cannot fail.
            if holorig_wire::encode_viewers(sequence, &now, &mut bytes).is_ok()
                && let Err(e) = tx.send(bytes.clone())
            {
                tracing::warn!("viewer table not sent: {e}");
            }
            last = now;
            sent_at = Some(Instant::now());
        }
        std::thread::sleep(TABLE_POLL);
    }
}

/// A CGH host's slots following the fusion host's table.
fn follow_table(slots: &ViewerSlots, rx: &NewestReceiver, stop: &AtomicBool) {
    let mut table = Vec::new();
    let mut refused = 0u64;
    while !stop.load(Ordering::Acquire) {
        let Some(bytes) = rx.take_timeout(Duration::from_millis(50)) else {
            continue;
        };
        if let Err(e) = holorig_wire::decode_viewers(&bytes.bytes(), &mut table) {
            refused += 1;
            if refused.is_power_of_two() {
                tracing::warn!(refused, "a viewer table was refused: {e}");
            }
            continue;
        }
        for (k, s) in table.iter().enumerate() {
            let p = s.active.then(|| glam::DVec3::from_array(s.position_m));
            if let Err(e) = slots.mirror(k, p, s.generation) {
                tracing::warn!("viewer table, slot {k}: {e}");
            }
        }
    }
}

/// Watches the hosts this one depends on or serves: a loss and a return are logged once each
/// and kept for the report; a host not seen within two leases of the start is logged once.
fn watch_peers(
    watch: &HostWatch,
    status: &HostStatus,
    stop: &AtomicBool,
    lease: Duration,
    me: &str,
) {
    let started = Instant::now();
    let mut late_logged = false;
    while !stop.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(50));
        let live = watch.live();
        let Ok(mut peers) = status.peers.lock() else {
            return;
        };
        for p in peers.iter_mut() {
            let up = live.iter().any(|t| t == &p.token);
            match (p.up, up) {
                (false, true) => {
                    if p.seen {
                        let away = p.down_since.map_or(0.0, |d| d.elapsed().as_secs_f64());
                        tracing::warn!(host = %p.name, "host {} is back after {away:.1} s", p.name);
                    } else {
                        tracing::info!(host = %p.name, "host {} joined", p.name);
                    }
                    p.seen = true;
                    p.down_since = None;
                }
                (true, false) => {
                    p.losses += 1;
                    p.down_since = Some(Instant::now());
                    tracing::error!(
                        host = %p.name,
                        losses = p.losses,
                        "host {} lost (no liveliness within the {} ms lease); {me} goes on",
                        p.name,
                        lease.as_millis()
                    );
                }
                _ => {}
            }
            p.up = up;
            if !p.seen && p.down_since.is_none() {
                p.down_since = Some(started);
            }
        }
        if !late_logged && started.elapsed() > 2 * lease + Duration::from_secs(3) {
            late_logged = true;
            for p in peers.iter().filter(|p| !p.seen) {
                tracing::warn!(host = %p.name, "host {} has not appeared yet", p.name);
            }
        }
    }
}
