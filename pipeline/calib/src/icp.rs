//! Markerless refinement: point-to-plane ICP between overlapping cameras' clouds, pairwise or
//! jointly over every overlapping pair (the reference camera fixed), with nearest neighbours
//! from a voxel hash and trimmed correspondences.
//!
//! Residual of a correspondence (point `p` of camera `a`, nearest point `q` with normal `n` of
//! camera `b`): `n_w . (T_a p - T_b q)` in the world frame, metres; `n_w = R_b n`.

use crate::linalg::{cholesky_solve, left_update};
use crate::{CalibError, Pose, Status};
use glam::DVec3;
use holorig_core::hash::IntMap;
use rayon::prelude::*;

/// A camera's cloud in its own depth-camera frame: points (m) with unit normals.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Cloud {
    /// Points, metres.
    pub points_m: Vec<DVec3>,
    /// Unit normals, one per point.
    pub normals: Vec<DVec3>,
}

/// ICP settings.
#[derive(Clone, Debug, PartialEq)]
pub struct IcpConfig {
    /// Nearest neighbours farther than this are no correspondence, metres (also the voxel size).
    pub max_distance_m: f64,
    /// Keep this fraction of correspondences with the smallest residuals (trimmed ICP).
    pub trim_fraction: f64,
    /// Most iterations.
    pub max_iterations: usize,
    /// Converged when no pose moves by more than this (rad and m) in an iteration.
    pub step_tolerance: f64,
    /// Fewest correspondences per pair.
    pub min_correspondences: usize,
}

impl Default for IcpConfig {
    fn default() -> Self {
        Self {
            max_distance_m: 0.03,
            trim_fraction: 0.8,
            max_iterations: 60,
            step_tolerance: 1e-7,
            min_correspondences: 50,
        }
    }
}

/// Result of an ICP run.
#[derive(Clone, Debug, PartialEq)]
pub struct IcpSolution {
    /// Camera-to-world poses (the reference's unchanged).
    pub poses: Vec<Pose>,
    /// Iterations run.
    pub iterations: usize,
    /// Correspondences used per pair in the last iteration.
    pub correspondences: Vec<usize>,
    /// RMS point-to-plane residual of the used correspondences, metres.
    pub rms_m: f64,
    /// How it ended.
    pub status: Status,
}

/// Voxel hash of one cloud for nearest-neighbour queries within a reach: the point indices
/// sorted by voxel, each voxel's run found through a hash of its packed key. The voxels are
/// twice the reach, so that the 2 x 2 x 2 voxels nearest a query hold every point within
/// reach of it: 8 lookups a query instead of the 27 of voxels the reach's size (the lookups
/// were most of a query's cost).
pub(crate) struct Grid {
    reach: f64,
    cell: f64,
    runs: IntMap<(u32, u32)>,
    ids: Vec<u32>,
}

impl Grid {
    /// The grid of `points` for queries within `reach` (metres).
    pub(crate) fn new(points: &[DVec3], reach: f64) -> Self {
        let cell = 2.0 * reach;
        let mut keyed: Vec<(u64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (Self::pack(Self::key(*p, cell)), i as u32))
            .collect();
        keyed.sort_unstable();
        let mut runs: IntMap<(u32, u32)> = IntMap::default();
        for (at, &(k, _)) in keyed.iter().enumerate() {
            runs.entry(k).or_insert((at as u32, at as u32)).1 = at as u32 + 1;
        }
        Self {
            reach,
            cell,
            runs,
            ids: keyed.into_iter().map(|(_, i)| i).collect(),
        }
    }

    fn key(p: DVec3, cell: f64) -> [i64; 3] {
        let k = (p / cell).floor();
        [k.x as i64, k.y as i64, k.z as i64]
    }

    /// 21 bits per axis: voxels farther apart than 2^21 cells share a key, which costs only
    /// distance checks (every candidate's distance is checked).
    fn pack(k: [i64; 3]) -> u64 {
        const MASK: i64 = (1 << 21) - 1;
        (k[0] & MASK) as u64 | ((k[1] & MASK) as u64) << 21 | ((k[2] & MASK) as u64) << 42
    }

    /// Nearest point within the reach of `q`.
    pub(crate) fn nearest(&self, q: DVec3, points: &[DVec3]) -> Option<usize> {
        let s = q / self.cell;
        let f = s.floor();
        // Per axis the voxel and its neighbour on the side of the voxel's half `q` is in.
        let lo = |v: f64, fl: f64| fl as i64 - i64::from(v - fl < 0.5);
        let base = [lo(s.x, f.x), lo(s.y, f.y), lo(s.z, f.z)];
        let mut best = (self.reach * self.reach, None);
        for dx in 0..2 {
            for dy in 0..2 {
                for dz in 0..2 {
                    let key = Self::pack([base[0] + dx, base[1] + dy, base[2] + dz]);
                    let Some(&(from, to)) = self.runs.get(&key) else {
                        continue;
                    };
                    for &i in &self.ids[from as usize..to as usize] {
                        let d = (points[i as usize] - q).length_squared();
                        if d < best.0 {
                            best = (d, Some(i as usize));
                        }
                    }
                }
            }
        }
        best.1
    }
}

