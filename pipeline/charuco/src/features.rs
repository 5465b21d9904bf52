//! Markerless correspondences: ORB features matched between two colour images (OpenCV,
//! brute-force Hamming matching with Lowe's ratio test), lifted to 3D through each device's depth:
//! putative 3D-3D pairs for a robust (RANSAC) pose start. Wrong pairs are expected among them.

use crate::cv::{self, CvError};
use crate::image::GreyImage;
use crate::lift::{DepthLifter, LiftFrame};
use glam::DVec3;
use opencv::core::{self, KeyPoint, Mat, Vector};
use opencv::features2d::{BFMatcher, ORB, ORB_ScoreType};
use opencv::prelude::*;

/// A match between two images: pixel in the first, pixel in the second, Hamming distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureMatch {
    /// Pixel in the first image.
    pub a: [f64; 2],
    /// Pixel in the second image.
    pub b: [f64; 2],
    /// Hamming distance of the descriptors, bits (of 256).
    pub distance: f32,
}

/// ORB settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbConfig {
    /// Features kept per image.
    pub features: i32,
    /// Matches with a larger descriptor distance are dropped, bits.
    pub max_distance: f32,
    /// Matches whose distance exceeds this fraction of the second-best's are dropped.
    pub max_ratio: f32,
    /// Keep a match only when it is also the best match back from the second image (mutual
    /// nearest neighbours): removes most one-sided matches into repeated texture.
    pub cross_check: bool,
    /// FAST corner threshold, grey levels: lower finds corners in softer texture.
    pub fast_threshold: i32,
}

impl Default for OrbConfig {
    fn default() -> Self {
        Self {
            features: 3000,
            max_distance: 50.0,
            max_ratio: 0.75,
            cross_check: true,
            fast_threshold: 20,
        }
    }
}

fn orb_features(
    img: &GreyImage,
    features: i32,
    fast_threshold: i32,
) -> Result<(Vector<KeyPoint>, Mat), CvError> {
    let mut orb = ORB::create(
        features,
        1.2,
        8,
        31,
        0,
        2,
        ORB_ScoreType::HARRIS_SCORE,
        31,
        fast_threshold,
    )?;
    let mut kp = Vector::<KeyPoint>::new();
    let mut desc = Mat::default();
    orb.detect_and_compute(
        &cv::grey_mat(img)?,
        &core::no_array(),
        &mut kp,
        &mut desc,
        false,
    )?;
    Ok((kp, desc))
}

/// One image's ORB features, detected once so that the image can be matched against any
/// number of others.
pub struct Features {
    /// Keypoint pixels (OpenCV's keypoints are not shareable between threads).
    pixels: Vec<[f64; 2]>,
    descriptors: Mat,
    /// Each keypoint lifted to 3D in its device's depth-camera frame (metres); `None` where
    /// the depth has no valid sample. Empty when detected without a view.
    pub points_m: Vec<Option<DVec3>>,
}

impl Features {
    /// Detect the ORB features of `img`.
    pub fn detect(img: &GreyImage, config: &OrbConfig) -> Result<Self, CvError> {
        let (keypoints, descriptors) = orb_features(img, config.features, config.fast_threshold)?;
        Ok(Self {
            pixels: keypoints.iter().map(|k| pixel(&k)).collect(),
            descriptors,
            points_m: Vec::new(),
        })
    }

    /// Detect the ORB features of `view`'s image and lift each through its depth; the
    /// features without depth are dropped (they could give no 3D pair, and matching costs
    /// the product of both sides' counts).
    pub fn of_view(view: &View<'_>, config: &OrbConfig) -> Result<Self, CvError> {
        let f = Self::detect(view.image, config)?;
        let mut pixels = Vec::new();
        let mut points_m = Vec::new();
        let mut rows: Vec<&[u8]> = Vec::new();
        for (i, &p) in f.pixels.iter().enumerate() {
            let Some(point) = view.lifter.lift_pixel(view.depth, p) else {
                continue;
            };
            let Ok(row) = i32::try_from(i) else {
                break;
            };
            rows.push(f.descriptors.at_row::<u8>(row)?);
            pixels.push(p);
            points_m.push(Some(point));
        }
        let descriptors = if rows.is_empty() {
            Mat::default()
        } else {
            Mat::from_slice_2d(&rows)?
        };
        Ok(Self {
            pixels,
            descriptors,
            points_m,
        })
    }

    /// Features detected.
    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    /// Whether none were detected.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }
}

fn pixel(k: &KeyPoint) -> [f64; 2] {
    [k.pt().x as f64, k.pt().y as f64]
}

