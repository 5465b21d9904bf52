//! Markerless refinement: point-to-plane ICP between overlapping cameras' clouds, pairwise or
//! jointly over every overlapping pair (the reference camera fixed), with nearest neighbours
//! from a voxel hash and trimmed correspondences.
//!
//! Residual of a correspondence (point `p` of camera `a`, nearest point `q` with normal `n` of
//! camera `b`): `n_w . (T_a p - T_b q)` in the world frame, metres; `n_w = R_b n`.

use crate::linalg::{cholesky_solve, left_update};
use crate::{CalibError, Pose, Status};
use glam::DVec3;
use rayon::prelude::*;
use std::collections::HashMap;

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

/// Voxel hash of one cloud for nearest-neighbour queries within one voxel's reach.
pub(crate) struct Grid {
    cell: f64,
    map: HashMap<[i64; 3], Vec<u32>>,
}

impl Grid {
    pub(crate) fn new(points: &[DVec3], cell: f64) -> Self {
        let mut map: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            map.entry(Self::key(*p, cell)).or_default().push(i as u32);
        }
        Self { cell, map }
    }

    fn key(p: DVec3, cell: f64) -> [i64; 3] {
        let k = (p / cell).floor();
        [k.x as i64, k.y as i64, k.z as i64]
    }

    /// Nearest point within `cell` of `q`.
    pub(crate) fn nearest(&self, q: DVec3, points: &[DVec3]) -> Option<usize> {
        let k = Self::key(q, self.cell);
        let mut best = (self.cell * self.cell, None);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(ids) = self.map.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) else {
                        continue;
                    };
                    for &i in ids {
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
