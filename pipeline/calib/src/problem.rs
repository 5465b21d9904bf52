//! Checked input of the target-based solvers: observations validated, grouped into matched
//! pairs of cameras, and the camera graph checked for connectivity.

use crate::{CalibError, CameraResidual, Observation, Pose};
use glam::DVec3;
use std::collections::HashMap;
use std::ops::Range;

/// What a problem needs.
#[derive(Clone, Debug, PartialEq)]
pub struct ProblemConfig {
    /// Cameras in the rig.
    pub cameras: usize,
    /// The camera whose frame is the world (its pose is fixed at the identity).
    pub reference: usize,
    /// Fewest target points a camera must see.
    pub min_points: usize,
    /// Fewest shared target ids for two cameras to count as linked (and for their pair to be
    /// used at all).
    pub min_shared: usize,
}

impl ProblemConfig {
    /// Defaults for a rig of `cameras` with camera 0 as the reference.
    pub fn new(cameras: usize) -> Self {
        Self {
            cameras,
            reference: 0,
            min_points: 6,
            min_shared: 6,
        }
    }
}

/// One target point seen by two cameras `a < b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    /// First camera.
    pub a: usize,
    /// Second camera.
    pub b: usize,
    /// The point in camera `a`'s frame, metres.
    pub pa: DVec3,
    /// The point in camera `b`'s frame, metres.
    pub pb: DVec3,
    /// Product of the two observations' weights.
    pub weight: f64,
    /// The target id.
    pub target_id: u32,
}

/// Which cameras see how many points and share how many target ids.
#[derive(Clone, Debug, PartialEq)]
pub struct Connectivity {
    /// Target points each camera sees.
    pub counts: Vec<usize>,
    /// `shared[a][b]`: target ids both `a` and `b` see.
    pub shared: Vec<Vec<usize>>,
}

impl Connectivity {
    /// Camera links from `reference` over a spanning tree that prefers the pairs sharing most
    /// ids (Prim's algorithm on shared counts), as (parent, child) in the order they are
    /// reached; and the cameras it cannot reach with links of at least `min_shared` ids.
    pub fn spanning_tree(
        &self,
        reference: usize,
        min_shared: usize,
    ) -> (Vec<(usize, usize)>, Vec<usize>) {
        let n = self.counts.len();
        let mut reached = vec![false; n];
        reached[reference] = true;
        let mut edges = Vec::new();
        loop {
            let best = (0..n)
                .filter(|&p| reached[p])
                .flat_map(|p| (0..n).filter(|&c| !reached[c]).map(move |c| (p, c)))
                .filter(|&(p, c)| self.shared[p][c] >= min_shared)
                .max_by_key(|&(p, c)| (self.shared[p][c], std::cmp::Reverse((p, c))));
            match best {
                Some((p, c)) => {
                    reached[c] = true;
                    edges.push((p, c));
                }
                None => break,
            }
        }
        let unreachable = (0..n).filter(|&c| !reached[c]).collect();
        (edges, unreachable)
    }
}

/// Validated observations as matched pairs.
#[derive(Clone, Debug, PartialEq)]
pub struct Problem {
    /// Cameras in the rig.
    pub cameras: usize,
    /// The reference camera.
    pub reference: usize,
    /// Every matched pair of observations, grouped by camera pair.
    pub matches: Vec<Match>,
    /// `(a, b, range into matches)` per linked camera pair.
    pub pairs: Vec<(usize, usize, Range<usize>)>,
    /// The camera graph.
    pub connectivity: Connectivity,
    /// Spanning tree from the reference, (parent, child).
    pub tree: Vec<(usize, usize)>,
}

/// Check observations and count what each camera sees and shares, without refusing on counts.
pub fn connectivity(
    observations: &[Observation],
    cameras: usize,
) -> Result<Connectivity, CalibError> {
    let per_camera = index(observations, cameras)?;
    let counts = per_camera.iter().map(HashMap::len).collect();
    let mut shared = vec![vec![0; cameras]; cameras];
    for a in 0..cameras {
        for b in a + 1..cameras {
            let s = per_camera[a]
                .keys()
                .filter(|id| per_camera[b].contains_key(id))
                .count();
            shared[a][b] = s;
            shared[b][a] = s;
        }
    }
    Ok(Connectivity { counts, shared })
}

