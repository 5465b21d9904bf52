//! How uniform a point set's density is: the coefficient of variation (std / mean) of each
//! point's local spacing, and the fraction of points in holes. The local spacing is the
//! distance to the k-th nearest other point: with k = 1 it is blind to a surface sampled
//! densely in one direction and sparsely in the other (an oblique surface seen on a depth
//! grid), which a larger k sees. Isolated points (spacing over [`ISOLATED`] x the median:
//! flying pixels and outliers that the preprocessing removes) are counted apart and left out of
//! the statistics, which they would otherwise dominate.

use crate::knn::KdTree;
use glam::Vec3;

/// Density uniformity of a point set.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DensityStats {
    /// Points measured (those with a k-th neighbour, isolated ones left out).
    pub points: usize,
    /// Fraction of the points with a k-th neighbour that are isolated.
    pub isolated_fraction: f32,
    /// Mean local spacing, metres.
    pub mean_m: f32,
    /// Median local spacing, metres.
    pub median_m: f32,
    /// Coefficient of variation of the local spacing (dimensionless; 0 = uniform).
    pub cv: f32,
    /// Fraction of points whose local spacing exceeds twice the median (holes, sparse parts).
    pub hole_fraction: f32,
}

/// A point whose spacing exceeds this many times the median is isolated.
pub const ISOLATED: f32 = 10.0;

/// Reused buffers of [`density`].
#[derive(Clone, Debug, Default)]
pub struct DensityScratch {
    tree: KdTree,
    indices: Vec<u32>,
    dist2: Vec<f32>,
    spacing: Vec<f32>,
}

/// Density uniformity of `points` (metres), local spacing = distance to the `k`-th nearest
/// other point (k in 1..=16). Zero stats for fewer than k + 1 points.
pub fn density(points: &[Vec3], k: usize, scratch: &mut DensityScratch) -> DensityStats {
    let k = k.clamp(1, crate::knn::MAX_K);
    scratch.tree.build(points);
    scratch
        .tree
        .nearest_all(points, k, &mut scratch.indices, &mut scratch.dist2);
    scratch.spacing.clear();
    scratch.spacing.extend(
        scratch
            .dist2
            .chunks_exact(k)
            .map(|d| d[k - 1].sqrt())
            .filter(|d| d.is_finite()),
    );
    let s = &mut scratch.spacing;
    if s.is_empty() {
        return DensityStats::default();
    }
    let all = s.len();
    let mid = s.len() / 2;
    let median = *s.select_nth_unstable_by(mid, f32::total_cmp).1;
    s.retain(|&x| x <= ISOLATED * median);
    let n = s.len() as f64;
    let mean = s.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = s.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
    let holes = s.iter().filter(|&&x| x > 2.0 * median).count();
    DensityStats {
        points: s.len(),
        isolated_fraction: (all - s.len()) as f32 / all as f32,
        mean_m: mean as f32,
        median_m: median,
        cv: if mean > 0.0 {
            (var.sqrt() / mean) as f32
        } else {
            0.0
        },
        hole_fraction: holes as f32 / n as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_regular_lattice_is_uniform_and_a_gap_shows() {
        let mut pts: Vec<Vec3> = (0..40)
            .flat_map(|i| (0..40).map(move |j| Vec3::new(i as f32, j as f32, 0.0) * 0.005))
            .collect();
        let mut s = DensityScratch::default();
        let d = density(&pts, 4, &mut s);
        assert_eq!((d.points, d.isolated_fraction), (1600, 0.0));
        assert!((d.median_m - 0.005).abs() < 1e-6);
        // Only the border points see farther 4th neighbours.
        assert!(d.cv < 0.2 && d.hole_fraction == 0.0, "{d:?}");
        // Half the lattice thinned to every other column and every third row.
        let on = |x: f32, m: i32| (x / 0.005).round() as i32 % m == 0;
        pts.retain(|p| p.x < 0.1 || (on(p.x, 2) && on(p.y, 3)));
        let e = density(&pts, 4, &mut s);
        assert!(e.cv > d.cv && e.hole_fraction > 0.05, "{e:?}");
        // A far point is isolated, not a hole.
        pts.push(Vec3::splat(10.0));
        let f = density(&pts, 4, &mut s);
        assert!(
            f.isolated_fraction > 0.0 && (f.cv - e.cv).abs() < 1e-6,
            "{f:?}"
        );
        assert_eq!(density(&[], 4, &mut s), DensityStats::default());
        assert_eq!(density(&[Vec3::ZERO], 4, &mut s), DensityStats::default());
    }
}
