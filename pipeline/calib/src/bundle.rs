//! Joint refinement against a target of known geometry, in the images: every camera's pose
//! and the target's pose in each capture set, fitted so that the target's corners reproject
//! onto the pixels where they were detected in every camera's colour image (robust
//! Levenberg-Marquardt, Cauchy loss on each residual over its uncertainty); then, with the
//! poses fixed, each camera's depth correction (its offset, and its scale where the points span
//! enough depth to tell a scale from the pose's error) fitted so that its depth points on the
//! target's faces lie on them.
//!
//! Why in the image: a corner's pixel is measured to a tenth of a pixel, while a corner lifted
//! to 3D through the depth image carries the depth's noise and its per-device offset and scale
//! along the ray into the poses. Why the depth only afterwards: solved jointly, the depth's
//! scale tilts each face (0.1 % over a face 0.4 m deep is 0.06 deg) and the fit traded the
//! images' rotation accuracy for it (on the rendered rig: 0.02 deg from the images alone,
//! 0.06 deg jointly).
//!
//! Units: metres and radians in every pose; pixels in the colour image (the centre of pixel
//! (u, v) is at (u, v)).

use crate::linalg::{cholesky_solve, left_update};
use crate::{CalibError, Pose, Status};
use glam::DVec3;
use holorig_core::camera::DeviceCalibration;
use rayon::prelude::*;

/// A target corner detected in one camera's colour image in one capture set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelObservation {
    /// Index of the camera, `0..cameras`.
    pub camera: usize,
    /// Index of the capture set (one target pose per set; a target that stood still through
    /// several frames is one set).
    pub set: usize,
    /// Which target corner.
    pub target_id: u32,
    /// Detected pixel in the colour image.
    pub pixel: [f64; 2],
    /// The detection's standard deviation, pixels (> 0): its residual is divided by it.
    pub sigma_px: f64,
}

/// Observations per parallel chunk of the solver's sums.
const CHUNK: usize = 32;

/// Settings of [`refine`].
#[derive(Clone, Debug, PartialEq)]
pub struct BundleConfig {
    /// The camera whose depth frame is the world (its pose stays the identity).
    pub reference: usize,
    /// Cauchy scale of a normalised residual (residual / sigma): a residual this many sigmas
    /// out weighs half.
    pub robust_scale: f64,
    /// Most Levenberg-Marquardt iterations.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub tolerance: f64,
}

impl Default for BundleConfig {
    fn default() -> Self {
        Self {
            reference: 0,
            robust_scale: 3.0,
            max_iterations: 100,
            tolerance: 1e-10,
        }
    }
}

/// What [`refine`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct BundleSolution {
    /// Depth-camera-to-world pose per camera (world: the reference camera's depth frame).
    pub poses: Vec<Pose>,
    /// Target-to-world pose per capture set.
    pub target_poses: Vec<Pose>,
    /// Per camera: root-mean-square reprojection distance of its corners, pixels (0 where it
    /// has none).
    pub rms_px: Vec<f64>,
    /// Per camera: corners that reprojected within three robust scales (inliers).
    pub inliers: Vec<usize>,
    /// Iterations run.
    pub iterations: usize,
    /// How it ended.
    pub status: Status,
    /// Final robust cost (sum over the corners).
    pub cost: f64,
}

/// Where target point `x` (target frame, metres) lands in `cal`'s colour image for camera pose
/// `pose` (depth camera to world) and target pose `target` (target to world).
pub fn reproject(
    cal: &DeviceCalibration,
    pose: &Pose,
    target: &Pose,
    x: DVec3,
) -> Option<[f64; 2]> {
    let depth = pose.inverse().apply(target.apply(x));
    cal.color
        .intrinsics
        .project(cal.depth_to_color.apply(depth))
}

/// Small pose increment `e` (rotation vector, translation) applied on the left.
fn nudge(p: &Pose, e: &[f64]) -> Pose {
    left_update(
        p,
        DVec3::new(e[0], e[1], e[2]),
        DVec3::new(e[3], e[4], e[5]),
    )
}

