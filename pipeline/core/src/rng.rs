//! A small seeded PRNG (xoshiro256++ seeded through SplitMix64).
//!
//! Our own so that the synthetic rig's bytes depend only on the seed, never on a dependency's
//! version.

/// Deterministic random number generator.
#[derive(Clone, Debug)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator whose whole sequence is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut st = seed;
        let s = [
            splitmix(&mut st),
            splitmix(&mut st),
            splitmix(&mut st),
            splitmix(&mut st),
        ];
        Self { s }
    }

    /// A generator for one independent stream derived from `seed` and `stream` (e.g. a camera
    /// index and a frame number), so streams can be drawn in any order.
    pub fn for_stream(seed: u64, stream: &[u64]) -> Self {
        let mut st = seed ^ 0x5851_F42D_4C95_7F2D;
        let mut h = splitmix(&mut st);
        for &x in stream {
            let mut t = h ^ x.wrapping_mul(0xA076_1D64_78BD_642F);
            h = splitmix(&mut t);
        }
        Self::new(h)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = (self.s[0].wrapping_add(self.s[3]))
            .rotate_left(23)
            .wrapping_add(self.s[0]);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Cheap approximately normal deviate (mean 0, variance 1): the scaled sum of four 16-bit
    /// uniforms (Irwin-Hall), bounded to +-3.46. For sensor noise where millions are needed.
    pub fn approx_gaussian(&mut self) -> f64 {
        let x = self.next_u64();
        let s = (x & 0xFFFF) + ((x >> 16) & 0xFFFF) + ((x >> 32) & 0xFFFF) + (x >> 48);
        // Sum of four U(0,1): mean 2, variance 1/3.
        (s as f64 / 65536.0 - 2.0) * 3f64.sqrt()
    }

    /// Puts `items` in a random order (Fisher-Yates): every order equally likely, up to the
    /// 2^-64 bias of reducing a 64-bit draw to the range.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            // The high half of a 64 x 64 product: a draw in 0..=i without a division.
            let j = ((u128::from(self.next_u64()) * (i as u128 + 1)) >> 64) as usize;
            items.swap(i, j);
        }
    }

    /// Standard normal deviate (Box-Muller; one of the pair is discarded to keep the state simple).
    pub fn gaussian(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shuffle_is_a_seeded_permutation_that_moves_items_everywhere() {
        let mut v: Vec<usize> = (0..1000).collect();
        Rng::new(3).shuffle(&mut v);
        let mut w: Vec<usize> = (0..1000).collect();
        Rng::new(3).shuffle(&mut w);
        assert_eq!(v, w, "same seed, same order");
        let mut sorted = v.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..1000).collect::<Vec<_>>(), "a permutation");
        // A prefix of the order is a sample of the whole range, not of its start.
        let head = &v[..100];
        assert!(head.iter().filter(|&&i| i >= 500).count() > 30, "{head:?}");
        assert!(v.iter().zip(0..).filter(|(a, b)| **a == *b).count() < 10);
    }

    #[test]
    fn same_seed_same_sequence_and_streams_differ() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        let x = Rng::for_stream(7, &[1, 2]).next_u64();
        let y = Rng::for_stream(7, &[2, 1]).next_u64();
        assert_ne!(x, y);
    }

    #[test]
    fn gaussian_moments() {
        let mut r = Rng::new(1);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let g = r.gaussian();
            s += g;
            s2 += g * g;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
    }
}
