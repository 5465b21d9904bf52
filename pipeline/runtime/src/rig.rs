//! The whole chain wired up: sources -> capture sets -> fusion -> per viewer (map, cull,
//! weight, CGH, encode) -> SLM outputs, each stage on its own thread.

use crate::camera::{CameraCounters, CameraFaults, CameraThread};
use crate::clock::{ClockError, ClockEstimate};
use crate::fuse::{CameraModel, FusedCloud, Fuser, FusionConfig};
use crate::group::{CaptureMsg, CaptureSet, GroupStats, Grouper, GroupingConfig};
use crate::link::Link;
use crate::remote::{CloudSink, CloudSource, Front, LinkReport, LinkStatus};
use crate::runtime::{Runtime, Stage, StageError, StageReport, Timed};
use crate::viewer::{FieldUpdates, HologramConfig, HologramWorker, ViewerConfig};
use holorig_cgh::{AutoChoice, DeviceDisplay, EngineFactory};
use holorig_core::camera::DepthCorrection;
use holorig_core::capture::{Capture, ColorImage, DepthImage};
use holorig_core::cloud::PointCloud;
use holorig_core::pool::{Pool, Pooled, SharedPool};
use holorig_core::slm::{SlmFrame, SlmOutput};
use holorig_core::source::{RgbdSource, SourceError};
use holorig_core::transform::RigidTransform;
use holorig_core::viewer::{PositionError, check_viewer_position};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Everything the chain needs besides its devices.
#[derive(Clone, Debug)]
pub struct PipelineConfig {
    /// Capture-set grouping.
    pub grouping: GroupingConfig,
    /// Fusion.
    pub fusion: FusionConfig,
    /// Depth frames of the empty scene, per camera (index = camera; empty = none), from which
    /// each camera's background model is learned at start.
    pub backgrounds: Vec<Vec<DepthImage>>,
    /// Each camera's depth error as its calibration measured it (index = camera; empty =
    /// none), taken out of its depth as the fusion unprojects it.
    pub depth_corrections: Vec<DepthCorrection>,
    /// Hologram computation and encoding (all viewers).
    pub hologram: HologramConfig,
    /// The viewers at start, one SLM output each (outputs `0..viewers.len()`).
    pub viewers: Vec<ViewerConfig>,
    /// SLM outputs beyond `viewers` (the last `idle_slots` outputs) that start idle: they
    /// compute and show nothing until [`RunningPipeline::add_viewer`] puts a viewer there.
    pub idle_slots: usize,
    /// Capacity of every link between stages.
    pub queue_depth: usize,
    /// How long a source thread waits for one capture before checking for a stop request.
    pub capture_timeout: Duration,
    /// Threads of the CGH pool beside the per-viewer stage threads (0 = cores - 1).
    pub cgh_helper_threads: usize,
    /// Threads of the fusion's pool, its stage thread included (0 = one per core).
    pub fusion_threads: usize,
    /// The order the sources are started in (camera indices; wired-sync subordinates before
    /// their master); empty = index order.
    pub start_order: Vec<usize>,
    /// Where the holograms are computed: the factory makes each viewer's engine
    /// ([`holorig_cgh::CpuEngines`] for the CPU).
    pub engines: Arc<dyn EngineFactory>,
}

/// Why the pipeline could not start.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The configuration does not fit the devices.
    #[error("pipeline configuration: {0}")]
    Config(String),
    /// A source failed to start.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// A thread could not be spawned.
    #[error("could not start a thread: {0}")]
    Thread(#[from] std::io::Error),
}

/// Why a viewer could not be added, moved or removed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ViewerError {
    /// No slot with that index.
    #[error("viewer slot {slot}: the pipeline has {slots} slots (0 to {})", slots.saturating_sub(1))]
    NoSuchSlot {
        /// The slot asked for.
        slot: usize,
        /// Slots there are.
        slots: usize,
    },
    /// The slot has no viewer.
    #[error("viewer slot {slot} is idle (no viewer there)")]
    Idle {
        /// The slot.
        slot: usize,
    },
    /// Every slot has a viewer.
    #[error("no idle viewer slot: all {slots} SLM outputs have a viewer")]
    NoFreeSlot {
        /// Slots there are.
        slots: usize,
    },
    /// A position that is not a viewer's ([`check_viewer_position`]).
    #[error("position [{}, {}, {}] m: {reason}", .position_m[0], .position_m[1], .position_m[2])]
    Position {
        /// The position refused, world metres.
        position_m: [f64; 3],
        /// What is wrong with it.
        reason: PositionError,
    },
}

/// The one rule for every path that sets a viewer's position.
fn check_position(p: glam::DVec3) -> Result<(), ViewerError> {
    check_viewer_position(p.to_array()).map_err(|reason| ViewerError::Position {
        position_m: p.to_array(),
        reason,
    })
}

impl Timed for CaptureMsg {
    fn origin(&self) -> Option<Instant> {
        Some(self.arrived)
    }
}

impl Timed for Pooled<CaptureSet> {
    fn origin(&self) -> Option<Instant> {
        self.origin
    }
}

impl Timed for Arc<FusedCloud> {
    fn origin(&self) -> Option<Instant> {
        self.origin
    }
}

/// An SLM frame on its way to the output.
#[derive(Default)]
pub struct FrameMsg {
    /// The frame.
    pub frame: SlmFrame,
    /// When its capture set's first frame arrived.
    pub origin: Option<Instant>,
}

impl Timed for Pooled<FrameMsg> {
    fn origin(&self) -> Option<Instant> {
        self.origin
    }
}

/// Totals of what the CGH stages computed and skipped.
#[derive(Default)]
pub struct CghCounters {
    /// Holograms computed (all viewers).
    pub holograms: AtomicU64,
    /// Point-pixel pairs evaluated.
    pub point_pixels: AtomicU64,
    /// Points given to the viewer stages.
    pub points_in: AtomicU64,
    /// Points dropped by back-face selection.
    pub culled_backface: AtomicU64,
    /// Points dropped as hidden by the occlusion cull.
    pub culled_occlusion: AtomicU64,
    /// Points with zero amplitude in a channel.
    pub skipped_dark: AtomicU64,
    /// Points whose zone misses the hologram.
    pub skipped_outside: AtomicU64,
    /// Nanoseconds spent inside the CGH stages.
    pub busy_ns: AtomicU64,
    /// Points in the fused clouds handed to the viewers, all capture sets (fusion's output).
    pub fused_points: AtomicU64,
    /// Fused points whose normal came from their camera's viewing ray (none estimable from
    /// their neighbours), all capture sets.
    pub normals_from_ray: AtomicU64,
    /// Hologram planes whose kept field was already up to date.
    pub fields_unchanged: AtomicU64,
    /// Hologram planes updated incrementally.
    pub fields_incremental: AtomicU64,
    /// Hologram planes computed in full.
    pub fields_full: AtomicU64,
    /// Hologram planes computed in full by a kept field on standby (no diff).
    pub fields_standby: AtomicU64,
    /// The least drift PSNR bound a measuring kept field has measured, dB.
    pub drift_psnr_db: Mutex<Option<f64>>,
    /// Points added to kept fields.
    pub points_added: AtomicU64,
    /// Points removed from kept fields.
    pub points_removed: AtomicU64,
    /// Fused clouds a CGH stage dropped uncomputed because its slot had gone idle.
    pub idle_dropped: AtomicU64,
    /// Viewers added at run time ([`RunningPipeline::add_viewer`]).
    pub viewers_added: AtomicU64,
    /// Viewers removed at run time ([`RunningPipeline::remove_viewer`]).
    pub viewers_removed: AtomicU64,
}

