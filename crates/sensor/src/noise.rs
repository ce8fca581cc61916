//! The optional depth noise of a structured-light sensor: Gaussian depth error
//! with σ = `sigma_per_m2`·d², and random dropouts.
//!
//! Each image row draws from its own ChaCha stream keyed by (seed, tick, row),
//! three numbers per pixel whether or not it has a return (a run of pixels
//! without one moves the stream on by theirs), so a frame depends on the seed
//! and the tick only: not on the thread count, nor on which pixels hit.
//!
//! A kept return's Gaussian is Box–Muller's, whose logarithm and cosine from
//! libm were most of the camera's time at 640 × 480.
//! [`PixelNoise::apply_row`] takes them from inline polynomials instead,
//! within [`GAUSSIAN_ERROR`] of libm's, and keeps the result only when every
//! depth that close stores the same pixel (one f32, the same side of each
//! range limit); otherwise, about once in ten million pixels, it takes libm's.
//! So its pixels are those of [`PixelNoise::apply_row_reference`], libm's
//! throughout, bit for bit.

use std::f64::consts::{FRAC_2_PI, TAU};
use std::ops::RangeInclusive;

use crate::DepthNoise;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A bound on |fast − libm| for the Gaussian of Box–Muller (absolute). Both
/// logarithms and both cosines are within about an ulp of the true value, and
/// √(−2 ln(1 − u)) ≤ 8.6 for the draws' u < 1 − 2⁻⁵³, so the two Gaussians
/// differ by under 10⁻¹⁴ (the tests measure 4·10⁻¹⁵ at most): this is a
/// hundredfold margin over that, and still so small that a pixel falls back
/// to libm about once in millions.
pub(crate) const GAUSSIAN_ERROR: f64 = 1e-12;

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

    /// Passes over `pixels` pixels without a return as their draws would
    /// (which are of no use to them), moving the stream on without computing
    /// those draws once a run of them spans a refill of its buffer.
    fn skip(&mut self, pixels: u64) {
        // ChaCha's buffer holds 64 words: fewer than 11 pixels' draws may not reach a refill, which is all a jump saves.
        if pixels < 11 {
            for _ in 0..DRAWS_PER_PIXEL as u64 * pixels {
                self.rng.next_u64();
            }
        } else {
            // Each draw is one u64: two of the stream's u32 words.
            self.rng.set_word_pos(self.rng.get_word_pos() + u128::from(2 * DRAWS_PER_PIXEL as u64 * pixels));
        }
    }

    /// What each pixel of a row stores, given its true depth (`None`: no
    /// return, which stores nothing and moves the stream on): its measured
    /// depth if it did not drop out and lies in `range`. The row's draws are
    /// taken a run of returns at a time, and its Gaussians in one loop (each
    /// is a long chain of dependent operations, which only a loop of them
    /// overlaps), from the inline logarithm and cosine, checked against
    /// libm's as the module says.
    pub(crate) fn apply_row(
        &mut self,
        depths: &[Option<f64>],
        range: &RangeInclusive<f64>,
        stored_depths: &mut [Option<f32>],
        scratch: &mut RowScratch,
    ) {
        let RowScratch { draws, kept, uniforms, gaussians } = scratch;
        draws.resize(DRAWS_PER_PIXEL * depths.len(), 0);
        let mut u = 0;
        while u < depths.len() {
            let unseen = depths[u..].iter().take_while(|d| d.is_none()).count();
            let returns = depths[u + unseen..].iter().take_while(|d| d.is_some()).count();
            self.skip(unseen as u64);
            u += unseen;
            self.rng.fill(&mut draws[DRAWS_PER_PIXEL * u..DRAWS_PER_PIXEL * (u + returns)]);
            u += returns;
        }
        kept.clear();
        let [first, second] = uniforms;
        first.clear();
        second.clear();
        for (u, (depth, stored_depth)) in depths.iter().zip(stored_depths.iter_mut()).enumerate() {
            *stored_depth = None;
            let draw = &draws[DRAWS_PER_PIXEL * u..DRAWS_PER_PIXEL * (u + 1)];
            if depth.is_some() && uniform(draw[0]) >= self.params.dropout {
                kept.push(u as u32);
                first.push(uniform(draw[1]));
                second.push(uniform(draw[2]));
            }
        }
        // Over contiguous uniforms, the compiler runs this loop two lanes at a
        // time (through the draws by pixel, it did not).
        gaussians.clear();
        gaussians.extend(first.iter().zip(second.iter()).map(|(&u1, &u2)| gaussian_fast(u1, u2)));
        for (k, (&u, &gaussian)) in kept.iter().zip(gaussians.iter()).enumerate() {
            let u = u as usize;
            let Some(depth) = depths[u] else { continue };
            let spread = self.params.sigma_per_m2 * depth * depth;
            let error = spread * gaussian;
            let measured = depth + error;
            // Every rounding between here and libm's measured depth is within
            // an ulp of `error` or `measured`; four of each more than covers them.
            let margin = spread.abs() * GAUSSIAN_ERROR + 4.0 * f64::EPSILON * (error.abs() + measured.abs());
            stored_depths[u] = if stores_alike(measured - margin, measured + margin, range) {
                stored(measured, range)
            } else {
                stored(depth + spread * gaussian_reference(first[k], second[k]), range)
            };
        }
    }

    /// [`Self::apply_row`] pixel by pixel, each drawing its three numbers in
    /// turn, with libm's logarithm and cosine: the reference.
    pub(crate) fn apply_row_reference(
        &mut self,
        depths: &[Option<f64>],
        range: &RangeInclusive<f64>,
        stored_depths: &mut [Option<f32>],
    ) {
        for (depth, stored_depth) in depths.iter().zip(stored_depths.iter_mut()) {
            *stored_depth = depth.and_then(|depth| self.apply_reference(depth, range));
            if depth.is_none() {
                self.skip(1);
            }
        }
    }

    /// What the next pixel, whose true depth is `depth`, stores under the
    /// noise, with libm's logarithm and cosine.
    fn apply_reference(&mut self, depth: f64, range: &RangeInclusive<f64>) -> Option<f32> {
        let drop: f64 = self.rng.random();
        let (u1, u2): (f64, f64) = (self.rng.random(), self.rng.random());
        if drop < self.params.dropout {
            return None;
        }
        stored(depth + self.params.sigma_per_m2 * depth * depth * gaussian_reference(u1, u2), range)
    }
}

