//! The optional depth noise of a structured-light sensor: Gaussian depth error
//! with σ = `sigma_per_m2`·d², and random dropouts.
//!
//! Each image row draws from its own ChaCha stream keyed by (seed, tick, row),
//! three numbers per pixel whether or not it has a return, so a frame depends on
//! the seed and the tick only: not on the thread count, nor on which pixels hit.

use crate::DepthNoise;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Debug)]
pub(crate) struct PixelNoise {
    params: DepthNoise,
    rng: ChaCha8Rng,
}

impl PixelNoise {
    pub(crate) fn new(params: DepthNoise, seed: u64, tick: u64, row: u32) -> Self {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        key[8..16].copy_from_slice(&tick.to_le_bytes());
        key[16..24].copy_from_slice(&u64::from(row).to_le_bytes());
        key[24..].copy_from_slice(b"sensor\0\0");
        Self { params, rng: ChaCha8Rng::from_seed(key) }
    }

    /// The next pixel's measured depth given its true one.
    pub(crate) fn apply(&mut self, depth: Option<f64>) -> Option<f64> {
        let drop: f64 = self.rng.random();
        let (u1, u2): (f64, f64) = (self.rng.random(), self.rng.random());
        let depth = depth?;
        if drop < self.params.dropout {
            return None;
        }
        // Box–Muller (only for a kept return: the logarithm and cosine are most
        // of the noise's cost); 1 − u lies in (0, 1], so the logarithm is finite.
        let gaussian = (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        Some(depth + self.params.sigma_per_m2 * depth * depth * gaussian)
    }
}
