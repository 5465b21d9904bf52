//! Finding the target's corners in a colour image, behind [`BoardDetector`]; the OpenCV
//! implementation uses the ArUco module (contrib, 4.6 API): markers, then ChArUco corner
//! interpolation with sub-pixel refinement, then the target's pose by PnP.

use crate::board::Target;
use crate::cv::{self, CvError, IntrinsicsError};
use crate::image::GreyImage;
use glam::{DMat3, DVec3};
use holorig_core::camera::Intrinsics;
use holorig_core::transform::RigidTransform;
use opencv::core::{self, Mat, Point2f, Point3f, Ptr, Vector};
use opencv::prelude::*;
use opencv::{aruco, calib3d, imgproc};

/// One target corner found in an image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CornerDetection {
    /// Target corner id (see [`Target::corners`]).
    pub id: u32,
    /// Pixel position (the centre of pixel (u, v) is at (u, v)), sub-pixel.
    pub pixel: [f64; 2],
}

/// The target's pose in the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetPose {
    /// Maps target-frame points (metres) into the camera frame.
    pub target_to_camera: RigidTransform,
    /// Root-mean-square reprojection error of the corners used, pixels.
    pub rms_px: f64,
}

/// What a detector found in one image.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Detections {
    /// Markers decoded (of any board of the target).
    pub markers: usize,
    /// Corners found, sorted by id.
    pub corners: Vec<CornerDetection>,
    /// The pose, when enough corners were found (4 on one board, or 6 over several).
    pub pose: Option<TargetPose>,
}

