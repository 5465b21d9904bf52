//! Capture sets: one frame from each camera, grouped by device timestamp.
//!
//! Each device's timestamps run on its own clock; subtracting the configured per-device offset
//! (clock offset plus sync delay) puts them on one time base, where the frames of one trigger
//! agree within a tolerance. A set is emitted as soon as it is complete; an incomplete one is
//! emitted or dropped (by policy) when it has waited too long or a newer set completed. Sets
//! leave in time order, so a frame that arrives for a set already gone is late and is dropped.
//!
//! With [`Grouper::track_drift`], every emitted set feeds a [`DriftTracker`] (each camera's
//! timestamp against the reference camera's) and the offsets follow the fitted drift, so sets
//! keep forming over hours although device clocks differ by hundreds of ppm.

use crate::clock::{ClockError, ClockEstimate, ClockModel, ClockSample, estimate};
use crate::drift::DriftTracker;
use holorig_core::capture::Capture;
use holorig_core::pool::{Pool, Pooled};
use std::time::{Duration, Instant};

/// A capture on its way to the grouper.
pub struct CaptureMsg {
    /// The frame.
    pub capture: Pooled<Capture>,
    /// When the source handed it over.
    pub arrived: Instant,
}

/// One frame per camera of the rig, taken at one trigger.
#[derive(Default)]
pub struct CaptureSet {
    /// Count of sets emitted before this one.
    pub sequence: u64,
    /// Common time of the set on the rig's time base, microseconds.
    pub time_us: i64,
    /// One slot per camera, `None` where that camera's frame is missing.
    pub captures: Vec<Option<Pooled<Capture>>>,
    /// When the set's first frame arrived (latency is measured from here).
    pub origin: Option<Instant>,
}

impl CaptureSet {
    /// Number of cameras present.
    pub fn present(&self) -> usize {
        self.captures.iter().filter(|c| c.is_some()).count()
    }

    /// True when every camera is present.
    pub fn is_complete(&self) -> bool {
        self.captures.iter().all(|c| c.is_some())
    }
}

/// What to do with a set that is still missing cameras when it must leave.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IncompletePolicy {
    /// Emit it when at least `min_cameras` are present, else drop it.
    Emit {
        /// Fewest cameras worth emitting.
        min_cameras: usize,
    },
    /// Drop every incomplete set.
    Drop,
    /// Fill each missing camera with a copy of its previous frame when that frame is at most
    /// `max_age_us` older than the set (on the rig's time base), then emit the set when at
    /// least `min_cameras` are present; drop it otherwise. Costs one frame copy per capture
    /// (the previous frame must outlive its own set), without allocating after warm-up.
    FillFromPrevious {
        /// Fewest cameras worth emitting, filled ones included.
        min_cameras: usize,
        /// Oldest a previous frame may be, microseconds.
        max_age_us: i64,
    },
}

/// Grouping parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupingConfig {
    /// Per-device offset subtracted from its timestamps, microseconds (index = camera).
    pub offsets_us: Vec<i64>,
    /// Frames within this of a set's time belong to it, microseconds.
    pub tolerance_us: i64,
    /// An incomplete set leaves after waiting this long for its missing cameras.
    pub max_wait: Duration,
    /// Incomplete sets.
    pub incomplete: IncompletePolicy,
    /// Estimate the offsets from the first frames instead of using `offsets_us` as given
    /// (which then stand only for cameras left without an estimate).
    pub warm_up: Option<WarmUp>,
}

/// Where the offsets come from.
#[derive(Clone, Debug, PartialEq)]
pub enum Offsets {
    /// Known (the sim's truth, or a calibrated rig), microseconds per camera.
    Given(Vec<i64>),
    /// Estimated from the first frames (see [`crate::clock`]).
    Estimate(WarmUp),
}

