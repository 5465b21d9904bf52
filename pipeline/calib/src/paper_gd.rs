//! The paper's extrinsic calibration (section 2.2, eqs. 1-3), reproduced as written: the
//! reference camera is the world frame; every other camera starts at the identity; plain
//! gradient descent with a fixed learning rate on the mean squared distance between matched
//! points, here of every linked camera pair (adjacent cameras sharing target ids).
//!
//! Stop rule (the paper's): at most 200,000 iterations, and stop earlier when the loss changes
//! by less than 1e-10 from the previous iteration; the paper reports mm, so that tolerance is on
//! the loss in mm^2.
//!
//! Parametrisation: each step moves a pose by a world-frame increment, rotation vector (rad) and
//! translation (m), against the gradient: plain gradient descent on the rotation manifold.
//! The loss and gradient of a camera pair depend on its matched points only through their
//! weighted sums and centred second moments, so each iteration costs O(camera pairs), not
//! O(points); the iterates are those of the per-point formulas.

use crate::kabsch::finish;
use crate::linalg::left_update;
use crate::problem::Problem;
use crate::{CalibError, Observation, Pose, ProblemConfig, Solution, Status};
use glam::{DMat3, DVec3};

/// Settings of the paper's gradient descent.
#[derive(Clone, Debug, PartialEq)]
pub struct PaperGdConfig {
    /// Iteration limit (the paper: 200,000).
    pub max_iterations: usize,
    /// Stop when the loss changes by less than this, mm^2 (the paper: 1e-10).
    pub tolerance_mm2: f64,
    /// Learning rate; `None` takes 1 / (a bound on the loss's curvature at the start), the
    /// largest fixed step that cannot diverge there.
    pub step: Option<f64>,
}

impl Default for PaperGdConfig {
    fn default() -> Self {
        Self {
            max_iterations: 200_000,
            tolerance_mm2: 1e-10,
            step: None,
        }
    }
}

/// Weighted sums of one camera pair's matches.
struct Moments {
    a: usize,
    b: usize,
    w: f64,
    mean_a: DVec3,
    mean_b: DVec3,
    /// sum w (pa - mean_a)(pb - mean_b)^T
    cross: DMat3,
    /// trace of both centred covariances, summed.
    traces: f64,
}

fn moments(problem: &Problem) -> Vec<Moments> {
    problem
        .pairs
        .iter()
        .map(|(a, b, range)| {
            let ms = &problem.matches[range.clone()];
            let w: f64 = ms.iter().map(|m| m.weight).sum::<f64>().max(1e-300);
            let mean_a = ms.iter().map(|m| m.weight * m.pa).sum::<DVec3>() / w;
            let mean_b = ms.iter().map(|m| m.weight * m.pb).sum::<DVec3>() / w;
            let mut cross = DMat3::ZERO;
            let mut traces = 0.0;
            for m in ms {
                let (u, v) = (m.pa - mean_a, m.pb - mean_b);
                cross += DMat3::from_cols(u * v.x, u * v.y, u * v.z) * m.weight;
                traces += m.weight * (u.length_squared() + v.length_squared());
            }
            Moments {
                a: *a,
                b: *b,
                w,
                mean_a,
                mean_b,
                cross,
                traces,
            }
        })
        .collect()
}

/// `sum_j u_j x v_j` from `M = sum_j u_j v_j^T`.
fn axial(m: DMat3) -> DVec3 {
    // glam is column-major: m.col(c)[r] is row r, column c.
    DVec3::new(
        m.z_axis.y - m.y_axis.z,
        m.x_axis.z - m.z_axis.x,
        m.y_axis.x - m.x_axis.y,
    )
}

