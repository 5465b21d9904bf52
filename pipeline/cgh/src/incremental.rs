//! A viewer's field kept over time and updated by the points that changed.
//!
//! The Fresnel CGH is linear in its points: H(new) = H(old) + H(added) - H(removed). When a
//! mostly static scene gives a viewer nearly the same points frame after frame, adding the new
//! points' fields and subtracting the removed ones' costs only what changed. Each such update
//! adds f32 rounding that a full recompute would not have, so a full recompute is forced every
//! [`IncrementalConfig::full_every`] incremental updates; a diff larger than
//! [`IncrementalConfig::max_change_fraction`] of the points is recomputed in full too (it would
//! cost more than the full field).
//!
//! A point's identity is its exact bit pattern (x, y, z, amplitude): two points with the same
//! identity contribute exactly the same field, so the diff is exact by construction. A viewer
//! that moves maps every point to new hologram coordinates, which the diff then sees as "all
//! changed" (a full recompute); [`IncrementalField::invalidate`] forces one explicitly.
//!
//! With a budget ([`IncrementalConfig::min_psnr_db`], the rig file's `incremental = "auto"`)
//! the field judges by measurement whether diffing pays: it times its full recomputes and its
//! updates and takes the cheaper path each time, each path's cost the least of its last few
//! timings (a busy machine stretches timings; the size rule until the updates are timed); a
//! scene that changes everywhere (three recomputes in a row forced by the diff) puts it on
//! standby, where it computes in full without sorting or diffing, looking again every
//! [`PROBE_EVERY`] updates; and at each periodic recompute it measures its own drift (the
//! updated field against the recomputed one) and recomputes more often while the drift comes
//! within [`DRIFT_MARGIN_DB`] of the budget.

use crate::{
    CghError, CghPoint, Complex32, FresnelCgh, HologramGeometry, Zone, check_field_inputs,
};

/// When an [`IncrementalField`] recomputes in full.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IncrementalConfig {
    /// Most incremental updates between two full recomputes, >= 1 (bounds the f32 drift: each
    /// update adds about one rounding of the changed points' field per pixel).
    pub full_every: u32,
    /// A diff (added + removed) above this fraction of the new point count is recomputed in
    /// full, in `[0, 2]` (2: never for size alone).
    pub max_change_fraction: f64,
    /// Judge by measurement against this budget, dB (the PSNR bound the measured drift must
    /// keep above it; see the module's description), 10 to 150; `None`: fixed rules only.
    pub min_psnr_db: Option<f64>,
}

impl Default for IncrementalConfig {
    fn default() -> Self {
        Self {
            full_every: 50,
            max_change_fraction: 0.5,
            min_psnr_db: None,
        }
    }
}

/// Standing by, a field diffs the points again every this many updates.
pub const PROBE_EVERY: u32 = 16;

/// Recomputes forced by the diff's size in a row that put a measuring field on standby.
const STANDBY_AFTER: u32 = 3;

/// A measuring field recomputes twice as often while its drift's PSNR bound comes within
/// this many dB of the budget, and half as often (up to `full_every`) when it is three
/// times as far above.
pub const DRIFT_MARGIN_DB: f64 = 10.0;

/// Timings kept per path: a path's cost is the least of them.
const COST_SAMPLES: usize = 4;

/// Timed updates before the timings rather than the size rule choose the path.
const UPDATE_TIMINGS: u32 = 3;

impl IncrementalConfig {
    /// Checks the ranges documented on the fields.
    pub fn validate(&self) -> Result<(), CghError> {
        if self.full_every == 0 {
            return Err(CghError::InvalidParameter {
                name: "full_every",
                value: 0.0,
            });
        }
        let f = self.max_change_fraction;
        if !(0.0..=2.0).contains(&f) {
            return Err(CghError::InvalidParameter {
                name: "max_change_fraction",
                value: f,
            });
        }
        if let Some(db) = self.min_psnr_db
            && !(10.0..=150.0).contains(&db)
        {
            return Err(CghError::InvalidParameter {
                name: "min_psnr_db",
                value: db,
            });
        }
        Ok(())
    }
}