/// The warm-up phase: the first frames are only timed, not grouped, and estimate the offsets.
#[derive(Clone, Debug, PartialEq)]
pub struct WarmUp {
    /// The rig's timing (period, sync delays, reference camera, fewest frames per camera).
    pub model: ClockModel,
    /// Frames per camera the warm-up waits for.
    pub frames: usize,
    /// Longest the warm-up waits after its first frame; then cameras with at least
    /// `model.min_samples` frames are estimated and the others keep their given offsets.
    pub max_wait: Duration,
}

impl WarmUp {
    /// A warm-up for a rig at `fps` with the given sync delays (camera 0 the reference):
    /// ten frames per camera, at least three, at most two seconds.
    pub fn for_rig(sync_delays_us: Vec<i64>, fps: f64) -> Self {
        Self {
            model: ClockModel {
                period_us: 1e6 / fps,
                sync_delays_us,
                reference: 0,
                min_samples: 3,
            },
            frames: 10,
            max_wait: Duration::from_secs(2),
        }
    }
}

impl GroupingConfig {
    /// Defaults for a rig at `fps` with the given offsets: a quarter period of tolerance, two
    /// periods of waiting, incomplete sets emitted when at least half the cameras are present.
    pub fn for_rig(offsets_us: Vec<i64>, fps: f64) -> Self {
        let period_us = 1e6 / fps;
        let n = offsets_us.len();
        Self {
            offsets_us,
            tolerance_us: (period_us / 4.0) as i64,
            max_wait: Duration::from_secs_f64(2.0 * period_us * 1e-6),
            incomplete: IncompletePolicy::Emit {
                min_cameras: n.div_ceil(2).max(1),
            },
            warm_up: None,
        }
    }

    /// Defaults for `n` cameras at `fps` ([`Self::for_rig`]) with the offsets given or estimated
    /// (then the sync delays stand in for cameras left without an estimate).
    pub fn with_offsets(offsets: Offsets, fps: f64) -> Self {
        match offsets {
            Offsets::Given(o) => Self::for_rig(o, fps),
            Offsets::Estimate(w) => {
                let mut c = Self::for_rig(w.model.sync_delays_us.clone(), fps);
                c.warm_up = Some(w);
                c
            }
        }
    }
}

/// Counters of the grouper.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GroupStats {
    /// Complete sets emitted.
    pub complete: u64,
    /// Incomplete sets emitted.
    pub incomplete_emitted: u64,
    /// Incomplete sets dropped.
    pub incomplete_dropped: u64,
    /// Frames that arrived after their set had left.
    pub late: u64,
    /// Frames from a camera already present in their set.
    pub duplicate: u64,
    /// Frames whose camera index is not in the rig.
    pub unknown_camera: u64,
    /// Missing frames filled from the camera's previous frame.
    pub filled: u64,
    /// Frames used only to estimate the clock offsets (the warm-up's).
    pub warm_up: u64,
    /// Times a camera's clock jumped (a device restarted after it was reacquired) and its
    /// offset was estimated anew.
    pub resynced: u64,
    /// Times every camera's frames were over [`CLOCK_JUMP_US`] past the last set at once: the
    /// grouper itself was held up (a starved or stopped host), and sets started afresh.
    pub resumed: u64,
}

/// A frame this far (microseconds) from the newest set on the rig's time base is taken for a
/// clock jump, not a late or early frame: no wait or drift comes near a second.
pub const CLOCK_JUMP_US: i64 = 1_000_000;

/// Consecutive jumped frames of a camera before its offset is estimated anew (one stray
/// timestamp does not move it).
pub const JUMP_FRAMES: u32 = 3;

/// Most capture sets the grouper keeps open at once.
pub const MAX_PENDING: usize = 3;

struct Pending {
    set: Pooled<CaptureSet>,
    created: Instant,
}

