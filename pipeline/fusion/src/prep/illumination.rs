//! Illumination compensation across cameras: each camera's colours get a per-channel gain and
//! offset, `corrected = gain * colour + offset` (8-bit levels), chosen so that the same surface
//! seen by two cameras takes the same colour. Correspondences come from a voxel hash over the
//! cameras' world points (a voxel holding points of two cameras gives a pair of mean colours);
//! the gains are the linear least-squares solution, Huber-reweighted against mismatched pairs
//! (texture edges inside a voxel), with a light prior towards gain 1 and offset 0 and one
//! gauge (a reference camera fixed, or mean gain 1 and mean offset 0).

use super::Pixels;
use super::colour::ColourSource;
use crate::frame::{CameraFrame, Status};
use crate::unproject::CameraModel;

/// A camera's colour correction: `corrected = gain * colour + offset` per channel (r, g, b),
/// offset in 8-bit levels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorGain {
    /// Gain per channel (dimensionless).
    pub gain: [f32; 3],
    /// Offset per channel, 8-bit levels.
    pub offset: [f32; 3],
}

impl Default for ColorGain {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl ColorGain {
    /// No correction.
    pub const IDENTITY: Self = Self {
        gain: [1.0; 3],
        offset: [0.0; 3],
    };

    /// The corrected colour, rounded and clamped to [0, 255].
    #[inline]
    pub fn correct(&self, c: [u8; 3]) -> [u8; 3] {
        [0, 1, 2].map(|k| (c[k] as f32 * self.gain[k] + self.offset[k]).clamp(0.0, 255.0) as u8)
    }

    /// The corrected colour in levels, unrounded.
    #[inline]
    pub fn correct_f32(&self, c: [f32; 3]) -> [f32; 3] {
        [0, 1, 2].map(|k| c[k] * self.gain[k] + self.offset[k])
    }
}

/// The same surface seen by two cameras: their mean colours there, 8-bit levels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    /// First camera.
    pub cam_a: u16,
    /// Its colour (r, g, b), levels.
    pub rgb_a: [f32; 3],
    /// Second camera.
    pub cam_b: u16,
    /// Its colour, levels.
    pub rgb_b: [f32; 3],
}

/// How the gains are pinned down: the data fix them only up to one common affine map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gauge {
    /// This camera keeps gain 1, offset 0.
    Reference(usize),
    /// The cameras' mean gain is 1 and mean offset 0.
    Mean,
}

/// Correspondence search and solver parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct IlluminationConfig {
    /// Voxel edge of the correspondence hash, metres. Default 0.01.
    pub voxel_m: f32,
    /// Use every n-th pixel in each direction. Default 2.
    pub pixel_stride: usize,
    /// Pairs whose colour has a channel at or below this on either side are dropped (crushed
    /// blacks), levels. Default 8.
    pub min_level: f32,
    /// ... or at or above this (clipped highlights break the linear model), levels.
    /// Default 247.
    pub max_level: f32,
    /// The gauge. Default `Reference(0)`.
    pub gauge: Gauge,
    /// Weight of the prior gain = 1 per camera and channel, levels^2 per unit gain^2.
    /// Default 1000 (a few pairs' worth: it only decides cameras without correspondences).
    pub gain_prior: f64,
    /// Weight of the prior offset = 0 per camera and channel (dimensionless: levels^2 per
    /// level^2 of offset). Default 1.
    pub offset_prior: f64,
    /// Huber threshold of the reweighting, levels. Default 6.
    pub huber_levels: f64,
    /// Least-squares solves (the first unweighted, then reweighted). Default 4.
    pub iterations: usize,
}

impl Default for IlluminationConfig {
    fn default() -> Self {
        Self {
            voxel_m: 0.01,
            pixel_stride: 2,
            min_level: 8.0,
            max_level: 247.0,
            gauge: Gauge::Reference(0),
            gain_prior: 1000.0,
            offset_prior: 1.0,
            huber_levels: 6.0,
            iterations: 4,
        }
    }
}

/// One camera's preprocessed frame, as the correspondence search needs it.
#[derive(Clone, Copy, Debug)]
pub struct CameraView<'a> {
    /// The camera's model (its pose).
    pub model: &'a CameraModel,
    /// The preprocessed frame (kept points and their colours).
    pub frame: &'a CameraFrame,
    /// Where each pixel's colour came from; only [`ColourSource::Sampled`] pixels are used
    /// when given (filled and grey colours are not this camera's observation).
    pub sources: Option<&'a [ColourSource]>,
}

