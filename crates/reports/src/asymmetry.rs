//! Left-right asymmetry of a dataset's motion: what mirror augmentation changes.
//!
//! Mirroring a window (`motion_data::mirror_window`) exchanges the left and right joints and
//! flips the root's x, so a mirrored copy of every window makes the training motion exactly
//! symmetric. Whether that helps depends on the motion: when the test takes lean the same way as
//! the training takes (a performer's handedness, a stage's layout), the mirror images teach motion
//! the test never shows. This module measures the lean, over the gap of every window (the frames
//! in-betweening predicts), per source and split:
//!
//! - for every left/right joint pair, the ratio of the right joint's mean angular speed to the
//!   left's (the angle between consecutive local rotations; 1: both sides move alike);
//! - the lateral bias of the root's travel across the gap, `sum(dx) / sum(|dx|)` (x is the axis
//!   mirroring flips; 0: as much to the left as to the right, 1: always to +x);
//! - the turning bias of the hips' heading across the gap, the same ratio of its signed changes.
//!
//! The mirror image of a dataset has every ratio inverted and both biases negated (tested), so
//! mirror augmentation trains on ratios of 1 and biases of 0.

use std::collections::BTreeMap;

use anyhow::Result;
use glam::{Quat, Vec3};

use crate::gap::{angle_rad as angle, rotation};
use motion_data::{Dataset, Split};

const BEFORE: usize = contract::LAST_OBSERVED;
const AFTER: usize = contract::END_MASKED;

/// The lean of one group of windows.
#[derive(Clone, Debug, PartialEq)]
pub struct AsymmetryRow {
    /// The motion source (`all` for every source together).
    pub source: String,
    /// `train` or `test`.
    pub split: &'static str,
    /// Windows measured (every character's).
    pub windows: usize,
    /// Per left/right pair in joint order, its name without the side suffix and the ratio of
    /// the right joint's mean angular speed over the gap to the left's (NaN when the left
    /// joint never moves).
    pub pairs: Vec<(String, f64)>,
    /// `sum(dx) / sum(|dx|)` of the root's travel from frame 9 to frame 30 (NaN without travel).
    pub lateral_bias: f64,
    /// The same ratio of the hips' heading change from frame 9 to frame 30.
    pub turning_bias: f64,
}

#[derive(Default)]
struct Sums {
    windows: usize,
    left: Vec<f64>,
    right: Vec<f64>,
    dx: f64,
    abs_dx: f64,
    turn: f64,
    abs_turn: f64,
}

impl Sums {
    fn new(pairs: usize) -> Self {
        Self {
            left: vec![0.0; pairs],
            right: vec![0.0; pairs],
            ..Default::default()
        }
    }

    fn absorb(&mut self, other: &Sums) {
        self.windows += other.windows;
        for (a, b) in self.left.iter_mut().zip(&other.left) {
            *a += b;
        }
        for (a, b) in self.right.iter_mut().zip(&other.right) {
            *a += b;
        }
        self.dx += other.dx;
        self.abs_dx += other.abs_dx;
        self.turn += other.turn;
        self.abs_turn += other.abs_turn;
    }
}

/// The heading of the hips about the vertical, radians (their forward axis, +z at rest).
fn heading(q: Quat) -> f64 {
    let forward = q * Vec3::Z;
    (forward.x as f64).atan2(forward.z as f64)
}

fn wrap(a: f64) -> f64 {
    let turn = std::f64::consts::TAU;
    a - turn * (a / turn).round()
}

