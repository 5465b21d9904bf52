//! The printed look of each board: its image drawn by OpenCV at a chosen resolution, and where
//! that image lies on its face; and the simulator's textured box built from them.

use crate::board::Target;
use crate::cv::{self, CvError};
use crate::image::GreyImage;
use glam::DVec3;
use holorig_core::cuboid::CuboidFace;
use holorig_core::transform::RigidTransform;
use holorig_sim::target::{FaceTexture, Texture, TextureError, TexturedBox};
use opencv::core::{Mat, Size};
use opencv::prelude::*;
use std::sync::Arc;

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

/// Why the simulator's box could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimBoxError {
    /// The target is a planar board, not a cuboid.
    #[error("the target is a planar board; the simulator's box needs a cuboid target")]
    NotCuboid,
    /// Drawing the boards failed.
    #[error(transparent)]
    Cv(#[from] CvError),
    /// The simulator refused the box.
    #[error(transparent)]
    Texture(#[from] TextureError),
}

/// The cuboid target as the simulator's textured box, placed by `box_to_world`, boards drawn
/// at `max_pixel_m` metres per texel or finer, unprinted parts white.
pub fn sim_box(
    target: &Target,
    box_to_world: RigidTransform,
    max_pixel_m: f64,
) -> Result<TexturedBox, SimBoxError> {
    let size = target.cuboid_size_m.ok_or(SimBoxError::NotCuboid)?;
    let mut faces: [Option<FaceTexture>; 6] = Default::default();
    for img in board_images(target, max_pixel_m)? {
        let b = &target.boards[img.board];
        let Some(face) = b.face else {
            return Err(SimBoxError::NotCuboid);
        };
        faces[face.index()] = Some(FaceTexture {
            texture: Arc::new(Texture::from_grey_srgb(
                img.image.width,
                img.image.height,
                &img.image.data,
            )?),
            origin_m: b.face_offset_m,
            texel_m: img.pixel_m,
        });
    }
    // Printer paper white, a little under 1 so that the shading never clips.
    Ok(TexturedBox::new(box_to_world, size, faces, [0.85; 3])?)
}

/// Where the rig's calibration box stands: axis-aligned, its centre at `centre_m` (world).
pub fn centred_pose(target_size_m: DVec3, centre_m: DVec3) -> RigidTransform {
    RigidTransform {
        rotation: glam::DMat3::IDENTITY,
        translation_m: centre_m - target_size_m * 0.5,
    }
}

/// The faces of `target` that carry a board.
pub fn printed_faces(target: &Target) -> Vec<CuboidFace> {
    target.boards.iter().filter_map(|b| b.face).collect()
}
