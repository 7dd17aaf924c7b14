//! Datasets as experiments see them, and the split of their windows into training, validation and
//! test.

use std::path::Path;

use anyhow::{bail, Context, Result};
use motion_data::{Dataset, Split};
use tokens::Sample;

use crate::Protocol;

/// Reads a dataset folder, with a hint when it is missing. A dataset stored as sequences is cut
/// into its windows here (each re-wrapped as the windows layout stores it), so that everything
/// downstream sees one layout; at 3.6 hours on six bodies that is about 2.5 GB of windows.
pub fn load_dataset(dir: &Path) -> Result<Dataset> {
    read_dataset(dir, false)
}

/// [`load_dataset`], keeping the take sequences beside the windows when `speed` reads windows
/// at other speeds than recorded (about a quarter more memory at a stride of 10, so only then).
pub fn load_dataset_for_speed(dir: &Path, speed: crate::SpeedRange) -> Result<Dataset> {
    read_dataset(dir, !speed.is_recorded())
}

fn read_dataset(dir: &Path, keep_sequences: bool) -> Result<Dataset> {
    if !dir.join("manifest.json").exists() {
        bail!(
            "no dataset at {} (expected manifest.json and dataset.safetensors); build it with `inbetween dataset`",
            dir.display()
        );
    }
    let dataset =
        Dataset::read(dir).with_context(|| format!("reading dataset {}", dir.display()))?;
    Ok(match dataset.manifest.layout {
        motion_data::Layout::Windows => dataset,
        motion_data::Layout::Sequences if keep_sequences => dataset.materialise_keeping_sequences(),
        motion_data::Layout::Sequences => {
            let all: Vec<usize> = (0..dataset.n_windows()).collect();
            dataset.materialise(&all)
        }
    })
}

/// Window indices of training, validation and test.
#[derive(Clone, Debug, Default)]
pub struct Splits {
    /// Training windows.
    pub train: Vec<usize>,
    /// Validation windows (about 10% of the training takes, never test takes).
    pub val: Vec<usize>,
    /// Test windows.
    pub test: Vec<usize>,
}

