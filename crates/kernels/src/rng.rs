//! A small seeded random number generator (SplitMix64), so that initialisation, shuffling and
//! dropout are reproducible without candle's unseedable CPU generator.

use serde::{Deserialize, Serialize};

/// SplitMix64: fast, seedable, and its whole state is one `u64` (saved with checkpoints).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rng {
    /// The generator state.
    pub state: u64,
}

impl Rng {
    /// A generator from a seed (different seeds give unrelated streams).
    pub fn new(seed: u64) -> Rng {
        let mut rng = Rng {
            state: seed ^ 0x5DEE_CE66_D1CE_5EED,
        };
        rng.next_u64();
        rng
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GAMMA);
        mix(self.state)
    }

    /// Uniform in `[0, 1)`.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in `[low, high)`.
    pub fn uniform(&mut self, low: f32, high: f32) -> f32 {
        low + (high - low) * self.next_f32()
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let u2 = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
    }

    /// Uniform index below `n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }

    /// A dropout mask: each entry is 0 with probability `p`, else `1 / (1 - p)`.
    ///
    /// Entry `2i` comes from the low half of the generator's `i`-th next draw and entry `2i + 1`
    /// from its high half. SplitMix64's draws are a mix of `state + k·γ`, so each block of the
    /// mask is computed from its own offset, vectorised and (for large masks) on every thread,
    /// with the same values as drawing them one by one.
    pub fn dropout_mask(&mut self, len: usize, p: f32) -> Vec<f32> {
        let keep = 1.0 / (1.0 - p);
        let threshold = (p as f64 * u32::MAX as f64) as u32;
        let mut mask = vec![0.0f32; len];
        let base = self.state;
        const BLOCK: usize = 1 << 14;
        let fill = |index: usize, block: &mut [f32]| {
            let first_draw = (index * BLOCK / 2) as u64;
            crate::simd::dropout_block(base, first_draw, threshold, keep, block);
        };
        if len >= 8 * BLOCK && crate::ops::may_parallelise() {
            use rayon::prelude::*;
            mask.par_chunks_mut(BLOCK)
                .enumerate()
                .for_each(|(i, block)| fill(i, block));
        } else {
            mask.chunks_mut(BLOCK)
                .enumerate()
                .for_each(|(i, block)| fill(i, block));
        }
        self.state = base.wrapping_add((len.div_ceil(2) as u64).wrapping_mul(GAMMA));
        mask
    }

    /// Values `offset..offset + len` of the mask `dropout_mask(full_len, p)` would return, with
    /// the generator advanced as that call would leave it.
    pub fn dropout_mask_slice(
        &mut self,
        full_len: usize,
        offset: usize,
        len: usize,
        p: f32,
    ) -> Vec<f32> {
        assert!(offset + len <= full_len, "mask slice outside the mask");
        let mut at = self.clone();
        // Skip the draws of the values before `offset`, two per draw.
        at.state = at
            .state
            .wrapping_add(((offset / 2) as u64).wrapping_mul(GAMMA));
        let skip = offset % 2;
        let mut mask = at.dropout_mask(len + skip, p);
        mask.drain(..skip);
        self.state = self
            .state
            .wrapping_add((full_len.div_ceil(2) as u64).wrapping_mul(GAMMA));
        mask
    }
}

/// SplitMix64's increment and output function (`contract`).
pub(crate) use contract::{splitmix_mix as mix, SPLITMIX_GAMMA as GAMMA};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dropout_masks_drop_about_p_and_use_two_draws_per_step() {
        let mut rng = Rng::new(7);
        let mask = rng.dropout_mask(20_001, 0.1);
        let dropped = mask.iter().filter(|&&m| m == 0.0).count() as f64 / mask.len() as f64;
        assert!((dropped - 0.1).abs() < 0.01, "{dropped}");
        assert!(mask
            .iter()
            .all(|&m| m == 0.0 || (m - 1.0 / 0.9).abs() < 1e-6));
        // 20001 values take 10001 steps of the generator: the next draw is the 10002nd.
        let mut reference = Rng::new(7);
        for _ in 0..10_001 {
            reference.next_u64();
        }
        assert_eq!(rng.next_u64(), reference.next_u64());
        // Entry 2k comes from the low half of step k, entry 2k+1 from its high half.
        let mut a = Rng::new(3);
        let first = a.next_u64();
        let threshold = (0.5f64 * u32::MAX as f64) as u32;
        let expect = |half: u32| if half < threshold { 0.0 } else { 2.0 };
        let mask = Rng::new(3).dropout_mask(2, 0.5);
        assert_eq!(
            mask,
            vec![expect(first as u32), expect((first >> 32) as u32)]
        );
    }

    #[test]
    fn block_wise_masks_equal_drawing_one_by_one() {
        // Large enough for the parallel path, odd so that the last draw is used by half.
        for len in [1, 7, 300_001] {
            let mut rng = Rng::new(11);
            let mask = rng.dropout_mask(len, 0.1);
            let mut reference = Rng::new(11);
            let threshold = (0.1f64 * u32::MAX as f64) as u32;
            let keep = 1.0 / 0.9f32;
            let mut expect = Vec::with_capacity(len + 1);
            while expect.len() < len {
                let bits = reference.next_u64();
                for half in [bits as u32, (bits >> 32) as u32] {
                    expect.push(if half < threshold { 0.0 } else { keep });
                }
            }
            expect.truncate(len);
            assert_eq!(mask, expect, "length {len}");
            assert_eq!(rng, reference, "generator state after {len} values");
        }
    }

    #[test]
    fn mask_slices_are_slices_of_the_whole_mask() {
        let whole = Rng::new(5).dropout_mask(1001, 0.3);
        let mut after_whole = Rng::new(5);
        after_whole.dropout_mask(1001, 0.3);
        for (offset, len) in [(0, 1001), (0, 500), (500, 501), (333, 100), (1000, 1)] {
            let mut rng = Rng::new(5);
            let slice = rng.dropout_mask_slice(1001, offset, len, 0.3);
            assert_eq!(slice, &whole[offset..offset + len], "{offset}+{len}");
            assert_eq!(rng, after_whole);
        }
    }
}