/// Per camera: target id -> observation index; refuses non-finite input, unknown cameras and
/// duplicates.
fn index(
    observations: &[Observation],
    cameras: usize,
) -> Result<Vec<HashMap<u32, usize>>, CalibError> {
    let mut per_camera: Vec<HashMap<u32, usize>> = vec![HashMap::new(); cameras];
    for (i, o) in observations.iter().enumerate() {
        if o.camera >= cameras {
            return Err(CalibError::UnknownCamera {
                index: i,
                camera: o.camera,
                cameras,
            });
        }
        if !o.point_m.is_finite() || !o.weight.is_finite() || o.weight < 0.0 {
            return Err(CalibError::NonFinite {
                camera: o.camera,
                index: i,
            });
        }
        if let Some(&first) = per_camera[o.camera].get(&o.target_id) {
            return Err(CalibError::Duplicate {
                camera: o.camera,
                target_id: o.target_id,
                first,
                second: i,
            });
        }
        per_camera[o.camera].insert(o.target_id, i);
    }
    Ok(per_camera)
}

impl Problem {
    /// Validate `observations` and build the matched pairs. Refuses (naming cameras and counts)
    /// non-finite input, duplicates, cameras that see fewer than `min_points` and cameras not
    /// connected to the reference.
    pub fn new(observations: &[Observation], config: &ProblemConfig) -> Result<Self, CalibError> {
        let n = config.cameras;
        if config.reference >= n {
            return Err(CalibError::BadReference {
                reference: config.reference,
                cameras: n,
            });
        }
        if config.min_shared < 3 {
            return Err(CalibError::Config {
                field: "min_shared",
                message: format!(
                    "{} < 3: a rigid link needs three shared points",
                    config.min_shared
                ),
            });
        }
        let per_camera = index(observations, n)?;
        let connectivity = connectivity(observations, n)?;
        for (camera, &count) in connectivity.counts.iter().enumerate() {
            if count < config.min_points {
                return Err(CalibError::TooFewPoints {
                    camera,
                    count,
                    min: config.min_points,
                });
            }
        }
        let (tree, unreachable) = connectivity.spanning_tree(config.reference, config.min_shared);
        if !unreachable.is_empty() {
            let best_links = unreachable
                .iter()
                .map(|&c| {
                    let (other, s) = (0..n)
                        .filter(|&o| o != c)
                        .map(|o| (o, connectivity.shared[c][o]))
                        .max_by_key(|&(o, s)| (s, std::cmp::Reverse(o)))
                        .unwrap_or((c, 0));
                    (c, other, s)
                })
                .collect();
            return Err(CalibError::Disconnected {
                reference: config.reference,
                unreachable,
                best_links,
                min_shared: config.min_shared,
            });
        }
        let mut matches = Vec::new();
        let mut pairs = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                if connectivity.shared[a][b] < config.min_shared {
                    continue;
                }
                let start = matches.len();
                let mut ids: Vec<(&u32, &usize)> = per_camera[a].iter().collect();
                ids.sort_unstable();
                for (&id, &ia) in ids {
                    if let Some(&ib) = per_camera[b].get(&id) {
                        let (oa, ob) = (&observations[ia], &observations[ib]);
                        matches.push(Match {
                            a,
                            b,
                            pa: oa.point_m,
                            pb: ob.point_m,
                            weight: oa.weight * ob.weight,
                            target_id: id,
                        });
                    }
                }
                pairs.push((a, b, start..matches.len()));
            }
        }
        Ok(Self {
            cameras: n,
            reference: config.reference,
            matches,
            pairs,
            connectivity,
            tree,
        })
    }

    /// Per-camera distances between the two world points of each match under `poses`.
    pub fn residuals(&self, poses: &[Pose]) -> Vec<CameraResidual> {
        let mut out = vec![CameraResidual::default(); self.cameras];
        for m in &self.matches {
            let d = (poses[m.a].apply(m.pa) - poses[m.b].apply(m.pb)).length();
            for c in [m.a, m.b] {
                let r = &mut out[c];
                r.pairs += 1;
                r.mean_m += d;
                r.max_m = r.max_m.max(d);
            }
        }
        for r in &mut out {
            if r.pairs > 0 {
                r.mean_m /= r.pairs as f64;
            }
        }
        out
    }
}
