//! Occlusion culling with a splatted orthographic z-buffer.
//!
//! The viewer looks along +z through the hologram plane, so a point is hidden when another
//! surface lies in front of it (smaller z) along the same line of sight. Each point is projected
//! orthographically onto a grid of square cells on the hologram plane and writes its depth into
//! its cell and the cells around it (the splat, which covers the gaps between the sparse samples
//! of a surface); a point is kept when it is within a depth tolerance of the nearest depth in its
//! own cell. Orthographic projection is exact for the on-axis viewer the CGH assumes and a fair
//! approximation over the small angles a hologram's aperture subtends.

use std::collections::HashMap;

use crate::{CghError, CghPoint, check_points};

/// Dense z-buffers up to this many cells; sparser clouds over larger areas use a hash map.
const MAX_DENSE_CELLS: usize = 1 << 24;

/// Largest cell index magnitude.
const MAX_CELL: f64 = (1u64 << 40) as f64;

/// Parameters of the splatted z-buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OcclusionCull {
    /// Side of one z-buffer cell on the hologram plane, metres. About the spacing of the cloud's
    /// points: much smaller and the back shows through the front's gaps, much larger and the
    /// silhouettes of near objects spread.
    pub cell_m: f64,
    /// A point is kept when its depth exceeds the nearest depth splatted into its cell by at most
    /// this, metres. Must exceed the depth a visible surface spans across one splat (its slope
    /// times the splat's width), or tilted surfaces cull themselves.
    pub depth_tolerance_m: f64,
    /// Each point writes its depth into the `(2 r + 1)^2` cells centred on its own, so a surface
    /// with gaps of up to about `r` cells still hides what lies behind it.
    pub splat_radius: u32,
}

impl OcclusionCull {
    /// Cells of `k` hologram pixels of pitch `pitch_m` metres, a tolerance of two cells (a
    /// surface tilted 45 degrees changes depth by one cell per cell) and a splat radius of 1.
    pub fn for_pitch(pitch_m: f64, k: f64) -> Self {
        let cell_m = pitch_m * k;
        Self {
            cell_m,
            depth_tolerance_m: 2.0 * cell_m,
            splat_radius: 1,
        }
    }

    /// Marks which of `points` are visible: `visible` is cleared and refilled, one flag per
    /// point. Returns the number culled. The amplitudes play no part.
    ///
    /// Errors: a cell or tolerance that is not a positive finite number (respectively not a
    /// finite non-negative one), or a point that [`crate::FresnelCgh::compute`] would refuse
    /// (non-finite, z <= 0, negative amplitude; the first such index).
    pub fn visible(&self, points: &[CghPoint], visible: &mut Vec<bool>) -> Result<usize, CghError> {
        self.visible_with(points, &mut CullBuffers::default(), visible)
    }

