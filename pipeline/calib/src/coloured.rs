//! Markerless refinement on the scene alone, by geometry and colour: every camera's pose but
//! the reference's, jointly over the overlapping pairs, so that each point of one camera lies
//! on the other's surface (point-to-plane) and shows there the same grey level in the other's
//! colour image (photometric), with robust (Cauchy) weights on both.
//!
//! Why colour: the box's and the floor's flat faces leave a ring pair free to slide along the
//! face they share; point-to-plane ICP from a start 3 cm off stays centimetres off along those
//! faces. The texture on them does not slide: its grey levels pin the directions the geometry
//! leaves free. Coarse to fine: the colour images are blurred (so that the texture's coarse
//! blobs pull from centimetres away) and the correspondence distance is wide at first, then
//! both are narrowed.
//!
//! Where neither the geometry nor the texture fixes a direction of a camera's pose (its
//! information there is a millionth of the best-fixed direction's), the camera is not moved
//! along it and the direction is reported.
//!
//! Units: metres and radians; grey levels as given (any linear scale: a per-pair gain and
//! offset is fitted, so the cameras' colour gains need not match).

use crate::icp::{Grid, apply_step, pose_slots};
use crate::linalg::{cholesky_solve, sym_eigen};
use crate::{CalibError, CameraResidual, Pose, Status};
use glam::DVec3;
use holorig_core::camera::DeviceCalibration;
use rayon::prelude::*;

/// One camera as the refinement sees it: its cloud (depth frame, with unit normals), its grey
/// colour image and its device calibration.
#[derive(Clone, Debug)]
pub struct View {
    /// Points in the depth camera's frame, metres (depth already corrected, if it can be).
    pub points_m: Vec<DVec3>,
    /// Unit normals, one per point.
    pub normals: Vec<DVec3>,
    /// Colour image width, pixels.
    pub width: usize,
    /// Colour image height, pixels.
    pub height: usize,
    /// Grey levels, row-major, `width * height`.
    pub grey: Vec<f32>,
    /// The device calibration (colour intrinsics, depth-to-colour extrinsics).
    pub calibration: DeviceCalibration,
}

/// One coarse-to-fine stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage {
    /// Nearest neighbours farther than this are no correspondence, metres.
    pub max_distance_m: f64,
    /// Gaussian blur of the colour images, pixels (standard deviation; 0 for none).
    pub blur_px: f64,
    /// Most iterations.
    pub iterations: usize,
    /// Source points per camera (evenly spread over its cloud): a coarse stage needs few, the
    /// last one's result averages the noise of all it takes.
    pub points: usize,
}

/// Settings of [`refine`].
#[derive(Clone, Debug, PartialEq)]
pub struct ColouredConfig {
    /// The stages, coarse to fine.
    pub stages: Vec<Stage>,
    /// Standard deviation of a point's distance to the other surface, metres.
    pub geometric_sigma_m: f64,
    /// Cauchy scale of a normalised residual.
    pub robust_scale: f64,
    /// A direction of a camera's pose whose information is below this fraction of the
    /// best-fixed direction's (over all cameras) is unconstrained.
    pub unconstrained_ratio: f64,
    /// Fewest correspondences for a pair to count in an iteration.
    pub min_correspondences: usize,
}

impl Default for ColouredConfig {
    fn default() -> Self {
        Self {
            stages: vec![
                Stage {
                    max_distance_m: 0.08,
                    blur_px: 6.0,
                    iterations: 12,
                    points: 3_000,
                },
                Stage {
                    max_distance_m: 0.03,
                    blur_px: 3.0,
                    iterations: 10,
                    points: 3_000,
                },
                Stage {
                    max_distance_m: 0.012,
                    blur_px: 1.5,
                    iterations: 30,
                    points: 12_000,
                },
            ],
            geometric_sigma_m: 0.0015,
            robust_scale: 3.0,
            unconstrained_ratio: 1e-6,
            min_correspondences: 50,
        }
    }
}