/// The buffers of [`PixelNoise::apply_row`], kept by each worker from row to
/// row.
#[derive(Debug, Default)]
pub(crate) struct RowScratch {
    /// Each pixel's draws, as the stream gave them.
    draws: Vec<u64>,
    /// The pixels with a return that did not drop out.
    kept: Vec<u32>,
    /// Their Box–Muller uniforms, the first and the second.
    uniforms: [Vec<f64>; 2],
    /// Their Gaussians.
    gaussians: Vec<f64>,
}

/// A pixel's draws: whether it drops out, then Box–Muller's two uniforms.
const DRAWS_PER_PIXEL: usize = 3;

/// The uniform in [0, 1) that `rand` makes of a draw (its `StandardUniform`
/// for f64: the top 53 bits, scaled).
#[inline]
fn uniform(draw: u64) -> f64 {
    (draw >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The depth a pixel stores for a measured one: as f32, if within the range.
#[inline]
pub(crate) fn stored(measured: f64, range: &RangeInclusive<f64>) -> Option<f32> {
    range.contains(&measured).then_some(measured as f32)
}

/// True only if every depth in `[lo, hi]` stores the same pixel ([`stored`]):
/// storing is monotone in the depth (each range limit's test, and rounding to
/// f32), so it is enough that the ends pass the same tests and, if they are
/// in range, round to the same f32. NaN never passes.
#[inline]
fn stores_alike(lo: f64, hi: f64, range: &RangeInclusive<f64>) -> bool {
    let (min, max) = (*range.start(), *range.end());
    let same_tests = (lo >= min) == (hi >= min) && (lo <= max) == (hi <= max);
    same_tests && !lo.is_nan() && !hi.is_nan() && (!range.contains(&lo) || lo as f32 == hi as f32)
}

/// Box–Muller's Gaussian from libm; 1 − u1 lies in (0, 1], so the logarithm
/// is finite.
fn gaussian_reference(u1: f64, u2: f64) -> f64 {
    (-2.0 * (1.0 - u1).ln()).sqrt() * (TAU * u2).cos()
}

/// [`gaussian_reference`] from the inline logarithm and cosine.
#[inline]
fn gaussian_fast(u1: f64, u2: f64) -> f64 {
    (-2.0 * ln_unit(1.0 - u1)).sqrt() * cos_turn(TAU * u2)
}

/// cos x for x in [0, 2π], within an ulp or so: x less the nearest multiple q
/// of π/2 (with π/2 in two parts, the first of 33 bits, so that q·(π/2)₁ and
/// its difference from x are exact), then fdlibm's minimax polynomials for
/// sine and cosine on [−π/4, π/4], chosen by q without a branch (q is as
/// random as the draw: a branch was mispredicted half the time and cost more
/// than libm's cosine).
#[inline]
fn cos_turn(x: f64) -> f64 {
    debug_assert!((0.0..=TAU).contains(&x), "{x}");
    const HALF_PI_HI: f64 = 1.570_796_326_734_125_6;
    const HALF_PI_LO: f64 = 6.077_100_506_506_192e-11;
    // Adding 1.5·2⁵² rounds a value below 2⁵¹ to the nearest integer.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let shifted = x * FRAC_2_PI + ROUND;
    // The integer q, in the low bits of the shifted value's mantissa.
    let quadrant = shifted.to_bits() & 3;
    let q = shifted - ROUND;
    let r = (x - q * HALF_PI_HI) - q * HALF_PI_LO;
    let z = r * r;
    let sin = r + r
        * z
        * (-1.666_666_666_666_663_2e-1
            + z * (8.333_333_333_322_49e-3
                + z * (-1.984_126_982_985_795e-4
                    + z * (2.755_731_370_707_006_8e-6
                        + z * (-2.505_076_025_340_686_3e-8 + z * 1.589_690_995_211_55e-10)))));
    let cos = 1.0 - 0.5 * z
        + z * z
            * (4.166_666_666_666_66e-2
                + z * (-1.388_888_888_887_411e-3
                    + z * (2.480_158_728_947_673e-5
                        + z * (-2.755_731_435_139_066_3e-7
                            + z * (2.087_572_321_298_175e-9 + z * -1.135_964_755_778_819_5e-11)))));
    // cos(r + q·π/2) is cos r, −sin r, −cos r, sin r for q = 0, 1, 2, 3 (mod
    // 4). The choice is arithmetic, exact (one term is times 1, the other
    // times 0), since the compiler turns a select of bits into a branch.
    let odd = (quadrant & 1) as f64;
    let value = cos * (1.0 - odd) + sin * odd;
    f64::from_bits(value.to_bits() ^ ((((quadrant + 1) >> 1) & 1) << 63))
}

/// ln y for a normal y in (0, 1], within an ulp or so: y = 2ᵏ·m with m in
/// [√2/2, √2), and ln m = 2 atanh s for s = (m − 1)/(m + 1), from fdlibm's
/// minimax polynomial in s².
#[inline]
fn ln_unit(y: f64) -> f64 {
    debug_assert!(y.is_normal() && y > 0.0 && y <= 1.0, "{y}");
    const LN_2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN_2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // The exponent k of y, biased so that the mantissa falls in [√2/2, √2):
    // shifting the high word by 1 − √2/2's offset carries into the exponent
    // exactly when the mantissa is at least √2.
    let bits = y.to_bits();
    let high = ((bits >> 32) as u32).wrapping_add(0x3ff0_0000 - 0x3fe6_a09e);
    let k = f64::from((high >> 20) as i32 - 0x3ff);
    let m = f64::from_bits(((u64::from(high & 0x000f_ffff) + 0x3fe6_a09e) << 32) | (bits & 0xffff_ffff));
    let f = m - 1.0;
    let half_f2 = 0.5 * f * f;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let even =
        w * (3.999_999_999_940_942e-1 + w * (2.222_219_843_214_978_4e-1 + w * 1.531_383_769_920_937_3e-1));
    let odd = z
        * (6.666_666_666_666_735e-1
            + w * (2.857_142_874_366_239e-1
                + w * (1.818_357_216_161_805e-1 + w * 1.479_819_860_511_658_6e-1)));
    s * (half_f2 + (odd + even)) + k * LN_2_LO - half_f2 + f + k * LN_2_HI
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
                let next = |noise: &mut PixelNoise| {
                    (0..40).map(|_| noise.apply_reference(2.0, &(0.0..=10.0))).collect::<Vec<_>>()
                };
                let (after_skip, after_draws) = (next(&mut skipped), next(&mut drawn));
                assert_eq!(after_skip, after_draws, "{pixels} pixels after {first}");
                assert!(after_skip.iter().any(Option::is_none) && after_skip.iter().any(|d| d != &Some(2.0)));
            }
        }
    }

    /// Uniform draws as the stream makes them, and those at the edges of
    /// Box–Muller's inputs: u1 near 0 and 1 (the logarithm's ends), u2 at the
    /// cosine's quadrant boundaries and ends.
    fn uniform_pairs() -> Vec<(f64, f64)> {
        let ulp = f64::EPSILON / 2.0;
        let mut edges = vec![0.0, ulp, 1e-300, 0.25, 0.5, 0.75, 1.0 - ulp, 1.0 - 2.0 * ulp];
        for k in 1..8 {
            let at = f64::from(k) / 8.0;
            edges.extend([
                at.next_down().next_down(),
                at.next_down(),
                at,
                at.next_up(),
                at.next_up().next_up(),
            ]);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let mut pairs: Vec<(f64, f64)> = (0..1_000_000).map(|_| (rng.random(), rng.random())).collect();
        for &a in &edges {
            pairs.extend(edges.iter().map(|&b| (a, b)));
        }
        pairs
    }

    #[test]
    fn the_inline_gaussian_is_far_within_its_bound_of_libms() {
        let (mut worst_cos, mut worst_ln, mut worst) = (0.0f64, 0.0f64, 0.0f64);
        for (u1, u2) in uniform_pairs() {
            let (x, y) = (TAU * u2, 1.0 - u1);
            worst_cos = worst_cos.max((cos_turn(x) - x.cos()).abs());
            worst_ln = worst_ln.max((ln_unit(y) - y.ln()).abs() / y.ln().abs().max(f64::MIN_POSITIVE));
            worst = worst.max((gaussian_fast(u1, u2) - gaussian_reference(u1, u2)).abs());
        }
        // Each within two ulps (of 1 for the cosine, relative for the logarithm).
        assert!(worst_cos <= 2.0 * f64::EPSILON, "cosine off by {worst_cos:e}");
        assert!(worst_ln <= 2.0 * f64::EPSILON, "logarithm off by {worst_ln:e} of itself");
        assert!(worst <= GAUSSIAN_ERROR / 100.0, "Gaussian off by {worst:e}");
        assert!(ln_unit(1.0) == 0.0 && cos_turn(0.0) == 1.0);
    }

    #[test]
    fn stores_alike_only_when_no_limit_nor_f32_rounding_falls_inside() {
        let range = 0.5..=4.0;
        assert!(stores_alike(2.0, 2.0, &range));
        assert!(stores_alike(2.0, 2.0 + 1e-12, &range));
        assert!(stores_alike(-1.0, 0.4, &range) && stores_alike(5.0, 6.0, &range));
        // Straddling a limit, or spanning it.
        assert!(!stores_alike(0.5f64.next_down(), 0.5, &range));
        assert!(!stores_alike(4.0, 4.0f64.next_up(), &range));
        assert!(!stores_alike(0.0, 5.0, &(2.0..=2.0)));
        // Across the midpoint of two neighbouring f32s.
        let midpoint = (f64::from(2.0f32) + f64::from(2.0f32.next_up())) / 2.0;
        assert!(!stores_alike(midpoint.next_down(), midpoint.next_up(), &range));
        assert!(stores_alike(midpoint.next_up(), midpoint.next_up().next_up(), &range));
        assert!(!stores_alike(f64::NAN, 2.0, &range) && !stores_alike(2.0, f64::NAN, &range));
    }

    /// What a row stores under the fast and the reference noise.
    fn both(
        params: DepthNoise,
        row: u32,
        depths: &[Option<f64>],
        range: &RangeInclusive<f64>,
    ) -> [Vec<Option<f32>>; 2] {
        let mut scratch = RowScratch::default();
        let (mut fast, mut reference) = (vec![Some(-1.0); depths.len()], vec![Some(-1.0); depths.len()]);
        PixelNoise::new(params, 5, 9, row).apply_row(depths, range, &mut fast, &mut scratch);
        PixelNoise::new(params, 5, 9, row).apply_row_reference(depths, range, &mut reference);
        [fast, reference]
    }

    #[test]
    fn the_fast_noise_stores_what_libms_stores() {
        // The scenes' noise, over rows of 640 pixels with runs of every length
        // between returns (a run of at least 11 jumps the stream).
        let params = DepthNoise { sigma_per_m2: 0.002, dropout: 0.05 };
        for row in 0..40 {
            let depths: Vec<Option<f64>> = (0..640u32)
                .map(|u| ((u * 7 + row * 13) % 97 > 20 + row).then_some(0.2 + f64::from(u) * 0.011))
                .collect();
            let [fast, reference] = both(params, row, &depths, &(0.3..=7.0));
            assert_eq!(fast, reference, "row {row}");
            assert!(reference.iter().flatten().count() > 200);
        }
    }

    #[test]
    fn near_a_range_limit_the_fast_noise_defers_to_libm() {
        // A pixel whose inline measured depth differs from libm's, with a range
        // limit set between the two: only the fallback stores libm's pixel.
        let params = DepthNoise { sigma_per_m2: 0.5, dropout: 0.0 };
        let depth = 3.0;
        let mut rng = PixelNoise::new(params, 5, 9, 3).rng;
        let mut found = 0;
        for pixel in 0..10_000 {
            let _drop: f64 = rng.random();
            let (u1, u2): (f64, f64) = (rng.random(), rng.random());
            let spread = params.sigma_per_m2 * depth * depth;
            let (fast, libm) =
                (depth + spread * gaussian_fast(u1, u2), depth + spread * gaussian_reference(u1, u2));
            if fast == libm {
                continue;
            }
            found += 1;
            // Only this pixel of the row has a return.
            let mut depths = vec![None; pixel + 1];
            depths[pixel] = Some(depth);
            // The range ends at libm's depth, or at its side of the inline one.
            for max in [libm, if libm < fast { libm } else { libm.next_down() }] {
                let [fast, reference] = both(params, 3, &depths, &(0.0..=max));
                assert_eq!(fast[pixel], reference[pixel], "pixel {pixel}");
            }
        }
        assert!(found > 10, "only {found} pixels whose inline depth differs from libm's");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

        #[test]
        fn any_row_stores_under_the_fast_noise_what_it_stores_under_libms(
            depths in proptest::collection::vec(proptest::option::of(0.0f64..9.0), 0..700),
            sigma_per_m2 in 0.0f64..1.0,
            dropout in 0.0f64..1.0,
            row in 0u32..480,
            min in 0.0f64..1.0,
            max in 1.0f64..8.0,
        ) {
            let params = DepthNoise { sigma_per_m2, dropout };
            let [fast, reference] = both(params, row, &depths, &(min..=max));
            proptest::prop_assert_eq!(fast, reference);
        }
    }
}
