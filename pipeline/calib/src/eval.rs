//! Measures of a calibration (docs/conventions.md): distances of held-out matched points (mm),
//! and rotation (deg) and translation (mm) errors against ground truth, with the gauge fixed by
//! the reference camera (the truth is expressed in the reference camera's frame before
//! comparing).

use crate::linalg::rotation_angle;
use crate::{Observation, Pose};
use glam::DVec3;
use std::collections::HashMap;

/// Whether target `id` is held out when one id in `every` is (a hash of the id, so faces and
/// rows are mixed; deterministic).
pub fn is_held_out(id: u32, every: u32) -> bool {
    let mut z = u64::from(id).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    every > 0 && (z ^ (z >> 29)) % u64::from(every) == 0
}

/// Split observations by target id into (fit, held out): all cameras' views of a held-out id go
/// to the held-out set.
pub fn split(observations: &[Observation], every: u32) -> (Vec<Observation>, Vec<Observation>) {
    observations
        .iter()
        .partition(|o| !is_held_out(o.target_id, every))
}

/// Mean and largest of a set of distances, millimetres.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PointError {
    /// How many distances.
    pub count: usize,
    /// Mean, mm.
    pub mean_mm: f64,
    /// Largest, mm.
    pub max_mm: f64,
}

impl PointError {
    fn of(distances_m: impl Iterator<Item = f64>) -> Self {
        let mut e = Self::default();
        for d in distances_m {
            e.count += 1;
            e.mean_mm += d * 1e3;
            e.max_mm = e.max_mm.max(d * 1e3);
        }
        if e.count > 0 {
            e.mean_mm /= e.count as f64;
        }
        e
    }
}

/// Distances between the world points of every pair of cameras that see the same held-out
/// target id (what a real rig can measure; includes the depth noise of both views).
pub fn held_out_pairs(held_out: &[Observation], poses: &[Pose]) -> PointError {
    let mut by_id: HashMap<u32, Vec<DVec3>> = HashMap::new();
    for o in held_out.iter().filter(|o| o.camera < poses.len()) {
        by_id
            .entry(o.target_id)
            .or_default()
            .push(poses[o.camera].apply(o.point_m));
    }
    PointError::of(by_id.values().flat_map(|ps| {
        ps.iter()
            .enumerate()
            .flat_map(move |(i, a)| ps[i + 1..].iter().map(move |b| (*a - *b).length()))
    }))
}

/// Where each held-out observation's true point lands under `poses` against where it truly is,
/// both in the reference camera's frame: the calibration's own error at the held-out corners,
/// free of measurement noise. `corner` gives a target id's true world position.
pub fn held_out_truth(
    held_out: &[Observation],
    poses: &[Pose],
    truth: &[Pose],
    reference: usize,
    corner: impl Fn(u32) -> Option<DVec3>,
) -> PointError {
    let world_to_ref = truth[reference].inverse();
    PointError::of(held_out.iter().filter_map(|o| {
        let x = corner(o.target_id)?;
        let in_cam = truth.get(o.camera)?.inverse().apply(x);
        Some((poses.get(o.camera)?.apply(in_cam) - world_to_ref.apply(x)).length())
    }))
}

/// A pose's error against the truth.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PoseError {
    /// Angle of the rotation between estimate and truth, degrees.
    pub rotation_deg: f64,
    /// Distance between the estimated and true camera positions, mm.
    pub translation_mm: f64,
}

/// Per-camera errors of `poses` (camera to reference frame) against `truth` (camera to any
/// world frame), after expressing the truth relative to the reference camera.
pub fn pose_errors(poses: &[Pose], truth: &[Pose], reference: usize) -> Vec<PoseError> {
    let world_to_ref = truth[reference].inverse();
    poses
        .iter()
        .zip(truth)
        .map(|(e, t)| {
            let g = world_to_ref.compose(t);
            PoseError {
                rotation_deg: rotation_angle(e.rotation.transpose() * g.rotation).to_degrees(),
                translation_mm: (e.translation_m - g.translation_m).length() * 1e3,
            }
        })
        .collect()
}