/// Refine `poses` (one per camera of `cameras`) and `targets` (one per capture set) from the
/// corner detections `observations`; `corner(id)` gives a target corner's position in the
/// target frame, metres.
pub fn refine(
    cameras: &[DeviceCalibration],
    observations: &[PixelObservation],
    corner: impl Fn(u32) -> Option<DVec3> + Sync,
    poses: &[Pose],
    targets: &[Pose],
    config: &BundleConfig,
) -> Result<BundleSolution, CalibError> {
    let n = cameras.len();
    let points = validate(cameras, observations, &corner, poses, targets, config)?;
    // Parameter blocks of six: the non-reference cameras, then the sets.
    let mut next = 0;
    let block: Vec<Option<usize>> = (0..n)
        .map(|k| {
            (k != config.reference).then(|| {
                next += 6;
                next - 6
            })
        })
        .collect();
    let target0 = next;
    let dim = target0 + 6 * targets.len();
    let mut poses = poses.to_vec();
    poses[config.reference] = Pose::IDENTITY;
    let mut targets = targets.to_vec();
    let c2 = config.robust_scale * config.robust_scale;
    let residual = |poses: &[Pose], targets: &[Pose], i: usize| -> Option<[f64; 2]> {
        let o = &observations[i];
        let uv = reproject(
            &cameras[o.camera],
            &poses[o.camera],
            &targets[o.set],
            points[i],
        )?;
        Some([
            (uv[0] - o.pixel[0]) / o.sigma_px,
            (uv[1] - o.pixel[1]) / o.sigma_px,
        ])
    };
    // A corner that cannot be projected (behind its camera) costs as a far outlier.
    let far = c2 * (1.0 + 1e6 / c2).ln();
    // Sums over the observations run in fixed chunks, each in order, the chunks' results
    // added in order: the result does not depend on how the threads split the work, so the
    // same captures give the same calibration to the last bit.
    let chunks = observations.len().div_ceil(CHUNK);
    let chunk_range = |c: usize| c * CHUNK..((c + 1) * CHUNK).min(observations.len());
    let cost = |poses: &[Pose], targets: &[Pose]| -> f64 {
        let parts: Vec<f64> = (0..chunks)
            .into_par_iter()
            .map(|c| {
                chunk_range(c)
                    .map(|i| match residual(poses, targets, i) {
                        Some(r) => c2 * (1.0 + (r[0] * r[0] + r[1] * r[1]) / c2).ln(),
                        None => far,
                    })
                    .sum::<f64>()
            })
            .collect();
        parts.iter().sum()
    };
    let mut current = cost(&poses, &targets);
    if !current.is_finite() {
        return Err(CalibError::NotConverged {
            solver: "bundle",
            iterations: 0,
            reason: "the starting cost is not finite".into(),
        });
    }
    let mut lambda = 1e-3;
    let mut status = Status::IterationLimit;
    let mut iterations = 0;
    // Central differences: 1e-6 rad moves a point 2 um at 2 m, far above rounding and far
    // below any curvature that matters.
    const EPS: f64 = 1e-6;
    while iterations < config.max_iterations {
        iterations += 1;
        let parts: Vec<(Vec<f64>, Vec<f64>)> = (0..chunks)
            .into_par_iter()
            .map(|c| {
                chunk_range(c).fold(
                    (vec![0.0; dim * dim], vec![0.0; dim]),
                    |(mut h, mut g), i| {
                        let o = &observations[i];
                        let Some(r) = residual(&poses, &targets, i) else {
                            return (h, g);
                        };
                        let w = 1.0 / (1.0 + (r[0] * r[0] + r[1] * r[1]) / c2);
                        let mut cols: Vec<(usize, [f64; 2])> = Vec::with_capacity(12);
                        let blocks = [
                            block[o.camera].map(|b| (b, true)),
                            Some((target0 + 6 * o.set, false)),
                        ];
                        for (b, is_camera) in blocks.into_iter().flatten() {
                            for d in 0..6 {
                                let at = |sign: f64| {
                                    let mut e = [0.0; 6];
                                    e[d] = sign * EPS;
                                    let (p, t) = if is_camera {
                                        (nudge(&poses[o.camera], &e), targets[o.set])
                                    } else {
                                        (poses[o.camera], nudge(&targets[o.set], &e))
                                    };
                                    reproject(&cameras[o.camera], &p, &t, points[i])
                                };
                                let (Some(plus), Some(minus)) = (at(1.0), at(-1.0)) else {
                                    continue;
                                };
                                let s = 0.5 / (EPS * o.sigma_px);
                                cols.push((
                                    b + d,
                                    [(plus[0] - minus[0]) * s, (plus[1] - minus[1]) * s],
                                ));
                            }
                        }
                        for &(a, ja) in &cols {
                            g[a] += w * (ja[0] * r[0] + ja[1] * r[1]);
                            for &(b, jb) in &cols {
                                h[a * dim + b] += w * (ja[0] * jb[0] + ja[1] * jb[1]);
                            }
                        }
                        (h, g)
                    },
                )
            })
            .collect();
        let (mut h, mut g) = (vec![0.0; dim * dim], vec![0.0; dim]);
        for (h2, g2) in &parts {
            h.iter_mut().zip(h2).for_each(|(a, b)| *a += b);
            g.iter_mut().zip(g2).for_each(|(a, b)| *a += b);
        }
        let mut accepted = false;
        for _ in 0..10 {
            let mut damped = h.clone();
            for k in 0..dim {
                // A block no corner touches keeps a unit diagonal: it does not move.
                let d = h[k * dim + k];
                damped[k * dim + k] = if d > 0.0 { d * (1.0 + lambda) } else { 1.0 };
            }
            let rhs: Vec<f64> = g.iter().map(|v| -v).collect();
            let Some(step) = cholesky_solve(&mut damped, &rhs, dim) else {
                lambda *= 10.0;
                continue;
            };
            let mut p2 = poses.clone();
            for (k, b) in block.iter().enumerate() {
                if let Some(b) = b {
                    p2[k] = nudge(&poses[k], &step[*b..*b + 6]);
                }
            }
            let t2: Vec<Pose> = targets
                .iter()
                .enumerate()
                .map(|(t, pose)| nudge(pose, &step[target0 + 6 * t..target0 + 6 * t + 6]))
                .collect();
            let c = cost(&p2, &t2);
            if c.is_finite() && c < current {
                let gain = (current - c) / current.max(1e-300);
                poses = p2;
                targets = t2;
                current = c;
                lambda = (lambda / 3.0).max(1e-9);
                accepted = true;
                if gain < config.tolerance {
                    status = Status::Converged;
                }
                break;
            }
            lambda *= 4.0;
        }
        if !accepted || status == Status::Converged {
            // No step lowers the cost: the minimum, to the damping's resolution.
            status = Status::Converged;
            break;
        }
    }
    let mut sq = vec![(0.0, 0usize); n];
    let mut inliers = vec![0usize; n];
    for (o, x) in observations.iter().zip(&points) {
        let Some(uv) = reproject(&cameras[o.camera], &poses[o.camera], &targets[o.set], *x) else {
            continue;
        };
        let d2 = (uv[0] - o.pixel[0]).powi(2) + (uv[1] - o.pixel[1]).powi(2);
        sq[o.camera].0 += d2;
        sq[o.camera].1 += 1;
        if d2 <= (3.0 * config.robust_scale * o.sigma_px).powi(2) {
            inliers[o.camera] += 1;
        }
    }
    Ok(BundleSolution {
        poses,
        target_poses: targets,
        rms_px: sq
            .iter()
            .map(|&(s, c)| if c > 0 { (s / c as f64).sqrt() } else { 0.0 })
            .collect(),
        inliers,
        iterations,
        status,
        cost: current,
    })
}

