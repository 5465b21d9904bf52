//! This machine's f32 fused-multiply-add peak: a register-only loop on every thread, with the
//! widest vector unit the CPU reports at run time (AVX-512F, AVX2 + FMA, or scalar `mul_add`).
//! It is the ceiling no CGH kernel can pass; the benchmark gives every rate as a fraction of it.

use rayon::prelude::*;
use std::time::Instant;

/// Independent accumulators per loop: enough to cover the FMA latency on both FMA ports.
const ACCUMULATORS: usize = 12;
/// Loop trips per thread and trial.
const TRIPS: u64 = 20_000_000;

/// The instruction set the peak was measured with.
pub fn vector_unit() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "AVX-512F";
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return "AVX2+FMA";
        }
    }
    "scalar"
}

/// f32 flops (an FMA is two) one thread does in `TRIPS` trips; `seed` keeps the work opaque.
fn one_thread(seed: f32) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above).
            unsafe { x86::avx512(seed) };
            return (TRIPS * ACCUMULATORS as u64 * 16 * 2) as f64;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { x86::avx2(seed) };
            return (TRIPS * ACCUMULATORS as u64 * 8 * 2) as f64;
        }
    }
    scalar(seed);
    (TRIPS * ACCUMULATORS as u64 * 2) as f64
}

fn scalar(seed: f32) {
    let mut acc = [seed; ACCUMULATORS];
    let (m, a) = (
        std::hint::black_box(0.999_999f32),
        std::hint::black_box(1e-7f32),
    );
    for _ in 0..TRIPS {
        for x in &mut acc {
            *x = x.mul_add(m, a);
        }
    }
    std::hint::black_box(acc);
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{ACCUMULATORS, TRIPS};
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn avx2(seed: f32) {
        let m = _mm256_set1_ps(std::hint::black_box(0.999_999));
        let a = _mm256_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm256_set1_ps(seed); ACCUMULATORS];
        for _ in 0..TRIPS {
            for x in &mut acc {
                *x = _mm256_fmadd_ps(*x, m, a);
            }
        }
        std::hint::black_box(acc);
    }

    #[target_feature(enable = "avx512f")]
    pub(super) fn avx512(seed: f32) {
        let m = _mm512_set1_ps(std::hint::black_box(0.999_999));
        let a = _mm512_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm512_set1_ps(seed); ACCUMULATORS];
        for _ in 0..TRIPS {
            for x in &mut acc {
                *x = _mm512_fmadd_ps(*x, m, a);
            }
        }
        std::hint::black_box(acc);
    }
}

/// The f32 FMA peak of all of rayon's threads together, flop/s: the best of `trials` (a
/// ceiling: a slower trial is the machine being busy, not a lower peak).
pub fn fma_peak_flops(trials: usize) -> f64 {
    let threads = rayon::current_num_threads();
    (0..trials.max(1))
        .map(|_| {
            let t = Instant::now();
            let flops: f64 = (0..threads)
                .into_par_iter()
                .map(|i| one_thread(1.0 + i as f32 * 1e-3))
                .sum();
            flops / t.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_is_a_plausible_rate_for_the_unit_found() {
        let peak = fma_peak_flops(1);
        let threads = rayon::current_num_threads() as f64;
        // Per thread: above 1 Gflop/s (scalar at a low clock) and below the f32 ceiling of
        // the widest unit there is: 16 lanes x 2 flops per FMA x 2 AVX-512 FMA ports at 6 GHz.
        const CEILING_PER_THREAD: f64 = 16.0 * 2.0 * 2.0 * 6e9;
        assert!(
            peak / threads > 1e9 && peak / threads < CEILING_PER_THREAD,
            "{peak:.3e} ({})",
            vector_unit()
        );
    }
}