#[derive(Default)]
struct GroupCounters {
    complete: AtomicU64,
    incomplete_emitted: AtomicU64,
    incomplete_dropped: AtomicU64,
    late: AtomicU64,
    duplicate: AtomicU64,
    unknown_camera: AtomicU64,
    filled: AtomicU64,
    warm_up: AtomicU64,
    resynced: AtomicU64,
    resumed: AtomicU64,
    /// The clock estimate, stored once when the warm-up ends.
    clock: Mutex<Option<Result<ClockEstimate, ClockError>>>,
}

impl GroupCounters {
    fn store(&self, s: GroupStats) {
        self.complete.store(s.complete, Ordering::Relaxed);
        self.incomplete_emitted
            .store(s.incomplete_emitted, Ordering::Relaxed);
        self.incomplete_dropped
            .store(s.incomplete_dropped, Ordering::Relaxed);
        self.late.store(s.late, Ordering::Relaxed);
        self.duplicate.store(s.duplicate, Ordering::Relaxed);
        self.unknown_camera
            .store(s.unknown_camera, Ordering::Relaxed);
        self.filled.store(s.filled, Ordering::Relaxed);
        self.warm_up.store(s.warm_up, Ordering::Relaxed);
        self.resynced.store(s.resynced, Ordering::Relaxed);
        self.resumed.store(s.resumed, Ordering::Relaxed);
    }

    /// Keep the grouper's clock estimate once it exists (one clone, once).
    fn store_clock(&self, g: &Grouper) {
        if let Some(c) = g.clock()
            && let Ok(mut slot) = self.clock.try_lock()
            && slot.is_none()
        {
            *slot = Some(c.clone());
        }
    }

    fn load(&self) -> GroupStats {
        GroupStats {
            complete: self.complete.load(Ordering::Relaxed),
            incomplete_emitted: self.incomplete_emitted.load(Ordering::Relaxed),
            incomplete_dropped: self.incomplete_dropped.load(Ordering::Relaxed),
            late: self.late.load(Ordering::Relaxed),
            duplicate: self.duplicate.load(Ordering::Relaxed),
            unknown_camera: self.unknown_camera.load(Ordering::Relaxed),
            filled: self.filled.load(Ordering::Relaxed),
            warm_up: self.warm_up.load(Ordering::Relaxed),
            resynced: self.resynced.load(Ordering::Relaxed),
            resumed: self.resumed.load(Ordering::Relaxed),
        }
    }
}

struct GroupStage {
    grouper: Grouper,
    out: Arc<Link<Pooled<CaptureSet>>>,
    counters: Arc<GroupCounters>,
}

impl Stage for GroupStage {
    type Input = CaptureMsg;

    fn process(&mut self, input: CaptureMsg) -> Result<(), StageError> {
        let out = &self.out;
        let mut emit = |s: Pooled<CaptureSet>| out.push(s);
        self.grouper.push(input, &mut emit);
        self.grouper.poll(Instant::now(), &mut emit);
        self.counters.store(self.grouper.stats());
        self.counters.store_clock(&self.grouper);
        Ok(())
    }

    fn idle(&mut self) {
        let out = &self.out;
        self.grouper.poll(Instant::now(), &mut |s| out.push(s));
        self.counters.store(self.grouper.stats());
        self.counters.store_clock(&self.grouper);
    }

    fn stop(&mut self) {
        let out = &self.out;
        self.grouper.flush_all(&mut |s| out.push(s));
        self.counters.store(self.grouper.stats());
        self.out.close();
    }
}

/// The latest fused cloud and, once asked for, one capture set, kept for the preview without
/// ever blocking the pipeline: the cloud is the viewers' own shared buffer (no copy), the
/// capture set is copied once.
#[derive(Default)]
struct CloudTap {
    cloud: Mutex<Option<Arc<FusedCloud>>>,
    /// Set by [`RunningPipeline::snapshot_next_set`]; the fusion stage copies the next
    /// complete set into `captures` and clears it.
    want_set: AtomicBool,
    captures: Mutex<Option<CaptureSnapshot>>,
}

/// One capture set's frames, copied out of the pipeline for a preview.
#[derive(Clone, Debug, Default)]
pub struct CaptureSnapshot {
    /// The capture set's sequence number.
    pub sequence: u64,
    /// Per camera (index = camera), its capture in the set, if it had one.
    pub captures: Vec<Option<Capture>>,
}

impl CloudTap {
    fn offer(&self, cloud: &Arc<FusedCloud>) {
        // try_lock: a reader holding the lock misses one cloud, the stage never waits. The
        // cloud replaced is only released here (its buffer stays in the fusion's ring).
        if let Ok(mut slot) = self.cloud.try_lock() {
            *slot = Some(Arc::clone(cloud));
        }
    }

    fn offer_set(&self, set: &CaptureSet) {
        if !self.want_set.load(Ordering::Relaxed) {
            return;
        }
        // A complete set is what the preview wants; an incomplete one is kept only until a
        // complete one comes (a short run may never see one), and copied at most once.
        let complete = set.captures.iter().all(Option::is_some);
        if let Ok(mut slot) = self.captures.try_lock()
            && (complete || slot.is_none())
        {
            *slot = Some(CaptureSnapshot {
                sequence: set.sequence,
                captures: set.captures.iter().map(|c| c.as_deref().cloned()).collect(),
            });
            if complete {
                self.want_set.store(false, Ordering::Relaxed);
            }
        }
    }
}

/// A fused cloud's way to this host's CGH stages, the preview's tap and the other hosts.
struct FanOut {
    /// Per viewer slot (index = slot), its CGH stage's link (`None`: computed on another host).
    out: Vec<Option<Arc<Link<Arc<FusedCloud>>>>>,
    slots: Vec<Arc<ViewerSlot>>,
    /// The publish stage's link, on a fusion host with CGH hosts.
    publish: Option<Arc<Link<Arc<FusedCloud>>>>,
    tap: Arc<CloudTap>,
    counters: Arc<CghCounters>,
}

impl FanOut {
    fn send(&self, fused: &Arc<FusedCloud>) {
        self.tap.offer(fused);
        self.counters
            .fused_points
            .fetch_add(fused.cloud.len() as u64, Ordering::Relaxed);
        for (link, slot) in self.out.iter().zip(&self.slots) {
            // An idle slot is sent nothing: its CGH stage computes nothing.
            if let Some(link) = link
                && slot.is_active()
            {
                link.push(Arc::clone(fused));
            }
        }
        if let Some(p) = &self.publish {
            p.push(Arc::clone(fused));
        }
    }

