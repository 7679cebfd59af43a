//! Helpers shared by the unit tests.

use crate::math::{Real, Vec3};

/// SplitMix64: deterministic test inputs without a dependency on `rand`'s API.
pub(crate) struct Rng(pub(crate) u64);

impl Rng {
    /// Uniform in [0, 1].
    pub(crate) fn next(&mut self) -> Real {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as Real / u64::MAX as Real
    }

    /// Uniform in [lo, hi].
    pub(crate) fn range(&mut self, lo: Real, hi: Real) -> Real {
        lo + (hi - lo) * self.next()
    }

    /// A uniformly random unit vector (rejection sampling in the unit ball).
    pub(crate) fn unit(&mut self) -> Vec3 {
        loop {
            let v = Vec3::new(
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
            );
            if v.norm() > 0.1 && v.norm() < 1.0 {
                return v.normalize();
            }
        }
    }
}
