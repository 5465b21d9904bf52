//! All camera poses at once: robust Levenberg-Marquardt over every matched pair, on 6 (N - 1)
//! parameters (the reference camera stays fixed), started from the chained pairwise fits.
//!
//! Residual of a match: `T_a pa - T_b pb` in the world frame (metres). Each pose is updated by a
//! world-frame increment (rotation vector in radians, translation in metres). The robust loss is
//! applied to the residual's length by iteratively reweighted least squares; its scale comes
//! from the residuals (a multiple of their median) or is fixed, and is re-estimated between
//! rounds until it settles.

use crate::kabsch::{chain, finish};
use crate::linalg::{cholesky_solve, left_update};
use crate::problem::Problem;
use crate::{CalibError, Observation, Pose, ProblemConfig, Solution, Status};
use glam::{DMat3, DVec3};
use rayon::prelude::*;

/// Robust loss on a residual length `s` with scale `c`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Loss {
    /// Plain least squares, `s^2`.
    Squared,
    /// `s^2` up to `c`, then linear: bounded influence, convex.
    Huber,
    /// `c^2 ln(1 + s^2 / c^2)`: influence falls off, so far outliers barely count.
    Cauchy,
}

/// Where the robust scale comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    /// A fixed scale, metres (e.g. a few times the depth noise).
    Fixed(f64),
    /// `factor` times the median residual length, at least `floor_m` metres.
    FromResiduals {
        /// Multiple of the median.
        factor: f64,
        /// Smallest scale, metres (keeps noise-free data from a zero scale).
        floor_m: f64,
    },
}

/// Settings of the joint solver.
#[derive(Clone, Debug, PartialEq)]
pub struct JointConfig {
    /// Robust loss.
    pub loss: Loss,
    /// Its scale.
    pub scale: Scale,
    /// Most LM iterations, all rounds together.
    pub max_iterations: usize,
    /// Most scale re-estimation rounds.
    pub max_rounds: usize,
    /// Stop a round when the robust cost falls by less than this fraction.
    pub relative_tolerance: f64,
    /// After the robust rounds, drop matches whose residual stands out of the noise and re-solve
    /// on the rest; `None` stops at the robust solution.
    pub rejection: Option<Rejection>,
    /// Weight each residual by the inverse of its covariance under this noise model (depth
    /// noise is mostly along the ray); `None` weighs all directions alike.
    pub noise: Option<PointNoise>,
}

impl Default for JointConfig {
    fn default() -> Self {
        Self {
            loss: Loss::Cauchy,
            // The median length of a 3D Gaussian residual is about 1.5 sigma, so 2x the median
            // puts the scale near 3 sigma of the pair difference.
            scale: Scale::FromResiduals {
                factor: 2.0,
                floor_m: 1e-4,
            },
            max_iterations: 200,
            max_rounds: 4,
            relative_tolerance: 1e-6,
            noise: Some(PointNoise::azure_kinect()),
            rejection: Some(Rejection::default()),
        }
    }
}

/// Median of the length of a 3D standard normal vector (chi with 3 degrees of freedom): turns
/// the median whitened residual into a per-axis sigma.
const CHI3_MEDIAN: f64 = 1.538_2;

/// Outlier rejection after the robust solve: a match is dropped when its whitened residual
/// length exceeds `sigmas` times the per-axis sigma (estimated from the median residual of the
/// matches in use, so it needs no noise level given), and the poses are re-solved on the rest.
#[derive(Clone, Debug, PartialEq)]
pub struct Rejection {
    /// Threshold in sigmas (per axis) on the residual length.
    pub sigmas: f64,
    /// Most reject-and-resolve rounds (it stops early when the inlier set repeats).
    pub rounds: usize,
    /// Loss of the re-solve, its scale the threshold.
    pub loss: Loss,
}