    fn close(&self) {
        self.out.iter().flatten().for_each(|l| l.close());
        if let Some(p) = &self.publish {
            p.close();
        }
    }
}

struct FuseStage {
    fuser: Fuser,
    /// The fused clouds, shared by every viewer and the tap.
    clouds: SharedPool<FusedCloud>,
    fan: FanOut,
    /// Capture sets the change test let through unfused (a copy of [`Fuser::skipped`]).
    skipped: Arc<AtomicU64>,
}

impl Stage for FuseStage {
    type Input = Pooled<CaptureSet>;

    fn process(&mut self, set: Pooled<CaptureSet>) -> Result<(), StageError> {
        let fuser = &mut self.fuser;
        let skipped_before = fuser.skipped();
        let mut from_ray = 0;
        let fused = self.clouds.fill(|out| {
            from_ray = fuser.fuse(&set, out).viewing_ray_normals as u64;
        });
        // A skipped set hands back the last report: its points were counted then.
        if self.fuser.skipped() == skipped_before {
            self.fan
                .counters
                .normals_from_ray
                .fetch_add(from_ray, Ordering::Relaxed);
        }
        self.skipped.store(self.fuser.skipped(), Ordering::Relaxed);
        self.fan.tap.offer_set(&set);
        drop(set);
        self.fan.send(&fused);
        Ok(())
    }

    fn stop(&mut self) {
        self.fan.close();
    }
}

/// The fusion host's stage that hands each fused cloud to the CGH hosts' link.
struct PublishStage {
    sink: Box<dyn CloudSink>,
}

impl Stage for PublishStage {
    type Input = Arc<FusedCloud>;

    fn process(&mut self, cloud: Arc<FusedCloud>) -> Result<(), StageError> {
        self.sink.publish(&cloud).map_err(StageError)
    }
}

/// A CGH host's thread in place of cameras and fusion: clouds from the link, decoded into the
/// shared ring and fanned out like the fusion's.
fn receive_clouds(
    mut source: Box<dyn CloudSource>,
    mut clouds: SharedPool<FusedCloud>,
    fan: FanOut,
    stop: &AtomicBool,
    m: &crate::metrics::StageMetrics,
) {
    let mut failures = 0u64;
    while !stop.load(Ordering::Acquire) {
        if !source.wait(Duration::from_millis(20)) {
            continue;
        }
        let t0 = Instant::now();
        let mut result = Ok(());
        let fused = clouds.fill(|out| result = source.decode(out));
        match result {
            Ok(()) => {
                fan.send(&fused);
                crate::metrics::StageMetrics::add(&m.processed, 1);
                let t1 = Instant::now();
                m.process_time.record(t1 - t0);
                if let Some(o) = fused.origin {
                    m.latency.record(t1.saturating_duration_since(o));
                }
            }
            Err(e) => {
                crate::metrics::StageMetrics::add(&m.errors, 1);
                failures += 1;
                if failures.is_power_of_two() {
                    tracing::warn!(failures, "a cloud frame was refused: {e}");
                }
            }
        }
    }
    fan.close();
}

/// A viewer position that another thread may change while its CGH stage runs: world metres as
/// f64 bits, so the stage reads it without a lock or an allocation.
#[derive(Default)]
struct SharedPosition([AtomicU64; 3]);

impl SharedPosition {
    fn store(&self, p: glam::DVec3) {
        for (a, v) in self.0.iter().zip(p.to_array()) {
            a.store(v.to_bits(), Ordering::Relaxed);
        }
    }

    fn load(&self) -> glam::DVec3 {
        glam::DVec3::from_array(std::array::from_fn(|i| {
            f64::from_bits(self.0[i].load(Ordering::Relaxed))
        }))
    }
}

/// One SLM output's viewer slot, shared by the control side ([`RunningPipeline::add_viewer`]
/// and friends) and the slot's stages, lock-free: the CGH stage reads it per hologram.
struct ViewerSlot {
    position: SharedPosition,
    /// [`SLOT_IDLE`], [`SLOT_CLAIMED`] (being set up by an add) or [`SLOT_ACTIVE`].
    state: AtomicU8,
    /// Bumped on every add and remove: a CGH stage that sees a new value starts its viewer
    /// afresh (its kept incremental fields belong to the viewer before).
    generation: AtomicU64,
    /// With `method = "auto"`: the CGH stage's latest choice (written when it changes).
    auto: Mutex<Option<AutoChoice>>,
}

const SLOT_IDLE: u8 = 0;
const SLOT_CLAIMED: u8 = 1;
const SLOT_ACTIVE: u8 = 2;

impl ViewerSlot {
    /// A slot with a viewer at `position_m` (world metres), or an idle one.
    fn new(position_m: Option<glam::DVec3>) -> Self {
        let slot = Self {
            position: SharedPosition::default(),
            state: AtomicU8::new(SLOT_IDLE),
            generation: AtomicU64::new(0),
            auto: Mutex::new(None),
        };
        if let Some(p) = position_m {
            slot.position.store(p);
            slot.state.store(SLOT_ACTIVE, Ordering::Release);
        }
        slot
    }

    fn is_active(&self) -> bool {
        self.state.load(Ordering::Acquire) == SLOT_ACTIVE
    }
}

/// The viewer slots of a running pipeline, one per SLM output: a cheap handle (clone it) that
/// adds, moves and removes viewers from any thread, lock-free. Once the pipeline has stopped,
/// changes have no effect.
#[derive(Clone)]
pub struct ViewerSlots {
    slots: Arc<Vec<Arc<ViewerSlot>>>,
    counters: Arc<CghCounters>,
}

impl ViewerSlots {
    /// Move the viewer in slot `k` to `position_m` (world metres, finite) while the pipeline
    /// runs: its CGH stage uses it from its next hologram on. Errors: no slot `k`, the slot is
    /// idle, a non-finite position.
    pub fn set_position(&self, k: usize, position_m: glam::DVec3) -> Result<(), ViewerError> {
        let slot = self.slot(k)?;
        check_position(position_m)?;
        if !slot.is_active() {
            return Err(ViewerError::Idle { slot: k });
        }
        slot.position.store(position_m);
        Ok(())
    }

    /// Put a viewer at `position_m` (world metres, finite) into the first idle slot; its SLM
    /// output shows its holograms from the next capture set on. Returns the slot. Errors: a
    /// non-finite position, no idle slot.
    pub fn add(&self, position_m: glam::DVec3) -> Result<usize, ViewerError> {
        check_position(position_m)?;
        for (k, slot) in self.slots.iter().enumerate() {
            // Claimed first, so that two adds never take the same slot and the CGH stage never
            // sees the slot active with the position of the viewer before.
            if slot
                .state
                .compare_exchange(SLOT_IDLE, SLOT_CLAIMED, Ordering::AcqRel, Ordering::Relaxed)
                .is_ok()
            {
                slot.position.store(position_m);
                slot.generation.fetch_add(1, Ordering::AcqRel);
                slot.state.store(SLOT_ACTIVE, Ordering::Release);
                self.counters.viewers_added.fetch_add(1, Ordering::Relaxed);
                return Ok(k);
            }
        }
        Err(ViewerError::NoFreeSlot {
            slots: self.slots.len(),
        })
    }

