//! Radius outlier removal on the organised grid: a kept point needs enough kept points within
//! a 3D radius among its pixel window. The window stands in for a global neighbour search:
//! points close in 3D seen by one camera are close on its grid, except across occlusions,
//! where closeness in 3D is not what makes a point trustworthy anyway.

use crate::frame::{CameraFrame, Status, kept_span};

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

/// Mark [`Status::Outlier`] the kept points of `frame` with fewer than `cfg.min_neighbours`
/// neighbours (kept before this step) within the radius in their window. `scratch` holds
/// the pixels the quick test leaves open (reused: no allocation once grown). Returns the
/// pixels marked.
pub fn apply(frame: &mut CameraFrame, cfg: &OutlierConfig, scratch: &mut Vec<u32>) -> usize {
    let (w, h) = (frame.width, frame.height);
    if frame.len() != w * h || w == 0 {
        return 0;
    }
    let radius = |z: f32| {
        let r = cfg.radius_m + cfg.radius_per_m * z;
        r * r
    };
    // Points marked by this step still count, so neither the scan order nor marking the
    // open pixels only at the end changes the result.
    let counts = |s: Status| matches!(s, Status::Kept | Status::Outlier);
    let need = cfg.min_neighbours;
    let (st, pts) = (&frame.status, &frame.points);
    // The quick test: the four direct neighbours (the nearest, on a surface nearly always
    // within the radius, and in every window of half size 1 or more), without branches, over
    // each row's kept span. Enough of them settle a pixel; the rest (and the border rows and
    // columns) are left for the window scan.
    scratch.clear();
    for v in 0..h {
        let row = v * w;
        let Some((a, b)) = kept_span(&st[row..row + w]) else {
            continue;
        };
        let interior = cfg.window_half >= 1 && v >= 1 && v + 1 < h && w >= 3;
        let (qa, qb) = if interior {
            (a.max(1), b.min(w - 2))
        } else {
            (b + 1, b)
        };
        for u in (a..=b).filter(|&u| u < qa || u > qb) {
            if st[row + u] == Status::Kept {
                scratch.push((row + u) as u32);
            }
        }
        if qa > qb {
            continue;
        }
        let (lo, hi) = (row + qa, row + qb);
        let rows = st[lo - 1..=hi + 1]
            .windows(3)
            .zip(pts[lo - 1..=hi + 1].windows(3))
            .zip(st[lo - w..=hi - w].iter().zip(&pts[lo - w..=hi - w]))
            .zip(st[lo + w..=hi + w].iter().zip(&pts[lo + w..=hi + w]));
        for (j, (((s, p), up), dn)) in rows.enumerate() {
            if s[1] != Status::Kept {
                continue;
            }
            let (c, r2) = (p[1], radius(p[1].z));
            let near = |(s, q): (&Status, &glam::Vec3)| {
                (counts(*s) & (q.distance_squared(c) <= r2)) as usize
            };
            let found = near((&s[0], &p[0])) + near((&s[2], &p[2])) + near(up) + near(dn);
            if found < need {
                scratch.push((lo + j) as u32);
            }
        }
    }
    let k = cfg.window_half;
    let mut n = 0;
    for &i in scratch.iter() {
        let i = i as usize;
        let (u, v) = (i % w, i / w);
        let p = pts[i];
        let r2 = radius(p.z);
        let (v0, v1) = (v.saturating_sub(k), (v + k).min(h - 1));
        let (u0, u1) = (u.saturating_sub(k), (u + k).min(w - 1));
        let mut found = 0;
        'window: for vv in v0..=v1 {
            let row = vv * w;
            // The window's part of the row as slices: no index checks in the loop.
            let st = &frame.status[row + u0..=row + u1];
            let pts = &pts[row + u0..=row + u1];
            for (jj, (s, q)) in st.iter().zip(pts).enumerate() {
                if counts(*s) && row + u0 + jj != i && q.distance_squared(p) <= r2 {
                    found += 1;
                    if found >= need {
                        break 'window;
                    }
                }
            }
        }
        if found < need {
            frame.status[i] = Status::Outlier;
            n += 1;
        }
    }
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
        assert_eq!(apply(&mut f, &OutlierConfig::default(), &mut Vec::new()), 3);
        assert_eq!(f.status[55], Status::Outlier);
        assert_eq!(f.status[28], Status::Outlier);
        assert_eq!(f.counts().get(Status::Kept), 50);
    }

    /// A ragged, noisy surface with holes, specks and other statuses, `w` x `h`.
    fn speckled(w: usize, h: usize, seed: u32) -> CameraFrame {
        let mut rnd = crate::frame::xorshift(seed | 1);
        let mut f = CameraFrame::default();
        f.reset(0, w, h);
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let roll = rnd() % 100;
                let z = 1.0 + 0.002 * u as f32 + (rnd() % 1000) as f32 * 1e-5;
                // Some pixels far off the surface, some with other statuses.
                let z = if roll < 8 { z + 0.3 } else { z };
                f.points[i] = Vec3::new(u as f32 * 0.003, v as f32 * 0.003, z);
                f.status[i] = match roll {
                    0..=14 => Status::NoDepth,
                    15..=19 => Status::Flying,
                    _ => Status::Kept,
                };
            }
        }
        f
    }

    #[test]
    fn the_quick_test_and_the_window_scan_agree_with_a_plain_count() {
        for (w, h) in [(1, 1), (2, 7), (3, 3), (17, 9), (40, 30)] {
            for seed in [1, 7, 99] {
                for window_half in 0..=3 {
                    for min_neighbours in 0..=5 {
                        let cfg = OutlierConfig {
                            window_half,
                            min_neighbours,
                            ..OutlierConfig::default()
                        };
                        let before = speckled(w, h, seed);
                        // The plain rule on the statuses before the step.
                        let want: Vec<Status> = (0..w * h)
                            .map(|i| {
                                let (u, v) = (i % w, i / w);
                                let s = before.status[i];
                                if s != Status::Kept {
                                    return s;
                                }
                                let p = before.points[i];
                                let r = cfg.radius_m + cfg.radius_per_m * p.z;
                                let found = (0..w * h)
                                    .filter(|&j| {
                                        let (uj, vj) = (j % w, j / w);
                                        j != i
                                            && uj.abs_diff(u) <= window_half
                                            && vj.abs_diff(v) <= window_half
                                            && before.status[j] == Status::Kept
                                            && before.points[j].distance_squared(p) <= r * r
                                    })
                                    .count();
                                if found < min_neighbours {
                                    Status::Outlier
                                } else {
                                    s
                                }
                            })
                            .collect();
                        let mut f = before.clone();
                        let marked = apply(&mut f, &cfg, &mut Vec::new());
                        assert_eq!(f.status, want, "{w}x{h} seed {seed} {cfg:?}");
                        let outliers = want.iter().filter(|s| **s == Status::Outlier).count();
                        assert_eq!(marked, outliers);
                    }
                }
            }
        }
    }
}