/// Groups captures into sets. Allocation-free after the set pool has warmed up.
pub struct Grouper {
    config: GroupingConfig,
    pool: Pool<CaptureSet>,
    pending: [Option<Pending>; MAX_PENDING],
    next_sequence: u64,
    last_time_us: Option<i64>,
    stats: GroupStats,
    /// The reference camera and the tracker, when drift is tracked.
    drift: Option<(usize, DriftTracker)>,
    /// Per camera: a copy of its latest frame and that frame's time on the rig's time base
    /// (kept only under [`IncompletePolicy::FillFromPrevious`]).
    previous: Vec<Option<(Capture, i64)>>,
    /// Buffers for filled frames.
    fill_pool: Pool<Capture>,
    /// The warm-up while it lasts.
    warm: Option<Warming>,
    /// The clock estimate, once the warm-up ended.
    clock: Option<Result<ClockEstimate, ClockError>>,
    /// Per camera: its latest frame's device timestamp (microseconds) and arrival.
    latest: Vec<Option<(i64, Instant)>>,
    /// Per camera: consecutive frames that look like a clock jump.
    jumped: Vec<u32>,
}

struct Warming {
    config: WarmUp,
    samples: Vec<Vec<ClockSample>>,
    /// The first frame's arrival: the host epoch of the samples.
    first: Option<Instant>,
}

impl Grouper {
    /// A grouper for `config.offsets_us.len()` cameras.
    pub fn new(config: GroupingConfig) -> Self {
        let n = config.offsets_us.len();
        let pool = Pool::with_reset(
            2 * MAX_PENDING + 8,
            MAX_PENDING + 2,
            move || CaptureSet {
                captures: (0..n).map(|_| None).collect(),
                ..Default::default()
            },
            // Give the frames back to their own pool as the set returns to this one.
            |set: &mut CaptureSet| set.captures.iter_mut().for_each(|c| *c = None),
        );
        Self {
            pool,
            pending: Default::default(),
            next_sequence: 0,
            last_time_us: None,
            stats: GroupStats::default(),
            drift: None,
            previous: (0..n).map(|_| None).collect(),
            fill_pool: Pool::new(2 * n.max(1), 0, Capture::default),
            warm: config.warm_up.clone().map(|w| Warming {
                samples: (0..n).map(|_| Vec::with_capacity(w.frames)).collect(),
                config: w,
                first: None,
            }),
            clock: None,
            latest: vec![None; n],
            jumped: vec![0; n],
            config,
        }
    }

    /// True while the first frames are only timed (the warm-up).
    pub fn warming_up(&self) -> bool {
        self.warm.is_some()
    }

    /// Frame period, microseconds: the warm-up's, else four tolerances (as
    /// [`GroupingConfig::for_rig`] sets them).
    fn period_us(&self) -> f64 {
        match &self.config.warm_up {
            Some(w) => w.model.period_us,
            None => 4.0 * self.config.tolerance_us as f64,
        }
    }

    /// Camera `k`'s offset anew from its frame (`device_us`, `arrived`) and the newest frame
    /// of a camera whose clock did not jump: the host arrivals pick the trigger, the device
    /// timestamps give the phase (as [`crate::clock::estimate`] does with one frame each).
    fn resync(&mut self, k: usize, device_us: i64, arrived: Instant) -> bool {
        let other = (0..self.latest.len())
            .filter(|&j| j != k && self.jumped[j] == 0)
            .filter_map(|j| self.latest[j].map(|(d, a)| (j, d, a)))
            .max_by_key(|&(_, _, a)| a);
        let Some((j, dj, aj)) = other else {
            return false;
        };
        let host_us = |a: Instant, b: Instant| {
            if a >= b {
                (a - b).as_micros() as f64
            } else {
                -((b - a).as_micros() as f64)
            }
        };
        let p = self.period_us();
        let exact = (device_us - dj) as f64;
        let rough = exact - host_us(arrived, aj);
        let rel = exact + ((rough - exact) / p).round() * p;
        self.config.offsets_us[k] = self.config.offsets_us[j] + rel.round() as i64;
        self.stats.resynced += 1;
        true
    }

    /// The clock estimate, once the warm-up has ended (`None` before, or without a warm-up).
    pub fn clock(&self) -> Option<&Result<ClockEstimate, ClockError>> {
        self.clock.as_ref()
    }