/// Loss (weighted sum of squared distances) and its gradient per camera, (rotation, translation).
fn loss_and_gradient(ms: &[Moments], poses: &[Pose], grad: &mut [(DVec3, DVec3)]) -> f64 {
    grad.iter_mut()
        .for_each(|g| *g = (DVec3::ZERO, DVec3::ZERO));
    let mut loss = 0.0;
    for e in ms {
        let (ta, tb) = (&poses[e.a], &poses[e.b]);
        let rc = ta.rotation * e.cross * tb.rotation.transpose();
        let (xa, yb) = (ta.apply(e.mean_a), tb.apply(e.mean_b));
        let d = xa - yb;
        let tr = rc.x_axis.x + rc.y_axis.y + rc.z_axis.z;
        loss += e.traces - 2.0 * tr + e.w * d.length_squared();
        let xy = e.w * xa.cross(yb) + axial(rc);
        grad[e.a].0 -= 2.0 * xy;
        grad[e.a].1 += 2.0 * e.w * d;
        grad[e.b].0 += 2.0 * xy;
        grad[e.b].1 -= 2.0 * e.w * d;
    }
    loss
}

/// Run the paper's gradient descent on a validated problem. `cost` is the mean squared match
/// distance, m^2; `status` is `IterationLimit` when the 200,000 iterations ran out first.
pub fn run(problem: &Problem, config: &PaperGdConfig) -> Result<Solution, CalibError> {
    if config.max_iterations == 0 || config.tolerance_mm2.is_nan() || config.tolerance_mm2 < 0.0 {
        return Err(CalibError::Config {
            field: "max_iterations/tolerance_mm2",
            message: format!(
                "{} iterations, tolerance {}",
                config.max_iterations, config.tolerance_mm2
            ),
        });
    }
    let ms = moments(problem);
    let total_w: f64 = ms.iter().map(|e| e.w).sum::<f64>().max(1e-300);
    let step = match config.step {
        Some(s) if s > 0.0 && s.is_finite() => s,
        Some(s) => {
            return Err(CalibError::Config {
                field: "step",
                message: format!("{s} is not a positive learning rate"),
            });
        }
        None => {
            // Per camera, each pair adds at most 2 w (1 + r^2) to the Hessian's norm of its
            // own block and as much off-diagonal (r: largest point distance from the origin).
            let r2 = problem
                .matches
                .iter()
                .map(|m| m.pa.length_squared().max(m.pb.length_squared()))
                .fold(0.0, f64::max);
            let mut bound = vec![0.0; problem.cameras];
            for e in &ms {
                for c in [e.a, e.b] {
                    bound[c] += 4.0 * e.w * (1.0 + r2);
                }
            }
            total_w / bound.iter().copied().fold(1e-300, f64::max)
        }
    };
    let mut poses = vec![Pose::IDENTITY; problem.cameras];
    let mut grad = vec![(DVec3::ZERO, DVec3::ZERO); problem.cameras];
    let mut previous = f64::INFINITY;
    let mut iterations = 0;
    let mut status = Status::IterationLimit;
    while iterations < config.max_iterations {
        let loss = loss_and_gradient(&ms, &poses, &mut grad) / total_w;
        if !loss.is_finite() {
            return Err(CalibError::NotConverged {
                solver: "paper_gd",
                iterations,
                reason: format!("the loss became {loss} (learning rate {step:e} too large)"),
            });
        }
        if (previous - loss).abs() * 1e6 < config.tolerance_mm2 {
            status = Status::Converged;
            break;
        }
        previous = loss;
        for (c, (gw, gt)) in grad.iter().enumerate() {
            if c != problem.reference {
                poses[c] = left_update(&poses[c], -step / total_w * *gw, -step / total_w * *gt);
            }
        }
        iterations += 1;
    }
    Ok(finish(problem, poses, iterations, status))
}

/// Validate observations and run the paper's gradient descent.
pub fn solve(
    observations: &[Observation],
    problem: &ProblemConfig,
    config: &PaperGdConfig,
) -> Result<Solution, CalibError> {
    run(&Problem::new(observations, problem)?, config)
}