/// A [`CameraView`] of `frame`.
pub fn camera_view<'a>(
    model: &'a CameraModel,
    frame: &'a CameraFrame,
    sources: Option<&'a [ColourSource]>,
) -> CameraView<'a> {
    CameraView {
        model,
        frame,
        sources,
    }
}

/// Finds correspondences through a voxel hash; its buffers are reused.
#[derive(Clone, Debug, Default)]
pub struct CorrespondenceFinder {
    entries: Vec<(u64, u16, [u8; 3])>,
    group: Vec<(u16, [f32; 3], u32)>,
}

/// Voxel coordinates are offset by this so negative world positions get non-negative keys.
const KEY_BIAS: i64 = 1 << 20;
const KEY_MASK: i64 = (1 << 21) - 1;

impl CorrespondenceFinder {
    /// Replace `out` with the correspondences between `views` (camera index = the frame's
    /// `camera`): for every voxel that holds sampled points of two or more cameras, one pair
    /// per two cameras, with each camera's mean colour in the voxel.
    pub fn collect<'a>(
        &mut self,
        views: impl IntoIterator<Item = CameraView<'a>>,
        cfg: &IlluminationConfig,
        out: &mut Vec<Correspondence>,
    ) {
        out.clear();
        self.entries.clear();
        let inv = 1.0 / cfg.voxel_m.max(1e-4);
        let stride = cfg.pixel_stride.max(1);
        for view in views {
            let f = view.frame;
            if f.len() != f.width * f.height {
                continue;
            }
            let cam = f.camera as u16;
            for v in (0..f.height).step_by(stride) {
                for u in (0..f.width).step_by(stride) {
                    let i = v * f.width + u;
                    let sampled = view
                        .sources
                        .is_none_or(|s| s.get(i) == Some(&ColourSource::Sampled));
                    if f.status[i] != Status::Kept || !sampled {
                        continue;
                    }
                    let q = (view.model.to_world(f.points[i]) * inv).floor();
                    let key = [q.x, q.y, q.z]
                        .map(|c| (c as i64 + KEY_BIAS) & KEY_MASK)
                        .into_iter()
                        .fold(0u64, |k, c| (k << 21) | c as u64);
                    self.entries.push((key, cam, f.colors[i]));
                }
            }
        }
        self.entries.sort_unstable_by_key(|e| (e.0, e.1));
        let mut start = 0;
        while start < self.entries.len() {
            let key = self.entries[start].0;
            let mut end = start;
            self.group.clear();
            while end < self.entries.len() && self.entries[end].0 == key {
                let (_, cam, c) = self.entries[end];
                match self.group.last_mut() {
                    Some(g) if g.0 == cam => {
                        for (sum, x) in g.1.iter_mut().zip(c) {
                            *sum += x as f32;
                        }
                        g.2 += 1;
                    }
                    _ => self.group.push((cam, c.map(|x| x as f32), 1)),
                }
                end += 1;
            }
            start = end;
            for g in self.group.iter_mut() {
                g.1 = g.1.map(|x| x / g.2 as f32);
            }
            let usable = |c: &[f32; 3]| c.iter().all(|&x| x > cfg.min_level && x < cfg.max_level);
            for a in 0..self.group.len() {
                for b in a + 1..self.group.len() {
                    let (ga, gb) = (self.group[a], self.group[b]);
                    if usable(&ga.1) && usable(&gb.1) {
                        out.push(Correspondence {
                            cam_a: ga.0,
                            rgb_a: ga.1,
                            cam_b: gb.0,
                            rgb_b: gb.1,
                        });
                    }
                }
            }
        }
    }
}

/// Mean absolute colour difference over the correspondences (levels, averaged over the
/// channels), after applying `gains` when given: the seam between cameras.
pub fn seam_levels(correspondences: &[Correspondence], gains: Option<&[ColorGain]>) -> f32 {
    if correspondences.is_empty() {
        return 0.0;
    }
    let corrected = |cam: u16, c: [f32; 3]| match gains.and_then(|g| g.get(cam as usize)) {
        Some(g) => g.correct_f32(c),
        None => c,
    };
    let sum: f64 = correspondences
        .iter()
        .map(|p| {
            let (a, b) = (corrected(p.cam_a, p.rgb_a), corrected(p.cam_b, p.rgb_b));
            (0..3).map(|k| (a[k] - b[k]).abs() as f64).sum::<f64>() / 3.0
        })
        .sum();
    (sum / correspondences.len() as f64) as f32
}