/// Why detection failed (finding nothing is not a failure: it gives empty detections).
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The intrinsics do not match the image.
    #[error(
        "the intrinsics are for {expected_w}x{expected_h} images, the image is {width}x{height}"
    )]
    SizeMismatch {
        /// Intrinsics width, pixels.
        expected_w: u32,
        /// Intrinsics height, pixels.
        expected_h: u32,
        /// Image width, pixels.
        width: u32,
        /// Image height, pixels.
        height: u32,
    },
    /// The intrinsics cannot be used.
    #[error(transparent)]
    Intrinsics(#[from] IntrinsicsError),
    /// OpenCV failed.
    #[error(transparent)]
    Cv(#[from] CvError),
}

impl From<opencv::Error> for DetectError {
    fn from(e: opencv::Error) -> Self {
        DetectError::Cv(e.into())
    }
}

/// Finds a target's corners in a grey image taken with the given intrinsics.
pub trait BoardDetector {
    /// Detect the target in `image`.
    fn detect(&self, image: &GreyImage, intrinsics: &Intrinsics)
    -> Result<Detections, DetectError>;
}

/// The OpenCV ArUco/ChArUco detector for one target.
pub struct OpencvDetector {
    target: Target,
    boards: Vec<Ptr<aruco::CharucoBoard>>,
    dictionaries: Vec<(crate::board::Dictionary, Ptr<aruco::Dictionary>)>,
    params: Ptr<aruco::DetectorParameters>,
}

impl OpencvDetector {
    /// A detector for `target`.
    pub fn new(target: Target) -> Result<Self, CvError> {
        let boards = target
            .boards
            .iter()
            .map(cv::charuco_board)
            .collect::<Result<Vec<_>, _>>()?;
        let mut dictionaries = Vec::new();
        for b in &target.boards {
            let d = b.spec.dictionary;
            if !dictionaries.iter().any(|(e, _)| *e == d) {
                dictionaries.push((d, cv::dictionary(d)?));
            }
        }
        // The ChArUco interpolation refines the chessboard corners itself; marker corners
        // only seed it, so they are left unrefined.
        let params = aruco::DetectorParameters::create()?;
        Ok(Self {
            target,
            boards,
            dictionaries,
            params,
        })
    }

    /// The target this detector looks for.
    pub fn target(&self) -> &Target {
        &self.target
    }
}

impl BoardDetector for OpencvDetector {
    fn detect(&self, image: &GreyImage, k: &Intrinsics) -> Result<Detections, DetectError> {
        if image.width != k.width || image.height != k.height {
            return Err(DetectError::SizeMismatch {
                expected_w: k.width,
                expected_h: k.height,
                width: image.width,
                height: image.height,
            });
        }
        let (camera, dist) = cv::camera_mats(k)?;
        let img = cv::grey_mat(image)?;
        let mut out = Detections::default();
        // Markers once per dictionary, then each board takes those in its id range.
        let mut found: Vec<(
            crate::board::Dictionary,
            Vector<Vector<Point2f>>,
            Vector<i32>,
        )> = Vec::new();
        for (d, dict) in &self.dictionaries {
            let mut corners = Vector::<Vector<Point2f>>::new();
            let mut ids = Vector::<i32>::new();
            let mut rejected = Vector::<Vector<Point2f>>::new();
            aruco::detect_markers(
                &img,
                dict,
                &mut corners,
                &mut ids,
                &self.params,
                &mut rejected,
            )?;
            found.push((*d, corners, ids));
        }
        for (b, board) in self.target.boards.iter().zip(&self.boards) {
            let Some((_, corners, ids)) = found.iter().find(|(d, _, _)| *d == b.spec.dictionary)
            else {
                continue;
            };
            let (lo, hi) = (
                b.spec.first_marker_id as i32,
                (b.spec.first_marker_id + b.spec.marker_count()) as i32,
            );
            let mut sel_c = Vector::<Vector<Point2f>>::new();
            let mut sel_i = Vector::<i32>::new();
            for (c, id) in corners.iter().zip(ids.iter()) {
                if (lo..hi).contains(&id) {
                    sel_c.push(c);
                    sel_i.push(id);
                }
            }
            out.markers += sel_i.len();
            if sel_i.is_empty() {
                continue;
            }
            let mut ch_corners = Vector::<Point2f>::new();
            let mut ch_ids = Vector::<i32>::new();
            // With the camera model the corners are predicted from the markers' pose (robust to
            // the distortion), then refined on the image.
            aruco::interpolate_corners_charuco(
                &sel_c,
                &sel_i,
                &img,
                board,
                &mut ch_corners,
                &mut ch_ids,
                &camera,
                &dist,
                2,
            )?;
            if ch_ids.is_empty() {
                continue;
            }
            refine(&img, &mut ch_corners, &sel_c)?;
            for (p, id) in ch_corners.iter().zip(ch_ids.iter()) {
                if id < 0
                    || id as u32 >= b.spec.corner_count()
                    || !(p.x.is_finite() && p.y.is_finite())
                {
                    continue;
                }
                out.corners.push(CornerDetection {
                    id: b.first_corner_id + id as u32,
                    pixel: [p.x as f64, p.y as f64],
                });
            }
        }
        out.corners.sort_by_key(|c| c.id);
        out.corners.dedup_by_key(|c| c.id);
        out.pose = estimate_pose(&self.target, &out.corners, &camera, &dist)?;
        Ok(out)
    }
}

/// A second, tighter sub-pixel pass over the interpolated corners (OpenCV's own pass stops at
/// 0.01 px steps), iterated to 0.001 px, each corner in its own window: half as wide as the
/// corner is far from the nearest marker corner (at least 5 x 5, at most 11 x 11 pixels). A
/// window that reaches a marker's edges pulls the corner towards them: a fixed 9 x 9 window
/// erred by 0.12-0.3 px RMS (1-4 mm in the poses) at 1.7-1.9 m on 10 cm squares, where the
/// markers' margins are 4 pixels wide; these windows err by 0.09-0.12 px (3 x 3 ones by 0.2-0.5).
fn refine(
    img: &Mat,
    corners: &mut Vector<Point2f>,
    markers: &Vector<Vector<Point2f>>,
) -> Result<(), DetectError> {
    let criteria =
        core::TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 50, 1e-3)?;
    let mut out = Vector::<Point2f>::with_capacity(corners.len());
    for c in corners.iter() {
        let nearest = markers
            .iter()
            .flat_map(|m| m.iter().collect::<Vec<_>>())
            .map(|m| ((m.x - c.x).powi(2) + (m.y - c.y).powi(2)).sqrt())
            .fold(f32::INFINITY, f32::min);
        let half = window_half_px(nearest);
        let mut one = Vector::<Point2f>::from_iter([c]);
        imgproc::corner_sub_pix(
            img,
            &mut one,
            core::Size::new(half, half),
            core::Size::new(-1, -1),
            criteria,
        )?;
        out.push(one.get(0)?);
    }
    *corners = out;
    Ok(())
}