    /// Take the viewer out of slot `k`: the slot goes idle (computes nothing; its SLM output
    /// keeps its last frame). Errors: no slot `k`, the slot is idle already.
    pub fn remove(&self, k: usize) -> Result<(), ViewerError> {
        let slot = self.slot(k)?;
        slot.state
            .compare_exchange(SLOT_ACTIVE, SLOT_IDLE, Ordering::AcqRel, Ordering::Relaxed)
            .map_err(|_| ViewerError::Idle { slot: k })?;
        slot.generation.fetch_add(1, Ordering::AcqRel);
        self.counters
            .viewers_removed
            .fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Every viewer slot (one per SLM output, in output order): active or idle, and where.
    pub fn list(&self) -> Vec<ViewerSlotInfo> {
        self.slots
            .iter()
            .enumerate()
            .map(|(k, s)| ViewerSlotInfo {
                slot: k,
                active: s.is_active(),
                position_m: s.position.load(),
                generation: s.generation.load(Ordering::Acquire),
                auto: s.auto.lock().ok().and_then(|a| *a),
            })
            .collect()
    }

    /// Make slot `k` what another host says it is: a viewer at `position` (world metres) or
    /// idle (`None`), with that host's `generation` (a new one starts the viewer afresh here
    /// too). For a CGH host following the fusion host's slots; counts no add or remove.
    pub fn mirror(
        &self,
        k: usize,
        position: Option<glam::DVec3>,
        generation: u64,
    ) -> Result<(), ViewerError> {
        let slot = self.slot(k)?;
        if let Some(p) = position {
            check_position(p)?;
            // Position and generation before the state: the CGH stage never sees the slot
            // active with the viewer before's.
            slot.position.store(p);
            slot.generation.store(generation, Ordering::Release);
            slot.state.store(SLOT_ACTIVE, Ordering::Release);
        } else {
            slot.state.store(SLOT_IDLE, Ordering::Release);
            slot.generation.store(generation, Ordering::Release);
        }
        Ok(())
    }

    /// Viewer slots, active or idle (= SLM outputs).
    pub fn slot_count(&self) -> usize {
        self.slots.len()
    }

    /// Viewers the pipeline computes holograms for now (active slots).
    pub fn active(&self) -> usize {
        self.slots.iter().filter(|s| s.is_active()).count()
    }

    fn slot(&self, k: usize) -> Result<&ViewerSlot, ViewerError> {
        self.slots
            .get(k)
            .map(|s| &**s)
            .ok_or(ViewerError::NoSuchSlot {
                slot: k,
                slots: self.slots.len(),
            })
    }
}

/// One viewer slot as [`ViewerSlots::list`] lists it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewerSlotInfo {
    /// The slot (= its SLM output's index).
    pub slot: usize,
    /// A viewer is there (false: idle, computing and showing nothing).
    pub active: bool,
    /// The viewer's position, world metres (an idle slot: its last viewer's, or zero).
    pub position_m: glam::DVec3,
    /// Bumped on every add and remove of the slot's viewer.
    pub generation: u64,
    /// With `method = "auto"`: what its engine computes with, and why (`None` before the first
    /// hologram, and with the other methods).
    pub auto: Option<AutoChoice>,
}

/// Where a viewer slot's holograms go.
pub enum ViewerSink {
    /// Encoded into host frames that a display stage hands to the SLM output.
    Host(Box<dyn SlmOutput>),
    /// Computed, encoded and shown on a device (a GPU whose window is the SLM): no frame
    /// comes back, and the slot has no display stage.
    Device(Box<dyn DeviceDisplay>),
    /// Computed and shown by another host of the rig: this host keeps the slot's state (and
    /// tells that host about it) but runs no stage for it.
    Remote,
}

impl From<Box<dyn SlmOutput>> for ViewerSink {
    fn from(output: Box<dyn SlmOutput>) -> Self {
        Self::Host(output)
    }
}

impl ViewerSink {
    /// A host output replaced by `f(output)` (a wrapper); a device sink as it is.
    pub fn map_host(self, f: impl FnOnce(Box<dyn SlmOutput>) -> Box<dyn SlmOutput>) -> Self {
        match self {
            Self::Host(o) => Self::Host(f(o)),
            d => d,
        }
    }
}

impl std::fmt::Debug for ViewerSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Host(o) => write!(f, "Host({:?})", o.geometry()),
            Self::Device(d) => write!(f, "Device({})", d.describe()),
            Self::Remote => write!(f, "Remote"),
        }
    }
}

/// A CGH stage's link to its display stage.
type FrameLink = Arc<Link<Pooled<FrameMsg>>>;

struct CghStage {
    worker: HologramWorker,
    slot: Arc<ViewerSlot>,
    /// The slot's generation the worker's state belongs to.
    generation: u64,
    index: usize,
    /// The frames and the display stage's link (`None`: shown on the worker's device).
    to_display: Option<(Pool<FrameMsg>, FrameLink)>,
    counters: Arc<CghCounters>,
}

impl Stage for CghStage {
    type Input = Arc<FusedCloud>;