impl Default for Rejection {
    fn default() -> Self {
        // A Gaussian residual's length exceeds 4 sigma with probability ~1e-3 (chi-square, 3
        // degrees of freedom), so few inliers are lost; the outliers here are centimetres off.
        Self {
            sigmas: 4.0,
            rounds: 3,
            loss: Loss::Squared,
        }
    }
}

impl Loss {
    /// Loss value and IRLS weight at residual length `s`, scale `c`.
    fn eval(self, s: f64, c: f64) -> (f64, f64) {
        match self {
            Loss::Squared => (s * s, 1.0),
            Loss::Huber if s <= c => (s * s, 1.0),
            Loss::Huber => (2.0 * c * s - c * c, c / s),
            Loss::Cauchy => {
                let u = s * s / (c * c);
                (c * c * u.ln_1p(), 1.0 / (1.0 + u))
            }
        }
    }
}

/// `-[x]x` (the derivative of a left-rotated point by the rotation vector) and the identity.
fn jacobian(x: DVec3, sign: f64) -> [[f64; 6]; 3] {
    let s = sign;
    [
        [0.0, s * x.z, -s * x.y, s, 0.0, 0.0],
        [-s * x.z, 0.0, s * x.x, 0.0, s, 0.0],
        [s * x.y, -s * x.x, 0.0, 0.0, 0.0, s],
    ]
}

/// Per-point noise of a depth camera, for weighting residuals by their covariance: depth noise
/// moves a point along its ray with sigma `sigma_base_m + sigma_quadratic_per_m * z^2`, the
/// detector's pixel error moves it across by `lateral_sigma_rad * z` (z: depth, metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointNoise {
    /// Depth sigma at zero distance, metres.
    pub sigma_base_m: f64,
    /// Growth of the depth sigma with distance squared, 1/m.
    pub sigma_quadratic_per_m: f64,
    /// Lateral sigma as an angle, radians (pixel sigma over focal length).
    pub lateral_sigma_rad: f64,
}

impl PointNoise {
    /// The sim's Azure Kinect model (NFOV unbinned) with 0.2 px corner noise at fx = 504 px.
    pub fn azure_kinect() -> Self {
        let n = holorig_core::noise::DepthNoise::kinect();
        Self {
            sigma_base_m: n.sigma_base_m,
            sigma_quadratic_per_m: n.sigma_quadratic_per_m,
            lateral_sigma_rad: 0.2 / 504.0,
        }
    }

    /// Covariance of a point `p` in its camera's frame, m^2.
    fn covariance(&self, p: DVec3) -> DMat3 {
        let z = p.z.abs().max(1e-3);
        let sz = self.sigma_base_m + self.sigma_quadratic_per_m * z * z;
        let ray = p / z;
        let sl = self.lateral_sigma_rad * z;
        DMat3::from_cols(ray * ray.x, ray * ray.y, ray * ray.z) * (sz * sz)
            + DMat3::from_diagonal(DVec3::new(sl * sl, sl * sl, 0.0))
    }
}

/// Information matrix (inverse covariance) of each match's residual under `poses`, in units of
/// the typical residual's (so that costs keep metre-squared magnitudes), or the identity.
fn information(problem: &Problem, poses: &[Pose], noise: Option<PointNoise>) -> Vec<DMat3> {
    let Some(noise) = noise else {
        return vec![DMat3::IDENTITY; problem.matches.len()];
    };
    let covs: Vec<DMat3> = problem
        .matches
        .iter()
        .map(|m| {
            let (ra, rb) = (poses[m.a].rotation, poses[m.b].rotation);
            ra * noise.covariance(m.pa) * ra.transpose()
                + rb * noise.covariance(m.pb) * rb.transpose()
        })
        .collect();
    let mean_var = covs
        .iter()
        .map(|c| (c.x_axis.x + c.y_axis.y + c.z_axis.z) / 3.0)
        .sum::<f64>()
        / covs.len().max(1) as f64;
    covs.iter()
        .map(|c| {
            let inv = c.inverse() * mean_var;
            if inv.is_finite() {
                inv
            } else {
                DMat3::IDENTITY
            }
        })
        .collect()
}