/// Each camera's block of six in the parameter vector of a joint solve, `None` for the
/// reference (held fixed).
pub(crate) fn pose_slots(n: usize, reference: usize) -> Vec<Option<usize>> {
    (0..n)
        .map(|c| (c != reference).then(|| if c < reference { c } else { c - 1 }))
        .collect()
}

/// Every non-reference pose moved by its block of `delta` (rotation vector, translation).
pub(crate) fn apply_step(poses: &mut [Pose], slot: &[Option<usize>], delta: &[f64]) {
    for (pose, s) in poses.iter_mut().zip(slot) {
        if let Some(s) = s {
            let d = &delta[6 * s..6 * s + 6];
            *pose = left_update(
                pose,
                DVec3::new(d[0], d[1], d[2]),
                DVec3::new(d[3], d[4], d[5]),
            );
        }
    }
}

fn check(clouds: &[Cloud], config: &IcpConfig) -> Result<(), CalibError> {
    let ok = config.max_distance_m > 0.0
        && config.max_distance_m.is_finite()
        && config.trim_fraction > 0.0
        && config.trim_fraction <= 1.0;
    if !ok {
        return Err(CalibError::Config {
            field: "max_distance_m/trim_fraction",
            message: format!("{} / {}", config.max_distance_m, config.trim_fraction),
        });
    }
    for (camera, c) in clouds.iter().enumerate() {
        if c.points_m.len() != c.normals.len() {
            return Err(CalibError::Config {
                field: "normals",
                message: format!(
                    "camera {camera}: {} points, {} normals",
                    c.points_m.len(),
                    c.normals.len()
                ),
            });
        }
        let bad = c
            .points_m
            .iter()
            .zip(&c.normals)
            .position(|(p, n)| !p.is_finite() || !n.is_finite());
        if let Some(index) = bad {
            return Err(CalibError::NonFinite { camera, index });
        }
    }
    Ok(())
}