/// A direction of one camera's pose that the scene does not fix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Unconstrained {
    /// The camera.
    pub camera: usize,
    /// The direction in the world frame: rotation axis (rad) and translation (m), together
    /// unit length (rotation counted at 1 m).
    pub rotation: DVec3,
    /// Translation part of the direction.
    pub translation: DVec3,
    /// Its information relative to the best-fixed direction's.
    pub ratio: f64,
}

/// What [`refine`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct ColouredSolution {
    /// Depth-camera-to-world poses (the reference's unchanged).
    pub poses: Vec<Pose>,
    /// Iterations run over all stages.
    pub iterations: usize,
    /// Directions left where they started.
    pub unconstrained: Vec<Unconstrained>,
    /// Per pair the correspondences of the last iteration.
    pub correspondences: Vec<usize>,
    /// RMS point-to-plane distance of the last iteration's correspondences, metres.
    pub rms_geometric_m: f64,
    /// Per camera, the point-to-plane distances of the last iteration's correspondences of
    /// the pairs it takes part in (`pairs`: how many correspondences).
    pub camera_residuals: Vec<CameraResidual>,
    /// RMS grey-level difference of the last iteration's correspondences (after each pair's
    /// gain and offset).
    pub rms_photometric: f64,
    /// How the last stage ended.
    pub status: Status,
}

/// A grey image blurred for one stage with its gradient, interleaved per pixel (grey level,
/// d/du, d/dv per pixel) so that one bilinear fetch gives all three.
struct Image {
    width: usize,
    height: usize,
    px: Vec<[f32; 3]>,
}

impl Image {
    fn blurred(view: &View, sigma: f64) -> Self {
        let (w, h) = (view.width, view.height);
        let grey = if sigma <= 0.0 {
            view.grey.clone()
        } else {
            let radius = (3.0 * sigma).ceil() as isize;
            let kernel: Vec<f32> = (-radius..=radius)
                .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
                .collect();
            let sum: f32 = kernel.iter().sum();
            let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
            let clamp = |i: isize, len: usize| i.clamp(0, len as isize - 1) as usize;
            // Rows, then columns; edges repeat their last pixel.
            let mut rows = vec![0.0f32; w * h];
            rows.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
                let src = &view.grey[y * w..(y + 1) * w];
                for (x, o) in out.iter_mut().enumerate() {
                    *o = kernel
                        .iter()
                        .enumerate()
                        .map(|(k, kv)| kv * src[clamp(x as isize + k as isize - radius, w)])
                        .sum();
                }
            });
            let mut grey = vec![0.0f32; w * h];
            grey.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
                for (k, kv) in kernel.iter().enumerate() {
                    let src = clamp(y as isize + k as isize - radius, h);
                    let row = &rows[src * w..(src + 1) * w];
                    for (o, v) in out.iter_mut().zip(row) {
                        *o += kv * v;
                    }
                }
            });
            grey
        };
        // Central differences (one-sided at the borders).
        let mut px = vec![[0.0f32; 3]; w * h];
        px.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
            let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let dv_span = (down - up).max(1) as f32;
            for (x, o) in out.iter_mut().enumerate() {
                let (left, right) = (x.saturating_sub(1), (x + 1).min(w - 1));
                let du = (grey[y * w + right] - grey[y * w + left]) / (right - left).max(1) as f32;
                let dv = (grey[down * w + x] - grey[up * w + x]) / dv_span;
                *o = [grey[y * w + x], du, dv];
            }
        });
        Self {
            width: w,
            height: h,
            px,
        }
    }

    /// The grey level and its gradient (per pixel) at `uv`, bilinearly.
    fn sample(&self, uv: [f64; 2]) -> Option<[f64; 3]> {
        let (x, y) = (uv[0], uv[1]);
        if !(x >= 0.0 && y >= 0.0 && x < (self.width - 1) as f64 && y < (self.height - 1) as f64) {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let i = y0 * self.width + x0;
        let (p00, p10) = (self.px[i], self.px[i + 1]);
        let (p01, p11) = (self.px[i + self.width], self.px[i + self.width + 1]);
        let mut out = [0.0; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let top = p00[k] + (p10[k] - p00[k]) * fx;
            let bottom = p01[k] + (p11[k] - p01[k]) * fx;
            *o = f64::from(top + (bottom - top) * fy);
        }
        Some(out)
    }
}