/// Measures every window, grouped by source and split, each split also over all sources
/// together (when the takes name more than one source). Fails when a side joint has no mirror
/// joint (the skeleton cannot be mirrored).
pub fn measure(dataset: &Dataset) -> Result<Vec<AsymmetryRow>> {
    let map = motion_data::mirror_map(&dataset.manifest.joints)?;
    let lefts: Vec<usize> = (0..map.len())
        .filter(|&j| dataset.manifest.joints[j].name.ends_with("_l"))
        .collect();
    let n = dataset.n_joints();
    let mut groups: BTreeMap<(String, &'static str), Sums> = BTreeMap::new();
    let mut sources = std::collections::BTreeSet::new();
    for w in 0..dataset.n_windows() {
        let split = match dataset.split_of(w) {
            Split::Train => "train",
            Split::Test => "test",
        };
        let source = dataset.manifest.takes[dataset.take[w] as usize]
            .source
            .clone();
        let source = if source.is_empty() {
            "all".to_string()
        } else {
            source
        };
        sources.insert(source.clone());
        let sums = groups
            .entry((source, split))
            .or_insert_with(|| Sums::new(lefts.len()));
        let euler = dataset.window_euler(w);
        let root = dataset.window_root(w);
        sums.windows += 1;
        for (i, &l) in lefts.iter().enumerate() {
            let r = map[l];
            for f in BEFORE..AFTER {
                let step =
                    |j| angle(rotation(euler, f, j, n).inverse() * rotation(euler, f + 1, j, n));
                sums.left[i] += step(l);
                sums.right[i] += step(r);
            }
        }
        let dx = (root[AFTER * 3] - root[BEFORE * 3]) as f64;
        sums.dx += dx;
        sums.abs_dx += dx.abs();
        let turn =
            wrap(heading(rotation(euler, AFTER, 0, n)) - heading(rotation(euler, BEFORE, 0, n)));
        sums.turn += turn;
        sums.abs_turn += turn.abs();
    }
    if sources.len() > 1 {
        let mut all: Vec<((String, &'static str), Sums)> = Vec::new();
        for split in ["train", "test"] {
            let mut total = Sums::new(lefts.len());
            for (_, sums) in groups.iter().filter(|((_, s), _)| *s == split) {
                total.absorb(sums);
            }
            if total.windows > 0 {
                all.push((("all".to_string(), split), total));
            }
        }
        groups.extend(all);
    }
    let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
    let mut rows: Vec<AsymmetryRow> = groups
        .into_iter()
        .map(|((source, split), sums)| AsymmetryRow {
            pairs: lefts
                .iter()
                .enumerate()
                .map(|(i, &l)| {
                    let name = &dataset.manifest.joints[l].name;
                    (
                        name.strip_suffix("_l").unwrap_or(name).to_string(),
                        ratio(sums.right[i], sums.left[i]),
                    )
                })
                .collect(),
            lateral_bias: ratio(sums.dx, sums.abs_dx),
            turning_bias: ratio(sums.turn, sums.abs_turn),
            windows: sums.windows,
            source,
            split,
        })
        .collect();
    // Sources in name order with `all` last; train before test within each.
    rows.sort_by_key(|r| (r.source == "all", r.source.clone(), r.split == "test"));
    Ok(rows)
}

fn signed(value: f64) -> String {
    if value.is_finite() {
        format!("{value:+.2}")
    } else {
        "-".into()
    }
}

/// The table as Markdown.
pub fn markdown(rows: &[AsymmetryRow], command: &str) -> String {
    let names: Vec<&str> = rows
        .first()
        .map(|r| r.pairs.iter().map(|(n, _)| n.as_str()).collect())
        .unwrap_or_default();
    let mut out = format!(
        "Made by `{command}`. Over the gap of every window (frames 9 to 30, every character): for each left/right pair, the right joint's mean angular speed over the left's (1.00: alike); the root's lateral bias, the sum of its x travel over the sum of its absolute x travel (x is the axis mirroring flips; 0: as much to either side); the hips' turning bias, the same ratio of their heading change. A mirror image inverts every ratio and negates both biases, so mirror augmentation trains on 1.00 and 0.\n\n| source | split | windows |"
    );
    for name in &names {
        out.push_str(&format!(" {name} R/L |"));
    }
    out.push_str(" lateral bias | turning bias |\n|---|---|---:|");
    for _ in &names {
        out.push_str("---:|");
    }
    out.push_str("---:|---:|\n");
    for r in rows {
        out.push_str(&format!("| {} | {} | {} |", r.source, r.split, r.windows));
        for (_, ratio) in &r.pairs {
            let text = if ratio.is_finite() {
                format!("{ratio:.2}")
            } else {
                "-".into()
            };
            out.push_str(&format!(" {text} |"));
        }
        out.push_str(&format!(
            " {} | {} |\n",
            signed(r.lateral_bias),
            signed(r.turning_bias)
        ));
    }
    out
}

/// The table and the name of its RESULTS.md section (`asymmetry-<variant>`).
pub fn report(dataset: &Dataset, command: &str) -> Result<(String, String)> {
    let rows = measure(dataset)?;
    Ok((
        markdown(&rows, command),
        format!("asymmetry-{}", dataset.manifest.variant),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The synthetic dataset with a right arm: its `neck` renamed `upperarm_r` (so the pair
    /// moves with different amplitudes) and its `forearm_l` given no side.
    fn sided() -> Dataset {
        let mut d = eval::synthetic_dataset(8, 3);
        d.manifest.joints[2].name = "upperarm_r".into();
        d.manifest.joints[4].name = "forearm".into();
        d
    }

    fn mirrored(d: &Dataset) -> Dataset {
        let map = motion_data::mirror_map(&d.manifest.joints).unwrap();
        let (euler, root) = motion_data::mirror_window(&d.euler, &d.root, &map);
        Dataset {
            euler,
            root,
            ..d.clone()
        }
    }

    #[test]
    fn a_mirror_image_inverts_the_ratios_and_negates_the_biases() {
        let d = sided();
        let rows = measure(&d).unwrap();
        let back = measure(&mirrored(&d)).unwrap();
        assert_eq!(rows.len(), 2, "{rows:?}");
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!((a.split, a.windows), (b.split, b.windows));
            assert_eq!(a.pairs.len(), 1);
            let (name, ratio) = &a.pairs[0];
            assert_eq!(name, "upperarm");
            // The synthetic right arm swings wider than the left one.
            assert!(*ratio > 1.1, "{ratio}");
            assert!(
                (ratio * b.pairs[0].1 - 1.0).abs() < 1e-4,
                "{ratio} {:?}",
                b.pairs
            );
            // The synthetic root always travels to +x.
            assert!((a.lateral_bias - 1.0).abs() < 1e-9, "{}", a.lateral_bias);
            assert!((a.lateral_bias + b.lateral_bias).abs() < 1e-9);
            assert!(a.turning_bias.is_finite());
            assert!((a.turning_bias + b.turning_bias).abs() < 1e-4);
        }
        let md = markdown(&rows, "cmd");
        assert!(md.contains("| upperarm R/L |"), "{md}");
        assert!(md.contains("| all | train | 36 |"), "{md}");
    }

    #[test]
    fn a_skeleton_without_mirror_joints_is_an_error() {
        let d = eval::synthetic_dataset(4, 1);
        let err = measure(&d).unwrap_err();
        assert!(
            format!("{err:#}").contains("'upperarm_l' has no mirror joint"),
            "{err:#}"
        );
    }
}
