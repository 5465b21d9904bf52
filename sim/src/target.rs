//! A textured box: a calibration target (or any printed box) whose faces carry images. The
//! simulator knows nothing of what the images show; whoever builds the target supplies them.

use crate::geometry::{Ray, Shape};
use glam::DVec3;
use holorig_core::cuboid::CuboidFace;
use holorig_core::transform::RigidTransform;
use std::sync::Arc;

/// A texture image: linear-RGB albedo in [0, 1], row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    /// Width in texels.
    pub width: u32,
    /// Height in texels.
    pub height: u32,
    /// `width * height` albedos.
    pub rgb: Vec<[f32; 3]>,
}

/// Why a texture or a textured box was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TextureError {
    /// The pixel buffer does not match the size.
    #[error("texture of {width}x{height} needs {need} texels, got {got}")]
    Size {
        /// Width in texels.
        width: u32,
        /// Height in texels.
        height: u32,
        /// Texels needed.
        need: usize,
        /// Texels given.
        got: usize,
    },
    /// A dimension or a texel size is not positive and finite.
    #[error("{what} must be positive and finite, got {value}")]
    NotPositive {
        /// Which quantity.
        what: &'static str,
        /// Its value.
        value: f64,
    },
}

impl Texture {
    /// A texture from 8-bit sRGB grey levels (row-major, row 0 at the top).
    pub fn from_grey_srgb(width: u32, height: u32, grey: &[u8]) -> Result<Self, TextureError> {
        let need = width as usize * height as usize;
        if grey.len() != need || need == 0 {
            return Err(TextureError::Size {
                width,
                height,
                need,
                got: grey.len(),
            });
        }
        let lut: Vec<f32> = (0..=255u8)
            .map(holorig_core::color::srgb_to_linear)
            .collect();
        Ok(Self {
            width,
            height,
            rgb: grey.iter().map(|&g| [lut[g as usize]; 3]).collect(),
        })
    }

    /// Bilinear sample at texel coordinates `(x, y)` (texel `(i, j)` covers `[i, i + 1) x
    /// [j, j + 1)`), clamped at the border.
    pub fn sample(&self, x: f64, y: f64) -> [f32; 3] {
        let (w, h) = (self.width as i64, self.height as i64);
        let fx = x - 0.5;
        let fy = y - 0.5;
        let x0 = fx.floor();
        let y0 = fy.floor();
        let (ax, ay) = ((fx - x0) as f32, (fy - y0) as f32);
        let at = |i: i64, j: i64| self.rgb[(j.clamp(0, h - 1) * w + i.clamp(0, w - 1)) as usize];
        let (i, j) = (x0 as i64, y0 as i64);
        let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i, j + 1), at(i + 1, j + 1));
        let mut out = [0.0f32; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * ax;
            let bottom = c[k] + (d[k] - c[k]) * ax;
            out[k] = top + (bottom - top) * ay;
        }
        out
    }
}

/// An image laid on one face: texel `(i, j)` covers face coordinates `origin_m + [i, i + 1) *
/// texel_m` along u and likewise along v (see [`holorig_core::cuboid`]). Outside the image the
/// face shows the box's plain albedo.
#[derive(Clone, Debug)]
pub struct FaceTexture {
    /// The image.
    pub texture: Arc<Texture>,
    /// Face coordinates (u, v) of the image's top-left corner, metres.
    pub origin_m: [f64; 2],
    /// Edge of one texel on the face, metres.
    pub texel_m: f64,
}

/// A box with images on some faces, placed in the world.
#[derive(Clone, Debug)]
pub struct TexturedBox {
    /// Box frame (see [`holorig_core::cuboid`]) to world.
    pub box_to_world: RigidTransform,
    /// Edge lengths along the box's x, y, z, metres.
    pub size_m: DVec3,
    /// Per face, indexed by [`CuboidFace::index`].
    pub faces: [Option<FaceTexture>; 6],
    /// Linear-RGB albedo where no image covers the face.
    pub plain_albedo: [f32; 3],
    world_to_box: RigidTransform,
}

