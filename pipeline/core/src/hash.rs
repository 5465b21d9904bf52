//! Hash maps keyed by integers the caller has already packed (voxel keys, vertex-pair ids):
//! the standard hasher's resistance to chosen keys costs more than the rest of such a lookup
//! and is of no use on keys that come from geometry.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// The splitmix64 finaliser of the key (xor-shifts and two multiplies): the table's index
/// bits (the low ones) depend on every bit of the key, whichever of a packed key's fields
/// varies. A lone multiply leaves the low bits blind to the high fields.
#[derive(Clone, Copy, Debug, Default)]
pub struct IntHasher(u64);

impl Hasher for IntHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_u64(&mut self, x: u64) {
        let mut z = (self.0 ^ x).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        self.0 = z ^ (z >> 31);
    }
}

/// A hash map from packed `u64` keys through [`IntHasher`].
pub type IntMap<V> = HashMap<u64, V, BuildHasherDefault<IntHasher>>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbouring_keys_spread_over_the_index_bits() {
        // Keys one voxel apart along each packed axis (21 bits each) must land in different
        // slots of a small table: the low bits of the hash decide the slot.
        let hash = |k: u64| {
            let mut h = IntHasher::default();
            h.write_u64(k);
            h.finish()
        };
        for shift in [0, 21, 42] {
            let slots: std::collections::HashSet<u64> =
                (0..64u64).map(|i| hash(i << shift) & 1023).collect();
            assert!(
                slots.len() > 56,
                "axis at bit {shift}: {} slots",
                slots.len()
            );
        }
        let mut m: IntMap<u32> = IntMap::default();
        m.insert(7, 1);
        assert_eq!(m.get(&7), Some(&1));
    }
}