    fn process(&mut self, fused: Arc<FusedCloud>) -> Result<(), StageError> {
        let t0 = Instant::now();
        // A cloud queued before the slot's viewer was removed is dropped uncomputed.
        if !self.slot.is_active() {
            self.counters.idle_dropped.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        let generation = self.slot.generation.load(Ordering::Acquire);
        if generation != self.generation {
            self.generation = generation;
            self.worker.reset();
        }
        let position = self.slot.position.load();
        if position != self.worker.viewer().position_m {
            self.worker.set_position(position);
        }
        let located = |e| {
            StageError(format!(
                "viewer {}: capture set {}: {e}",
                self.index, fused.sequence
            ))
        };
        let (stats, msg) = match &self.to_display {
            Some((frames, _)) => {
                let mut msg = frames.get();
                msg.origin = fused.origin;
                let stats = self
                    .worker
                    .render(&fused, self.index, &mut msg.frame)
                    .map_err(located)?;
                (stats, Some(msg))
            }
            None => (self.worker.show(&fused).map_err(located)?, None),
        };
        let c = &self.counters;
        c.holograms.fetch_add(1, Ordering::Relaxed);
        c.point_pixels
            .fetch_add(stats.point_pixels, Ordering::Relaxed);
        c.points_in
            .fetch_add(stats.points_in as u64, Ordering::Relaxed);
        c.culled_backface
            .fetch_add(stats.culled_backface as u64, Ordering::Relaxed);
        c.culled_occlusion
            .fetch_add(stats.culled_occlusion as u64, Ordering::Relaxed);
        c.skipped_dark
            .fetch_add(stats.skipped_dark as u64, Ordering::Relaxed);
        c.skipped_outside
            .fetch_add(stats.skipped_outside as u64, Ordering::Relaxed);
        let u = &stats.updates;
        c.fields_unchanged.fetch_add(u.unchanged, Ordering::Relaxed);
        c.fields_incremental
            .fetch_add(u.incremental, Ordering::Relaxed);
        c.fields_full.fetch_add(u.full, Ordering::Relaxed);
        c.fields_standby.fetch_add(u.standby, Ordering::Relaxed);
        if let Some(db) = stats.drift_psnr_db
            && let Ok(mut least) = c.drift_psnr_db.lock()
        {
            *least = Some(least.map_or(db, |l| l.min(db)));
        }
        c.points_added.fetch_add(u.points_added, Ordering::Relaxed);
        c.points_removed
            .fetch_add(u.points_removed, Ordering::Relaxed);
        c.busy_ns
            .fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        if let Some(choice) = stats.auto
            && let Ok(mut a) = self.slot.auto.lock()
            && *a != Some(choice)
        {
            *a = Some(choice);
        }
        if let (Some(msg), Some((_, out))) = (msg, &self.to_display) {
            out.push(msg);
        }
        Ok(())
    }

    /// After a panic mid-render the kept incremental fields may hold half an update: the next
    /// hologram is computed in full.
    fn restart(&mut self) {
        self.worker.reset();
    }

    fn stop(&mut self) {
        if let Some((_, out)) = &self.to_display {
            out.close();
        }
    }
}

struct DisplayStage {
    output: Box<dyn SlmOutput>,
}

impl Stage for DisplayStage {
    type Input = Pooled<FrameMsg>;

    fn process(&mut self, msg: Pooled<FrameMsg>) -> Result<(), StageError> {
        self.output
            .present(&msg.frame)
            .map_err(|e| StageError(e.to_string()))
    }
}

/// Buffer pools of the chain (for reports and the bounded-memory checks).
pub struct PoolStats {
    /// Capture buffers made.
    pub captures_created: usize,
    /// Fused clouds made (one set of buffers, shared by the viewers and the preview).
    pub clouds_created: usize,
    /// SLM frames made.
    pub frames_created: usize,
}

/// Everything a run reports.
#[derive(Clone, Debug)]
pub struct PipelineReport {
    /// Per stage, in pipeline order.
    pub stages: Vec<StageReport>,
    /// Capture-set grouping.
    pub grouping: GroupStats,
    /// Holograms computed, all viewers.
    pub holograms: u64,
    /// Point-pixel pairs evaluated by the CGH.
    pub point_pixels: u64,
    /// Seconds spent in CGH stages.
    pub cgh_busy_s: f64,
    /// Points dropped by back-face selection, all holograms.
    pub culled_backface: u64,
    /// Points dropped as hidden by the occlusion cull, all holograms.
    pub culled_occlusion: u64,
    /// Points given to the viewer stages, all holograms.
    pub viewer_points_in: u64,
    /// Points the fusion put out, all capture sets.
    pub fused_points: u64,
    /// Of those, points whose normal came from their camera's viewing ray (their neighbours
    /// gave none), all capture sets.
    pub fusion_normals_from_ray: u64,
    /// Wall time since start, seconds.
    pub elapsed_s: f64,
    /// The clock offsets estimated by the grouper's warm-up (`None` with given offsets, or
    /// while the warm-up lasts).
    pub clock: Option<Result<ClockEstimate, ClockError>>,
    /// Per camera: times its device was reacquired after it was lost.
    pub reacquired: Vec<u64>,
    /// Per camera: its faults (errors, timeouts, rejected captures, stalls, restarts,
    /// reacquisitions).
    pub cameras: Vec<CameraFaults>,
    /// Threads still running at the stop deadline, left detached (empty while running and
    /// after a clean stop).
    pub stuck_threads: Vec<String>,
    /// Capture sets not fused because no camera saw a change ([`FusionConfig::change`]).
    pub fusion_sets_skipped: u64,
    /// How the hologram planes' fields were brought up to date, all viewers
    /// ([`HologramConfig::incremental`]).
    pub field_updates: FieldUpdates,
    /// The least drift PSNR bound measured by a kept field (`incremental = "auto"`), dB.
    pub incremental_drift_psnr_db: Option<f64>,
    /// Viewers added while running ([`RunningPipeline::add_viewer`]).
    pub viewers_added: u64,
    /// Viewers removed while running ([`RunningPipeline::remove_viewer`]).
    pub viewers_removed: u64,
    /// Per viewer slot, with `method = "auto"`: what its engine computes with, its measured
    /// error and time (`None` before its first hologram, and with the other methods).
    pub auto: Vec<Option<AutoChoice>>,
    /// The link to the rig's other hosts (`None`: a rig in one process).
    pub link: Option<LinkReport>,
}

impl PipelineReport {
    /// The capture-to-SLM latency of every viewer: each slot's display stage's, or its CGH
    /// stage's where that shows the hologram on its device ([`ViewerSink::Device`]: no display
    /// stage).
    pub fn shown_latency(&self) -> crate::metrics::HistogramSnapshot {
        let has = |name: &str| self.stages.iter().any(|s| s.name == name);
        self.stages
            .iter()
            .filter(|s| {
                s.name.starts_with("display-")
                    || s.name
                        .strip_prefix("cgh-")
                        .is_some_and(|k| !has(&format!("display-{k}")))
            })
            .fold(Default::default(), |acc, s| acc.merged(&s.latency))
    }
}

/// What the cameras' side of a started pipeline keeps: the capture pool, the count of live
/// sources and each camera's counters.
type CameraSide = (Pool<Capture>, Arc<AtomicUsize>, Vec<Arc<CameraCounters>>);

/// How long stopping waits for the threads by default.
pub const DEFAULT_STOP_DEADLINE: Duration = Duration::from_secs(3);

/// A started pipeline.
pub struct RunningPipeline {
    runtime: Runtime,
    group: Arc<GroupCounters>,
    cgh: Arc<CghCounters>,
    tap: Arc<CloudTap>,
    captures: Pool<Capture>,
    clouds: Arc<AtomicUsize>,
    frames: Vec<Pool<FrameMsg>>,
    live_sources: Arc<AtomicUsize>,
    viewers: ViewerSlots,
    cameras: Vec<Arc<CameraCounters>>,
    stop_deadline: Duration,
    fusion_skipped: Arc<AtomicU64>,
    started: Instant,
    link: Option<Arc<dyn LinkStatus>>,
}

impl RunningPipeline {
    /// Start the chain: one source thread per device, then group, fuse, and per viewer a CGH
    /// and a display stage (none where the slot's sink is a [`ViewerSink::Device`]: the CGH
    /// stage shows the hologram there). `extrinsics[k]` maps camera k's depth frame to the
    /// world; `outputs[k]` is slot k's SLM output or sink.
    pub fn start<O: Into<ViewerSink>>(
        sources: Vec<Box<dyn RgbdSource>>,
        extrinsics: &[RigidTransform],
        outputs: Vec<O>,
        config: &PipelineConfig,
    ) -> Result<Self, PipelineError> {
        let front = Front::Cameras {
            sources,
            extrinsics: extrinsics.to_vec(),
            publish: None,
        };
        Self::start_front(front, outputs, config)
    }