    /// [`OcclusionCull::visible`] with its z-buffer and cell list kept in `buffers`, so that a
    /// warm call on no more points over no larger an area allocates nothing.
    pub fn visible_with(
        &self,
        points: &[CghPoint],
        buffers: &mut CullBuffers,
        visible: &mut Vec<bool>,
    ) -> Result<usize, CghError> {
        let ok = self.cell_m.is_finite()
            && self.cell_m > 0.0
            && self.depth_tolerance_m.is_finite()
            && self.depth_tolerance_m >= 0.0;
        if !ok {
            return Err(CghError::BadCull {
                cell_m: self.cell_m,
                tolerance_m: self.depth_tolerance_m,
            });
        }
        check_points(points)?;
        visible.clear();
        if points.is_empty() {
            return Ok(0);
        }
        // Cell indices, clamped so that no later sum overflows: points beyond 2^40 cells (far
        // outside any hologram's view) share the edge cells.
        let index = |t: f64| (t / self.cell_m).floor().clamp(-MAX_CELL, MAX_CELL) as i64;
        let CullBuffers {
            cells,
            dense,
            sparse,
        } = buffers;
        cells.clear();
        cells.extend(points.iter().map(|p| (index(p.x_m), index(p.y_m))));
        let r = i64::from(self.splat_radius.min(1 << 16));
        let (mut lo, mut hi) = (cells[0], cells[0]);
        for &(cx, cy) in cells.iter() {
            lo = (lo.0.min(cx), lo.1.min(cy));
            hi = (hi.0.max(cx), hi.1.max(cy));
        }
        // Span of the grid including the splat margin (indices are within 2^40, r within 2^16).
        let nx = hi.0 - lo.0 + 1 + 2 * r;
        let ny = hi.1 - lo.1 + 1 + 2 * r;
        let mut zbuf = if nx
            .checked_mul(ny)
            .is_some_and(|n| n <= MAX_DENSE_CELLS as i64)
        {
            dense.clear();
            dense.resize((nx * ny) as usize, f64::INFINITY);
            ZBuffer::Dense {
                x0: lo.0 - r,
                y0: lo.1 - r,
                nx: nx as usize,
                z: dense,
            }
        } else {
            sparse.clear();
            ZBuffer::Sparse(sparse)
        };
        for (p, &(cx, cy)) in points.iter().zip(cells.iter()) {
            for dy in -r..=r {
                for dx in -r..=r {
                    zbuf.splat(cx + dx, cy + dy, p.z_m);
                }
            }
        }
        let mut culled = 0;
        visible.extend(points.iter().zip(cells.iter()).map(|(p, &(cx, cy))| {
            let keep = p.z_m <= zbuf.nearest(cx, cy) + self.depth_tolerance_m;
            culled += usize::from(!keep);
            keep
        }));
        Ok(culled)
    }
}

/// The working buffers of [`OcclusionCull::visible_with`].
#[derive(Debug, Default)]
pub struct CullBuffers {
    cells: Vec<(i64, i64)>,
    dense: Vec<f64>,
    sparse: HashMap<(i64, i64), f64>,
}

/// The nearest depth per cell.
enum ZBuffer<'a> {
    /// A rectangle of cells from (x0, y0), `nx` per row.
    Dense {
        x0: i64,
        y0: i64,
        nx: usize,
        z: &'a mut Vec<f64>,
    },
    /// Only the cells touched.
    Sparse(&'a mut HashMap<(i64, i64), f64>),
}

