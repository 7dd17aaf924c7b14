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
    if !dir.join("manifest.json").exists() {
        bail!(
            "no dataset at {} (expected manifest.json and dataset.safetensors); build it with `cargo xtask dataset`",
            dir.display()
        );
    }
    let dataset =
        Dataset::read(dir).with_context(|| format!("reading dataset {}", dir.display()))?;
    Ok(match dataset.manifest.layout {
        motion_data::Layout::Windows => dataset,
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
        .filter(|&t| dataset.manifest.takes[t].split == Split::Train)
        .collect();
    // Known bias, kept for now: FNV-1a's high bits follow the shared prefixes of similar names,
    // so at scale this picks no locomotion take of bandai2's for validation (see DECISIONS.md,
    // seventh session). Mixing the hash would change the split of the scale runs already trained
    // and evaluated; it waits for the next full set of runs.
    train_takes.sort_by_key(|&t| (fnv(&dataset.manifest.takes[t].id), t));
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