    /// Time one warm-up frame; ends the warm-up when every camera has its frames.
    fn warm_up(&mut self, msg: &CaptureMsg) {
        let Some(w) = self.warm.as_mut() else { return };
        self.stats.warm_up += 1;
        let first = *w.first.get_or_insert(msg.arrived);
        let k = msg.capture.camera_index;
        if let Some(s) = w.samples.get_mut(k)
            && s.len() < w.config.frames
        {
            s.push(ClockSample {
                device_us: msg.capture.device_timestamp_us as i64,
                host_us: msg.arrived.saturating_duration_since(first).as_micros() as i64,
            });
        }
        if w.samples.iter().all(|s| s.len() >= w.config.frames) {
            self.end_warm_up();
        }
    }

    /// Estimate from what the warm-up has and use it.
    fn end_warm_up(&mut self) {
        let Some(w) = self.warm.take() else { return };
        let result = estimate(&w.samples, &w.config.model);
        if let Ok(e) = &result {
            for (o, e) in self.config.offsets_us.iter_mut().zip(&e.offsets_us) {
                if let Some(e) = e {
                    *o = *e;
                }
            }
        }
        self.clock = Some(result);
    }

    /// Track each camera's clock against camera `reference` (the master) over the last
    /// `window` emitted sets, and move the offsets with the fitted drift. The configured
    /// offsets must put the first frames within the tolerance.
    pub fn track_drift(&mut self, reference: usize, window: usize) {
        let n = self.config.offsets_us.len();
        if reference < n {
            self.drift = Some((reference, DriftTracker::new(n, window)));
        }
    }

    /// The drift tracker, when enabled.
    pub fn drift(&self) -> Option<&DriftTracker> {
        self.drift.as_ref().map(|(_, d)| d)
    }

    /// The offsets now in use, microseconds (index = camera).
    pub fn offsets_us(&self) -> &[i64] {
        &self.config.offsets_us
    }

    /// Feed the drift tracker with an emitted set and move the offsets to its prediction.
    fn follow_drift(&mut self, set: &CaptureSet) {
        let Some((reference, tracker)) = self.drift.as_mut() else {
            return;
        };
        let Some(Some(r)) = set.captures.get(*reference) else {
            return;
        };
        let ref_us = r.device_timestamp_us as i64;
        for (k, c) in set.captures.iter().enumerate() {
            if let Some(c) = c {
                tracker.observe(k, ref_us, c.device_timestamp_us as i64);
            }
        }
        let base = self.config.offsets_us[*reference];
        for k in 0..self.config.offsets_us.len() {
            if k == *reference {
                continue;
            }
            if let Some(d) = tracker.predict_offset_us(k, ref_us) {
                self.config.offsets_us[k] = base + d.round() as i64;
            }
        }
    }

    /// The counters.
    pub fn stats(&self) -> GroupStats {
        self.stats
    }

    /// Sets made by the grouper's pool so far (bounded in steady state).
    pub fn sets_created(&self) -> usize {
        self.pool.created()
    }