impl ZBuffer<'_> {
    fn splat(&mut self, cx: i64, cy: i64, z: f64) {
        match self {
            Self::Dense { x0, y0, nx, z: buf } => {
                // Every splatted cell is inside the rectangle by construction.
                let k = (cy - *y0) as usize * *nx + (cx - *x0) as usize;
                if let Some(d) = buf.get_mut(k) {
                    *d = d.min(z);
                }
            }
            Self::Sparse(map) => {
                let d = map.entry((cx, cy)).or_insert(f64::INFINITY);
                *d = d.min(z);
            }
        }
    }

    fn nearest(&self, cx: i64, cy: i64) -> f64 {
        match self {
            Self::Dense { x0, y0, nx, z } => z
                .get((cy - *y0) as usize * *nx + (cx - *x0) as usize)
                .copied()
                .unwrap_or(f64::INFINITY),
            Self::Sparse(map) => map.get(&(cx, cy)).copied().unwrap_or(f64::INFINITY),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x: f64, y: f64, z: f64) -> CghPoint {
        CghPoint {
            x_m: x,
            y_m: y,
            z_m: z,
            amplitude: 1.0,
        }
    }

    /// A square plane of points at depth `z`, `n` x `n` at `step` metres, centred on the axis.
    fn plane(n: usize, step: f64, z: f64) -> Vec<CghPoint> {
        let c = (n as f64 - 1.0) / 2.0;
        (0..n * n)
            .map(|k| pt(((k % n) as f64 - c) * step, ((k / n) as f64 - c) * step, z))
            .collect()
    }

    #[test]
    fn hidden_point_is_culled_visible_ones_kept() {
        let cull = OcclusionCull::for_pitch(8e-6, 8.0);
        // Front plane at 50 mm, spacing 1.5 cells (gaps the splat must close).
        let mut pts = plane(20, 1.5 * cull.cell_m, 0.05);
        let n = pts.len();
        pts.push(pt(0.3 * cull.cell_m, 0.2 * cull.cell_m, 0.06)); // behind the plane
        pts.push(pt(100.0 * cull.cell_m, 0.0, 0.07)); // behind, but off to the side
        pts.push(pt(0.0, 0.0, 0.04)); // in front of the plane
        let mut vis = Vec::new();
        let culled = cull.visible(&pts, &mut vis).expect("valid");
        assert_eq!(vis.len(), pts.len());
        assert!(!vis[n], "the point behind the plane is hidden");
        assert!(vis[n + 1], "the point beside the plane is seen");
        assert!(vis[n + 2], "the point in front is seen");
        // The point in front hides the plane points whose cells its splat covers (at most 3x3
        // cells' worth), no more.
        let hidden_plane = vis[..n].iter().filter(|v| !**v).count();
        assert!((1..=9).contains(&hidden_plane), "{hidden_plane}");
        assert_eq!(culled, hidden_plane + 1);
    }

    #[test]
    fn tolerance_keeps_a_tilted_surface() {
        let cull = OcclusionCull::for_pitch(8e-6, 4.0);
        // A 30-degree tilted strip, sampled at half a cell: all of it faces the viewer.
        let step = 0.5 * cull.cell_m;
        let pts: Vec<CghPoint> = (0..200)
            .map(|i| pt(i as f64 * step, 0.0, 0.05 + i as f64 * step * 0.577))
            .collect();
        let mut vis = Vec::new();
        assert_eq!(cull.visible(&pts, &mut vis).expect("valid"), 0);
        // With no tolerance the same strip culls itself.
        let strict = OcclusionCull {
            depth_tolerance_m: 0.0,
            ..cull
        };
        assert!(strict.visible(&pts, &mut vis).expect("valid") > 100);
    }

    #[test]
    fn sparse_buffer_agrees_with_dense() {
        let cull = OcclusionCull::for_pitch(8e-6, 8.0);
        let mut pts = plane(10, cull.cell_m, 0.05);
        pts.push(pt(0.0, 0.0, 0.06));
        let mut dense = Vec::new();
        cull.visible(&pts, &mut dense).expect("valid");
        // A far-away extra point forces the hash map.
        pts.push(pt(1e3, 1e3, 0.05));
        let mut sparse = Vec::new();
        cull.visible(&pts, &mut sparse).expect("valid");
        assert_eq!(&sparse[..dense.len()], &dense[..]);
        assert!(!dense[100]);
    }

    #[test]
    fn bad_input_is_refused() {
        let mut vis = Vec::new();
        let bad = OcclusionCull {
            cell_m: 0.0,
            depth_tolerance_m: 1.0,
            splat_radius: 1,
        };
        assert!(matches!(
            bad.visible(&[pt(0.0, 0.0, 0.1)], &mut vis),
            Err(CghError::BadCull { .. })
        ));
        let cull = OcclusionCull::for_pitch(8e-6, 8.0);
        assert!(matches!(
            cull.visible(&[pt(0.0, 0.0, 0.1), pt(f64::NAN, 0.0, 0.1)], &mut vis),
            Err(CghError::NonFinitePoint { index: 1, .. })
        ));
        assert_eq!(cull.visible(&[], &mut vis), Ok(0));
        assert!(vis.is_empty());
        // Absurd but finite coordinates: no overflow, a sensible answer.
        let far = [
            pt(-1e300, 1e300, 0.1),
            pt(-1e300, 1e300, 0.2),
            pt(1e300, 0.0, 0.3),
        ];
        assert_eq!(cull.visible(&far, &mut vis), Ok(1));
        assert_eq!(vis, [true, false, true]);
    }
}
