//! How close a hologram comes to another, as a viewer would judge it: the PSNR of one
//! reconstructed intensity against another; and how close one field comes to another.

use crate::Complex32;

/// Relative L2 distance of field `a` from field `b` (summed in f64): 0 when both are all
/// zero, infinite when only `b` is. Lengths that differ compare the common prefix.
pub fn relative_l2(a: &[Complex32], b: &[Complex32]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        let (dx, dy) = (
            f64::from(x.re) - f64::from(y.re),
            f64::from(x.im) - f64::from(y.im),
        );
        num += dx * dx + dy * dy;
        den += f64::from(y.re).powi(2) + f64::from(y.im).powi(2);
    }
    if den > 0.0 {
        (num / den).sqrt()
    } else if num > 0.0 {
        f64::INFINITY
    } else {
        0.0
    }
}

/// PSNR in dB of `test` against `reference` (intensities, same length): the peak is the
/// reference's largest value; `f64::INFINITY` when they are equal, 0 when the reference is all
/// dark (nothing to see) and the test is not. Lengths that differ compare the common prefix.
pub fn psnr_db(test: &[f32], reference: &[f32]) -> f64 {
    let n = test.len().min(reference.len());
    if n == 0 {
        return f64::INFINITY;
    }
    let peak = reference[..n]
        .iter()
        .fold(0.0f64, |m, &r| m.max(f64::from(r)));
    let mse = test[..n]
        .iter()
        .zip(&reference[..n])
        .map(|(&t, &r)| (f64::from(t) - f64::from(r)).powi(2))
        .sum::<f64>()
        / n as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else if peak == 0.0 {
        0.0
    } else {
        10.0 * (peak * peak / mse).log10()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_distance() {
        let z = Complex32::new(0.0, 0.0);
        let one = Complex32::new(1.0, 0.0);
        assert_eq!(relative_l2(&[z], &[z]), 0.0);
        assert_eq!(relative_l2(&[one], &[z]), f64::INFINITY);
        assert!((relative_l2(&[Complex32::new(1.1, 0.0)], &[one]) - 0.1).abs() < 1e-6);
    }

    #[test]
    fn psnr_of_known_errors() {
        let r = [1.0f32, 0.0, 0.0, 0.0];
        assert_eq!(psnr_db(&r, &r), f64::INFINITY);
        // One sample off by 0.1 of the peak over 4: MSE 0.0025, PSNR 26.02 dB.
        let t = [0.9f32, 0.0, 0.0, 0.0];
        assert!(
            (psnr_db(&t, &r) - 26.0206).abs() < 1e-3,
            "{}",
            psnr_db(&t, &r)
        );
        assert_eq!(psnr_db(&[1.0], &[0.0]), 0.0);
    }
}