    /// Add one capture; sets that become ready are passed to `emit`, oldest first.
    pub fn push(&mut self, msg: CaptureMsg, emit: &mut impl FnMut(Pooled<CaptureSet>)) {
        if self.warm.is_some() {
            self.warm_up(&msg);
            return;
        }
        let k = msg.capture.camera_index;
        let Some(&offset) = self.config.offsets_us.get(k) else {
            self.stats.unknown_camera += 1;
            return;
        };
        let device_us = msg.capture.device_timestamp_us as i64;
        let mut t = device_us - offset;
        if let Some(last) = self.last_time_us
            && (t - last).abs() > CLOCK_JUMP_US
        {
            // A restarted device clock: its frames would wreck the sets (far-future ones push
            // every other camera's frames out as late), so they wait out the jump, discarded.
            self.jumped[k] += 1;
            if self.jumped[k] < JUMP_FRAMES {
                self.stats.late += 1;
                return;
            }
            if self.resync(k, device_us, msg.arrived) {
                t = device_us - self.config.offsets_us[k];
            } else if self.jumped.iter().all(|&j| j > 0) {
                // No camera to resync against: every one jumped together, so no device clock
                // moved, the grouper was away (its thread starved or stopped for over a
                // second). Waiting for an anchor that never comes stalled the fusion for good
                // in a loaded soak; the stale sets go and sets start afresh instead.
                self.flush_all(emit);
                self.last_time_us = None;
                self.jumped.iter_mut().for_each(|j| *j = 0);
                self.stats.resumed += 1;
            } else {
                self.stats.late += 1;
                return;
            }
        }
        self.jumped[k] = 0;
        self.latest[k] = Some((device_us, msg.arrived));
        if self
            .last_time_us
            .is_some_and(|last| t <= last + self.config.tolerance_us)
        {
            self.stats.late += 1;
            return;
        }
        let tol = self.config.tolerance_us;
        let slot = match self
            .pending
            .iter()
            .position(|p| p.as_ref().is_some_and(|p| (p.set.time_us - t).abs() <= tol))
        {
            Some(i) => i,
            None => {
                let free = match self.pending.iter().position(|p| p.is_none()) {
                    Some(i) => i,
                    None => {
                        let oldest = self.oldest().unwrap_or(0);
                        self.flush(oldest, emit);
                        oldest
                    }
                };
                let mut set = self.pool.get();
                set.time_us = t;
                set.origin = Some(msg.arrived);
                self.pending[free] = Some(Pending {
                    set,
                    created: msg.arrived,
                });
                free
            }
        };
        let Some(p) = self.pending[slot].as_mut() else {
            return;
        };
        if p.set.captures[k].is_some() {
            self.stats.duplicate += 1;
            return;
        }
        if matches!(
            self.config.incomplete,
            IncompletePolicy::FillFromPrevious { .. }
        ) && let Some(slot) = self.previous.get_mut(k)
        {
            match slot {
                Some((copy, time)) => {
                    copy.clone_from(&msg.capture);
                    *time = t;
                }
                None => *slot = Some(((*msg.capture).clone(), t)),
            }
        }
        p.set.captures[k] = Some(msg.capture);
        if p.set.is_complete() {
            let time = p.set.time_us;
            // Older sets can no longer complete in order: let them go first.
            while let Some(i) = self.oldest_before(time) {
                self.flush(i, emit);
            }
            self.flush(slot, emit);
        }
    }

    /// Let incomplete sets that have waited longer than `max_wait` go.
    pub fn poll(&mut self, now: Instant, emit: &mut impl FnMut(Pooled<CaptureSet>)) {
        if let Some(w) = &self.warm
            && w.first
                .is_some_and(|t| now.saturating_duration_since(t) >= w.config.max_wait)
        {
            self.end_warm_up();
        }
        while let Some(i) = self.oldest() {
            let waited = self.pending[i]
                .as_ref()
                .map(|p| now.saturating_duration_since(p.created));
            if waited.is_some_and(|w| w >= self.config.max_wait) {
                self.flush(i, emit);
            } else {
                break;
            }
        }
    }

    /// Let every pending set go (end of stream).
    pub fn flush_all(&mut self, emit: &mut impl FnMut(Pooled<CaptureSet>)) {
        while let Some(i) = self.oldest() {
            self.flush(i, emit);
        }
    }

    fn oldest(&self) -> Option<usize> {
        self.oldest_before(i64::MAX)
    }

    fn oldest_before(&self, time: i64) -> Option<usize> {
        self.pending
            .iter()
            .enumerate()
            .filter_map(|(i, p)| p.as_ref().map(|p| (i, p.set.time_us)))
            .filter(|&(_, t)| t < time)
            .min_by_key(|&(_, t)| t)
            .map(|(i, _)| i)
    }

