//! A rigid transform from putative 3D-3D matches with many outliers (e.g. colour feature
//! matches lifted to 3D): RANSAC over minimal triples, a closed-form fit on the best consensus.

use crate::kabsch::fit;
use crate::{CalibError, Pose};
use glam::DVec3;
use holorig_core::rng::Rng;

/// RANSAC settings.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacConfig {
    /// A match is an inlier when the fit maps its source within this of its destination, m.
    pub inlier_threshold_m: f64,
    /// Most hypotheses.
    pub max_iterations: usize,
    /// Stop once the chance of having missed an all-inlier triple falls below 1 - this.
    pub confidence: f64,
    /// Fewest inliers to accept.
    pub min_inliers: usize,
    /// Seed of the sampling.
    pub seed: u64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            inlier_threshold_m: 0.01,
            max_iterations: 5000,
            confidence: 0.999,
            min_inliers: 6,
            seed: 1,
        }
    }
}

/// The outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacFit {
    /// Maps the first point of each pair onto the second.
    pub transform: Pose,
    /// Indices of the inlier pairs.
    pub inliers: Vec<usize>,
    /// Hypotheses drawn.
    pub iterations: usize,
    /// RMS distance of the inliers after the final fit, metres.
    pub rms_m: f64,
}

fn inliers_of(pairs: &[(DVec3, DVec3)], t: &Pose, threshold: f64) -> Vec<usize> {
    (0..pairs.len())
        .filter(|&i| (t.apply(pairs[i].0) - pairs[i].1).length() < threshold)
        .collect()
}

/// Estimate the transform taking `pairs[i].0` onto `pairs[i].1`.
pub fn ransac(pairs: &[(DVec3, DVec3)], config: &RansacConfig) -> Result<RansacFit, CalibError> {
    if let Some(i) = pairs
        .iter()
        .position(|(a, b)| !a.is_finite() || !b.is_finite())
    {
        return Err(CalibError::NonFinite {
            camera: 0,
            index: i,
        });
    }
    if pairs.len() < 3 || pairs.len() < config.min_inliers {
        return Err(CalibError::TooFewCorrespondences {
            count: pairs.len(),
            min: config.min_inliers.max(3),
        });
    }
    let mut rng = Rng::for_stream(config.seed, &[0x5AC]);
    let n = pairs.len();
    let mut best: Vec<usize> = Vec::new();
    let mut needed = config.max_iterations;
    let mut iterations = 0;
    while iterations < needed.min(config.max_iterations) {
        iterations += 1;
        let pick = |rng: &mut Rng| (rng.uniform() * n as f64) as usize % n;
        let (i, j, k) = (pick(&mut rng), pick(&mut rng), pick(&mut rng));
        if i == j || j == k || i == k {
            continue;
        }
        let (src, dst): (Vec<DVec3>, Vec<DVec3>) = [i, j, k].iter().map(|&s| pairs[s]).unzip();
        // Degenerate or far-off triples are simply not hypotheses.
        let Ok(f) = fit(&src, &dst, None) else {
            continue;
        };
        if f.rms_m > config.inlier_threshold_m {
            continue;
        }
        let inl = inliers_of(pairs, &f.transform, config.inlier_threshold_m);
        if inl.len() > best.len() {
            best = inl;
            let ratio = best.len() as f64 / n as f64;
            let miss = 1.0 - ratio.powi(3);
            needed = if miss <= 1e-12 {
                iterations
            } else {
                ((1.0 - config.confidence).ln() / miss.ln()).ceil() as usize
            };
        }
    }
    if best.len() < config.min_inliers.max(3) {
        return Err(CalibError::TooFewCorrespondences {
            count: best.len(),
            min: config.min_inliers.max(3),
        });
    }
    // Refit on the consensus, then once more on the refit's own inliers.
    let mut transform = Pose::IDENTITY;
    let mut rms_m = 0.0;
    for _ in 0..2 {
        let (src, dst): (Vec<DVec3>, Vec<DVec3>) = best.iter().map(|&s| pairs[s]).unzip();
        let f = fit(&src, &dst, None)?;
        transform = f.transform;
        rms_m = f.rms_m;
        let again = inliers_of(pairs, &transform, config.inlier_threshold_m);
        if again.len() < best.len() {
            break;
        }
        best = again;
    }
    Ok(RansacFit {
        transform,
        inliers: best,
        iterations,
        rms_m,
    })
}
