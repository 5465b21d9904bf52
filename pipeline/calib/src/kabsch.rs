//! Closed-form weighted rigid fits (Horn's unit-quaternion form of the Kabsch/Umeyama problem)
//! and their chaining over a spanning tree from the reference camera.
//!
//! The quaternion form maximises over unit quaternions, so its answer is always a proper
//! rotation (det = +1): mirrored point sets get the best rotation, never a reflection, and
//! coplanar points (where the SVD form needs its determinant fix) need no special case.

use crate::linalg::sym_eigen;
use crate::problem::Problem;
use crate::{CalibError, Observation, Pose, ProblemConfig, Solution, Status};
use glam::{DMat3, DQuat, DVec3};

/// A rigid fit of one point set onto another.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidFit {
    /// Maps source points onto destination points.
    pub transform: Pose,
    /// Weighted root-mean-square distance after the fit, metres.
    pub rms_m: f64,
}

/// Second-largest over largest spread (standard deviations) below which points count as one
/// line: at 1e-4 a 1 m line would need its points within 0.1 mm of it.
const COLLINEAR_RATIO: f64 = 1e-4;

/// The rigid transform minimising `sum w |R src + t - dst|^2` (weights all 1 when `None`).
/// Refuses fewer than 3 pairs (or 3 of positive weight), non-finite input, and sources that
/// are one point or one line (the rotation about that line would be arbitrary).
pub fn fit(src: &[DVec3], dst: &[DVec3], weights: Option<&[f64]>) -> Result<RigidFit, CalibError> {
    let n = src.len().min(dst.len());
    let w = |i: usize| weights.map_or(1.0, |w| w.get(i).copied().unwrap_or(0.0));
    let used = (0..n).filter(|&i| w(i) > 0.0).count();
    if used < 3 {
        return Err(CalibError::TooFewCorrespondences {
            count: used,
            min: 3,
        });
    }
    if (0..n).any(|i| !src[i].is_finite() || !dst[i].is_finite() || !w(i).is_finite() || w(i) < 0.0)
    {
        return Err(CalibError::Degenerate {
            reason: "a point or weight is not finite",
        });
    }
    let total: f64 = (0..n).map(w).sum();
    let cs = (0..n).map(|i| w(i) * src[i]).sum::<DVec3>() / total;
    let cd = (0..n).map(|i| w(i) * dst[i]).sum::<DVec3>() / total;
    // m[r][c] = sum w (src - cs)_r (dst - cd)_c; cov = source covariance.
    let mut m = [[0.0; 3]; 3];
    let mut cov = [[0.0; 3]; 3];
    for i in 0..n {
        let (a, b) = ((src[i] - cs).to_array(), (dst[i] - cd).to_array());
        for r in 0..3 {
            for c in 0..3 {
                m[r][c] += w(i) * a[r] * b[c];
                cov[r][c] += w(i) * a[r] * a[c];
            }
        }
    }
    let (spread, _) = sym_eigen(cov);
    if spread[0].is_nan() || spread[0] <= 1e-24 * total {
        return Err(CalibError::Degenerate {
            reason: "all source points coincide",
        });
    }
    if (spread[1].max(0.0) / spread[0]).sqrt() < COLLINEAR_RATIO {
        return Err(CalibError::Degenerate {
            reason: "source points are collinear: the rotation about their line is free",
        });
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = m;
    let k = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (_, vecs) = sym_eigen(k);
    let [q0, qx, qy, qz] = vecs[0];
    let rotation = DMat3::from_quat(DQuat::from_xyzw(qx, qy, qz, q0).normalize());
    let transform = Pose {
        rotation,
        translation_m: cd - rotation * cs,
    };
    let sq: f64 = (0..n)
        .map(|i| w(i) * (transform.apply(src[i]) - dst[i]).length_squared())
        .sum();
    Ok(RigidFit {
        transform,
        rms_m: (sq / total).sqrt(),
    })
}

/// Pairwise fits chained over the problem's spanning tree from the reference camera: each
/// camera's pose is its parent's pose composed with the fit of its points onto the parent's.
/// Errors accumulate along the tree; this is the naive ring approach and the joint solver's
/// start. `cost` is the mean squared match distance, m^2.
pub fn chain(problem: &Problem) -> Result<Solution, CalibError> {
    let mut poses = vec![Pose::IDENTITY; problem.cameras];
    for &(parent, child) in &problem.tree {
        let (a, b, range) = problem
            .pairs
            .iter()
            .find(|(a, b, _)| (*a, *b) == (parent.min(child), parent.max(child)))
            .cloned()
            .ok_or(CalibError::Pair {
                a: parent,
                b: child,
                source: Box::new(CalibError::TooFewCorrespondences { count: 0, min: 3 }),
            })?;
        let ms = &problem.matches[range];
        let (pa, pb): (Vec<DVec3>, Vec<DVec3>) = ms.iter().map(|m| (m.pa, m.pb)).unzip();
        let w: Vec<f64> = ms.iter().map(|m| m.weight).collect();
        let (src, dst) = if child == b { (&pb, &pa) } else { (&pa, &pb) };
        let f = fit(src, dst, Some(&w)).map_err(|e| CalibError::Pair {
            a,
            b,
            source: Box::new(e),
        })?;
        poses[child] = poses[parent].compose(&f.transform);
    }
    Ok(finish(problem, poses, 0, Status::ClosedForm))
}

/// A solution's residuals and mean squared match distance (m^2) under `poses`.
pub(crate) fn finish(
    problem: &Problem,
    poses: Vec<Pose>,
    iterations: usize,
    status: Status,
) -> Solution {
    let residuals = problem.residuals(&poses);
    let (mut sq, mut wsum) = (0.0, 0.0);
    for m in &problem.matches {
        sq += m.weight * (poses[m.a].apply(m.pa) - poses[m.b].apply(m.pb)).length_squared();
        wsum += m.weight;
    }
    Solution {
        poses,
        residuals,
        iterations,
        status,
        cost: if wsum > 0.0 { sq / wsum } else { 0.0 },
    }
}

/// Validate observations and chain pairwise fits (see [`chain`]).
pub fn solve(observations: &[Observation], config: &ProblemConfig) -> Result<Solution, CalibError> {
    chain(&Problem::new(observations, config)?)
}
