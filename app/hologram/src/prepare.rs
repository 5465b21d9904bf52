//! The cloud read, moved into the hologram frame, weighted and culled.

use crate::{HologramError, Job, step};
use glam::Vec3;
use holorig_cgh::CghPoint;
use holorig_core::color::srgb_to_linear;
use holorig_core::ply::read_ply_file;

/// A recorded point: position in the hologram frame (metres) and per-channel amplitude.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recorded {
    /// x, metres.
    pub x_m: f64,
    /// y, metres.
    pub y_m: f64,
    /// z, metres, > 0.
    pub z_m: f64,
    /// Red, green, blue amplitudes (obliquity included).
    pub amplitude: [f32; 3],
}

/// The cloud after the transform and the culls.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Prepared {
    /// Points in the file.
    pub read: usize,
    /// The PLY carries normals (else neither the back-face rule nor the obliquity weight
    /// applies).
    pub has_normals: bool,
    /// Points the back-face rule dropped.
    pub culled_backface: usize,
    /// Points the occlusion rule dropped.
    pub culled_occlusion: usize,
    /// What is recorded.
    pub points: Vec<Recorded>,
}

impl Prepared {
    /// Mean depth of the recorded points, metres (`None` with no point).
    pub fn mean_depth_m(&self) -> Option<f64> {
        (!self.points.is_empty())
            .then(|| self.points.iter().map(|r| r.z_m).sum::<f64>() / self.points.len() as f64)
    }

    /// The points that light channel `ch` (0 red, 1 green, 2 blue), into `out`.
    pub fn channel_points(&self, ch: usize, out: &mut Vec<CghPoint>) {
        out.clear();
        out.extend(
            self.points
                .iter()
                .filter(|r| r.amplitude[ch] > 0.0)
                .map(|r| CghPoint {
                    x_m: r.x_m,
                    y_m: r.y_m,
                    z_m: r.z_m,
                    amplitude: r.amplitude[ch],
                }),
        );
    }
}

/// Reads, transforms and culls the cloud.
pub(crate) fn prepare(job: &Job) -> Result<Prepared, HologramError> {
    let ply = read_ply_file(&job.input).map_err(|source| HologramError::Ply {
        path: job.input.clone(),
        source,
    })?;
    let cloud = &ply.cloud;
    let positions = transformed(job, &cloud.positions)?;
    let backface = job.cull.backface();
    let mut culled_backface = 0;
    let mut kept = Vec::with_capacity(cloud.len());
    for (i, q) in positions.iter().enumerate() {
        // A zero (unknown) or broken normal normalises to zero: no culling, no weighting.
        let n = cloud
            .normals
            .get(i)
            .copied()
            .unwrap_or(Vec3::ZERO)
            .normalize_or_zero();
        let nz = (n != Vec3::ZERO).then_some(n.z);
        // Paper eq. 6: the viewer looks along +z, so a point is recorded only if its normal
        // faces the plane, n_z < 0.
        if backface && nz.is_some_and(|nz| nz >= 0.0) {
            culled_backface += 1;
            continue;
        }
        // Paper eq. 7: weight by |nu . N|.
        let weight = nz.map_or(1.0, f32::abs);
        let c = cloud.colors.get(i).copied().unwrap_or([255; 3]);
        kept.push(Recorded {
            x_m: q[0],
            y_m: q[1],
            z_m: q[2],
            amplitude: [0, 1, 2].map(|ch| srgb_to_linear(c[ch]).sqrt() * weight),
        });
    }
    let culled_occlusion = if job.cull.occlusion() {
        occlusion_cull(job, &mut kept)?
    } else {
        0
    };
    Ok(Prepared {
        read: cloud.len(),
        has_normals: ply.has_normals,
        culled_backface,
        culled_occlusion,
        points: kept,
    })
}

/// `x, y, z <- S x, S y, S z + D`, every point finite and in front of the plane.
fn transformed(job: &Job, positions: &[Vec3]) -> Result<Vec<[f64; 3]>, HologramError> {
    let (s, d) = (job.scale, job.distance_m);
    let mut out = Vec::with_capacity(positions.len());
    for (index, p) in positions.iter().enumerate() {
        let q = [
            s * f64::from(p.x),
            s * f64::from(p.y),
            s * f64::from(p.z) + d,
        ];
        if !q.iter().all(|c| c.is_finite()) {
            return Err(HologramError::Point {
                index,
                message: format!(
                    "({}, {}, {}) is not finite after the transform",
                    q[0], q[1], q[2]
                ),
            });
        }
        if q[2] <= 0.0 {
            return Err(HologramError::Point {
                index,
                message: format!(
                    "lies at z = {} m after the transform (scale {s}, distance {d} m): points \
                     must be in front of the hologram plane, z > 0; raise --distance",
                    q[2]
                ),
            });
        }
        out.push(q);
    }
    Ok(out)
}

/// Drops the hidden points of `kept`; returns how many.
fn occlusion_cull(job: &Job, kept: &mut Vec<Recorded>) -> Result<usize, HologramError> {
    let pts: Vec<CghPoint> = kept
        .iter()
        .map(|r| CghPoint {
            x_m: r.x_m,
            y_m: r.y_m,
            z_m: r.z_m,
            amplitude: 1.0,
        })
        .collect();
    let mut visible = Vec::new();
    let culled = step(
        job.occlusion().visible(&pts, &mut visible),
        "occlusion culling",
    )?;
    let mut flags = visible.iter();
    kept.retain(|_| flags.next().copied().unwrap_or(true));
    Ok(culled)
}