    /// Start the chain from `front`: this host's cameras and fusion (as [`RunningPipeline::start`],
    /// each cloud also handed to the front's sink on its own `publish` stage), or another
    /// host's clouds (a `receive` thread in place of cameras, grouping and fusion). Then per
    /// viewer slot its stages, none for a [`ViewerSink::Remote`] slot.
    pub fn start_front<O: Into<ViewerSink>>(
        front: Front,
        outputs: Vec<O>,
        config: &PipelineConfig,
    ) -> Result<Self, PipelineError> {
        let outputs: Vec<ViewerSink> = outputs.into_iter().map(Into::into).collect();
        let slot_count = config.viewers.len() + config.idle_slots;
        if outputs.len() != slot_count {
            return Err(PipelineError::Config(format!(
                "{} viewers and {} idle slots but {} SLM outputs",
                config.viewers.len(),
                config.idle_slots,
                outputs.len()
            )));
        }
        if let Some(k) = config
            .viewers
            .iter()
            .position(|v| !v.position_m.is_finite())
        {
            return Err(PipelineError::Config(format!(
                "viewer {k}: position {} m is not finite",
                config.viewers[k].position_m
            )));
        }
        let h = &config.hologram;
        h.validate().map_err(PipelineError::Config)?;
        for (i, out) in outputs.iter().enumerate() {
            let ViewerSink::Host(out) = out else {
                continue;
            };
            let g = out.geometry();
            if g.width != h.geometry.width
                || g.height != h.geometry.height
                || g.wavelengths_m.len() != h.wavelengths_m.len()
            {
                return Err(PipelineError::Config(format!(
                    "SLM output {i} is {}x{} with {} wavelengths, the hologram {}x{} with {}",
                    g.width,
                    g.height,
                    g.wavelengths_m.len(),
                    h.geometry.width,
                    h.geometry.height,
                    h.wavelengths_m.len()
                )));
            }
        }
        let depth_q = config.queue_depth.max(1);
        let mut runtime = Runtime::new();
        let group = Arc::new(GroupCounters::default());
        let cgh = Arc::new(CghCounters::default());
        let tap = Arc::new(CloudTap::default());
        let fusion_skipped = Arc::new(AtomicU64::new(0));

        // Clouds and frames are made at their working size (the fused cloud never exceeds
        // the point budget).
        let budget = config.fusion.point_budget;
        let make_cloud = move || FusedCloud {
            cloud: PointCloud::with_capacity(budget),
            point_cameras: Vec::with_capacity(budget),
            ..Default::default()
        };
        // Every viewer reads the same cloud. The links all hold the newest `depth_q` clouds (or
        // fewer), each CGH stage may still compute an older one of its own, one is being fused,
        // one evicted from a full link is in transit, the tap holds the newest, and the publish
        // stage's link and the stage hold one each: sized so the steady state never makes one.
        let shared_clouds = SharedPool::new(depth_q + slot_count + 5, make_cloud);
        let clouds = shared_clouds.created_counter();
        let slots: Vec<Arc<ViewerSlot>> = (0..slot_count)
            .map(|k| Arc::new(ViewerSlot::new(config.viewers.get(k).map(|v| v.position_m))))
            .collect();
        let viewer_links: Vec<Option<Arc<Link<Arc<FusedCloud>>>>> = outputs
            .iter()
            .enumerate()
            .map(|(k, o)| {
                (!matches!(o, ViewerSink::Remote))
                    .then(|| Link::<Arc<FusedCloud>>::new(format!("cgh-{k}"), depth_q))
            })
            .collect();
        let mut fan = FanOut {
            out: viewer_links.clone(),
            slots: slots.clone(),
            publish: None,
            tap: Arc::clone(&tap),
            counters: Arc::clone(&cgh),
        };

        // The link's encoding and decoding split each cloud over the cores, in a pool of
        // their own (as the CGH stages' below, and for the same reason).
        let link_pool = |name: &'static str| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(
                    std::thread::available_parallelism()
                        .map_or(1, |p| p.get())
                        .min(4),
                )
                .thread_name(move |i| format!("{name}-worker-{i}"))
                .build()
                .map_err(|e| PipelineError::Config(format!("{name} thread pool: {e}")))
        };
        let (captures, live_sources, cameras) = match front {
            Front::Cameras {
                sources,
                extrinsics,
                publish,
            } => {
                if let Some(sink) = publish {
                    // Capacity 1: the link takes the newest cloud, never holds the fusion up.
                    let link = Link::<Arc<FusedCloud>>::new("publish", 1);
                    fan.publish = Some(Arc::clone(&link));
                    let pool = link_pool("publish")?;
                    runtime.spawn_stage_with("publish", link, PublishStage { sink }, move |b| {
                        pool.install(b)
                    })?;
                }
                let fused = (shared_clouds, fan, Arc::clone(&fusion_skipped));
                Self::start_cameras(
                    &mut runtime,
                    sources,
                    &extrinsics,
                    config,
                    fused,
                    Arc::clone(&group),
                )?
            }
            Front::Clouds(source) => {
                let pool = link_pool("receive")?;
                runtime.spawn_thread("receive", move |stop, m| {
                    pool.install(|| receive_clouds(source, shared_clouds, fan, &stop, &m))
                })?;
                (
                    Pool::new(0, 0, Capture::default),
                    Arc::new(AtomicUsize::new(0)),
                    Vec::new(),
                )
            }
        };

