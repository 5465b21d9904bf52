//! Rigid transforms in f64 (poses are always computed in double precision).

use glam::{DMat3, DVec3, Vec3};

/// `p' = rotation * p + translation_m`. Maps points from a source frame into a target frame;
/// the names of the fields that hold one say which (e.g. `camera_to_world`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidTransform {
    /// Proper rotation (det = +1).
    pub rotation: DMat3,
    /// Translation in metres.
    pub translation_m: DVec3,
}

impl Default for RigidTransform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl RigidTransform {
    /// The identity.
    pub const IDENTITY: Self = Self {
        rotation: DMat3::IDENTITY,
        translation_m: DVec3::ZERO,
    };

    /// From a row-major 3x3 rotation and a translation in metres (the Azure Kinect's layout).
    pub fn from_row_major(r: [f64; 9], t_m: [f64; 3]) -> Self {
        // glam is column-major: the transpose of the row-major reading.
        let rotation = DMat3::from_cols_array(&r).transpose();
        Self {
            rotation,
            translation_m: DVec3::from_array(t_m),
        }
    }

    /// Rotation as a row-major array.
    pub fn rotation_row_major(&self) -> [f64; 9] {
        self.rotation.transpose().to_cols_array()
    }

    /// A camera pose from its position and the point it looks at, in the Azure Kinect camera
    /// convention (x right, y down, z forward). `up` is the world's up direction. Returns the
    /// camera-to-world transform, or `None` when `up` is parallel to the viewing direction.
    pub fn look_at(eye_m: DVec3, target_m: DVec3, up: DVec3) -> Option<Self> {
        let z = (target_m - eye_m).try_normalize()?;
        let y = (-up).reject_from(z).try_normalize()?;
        let x = y.cross(z);
        Some(Self {
            rotation: DMat3::from_cols(x, y, z),
            translation_m: eye_m,
        })
    }

    /// Apply to a point.
    #[inline]
    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation_m
    }

    /// Apply to a direction (rotation only).
    #[inline]
    pub fn apply_vector(&self, v: DVec3) -> DVec3 {
        self.rotation * v
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self {
            rotation: rt,
            translation_m: -(rt * self.translation_m),
        }
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation_m: self.rotation * other.translation_m + self.translation_m,
        }
    }

    /// An f32 copy for bulk point transforms (rotation columns, translation).
    pub fn to_f32(&self) -> ([Vec3; 3], Vec3) {
        (
            [
                self.rotation.x_axis.as_vec3(),
                self.rotation.y_axis.as_vec3(),
                self.rotation.z_axis.as_vec3(),
            ],
            self.translation_m.as_vec3(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_z_at_target_with_y_down() {
        let t = RigidTransform::look_at(
            DVec3::new(2.0, 0.0, 1.0),
            DVec3::new(0.0, 0.0, 1.0),
            DVec3::Z,
        )
        .expect("valid pose");
        let fwd = t.apply_vector(DVec3::Z);
        assert!((fwd - DVec3::new(-1.0, 0.0, 0.0)).length() < 1e-12);
        let down = t.apply_vector(DVec3::Y);
        assert!((down - DVec3::new(0.0, 0.0, -1.0)).length() < 1e-12);
        assert!((t.rotation.determinant() - 1.0).abs() < 1e-12);
        let p = DVec3::new(0.3, -0.2, 0.9);
        let back = t.inverse().apply(t.apply(p));
        assert!((back - p).length() < 1e-12);
    }

    #[test]
    fn row_major_round_trip() {
        let r = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let t = RigidTransform::from_row_major(r, [1.0, 2.0, 3.0]);
        assert_eq!(t.rotation_row_major(), r);
        // Row 0 is (0, -1, 0): x' = -y.
        let p = t.apply(DVec3::new(0.0, 1.0, 0.0));
        assert!((p - DVec3::new(0.0, 2.0, 3.0)).length() < 1e-12);
    }
}