/// The input checked; the corners' target-frame positions, in the order of `observations`.
fn validate(
    cameras: &[DeviceCalibration],
    observations: &[PixelObservation],
    corner: &impl Fn(u32) -> Option<DVec3>,
    poses: &[Pose],
    targets: &[Pose],
    config: &BundleConfig,
) -> Result<Vec<DVec3>, CalibError> {
    let n = cameras.len();
    if poses.len() != n {
        return Err(CalibError::Config {
            field: "poses",
            message: format!("{} poses for {n} cameras", poses.len()),
        });
    }
    if config.reference >= n {
        return Err(CalibError::BadReference {
            reference: config.reference,
            cameras: n,
        });
    }
    if !(config.robust_scale > 0.0 && config.robust_scale.is_finite()) {
        return Err(CalibError::Config {
            field: "robust_scale",
            message: format!("{} is not a positive number", config.robust_scale),
        });
    }
    let mut points = Vec::with_capacity(observations.len());
    for (index, o) in observations.iter().enumerate() {
        if o.camera >= n {
            return Err(CalibError::UnknownCamera {
                index,
                camera: o.camera,
                cameras: n,
            });
        }
        if o.set >= targets.len() {
            return Err(CalibError::Config {
                field: "set",
                message: format!(
                    "corner observation {index} names capture set {}, but there are {} target poses",
                    o.set,
                    targets.len()
                ),
            });
        }
        let finite = o.pixel.iter().all(|v| v.is_finite());
        if !(finite && o.sigma_px > 0.0 && o.sigma_px.is_finite()) {
            return Err(CalibError::NonFinite {
                camera: o.camera,
                index,
            });
        }
        let Some(x) = corner(o.target_id).filter(|x| x.is_finite()) else {
            return Err(CalibError::Config {
                field: "target_id",
                message: format!(
                    "corner observation {index} (camera {}) names target corner {}, which the target does not have",
                    o.camera, o.target_id
                ),
            });
        };
        points.push(x);
    }
    Ok(points)
}

