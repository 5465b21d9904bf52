//! Markerless correspondences: ORB features (OpenCV) matched between two colour images
//! (brute-force Hamming matching with Lowe's ratio test and cross-checking, in one pass over
//! every pair of descriptors), lifted to 3D through each device's depth: putative 3D-3D pairs
//! for a robust (RANSAC) pose start. Wrong pairs are expected among them.

use crate::cv::{self, CvError};
use crate::image::GreyImage;
use crate::lift::{DepthLifter, LiftFrame};
use glam::DVec3;
use opencv::core::{self, KeyPoint, Mat, Vector};
use opencv::features2d::{ORB, ORB_ScoreType};
use opencv::prelude::*;
use rayon::prelude::*;

/// An ORB descriptor: 256 bits.
pub type Descriptor = [u64; 4];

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

impl OrbConfig {
    /// For a markerless start on soft, blobby scene texture seen from viewpoints 30-90 deg
    /// apart: many features at a low FAST threshold, loose ratio and distance limits; the
    /// cross-check and the pair's RANSAC remove what they let through (tuned on the sim's
    /// noise-textured box: fewer features lose the vertical pairs' consensus).
    pub fn soft_texture() -> Self {
        Self {
            features: 12_000,
            fast_threshold: 8,
            max_distance: 70.0,
            max_ratio: 0.85,
            ..Self::default()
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

/// The rows of an ORB descriptor matrix (32 bytes each) as 256-bit descriptors.
fn descriptor_rows(desc: &Mat) -> Result<Vec<Descriptor>, CvError> {
    let mut out = Vec::with_capacity(usize::try_from(desc.rows()).unwrap_or(0));
    for r in 0..desc.rows() {
        let row = desc.at_row::<u8>(r)?;
        let mut d = [0u64; 4];
        for (k, w) in d.iter_mut().enumerate() {
            let bytes = row.get(8 * k..8 * k + 8).ok_or_else(|| {
                CvError(format!("an ORB descriptor of {} bytes, not 32", row.len()))
            })?;
            *w = u64::from_le_bytes(
                bytes
                    .try_into()
                    .map_err(|_| CvError("an ORB descriptor row not in 8-byte words".into()))?,
            );
        }
        out.push(d);
    }
    Ok(out)
}

/// One image's ORB features, detected once so that the image can be matched against any
/// number of others.
pub struct Features {
    /// Keypoint pixels (OpenCV's keypoints are not shareable between threads).
    pixels: Vec<[f64; 2]>,
    descriptors: Vec<Descriptor>,
    /// Each keypoint lifted to 3D in its device's depth-camera frame (metres); `None` where
    /// the depth has no valid sample. Empty when detected without a view.
    pub points_m: Vec<Option<DVec3>>,
}

impl Features {
    /// Detect the ORB features of `img`.
    pub fn detect(img: &GreyImage, config: &OrbConfig) -> Result<Self, CvError> {
        let (keypoints, descriptors) = orb_features(img, config.features, config.fast_threshold)?;
        let descriptors = if keypoints.is_empty() {
            Vec::new()
        } else {
            descriptor_rows(&descriptors)?
        };
        if descriptors.len() != keypoints.len() {
            return Err(CvError(format!(
                "ORB gave {} keypoints but {} descriptors",
                keypoints.len(),
                descriptors.len()
            )));
        }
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
        let mut descriptors = Vec::new();
        for (&p, d) in f.pixels.iter().zip(&f.descriptors) {
            let Some(point) = view.lifter.lift_pixel(view.depth, p) else {
                continue;
            };
            descriptors.push(*d);
            pixels.push(p);
            points_m.push(Some(point));
        }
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

/// Hamming distance of two descriptors, bits.
#[inline(always)]
fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

/// The two nearest descriptors of `b` to each of `rows` (`(distance, index)`, nearest first;
/// `u32::MAX` where there is none), and each descriptor of `b`'s nearest among `rows`
/// (`(distance, index into rows)`): both directions in one pass over the pairs. Ties go to
/// the lower index, as a brute-force matcher that scans in order gives them.
#[inline(always)]
fn nearest_block(
    rows: &[Descriptor],
    b: &[Descriptor],
    best: &mut [[(u32, u32); 2]],
    back: &mut [(u32, u32)],
) {
    for ((i, da), best) in rows.iter().enumerate().zip(best.iter_mut()) {
        let (mut d1, mut j1, mut d2, mut j2) = (u32::MAX, u32::MAX, u32::MAX, u32::MAX);
        for (j, (db, back)) in b.iter().zip(back.iter_mut()).enumerate() {
            let d = hamming(da, db);
            if d < d1 {
                (d2, j2) = (d1, j1);
                (d1, j1) = (d, j as u32);
            } else if d < d2 {
                (d2, j2) = (d, j as u32);
            }
            if d < back.0 {
                *back = (d, i as u32);
            }
        }
        *best = [(d1, j1), (d2, j2)];
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "popcnt")]
fn nearest_block_popcnt(
    rows: &[Descriptor],
    b: &[Descriptor],
    best: &mut [[(u32, u32); 2]],
    back: &mut [(u32, u32)],
) {
    // The same loop compiled with the popcount instruction (not in the x86-64 baseline).
    nearest_block(rows, b, best, back);
}

/// [`nearest_block`] with the CPU's popcount instruction when it has one.
fn nearest(
    rows: &[Descriptor],
    b: &[Descriptor],
    best: &mut [[(u32, u32); 2]],
    back: &mut [(u32, u32)],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("popcnt") {
        // SAFETY: the CPU has the instruction the function is compiled for.
        unsafe { nearest_block_popcnt(rows, b, best, back) };
        return;
    }
    nearest_block(rows, b, best, back);
}

/// Rows of `a` per parallel block: each block keeps its own nearest-back table of `b`.
const MATCH_BLOCK: usize = 512;

/// Matches `(index in a, index in b, distance)` between two feature sets, best first.
fn match_features(
    a: &Features,
    b: &Features,
    config: &OrbConfig,
) -> Result<Vec<(usize, usize, f32)>, CvError> {
    let (da, db) = (&a.descriptors, &b.descriptors);
    if da.is_empty() || db.is_empty() {
        return Ok(Vec::new());
    }
    let none = (u32::MAX, u32::MAX);
    let mut best = vec![[none; 2]; da.len()];
    let blocks: Vec<Vec<(u32, u32)>> = da
        .par_chunks(MATCH_BLOCK)
        .zip(best.par_chunks_mut(MATCH_BLOCK))
        .map(|(rows, best)| {
            let mut back = vec![none; db.len()];
            nearest(rows, db, best, &mut back);
            back
        })
        .collect();
    // Each descriptor of b's nearest in a: the nearest over the blocks, the first block on a
    // tie (the lower index of a).
    let mut back = vec![none; db.len()];
    for (k, block) in blocks.iter().enumerate() {
        for (all, &(d, i)) in back.iter_mut().zip(block) {
            if d < all.0 {
                *all = (d, (k * MATCH_BLOCK) as u32 + i);
            }
        }
    }
    let mut out = Vec::new();
    for (ia, &[(d1, ib), (d2, _)]) in best.iter().enumerate() {
        if ib == u32::MAX {
            continue;
        }
        let (distance, second) = (d1 as f32, d2 as f32);
        // Lowe's ratio test: a printed pattern and a striped room repeat themselves, and a
        // feature whose second-best match is nearly as good is as likely wrong as right.
        let ambiguous = d2 != u32::MAX && distance > config.max_ratio * second;
        let one_sided = config.cross_check && back[ib as usize].1 != ia as u32;
        if distance > config.max_distance || ambiguous || one_sided {
            continue;
        }
        out.push((ia, ib as usize, distance));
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

    /// The matches as OpenCV's brute-force matcher gives them: two nearest of each `a` in
    /// `b`, the nearest of each `b` in `a` for the cross-check, the same filters.
    fn opencv_matches(a: &Features, b: &Features, config: &OrbConfig) -> Vec<(usize, usize, f32)> {
        use opencv::features2d::BFMatcher;
        let mat = |d: &[Descriptor]| {
            let rows: Vec<Vec<u8>> = d
                .iter()
                .map(|w| w.iter().flat_map(|x| x.to_le_bytes()).collect())
                .collect();
            Mat::from_slice_2d(&rows).expect("descriptor matrix")
        };
        let (da, db) = (mat(&a.descriptors), mat(&b.descriptors));
        let matcher = BFMatcher::new(core::NORM_HAMMING, false).expect("matcher");
        let mut knn = Vector::<Vector<core::DMatch>>::new();
        matcher
            .knn_train_match(&da, &db, &mut knn, 2, &core::no_array(), false)
            .expect("knn");
        let mut best = Vector::<Vector<core::DMatch>>::new();
        matcher
            .knn_train_match(&db, &da, &mut best, 1, &core::no_array(), false)
            .expect("back");
        let back: Vec<i32> = best
            .iter()
            .map(|v| v.get(0).map_or(-1, |m| m.train_idx))
            .collect();
        let mut out = Vec::new();
        for pair in knn.iter() {
            let m = pair.get(0).expect("a nearest");
            let ambiguous = pair
                .get(1)
                .is_ok_and(|s| m.distance > config.max_ratio * s.distance);
            let one_sided = back[m.train_idx as usize] != m.query_idx;
            if m.distance <= config.max_distance && !ambiguous && !one_sided {
                out.push((m.query_idx as usize, m.train_idx as usize, m.distance));
            }
        }
        out.sort_by(|x, y| x.2.total_cmp(&y.2).then(x.0.cmp(&y.0)));
        out
    }

    #[test]
    fn the_one_pass_matcher_agrees_with_opencvs_brute_force_matcher() {
        let mut rng = Rng::new(11);
        let mut word = || {
            (0..4).fold(0u64, |w, _| {
                (w << 16) | ((rng.uniform() * 65536.0) as u64 & 0xffff)
            })
        };
        // 1,300 descriptors in a (more than two parallel blocks); b holds 700 of them with up
        // to 40 bits flipped, and 600 unrelated ones.
        let a: Vec<Descriptor> = (0..1300)
            .map(|_| [word(), word(), word(), word()])
            .collect();
        let mut b: Vec<Descriptor> = Vec::new();
        for (k, d) in a.iter().take(700).enumerate() {
            let mut d = *d;
            for f in 0..(k % 41) {
                let bit = (k * 37 + f * 101) % 256;
                d[bit / 64] ^= 1 << (bit % 64);
            }
            b.push(d);
        }
        b.extend((0..600).map(|_| [word(), word(), word(), word()]));
        let features = |d: Vec<Descriptor>| Features {
            pixels: vec![[0.0; 2]; d.len()],
            points_m: Vec::new(),
            descriptors: d,
        };
        let (fa, fb) = (features(a), features(b));
        for config in [
            OrbConfig::default(),
            OrbConfig {
                max_distance: 70.0,
                max_ratio: 0.85,
                ..OrbConfig::default()
            },
        ] {
            let mut ours = match_features(&fa, &fb, &config).expect("ours");
            ours.sort_by(|x, y| x.2.total_cmp(&y.2).then(x.0.cmp(&y.0)));
            let reference = opencv_matches(&fa, &fb, &config);
            assert!(reference.len() > 300, "{} matches", reference.len());
            assert_eq!(ours, reference);
        }
        // Nothing to match against: no match.
        let empty = features(Vec::new());
        assert!(
            match_features(&fa, &empty, &OrbConfig::default())
                .unwrap()
                .is_empty()
        );
    }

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
