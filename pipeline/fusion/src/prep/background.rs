//! Background subtraction against a per-pixel model learned from frames of the empty scene,
//! and the world-space box of interest.

use crate::frame::{CameraFrame, Status};
use crate::unproject::{CameraModel, SATURATED_MM};
use glam::Vec3;
use holorig_core::capture::DepthImage;

/// How background pixels are recognised (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct BackgroundConfig {
    /// Apply the model when the preprocessor has one. Default true.
    pub enabled: bool,
    /// Fixed part of the tolerance, metres. Default 0.015.
    pub tolerance_m: f32,
    /// Part of the tolerance that grows with the background depth b: this * b^2 metres (b in
    /// metres), because time-of-flight noise grows about quadratically with distance.
    /// Default 0.004 (16 mm more at 2 m).
    pub tolerance_per_m2: f32,
    /// Multiple of the pixel's learned spread added to the tolerance. Default 3.
    pub spread_factor: f32,
    /// The learned spread counts for at most this much, metres (pixels on the background's
    /// own depth edges are bimodal and would otherwise swallow anything in front). Default 0.03.
    pub spread_max_m: f32,
    /// Learning: a pixel needs at least this many valid samples among the empty-scene frames
    /// to have a background. Default 1.
    pub min_samples: usize,
}

impl Default for BackgroundConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            tolerance_m: 0.015,
            tolerance_per_m2: 0.004,
            spread_factor: 3.0,
            spread_max_m: 0.03,
            min_samples: 1,
        }
    }
}

/// Why a background model could not be learned.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BackgroundError {
    /// No frame was given.
    #[error("no empty-scene frame to learn a background from")]
    NoFrames,
    /// The frames do not all have the same size (or a frame's data does not match its size).
    #[error("empty-scene frame {index} is {width}x{height}, unlike the first frame")]
    SizeMismatch {
        /// Index of the offending frame.
        index: usize,
        /// Its width, pixels.
        width: u32,
        /// Its height, pixels.
        height: u32,
    },
}

/// Per-pixel background of one camera: the median depth of the empty scene and its spread.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BackgroundModel {
    /// Grid width, pixels.
    pub width: usize,
    /// Grid height, pixels.
    pub height: usize,
    /// Median background depth along the optical axis, metres; 0 where the pixel has no
    /// background (never validly measured in the empty scene).
    pub depth_m: Vec<f32>,
    /// Robust spread of the background depth (1.4826 x median absolute deviation), metres.
    pub spread_m: Vec<f32>,
    /// Per pixel, the depth at and beyond which a pixel is background, millimetres (`u16::MAX`
    /// where there is no background): the test then reads the raw depth image, a fifth of the
    /// memory of the points.
    limit_mm: Vec<u16>,
    /// The tolerances `limit_mm` was computed with.
    config: BackgroundConfig,
}

impl BackgroundModel {
    /// Learn from depth images of the empty scene (not a hot path: allocates).
    pub fn learn<'a>(
        frames: impl IntoIterator<Item = &'a DepthImage>,
        cfg: &BackgroundConfig,
    ) -> Result<Self, BackgroundError> {
        let frames: Vec<&DepthImage> = frames.into_iter().collect();
        let first = frames.first().ok_or(BackgroundError::NoFrames)?;
        let (w, h) = (first.width, first.height);
        let n = w as usize * h as usize;
        for (index, f) in frames.iter().enumerate() {
            if f.width != w || f.height != h || f.data_mm.len() != n {
                return Err(BackgroundError::SizeMismatch {
                    index,
                    width: f.width,
                    height: f.height,
                });
            }
        }
        let mut depth_m = vec![0.0; n];
        let mut spread_m = vec![0.0; n];
        let mut samples: Vec<u16> = Vec::with_capacity(frames.len());
        let mut dev: Vec<u16> = Vec::with_capacity(frames.len());
        for i in 0..n {
            samples.clear();
            samples.extend(
                frames
                    .iter()
                    .map(|f| f.data_mm[i])
                    .filter(|&d| d != 0 && d != SATURATED_MM),
            );
            if samples.is_empty() || samples.len() < cfg.min_samples {
                continue;
            }
            samples.sort_unstable();
            let med = samples[samples.len() / 2];
            dev.clear();
            dev.extend(samples.iter().map(|&d| d.abs_diff(med)));
            dev.sort_unstable();
            depth_m[i] = med as f32 * 1e-3;
            spread_m[i] = 1.4826 * dev[dev.len() / 2] as f32 * 1e-3;
        }
        let mut model = Self {
            width: w as usize,
            height: h as usize,
            depth_m,
            spread_m,
            limit_mm: Vec::new(),
            config: cfg.clone(),
        };
        model.retune(cfg);
        Ok(model)
    }

    /// The tolerances in use.
    pub fn config(&self) -> &BackgroundConfig {
        &self.config
    }

    /// Recompute the per-pixel limits for new tolerances: a pixel of depth b and spread s is
    /// background at depths from b - (`tolerance_m` + `tolerance_per_m2` * b^2 +
    /// `spread_factor` * min(s, `spread_max_m`)) on.
    pub fn retune(&mut self, cfg: &BackgroundConfig) {
        self.config = cfg.clone();
        self.limit_mm.clear();
        self.limit_mm
            .extend(self.depth_m.iter().zip(&self.spread_m).map(|(&b, &sp)| {
                if b <= 0.0 {
                    return u16::MAX;
                }
                let tol = cfg.tolerance_m
                    + cfg.tolerance_per_m2 * b * b
                    + cfg.spread_factor * sp.min(cfg.spread_max_m);
                ((b - tol) * 1000.0).ceil().clamp(1.0, u16::MAX as f32) as u16
            }));
    }

    /// Per-pixel limits, millimetres: a pixel is background at depths from its limit on
    /// (`u16::MAX` where no background is known); for
    /// [`crate::unproject::unproject_with_background`].
    pub fn limits_mm(&self) -> &[u16] {
        &self.limit_mm
    }

    /// Pixels that have a background.
    pub fn known_pixels(&self) -> usize {
        self.depth_m.iter().filter(|&&d| d > 0.0).count()
    }

    /// Mark [`Status::Background`] every kept pixel of `frame` whose depth in `depth` (the
    /// image `frame` was unprojected from) is at or behind its limit (see [`Self::retune`]).
    /// A frame or image of another size is left alone. Returns the pixels marked.
    pub fn apply(&self, depth: &DepthImage, frame: &mut CameraFrame) -> usize {
        let n = self.width * self.height;
        if frame.width != self.width
            || frame.height != self.height
            || frame.len() != n
            || depth.data_mm.len() != n
            || self.limit_mm.len() != n
        {
            return 0;
        }
        let mut marked = 0;
        for ((s, &d), &limit) in frame
            .status
            .iter_mut()
            .zip(&depth.data_mm)
            .zip(&self.limit_mm)
        {
            if *s == Status::Kept && d >= limit {
                *s = Status::Background;
                marked += 1;
            }
        }
        marked
    }
}

