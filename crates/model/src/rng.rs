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
        let mut mask = Vec::with_capacity(len + 1);
        while mask.len() < len {
            let bits = self.next_u64();
            for half in [bits as u32, (bits >> 32) as u32] {
                mask.push(if half < threshold { 0.0 } else { keep });
            }
        }
        mask.truncate(len);
        mask
    }
}