/// Matches `(index in a, index in b, distance)` between two feature sets, best first.
fn match_features(
    a: &Features,
    b: &Features,
    config: &OrbConfig,
) -> Result<Vec<(usize, usize, f32)>, CvError> {
    if a.is_empty() || b.is_empty() {
        return Ok(Vec::new());
    }
    let (da, db) = (&a.descriptors, &b.descriptors);
    let matcher = BFMatcher::new(core::NORM_HAMMING, false)?;
    let mut knn = Vector::<Vector<core::DMatch>>::new();
    matcher.knn_train_match(da, db, &mut knn, 2, &core::no_array(), false)?;
    // Best match of each feature of b back in a (only when cross-checking).
    let mut back: Vec<i32> = Vec::new();
    if config.cross_check {
        let mut best = Vector::<Vector<core::DMatch>>::new();
        matcher.knn_train_match(db, da, &mut best, 1, &core::no_array(), false)?;
        back = best
            .iter()
            .map(|v| v.get(0).map_or(-1, |m| m.train_idx))
            .collect();
    }
    let mut out = Vec::new();
    for pair in knn.iter() {
        let Ok(m) = pair.get(0) else {
            continue;
        };
        // Lowe's ratio test: a printed pattern and a striped room repeat themselves, and a
        // feature whose second-best match is nearly as good is as likely wrong as right.
        let ambiguous = pair
            .get(1)
            .is_ok_and(|second| m.distance > config.max_ratio * second.distance);
        let one_sided =
            config.cross_check && back.get(m.train_idx as usize).copied() != Some(m.query_idx);
        let (Ok(ia), Ok(ib)) = (usize::try_from(m.query_idx), usize::try_from(m.train_idx)) else {
            continue;
        };
        if m.distance > config.max_distance || ambiguous || one_sided {
            continue;
        }
        if ia < a.len() && ib < b.len() {
            out.push((ia, ib, m.distance));
        }
    }
    out.sort_by(|x, y| x.2.total_cmp(&y.2));
    Ok(out)
}

/// ORB matches between images `a` and `b`, best first.
pub fn orb_matches(
    a: &GreyImage,
    b: &GreyImage,
    config: &OrbConfig,
) -> Result<Vec<FeatureMatch>, CvError> {
    let (fa, fb) = (Features::detect(a, config)?, Features::detect(b, config)?);
    let mut out = Vec::new();
    for (ia, ib, distance) in match_features(&fa, &fb, config)? {
        let (Some(&a), Some(&b)) = (fa.pixels.get(ia), fb.pixels.get(ib)) else {
            continue;
        };
        out.push(FeatureMatch { a, b, distance });
    }
    Ok(out)
}

/// One device's view for matching: its colour image (grey), its prepared depth, its lifter.
pub struct View<'a> {
    /// The colour image as grey.
    pub image: &'a GreyImage,
    /// The depth image, prepared by `lifter`.
    pub depth: &'a LiftFrame,
    /// The device's lifter.
    pub lifter: &'a DepthLifter,
}

/// Putative 3D-3D pairs (each in its own device's depth-camera frame, metres) from ORB matches
/// between two views; matches that cannot be lifted on both sides are dropped.
pub fn matched_points(
    a: &View<'_>,
    b: &View<'_>,
    config: &OrbConfig,
) -> Result<Vec<(DVec3, DVec3)>, CvError> {
    matched_features(
        &Features::of_view(a, config)?,
        &Features::of_view(b, config)?,
        config,
    )
}

/// [`matched_points`] from features detected once per view ([`Features::of_view`]): pairs
/// `(point of a, point of b)`, metres, best match first.
pub fn matched_features(
    a: &Features,
    b: &Features,
    config: &OrbConfig,
) -> Result<Vec<(DVec3, DVec3)>, CvError> {
    Ok(match_features(a, b, config)?
        .into_iter()
        .filter_map(|(ia, ib, _)| {
            Some((a.points_m.get(ia).copied()??, b.points_m.get(ib).copied()??))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use holorig_core::rng::Rng;

    #[test]
    fn a_shifted_image_matches_at_the_shift() {
        // Random blotches, and the same image moved by (7, 3) pixels.
        let (w, h) = (320u32, 240u32);
        let mut rng = Rng::new(3);
        let cells: Vec<u8> = (0..(w / 6 + 2) * (h / 6 + 2))
            .map(|_| (rng.uniform() * 255.0) as u8)
            .collect();
        let at = |x: i64, y: i64| cells[((y / 6 + 1) * (w as i64 / 6 + 2) + x / 6 + 1) as usize];
        let img = |dx: i64, dy: i64| GreyImage {
            width: w,
            height: h,
            data: (0..(w * h) as i64)
                .map(|i| at(i % w as i64 - dx, i / w as i64 - dy))
                .collect(),
        };
        let m = orb_matches(&img(0, 0), &img(7, 3), &OrbConfig::default()).expect("matches");
        assert!(m.len() >= 50, "{} matches", m.len());
        let good = m
            .iter()
            .filter(|m| (m.b[0] - m.a[0] - 7.0).hypot(m.b[1] - m.a[1] - 3.0) < 1.5)
            .count();
        // Square blotches repeat locally: a few matches land one cell off.
        assert!(
            good * 4 >= m.len() * 3,
            "{good} of {} at the shift",
            m.len()
        );
    }
}