/// The grey level camera `cal` sees at point `p` of its depth frame.
fn grey_at(image: &Image, cal: &DeviceCalibration, p: DVec3) -> Option<f64> {
    let uv = cal.color.intrinsics.project(cal.depth_to_color.apply(p))?;
    Some(image.sample(uv)?[0])
}

/// The grey level camera `cal` sees at point `p` of its depth frame and its gradient with
/// respect to `p`, per metre.
fn grey_and_gradient(image: &Image, cal: &DeviceCalibration, p: DVec3) -> Option<(f64, DVec3)> {
    let (uv, j) = cal
        .color
        .intrinsics
        .project_jacobian(cal.depth_to_color.apply(p))?;
    let [g, gu, gv] = image.sample(uv)?;
    let in_colour = DVec3::new(
        gu * j[0][0] + gv * j[1][0],
        gu * j[0][1] + gv * j[1][1],
        gu * j[0][2] + gv * j[1][2],
    );
    Some((g, cal.depth_to_color.rotation.transpose() * in_colour))
}

/// One correspondence of a pair in one iteration.
struct Match {
    /// Source point in the world, metres.
    x: DVec3,
    /// Target normal in the world.
    n: DVec3,
    /// Point-to-plane residual, metres.
    r_geo: f64,
    /// Source's own grey level and the target's at the point, when both images see it.
    grey: Option<(f64, f64)>,
    /// Gradient of the target's grey level with respect to the world point, per metre.
    g: DVec3,
}

/// One pair's share of an iteration's normal equations: its correspondences' 6 x 6
/// information `m` and gradient `v` in the source camera's parameters (the target's blocks
/// are `m` and `-v`, the cross blocks `-m`, because a pair's residual moves oppositely with
/// the two poses), and its residual sums.
#[derive(Clone, Copy)]
struct PairSums {
    m: [[f64; 6]; 6],
    v: [f64; 6],
    sq_geo: f64,
    used: usize,
    sq_photo: f64,
    used_photo: usize,
    abs_geo: f64,
    max_geo: f64,
}

impl Default for PairSums {
    fn default() -> Self {
        Self {
            m: [[0.0; 6]; 6],
            v: [0.0; 6],
            sq_geo: 0.0,
            used: 0,
            sq_photo: 0.0,
            used_photo: 0,
            abs_geo: 0.0,
            max_geo: 0.0,
        }
    }
}

impl PairSums {
    /// Adds residual `r` with direction `dir` (world, per metre) at world point `x`, noise
    /// `sigma`, Cauchy-weighted at squared scale `c2`.
    fn add(&mut self, x: DVec3, r: f64, dir: DVec3, sigma: f64, c2: f64) {
        let z = r / sigma;
        let w = 1.0 / (1.0 + z * z / c2);
        let xn = x.cross(dir);
        let j = [xn.x, xn.y, xn.z, dir.x, dir.y, dir.z].map(|v| v / sigma);
        for k in 0..6 {
            self.v[k] += w * j[k] * z;
            for l in k..6 {
                self.m[k][l] += w * j[k] * j[l];
            }
        }
    }

    fn merge(mut self, o: &Self) -> Self {
        for k in 0..6 {
            self.v[k] += o.v[k];
            for l in k..6 {
                self.m[k][l] += o.m[k][l];
            }
        }
        self.sq_geo += o.sq_geo;
        self.used += o.used;
        self.sq_photo += o.sq_photo;
        self.used_photo += o.used_photo;
        self.abs_geo += o.abs_geo;
        self.max_geo = self.max_geo.max(o.max_geo);
        self
    }
}

