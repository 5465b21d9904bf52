//! Point clouds: structure-of-arrays buffers, reused frame after frame.

use glam::Vec3;

/// A coloured point cloud with optional normals. Positions in metres in the frame its owner
/// names; normals unit length, or zero where unknown.
#[derive(Debug, Default, PartialEq)]
pub struct PointCloud {
    /// Positions, metres.
    pub positions: Vec<Vec3>,
    /// sRGB colour per point.
    pub colors: Vec<[u8; 3]>,
    /// Unit normals, or `Vec3::ZERO` where unknown; same length as `positions`.
    pub normals: Vec<Vec3>,
}

// By hand: the derived `clone_from` would allocate anew instead of reusing the buffers.
impl Clone for PointCloud {
    fn clone(&self) -> Self {
        Self {
            positions: self.positions.clone(),
            colors: self.colors.clone(),
            normals: self.normals.clone(),
        }
    }

    fn clone_from(&mut self, source: &Self) {
        self.positions.clone_from(&source.positions);
        self.colors.clone_from(&source.colors);
        self.normals.clone_from(&source.normals);
    }
}

impl PointCloud {
    /// An empty cloud with room for `n` points.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            positions: Vec::with_capacity(n),
            colors: Vec::with_capacity(n),
            normals: Vec::with_capacity(n),
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when the cloud holds no point.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Remove all points, keeping the allocations.
    pub fn clear(&mut self) {
        self.positions.clear();
        self.colors.clear();
        self.normals.clear();
    }

    /// Append one point.
    #[inline]
    pub fn push(&mut self, position: Vec3, color: [u8; 3], normal: Vec3) {
        self.positions.push(position);
        self.colors.push(color);
        self.normals.push(normal);
    }

    /// Axis-aligned bounding box (min, max) of the finite positions, `None` when empty.
    pub fn aabb(&self) -> Option<(Vec3, Vec3)> {
        let mut it = self.positions.iter().filter(|p| p.is_finite());
        let first = *it.next()?;
        Some(it.fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p))))
    }

    /// True when at least one normal is known.
    pub fn has_normals(&self) -> bool {
        self.normals.iter().any(|n| *n != Vec3::ZERO)
    }
}
