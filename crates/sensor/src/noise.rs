//! The optional depth noise of a structured-light sensor: Gaussian depth error
//! with σ = `sigma_per_m2`·d², and random dropouts.
//!
//! Each image row draws from its own ChaCha stream keyed by (seed, tick, row),
//! three numbers per pixel whether or not it has a return (a pixel without one
//! moves the stream on by its three: [`PixelNoise::skip`]), so a frame depends on
//! the seed and the tick only: not on the thread count, nor on which pixels hit.

use crate::DepthNoise;
use rand::{Rng, RngCore, SeedableRng};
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

    /// Passes over `pixels` pixels without a return as [`PixelNoise::apply`]
    /// would (their draws are of no use to them), moving the stream on without
    /// computing those draws once a run of them spans a refill of its buffer.
    pub(crate) fn skip(&mut self, pixels: u64) {
        // Each pixel draws three f64s, each of one u64: two of the stream's u32 words.
        const WORDS_PER_PIXEL: u64 = 6;
        // ChaCha's buffer holds 64 words: fewer than 11 pixels' draws may not reach a refill, which is all a jump saves.
        if pixels < 11 {
            for _ in 0..3 * pixels {
                self.rng.next_u64();
            }
        } else {
            self.rng.set_word_pos(self.rng.get_word_pos() + u128::from(WORDS_PER_PIXEL * pixels));
        }
    }

    /// The next pixel's measured depth given its true one.
    pub(crate) fn apply(&mut self, depth: f64) -> Option<f64> {
        let drop: f64 = self.rng.random();
        let (u1, u2): (f64, f64) = (self.rng.random(), self.rng.random());
        if drop < self.params.dropout {
            return None;
        }
        // Box–Muller (only for a kept return: the logarithm and cosine are most
        // of the noise's cost); 1 − u lies in (0, 1], so the logarithm is finite.
        let gaussian = (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        Some(depth + self.params.sigma_per_m2 * depth * depth * gaussian)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `pixels` pixels without a return, each drawing its three numbers.
    fn draw_past(noise: &mut PixelNoise, pixels: u64) {
        for _ in 0..3 * pixels {
            let _: f64 = noise.rng.random();
        }
    }

    #[test]
    fn skipping_pixels_leaves_the_stream_where_drawing_them_does() {
        let params = DepthNoise { sigma_per_m2: 0.5, dropout: 0.1 };
        // Runs below, at and beyond a jump, and across one and many refills of the 64-word buffer.
        for first in [0, 1, 3, 10] {
            for pixels in [0, 1, 2, 10, 11, 12, 21, 22, 64, 65, 639, 1000] {
                let mut skipped = PixelNoise::new(params, 7, 3, 2);
                let mut drawn = PixelNoise::new(params, 7, 3, 2);
                for noise in [&mut skipped, &mut drawn] {
                    draw_past(noise, first);
                }
                skipped.skip(pixels);
                draw_past(&mut drawn, pixels);
                let next = |noise: &mut PixelNoise| (0..40).map(|_| noise.apply(2.0)).collect::<Vec<_>>();
                let (after_skip, after_draws) = (next(&mut skipped), next(&mut drawn));
                assert_eq!(after_skip, after_draws, "{pixels} pixels after {first}");
                assert!(after_skip.iter().any(Option::is_none) && after_skip.iter().any(|d| d != &Some(2.0)));
            }
        }
    }
}
