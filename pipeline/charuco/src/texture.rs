//! The printed look of each board: its image drawn by OpenCV at a chosen resolution, and where
//! that image lies on its face (the sim's textured box is built from them in
//! `holorig-sim-target`).

use crate::board::Target;
use crate::cv::{self, CvError};
use crate::image::GreyImage;
use holorig_core::cuboid::CuboidFace;
use opencv::core::{Mat, Size};
use opencv::prelude::*;

/// One board's image and its place on the target.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardImage {
    /// Index of the board in [`Target::boards`].
    pub board: usize,
    /// The image, exactly the board's printed area (no margin), row 0 at the board's top.
    pub image: GreyImage,
    /// Edge of one pixel on the board, metres (a whole number of pixels per square).
    pub pixel_m: f64,
}

/// Draw every board with pixels no larger than `max_pixel_m` metres (each square is a whole
/// number of pixels, so the square edges fall on pixel edges exactly).
pub fn board_images(target: &Target, max_pixel_m: f64) -> Result<Vec<BoardImage>, CvError> {
    if !(max_pixel_m.is_finite() && max_pixel_m > 0.0) {
        return Err(CvError(format!(
            "pixel size {max_pixel_m} m is not positive"
        )));
    }
    let mut out = Vec::new();
    for (i, b) in target.boards.iter().enumerate() {
        let s = &b.spec;
        let per_square = (s.square_size_m / max_pixel_m).ceil().clamp(8.0, 1000.0) as i32;
        let size = Size::new(
            s.squares[0] as i32 * per_square,
            s.squares[1] as i32 * per_square,
        );
        let mut board = cv::charuco_board(b)?;
        let mut img = Mat::default();
        board.draw(size, &mut img, 0, 1)?;
        out.push(BoardImage {
            board: i,
            image: cv::mat_grey(&img)?,
            pixel_m: s.square_size_m / per_square as f64,
        });
    }
    Ok(out)
}

/// The faces of `target` that carry a board.
pub fn printed_faces(target: &Target) -> Vec<CuboidFace> {
    target.boards.iter().filter_map(|b| b.face).collect()
}