fn validate(
    views: &[View],
    initial: &[Pose],
    pairs: &[(usize, usize)],
    reference: usize,
) -> Result<(), CalibError> {
    let n = views.len();
    if initial.len() != n
        || reference >= n
        || pairs.iter().any(|&(a, b)| a >= n || b >= n || a == b)
    {
        return Err(CalibError::Config {
            field: "initial/pairs/reference",
            message: format!(
                "{} poses, {n} views, reference {reference}, pairs {pairs:?}",
                initial.len()
            ),
        });
    }
    for (camera, v) in views.iter().enumerate() {
        if v.points_m.len() != v.normals.len() || v.grey.len() != v.width * v.height || v.width < 2
        {
            return Err(CalibError::Config {
                field: "views",
                message: format!(
                    "camera {camera}: {} points, {} normals, {} grey levels for {}x{}",
                    v.points_m.len(),
                    v.normals.len(),
                    v.grey.len(),
                    v.width,
                    v.height
                ),
            });
        }
        if let Some(index) = v
            .points_m
            .iter()
            .zip(&v.normals)
            .position(|(p, n)| !p.is_finite() || !n.is_finite())
        {
            return Err(CalibError::NonFinite { camera, index });
        }
    }
    Ok(())
}

/// Refine `initial` (depth camera to world, one per view) over the overlapping `pairs` (a's
/// points against b's surface and image), `reference` fixed.
pub fn refine(
    views: &[View],
    initial: &[Pose],
    pairs: &[(usize, usize)],
    reference: usize,
    config: &ColouredConfig,
) -> Result<ColouredSolution, CalibError> {
    validate(views, initial, pairs, reference)?;
    let n = views.len();
    let slot = pose_slots(n, reference);
    let dim = 6 * (n - 1);
    let c2 = config.robust_scale * config.robust_scale;
    let mut poses = initial.to_vec();
    let mut iterations = 0;
    let mut status = Status::IterationLimit;
    let mut counts = vec![0; pairs.len()];
    let (mut rms_geo, mut rms_photo) = (0.0, 0.0);
    let mut camera_residuals = vec![CameraResidual::default(); n];
    let mut unconstrained = Vec::new();
    for (si, stage) in config.stages.iter().enumerate() {
        let images: Vec<Image> = views
            .iter()
            .map(|v| Image::blurred(v, stage.blur_px))
            .collect();
        let grids: Vec<Grid> = views
            .par_iter()
            .map(|v| Grid::new(&v.points_m, stage.max_distance_m))
            .collect();
        // Each camera's sampled points with their own grey level (fixed through the stage;
        // a camera is the source of several pairs).
        let sources: Vec<Vec<(DVec3, f64)>> = views
            .iter()
            .zip(&images)
            .map(|(v, image)| {
                let step = v.points_m.len().div_ceil(stage.points.max(1)).max(1);
                v.points_m
                    .iter()
                    .step_by(step)
                    .filter_map(|&p| Some((p, grey_at(image, &v.calibration, p)?)))
                    .collect()
            })
            .collect();
        let mut photo_sigma: Option<f64> = None;
        status = Status::IterationLimit;
        for _ in 0..stage.iterations {
            iterations += 1;
            let mut all_photo = Vec::new();
            let mut per_pair = Vec::with_capacity(pairs.len());
            for (e, &(a, b)) in pairs.iter().enumerate() {
                let a_to_b = poses[b].inverse().compose(&poses[a]);
                let (ta, tb) = (poses[a], poses[b]);
                let to_b = tb.inverse();
                let vb = &views[b];
                let matches: Vec<Match> = sources[a]
                    .par_iter()
                    .filter_map(|&(p, grey_a)| {
                        let j = grids[b].nearest(a_to_b.apply(p), &vb.points_m)?;
                        let x = ta.apply(p);
                        let nw = tb.rotation * vb.normals[j];
                        let r_geo = nw.dot(x - tb.apply(vb.points_m[j]));
                        // b's grey level at the point and its slope along the world axes.
                        let seen = grey_and_gradient(&images[b], &vb.calibration, to_b.apply(x));
                        Some(Match {
                            x,
                            n: nw,
                            r_geo,
                            grey: seen.map(|(gb, _)| (grey_a, gb)),
                            g: seen.map_or(DVec3::ZERO, |(_, d)| tb.rotation * d),
                        })
                    })
                    .collect();
                counts[e] = matches.len();
                if matches.len() < config.min_correspondences {
                    // Too little overlap at this stage's distance: the pair says nothing
                    // reliable this iteration (a camera left with no pair shows up as
                    // unconstrained, not moved).
                    continue;
                }
                // The pair's gain and offset: b's grey level against a's, least squares.
                let (mut sa, mut sb, mut saa, mut sab, mut m) = (0.0, 0.0, 0.0, 0.0, 0.0f64);
                for (ga, gb) in matches.iter().filter_map(|m| m.grey) {
                    sa += ga;
                    sb += gb;
                    saa += ga * ga;
                    sab += ga * gb;
                    m += 1.0;
                }
                let var = saa - sa * sa / m.max(1.0);
                let gain = if m > 2.0 && var > 1e-9 {
                    (sab - sa * sb / m) / var
                } else {
                    1.0
                };
                let offset = (sb - gain * sa) / m.max(1.0);
                all_photo.extend(
                    matches
                        .iter()
                        .filter_map(|mt| mt.grey)
                        .map(|(ga, gb)| (gb - gain * ga - offset).abs()),
                );
                per_pair.push((a, b, matches, gain, offset));
            }
            // The photometric noise, from the first iteration of the stage (median absolute
            // residual): the blur changes it from stage to stage.
            let sigma_p = *photo_sigma.get_or_insert_with(|| {
                let k = all_photo.len() / 2;
                if all_photo.is_empty() {
                    return 1.0;
                }
                all_photo.select_nth_unstable_by(k, f64::total_cmp);
                (1.4826 * all_photo[k]).max(1e-3)
            });
            // Each pair's normal equations, pairs in parallel.
            let sums: Vec<PairSums> = per_pair
                .par_iter()
                .map(|(_, _, matches, gain, offset)| {
                    matches.iter().fold(PairSums::default(), |mut acc, mt| {
                        acc.add(mt.x, mt.r_geo, mt.n, config.geometric_sigma_m, c2);
                        acc.sq_geo += mt.r_geo * mt.r_geo;
                        acc.abs_geo += mt.r_geo.abs();
                        acc.max_geo = acc.max_geo.max(mt.r_geo.abs());
                        acc.used += 1;
                        if let Some((ga, gb)) = mt.grey {
                            let r = gb - gain * ga - offset;
                            acc.add(mt.x, r, mt.g, sigma_p, c2);
                            acc.sq_photo += r * r;
                            acc.used_photo += 1;
                        }
                        acc
                    })
                })
                .collect();
            let mut h = vec![0.0; dim * dim];
            let mut g = vec![0.0; dim];
            let mut per_camera = vec![CameraResidual::default(); n];
            let mut total = PairSums::default();
            for ((a, b, ..), ps) in per_pair.iter().zip(&sums) {
                total = total.merge(ps);
                let blocks = [(slot[*a], 1.0), (slot[*b], -1.0)];
                for &(si, s) in &blocks {
                    let Some(si) = si else { continue };
                    for k in 0..6 {
                        g[6 * si + k] += s * ps.v[k];
                    }
                    for &(sj, t) in &blocks {
                        let Some(sj) = sj else { continue };
                        for k in 0..6 {
                            for l in 0..6 {
                                let m = if k <= l { ps.m[k][l] } else { ps.m[l][k] };
                                h[(6 * si + k) * dim + 6 * sj + l] += s * t * m;
                            }
                        }
                    }
                }
                for c in [*a, *b] {
                    let r = &mut per_camera[c];
                    r.pairs += ps.used;
                    r.mean_m += ps.abs_geo;
                    r.max_m = r.max_m.max(ps.max_geo);
                }
            }
            rms_geo = (total.sq_geo / total.used.max(1) as f64).sqrt();
            for r in &mut per_camera {
                r.mean_m /= r.pairs.max(1) as f64;
            }
            camera_residuals = per_camera;
            rms_photo = (total.sq_photo / total.used_photo.max(1) as f64).sqrt();
            // Directions the scene does not fix: found on the last stage's first iteration,
            // then held where they are.
            if si + 1 == config.stages.len() && unconstrained.is_empty() {
                unconstrained = weak_directions(&h, dim, &slot, config.unconstrained_ratio);
            }
            // Held by a stiffness far above anything the data gives.
            let big = 1e12 * (0..dim).map(|i| h[i * dim + i]).fold(0.0, f64::max);
            for u in &unconstrained {
                if let Some(s) = slot[u.camera] {
                    let v = [
                        u.rotation.x,
                        u.rotation.y,
                        u.rotation.z,
                        u.translation.x,
                        u.translation.y,
                        u.translation.z,
                    ];
                    for k in 0..6 {
                        for l in 0..6 {
                            h[(6 * s + k) * dim + 6 * s + l] += big * v[k] * v[l];
                        }
                    }
                }
            }
            let trace = (0..dim).map(|i| h[i * dim + i]).sum::<f64>() / dim.max(1) as f64;
            for i in 0..dim {
                h[i * dim + i] += 1e-9 * trace.max(1e-12);
            }
            let neg: Vec<f64> = g.iter().map(|v| -v).collect();
            let delta = cholesky_solve(&mut h, &neg, dim).ok_or(CalibError::Degenerate {
                reason: "the overlap does not constrain the poses",
            })?;
            apply_step(&mut poses, &slot, &delta);
            if delta.iter().fold(0.0f64, |m, v| m.max(v.abs())) < 1e-7 {
                status = Status::Converged;
                break;
            }
        }
    }
    Ok(ColouredSolution {
        poses,
        iterations,
        unconstrained,
        correspondences: counts,
        rms_geometric_m: rms_geo,
        camera_residuals,
        rms_photometric: rms_photo,
        status,
    })
}