/// Mahalanobis-like length of residual `r` under information `w`, metres.
fn whitened(r: DVec3, w: &DMat3) -> f64 {
    r.dot(*w * r).max(0.0).sqrt()
}

/// `gate[i]` is 1 for a match in use and 0 for one rejected.
fn robust_cost(
    problem: &Problem,
    poses: &[Pose],
    info: &[DMat3],
    gate: &[f64],
    loss: Loss,
    c: f64,
) -> f64 {
    problem
        .matches
        .iter()
        .zip(info)
        .zip(gate)
        .map(|((m, w), g)| {
            g * m.weight
                * loss
                    .eval(
                        whitened(poses[m.a].apply(m.pa) - poses[m.b].apply(m.pb), w),
                        c,
                    )
                    .0
        })
        .sum()
}

/// Whitened residual lengths of the matches in use (gate > 0), metres.
fn whitened_lengths(problem: &Problem, poses: &[Pose], info: &[DMat3], gate: &[f64]) -> Vec<f64> {
    problem
        .matches
        .iter()
        .zip(info)
        .zip(gate)
        .filter(|(_, g)| **g > 0.0)
        .map(|((m, w), _)| whitened(poses[m.a].apply(m.pa) - poses[m.b].apply(m.pb), w))
        .collect()
}

fn median_of(mut s: Vec<f64>) -> Option<f64> {
    if s.is_empty() {
        return None;
    }
    let mid = s.len() / 2;
    let (_, median, _) = s.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*median)
}

fn scale_of(problem: &Problem, poses: &[Pose], info: &[DMat3], gate: &[f64], scale: Scale) -> f64 {
    match scale {
        Scale::Fixed(c) => c,
        Scale::FromResiduals { factor, floor_m } => {
            median_of(whitened_lengths(problem, poses, info, gate))
                .map_or(floor_m, |median| (factor * median).max(floor_m))
        }
    }
}

/// Normal equations of one camera pair: 12x12 (a's six parameters, then b's) and gradient.
fn pair_normal_equations(
    problem: &Problem,
    range: std::ops::Range<usize>,
    poses: &[Pose],
    info: &[DMat3],
    gate: &[f64],
    loss: Loss,
    c: f64,
) -> ([[f64; 12]; 12], [f64; 12]) {
    let mut h = [[0.0; 12]; 12];
    let mut g = [0.0; 12];
    for i in range {
        if gate[i] == 0.0 {
            continue;
        }
        let m = &problem.matches[i];
        let (x, y) = (poses[m.a].apply(m.pa), poses[m.b].apply(m.pb));
        let w = info[i];
        let r = x - y;
        let wr = gate[i] * m.weight * loss.eval(whitened(r, &w), c).1;
        let (ja, jb) = (jacobian(x, 1.0), jacobian(y, -1.0));
        // j: 3x12, the residual's derivative; wj = W j.
        let j: [[f64; 12]; 3] = std::array::from_fn(|q| {
            std::array::from_fn(|k| if k < 6 { ja[q][k] } else { jb[q][k - 6] })
        });
        let wm = w.to_cols_array_2d();
        let wj: [[f64; 12]; 3] = std::array::from_fn(|q| {
            std::array::from_fn(|k| (0..3).map(|s| wm[s][q] * j[s][k]).sum())
        });
        let wrr = (w * r).to_array();
        for k in 0..12 {
            g[k] += wr * (0..3).map(|q| j[q][k] * wrr[q]).sum::<f64>();
            for l in k..12 {
                h[k][l] += wr * (0..3).map(|q| j[q][k] * wj[q][l]).sum::<f64>();
            }
        }
    }
    let upper = h;
    for (k, row) in h.iter_mut().enumerate() {
        for (l, v) in row.iter_mut().enumerate().take(k) {
            *v = upper[l][k];
        }
    }
    (h, g)
}