/// A plane of the target, in the target's frame: the points `x` with `normal . x = offset_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: DVec3,
    /// Distance from the target's origin along the normal, metres.
    pub offset_m: f64,
}

pub use holorig_core::camera::DepthCorrection;

/// Fewest metres of depth (5th to 95th percentile) a camera's target points must span for its
/// depth scale to be fitted beside the offset. Over a narrower span a scale is indistinguishable
/// from the error of the pose the points are placed by: the images place a camera to about
/// half a millimetre, and a scale error of 0.05 % moves the depth by 0.2 mm across 0.4 m. On
/// the sim's rig (a cuboid at one place, 0.3-0.5 m of depth per camera) the fitted scales
/// were 0.02-0.18 % off the truth (true ones at most 0.05 %), and the markerless refinement
/// took the error on into the poses; the offset alone, which is where the points are, left
/// it better than its start on every seed. A target seen at several distances (or a floor
/// reaching far back) spans enough.
pub const MIN_SCALE_SPAN_M: f64 = 1.0;

/// How well one camera's depth fits the target's faces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthFit {
    /// The fitted correction (its `scale` 0 where [`Self::scale_fitted`] is false).
    pub correction: DepthCorrection,
    /// Depth the points span, 5th to 95th percentile, metres.
    pub depth_span_m: f64,
    /// Root-mean-square distance of the points to their planes as measured, metres.
    pub rms_before_m: f64,
    /// The same after the correction, metres.
    pub rms_after_m: f64,
    /// Points used.
    pub points: usize,
}

impl DepthFit {
    /// Whether the scale was fitted: the points span at least [`MIN_SCALE_SPAN_M`].
    pub fn scale_fitted(&self) -> bool {
        self.depth_span_m >= MIN_SCALE_SPAN_M
    }
}

