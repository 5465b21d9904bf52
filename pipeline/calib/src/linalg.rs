//! The small dense linear algebra the solvers need: symmetric eigen-decomposition by cyclic
//! Jacobi (3x3 and 4x4), a Cholesky solve of the normal equations, and SO(3)/SE(3) updates.

use glam::{DMat3, DQuat, DVec3};
use holorig_core::transform::RigidTransform;

/// Eigenvalues (descending) and unit eigenvectors (rows, matching) of a symmetric matrix.
pub fn sym_eigen<const N: usize>(mut a: [[f64; N]; N]) -> ([f64; N], [[f64; N]; N]) {
    let mut v = [[0.0; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    // Cyclic Jacobi converges quadratically; 30 sweeps is far beyond what 4x4 ever needs.
    for _ in 0..30 {
        let off: f64 = (0..N)
            .flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let scale: f64 = (0..N).map(|i| a[i][i] * a[i][i]).sum::<f64>() + off;
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
                a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    let mut order: [usize; N] = std::array::from_fn(|i| i);
    order.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let values = std::array::from_fn(|k| a[order[k]][order[k]]);
    // Columns of v are the eigenvectors; return them as rows.
    let vectors = std::array::from_fn(|k| std::array::from_fn(|r| v[r][order[k]]));
    (values, vectors)
}

/// Solve `A x = b` for a symmetric positive definite `A` (row-major, n x n) by Cholesky, in
/// place of `a`. `None` when `A` is not positive definite (to working precision).
pub fn cholesky_solve(a: &mut [f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !d.is_finite() || d <= 0.0 {
            return None;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    let mut y = b.to_vec();
    for i in 0..n {
        for k in 0..i {
            y[i] -= a[i * n + k] * y[k];
        }
        y[i] /= a[i * n + i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            y[i] -= a[k * n + i] * y[k];
        }
        y[i] /= a[i * n + i];
    }
    y.iter().all(|v| v.is_finite()).then_some(y)
}

/// Rotation by the rotation vector `w` (axis times angle, radians).
pub fn exp_so3(w: DVec3) -> DMat3 {
    let angle = w.length();
    if angle < 1e-300 {
        return DMat3::IDENTITY;
    }
    DMat3::from_quat(DQuat::from_axis_angle(w / angle, angle))
}

/// Left update of a pose by a world-frame increment: rotation `w` (rad) about the world origin,
/// then translation `v` (m). Re-orthonormalised so that rounding never lets det drift from 1.
pub fn left_update(t: &RigidTransform, w: DVec3, v: DVec3) -> RigidTransform {
    let r = exp_so3(w);
    RigidTransform {
        rotation: orthonormalise(r * t.rotation),
        translation_m: r * t.translation_m + v,
    }
}

/// The nearest rotation by way of a unit quaternion.
pub fn orthonormalise(m: DMat3) -> DMat3 {
    DMat3::from_quat(DQuat::from_mat3(&m).normalize())
}

/// Angle of a rotation, radians in [0, pi].
pub fn rotation_angle(r: DMat3) -> f64 {
    let c = 0.5 * (r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0);
    c.clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobi_diagonalises_and_sorts() {
        let a = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 1.0]];
        let (vals, vecs) = sym_eigen(a);
        assert!(vals[0] >= vals[1] && vals[1] >= vals[2]);
        for k in 0..3 {
            for i in 0..3 {
                let av: f64 = (0..3).map(|j| a[i][j] * vecs[k][j]).sum();
                assert!((av - vals[k] * vecs[k][i]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn cholesky_solves_and_refuses_indefinite() {
        let mut a = vec![4.0, 2.0, 2.0, 3.0];
        let x = cholesky_solve(&mut a, &[2.0, 1.0], 2).expect("spd");
        assert!((4.0 * x[0] + 2.0 * x[1] - 2.0).abs() < 1e-12);
        assert!((2.0 * x[0] + 3.0 * x[1] - 1.0).abs() < 1e-12);
        let mut b = vec![1.0, 2.0, 2.0, 1.0];
        assert!(cholesky_solve(&mut b, &[1.0, 1.0], 2).is_none());
    }
}