/// Levenberg-Marquardt at a fixed robust scale and information until the cost settles, from
/// `poses` (updated in place); `iterations` counts across calls.
#[allow(clippy::too_many_arguments)]
fn levenberg_marquardt(
    problem: &Problem,
    poses: &mut Vec<Pose>,
    info: &[DMat3],
    gate: &[f64],
    loss: Loss,
    scale: f64,
    relative_tolerance: f64,
    max_iterations: usize,
    iterations: &mut usize,
) -> Result<(), CalibError> {
    let n = problem.cameras;
    // Parameter block of each camera; the reference has none.
    let slot: Vec<Option<usize>> = (0..n)
        .map(|c| (c != problem.reference).then(|| if c < problem.reference { c } else { c - 1 }))
        .collect();
    let dim = 6 * (n - 1);
    let mut lambda = 1e-4;
    let mut cost = robust_cost(problem, poses, info, gate, loss, scale);
    loop {
        if *iterations >= max_iterations {
            return Err(CalibError::NotConverged {
                solver: "joint",
                iterations: *iterations,
                reason: format!("iteration limit; robust cost {cost:.3e} m^2"),
            });
        }
        *iterations += 1;
        let blocks: Vec<_> = problem
            .pairs
            .par_iter()
            .map(|(a, b, range)| {
                (
                    *a,
                    *b,
                    pair_normal_equations(problem, range.clone(), poses, info, gate, loss, scale),
                )
            })
            .collect();
        let mut h = vec![0.0; dim * dim];
        let mut g = vec![0.0; dim];
        for (a, b, (hp, gp)) in &blocks {
            let cams = [slot[*a], slot[*b]];
            for (bi, si) in cams.iter().enumerate() {
                let Some(si) = *si else { continue };
                for k in 0..6 {
                    g[6 * si + k] += gp[6 * bi + k];
                }
                for (bj, sj) in cams.iter().enumerate() {
                    let Some(sj) = *sj else { continue };
                    for k in 0..6 {
                        for l in 0..6 {
                            h[(6 * si + k) * dim + 6 * sj + l] += hp[6 * bi + k][6 * bj + l];
                        }
                    }
                }
            }
        }
        // Try steps with growing damping until one lowers the cost.
        let mut accepted = None;
        while lambda < 1e12 {
            let mut a = h.clone();
            for i in 0..dim {
                a[i * dim + i] += lambda * h[i * dim + i] + 1e-12;
            }
            let neg_g: Vec<f64> = g.iter().map(|v| -v).collect();
            if let Some(delta) = cholesky_solve(&mut a, &neg_g, dim) {
                let trial: Vec<Pose> = (0..n)
                    .map(|c| match slot[c] {
                        Some(s) => {
                            let d = &delta[6 * s..6 * s + 6];
                            left_update(
                                &poses[c],
                                DVec3::new(d[0], d[1], d[2]),
                                DVec3::new(d[3], d[4], d[5]),
                            )
                        }
                        None => poses[c],
                    })
                    .collect();
                let trial_cost = robust_cost(problem, &trial, info, gate, loss, scale);
                if trial_cost.is_finite() && trial_cost <= cost {
                    let step = delta.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                    accepted = Some((trial, trial_cost, step));
                    break;
                }
            }
            lambda *= 8.0;
        }
        match accepted {
            Some((trial, trial_cost, step)) => {
                let drop = (cost - trial_cost) / cost.max(1e-300);
                *poses = trial;
                cost = trial_cost;
                lambda = (lambda / 4.0).max(1e-9);
                if drop < relative_tolerance || step < 1e-12 {
                    break;
                }
            }
            // No step lowers the cost any more: a minimum to working precision.
            None => break,
        }
    }
    Ok(())
}