fn fnv(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Splits windows by the dataset's take split; validation takes are a deterministic ~10% of the
/// training takes (by a hash of the take id). The paper protocol keeps the middle window of each
/// take and character. With a held-out character, it alone is tested and it never trains.
pub fn make_splits(dataset: &Dataset, protocol: Protocol, holdout: Option<&str>) -> Result<Splits> {
    make_splits_leaving_out(dataset, protocol, holdout, None)
}

/// [`make_splits`], with every take of the source `left_out` kept out of training and validation
/// and the test windows only that source's (leave one source out: how far the motion carries
/// over to a source never seen).
pub fn make_splits_leaving_out(
    dataset: &Dataset,
    protocol: Protocol,
    holdout: Option<&str>,
    left_out: Option<&str>,
) -> Result<Splits> {
    if let Some(source) = left_out {
        if !dataset.manifest.takes.iter().any(|t| t.source == source) {
            let mut names: Vec<&str> = dataset
                .manifest
                .takes
                .iter()
                .map(|t| t.source.as_str())
                .collect();
            names.sort();
            names.dedup();
            bail!(
                "no take of the dataset comes from the source '{source}' (its sources: {})",
                names.join(", ")
            );
        }
    }
    let left_out_take = |t: usize| left_out.is_some_and(|s| dataset.manifest.takes[t].source == s);
    let holdout_idx = match holdout {
        Some(name) => Some(
            dataset
                .manifest
                .character_index(name)
                .map_err(anyhow::Error::msg)?,
        ),
        None => None,
    };
    let mut train_takes: Vec<usize> = (0..dataset.manifest.takes.len())
        .filter(|&t| dataset.manifest.takes[t].split == Split::Train && !left_out_take(t))
        .collect();
    // Known bias, kept for now: FNV-1a's high bits follow the shared prefixes of similar names,
    // so at scale this picks no locomotion take of bandai2's for validation (see DECISIONS.md,
    // "2026-12-16: motion at scale, training by steps"). Mixing the hash would change the split
    // of the scale runs already trained and evaluated; it waits for the next full set of runs.
    // Data protocol v2 mixes the hash (SplitMix64's finaliser), whose high bits then depend on
    // every byte of the id.
    let key = |t: usize| {
        let hash = fnv(&dataset.manifest.takes[t].id);
        match dataset.manifest.protocol {
            motion_data::DataProtocol::V1 => hash,
            motion_data::DataProtocol::V2 => {
                let mut state = hash;
                contract::splitmix64(&mut state)
            }
        }
    };
    train_takes.sort_by_key(|&t| (key(t), t));
    let n_val = if train_takes.len() >= 2 {
        (train_takes.len() / 10).max(1)
    } else {
        0
    };
    let val_takes: std::collections::BTreeSet<usize> =
        train_takes[..n_val].iter().copied().collect();
    let mut windows: Vec<usize> = (0..dataset.n_windows()).collect();
    if protocol == Protocol::Paper {
        let mut groups: std::collections::BTreeMap<(u32, u32), Vec<usize>> = Default::default();
        for w in windows {
            groups
                .entry((dataset.take[w], dataset.character[w]))
                .or_default()
                .push(w);
        }
        windows = groups
            .into_values()
            .map(|mut group| {
                group.sort_by_key(|&w| dataset.start[w]);
                group[group.len() / 2]
            })
            .collect();
        windows.sort();
    }
    let mut splits = Splits::default();
    for w in windows {
        let character = dataset.character[w] as usize;
        let take = dataset.take[w] as usize;
        let held_out = holdout_idx == Some(character);
        if left_out.is_some() {
            // Test: the left-out source's test windows (the same windows as an all-sources run's
            // rows for that source); train and validation: every other source's.
            let test_ok = holdout_idx.is_none() || held_out;
            match dataset.manifest.takes[take].split {
                Split::Test if left_out_take(take) && test_ok => splits.test.push(w),
                Split::Train if !left_out_take(take) && !held_out => {
                    if val_takes.contains(&take) {
                        splits.val.push(w)
                    } else {
                        splits.train.push(w)
                    }
                }
                _ => {}
            }
            continue;
        }
        match dataset.manifest.takes[take].split {
            Split::Test if holdout_idx.is_none() || held_out => splits.test.push(w),
            Split::Train if !held_out => {
                if val_takes.contains(&take) {
                    splits.val.push(w)
                } else {
                    splits.train.push(w)
                }
            }
            _ => {}
        }
    }
    if splits.train.is_empty() {
        bail!("the dataset has no training windows for this protocol");
    }
    Ok(splits)
}

/// Keeps at most `max` of `windows`, evenly spaced (all of them when there are fewer).
pub fn thin_out(windows: &[usize], max: usize) -> Vec<usize> {
    if windows.len() <= max || max == 0 {
        return windows.to_vec();
    }
    (0..max).map(|k| windows[k * windows.len() / max]).collect()
}

/// The samples of some windows.
pub fn samples<'a>(dataset: &'a Dataset, windows: &[usize]) -> Vec<Sample<'a>> {
    windows
        .iter()
        .map(|&w| Sample::from_dataset(dataset, w))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The synthetic dataset with its takes in two sources, `a` (even takes) and `b` (odd).
    fn two_sources() -> Dataset {
        let mut d = eval::synthetic_dataset(16, 2);
        for (t, take) in d.manifest.takes.iter_mut().enumerate() {
            take.source = if t % 2 == 0 { "a" } else { "b" }.into();
        }
        d
    }

    fn source_of(d: &Dataset, w: usize) -> &str {
        &d.manifest.takes[d.take[w] as usize].source
    }

    #[test]
    fn leaving_a_source_out_trains_on_the_others_and_tests_on_its_test_windows() {
        let d = two_sources();
        let all = make_splits(&d, Protocol::Full, None).unwrap();
        let without_b = make_splits_leaving_out(&d, Protocol::Full, None, Some("b")).unwrap();
        assert!(!without_b.train.is_empty() && !without_b.test.is_empty());
        for &w in without_b.train.iter().chain(&without_b.val) {
            assert_eq!(source_of(&d, w), "a");
        }
        // The test windows are exactly the all-sources split's windows of b.
        let b_tests: Vec<usize> = all
            .test
            .iter()
            .copied()
            .filter(|&w| source_of(&d, w) == "b")
            .collect();
        assert_eq!(without_b.test, b_tests);
        let err = make_splits_leaving_out(&d, Protocol::Full, None, Some("c")).unwrap_err();
        assert!(
            err.to_string().contains("'c'") && err.to_string().contains("a, b"),
            "{err}"
        );
    }

    #[test]
    fn protocol_v2_draws_other_validation_takes() {
        let mut d = eval::synthetic_dataset(40, 1);
        let v1 = make_splits(&d, Protocol::Full, None).unwrap();
        d.manifest.protocol = motion_data::DataProtocol::V2;
        let v2 = make_splits(&d, Protocol::Full, None).unwrap();
        assert_eq!(v1.val.len(), v2.val.len());
        assert_ne!(v1.val, v2.val);
        assert_eq!(v1.test, v2.test);
    }
}