/// The ordered pairs `(a, b)` of cameras whose clouds overlap under `poses`: at least
/// `min_fraction` of a's points (a sample of about 2000) have a point of b within
/// `max_distance_m`. Both `(a, b)` and `(b, a)` are listed when they overlap both ways.
pub fn overlapping_pairs(
    views: &[View],
    poses: &[Pose],
    max_distance_m: f64,
    min_fraction: f64,
) -> Vec<(usize, usize)> {
    let n = views.len().min(poses.len());
    let grids: Vec<Grid> = views[..n]
        .par_iter()
        .map(|v| Grid::new(&v.points_m, max_distance_m))
        .collect();
    let mut out = Vec::new();
    for a in 0..n {
        let step = views[a].points_m.len().div_ceil(2000).max(1);
        let sample: Vec<DVec3> = views[a].points_m.iter().step_by(step).copied().collect();
        for b in (0..n).filter(|&b| b != a) {
            let a_to_b = poses[b].inverse().compose(&poses[a]);
            let hits = sample
                .par_iter()
                .filter(|p| {
                    grids[b]
                        .nearest(a_to_b.apply(**p), &views[b].points_m)
                        .is_some()
                })
                .count();
            if !sample.is_empty() && hits as f64 >= min_fraction * sample.len() as f64 {
                out.push((a, b));
            }
        }
    }
    out
}