/// Jointly refine the poses of every camera but `reference` over the overlapping `pairs`
/// `(a, b)` (a's points matched to b's surface), from camera-to-world `initial` poses.
/// Reaching `max_iterations` gives the poses reached with [`Status::IterationLimit`]; a pair
/// left with too few correspondences (poses too far off, no overlap) is
/// [`CalibError::NotConverged`].
pub fn joint_point_to_plane(
    clouds: &[Cloud],
    initial: &[Pose],
    pairs: &[(usize, usize)],
    reference: usize,
    config: &IcpConfig,
) -> Result<IcpSolution, CalibError> {
    check(clouds, config)?;
    let n = clouds.len();
    if initial.len() != n
        || reference >= n
        || pairs.iter().any(|&(a, b)| a >= n || b >= n || a == b)
    {
        return Err(CalibError::Config {
            field: "initial/pairs/reference",
            message: format!(
                "{} poses, {} clouds, reference {reference}, pairs {pairs:?}",
                initial.len(),
                n
            ),
        });
    }
    let slot = pose_slots(n, reference);
    let dim = 6 * (n - 1);
    let grids: Vec<Grid> = clouds
        .par_iter()
        .map(|c| Grid::new(&c.points_m, config.max_distance_m))
        .collect();
    let mut poses = initial.to_vec();
    let mut counts = vec![0; pairs.len()];
    let mut rms_m = 0.0;
    for iteration in 1..=config.max_iterations {
        let mut h = vec![0.0; dim * dim];
        let mut g = vec![0.0; dim];
        let (mut sq, mut used) = (0.0, 0usize);
        for (e, &(a, b)) in pairs.iter().enumerate() {
            let a_to_b = poses[b].inverse().compose(&poses[a]);
            let (ta, rb) = (poses[a], poses[b].rotation);
            // (x, n_w, residual) of every correspondence.
            let mut found: Vec<(DVec3, DVec3, f64)> = clouds[a]
                .points_m
                .par_iter()
                .filter_map(|&p| {
                    let j = grids[b].nearest(a_to_b.apply(p), &clouds[b].points_m)?;
                    let x = ta.apply(p);
                    let nw = rb * clouds[b].normals[j];
                    let y = poses[b].apply(clouds[b].points_m[j]);
                    Some((x, nw, nw.dot(x - y)))
                })
                .collect();
            let keep = ((found.len() as f64) * config.trim_fraction).floor() as usize;
            if keep < config.min_correspondences {
                return Err(CalibError::NotConverged {
                    solver: "icp",
                    iterations: iteration,
                    reason: format!(
                        "cameras {a} and {b}: {keep} correspondences within {} m, at least {} needed (poses too far off, or no overlap)",
                        config.max_distance_m, config.min_correspondences
                    ),
                });
            }
            if keep < found.len() {
                found.select_nth_unstable_by(keep, |u, v| u.2.abs().total_cmp(&v.2.abs()));
                found.truncate(keep);
            }
            counts[e] = keep;
            for &(x, nw, r) in &found {
                let xn = x.cross(nw);
                let ja = [xn.x, xn.y, xn.z, nw.x, nw.y, nw.z];
                let blocks = [(slot[a], 1.0), (slot[b], -1.0)];
                for &(si, s) in &blocks {
                    let Some(si) = si else { continue };
                    for k in 0..6 {
                        g[6 * si + k] += s * ja[k] * r;
                    }
                    for &(sj, t) in &blocks {
                        let Some(sj) = sj else { continue };
                        for k in 0..6 {
                            for l in 0..6 {
                                h[(6 * si + k) * dim + 6 * sj + l] += s * t * ja[k] * ja[l];
                            }
                        }
                    }
                }
                sq += r * r;
            }
            used += found.len();
        }
        rms_m = (sq / used.max(1) as f64).sqrt();
        // A whisker of damping keeps a weakly constrained direction from blowing the step up.
        let trace = (0..dim).map(|i| h[i * dim + i]).sum::<f64>() / dim.max(1) as f64;
        for i in 0..dim {
            h[i * dim + i] += 1e-9 * trace.max(1e-12);
        }
        let neg_g: Vec<f64> = g.iter().map(|v| -v).collect();
        let delta = cholesky_solve(&mut h, &neg_g, dim).ok_or(CalibError::Degenerate {
            reason: "the overlap does not constrain all six degrees of freedom",
        })?;
        apply_step(&mut poses, &slot, &delta);
        let step = delta.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if step < config.step_tolerance {
            return Ok(IcpSolution {
                poses,
                iterations: iteration,
                correspondences: counts,
                rms_m,
                status: Status::Converged,
            });
        }
    }
    // Trimmed correspondences switch in and out, so the step can hover just above the
    // tolerance: the poses reached are still the answer, marked as stopped by the limit.
    Ok(IcpSolution {
        poses,
        iterations: config.max_iterations,
        correspondences: counts,
        rms_m,
        status: Status::IterationLimit,
    })
}

/// Align `source` onto `target` from an initial source-to-target transform; returns the
/// refined source-to-target transform.
pub fn point_to_plane(
    source: &Cloud,
    target: &Cloud,
    initial: &Pose,
    config: &IcpConfig,
) -> Result<(Pose, IcpSolution), CalibError> {
    let clouds = [target.clone(), source.clone()];
    let s = joint_point_to_plane(&clouds, &[Pose::IDENTITY, *initial], &[(1, 0)], 0, config)?;
    Ok((s.poses[1], s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::rng::Rng;

    #[test]
    fn the_grid_finds_the_nearest_point_within_reach_as_a_full_scan_does() {
        let mut rng = Rng::new(7);
        let mut at = move |scale: f64| {
            DVec3::new(rng.uniform(), rng.uniform(), rng.uniform()) * scale - scale / 2.0
        };
        // Points on both sides of the origin (negative voxel keys) and far out along one axis.
        let mut points: Vec<DVec3> = (0..3000).map(|_| at(0.4)).collect();
        points.extend((0..50).map(|_| at(0.05) + DVec3::new(1e3, 0.0, 0.0)));
        let queries: Vec<DVec3> = (0..3000)
            .map(|_| at(0.5))
            .chain(points.iter().take(20).map(|p| *p + DVec3::splat(1e-4)))
            .collect::<Vec<_>>()
            .into_iter()
            .chain((0..20).map(|_| at(0.06) + DVec3::new(1e3, 0.0, 0.0)))
            .collect();
        for reach in [0.004, 0.02, 0.08] {
            let grid = Grid::new(&points, reach);
            for (qi, q) in queries.iter().enumerate() {
                let scan = points
                    .iter()
                    .enumerate()
                    .map(|(i, p)| ((*p - *q).length_squared(), i))
                    .filter(|(d, _)| *d < reach * reach)
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .map(|(_, i)| i);
                assert_eq!(grid.nearest(*q, &points), scan, "query {qi}, reach {reach}");
            }
        }
    }
}
