//! Radius outlier removal on the organised grid: a kept point needs enough kept points within
//! a 3D radius among its pixel window. The window stands in for a global neighbour search:
//! points close in 3D seen by one camera are close on its grid, except across occlusions,
//! where closeness in 3D is not what makes a point trustworthy anyway.

use super::Pixels;
use crate::frame::{CameraFrame, Status};

/// Outlier removal parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct OutlierConfig {
    /// Run the filter. Default true.
    pub enabled: bool,
    /// Half size of the pixel window (the window is (2 half + 1)^2 pixels). Default 2.
    pub window_half: usize,
    /// Fixed part of the neighbour radius, metres. Default 0.01.
    pub radius_m: f32,
    /// Part of the radius that grows with depth (the pixel footprint does): this * z metres
    /// (z in metres). Default 0.01.
    pub radius_per_m: f32,
    /// A point with fewer neighbours than this within the radius is an outlier. Default 3.
    pub min_neighbours: usize,
}

impl Default for OutlierConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            window_half: 2,
            radius_m: 0.01,
            radius_per_m: 0.01,
            min_neighbours: 3,
        }
    }
}

/// Mark [`Status::Outlier`] the kept points among `pixels` of `frame` with fewer than `cfg.min_neighbours`
/// neighbours (kept before this step) within the radius in their window. Returns the pixels
/// marked.
pub fn apply(frame: &mut CameraFrame, cfg: &OutlierConfig, pixels: Pixels) -> usize {
    let (w, h) = (frame.width, frame.height);
    if frame.len() != w * h {
        return 0;
    }
    let k = cfg.window_half;
    let mut n = 0;
    pixels.each_uv(w * h, w, |i, u, v| {
        if frame.status[i] == Status::Kept {
            let (v0, v1) = (v.saturating_sub(k), (v + k).min(h - 1));
            let p = frame.points[i];
            let r = cfg.radius_m + cfg.radius_per_m * p.z;
            let r2 = r * r;
            let (u0, u1) = (u.saturating_sub(k), (u + k).min(w - 1));
            let mut found = 0;
            'window: for vv in v0..=v1 {
                let row = vv * w;
                // The window's part of the row as slices: no index checks in the loop.
                let st = &frame.status[row + u0..=row + u1];
                let pts = &frame.points[row + u0..=row + u1];
                for (jj, (s, q)) in st.iter().zip(pts).enumerate() {
                    // Points marked by this step still count, so the scan order is irrelevant.
                    if matches!(s, Status::Kept | Status::Outlier)
                        && row + u0 + jj != i
                        && q.distance_squared(p) <= r2
                    {
                        found += 1;
                        if found >= cfg.min_neighbours {
                            break 'window;
                        }
                    }
                }
            }
            if found < cfg.min_neighbours {
                frame.status[i] = Status::Outlier;
                n += 1;
            }
        }
    });
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn isolated_points_and_small_clusters_go_surfaces_stay() {
        let mut f = CameraFrame::default();
        f.reset(0, 10, 10);
        for v in 0..10 {
            for u in 0..5 {
                f.points[v * 10 + u] = Vec3::new(u as f32 * 0.003, v as f32 * 0.003, 1.0);
                f.status[v * 10 + u] = Status::Kept;
            }
        }
        // A lone point on the grid beside the surface but 0.3 m behind it, and a pair.
        f.points[5 * 10 + 5] = Vec3::new(0.015, 0.015, 1.3);
        f.status[5 * 10 + 5] = Status::Kept;
        for u in [8, 9] {
            f.points[2 * 10 + u] = Vec3::new(u as f32 * 0.003, 0.006, 1.6);
            f.status[2 * 10 + u] = Status::Kept;
        }
        assert_eq!(apply(&mut f, &OutlierConfig::default(), Pixels::All), 3);
        assert_eq!(f.status[55], Status::Outlier);
        assert_eq!(f.status[28], Status::Outlier);
        assert_eq!(f.counts().get(Status::Kept), 50);
    }
}