/// An axis-aligned box in the world frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldBox {
    /// Minimum corner, metres.
    pub min_m: Vec3,
    /// Maximum corner, metres.
    pub max_m: Vec3,
}

impl WorldBox {
    /// The box between corners given in f64 metres (as a rig file holds them).
    pub fn from_corners_m(min_m: [f64; 3], max_m: [f64; 3]) -> Self {
        let v = |a: [f64; 3]| Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32);
        Self {
            min_m: v(min_m),
            max_m: v(max_m),
        }
    }

    /// Mark [`Status::OutsideBox`] every kept pixel whose world point lies outside the box.
    /// Returns the pixels marked.
    pub fn apply(&self, model: &CameraModel, frame: &mut CameraFrame) -> usize {
        let mut n = 0;
        for (p, s) in frame.points.iter().zip(frame.status.iter_mut()) {
            if *s == Status::Kept && !self.contains(model.to_world(*p)) {
                *s = Status::OutsideBox;
                n += 1;
            }
        }
        n
    }

    /// [`Self::apply`] to the pixels listed in `kept` (row-major indices of kept pixels), which
    /// keeps only those still kept after it. Returns the pixels marked.
    pub fn apply_to_list(
        &self,
        model: &CameraModel,
        frame: &mut CameraFrame,
        kept: &mut Vec<u32>,
    ) -> usize {
        let before = kept.len();
        kept.retain(|&i| {
            let i = i as usize;
            let Some(p) = frame.points.get(i) else {
                return false;
            };
            let inside = self.contains(model.to_world(*p));
            if !inside {
                frame.status[i] = Status::OutsideBox;
            }
            inside
        });
        before - kept.len()
    }

    /// True when world point `p` (metres) lies in the box (NaN never does).
    #[inline]
    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min_m).all() && p.cmple(self.max_m).all()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn depth(values: &[u16]) -> DepthImage {
        DepthImage {
            width: values.len() as u32,
            height: 1,
            data_mm: values.to_vec(),
        }
    }

    #[test]
    fn median_and_spread_ignore_invalid_samples() {
        let frames = [
            depth(&[1000, 0, 2000, SATURATED_MM]),
            depth(&[1002, 0, 0, SATURATED_MM]),
            depth(&[1900, 0, 2004, SATURATED_MM]),
        ];
        let m = BackgroundModel::learn(&frames, &BackgroundConfig::default()).expect("learns");
        assert!((m.depth_m[0] - 1.002).abs() < 1e-6, "median rejects 1.9 m");
        assert!(m.spread_m[0] < 0.004);
        assert_eq!(m.depth_m[1], 0.0, "never valid: no background");
        assert!(m.depth_m[2] > 1.99);
        assert_eq!(m.depth_m[3], 0.0, "saturated is no measurement");
        assert_eq!(m.known_pixels(), 2);
        assert_eq!(
            BackgroundModel::learn(&[], &BackgroundConfig::default()),
            Err(BackgroundError::NoFrames)
        );
        let bad = [depth(&[1, 2]), depth(&[1, 2, 3])];
        assert!(matches!(
            BackgroundModel::learn(&bad, &BackgroundConfig::default()),
            Err(BackgroundError::SizeMismatch { index: 1, .. })
        ));
    }

    #[test]
    fn only_pixels_in_front_of_the_background_stay() {
        let mut m = BackgroundModel::learn(&[depth(&[2000, 2000, 2000, 0])], &Default::default())
            .expect("learns");
        let mut f = CameraFrame::default();
        f.reset(0, 4, 1);
        let live = depth(&[1990, 1500, 2100, 1000]);
        for (i, &d) in live.data_mm.iter().enumerate() {
            f.points[i] = Vec3::new(0.0, 0.0, d as f32 * 1e-3);
            f.status[i] = Status::Kept;
        }
        assert_eq!(m.apply(&live, &mut f), 2);
        assert_eq!(
            f.status,
            vec![
                Status::Background,
                Status::Kept,
                Status::Background,
                Status::Kept
            ]
        );
        // A wider tolerance takes the 1.5 m pixel too.
        m.retune(&BackgroundConfig {
            tolerance_m: 0.6,
            ..Default::default()
        });
        f.status[1] = Status::Kept;
        assert_eq!(m.apply(&live, &mut f), 1);
        assert_eq!(f.status[1], Status::Background);
    }
}
