//! The calibration targets as the sim films them: the ChArUco cuboid of a board file drawn by
//! OpenCV onto the sim's textured box, and a box of seeded random texture for the markerless
//! calibration. Used by `holorig calibrate --source sim`, the calibration benchmark and the
//! tests; it joins the target (holorig-charuco) and the sim, so that neither depends on the
//! other.

use glam::DVec3;
use holorig_charuco::GreyImage;
use holorig_charuco::Target;
use holorig_charuco::cv::CvError;
use holorig_charuco::texture::board_images;
use holorig_core::cuboid::CuboidFace;
use holorig_core::transform::RigidTransform;
use holorig_sim::target::{FaceTexture, Texture, TextureError, TexturedBox};
use std::sync::Arc;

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

/// Octave cell sizes of [`noise_box`]'s texture, texels: blobs from 3 to 96 texels, so that some
/// scale suits every distance and the pattern never repeats (unlike a chessboard).
const NOISE_CELLS: [usize; 6] = [96, 48, 24, 12, 6, 3];

/// One octave of value noise: random values on a grid of `cell` texels, bilinearly blended.
fn value_noise(w: usize, h: usize, cell: usize, rng: &mut holorig_core::rng::Rng, out: &mut [f64]) {
    let (gw, gh) = (w / cell + 2, h / cell + 2);
    let grid: Vec<f64> = (0..gw * gh).map(|_| rng.uniform() * 2.0 - 1.0).collect();
    for y in 0..h {
        let fy = y as f64 / cell as f64;
        let (y0, ty) = (fy.floor() as usize, fy.fract());
        for x in 0..w {
            let fx = x as f64 / cell as f64;
            let (x0, tx) = (fx.floor() as usize, fx.fract());
            let g = |i: usize, j: usize| grid[j * gw + i];
            let top = g(x0, y0) * (1.0 - tx) + g(x0 + 1, y0) * tx;
            let bottom = g(x0, y0 + 1) * (1.0 - tx) + g(x0 + 1, y0 + 1) * tx;
            out[y * w + x] += top * (1.0 - ty) + bottom * ty;
        }
    }
}

/// A seeded random multi-scale grey texture of `width` x `height` texels, contrast-stretched to
/// the full 8-bit range (mean +- 2.5 standard deviations).
pub fn noise_image(width: u32, height: u32, seed: u64) -> GreyImage {
    let (w, h) = (width as usize, height as usize);
    let mut acc = vec![0.0; w * h];
    for (k, &cell) in NOISE_CELLS.iter().enumerate() {
        let mut rng = holorig_core::rng::Rng::for_stream(seed, &[0x7E47, k as u64]);
        value_noise(w, h, cell, &mut rng, &mut acc);
    }
    let n = acc.len().max(1) as f64;
    let mean = acc.iter().sum::<f64>() / n;
    let sd = (acc.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n)
        .sqrt()
        .max(1e-9);
    GreyImage {
        width,
        height,
        data: acc
            .iter()
            .map(|v| ((v - mean) / (2.5 * sd) * 127.5 + 127.5).clamp(0.0, 255.0) as u8)
            .collect(),
    }
}

/// The markerless calibration scene's box: its size, metres.
pub const SCENE_BOX_SIZE_M: DVec3 = DVec3::new(0.6, 0.6, 1.0);
/// ... its centre (world), metres: at the cameras' aim point, 0.9 m up.
pub const SCENE_BOX_CENTRE_M: DVec3 = DVec3::new(0.0, 0.0, 0.9);

/// The box the sim's rig films for markerless calibration: [`noise_box`] of
/// [`SCENE_BOX_SIZE_M`] at [`SCENE_BOX_CENTRE_M`], axis-aligned, 1 mm texels, texture seed 7
/// (the scene the markerless test and benchmark tune their features on).
pub fn markerless_scene_box() -> Result<TexturedBox, TextureError> {
    noise_box(
        SCENE_BOX_SIZE_M,
        centred_pose(SCENE_BOX_SIZE_M, SCENE_BOX_CENTRE_M),
        0.001,
        7,
    )
}

/// A box for markerless calibration: `size_m` at `box_to_world`, every face covered by its own
/// seeded random multi-scale texture at `texel_m` metres per texel (rich, non-repeating texture
/// for colour feature matching).
pub fn noise_box(
    size_m: DVec3,
    box_to_world: RigidTransform,
    texel_m: f64,
    seed: u64,
) -> Result<TexturedBox, TextureError> {
    if !(texel_m.is_finite() && texel_m > 0.0) {
        return Err(TextureError::NotPositive {
            what: "texel size",
            value: texel_m,
        });
    }
    let mut faces: [Option<FaceTexture>; 6] = Default::default();
    for face in CuboidFace::ALL {
        let frame = face.frame(size_m);
        let (w, h) = (
            (frame.width_m / texel_m).ceil().clamp(1.0, 16384.0) as u32,
            (frame.height_m / texel_m).ceil().clamp(1.0, 16384.0) as u32,
        );
        let img = noise_image(w, h, seed.wrapping_add(face.index() as u64));
        faces[face.index()] = Some(FaceTexture {
            texture: Arc::new(Texture::from_grey_srgb(w, h, &img.data)?),
            origin_m: [0.0, 0.0],
            texel_m,
        });
    }
    TexturedBox::new(box_to_world, size_m, faces, [0.5; 3])
}
