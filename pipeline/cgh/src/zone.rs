//! Pixel ranges of a point's Fresnel Nyquist zone along one axis.

/// Coordinate of pixel `i` on an axis of `n` pixels, metres. Must be the one expression used
/// everywhere a pixel's position enters a zone decision, so that the fast path and the reference
/// agree on every edge pixel.
#[inline]
pub(crate) fn coord(i: usize, n: u32, pitch_m: f64) -> f64 {
    (i as f64 - f64::from(n) / 2.0) * pitch_m
}

/// The half-open pixel range `[lo, hi)` of pixels `i` in `0..n` with
/// `|coord(i) - centre_m| <= half_m`, or `None` when it is empty.
pub(crate) fn axis_range(
    centre_m: f64,
    half_m: f64,
    n: u32,
    pitch_m: f64,
) -> Option<(usize, usize)> {
    let inside = |i: usize| (coord(i, n, pitch_m) - centre_m).abs() <= half_m;
    let half_n = f64::from(n) / 2.0;
    // Candidate bounds from the inverse map, clamped before the integer cast so that far-away
    // points cannot overflow; then nudged with the exact predicate to undo rounding.
    let clamp = |f: f64| f.clamp(-1.0, f64::from(n)) as i64;
    let mut lo = clamp(((centre_m - half_m) / pitch_m + half_n).ceil());
    let mut hi = clamp(((centre_m + half_m) / pitch_m + half_n).floor());
    let n = i64::from(n);
    lo = lo.max(0);
    hi = hi.min(n - 1);
    if lo > hi + 1 {
        // Far outside or empty; a nudge could not rescue more than one pixel.
        lo = hi + 1;
    }
    while lo > 0 && inside((lo - 1) as usize) {
        lo -= 1;
    }
    while lo <= hi && !inside(lo as usize) {
        lo += 1;
    }
    while hi + 1 < n && inside((hi + 1) as usize) {
        hi += 1;
    }
    while hi >= lo && !inside(hi as usize) {
        hi -= 1;
    }
    if lo > hi {
        None
    } else {
        Some((lo as usize, hi as usize + 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force() {
        let p = 8e-6;
        for &(c, h, n) in &[
            (0.0, 40.6 * p, 256u32),
            (0.0, 40.0 * p, 256),
            (1e-3, 1e-4, 255),
            (-1.0, 1e-4, 256),
            (1.0, 1e-4, 256),
            (0.0, 1.0, 16),
            (3.3e-4, 0.0, 256),
            (128.0 * p, 0.0, 256),
            (-1.1e-3, 0.1e-3, 256),
        ] {
            let brute: Vec<usize> = (0..n as usize)
                .filter(|&i| (coord(i, n, p) - c).abs() <= h)
                .collect();
            let got = axis_range(c, h, n, p);
            match got {
                None => assert!(brute.is_empty(), "{c} {h} {n}"),
                Some((lo, hi)) => {
                    assert_eq!(brute.first().copied(), Some(lo), "{c} {h} {n}");
                    assert_eq!(brute.last().copied(), Some(hi - 1), "{c} {h} {n}");
                    assert_eq!(brute.len(), hi - lo);
                }
            }
        }
    }
}
