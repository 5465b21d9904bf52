//! exp(j 2 pi t) for a phase t in cycles, fast enough to fill per-point tables.
//!
//! `f64::sin_cos` costs tens of nanoseconds; the tables hold millions of entries per hologram.
//! A quadrant reduction plus short Taylor series in f64 is accurate to ~1e-11, far below the f32
//! the tables are stored in.

use std::f64::consts::TAU;

/// (cos, sin) of 2 pi t, t in cycles. Exact-enough for any t whose f64 value is meaningful; the
/// caller reduces large phases itself (reduction here is modulo a quarter cycle).
#[inline]
pub(crate) fn cis_cycles(t: f64) -> (f64, f64) {
    let q = (4.0 * t).round();
    // r in [-1/8, 1/8] cycles, so theta in [-pi/4, pi/4] where the series converge fast.
    let r = t - 0.25 * q;
    let th = TAU * r;
    let t2 = th * th;
    let s = th
        * (1.0
            + t2 * (-1.0 / 6.0
                + t2 * (1.0 / 120.0
                    + t2 * (-1.0 / 5040.0 + t2 * (1.0 / 362_880.0 + t2 * (-1.0 / 39_916_800.0))))));
    let c = 1.0
        + t2 * (-0.5
            + t2 * (1.0 / 24.0
                + t2 * (-1.0 / 720.0
                    + t2 * (1.0 / 40_320.0
                        + t2 * (-1.0 / 3_628_800.0 + t2 * (1.0 / 479_001_600.0))))));
    // Quarter turns: multiply by j^k.
    match (q as i64) & 3 {
        0 => (c, s),
        1 => (-s, c),
        2 => (-c, -s),
        _ => (s, -c),
    }
}

/// (cos, sin) of 2 pi r for a phase `r` already reduced (in f64) to `[-0.5, 0.5]` cycles, in f32:
/// branch-free, so that table loops vectorise. Accurate to about 1e-7, the f32 tables' own
/// rounding.
#[inline(always)]
pub(crate) fn cis_reduced_f32(r: f32) -> (f32, f32) {
    let q = (4.0 * r).round_ties_even();
    // rr in [-1/8, 1/8] cycles: theta in [-pi/4, pi/4]; the series' tails are below 3e-8 there.
    let th = std::f32::consts::TAU * (r - 0.25 * q);
    let t2 = th * th;
    let s =
        th * (1.0 + t2 * (-1.0 / 6.0 + t2 * (1.0 / 120.0 + t2 * (-1.0 / 5040.0 + t2 / 362_880.0))));
    let c = 1.0 + t2 * (-0.5 + t2 * (1.0 / 24.0 + t2 * (-1.0 / 720.0 + t2 / 40_320.0)));
    // Quarter turns: multiply by j^k (k = q mod 4, q in -2..=2).
    let k = q as i32;
    let (c, s) = if k & 1 != 0 { (-s, c) } else { (c, s) };
    if k & 2 != 0 { (-c, -s) } else { (c, s) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_f32_version_matches_std_on_reduced_phases() {
        let mut worst = 0.0f64;
        for i in -50_000..=50_000 {
            let r = i as f64 * 1e-5;
            let (c, s) = cis_reduced_f32(r as f32);
            let (s0, c0) = (TAU * r).sin_cos();
            worst = worst
                .max((f64::from(c) - c0).abs())
                .max((f64::from(s) - s0).abs());
        }
        assert!(worst < 3e-7, "worst {worst}");
    }

    #[test]
    fn matches_std() {
        let mut worst = 0.0f64;
        for i in -20_000..20_000 {
            let t = i as f64 * 0.000_731_3 + 0.01;
            let (c, s) = cis_cycles(t);
            let (s0, c0) = (TAU * t).sin_cos();
            worst = worst.max((c - c0).abs()).max((s - s0).abs());
        }
        assert!(worst < 1e-10, "worst {worst}");
    }
}
