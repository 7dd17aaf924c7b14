//! Synthetic windows for tests, benchmarks and smoke runs: the one builder every crate uses.

use crate::{Sample, WINDOW};

/// One window's data, owned; [`OwnedWindow::sample`] borrows it as a [`Sample`].
#[derive(Clone, Debug, PartialEq)]
pub struct OwnedWindow {
    /// `[40, J, 3]` Euler angles, radians.
    pub euler: Vec<f32>,
    /// `[40, 3]` root positions, metres.
    pub root: Vec<f32>,
    /// Bone lengths, metres.
    pub lengths: Vec<f32>,
    /// Proxy radii, metres.
    pub radii: Vec<f32>,
}

impl OwnedWindow {
    /// A smooth "motion": sines whose phase and amplitude depend on `index`, a root moving at a
    /// constant speed per axis, and bones and radii that vary with `index` (so windows differ in
    /// body as well as in motion).
    pub fn smooth(index: usize, n_joints: usize) -> OwnedWindow {
        let phase = index as f32 * 0.7;
        let amplitude = 0.3 + 0.1 * (index % 3) as f32;
        let width = n_joints * 3;
        OwnedWindow {
            euler: (0..WINDOW * width)
                .map(|i| {
                    let (f, c) = (i / width, i % width);
                    amplitude * (f as f32 * 0.15 + phase + c as f32).sin()
                })
                .collect(),
            root: (0..WINDOW * 3)
                .map(|i| (i / 3) as f32 * 0.02 * (1 + i % 3) as f32)
                .collect(),
            lengths: (0..n_joints)
                .map(|j| 0.2 + 0.01 * (j + index % 2) as f32)
                .collect(),
            radii: (0..n_joints)
                .map(|j| 0.05 + 0.01 * (j * (index % 3)) as f32)
                .collect(),
        }
    }

    /// Angles uniform in [-1, 1) drawn from `state` (SplitMix64), a drifting root, and bones and
    /// radii growing with the joint index: paper-sized inputs whose values do not matter (timing).
    pub fn random(state: &mut u64, n_joints: usize) -> OwnedWindow {
        let mut uniform = || {
            let bits = contract::splitmix64(state) >> 40;
            (bits as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        };
        OwnedWindow {
            euler: (0..WINDOW * n_joints * 3).map(|_| uniform()).collect(),
            root: (0..WINDOW * 3).map(|i| i as f32 * 0.01).collect(),
            lengths: (0..n_joints).map(|j| 0.1 + 0.01 * j as f32).collect(),
            radii: (0..n_joints).map(|j| 0.04 + 0.002 * j as f32).collect(),
        }
    }

    /// The window as a sample.
    pub fn sample(&self) -> Sample<'_> {
        Sample {
            euler: &self.euler,
            root: &self.root,
            bone_lengths_m: &self.lengths,
            radii_m: &self.radii,
        }
    }
}

/// `n` smooth windows ([`OwnedWindow::smooth`] with indices `0..n`).
pub fn smooth_windows(n: usize, n_joints: usize) -> Vec<OwnedWindow> {
    (0..n).map(|k| OwnedWindow::smooth(k, n_joints)).collect()
}

/// `n` random windows from one seed ([`OwnedWindow::random`]).
pub fn random_windows(n: usize, n_joints: usize, seed: u64) -> Vec<OwnedWindow> {
    let mut state = seed;
    (0..n)
        .map(|_| OwnedWindow::random(&mut state, n_joints))
        .collect()
}

/// The windows as samples.
pub fn samples(windows: &[OwnedWindow]) -> Vec<Sample<'_>> {
    windows.iter().map(OwnedWindow::sample).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_have_the_sizes_of_a_sample_and_differ() {
        let smooth = smooth_windows(3, 4);
        let random = random_windows(2, 4, 1);
        for w in smooth.iter().chain(&random) {
            assert_eq!(w.euler.len(), WINDOW * 4 * 3);
            assert_eq!(w.sample().n_joints(), 4);
        }
        assert_ne!(smooth[0].euler, smooth[1].euler);
        assert_ne!(random[0].euler, random[1].euler);
        assert!(random[0].euler.iter().all(|v| (-1.0..1.0).contains(v)));
        assert_eq!(random_windows(2, 4, 1), random);
    }
}
