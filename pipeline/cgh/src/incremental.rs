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
}

impl Default for IncrementalConfig {
    fn default() -> Self {
        Self {
            full_every: 50,
            max_change_fraction: 0.5,
        }
    }
}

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
}

/// What one update cost.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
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
        self.next.clear();
        self.next.extend(points.iter().map(key_of));
        self.next.sort_unstable();
        self.diff();
        let mut stats = UpdateStats {
            points: points.len(),
            added: self.added.len(),
            removed: self.removed.len(),
            ..UpdateStats::default()
        };
        let same_basis = self.basis == Some((*geom, wavelength_m, zone));
        let changed = self.added.len() + self.removed.len();
        let too_many =
            changed as f64 > self.config.max_change_fraction * points.len().max(1) as f64;
        if same_basis && changed == 0 {
            stats.kind = UpdateKind::Unchanged;
        } else if same_basis && !too_many && self.since_full < self.config.full_every {
            for (set, subtract) in [(&self.added, false), (&self.removed, true)] {
                if set.is_empty() {
                    continue;
                }
                let s = self.cgh.accumulate(
                    set,
                    geom,
                    wavelength_m,
                    zone,
                    subtract,
                    &mut self.field,
                )?;
                stats.point_pixels += s.point_pixels;
                stats.skipped_outside += s.skipped_outside;
            }
            self.since_full += 1;
            stats.kind = UpdateKind::Incremental;
        } else {
            self.field.resize(geom.pixels(), Complex32::new(0.0, 0.0));
            // On error the old basis no longer describes the field's buffer: forget it.
            self.basis = None;
            let s = self
                .cgh
                .compute(points, geom, wavelength_m, zone, &mut self.field)?;
            stats.point_pixels = s.point_pixels;
            stats.skipped_outside = s.skipped_outside;
            self.basis = Some((*geom, wavelength_m, zone));
            self.since_full = 0;
            stats.kind = UpdateKind::Full;
        }
        std::mem::swap(&mut self.current, &mut self.next);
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

    fn rel_l2(a: &[Complex32], b: &[Complex32]) -> f64 {
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for (x, y) in a.iter().zip(b) {
            num += f64::from((x - y).norm_sqr());
            den += f64::from(y.norm_sqr());
        }
        (num / den).sqrt()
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
        };
        let mut inc = IncrementalField::new(cfg).unwrap();
        let frames = frames(300, 30, 51);
        let mut kinds = Vec::new();
        for f in &frames {
            kinds.push(inc.update(f, &geom(), LAMBDA, Zone::Nyquist).unwrap().kind);
        }
        assert_eq!(kinds[0], UpdateKind::Full);
        assert!(kinds[1..].iter().all(|&k| k == UpdateKind::Incremental));
        let err = rel_l2(inc.field(), &full(&frames[50]));
        assert!(err <= 1e-5, "relative L2 after 50 updates {err}");
        assert!(err > 0.0, "incremental arithmetic differs from a recompute");
    }

    #[test]
    fn drift_grows_and_the_periodic_recompute_resets_it() {
        let frames = frames(200, 40, 201);
        let mut inc = IncrementalField::new(IncrementalConfig {
            full_every: 100,
            max_change_fraction: 1.0,
        })
        .unwrap();
        let mut errs = Vec::new();
        for f in &frames {
            let s = inc.update(f, &geom(), LAMBDA, Zone::Nyquist).unwrap();
            errs.push((s.kind, rel_l2(inc.field(), &full(f))));
        }
        // Updates 1..=100 incremental, 101 full, 102..=200 incremental again.
        assert_eq!(errs[101].0, UpdateKind::Full);
        assert_eq!(errs[101].1, 0.0, "a full recompute is exactly a recompute");
        assert!(errs[100].0 == UpdateKind::Incremental);
        let early: f64 = errs[1..6].iter().map(|e| e.1).sum::<f64>() / 5.0;
        let late: f64 = errs[96..101].iter().map(|e| e.1).sum::<f64>() / 5.0;
        assert!(
            late > 2.0 * early,
            "drift grows: early {early}, late {late}"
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
                max_change_fraction: 0.5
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
}