/// What one [`IncrementalField::update`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum UpdateKind {
    /// The same points as last time: nothing computed.
    #[default]
    Unchanged,
    /// The added points' field added, the removed ones' subtracted.
    Incremental,
    /// The whole field recomputed (first call, new geometry, wavelength or zone, a forced or
    /// periodic recompute, or too large a diff).
    Full,
    /// Recomputed in full without a diff: a measuring field on standby, the scene having
    /// changed everywhere (see [`IncrementalConfig::min_psnr_db`]).
    Standby,
}

/// What one update cost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// What was done.
    pub kind: UpdateKind,
    /// Points in the new set.
    pub points: usize,
    /// Points new since the last update (on a full recompute: still the diff, for the record).
    pub added: usize,
    /// Points gone since the last update.
    pub removed: usize,
    /// Point-pixel pairs evaluated (0 when unchanged).
    pub point_pixels: u64,
    /// Points computed whose zone misses the hologram.
    pub skipped_outside: usize,
    /// A measuring field's drift at this update's periodic recompute: the PSNR bound (dB,
    /// -20 log10 of the updated field's relative L2 error against the recomputed one; the
    /// reconstruction's PSNR is at least this) - `None` when not measured.
    pub drift_psnr_db: Option<f64>,
}

/// The PSNR bound of a relative L2 error, dB (capped at 300 for an exact match).
fn psnr_bound_db(rel_l2: f64) -> f64 {
    if rel_l2 > 0.0 {
        (-20.0 * rel_l2.log10()).min(300.0)
    } else {
        300.0
    }
}

/// What a measuring field has learnt.
#[derive(Debug, Clone, Copy)]
struct Measured {
    min_psnr_db: f64,
    /// Seconds per point of a full recompute.
    full: Cost,
    /// Seconds per added or removed point of an update.
    update: Cost,
    /// Recomputes in a row forced by the diff.
    too_many_run: u32,
    standby: bool,
    /// Updates since standing by or since the last probe.
    since_probe: u32,
    /// Updates between periodic recomputes now, 1 to `full_every`.
    interval: u32,
}

/// One path's cost per point, from its last [`COST_SAMPLES`] timings. The least of them is
/// the estimate: a busy machine only ever stretches a timing (a preempted thread), and an
/// estimate that one stretched timing made dear would keep its path from being taken, and
/// so from being timed again.
#[derive(Clone, Copy, Debug, Default)]
struct Cost {
    recent_s: [f64; COST_SAMPLES],
    timed: u32,
}

impl Cost {
    fn push(&mut self, s_per_point: f64) {
        if s_per_point.is_finite() && s_per_point >= 0.0 {
            self.recent_s[self.timed as usize % COST_SAMPLES] = s_per_point;
            self.timed = self.timed.saturating_add(1);
        }
    }

    /// Seconds per point, once timed at least `min_timings` times.
    fn estimate(&self, min_timings: u32) -> Option<f64> {
        (self.timed >= min_timings.max(1)).then(|| {
            self.recent_s[..(self.timed as usize).min(COST_SAMPLES)]
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min)
        })
    }
}

/// A point's identity: the bits of x, y, z (f64) and amplitude (f32).
type Key = [u64; 4];

fn key_of(p: &CghPoint) -> Key {
    [
        p.x_m.to_bits(),
        p.y_m.to_bits(),
        p.z_m.to_bits(),
        u64::from(p.amplitude.to_bits()),
    ]
}

fn point_of(k: &Key) -> CghPoint {
    CghPoint {
        x_m: f64::from_bits(k[0]),
        y_m: f64::from_bits(k[1]),
        z_m: f64::from_bits(k[2]),
        // The low 32 bits hold the f32's bits (set by key_of).
        amplitude: f32::from_bits(k[3] as u32),
    }
}

