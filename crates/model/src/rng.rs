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
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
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
    pub fn dropout_mask(&mut self, len: usize, p: f32) -> Vec<f32> {
        let keep = 1.0 / (1.0 - p);
        let threshold = (p as f64 * u32::MAX as f64) as u32;
        let mut mask = vec![0.0f32; len];
        // Two draws per generator step, low half first (the order the checkpoints were made with).
        for pair in mask.chunks_mut(2) {
            let bits = self.next_u64();
            for (slot, half) in pair.iter_mut().zip([bits as u32, (bits >> 32) as u32]) {
                *slot = if half < threshold { 0.0 } else { keep };
            }
        }
        mask
    }
}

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
}
