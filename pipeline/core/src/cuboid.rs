//! The faces of a box and the 2D frame each face carries, shared by whatever draws on a box
//! (the simulator's textured box) and whatever measures what is drawn (the calibration target).
//!
//! Box frame: origin at one corner, axes along the edges, the box spans `[0, size.x] x
//! [0, size.y] x [0, size.z]` metres, z up. Each face carries an image frame as seen from
//! outside with z up: `u` to the right, `v` downwards (top faces: `v` towards -y, bottom: +y),
//! origin at the face's top-left corner, in metres, so that an image laid on the face with its
//! row 0 at `v = 0` reads the right way round from outside.

use glam::DVec3;

/// One face of a box, by its outward normal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CuboidFace {
    /// The face at x = size.x.
    PosX,
    /// The face at x = 0.
    NegX,
    /// The face at y = size.y.
    PosY,
    /// The face at y = 0.
    NegY,
    /// The top, z = size.z.
    PosZ,
    /// The bottom, z = 0.
    NegZ,
}

/// A face's image frame in the box frame: the point at face coordinates `(u, v)` metres is
/// `origin + u * u_axis + v * v_axis`, for `u` in `[0, width_m]` and `v` in `[0, height_m]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceFrame {
    /// The face's top-left corner, box frame, metres.
    pub origin: DVec3,
    /// Unit vector along the image's rows (to the right seen from outside).
    pub u_axis: DVec3,
    /// Unit vector down the image's columns.
    pub v_axis: DVec3,
    /// Outward unit normal.
    pub normal: DVec3,
    /// Extent along `u_axis`, metres.
    pub width_m: f64,
    /// Extent along `v_axis`, metres.
    pub height_m: f64,
}

impl FaceFrame {
    /// The box-frame point at face coordinates `(u, v)`, metres.
    pub fn point(&self, u_m: f64, v_m: f64) -> DVec3 {
        self.origin + self.u_axis * u_m + self.v_axis * v_m
    }

    /// Face coordinates `(u, v)` of a box-frame point (projected onto the face), metres.
    pub fn coords(&self, p: DVec3) -> (f64, f64) {
        let d = p - self.origin;
        (d.dot(self.u_axis), d.dot(self.v_axis))
    }
}

impl CuboidFace {
    /// All six, in index order.
    pub const ALL: [CuboidFace; 6] = [
        CuboidFace::PosX,
        CuboidFace::NegX,
        CuboidFace::PosY,
        CuboidFace::NegY,
        CuboidFace::PosZ,
        CuboidFace::NegZ,
    ];

    /// Position in [`Self::ALL`] (for per-face arrays).
    pub fn index(self) -> usize {
        self as usize
    }

    /// The name used in files: `+x`, `-x`, `+y`, `-y`, `+z`, `-z`.
    pub fn name(self) -> &'static str {
        ["+x", "-x", "+y", "-y", "+z", "-z"][self.index()]
    }

    /// The face named `s` (see [`Self::name`]).
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == s)
    }

    /// This face's image frame on a box of `size` metres.
    pub fn frame(self, size: DVec3) -> FaceFrame {
        let (x, y, z) = (DVec3::X, DVec3::Y, DVec3::Z);
        // (origin, u, v, normal, width, height); u x v points into the box for every face.
        let (origin, u_axis, v_axis, normal, width_m, height_m) = match self {
            CuboidFace::PosX => (DVec3::new(size.x, 0.0, size.z), y, -z, x, size.y, size.z),
            CuboidFace::NegX => (DVec3::new(0.0, size.y, size.z), -y, -z, -x, size.y, size.z),
            CuboidFace::PosY => (
                DVec3::new(size.x, size.y, size.z),
                -x,
                -z,
                y,
                size.x,
                size.z,
            ),
            CuboidFace::NegY => (DVec3::new(0.0, 0.0, size.z), x, -z, -y, size.x, size.z),
            CuboidFace::PosZ => (DVec3::new(0.0, size.y, size.z), x, -y, z, size.x, size.y),
            CuboidFace::NegZ => (DVec3::ZERO, x, y, -z, size.x, size.y),
        };
        FaceFrame {
            origin,
            u_axis,
            v_axis,
            normal,
            width_m,
            height_m,
        }
    }

    /// The face of a box of `size` metres that box-frame point `p` lies on (the nearest face).
    pub fn nearest(p: DVec3, size: DVec3) -> Self {
        let d = [
            (size.x - p.x).abs(),
            p.x.abs(),
            (size.y - p.y).abs(),
            p.y.abs(),
            (size.z - p.z).abs(),
            p.z.abs(),
        ];
        let mut best = 0;
        for i in 1..6 {
            if d[i] < d[best] {
                best = i;
            }
        }
        Self::ALL[best]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn face_frames_are_right_handed_outward_and_on_the_box() {
        let size = DVec3::new(0.5, 0.6, 0.7);
        for f in CuboidFace::ALL {
            let fr = f.frame(size);
            // Seen from outside (looking along -normal) u is right and v down: u x v = -normal.
            assert!(
                (fr.u_axis.cross(fr.v_axis) + fr.normal).length() < 1e-12,
                "{f:?}"
            );
            let centre = fr.point(fr.width_m * 0.5, fr.height_m * 0.5);
            assert!(
                (centre - size * 0.5).dot(fr.normal) > 0.0,
                "{f:?} faces outward"
            );
            for (u, v) in [(0.0, 0.0), (fr.width_m, fr.height_m), (fr.width_m, 0.0)] {
                let p = fr.point(u, v);
                assert!(p.cmpge(DVec3::splat(-1e-12)).all());
                assert!(p.cmple(size + 1e-12).all());
                let (cu, cv) = fr.coords(p);
                assert!((cu - u).abs() < 1e-12 && (cv - v).abs() < 1e-12);
            }
            assert_eq!(CuboidFace::nearest(centre, size), f);
            assert_eq!(CuboidFace::parse(f.name()), Some(f));
        }
        // Side faces keep v pointing down (an image's top row at the top of the box).
        assert_eq!(CuboidFace::PosX.frame(size).v_axis, -DVec3::Z);
    }
}