/// One viewer's (one wavelength's) f32 field, kept and updated incrementally. Buffers are
/// reused: once warm, an update with no more points than before allocates nothing.
#[derive(Debug)]
pub struct IncrementalField {
    config: IncrementalConfig,
    cgh: FresnelCgh,
    field: Vec<Complex32>,
    /// What the field was computed for; `None` until the first update or after invalidate.
    basis: Option<(HologramGeometry, f64, Zone)>,
    /// The contributing points' identities, sorted.
    current: Vec<Key>,
    next: Vec<Key>,
    added: Vec<CghPoint>,
    removed: Vec<CghPoint>,
    since_full: u32,
    /// With a budget: the costs and drift measured so far.
    measured: Option<Measured>,
    /// A measuring field's fresh recompute at a periodic check (reused).
    check: Vec<Complex32>,
}

impl IncrementalField {
    /// An empty field; the first update computes it in full. Errors: `config` out of range.
    pub fn new(config: IncrementalConfig) -> Result<Self, CghError> {
        config.validate()?;
        Ok(Self {
            config,
            cgh: FresnelCgh::new(),
            field: Vec::new(),
            basis: None,
            current: Vec::new(),
            next: Vec::new(),
            added: Vec::new(),
            removed: Vec::new(),
            since_full: 0,
            measured: config.min_psnr_db.map(|min_psnr_db| Measured {
                min_psnr_db,
                full: Cost::default(),
                update: Cost::default(),
                too_many_run: 0,
                standby: false,
                since_probe: 0,
                interval: config.full_every,
            }),
            check: Vec::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &IncrementalConfig {
        &self.config
    }

    /// The field of the last update's points (row-major, `width * height`; empty before the
    /// first update).
    pub fn field(&self) -> &[Complex32] {
        &self.field
    }

    /// Incremental updates since the last full recompute.
    pub fn since_full(&self) -> u32 {
        self.since_full
    }

    /// Room for sets of up to `max_points` points, so that updates within it allocate
    /// nothing (the diff's added and removed sets can each hold every point).
    pub fn reserve(&mut self, max_points: usize) {
        for keys in [&mut self.current, &mut self.next] {
            keys.reserve(max_points.saturating_sub(keys.len()));
        }
        for set in [&mut self.added, &mut self.removed] {
            set.reserve(max_points.saturating_sub(set.len()));
        }
    }

    /// A measuring field on standby (the scene changing everywhere: computed in full, no
    /// diff); `false` without a budget.
    pub fn standing_by(&self) -> bool {
        self.measured.is_some_and(|m| m.standby)
    }

    /// A measuring field's updates between periodic recomputes now (`full_every` without a
    /// budget).
    pub fn interval(&self) -> u32 {
        self.measured.map_or(self.config.full_every, |m| m.interval)
    }

    /// Forget the field: the next update recomputes it in full (a moved viewer).
    pub fn invalidate(&mut self) {
        self.basis = None;
    }

    /// Bring the field to that of `points` (paper eq. 8 in f32, as [`FresnelCgh::compute`]),
    /// computing only the points that came and went where that is allowed.
    ///
    /// Errors (the field left as it was): bad geometry or wavelength, a bad point (first
    /// offending index), as [`FresnelCgh::compute`].
    pub fn update(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        zone: Zone,
    ) -> Result<UpdateStats, CghError> {
        check_field_inputs(points, geom, wavelength_m, None)?;
        let same_basis = self.basis == Some((*geom, wavelength_m, zone));
        if let Some(m) = &mut self.measured
            && m.standby
        {
            m.since_probe += 1;
            let probe = m.since_probe >= PROBE_EVERY;
            self.current.clear();
            if probe {
                // A probe: this set's keys kept, so that the next update diffs against them;
                // one more recompute forced by the diff puts the field back on standby.
                m.since_probe = 0;
                m.standby = false;
                m.too_many_run = STANDBY_AFTER - 1;
                self.current.extend(points.iter().map(key_of));
                self.current.sort_unstable();
            }
            let mut stats = self.recompute(points, geom, wavelength_m, zone)?;
            stats.kind = UpdateKind::Standby;
            return Ok(stats);
        }
        self.next.clear();
        self.next.extend(points.iter().map(key_of));
        self.next.sort_unstable();
        self.diff();
        let changed = self.added.len() + self.removed.len();
        let timed = self
            .measured
            .and_then(|m| Some((m.full.estimate(1)?, m.update.estimate(UPDATE_TIMINGS)?)));
        let too_many = match timed {
            Some((full, update)) => changed as f64 * update >= points.len() as f64 * full,
            None => changed as f64 > self.config.max_change_fraction * points.len().max(1) as f64,
        };
        let interval = self.interval();
        let mut stats = if same_basis && changed == 0 {
            UpdateStats {
                kind: UpdateKind::Unchanged,
                points: points.len(),
                ..UpdateStats::default()
            }
        } else if same_basis && !too_many && self.since_full < interval {
            self.apply_diff(points.len(), geom, wavelength_m, zone)?
        } else if same_basis && !too_many && self.measured.is_some() {
            // The periodic recompute of a measuring field: the update first, then the
            // recompute beside it, the difference being the drift.
            let update = self.apply_diff(points.len(), geom, wavelength_m, zone)?;
            self.check.resize(geom.pixels(), Complex32::new(0.0, 0.0));
            let t0 = std::time::Instant::now();
            let s = self
                .cgh
                .compute(points, geom, wavelength_m, zone, &mut self.check)?;
            if let Some(m) = &mut self.measured
                && !points.is_empty()
            {
                m.full
                    .push(t0.elapsed().as_secs_f64() / points.len() as f64);
            }
            let db = psnr_bound_db(crate::relative_l2(&self.field, &self.check));
            std::mem::swap(&mut self.field, &mut self.check);
            self.since_full = 0;
            if let Some(m) = &mut self.measured {
                m.interval = if db < m.min_psnr_db + DRIFT_MARGIN_DB {
                    (m.interval / 2).max(1)
                } else if db > m.min_psnr_db + 3.0 * DRIFT_MARGIN_DB {
                    m.interval.saturating_mul(2).min(self.config.full_every)
                } else {
                    m.interval
                };
            }
            UpdateStats {
                kind: UpdateKind::Full,
                points: points.len(),
                // Both were computed: the work counts both.
                point_pixels: update.point_pixels + s.point_pixels,
                skipped_outside: s.skipped_outside,
                drift_psnr_db: Some(db),
                ..UpdateStats::default()
            }
        } else {
            self.recompute(points, geom, wavelength_m, zone)?
        };
        if let Some(m) = &mut self.measured {
            let forced = same_basis && too_many && stats.kind == UpdateKind::Full;
            m.too_many_run = if forced { m.too_many_run + 1 } else { 0 };
            if m.too_many_run >= STANDBY_AFTER {
                m.standby = true;
                m.since_probe = 0;
            }
        }
        stats.added = self.added.len();
        stats.removed = self.removed.len();
        std::mem::swap(&mut self.current, &mut self.next);
        Ok(stats)
    }

    /// The field of `points` computed in full (timed when measuring).
    fn recompute(
        &mut self,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        zone: Zone,
    ) -> Result<UpdateStats, CghError> {
        let t0 = std::time::Instant::now();
        self.field.resize(geom.pixels(), Complex32::new(0.0, 0.0));
        // On error the old basis no longer describes the field's buffer: forget it.
        self.basis = None;
        let s = self
            .cgh
            .compute(points, geom, wavelength_m, zone, &mut self.field)?;
        self.basis = Some((*geom, wavelength_m, zone));
        self.since_full = 0;
        if self.measured.is_some() {
            // The periodic check's buffer, made while warming up rather than at the check.
            self.check.resize(geom.pixels(), Complex32::new(0.0, 0.0));
        }
        if let Some(m) = &mut self.measured
            && !points.is_empty()
        {
            m.full
                .push(t0.elapsed().as_secs_f64() / points.len() as f64);
        }
        Ok(UpdateStats {
            kind: UpdateKind::Full,
            points: points.len(),
            point_pixels: s.point_pixels,
            skipped_outside: s.skipped_outside,
            ..UpdateStats::default()
        })
    }

    /// The added points' field added to the kept one and the removed ones' subtracted (timed
    /// when measuring).
    fn apply_diff(
        &mut self,
        points: usize,
        geom: &HologramGeometry,
        wavelength_m: f64,
        zone: Zone,
    ) -> Result<UpdateStats, CghError> {
        let t0 = std::time::Instant::now();
        let mut stats = UpdateStats {
            kind: UpdateKind::Incremental,
            points,
            ..UpdateStats::default()
        };
        for (set, subtract) in [(&self.added, false), (&self.removed, true)] {
            if set.is_empty() {
                continue;
            }
            let s =
                self.cgh
                    .accumulate(set, geom, wavelength_m, zone, subtract, &mut self.field)?;
            stats.point_pixels += s.point_pixels;
            stats.skipped_outside += s.skipped_outside;
        }
        self.since_full += 1;
        let changed = self.added.len() + self.removed.len();
        if let Some(m) = &mut self.measured
            && changed > 0
        {
            m.update.push(t0.elapsed().as_secs_f64() / changed as f64);
        }
        Ok(stats)
    }

    /// Fills `added` (in `next`, not `current`) and `removed` (the reverse), as multisets.
    fn diff(&mut self) {
        self.added.clear();
        self.removed.clear();
        let (a, b) = (&self.current, &self.next);
        let (mut i, mut j) = (0, 0);
        while i < a.len() && j < b.len() {
            match a[i].cmp(&b[j]) {
                std::cmp::Ordering::Equal => {
                    i += 1;
                    j += 1;
                }
                std::cmp::Ordering::Less => {
                    self.removed.push(point_of(&a[i]));
                    i += 1;
                }
                std::cmp::Ordering::Greater => {
                    self.added.push(point_of(&b[j]));
                    j += 1;
                }
            }
        }
        self.removed.extend(a[i..].iter().map(point_of));
        self.added.extend(b[j..].iter().map(point_of));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::rng::Rng;

    const LAMBDA: f64 = 520e-9;

    fn geom() -> HologramGeometry {
        HologramGeometry {
            width: 96,
            height: 80,
            pitch_m: 8e-6,
        }
    }

    fn random_point(rng: &mut Rng) -> CghPoint {
        CghPoint {
            x_m: (rng.uniform() - 0.5) * 0.6e-3,
            y_m: (rng.uniform() - 0.5) * 0.5e-3,
            z_m: 0.004 + rng.uniform() * 0.002,
            amplitude: 0.2 + rng.uniform() as f32,
        }
    }

    fn full(points: &[CghPoint]) -> Vec<Complex32> {
        let mut out = vec![Complex32::new(0.0, 0.0); geom().pixels()];
        FresnelCgh::new()
            .compute(points, &geom(), LAMBDA, Zone::Nyquist, &mut out)
            .unwrap();
        out
    }

    /// A scene of `n_static` fixed points and `n_moving` that are replaced every frame.
    fn frames(n_static: usize, n_moving: usize, count: usize) -> Vec<Vec<CghPoint>> {
        let mut rng = Rng::new(7);
        let fixed: Vec<CghPoint> = (0..n_static).map(|_| random_point(&mut rng)).collect();
        (0..count)
            .map(|_| {
                let mut f = fixed.clone();
                f.extend((0..n_moving).map(|_| random_point(&mut rng)));
                f
            })
            .collect()
    }

    #[test]
    fn fifty_updates_match_a_full_recompute() {
        let cfg = IncrementalConfig {
            full_every: 1000,
            max_change_fraction: 0.5,
            min_psnr_db: None,
        };
        let mut inc = IncrementalField::new(cfg).unwrap();
        let frames = frames(300, 30, 51);
        let mut kinds = Vec::new();
        for f in &frames {
            kinds.push(inc.update(f, &geom(), LAMBDA, Zone::Nyquist).unwrap().kind);
        }
        assert_eq!(kinds[0], UpdateKind::Full);
        assert!(kinds[1..].iter().all(|&k| k == UpdateKind::Incremental));
        let err = crate::relative_l2(inc.field(), &full(&frames[50]));
        assert!(err <= 1e-5, "relative L2 after 50 updates {err}");
        assert!(err > 0.0, "incremental arithmetic differs from a recompute");
    }

    #[test]
    fn drift_grows_and_the_periodic_recompute_resets_it() {
        let frames = frames(200, 40, 201);
        let mut inc = IncrementalField::new(IncrementalConfig {
            full_every: 100,
            max_change_fraction: 1.0,
            min_psnr_db: None,
        })
        .unwrap();
        let mut errs = Vec::new();
        for f in &frames {
            let s = inc.update(f, &geom(), LAMBDA, Zone::Nyquist).unwrap();
            errs.push((s.kind, crate::relative_l2(inc.field(), &full(f))));
        }
        // Updates 1..=100 incremental, 101 full, 102..=200 incremental again.
        assert_eq!(errs[101].0, UpdateKind::Full);
        assert_eq!(errs[101].1, 0.0, "a full recompute is exactly a recompute");
        assert!(errs[100].0 == UpdateKind::Incremental);
        // The first update's error is the floor of two summation orders (the full sum against
        // the kept field plus the change); the drift grows on top of it, update by update.
        let mean = |r: std::ops::Range<usize>| {
            let n = r.len() as f64;
            errs[r].iter().map(|e| e.1).sum::<f64>() / n
        };
        let (early, mid, late) = (mean(1..6), mean(46..51), mean(96..101));
        assert!(
            early < mid && mid < late && late > 1.5 * early,
            "drift grows: early {early:.3e}, mid {mid:.3e}, late {late:.3e}"
        );
        assert!(errs[106].1 < late, "reset by the recompute");
    }

    #[test]
    fn adding_and_removing_a_point_leaves_the_field() {
        let base = frames(150, 0, 1).remove(0);
        let mut inc = IncrementalField::new(IncrementalConfig::default()).unwrap();
        inc.update(&base, &geom(), LAMBDA, Zone::Nyquist).unwrap();
        let before = inc.field().to_vec();
        let mut with = base.clone();
        with.push(CghPoint {
            x_m: 1e-5,
            y_m: -2e-5,
            z_m: 0.005,
            amplitude: 1.0,
        });
        let s = inc.update(&with, &geom(), LAMBDA, Zone::Nyquist).unwrap();
        assert_eq!(
            (s.kind, s.added, s.removed),
            (UpdateKind::Incremental, 1, 0)
        );
        let s = inc.update(&base, &geom(), LAMBDA, Zone::Nyquist).unwrap();
        assert_eq!(
            (s.kind, s.added, s.removed),
            (UpdateKind::Incremental, 0, 1)
        );
        let peak = before.iter().map(|c| c.norm()).fold(0.0f32, f32::max);
        for (a, b) in inc.field().iter().zip(&before) {
            // One add and one subtract: a couple of f32 roundings of the field's magnitude.
            assert!((a - b).norm() <= 4.0 * f32::EPSILON * peak, "{a} vs {b}");
        }
    }

    #[test]
    fn an_unchanged_scene_costs_nothing() {
        let base = frames(100, 0, 1).remove(0);
        let mut inc = IncrementalField::new(IncrementalConfig::default()).unwrap();
        let first = inc.update(&base, &geom(), LAMBDA, Zone::Nyquist).unwrap();
        assert!(first.point_pixels > 0);
        let before = inc.field().to_vec();
        // The same points in another order are the same set.
        let mut shuffled = base.clone();
        shuffled.reverse();
        for _ in 0..3 {
            let s = inc
                .update(&shuffled, &geom(), LAMBDA, Zone::Nyquist)
                .unwrap();
            assert_eq!(s.kind, UpdateKind::Unchanged);
            assert_eq!((s.point_pixels, s.added, s.removed), (0, 0, 0));
        }
        assert_eq!(inc.field(), &before[..]);
        assert_eq!(inc.since_full(), 0);
    }

    #[test]
    fn large_diffs_new_bases_and_invalidation_recompute() {
        let f = frames(50, 50, 3);
        let mut inc = IncrementalField::new(IncrementalConfig {
            full_every: 10,
            max_change_fraction: 0.3,
            min_psnr_db: None,
        })
        .unwrap();
        inc.update(&f[0], &geom(), LAMBDA, Zone::Nyquist).unwrap();
        // 100 of 100 points changed: above 0.3.
        let s = inc.update(&f[1], &geom(), LAMBDA, Zone::Nyquist).unwrap();
        assert_eq!((s.kind, s.added, s.removed), (UpdateKind::Full, 50, 50));
        let s = inc.update(&f[1], &geom(), 638e-9, Zone::Nyquist).unwrap();
        assert_eq!(s.kind, UpdateKind::Full, "new wavelength");
        inc.invalidate();
        let s = inc.update(&f[1], &geom(), 638e-9, Zone::Nyquist).unwrap();
        assert_eq!(s.kind, UpdateKind::Full, "invalidated");
    }

    #[test]
    fn bad_input_is_refused_and_the_field_kept() {
        assert!(
            IncrementalField::new(IncrementalConfig {
                full_every: 0,
                max_change_fraction: 0.5,
                min_psnr_db: None,
            })
            .is_err()
        );
        let base = frames(20, 0, 1).remove(0);
        let mut inc = IncrementalField::new(IncrementalConfig::default()).unwrap();
        inc.update(&base, &geom(), LAMBDA, Zone::Nyquist).unwrap();
        let before = inc.field().to_vec();
        let mut bad = base.clone();
        bad[3].z_m = f64::NAN;
        let e = inc
            .update(&bad, &geom(), LAMBDA, Zone::Nyquist)
            .unwrap_err();
        assert!(matches!(e, CghError::NonFinitePoint { index: 3, .. }));
        assert_eq!(inc.field(), &before[..]);
        let s = inc.update(&base, &geom(), LAMBDA, Zone::Nyquist).unwrap();
        assert_eq!(s.kind, UpdateKind::Unchanged);
    }

    #[test]
    fn a_stretched_timing_does_not_make_a_path_dear() {
        let mut c = Cost::default();
        assert_eq!(c.estimate(1), None);
        // The first timing stretched a thousandfold by a preemption, then ordinary ones.
        c.push(1e-3);
        assert_eq!(c.estimate(1), Some(1e-3));
        c.push(1e-6);
        assert_eq!(c.estimate(3), None, "two timings are not yet three");
        c.push(1.2e-6);
        assert_eq!(c.estimate(3), Some(1e-6));
        // The path really became dearer: once its last timings all say so, so does the cost.
        for _ in 0..COST_SAMPLES {
            c.push(5e-6);
        }
        assert_eq!(c.estimate(3), Some(5e-6));
        c.push(f64::NAN);
        assert_eq!(c.estimate(3), Some(5e-6), "a NaN timing is not kept");
    }

    fn measuring(min_psnr_db: f64, full_every: u32) -> IncrementalField {
        IncrementalField::new(IncrementalConfig {
            full_every,
            min_psnr_db: Some(min_psnr_db),
            ..IncrementalConfig::default()
        })
        .unwrap()
    }

    #[test]
    fn a_scene_changing_everywhere_stands_by_and_probes_without_loss() {
        // Every point new every frame: nothing to gain from a diff.
        let f = frames(0, 120, 2 * PROBE_EVERY as usize + 8);
        let mut inc = measuring(40.0, 50);
        let mut kinds = Vec::new();
        for frame in &f {
            let s = inc.update(frame, &geom(), LAMBDA, Zone::Nyquist).unwrap();
            // Whatever the path, the field is the full recompute's and costs what it does.
            let plain = full(frame);
            assert_eq!(inc.field(), &plain[..]);
            let mut one = IncrementalField::new(IncrementalConfig::default()).unwrap();
            let reference = one.update(frame, &geom(), LAMBDA, Zone::Nyquist).unwrap();
            assert_eq!(s.point_pixels, reference.point_pixels);
            kinds.push(s.kind);
        }
        // The first, then three recomputes forced by the diff: on standby from then on.
        assert!(
            kinds[..4].iter().all(|&k| k == UpdateKind::Full),
            "{kinds:?}"
        );
        assert!(inc.standing_by() || kinds.last() == Some(&UpdateKind::Full));
        let standby = kinds.iter().filter(|&&k| k == UpdateKind::Standby).count();
        assert!(standby >= kinds.len() - 8, "{kinds:?}");
        // Every PROBE_EVERY-th standby update keeps its keys; the next one diffs, finds the
        // scene still changing and stands by again.
        let probes = kinds
            .windows(2)
            .filter(|w| w == &[UpdateKind::Standby, UpdateKind::Full])
            .count();
        assert_eq!(probes, 2, "{kinds:?}");
    }

    #[test]
    fn a_scene_that_stills_leaves_standby_at_the_next_probe() {
        let moving = frames(0, 100, 6);
        let still = moving[5].clone();
        let mut inc = measuring(40.0, 50);
        for f in &moving {
            inc.update(f, &geom(), LAMBDA, Zone::Nyquist).unwrap();
        }
        assert!(inc.standing_by());
        let mut kinds = Vec::new();
        for _ in 0..PROBE_EVERY + 3 {
            kinds.push(
                inc.update(&still, &geom(), LAMBDA, Zone::Nyquist)
                    .unwrap()
                    .kind,
            );
        }
        assert!(!inc.standing_by(), "{kinds:?}");
        assert_eq!(kinds.last(), Some(&UpdateKind::Unchanged), "{kinds:?}");
        assert_eq!(inc.field(), &full(&still)[..]);
    }

    #[test]
    fn the_drift_is_measured_at_each_periodic_recompute_and_held_within_the_budget() {
        let f = frames(2000, 20, 41);
        // A loose budget: the drift (f32 rounding, ~1e-6) is far above it and the interval
        // stays as configured.
        let mut loose = measuring(40.0, 10);
        let mut drifts = Vec::new();
        for frame in &f {
            let s = loose.update(frame, &geom(), LAMBDA, Zone::Nyquist).unwrap();
            if let Some(db) = s.drift_psnr_db {
                // Measured against an independent recompute of the same points.
                assert_eq!(loose.field(), &full(frame)[..]);
                drifts.push(db);
            }
        }
        assert_eq!(drifts.len(), 3, "every 10 updates after the first");
        assert!(
            drifts.iter().all(|&db| db > 80.0 && db < 300.0),
            "{drifts:?}"
        );
        assert_eq!(loose.interval(), 10);
        // A budget the drift cannot keep: the field recomputes ever more often, down to
        // every update.
        let mut strict = measuring(150.0, 8);
        for frame in &f {
            strict
                .update(frame, &geom(), LAMBDA, Zone::Nyquist)
                .unwrap();
        }
        assert_eq!(strict.interval(), 1);
    }
}
