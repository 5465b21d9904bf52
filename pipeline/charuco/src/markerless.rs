//! The paper's markerless start: colour feature matches between neighbouring cameras lifted to
//! 3D, a RANSAC rigid fit per pair, and the pair fits chained from the reference camera over the
//! pairs with most inliers.

use crate::cv::CvError;
use crate::features::{Features, OrbConfig, View, matched_features};
use holorig_calib::Connectivity;
use holorig_calib::ransac::{RansacConfig, ransac};
use holorig_calib::{CalibError, Pose};
use rayon::prelude::*;

/// One camera pair's relative pose from feature matches.
#[derive(Clone, Debug, PartialEq)]
pub struct PairPose {
    /// First camera.
    pub a: usize,
    /// Second camera.
    pub b: usize,
    /// Maps camera `b`'s depth-camera frame into camera `a`'s (metres).
    pub b_to_a: Pose,
    /// Matches lifted to 3D on both sides.
    pub matches: usize,
    /// RANSAC inliers among them.
    pub inliers: usize,
}

/// Why a markerless start failed.
#[derive(Debug, thiserror::Error)]
pub enum MarkerlessError {
    /// Feature detection or matching failed.
    #[error(transparent)]
    Cv(#[from] CvError),
    /// RANSAC found no consensus for a pair.
    #[error("cameras {a} and {b}: {source}")]
    Pair {
        /// First camera.
        a: usize,
        /// Second camera.
        b: usize,
        /// Why.
        source: CalibError,
    },
    /// Some cameras are not linked to the reference by a pair with a pose.
    #[error("cameras {unreachable:?} have no chain of pair poses to the reference camera")]
    Disconnected {
        /// The cameras left out.
        unreachable: Vec<usize>,
    },
}

/// The relative pose of views `a` and `b` (cameras `ia`, `ib`) from their feature matches.
pub fn pair_pose(
    (ia, a): (usize, &View<'_>),
    (ib, b): (usize, &View<'_>),
    orb: &OrbConfig,
    config: &RansacConfig,
) -> Result<PairPose, MarkerlessError> {
    let (fa, fb) = (Features::of_view(a, orb)?, Features::of_view(b, orb)?);
    pair_pose_from_features((ia, &fa), (ib, &fb), orb, config)
}

/// [`pair_pose`] from features detected (and lifted) once per camera with
/// [`Features::of_view`], so that a camera in several pairs is detected once.
pub fn pair_pose_from_features(
    (ia, a): (usize, &Features),
    (ib, b): (usize, &Features),
    orb: &OrbConfig,
    config: &RansacConfig,
) -> Result<PairPose, MarkerlessError> {
    let pairs = matched_features(b, a, orb)?;
    let fit = ransac(&pairs, config).map_err(|source| MarkerlessError::Pair {
        a: ia,
        b: ib,
        source,
    })?;
    Ok(PairPose {
        a: ia,
        b: ib,
        b_to_a: fit.transform,
        matches: pairs.len(),
        inliers: fit.inliers.len(),
    })
}

/// The pose of every pair `(a, b)` of `pairs` (indices into `views`) that has a consensus:
/// each view's features detected once, views and pairs in parallel. A pair without consensus
/// is left out (the chain names any camera that this cuts off); a failed detection or match
/// is an error.
pub fn pair_poses(
    views: &[View<'_>],
    pairs: &[(usize, usize)],
    orb: &OrbConfig,
    config: &RansacConfig,
) -> Result<Vec<PairPose>, MarkerlessError> {
    if let Some(&(a, b)) = pairs
        .iter()
        .find(|&&(a, b)| a >= views.len() || b >= views.len())
    {
        return Err(MarkerlessError::Pair {
            a,
            b,
            source: CalibError::Config {
                field: "pairs",
                message: format!("{} views", views.len()),
            },
        });
    }
    let features: Vec<Features> = views
        .par_iter()
        .map(|v| Features::of_view(v, orb))
        .collect::<Result<_, _>>()?;
    let fits: Vec<Result<PairPose, MarkerlessError>> = pairs
        .par_iter()
        .map(|&(a, b)| pair_pose_from_features((a, &features[a]), (b, &features[b]), orb, config))
        .collect();
    let mut out = Vec::new();
    for fit in fits {
        match fit {
            Ok(p) => out.push(p),
            Err(MarkerlessError::Pair { .. }) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

/// Fewest RANSAC inliers for a pair to enter the chain: below it a wrong pose can have a
/// consensus (on the sim's rig the vertical pairs' right poses have 28-45).
pub const MIN_CHAIN_INLIERS: usize = 20;

/// Every camera's pose (camera to the reference camera's frame) by chaining `pairs` over a
/// spanning tree from `reference` that prefers the pairs with most inliers; pairs with fewer
/// than `min_inliers` are not used.
pub fn chain(
    cameras: usize,
    reference: usize,
    pairs: &[PairPose],
    min_inliers: usize,
) -> Result<Vec<Pose>, MarkerlessError> {
    let mut shared = vec![vec![0; cameras]; cameras];
    for p in pairs.iter().filter(|p| p.a < cameras && p.b < cameras) {
        shared[p.a][p.b] = shared[p.a][p.b].max(p.inliers);
        shared[p.b][p.a] = shared[p.a][p.b];
    }
    let graph = Connectivity {
        counts: vec![0; cameras],
        shared,
    };
    let reference = reference.min(cameras.saturating_sub(1));
    let (tree, unreachable) = graph.spanning_tree(reference, min_inliers.max(3));
    if !unreachable.is_empty() {
        return Err(MarkerlessError::Disconnected { unreachable });
    }
    let mut poses = vec![Pose::IDENTITY; cameras];
    for (parent, child) in tree {
        // The best pair between them, in whichever direction it was measured.
        let Some(p) = pairs
            .iter()
            .filter(|p| (p.a, p.b) == (parent, child) || (p.a, p.b) == (child, parent))
            .max_by_key(|p| p.inliers)
        else {
            return Err(MarkerlessError::Disconnected {
                unreachable: vec![child],
            });
        };
        let child_to_parent = if p.b == child {
            p.b_to_a
        } else {
            p.b_to_a.inverse()
        };
        poses[child] = poses[parent].compose(&child_to_parent);
    }
    Ok(poses)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};

    fn pose(angle_deg: f64, t: DVec3) -> Pose {
        Pose {
            rotation: DMat3::from_axis_angle(
                DVec3::new(0.3, 1.0, 0.2).normalize(),
                angle_deg.to_radians(),
            ),
            translation_m: t,
        }
    }

    #[test]
    fn chaining_exact_pair_poses_gives_every_pose_and_a_missing_link_is_named() {
        let truth: Vec<Pose> = (0..4)
            .map(|i| pose(30.0 * i as f64, DVec3::new(i as f64, 0.5, -0.2 * i as f64)))
            .collect();
        let rel = |a: usize, b: usize, inliers| PairPose {
            a,
            b,
            b_to_a: truth[a].inverse().compose(&truth[b]),
            matches: inliers,
            inliers,
        };
        // Both directions appear; a weak wrong link must lose to the strong ones.
        let mut pairs = vec![rel(0, 1, 50), rel(2, 1, 40), rel(3, 2, 30)];
        pairs.push(PairPose {
            b_to_a: Pose::IDENTITY,
            ..rel(0, 3, 4)
        });
        let poses = chain(4, 0, &pairs, 10).expect("chain");
        let g = truth[0].inverse();
        for (p, t) in poses.iter().zip(&truth) {
            let t = g.compose(t);
            assert!((p.translation_m - t.translation_m).length() < 1e-9);
            assert!((p.rotation - t.rotation).abs_diff_eq(DMat3::ZERO, 1e-9));
        }
        let e = chain(4, 0, &pairs[..2], 10).expect_err("camera 3 has no link");
        assert!(
            matches!(e, MarkerlessError::Disconnected { ref unreachable } if unreachable == &[3])
        );
    }
}