/// Half-size of a corner's refinement window, pixels, for a corner `nearest_px` from the
/// nearest marker corner (a marker's corner sits diagonally off the chessboard corner, its
/// edges about 0.7 of that distance away along the axes).
fn window_half_px(nearest_px: f32) -> i32 {
    if !nearest_px.is_finite() {
        return 2;
    }
    ((nearest_px * 0.4).floor() as i32).clamp(2, 5)
}

/// Rotation vector (Rodrigues) to a matrix.
fn rotation(rvec: &Mat) -> Result<DMat3, DetectError> {
    let mut r = Mat::default();
    calib3d::rodrigues(rvec, &mut r, &mut core::no_array())?;
    let mut m = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            m[i * 3 + j] = *r.at_2d::<f64>(i as i32, j as i32)?;
        }
    }
    Ok(DMat3::from_cols_array(&m).transpose())
}

fn vec3(m: &Mat) -> Result<DVec3, DetectError> {
    Ok(DVec3::new(
        *m.at::<f64>(0)?,
        *m.at::<f64>(1)?,
        *m.at::<f64>(2)?,
    ))
}

/// The target's pose from its detected corners: IPPE on the board with the most corners (a
/// planar solve with no ambiguity problem at these views), then Levenberg-Marquardt over all.
fn estimate_pose(
    target: &Target,
    corners: &[CornerDetection],
    camera: &Mat,
    dist: &Mat,
) -> Result<Option<TargetPose>, DetectError> {
    let mut per_board = vec![0usize; target.boards.len()];
    for c in corners {
        if let Some((b, _)) = target.locate(c.id) {
            per_board[b] += 1;
        }
    }
    let Some((best, &n_best)) = per_board.iter().enumerate().max_by_key(|(_, n)| **n) else {
        return Ok(None);
    };
    if n_best < 4 {
        return Ok(None);
    }
    let pts = |filter: &dyn Fn(usize) -> bool| -> (Vector<Point3f>, Vector<Point2f>) {
        let mut o = Vector::new();
        let mut i = Vector::new();
        for c in corners {
            let tc = &target.corners[c.id as usize];
            if filter(tc.board) {
                let p = tc.position;
                o.push(Point3f::new(p.x as f32, p.y as f32, p.z as f32));
                i.push(Point2f::new(c.pixel[0] as f32, c.pixel[1] as f32));
            }
        }
        (o, i)
    };
    let (obj_b, img_b) = pts(&|b| b == best);
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    if !calib3d::solve_pnp(
        &obj_b,
        &img_b,
        camera,
        dist,
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_IPPE,
    )? {
        return Ok(None);
    }
    let (obj, img) = pts(&|_| true);
    calib3d::solve_pnp_refine_lm(
        &obj,
        &img,
        camera,
        dist,
        &mut rvec,
        &mut tvec,
        core::TermCriteria::new(
            core::TermCriteria_COUNT + core::TermCriteria_EPS,
            100,
            1e-12,
        )?,
    )?;
    let mut proj = Vector::<Point2f>::new();
    calib3d::project_points(
        &obj,
        &rvec,
        &tvec,
        camera,
        dist,
        &mut proj,
        &mut core::no_array(),
        0.0,
    )?;
    let sq: f64 = proj
        .iter()
        .zip(img.iter())
        .map(|(a, b)| ((a.x - b.x) as f64).powi(2) + ((a.y - b.y) as f64).powi(2))
        .sum();
    let rms_px = (sq / obj.len() as f64).sqrt();
    let pose = RigidTransform {
        rotation: rotation(&rvec)?,
        translation_m: vec3(&tvec)?,
    };
    if !rms_px.is_finite() || !pose.translation_m.is_finite() {
        return Ok(None);
    }
    Ok(Some(TargetPose {
        target_to_camera: pose,
        rms_px,
    }))
}