/// One camera's depth correction from its depth points on the target's planes (`points`: each
/// point in the depth frame with the index of its plane in `planes`), its depth frame placed in
/// the target's frame by `depth_to_target`. Least squares over the points' distances to their
/// planes (Gauss-Newton): the offset always, the scale too where the points span at least
/// [`MIN_SCALE_SPAN_M`] of depth. `None` with fewer than 10 points, or with points whose
/// distances do not depend on the correction (every ray along its plane).
pub fn depth_correction(
    points: &[(DVec3, usize)],
    planes: &[Plane],
    depth_to_target: &Pose,
) -> Option<DepthFit> {
    let used: Vec<(DVec3, Plane)> = points
        .iter()
        .filter(|(p, _)| p.is_finite() && p.z > 0.0)
        .filter_map(|(p, k)| Some((*p, *planes.get(*k)?)))
        .collect();
    if used.len() < 10 {
        return None;
    }
    let mut z: Vec<f64> = used.iter().map(|(p, _)| p.z).collect();
    z.sort_unstable_by(f64::total_cmp);
    let at = |q: f64| z[((z.len() - 1) as f64 * q).round() as usize];
    let depth_span_m = at(0.95) - at(0.05);
    let scale_fitted = depth_span_m >= MIN_SCALE_SPAN_M;
    let distance = |c: &DepthCorrection, p: DVec3, plane: &Plane| {
        plane.normal.dot(depth_to_target.apply(c.correct(p))) - plane.offset_m
    };
    let rms = |c: &DepthCorrection| {
        (used
            .iter()
            .map(|(p, pl)| distance(c, *p, pl).powi(2))
            .sum::<f64>()
            / used.len() as f64)
            .sqrt()
    };
    let mut c = DepthCorrection::default();
    let rms_before_m = rms(&c);
    for _ in 0..5 {
        // d(distance)/d(offset, scale), to first order: the point moves along its ray by
        // -(offset + scale z) / z of itself.
        let (mut a, mut b) = ([[0.0; 2]; 2], [0.0; 2]);
        for (p, plane) in &used {
            let r = distance(&c, *p, plane);
            let along = plane.normal.dot(depth_to_target.rotation * c.correct(*p));
            let j = [-along / p.z, -along];
            for i in 0..2 {
                b[i] += j[i] * r;
                for k in 0..2 {
                    a[i][k] += j[i] * j[k];
                }
            }
        }
        let (d_offset, d_scale) = if scale_fitted {
            let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
            if det.abs() <= 1e-12 * (a[0][0] * a[1][1]).abs().max(1e-300) {
                return None;
            }
            (
                -(a[1][1] * b[0] - a[0][1] * b[1]) / det,
                -(a[0][0] * b[1] - a[1][0] * b[0]) / det,
            )
        } else {
            if a[0][0] <= 1e-300 {
                return None;
            }
            (-b[0] / a[0][0], 0.0)
        };
        c.offset_m += d_offset;
        c.scale += d_scale;
        if d_offset.abs() < 1e-9 && d_scale.abs() < 1e-10 {
            break;
        }
    }
    (c.offset_m.is_finite() && c.scale.is_finite()).then(|| DepthFit {
        correction: c,
        depth_span_m,
        rms_before_m,
        rms_after_m: rms(&c),
        points: used.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;
    use holorig_core::camera::{CameraCalibration, Intrinsics};

    #[test]
    fn depth_correction_undoes_offset_and_scale() {
        let d = DepthCorrection {
            offset_m: 0.002,
            scale: 0.0005,
        };
        let truth = DVec3::new(0.3, -0.2, 1.7);
        let z = truth.z * (1.0 + d.scale) + d.offset_m;
        let measured = truth * (z / truth.z);
        assert!((d.correct(measured) - truth).length() < 1e-12);
    }

    /// Points on two faces of a box, seen by a camera `distance_m` away along (1.5, 1.2, 0.4),
    /// each face `extent_m` long along the view, measured as `bias` reads them.
    fn box_faces(
        distance_m: f64,
        extent_m: f64,
        bias: DepthCorrection,
    ) -> (Vec<(DVec3, usize)>, [Plane; 2], Pose) {
        let eye = DVec3::new(1.5, 1.2, 0.4).normalize() * distance_m;
        let camera_in_target = Pose::look_at(eye, DVec3::ZERO, DVec3::Z).expect("a pose");
        let planes = [
            Plane {
                normal: DVec3::X,
                offset_m: 0.0,
            },
            Plane {
                normal: DVec3::Y,
                offset_m: 0.0,
            },
        ];
        let to_depth = camera_in_target.inverse();
        let mut points = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let a = extent_m * i as f64 / 19.0;
                let b = -0.2 + 0.4 * j as f64 / 19.0;
                for (k, x) in [DVec3::new(0.0, a, b), DVec3::new(a, 0.0, b)]
                    .into_iter()
                    .enumerate()
                {
                    let t = to_depth.apply(x);
                    let z = t.z * (1.0 + bias.scale) + bias.offset_m;
                    points.push((t * (z / t.z), k));
                }
            }
        }
        (points, planes, camera_in_target)
    }

    /// The depth error the depth-fit tests measure with: 1.7 mm short, 0.04 % long.
    const BIAS: DepthCorrection = DepthCorrection {
        offset_m: -0.0017,
        scale: 0.0004,
    };

    /// Faces reaching 1.6 m back from a camera 2 m away, measured with an offset and a scale
    /// error: the fit finds both.
    #[test]
    fn the_depth_fit_recovers_an_offset_and_a_scale_over_a_deep_span() {
        let bias = BIAS;
        let (points, planes, camera_in_target) = box_faces(2.0, 1.6, bias);
        let fit = depth_correction(&points, &planes, &camera_in_target).expect("a fit");
        assert!(
            fit.scale_fitted() && fit.depth_span_m >= MIN_SCALE_SPAN_M,
            "{fit:?}"
        );
        assert!(
            (fit.correction.offset_m - bias.offset_m).abs() < 1e-7,
            "{fit:?}"
        );
        assert!((fit.correction.scale - bias.scale).abs() < 1e-7, "{fit:?}");
        assert!(fit.rms_after_m < 1e-8 && fit.rms_before_m > 1e-4, "{fit:?}");
        // Every ray along its plane: the distances say nothing of the correction.
        let flat: Vec<(DVec3, usize)> = (0..50)
            .map(|i| (DVec3::new(0.0, i as f64 * 0.01, 1.0 + i as f64 * 0.03), 0))
            .collect();
        let face = [Plane {
            normal: DVec3::X,
            offset_m: 0.0,
        }];
        assert!(depth_correction(&flat, &face, &Pose::IDENTITY).is_none());
    }

    /// A box 1.7 m away whose faces span 0.3 m of depth: the scale is not fitted, and the
    /// offset is the depth error where the points are (the bias's offset plus its scale at
    /// their depth), so the corrected points lie on the faces to within what the scale moves
    /// them across the span.
    #[test]
    fn over_a_shallow_span_only_the_offset_is_fitted() {
        let bias = BIAS;
        let (points, planes, camera_in_target) = box_faces(1.7, 0.4, bias);
        let fit = depth_correction(&points, &planes, &camera_in_target).expect("a fit");
        assert!(
            !fit.scale_fitted() && fit.depth_span_m < MIN_SCALE_SPAN_M,
            "{fit:?}"
        );
        assert_eq!(fit.correction.scale, 0.0);
        let mean_z = points.iter().map(|(p, _)| p.z).sum::<f64>() / points.len() as f64;
        let expected = bias.offset_m + bias.scale * mean_z;
        assert!(
            (fit.correction.offset_m - expected).abs() < 2e-5,
            "{fit:?} against {expected}"
        );
        // What is left is the scale's share over the span (0.04 % of 0.3 m at most), a thirtieth
        // of the error before.
        assert!(
            fit.rms_after_m < 1.2e-4 && fit.rms_before_m > 20.0 * fit.rms_after_m,
            "{fit:?}"
        );
    }

    /// Corners of a box rendered exactly into three cameras: the refinement from poses 1 deg
    /// and 2 cm off comes back to the truth, and an unknown corner id is named.
    #[test]
    fn the_refinement_recovers_poses_from_exact_pixels() {
        let k = Intrinsics::pinhole(1280, 720, 610.0, 610.0, 640.0, 360.0);
        let cal = DeviceCalibration {
            depth: CameraCalibration { intrinsics: k },
            color: CameraCalibration { intrinsics: k },
            depth_to_color: Pose {
                rotation: DMat3::IDENTITY,
                translation_m: DVec3::new(-0.032, 0.002, 0.004),
            },
        };
        let cameras = vec![cal.clone(), cal.clone(), cal];
        let target = Pose {
            rotation: DMat3::IDENTITY,
            translation_m: DVec3::new(-0.2, -0.2, -0.2),
        };
        let truth: Vec<Pose> = [
            DVec3::new(1.7, 0.2, 0.3),
            DVec3::new(0.1, 1.7, 0.4),
            DVec3::new(1.2, 1.2, 0.9),
        ]
        .iter()
        .map(|&eye| Pose::look_at(eye, DVec3::ZERO, DVec3::Z).expect("a pose"))
        .collect();
        // World = camera 0's depth frame.
        let to_ref = truth[0].inverse();
        let truth: Vec<Pose> = truth.iter().map(|p| to_ref.compose(p)).collect();
        let target = to_ref.compose(&target);
        let corner = |id: u32| -> Option<DVec3> {
            (id < 125)
                .then(|| DVec3::new((id % 5) as f64, (id / 5 % 5) as f64, (id / 25) as f64) * 0.1)
        };
        let mut obs = Vec::new();
        for (c, pose) in truth.iter().enumerate() {
            for id in 0..125 {
                if let Some(pixel) = reproject(&cameras[c], pose, &target, corner(id).unwrap()) {
                    obs.push(PixelObservation {
                        camera: c,
                        set: 0,
                        target_id: id,
                        pixel,
                        sigma_px: 0.2,
                    });
                }
            }
        }
        let off = |p: &Pose, deg: f64, m: f64| nudge(p, &[deg.to_radians(), 0.0, 0.0, m, -m, 0.0]);
        let start: Vec<Pose> = truth
            .iter()
            .enumerate()
            .map(|(c, p)| if c == 0 { *p } else { off(p, 1.0, 0.02) })
            .collect();
        let s = refine(
            &cameras,
            &obs,
            corner,
            &start,
            &[off(&target, 0.5, 0.01)],
            &BundleConfig::default(),
        )
        .expect("a solution");
        for (p, t) in s.poses.iter().zip(&truth) {
            assert!((p.translation_m - t.translation_m).length() < 1e-6, "{s:?}");
        }
        assert!(s.rms_px.iter().all(|r| *r < 1e-4), "{:?}", s.rms_px);
        let mut bad = obs.clone();
        bad[3].target_id = 999;
        let e = refine(
            &cameras,
            &bad,
            corner,
            &start,
            &[target],
            &BundleConfig::default(),
        )
        .expect_err("an unknown corner");
        assert!(e.to_string().contains("target corner 999"), "{e}");
    }
}