/// Refine `initial` poses (camera to world, reference at the identity) jointly. `cost` of the
/// result is the mean squared match distance, m^2.
pub fn refine(
    problem: &Problem,
    initial: &[Pose],
    config: &JointConfig,
) -> Result<Solution, CalibError> {
    let valid_scale = match config.scale {
        Scale::Fixed(c) => c > 0.0 && c.is_finite(),
        Scale::FromResiduals { factor, floor_m } => {
            factor > 0.0 && floor_m > 0.0 && factor.is_finite() && floor_m.is_finite()
        }
    };
    if !valid_scale {
        return Err(CalibError::Config {
            field: "scale",
            message: format!("{:?} must be positive and finite", config.scale),
        });
    }
    if initial.len() != problem.cameras
        || initial
            .iter()
            .any(|p| !p.rotation.is_finite() || !p.translation_m.is_finite())
    {
        return Err(CalibError::Config {
            field: "initial",
            message: format!(
                "{} finite poses needed for {} cameras",
                problem.cameras, problem.cameras
            ),
        });
    }
    let mut poses = initial.to_vec();
    poses[problem.reference] = Pose::IDENTITY;
    let lm = |poses: &mut Vec<Pose>, info: &[DMat3], gate: &[f64], loss, scale, it: &mut usize| {
        let (tol, max) = (config.relative_tolerance, config.max_iterations);
        levenberg_marquardt(problem, poses, info, gate, loss, scale, tol, max, it)
    };
    let mut iterations = 0;
    let mut gate = vec![1.0; problem.matches.len()];
    let mut info = information(problem, &poses, config.noise);
    let mut scale = scale_of(problem, &poses, &info, &gate, config.scale);
    for _round in 0..config.max_rounds.max(1) {
        lm(
            &mut poses,
            &info,
            &gate,
            config.loss,
            scale,
            &mut iterations,
        )?;
        info = information(problem, &poses, config.noise);
        let next = scale_of(problem, &poses, &info, &gate, config.scale);
        let settled = (next - scale).abs() <= 0.05 * scale;
        scale = next;
        if settled {
            break;
        }
    }
    if let Some(rejection) = &config.rejection {
        // The robust loss still lets each outlier pull a little; once the poses are near the
        // truth, the outliers stand far out of the noise and can be dropped outright, and the
        // inliers fitted by the loss that suits them (plain least squares for Gaussian noise).
        for round in 0..rejection.rounds {
            let lengths = whitened_lengths(problem, &poses, &info, &vec![1.0; gate.len()]);
            let Some(median) = median_of(whitened_lengths(problem, &poses, &info, &gate)) else {
                break;
            };
            let sigma = (median / CHI3_MEDIAN).max(f64::MIN_POSITIVE);
            let next: Vec<f64> = lengths
                .iter()
                .map(|&s| {
                    if s <= rejection.sigmas * sigma {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            // The first round always re-solves under the inliers' loss, later ones only when
            // the inlier set changed.
            if round > 0 && next == gate {
                break;
            }
            gate = next;
            let scale = (rejection.sigmas * sigma).max(1e-12);
            lm(
                &mut poses,
                &info,
                &gate,
                rejection.loss,
                scale,
                &mut iterations,
            )?;
            info = information(problem, &poses, config.noise);
        }
    }
    if poses
        .iter()
        .any(|p| !p.rotation.is_finite() || !p.translation_m.is_finite())
    {
        return Err(CalibError::NotConverged {
            solver: "joint",
            iterations,
            reason: "a pose became non-finite".into(),
        });
    }
    Ok(finish(problem, poses, iterations, Status::Converged))
}

/// Validate observations, chain pairwise fits, then refine jointly.
pub fn solve(
    observations: &[Observation],
    problem: &ProblemConfig,
    config: &JointConfig,
) -> Result<Solution, CalibError> {
    let p = Problem::new(observations, problem)?;
    let start = chain(&p)?;
    refine(&p, &start.poses, config)
}
