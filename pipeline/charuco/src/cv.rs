//! Conversions between holorig's types and OpenCV's, kept in one place.

use crate::board::{Dictionary, TargetBoard};
use crate::image::GreyImage;
use holorig_core::camera::{DistortionModel, Intrinsics};
use opencv::aruco;
use opencv::core::{self, Mat, Ptr, Vector};
use opencv::prelude::*;

/// An OpenCV call failed (the message is OpenCV's).
#[derive(Debug, thiserror::Error)]
#[error("OpenCV: {0}")]
pub struct CvError(pub String);

impl From<opencv::Error> for CvError {
    fn from(e: opencv::Error) -> Self {
        CvError(e.message)
    }
}

/// The predefined dictionary `d`.
pub fn dictionary(d: Dictionary) -> Result<Ptr<aruco::Dictionary>, CvError> {
    Ok(aruco::get_predefined_dictionary_i32(d.opencv_id())?)
}

/// OpenCV's ChArUco board for `board`, its markers renumbered from the board's first id.
pub fn charuco_board(board: &TargetBoard) -> Result<Ptr<aruco::CharucoBoard>, CvError> {
    let s = &board.spec;
    let mut b = aruco::CharucoBoard::create(
        s.squares[0] as i32,
        s.squares[1] as i32,
        s.square_size_m as f32,
        s.marker_size_m as f32,
        &dictionary(s.dictionary)?,
    )?;
    let ids: Vector<i32> = (0..s.marker_count())
        .map(|i| (s.first_marker_id + i) as i32)
        .collect();
    b.set_ids(ids);
    Ok(b)
}

/// A grey image as an 8-bit single-channel Mat (copied).
pub fn grey_mat(img: &GreyImage) -> Result<Mat, CvError> {
    let mut m = Mat::new_rows_cols_with_default(
        img.height as i32,
        img.width as i32,
        core::CV_8UC1,
        core::Scalar::all(0.0),
    )?;
    m.data_bytes_mut()?.copy_from_slice(&img.data);
    Ok(m)
}

/// An 8-bit single-channel Mat as a grey image (copied).
pub fn mat_grey(m: &Mat) -> Result<GreyImage, CvError> {
    if m.typ() != core::CV_8UC1 {
        return Err(CvError(format!(
            "expected an 8-bit grey image, got type {}",
            m.typ()
        )));
    }
    let m = if m.is_continuous() {
        m.clone()
    } else {
        m.try_clone()?
    };
    Ok(GreyImage {
        width: m.cols() as u32,
        height: m.rows() as u32,
        data: m.data_bytes()?.to_vec(),
    })
}

/// Why intrinsics cannot be handed to OpenCV.
#[derive(Debug, thiserror::Error)]
pub enum IntrinsicsError {
    /// OpenCV has no Rational6KT model.
    #[error("the Rational6KT distortion model has no OpenCV equivalent")]
    Rational6Kt,
    /// OpenCV failed.
    #[error(transparent)]
    Cv(#[from] CvError),
}

/// The 3x3 camera matrix and OpenCV's 8 distortion coefficients (k1, k2, p1, p2, k3, k4, k5,
/// k6: the Brown-Conrady rational model is OpenCV's, term for term).
pub fn camera_mats(k: &Intrinsics) -> Result<(Mat, Mat), IntrinsicsError> {
    if k.model == DistortionModel::Rational6Kt {
        return Err(IntrinsicsError::Rational6Kt);
    }
    let m = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
        .map_err(CvError::from)?;
    let d = Mat::from_slice_2d(&[[k.k[0], k.k[1], k.p1, k.p2, k.k[2], k.k[3], k.k[4], k.k[5]]])
        .map_err(CvError::from)?;
    Ok((m, d))
}