/// Solve the gains of `cameras` cameras from `correspondences` (pairs naming a camera
/// `>= cameras` are ignored). Never returns NaN: a singular system gives identity gains.
pub fn solve(
    correspondences: &[Correspondence],
    cameras: usize,
    cfg: &IlluminationConfig,
) -> Vec<ColorGain> {
    let mut gains = Vec::new();
    GainSolver::default().solve(correspondences, cameras, cfg, &mut gains);
    gains
}

/// [`solve`] with its buffers kept from call to call (the fusion solves every few seconds and
/// allocates nothing in its steady state).
#[derive(Clone, Debug, Default)]
pub struct GainSolver {
    a: Vec<f64>,
    b: Vec<f64>,
    x: Vec<f64>,
}

impl GainSolver {
    /// Solve into `gains` (resized to `cameras`); see [`solve`].
    pub fn solve(
        &mut self,
        correspondences: &[Correspondence],
        cameras: usize,
        cfg: &IlluminationConfig,
        gains: &mut Vec<ColorGain>,
    ) {
        gains.clear();
        gains.resize(cameras, ColorGain::IDENTITY);
        if cameras == 0 {
            return;
        }
        solve_with(self, correspondences, cameras, cfg, gains);
    }
}

fn solve_with(
    scratch: &mut GainSolver,
    correspondences: &[Correspondence],
    cameras: usize,
    cfg: &IlluminationConfig,
    gains: &mut [ColorGain],
) {
    let reference = match cfg.gauge {
        Gauge::Reference(r) if r < cameras => r,
        _ => 0,
    };
    let m = 2 * cameras;
    let GainSolver { a, b, x } = scratch;
    a.clear();
    a.resize(m * m, 0.0);
    b.clear();
    b.resize(m, 0.0);
    for ch in 0..3 {
        x.clear();
        x.extend((0..m).map(|j| if j < cameras { 1.0 } else { 0.0 }));
        for iter in 0..cfg.iterations.max(1) {
            a.fill(0.0);
            b.fill(0.0);
            for p in correspondences {
                let (ca, cb) = (p.cam_a as usize, p.cam_b as usize);
                if ca >= cameras || cb >= cameras || ca == cb {
                    continue;
                }
                let (va, vb) = (p.rgb_a[ch] as f64, p.rgb_b[ch] as f64);
                let idx = [ca, cameras + ca, cb, cameras + cb];
                let row = [va, 1.0, -vb, -1.0];
                let r: f64 = (0..4).map(|k| row[k] * x[idx[k]]).sum();
                // Huber weight from the previous solution's residual.
                let w = if iter == 0 || r.abs() <= cfg.huber_levels {
                    1.0
                } else {
                    cfg.huber_levels / r.abs()
                };
                for i in 0..4 {
                    for j in 0..4 {
                        a[idx[i] * m + idx[j]] += w * row[i] * row[j];
                    }
                }
            }
            for k in 0..cameras {
                a[k * m + k] += cfg.gain_prior;
                b[k] += cfg.gain_prior;
                a[(cameras + k) * m + cameras + k] += cfg.offset_prior;
            }
            // Gauge: the reference's gain 1 and offset 0 become constants.
            for (j, value) in [(reference, 1.0), (cameras + reference, 0.0)] {
                for i in 0..m {
                    b[i] -= a[i * m + j] * value;
                    a[i * m + j] = 0.0;
                    a[j * m + i] = 0.0;
                }
                a[j * m + j] = 1.0;
                b[j] = value;
            }
            match solve_dense(a, b, m) {
                Some(()) if b.iter().all(|v| v.is_finite()) => x.copy_from_slice(b),
                _ => break,
            }
        }
        for (k, g) in gains.iter_mut().enumerate() {
            g.gain[ch] = x[k] as f32;
            g.offset[ch] = x[cameras + k] as f32;
        }
    }
    if cfg.gauge == Gauge::Mean {
        // Any common affine map keeps the cameras consistent: pick the one with mean gain 1
        // and mean offset 0.
        for ch in 0..3 {
            let mg = gains.iter().map(|g| g.gain[ch]).sum::<f32>() / cameras as f32;
            let alpha = if mg > 1e-3 { 1.0 / mg } else { 1.0 };
            let mo = gains.iter().map(|g| g.offset[ch]).sum::<f32>() / cameras as f32;
            for g in gains.iter_mut() {
                g.gain[ch] *= alpha;
                g.offset[ch] = alpha * (g.offset[ch] - mo);
            }
        }
    }
    if gains
        .iter()
        .any(|g| !g.gain.iter().chain(&g.offset).all(|v| v.is_finite()))
    {
        gains.fill(ColorGain::IDENTITY);
    }
}

