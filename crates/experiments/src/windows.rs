//! A list of windows as a text file: `take character start` per line (`#` starts a comment
//! line), written by `correction-gap --subset-out` and read by the ablation's `--test-windows`.

use std::collections::BTreeSet;
use std::path::Path;

use anyhow::{bail, Context, Result};

/// Windows named by take id, character name and first frame in the take.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct WindowList {
    /// What the list holds, written as its first (comment) line.
    pub comment: String,
    /// `(take, character, start)`, in the list's order.
    pub windows: Vec<(String, String, u32)>,
}

impl WindowList {
    /// The list of `windows` of `dataset`.
    pub fn of(dataset: &motion_data::Dataset, windows: &[usize], comment: &str) -> WindowList {
        WindowList {
            comment: comment.to_string(),
            windows: windows.iter().map(|&w| key(dataset, w)).collect(),
        }
    }

    /// The list as text.
    pub fn to_text(&self) -> String {
        let mut text = String::new();
        if !self.comment.is_empty() {
            text.push_str(&format!("# {}\n", self.comment));
        }
        for (take, character, start) in &self.windows {
            text.push_str(&format!("{take} {character} {start}\n"));
        }
        text
    }

    /// Parses a list; `path` names it in errors (with the line).
    pub fn parse(text: &str, path: &Path) -> Result<WindowList> {
        let mut list = WindowList::default();
        for (idx, line) in text.lines().enumerate() {
            let line = line.trim();
            if let Some(comment) = line.strip_prefix('#') {
                if list.comment.is_empty() && list.windows.is_empty() {
                    list.comment = comment.trim().to_string();
                }
                continue;
            }
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split_whitespace().collect();
            let start = fields.get(2).and_then(|s| s.parse::<u32>().ok());
            match (fields.len(), start) {
                (3, Some(start)) => {
                    list.windows
                        .push((fields[0].to_string(), fields[1].to_string(), start));
                }
                _ => bail!(
                    "{}:{}: expected 'take character start', found '{line}'",
                    path.display(),
                    idx + 1
                ),
            }
        }
        Ok(list)
    }

    /// Reads a list from a file.
    pub fn read(path: &Path) -> Result<WindowList> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the window list {}", path.display()))?;
        WindowList::parse(&text, path)
    }

    /// Keeps the windows of `windows` (indices into `dataset`) that the list names.
    pub fn retain_listed(&self, dataset: &motion_data::Dataset, windows: &mut Vec<usize>) {
        let wanted: BTreeSet<&(String, String, u32)> = self.windows.iter().collect();
        windows.retain(|&w| wanted.contains(&key(dataset, w)));
    }
}

fn key(dataset: &motion_data::Dataset, w: usize) -> (String, String, u32) {
    (
        dataset.manifest.takes[dataset.take[w] as usize].id.clone(),
        dataset.manifest.characters[dataset.character[w] as usize]
            .name
            .clone(),
        dataset.start[w],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_list_written_reads_back_and_picks_its_windows() {
        let dataset = eval::synthetic_dataset(4, 2);
        let picked = [5, 0, 3];
        let list = WindowList::of(&dataset, &picked, "three windows");
        let text = list.to_text();
        assert!(text.starts_with("# three windows\n"), "{text}");
        let back = WindowList::parse(&text, Path::new("list.txt")).unwrap();
        assert_eq!(back, list);
        let mut all: Vec<usize> = (0..dataset.n_windows()).collect();
        back.retain_listed(&dataset, &mut all);
        assert_eq!(all, vec![0, 3, 5]);
        let err = WindowList::parse("# x\n001_01 slim\n", Path::new("list.txt")).unwrap_err();
        assert!(
            err.to_string()
                .contains("list.txt:2: expected 'take character start'"),
            "{err}"
        );
    }
}