    /// Cameras missing from `set` whose previous frame is recent enough to stand in.
    fn fillable<'a>(
        &'a self,
        set: &'a CaptureSet,
        max_age_us: i64,
    ) -> impl Iterator<Item = usize> + 'a {
        set.captures
            .iter()
            .enumerate()
            .filter(|(_, c)| c.is_none())
            .filter_map(move |(k, _)| match self.previous.get(k) {
                Some(Some((_, time)))
                    if *time < set.time_us && set.time_us - *time <= max_age_us =>
                {
                    Some(k)
                }
                _ => None,
            })
    }

    fn flush(&mut self, slot: usize, emit: &mut impl FnMut(Pooled<CaptureSet>)) {
        let Some(Pending { mut set, .. }) = self.pending[slot].take() else {
            return;
        };
        self.last_time_us = Some(
            self.last_time_us
                .map_or(set.time_us, |l| l.max(set.time_us)),
        );
        let keep = if set.is_complete() {
            self.stats.complete += 1;
            true
        } else {
            let enough = match self.config.incomplete {
                IncompletePolicy::Emit { min_cameras } => set.present() >= min_cameras,
                IncompletePolicy::FillFromPrevious {
                    min_cameras,
                    max_age_us,
                } => set.present() + self.fillable(&set, max_age_us).count() >= min_cameras,
                IncompletePolicy::Drop => false,
            };
            if enough {
                self.stats.incomplete_emitted += 1;
            } else {
                self.stats.incomplete_dropped += 1;
            }
            enough
        };
        if keep {
            // Drift from the frames of this trigger only, before any stale copy joins them.
            self.follow_drift(&set);
            if let IncompletePolicy::FillFromPrevious { max_age_us, .. } = self.config.incomplete {
                for k in 0..set.captures.len() {
                    if self.fillable(&set, max_age_us).any(|j| j == k) {
                        let mut c = self.fill_pool.get();
                        if let Some(Some((prev, _))) = self.previous.get(k) {
                            c.clone_from(prev);
                        }
                        set.captures[k] = Some(c);
                        self.stats.filled += 1;
                    }
                }
            }
            set.sequence = self.next_sequence;
            self.next_sequence += 1;
            emit(set);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Rig {
        pool: Pool<Capture>,
        offsets: Vec<i64>,
        t0: Instant,
    }

    impl Rig {
        fn new(n: usize) -> Self {
            Self {
                pool: Pool::new(64, 0, Capture::default),
                offsets: (0..n as i64)
                    .map(|k| 1_000_000 * (k + 1) + 160 * k)
                    .collect(),
                t0: Instant::now(),
            }
        }

        /// Camera k's frame n, with a jitter in microseconds, arriving at `arrive_ms`.
        fn frame(&self, k: usize, n: u64, jitter_us: i64, arrive_ms: u64) -> CaptureMsg {
            let mut c = self.pool.get();
            c.camera_index = k;
            c.sequence = n;
            c.device_timestamp_us = (self.offsets[k] + n as i64 * 33_333 + jitter_us) as u64;
            CaptureMsg {
                capture: c,
                arrived: self.t0 + Duration::from_millis(arrive_ms),
            }
        }

        fn grouper(&self, policy: IncompletePolicy) -> Grouper {
            let mut cfg = GroupingConfig::for_rig(self.offsets.clone(), 30.0);
            cfg.incomplete = policy;
            Grouper::new(cfg)
        }
    }

    fn collect(out: &mut Vec<(u64, i64, Vec<Option<u64>>)>) -> impl FnMut(Pooled<CaptureSet>) + '_ {
        |s| {
            out.push((
                s.sequence,
                s.time_us,
                s.captures
                    .iter()
                    .map(|c| c.as_ref().map(|c| c.sequence))
                    .collect(),
            ))
        }
    }

    #[test]
    fn jittered_frames_group_by_trigger_in_any_arrival_order() {
        let rig = Rig::new(8);
        let mut g = rig.grouper(IncompletePolicy::Drop);
        let mut out = Vec::new();
        let jit = [37, -250, 120, -3, 400, -410, 90, 0];
        for n in 0..5u64 {
            // Cameras deliver in a scrambled order.
            for &k in &[3usize, 0, 7, 1, 6, 2, 5, 4] {
                g.push(
                    rig.frame(k, n, jit[(k + n as usize) % 8], n * 33),
                    &mut collect(&mut out),
                );
            }
        }
        assert_eq!(out.len(), 5);
        for (i, (seq, _, frames)) in out.iter().enumerate() {
            assert_eq!(*seq, i as u64);
            assert!(
                frames.iter().all(|f| *f == Some(i as u64)),
                "set {i}: {frames:?}"
            );
        }
        assert_eq!(g.stats().complete, 5);
    }

    #[test]
    fn a_missing_camera_yields_an_incomplete_set_after_the_wait() {
        let rig = Rig::new(8);
        let mut g = rig.grouper(IncompletePolicy::Emit { min_cameras: 4 });
        let mut out = Vec::new();
        for k in (0..8).filter(|&k| k != 5) {
            g.push(rig.frame(k, 0, 0, 0), &mut collect(&mut out));
        }
        assert!(out.is_empty(), "still waiting for camera 5");
        g.poll(rig.t0 + Duration::from_millis(10), &mut collect(&mut out));
        assert!(out.is_empty(), "not waited long enough");
        g.poll(rig.t0 + Duration::from_millis(80), &mut collect(&mut out));
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].2[5], None);
        assert_eq!(out[0].2.iter().filter(|f| f.is_some()).count(), 7);
        assert_eq!(g.stats().incomplete_emitted, 1);

        // With the Drop policy the same set goes nowhere.
        let mut g = rig.grouper(IncompletePolicy::Drop);
        let mut out = Vec::new();
        for k in (0..8).filter(|&k| k != 5) {
            g.push(rig.frame(k, 0, 0, 0), &mut collect(&mut out));
        }
        g.poll(rig.t0 + Duration::from_millis(80), &mut collect(&mut out));
        assert!(out.is_empty());
        assert_eq!(g.stats().incomplete_dropped, 1);
    }

    #[test]
    fn a_newer_complete_set_pushes_out_an_older_incomplete_one_and_its_straggler_is_late() {
        let rig = Rig::new(8);
        let mut g = rig.grouper(IncompletePolicy::Emit { min_cameras: 4 });
        let mut out = Vec::new();
        // Frame 0 from all but camera 2; then all of frame 1.
        for k in (0..8).filter(|&k| k != 2) {
            g.push(rig.frame(k, 0, 0, 0), &mut collect(&mut out));
        }
        for k in 0..8 {
            g.push(rig.frame(k, 1, 0, 33), &mut collect(&mut out));
        }
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].2[2], None, "set 0 left without camera 2");
        assert!(out[1].2.iter().all(|f| *f == Some(1)));
        // Camera 2's frame 0 finally arrives: late, dropped, counted.
        g.push(rig.frame(2, 0, 0, 40), &mut collect(&mut out));
        assert_eq!(out.len(), 2);
        assert_eq!(g.stats().late, 1);
        // An unknown camera and a duplicate are counted too.
        g.push(rig.frame(0, 2, 0, 66), &mut collect(&mut out));
        g.push(rig.frame(0, 2, 10, 66), &mut collect(&mut out));
        assert_eq!(g.stats().duplicate, 1);
        let mut stray = rig.frame(0, 3, 0, 70);
        stray.capture.camera_index = 9;
        g.push(stray, &mut collect(&mut out));
        assert_eq!(g.stats().unknown_camera, 1);
    }

    #[test]
    fn a_missing_frame_is_filled_from_that_cameras_previous_one_if_recent() {
        let rig = Rig::new(4);
        let mut g = rig.grouper(IncompletePolicy::FillFromPrevious {
            min_cameras: 4,
            max_age_us: 40_000,
        });
        let mut out = Vec::new();
        for k in 0..4 {
            g.push(rig.frame(k, 0, 0, 0), &mut collect(&mut out));
        }
        // Frame 1 lacks camera 3: filled with its frame 0 (one period old).
        for k in 0..3 {
            g.push(rig.frame(k, 1, 0, 33), &mut collect(&mut out));
        }
        g.poll(rig.t0 + Duration::from_millis(200), &mut collect(&mut out));
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].2, vec![Some(1), Some(1), Some(1), Some(0)]);
        assert_eq!(g.stats().filled, 1);
        assert_eq!(g.stats().incomplete_emitted, 1);
        // Frame 3 lacks camera 2, whose last frame (1) is two periods old: too old to stand
        // in, and three cameras are too few: dropped.
        for k in [0, 1, 3] {
            g.push(rig.frame(k, 3, 0, 100), &mut collect(&mut out));
        }
        g.poll(rig.t0 + Duration::from_millis(400), &mut collect(&mut out));
        assert_eq!(out.len(), 2);
        assert_eq!(g.stats().incomplete_dropped, 1);
    }

    #[test]
    fn frames_returned_with_their_set_go_back_to_their_pool() {
        let rig = Rig::new(2);
        let mut g = rig.grouper(IncompletePolicy::Drop);
        for n in 0..50u64 {
            let mut sets = Vec::new();
            for k in 0..2 {
                g.push(rig.frame(k, n, 0, n * 33), &mut |s| sets.push(s));
            }
            assert_eq!(sets.len(), 1);
        }
        assert!(
            rig.pool.created() <= 4,
            "captures recycled: {}",
            rig.pool.created()
        );
        assert!(
            g.sets_created() <= MAX_PENDING + 2,
            "sets recycled: {}",
            g.sets_created()
        );
    }

    #[test]
    fn sets_resume_after_the_grouper_was_held_up_longer_than_a_clock_jump() {
        // The soak's stall: the grouper's thread is held up (a starved or stopped host) for
        // more than CLOCK_JUMP_US while the cameras run on; every camera's next frame is then
        // over a second past the last set, all at once. That is time passing, not a device
        // clock: sets must form again at once, not wait for a camera to anchor a resync.
        let rig = Rig::new(8);
        let mut g = rig.grouper(IncompletePolicy::Emit { min_cameras: 4 });
        let mut out = Vec::new();
        for n in 0..10u64 {
            for k in 0..8 {
                g.push(rig.frame(k, n, 0, n * 33), &mut collect(&mut out));
            }
        }
        assert_eq!(out.len(), 10);
        // 1.5 s later (45 frames), the cameras' newest frames, in scrambled order.
        for n in 55..70u64 {
            for &k in &[3usize, 0, 7, 1, 6, 2, 5, 4] {
                g.push(rig.frame(k, n, 0, 1500 + n * 33), &mut collect(&mut out));
            }
        }
        let after: Vec<_> = out.iter().filter(|(_, _, f)| f[0] >= Some(55)).collect();
        assert!(
            after.len() >= 12,
            "sets formed again: {} of 15; {:?}",
            after.len(),
            g.stats()
        );
        assert!(after.iter().all(|(_, _, f)| f.iter().all(|x| x.is_some())));
        assert_eq!(g.stats().resumed, 1, "{:?}", g.stats());
        assert_eq!(g.stats().resynced, 0, "no clock moved");
        // The offsets are the configured ones still.
        assert_eq!(g.offsets_us(), &rig.offsets[..]);
    }

    #[test]
    fn one_cameras_clock_jump_is_still_resynced_against_the_others() {
        let rig = Rig::new(4);
        let mut g = rig.grouper(IncompletePolicy::Emit { min_cameras: 2 });
        let mut out = Vec::new();
        for n in 0..5u64 {
            for k in 0..4 {
                g.push(rig.frame(k, n, 0, n * 33), &mut collect(&mut out));
            }
        }
        // Camera 2's device clock jumps 50 s from frame 5 on.
        for n in 5..15u64 {
            for k in 0..4 {
                let mut f = rig.frame(k, n, 0, n * 33);
                if k == 2 {
                    f.capture.device_timestamp_us += 50_000_000;
                }
                g.push(f, &mut collect(&mut out));
            }
        }
        assert_eq!(g.stats().resynced, 1, "{:?}", g.stats());
        assert_eq!(g.stats().resumed, 0, "{:?}", g.stats());
        let last = &out.last().expect("sets").2;
        assert!(
            last.iter().all(|f| f.is_some()),
            "camera 2 back in the sets: {last:?}"
        );
    }
}