/// Gaussian elimination with partial pivoting of the `m` x `m` row-major `a`; the solution
/// replaces `b`. `None` when singular.
fn solve_dense(a: &mut [f64], b: &mut [f64], m: usize) -> Option<()> {
    for col in 0..m {
        let piv =
            (col..m).max_by(|&i, &j| a[i * m + col].abs().total_cmp(&a[j * m + col].abs()))?;
        let p = a[piv * m + col].abs();
        if p.is_nan() || p <= 1e-12 {
            return None;
        }
        if piv != col {
            for k in 0..m {
                a.swap(piv * m + k, col * m + k);
            }
            b.swap(piv, col);
        }
        let d = a[col * m + col];
        for row in col + 1..m {
            let f = a[row * m + col] / d;
            if f == 0.0 {
                continue;
            }
            for k in col..m {
                a[row * m + k] -= f * a[col * m + k];
            }
            b[row] -= f * b[col];
        }
    }
    for col in (0..m).rev() {
        let s: f64 = (col + 1..m).map(|k| a[col * m + k] * b[k]).sum();
        b[col] = (b[col] - s) / a[col * m + col];
    }
    Some(())
}

/// Correct the colours of the kept points among `pixels` of `frame` with `gain` (the
/// preprocessor's list of candidates holds every kept pixel, and spares a pass over the
/// whole grid).
pub fn apply(gain: &ColorGain, frame: &mut CameraFrame, pixels: Pixels) {
    // A table per channel: 768 multiplies instead of three per point.
    let lut: [[u8; 256]; 3] = [0, 1, 2].map(|k| {
        let mut t = [0u8; 256];
        for (v, o) in t.iter_mut().enumerate() {
            *o = (v as f32 * gain.gain[k] + gain.offset[k] + 0.5).clamp(0.0, 255.0) as u8;
        }
        t
    });
    let n = frame.colors.len().min(frame.status.len());
    let (colors, status) = (&mut frame.colors, &frame.status);
    pixels.each(n, |i| {
        if status[i] == Status::Kept {
            let c = &mut colors[i];
            *c = [
                lut[0][c[0] as usize],
                lut[1][c[1] as usize],
                lut[2][c[2] as usize],
            ];
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::rng::Rng;

    #[test]
    fn recovers_known_gains_against_the_reference() {
        let truth = [
            ColorGain::IDENTITY,
            ColorGain {
                gain: [1.1, 0.95, 0.9],
                offset: [3.0, -2.0, 1.0],
            },
            ColorGain {
                gain: [0.88, 1.05, 1.12],
                offset: [-4.0, 0.0, 2.0],
            },
        ];
        // Observed = truth^-1 applied to the common colour, so the solution is `truth`.
        let observe = |cam: usize, c: [f32; 3]| {
            let g = truth[cam];
            [0, 1, 2].map(|k| (c[k] - g.offset[k]) / g.gain[k])
        };
        let mut rng = Rng::new(4);
        let mut corr = Vec::new();
        for i in 0..600 {
            let c = [(); 3].map(|_| rng.range(30.0, 220.0) as f32);
            let (a, b) = [(0, 1), (1, 2), (0, 2)][i % 3];
            let mut rgb_b = observe(b, c);
            if i % 50 == 0 {
                rgb_b[0] += 80.0; // a mismatched pair
            }
            corr.push(Correspondence {
                cam_a: a as u16,
                rgb_a: observe(a, c),
                cam_b: b as u16,
                rgb_b,
            });
        }
        let before = seam_levels(&corr, None);
        let gains = solve(&corr, 3, &IlluminationConfig::default());
        let after = seam_levels(&corr, Some(&gains));
        assert!(before > 8.0 && after < 1.0, "seam {before} -> {after}");
        for (g, t) in gains.iter().zip(&truth) {
            for k in 0..3 {
                assert!((g.gain[k] - t.gain[k]).abs() < 0.01, "{g:?} vs {t:?}");
                assert!((g.offset[k] - t.offset[k]).abs() < 1.0, "{g:?} vs {t:?}");
            }
        }
        let mean = solve(
            &corr,
            3,
            &IlluminationConfig {
                gauge: Gauge::Mean,
                ..Default::default()
            },
        );
        let mg: f32 = mean.iter().map(|g| g.gain[1]).sum::<f32>() / 3.0;
        assert!((mg - 1.0).abs() < 1e-5);
        assert!(seam_levels(&corr, Some(&mean)) < 1.0);
        // Nothing to go on: identity, no NaN.
        assert_eq!(
            solve(&[], 2, &Default::default()),
            vec![ColorGain::IDENTITY; 2]
        );
    }
}