        // Each CGH stage runs as a worker of its own rayon pool: its parallel loops then use the
        // workers' local queues (the global injector allocates as it grows), and one viewer's
        // work never waits behind another's in a shared pool.
        let helpers = if config.cgh_helper_threads == 0 {
            std::thread::available_parallelism()
                .map_or(1, |p| p.get())
                .saturating_sub(1)
                .max(1)
        } else {
            config.cgh_helper_threads
        };
        let mut frames = Vec::new();
        let mut displays = Vec::new();
        for (k, (link, sink)) in viewer_links.into_iter().zip(outputs).enumerate() {
            let Some(link) = link else {
                continue;
            };
            // An idle slot's viewer looks with world up +z (the rig files' convention) once one
            // is added there.
            let viewer = config.viewers.get(k).cloned().unwrap_or(ViewerConfig {
                position_m: glam::DVec3::ZERO,
                up: glam::DVec3::Z,
            });
            let (worker, to_display) = match sink {
                ViewerSink::Host(output) => {
                    let (g, planes) = (
                        config.hologram.geometry,
                        config.hologram.wavelengths_m.len(),
                    );
                    let frame_pool = Pool::new(depth_q + 4, depth_q + 4, move || FrameMsg {
                        frame: SlmFrame {
                            width: g.width,
                            height: g.height,
                            planes: vec![vec![0; g.pixels()]; planes],
                            ..Default::default()
                        },
                        origin: None,
                    });
                    frames.push(frame_pool.clone());
                    let out = Link::<Pooled<FrameMsg>>::new(format!("display-{k}"), depth_q);
                    displays.push((k, output, Arc::clone(&out)));
                    let worker = config
                        .engines
                        .engine(&config.hologram.engine)
                        .map_err(|e| {
                            format!(
                                "CGH {} on {}: {e}",
                                config.hologram.engine,
                                config.engines.device()
                            )
                        })
                        .and_then(|engine| {
                            HologramWorker::with_engine(
                                viewer,
                                config.hologram.clone(),
                                budget,
                                engine,
                            )
                        });
                    (worker, Some((frame_pool, out)))
                }
                ViewerSink::Device(display) => (
                    HologramWorker::on_device(viewer, config.hologram.clone(), budget, display),
                    None,
                ),
                // Invariant: remote slots have no link (skipped above).
                ViewerSink::Remote => continue,
            };
            let stage = CghStage {
                worker: worker.map_err(|e| PipelineError::Config(format!("viewer {k}: {e}")))?,
                slot: Arc::clone(&slots[k]),
                generation: slots[k].generation.load(Ordering::Acquire),
                index: k,
                to_display,
                counters: Arc::clone(&cgh),
            };
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1 + helpers)
                .thread_name(move |i| format!("cgh-{k}-worker-{i}"))
                .build()
                .map_err(|e| PipelineError::Config(format!("CGH thread pool: {e}")))?;
            runtime.spawn_stage_with(&format!("cgh-{k}"), link, stage, move |body| {
                pool.install(body)
            })?;
        }
        for (k, output, link) in displays {
            runtime.spawn_stage(&format!("display-{k}"), link, DisplayStage { output })?;
        }

        let viewers = ViewerSlots {
            slots: Arc::new(slots),
            counters: Arc::clone(&cgh),
        };
        Ok(Self {
            runtime,
            group,
            cgh,
            tap,
            captures,
            clouds,
            frames,
            live_sources,
            viewers,
            cameras,
            stop_deadline: DEFAULT_STOP_DEADLINE,
            fusion_skipped,
            started: Instant::now(),
            link: None,
        })
    }

    /// The cameras' threads, the grouping and the fusion stage, which fills `fused`'s ring,
    /// sends through its fan-out and counts its skipped sets there: the capture pool, the count
    /// of live sources and each camera's counters.
    fn start_cameras(
        runtime: &mut Runtime,
        sources: Vec<Box<dyn RgbdSource>>,
        extrinsics: &[RigidTransform],
        config: &PipelineConfig,
        fused: (SharedPool<FusedCloud>, FanOut, Arc<AtomicU64>),
        group: Arc<GroupCounters>,
    ) -> Result<CameraSide, PipelineError> {
        let n = sources.len();
        if n == 0 {
            return Err(PipelineError::Config("no camera".into()));
        }
        if extrinsics.len() != n || config.grouping.offsets_us.len() != n {
            return Err(PipelineError::Config(format!(
                "{n} cameras but {} extrinsics and {} grouping offsets",
                extrinsics.len(),
                config.grouping.offsets_us.len()
            )));
        }
        let depth_q = config.queue_depth.max(1);
        // Capture buffers are made at full size, as many as can ever be in flight, so that the
        // steady state never makes one: per camera, one in its source's hands, one queued for
        // the grouper, one in each open set, one in each set queued for fusion and one being
        // fused, and one more in transit while a full link evicts.
        let cal0 = sources[0].calibration().clone();
        let (dk, ck) = (cal0.depth.intrinsics, cal0.color.intrinsics);
        let in_flight = n * (1 + 1 + crate::group::MAX_PENDING + depth_q + 1 + 1);
        let captures = Pool::new(in_flight, in_flight, move || Capture {
            depth: DepthImage::new(dk.width, dk.height),
            color: Some(ColorImage::new(ck.width, ck.height)),
            ..Default::default()
        });
        if !config.depth_corrections.is_empty() && config.depth_corrections.len() != n {
            return Err(PipelineError::Config(format!(
                "{n} cameras but {} depth corrections",
                config.depth_corrections.len()
            )));
        }
        let models: Vec<CameraModel> = sources
            .iter()
            .zip(extrinsics)
            .enumerate()
            .map(|(k, (s, e))| {
                let model = CameraModel::new(s.calibration(), e);
                match config.depth_corrections.get(k) {
                    Some(c) => model.with_depth_correction(*c),
                    None => model,
                }
            })
            .collect();
        if let Some(c) = &config.fusion.change {
            c.validate()
                .map_err(|e| PipelineError::Config(e.to_string()))?;
        }
        // Before any thread starts: a bad background frame fails the start cleanly.
        let mut fuser = Fuser::new(models, config.fusion.clone());
        for (k, frames) in config.backgrounds.iter().enumerate() {
            if !frames.is_empty() {
                fuser
                    .learn_background(k, frames)
                    .map_err(|e| PipelineError::Config(format!("camera {k}'s background: {e}")))?;
            }
        }

        let capture_link = Link::<CaptureMsg>::new("group", n);
        let set_link = Link::<Pooled<CaptureSet>>::new("fuse", depth_q);
        let live_sources = Arc::new(AtomicUsize::new(n));
        let cameras: Vec<Arc<CameraCounters>> = (0..n).map(|_| Arc::default()).collect();

        let mut sources = sources;
        let order: Vec<usize> = if config.start_order.is_empty() {
            (0..n).collect()
        } else {
            config.start_order.clone()
        };
        let mut sorted = order.clone();
        sorted.sort_unstable();
        if sorted != (0..n).collect::<Vec<_>>() {
            return Err(PipelineError::Config(format!(
                "start order {order:?} is not a permutation of the {n} cameras"
            )));
        }
        holorig_core::source::start_all(&mut sources, &order)?;
        for (k, source) in sources.into_iter().enumerate() {
            let camera = CameraThread {
                index: k,
                pool: captures.clone(),
                link: Arc::clone(&capture_link),
                live: Arc::clone(&live_sources),
                counters: Arc::clone(&cameras[k]),
                timeout: config.capture_timeout,
            };
            runtime.spawn_thread(&format!("camera-{k}"), move |stop, m| {
                camera.run(source, &stop, &m)
            })?;
        }

        runtime.spawn_stage(
            "group",
            Arc::clone(&capture_link),
            GroupStage {
                grouper: Grouper::new(config.grouping.clone()),
                out: Arc::clone(&set_link),
                counters: group,
            },
        )?;
        // The fusion runs in its own pool, its stage thread one of the workers: rayon work
        // started from outside a pool is injected through a queue that allocates now and then,
        // and the steady state must not allocate.
        let fuse_pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.fusion_threads)
            .thread_name(|i| format!("fuse-worker-{i}"))
            .build()
            .map_err(|e| PipelineError::Config(format!("fusion thread pool: {e}")))?;
        let (clouds, fan, skipped) = fused;
        let fuse = FuseStage {
            fuser,
            clouds,
            fan,
            skipped,
        };
        runtime.spawn_stage_with("fuse", Arc::clone(&set_link), fuse, move |body| {
            fuse_pool.install(body)
        })?;
        Ok((captures, live_sources, cameras))
    }

    /// The latest fused cloud (world frame), the buffer the viewers read (shared, not
    /// copied; holding it keeps one more buffer in the fusion's ring).
    pub fn latest_cloud(&self) -> Option<Arc<FusedCloud>> {
        let slot = self.tap.cloud.lock().ok()?;
        slot.as_ref().filter(|c| !c.cloud.is_empty()).cloned()
    }

    /// Ask the fusion stage to copy the next complete capture set it fuses (or, until one
    /// comes, the first incomplete one; the copies are the only allocations), for
    /// [`RunningPipeline::capture_snapshot`].
    pub fn snapshot_next_set(&self) {
        self.tap.want_set.store(true, Ordering::Relaxed);
    }

    /// The capture set copied after [`RunningPipeline::snapshot_next_set`], once there is one.
    pub fn capture_snapshot(&self) -> Option<CaptureSnapshot> {
        self.tap.captures.lock().ok()?.clone()
    }

    /// Figures so far.
    pub fn report(&self) -> PipelineReport {
        let c = &self.cgh;
        PipelineReport {
            stages: self.runtime.reports(),
            grouping: self.group.load(),
            holograms: c.holograms.load(Ordering::Relaxed),
            point_pixels: c.point_pixels.load(Ordering::Relaxed),
            cgh_busy_s: c.busy_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            culled_backface: c.culled_backface.load(Ordering::Relaxed),
            culled_occlusion: c.culled_occlusion.load(Ordering::Relaxed),
            viewer_points_in: c.points_in.load(Ordering::Relaxed),
            fused_points: c.fused_points.load(Ordering::Relaxed),
            fusion_normals_from_ray: c.normals_from_ray.load(Ordering::Relaxed),
            elapsed_s: self.started.elapsed().as_secs_f64(),
            clock: self.group.clock.lock().ok().and_then(|c| c.clone()),
            reacquired: self.cameras.iter().map(|c| c.load().reacquired).collect(),
            cameras: self.cameras.iter().map(|c| c.load()).collect(),
            stuck_threads: Vec::new(),
            fusion_sets_skipped: self.fusion_skipped.load(Ordering::Relaxed),
            field_updates: FieldUpdates {
                unchanged: c.fields_unchanged.load(Ordering::Relaxed),
                incremental: c.fields_incremental.load(Ordering::Relaxed),
                full: c.fields_full.load(Ordering::Relaxed),
                standby: c.fields_standby.load(Ordering::Relaxed),
                points_added: c.points_added.load(Ordering::Relaxed),
                points_removed: c.points_removed.load(Ordering::Relaxed),
            },
            incremental_drift_psnr_db: c.drift_psnr_db.lock().ok().and_then(|d| *d),
            viewers_added: c.viewers_added.load(Ordering::Relaxed),
            viewers_removed: c.viewers_removed.load(Ordering::Relaxed),
            auto: self.viewers.list().iter().map(|v| v.auto).collect(),
            link: self.link.as_ref().map(|l| l.report()),
        }
    }

    /// Report `status`'s link in [`PipelineReport::link`] from now on.
    pub fn attach_link(&mut self, status: Arc<dyn LinkStatus>) {
        self.link = Some(status);
    }

    /// Move the viewer in slot `k` to `position_m` (world metres); see
    /// [`ViewerSlots::set_position`].
    pub fn set_viewer_position(
        &self,
        k: usize,
        position_m: glam::DVec3,
    ) -> Result<(), ViewerError> {
        self.viewers.set_position(k, position_m)
    }

    /// Put a viewer into the first idle slot; see [`ViewerSlots::add`].
    pub fn add_viewer(&self, position_m: glam::DVec3) -> Result<usize, ViewerError> {
        self.viewers.add(position_m)
    }

    /// Make slot `k` idle; see [`ViewerSlots::remove`].
    pub fn remove_viewer(&self, k: usize) -> Result<(), ViewerError> {
        self.viewers.remove(k)
    }

    /// Every viewer slot; see [`ViewerSlots::list`].
    pub fn viewers(&self) -> Vec<ViewerSlotInfo> {
        self.viewers.list()
    }

    /// Viewers the pipeline computes holograms for now (active slots).
    pub fn viewer_count(&self) -> usize {
        self.viewers.active()
    }

    /// A handle on the viewer slots for another thread (a control endpoint): it adds, moves
    /// and removes viewers as the methods here do, for as long as the pipeline runs.
    pub fn viewer_slots(&self) -> ViewerSlots {
        self.viewers.clone()
    }

    /// Holograms computed so far, all viewers (cheap: one atomic load, no allocation).
    pub fn holograms(&self) -> u64 {
        self.cgh.holograms.load(Ordering::Relaxed)
    }

    /// Buffers made by the pools so far.
    pub fn pool_stats(&self) -> PoolStats {
        PoolStats {
            captures_created: self.captures.created(),
            clouds_created: self.clouds.load(Ordering::Relaxed),
            frames_created: self.frames.iter().map(|p| p.created()).sum(),
        }
    }

    /// True once every source has ended and every stage has drained.
    pub fn is_finished(&self) -> bool {
        self.live_sources.load(Ordering::Acquire) == 0 && self.runtime.is_finished()
    }

    /// How long [`RunningPipeline::stop`] and [`RunningPipeline::wait`] wait for the threads
    /// once asked to stop (default [`DEFAULT_STOP_DEADLINE`]); threads stuck past it (in an SLM
    /// output or a source that does not return) are left detached and named in
    /// [`PipelineReport::stuck_threads`].
    pub fn set_stop_deadline(&mut self, deadline: Duration) {
        self.stop_deadline = deadline;
    }

    /// Stop now: every thread is asked to stop and joined (within the stop deadline); frames
    /// in flight are dropped.
    pub fn stop(mut self) -> Result<PipelineReport, PipelineError> {
        self.runtime.request_stop();
        self.finish()
    }

    /// Wait until the sources end and the stages drain (or `timeout` passes, then stop).
    pub fn wait(mut self, timeout: Duration) -> Result<PipelineReport, PipelineError> {
        let t0 = Instant::now();
        while !self.is_finished() && t0.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(10));
        }
        if !self.is_finished() {
            self.runtime.request_stop();
        }
        self.finish()
    }

    fn finish(&mut self) -> Result<PipelineReport, PipelineError> {
        let joined = self.runtime.join_within(self.stop_deadline);
        if !joined.panicked.is_empty() {
            return Err(PipelineError::Config(format!(
                "stage threads panicked: {}",
                joined.panicked.join(", ")
            )));
        }
        let mut report = self.report();
        report.stuck_threads = joined.stuck;
        Ok(report)
    }
}