/// Per camera, the directions of its 6x6 information block (others held) below `ratio` of the
/// largest eigenvalue over all cameras.
fn weak_directions(
    h: &[f64],
    dim: usize,
    slot: &[Option<usize>],
    ratio: f64,
) -> Vec<Unconstrained> {
    let blocks: Vec<(usize, [f64; 6], [[f64; 6]; 6])> = slot
        .iter()
        .enumerate()
        .filter_map(|(camera, s)| {
            let s = (*s)?;
            let m: [[f64; 6]; 6] =
                std::array::from_fn(|k| std::array::from_fn(|l| h[(6 * s + k) * dim + 6 * s + l]));
            let (values, vectors) = sym_eigen(m);
            Some((camera, values, vectors))
        })
        .collect();
    let best = blocks
        .iter()
        .map(|(_, v, _)| v[0])
        .fold(0.0f64, f64::max)
        .max(1e-300);
    let mut out = Vec::new();
    for (camera, values, vectors) in blocks {
        for k in 0..6 {
            if values[k] < ratio * best {
                let v = vectors[k];
                out.push(Unconstrained {
                    camera,
                    rotation: DVec3::new(v[0], v[1], v[2]),
                    translation: DVec3::new(v[3], v[4], v[5]),
                    ratio: values[k].max(0.0) / best,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;
    use holorig_core::camera::{CameraCalibration, Intrinsics};

    const W: usize = 320;
    const H: usize = 240;

    fn device() -> DeviceCalibration {
        let k = Intrinsics::pinhole(W as u32, H as u32, 250.0, 250.0, 160.0, 120.0);
        DeviceCalibration {
            depth: CameraCalibration { intrinsics: k },
            color: CameraCalibration { intrinsics: k },
            depth_to_color: Pose::IDENTITY,
        }
    }

    /// A camera at `pose` (depth frame to world) filming the plane z = 0 (world), its grey
    /// level `texture(x, y)`: its points (a grid over the image), normals and image.
    fn view(pose: &Pose, texture: &dyn Fn(f64, f64) -> f64) -> View {
        let cal = device();
        let k = cal.color.intrinsics;
        let to_camera = pose.inverse();
        let (mut points_m, mut normals, mut grey) = (Vec::new(), Vec::new(), vec![0.0f32; W * H]);
        for v in 0..H {
            for u in 0..W {
                let Some(xy) = k.unproject([u as f64, v as f64]) else {
                    continue;
                };
                // The ray through the pixel, to the plane.
                let dir = pose.rotation * DVec3::new(xy[0], xy[1], 1.0);
                let t = -pose.translation_m.z / dir.z;
                let world = pose.translation_m + dir * t;
                grey[v * W + u] = texture(world.x, world.y) as f32;
                if u % 4 == 0 && v % 4 == 0 {
                    points_m.push(to_camera.apply(world));
                    normals.push(to_camera.rotation * DVec3::Z);
                }
            }
        }
        View {
            points_m,
            normals,
            width: W,
            height: H,
            grey,
            calibration: cal,
        }
    }

    fn looking_down(x: f64) -> Pose {
        // Camera z down onto the plane from 1 m, x along the world's x.
        Pose {
            rotation: DMat3::from_cols(DVec3::X, -DVec3::Y, -DVec3::Z),
            translation_m: DVec3::new(x, 0.0, 1.0),
        }
    }

    #[test]
    fn colour_pins_a_slide_along_a_plane_and_a_plain_plane_is_reported_not_moved() {
        let truth = [looking_down(0.0), looking_down(0.15)];
        let textured = |x: f64, y: f64| {
            128.0 + 60.0 * (x * 40.0).sin() * (y * 35.0).cos() + 30.0 * (x * 90.0 + y * 70.0).sin()
        };
        let views: Vec<View> = truth.iter().map(|p| view(p, &textured)).collect();
        // Camera 1 slid 1.5 cm along the plane and lifted 5 mm off it.
        let start = [
            truth[0],
            Pose {
                translation_m: truth[1].translation_m + DVec3::new(0.015, -0.01, 0.005),
                ..truth[1]
            },
        ];
        let pairs = [(0, 1), (1, 0)];
        let s = refine(&views, &start, &pairs, 0, &ColouredConfig::default()).expect("a solution");
        let off = (s.poses[1].translation_m - truth[1].translation_m).length();
        assert!(off < 5e-4, "textured: {:.2} mm off; {s:?}", off * 1e3);
        assert!(s.unconstrained.is_empty(), "{:?}", s.unconstrained);

        // The same on a plain grey plane: the slide cannot be seen, the lift can.
        let plain: Vec<View> = truth.iter().map(|p| view(p, &|_, _| 100.0)).collect();
        let s = refine(&plain, &start, &pairs, 0, &ColouredConfig::default()).expect("a solution");
        assert!(
            s.unconstrained.len() >= 3 && s.unconstrained.iter().all(|u| u.camera == 1),
            "{:?}",
            s.unconstrained
        );
        let moved = s.poses[1].translation_m - start[1].translation_m;
        let lift = s.poses[1].translation_m.z - truth[1].translation_m.z;
        assert!(lift.abs() < 5e-4, "the lift is left: {:.2} mm", lift * 1e3);
        assert!(
            moved.x.abs() < 1e-4 && moved.y.abs() < 1e-4,
            "moved along the plane by {moved:?}"
        );
        // Bad input is named.
        let mut bad = views.clone();
        bad[1].normals.pop();
        let e = refine(&bad, &start, &pairs, 0, &ColouredConfig::default()).expect_err("bad");
        assert!(e.to_string().contains("camera 1"), "{e}");
    }
}