impl TexturedBox {
    /// A box of `size_m` at `box_to_world` with the given face images.
    pub fn new(
        box_to_world: RigidTransform,
        size_m: DVec3,
        faces: [Option<FaceTexture>; 6],
        plain_albedo: [f32; 3],
    ) -> Result<Self, TextureError> {
        for (what, value) in [
            ("box size x", size_m.x),
            ("box size y", size_m.y),
            ("box size z", size_m.z),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(TextureError::NotPositive { what, value });
            }
        }
        for f in faces.iter().flatten() {
            if !(f.texel_m.is_finite() && f.texel_m > 0.0) {
                return Err(TextureError::NotPositive {
                    what: "texel size",
                    value: f.texel_m,
                });
            }
        }
        Ok(Self {
            world_to_box: box_to_world.inverse(),
            box_to_world,
            size_m,
            faces,
            plain_albedo,
        })
    }

    /// A sphere around the box in world coordinates (centre, radius), metres.
    pub fn bounding_sphere(&self) -> (DVec3, f64) {
        (
            self.box_to_world.apply(self.size_m * 0.5),
            self.size_m.length() * 0.5,
        )
    }

    /// Nearest hit of a world ray: (t, world unit normal facing the ray, albedo).
    pub fn intersect(&self, ray: &Ray) -> Option<(f64, DVec3, [f32; 3])> {
        let local = Ray {
            origin: self.world_to_box.apply(ray.origin),
            dir: self.world_to_box.apply_vector(ray.dir),
        };
        let shape = Shape::Cuboid {
            min: DVec3::ZERO,
            max: self.size_m,
        };
        let (t, n) = shape.intersect(&local, 1e-9)?;
        let p = local.origin + local.dir * t;
        Some((t, self.box_to_world.apply_vector(n), self.albedo(p)))
    }

    /// Albedo at box-frame point `p` on the surface.
    fn albedo(&self, p: DVec3) -> [f32; 3] {
        let face = CuboidFace::nearest(p, self.size_m);
        let Some(ft) = &self.faces[face.index()] else {
            return self.plain_albedo;
        };
        let (u, v) = face.frame(self.size_m).coords(p);
        let x = (u - ft.origin_m[0]) / ft.texel_m;
        let y = (v - ft.origin_m[1]) / ft.texel_m;
        let (w, h) = (ft.texture.width as f64, ft.texture.height as f64);
        if !(0.0..w).contains(&x) || !(0.0..h).contains(&y) {
            return self.plain_albedo;
        }
        ft.texture.sample(x, y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker() -> Arc<Texture> {
        // 2x2: black, white / white, black.
        Arc::new(Texture::from_grey_srgb(2, 2, &[0, 255, 255, 0]).expect("valid"))
    }

    #[test]
    fn texture_checks_its_size_and_samples_texel_centres_exactly() {
        assert!(matches!(
            Texture::from_grey_srgb(2, 2, &[0; 3]),
            Err(TextureError::Size {
                need: 4,
                got: 3,
                ..
            })
        ));
        let t = checker();
        assert_eq!(t.sample(0.5, 0.5), [0.0; 3]);
        assert_eq!(t.sample(1.5, 0.5), [1.0; 3]);
        // Half-way between a black and a white texel centre: mid grey (linear).
        assert!((t.sample(1.0, 0.5)[0] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn a_ray_hits_the_face_image_where_it_was_laid() {
        let size = DVec3::new(0.4, 0.4, 0.4);
        let mut faces: [Option<FaceTexture>; 6] = Default::default();
        // The 2x2 checker covers the +x face's central 0.2 m square.
        faces[CuboidFace::PosX.index()] = Some(FaceTexture {
            texture: checker(),
            origin_m: [0.1, 0.1],
            texel_m: 0.1,
        });
        let b = TexturedBox::new(RigidTransform::IDENTITY, size, faces, [0.5; 3]).expect("valid");
        let frame = CuboidFace::PosX.frame(size);
        let look = |u: f64, v: f64| {
            let target = frame.point(u, v);
            let ray = Ray {
                origin: target + frame.normal,
                dir: -frame.normal,
            };
            b.intersect(&ray).expect("hit")
        };
        let grey = |a: [f32; 3]| {
            assert!(a.iter().all(|c| (c - a[0]).abs() < 1e-6));
            a[0]
        };
        let (t, n, a) = look(0.15, 0.15);
        assert!((t - 1.0).abs() < 1e-12 && (n - frame.normal).length() < 1e-12);
        assert!(grey(a).abs() < 1e-6);
        assert!((grey(look(0.25, 0.15).2) - 1.0).abs() < 1e-6);
        assert!((grey(look(0.15, 0.25).2) - 1.0).abs() < 1e-6);
        // Outside the image, and on a face without one: the plain albedo.
        assert_eq!(look(0.05, 0.05).2, [0.5; 3]);
        let top = Ray {
            origin: DVec3::new(0.2, 0.2, 1.0),
            dir: -DVec3::Z,
        };
        assert_eq!(b.intersect(&top).expect("hit").2, [0.5; 3]);
        assert!(matches!(
            TexturedBox::new(
                RigidTransform::IDENTITY,
                DVec3::ZERO,
                Default::default(),
                [0.5; 3]
            ),
            Err(TextureError::NotPositive { .. })
        ));
    }
}
