//! The test windows body by body: each model's and curve's position error and self-penetration
//! on every test character, so that a body the model serves badly is seen, not averaged away.

use serde::{Deserialize, Serialize};

use crate::{evaluate, Error, Metrics, Motion, PenetrationMeter, PositionStats};
use motion_data::Dataset;

/// The test windows of each character: its index in the manifest and the positions, in the test
/// list, of its windows. Characters appear in manifest order; those without a test window are
/// left out.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyGroups {
    groups: Vec<(usize, Vec<usize>)>,
}

impl BodyGroups {
    /// Groups `test` (dataset window indices) by character.
    pub fn of(dataset: &Dataset, test: &[usize]) -> BodyGroups {
        let mut positions = vec![Vec::new(); dataset.manifest.characters.len()];
        for (at, &w) in test.iter().enumerate() {
            if let Some(list) = positions.get_mut(dataset.character[w] as usize) {
                list.push(at);
            }
        }
        BodyGroups {
            groups: positions
                .into_iter()
                .enumerate()
                .filter(|(_, list)| !list.is_empty())
                .collect(),
        }
    }

    /// Number of characters with test windows.
    pub fn len(&self) -> usize {
        self.groups.len()
    }

    /// Whether no character has a test window.
    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    /// Evaluates `predictions` (one per test window, in `test`'s order) on each character's
    /// windows alone: one [`Metrics`] per group.
    pub fn evaluate(
        &self,
        dataset: &Dataset,
        test: &[usize],
        predictions: &[Motion],
        position_stats: &PositionStats,
        meter: Option<&dyn PenetrationMeter>,
    ) -> Result<Vec<Metrics>, Error> {
        if predictions.len() != test.len() {
            return Err(Error::Mismatch(format!(
                "{} test windows but {} predictions",
                test.len(),
                predictions.len()
            )));
        }
        self.groups
            .iter()
            .map(|(_, at)| {
                let windows: Vec<usize> = at.iter().map(|&i| test[i]).collect();
                let predicted: Vec<Motion> = at.iter().map(|&i| predictions[i].clone()).collect();
                evaluate(dataset, &windows, &predicted, position_stats, meter)
            })
            .collect()
    }

    /// The characters' names and window counts, for a [`BodyReport`].
    pub fn bodies(&self, dataset: &Dataset) -> Vec<BodyWindows> {
        self.groups
            .iter()
            .map(|(c, at)| BodyWindows {
                name: dataset.manifest.characters[*c].name.clone(),
                windows: at.len(),
            })
            .collect()
    }
}

/// One test character of a [`BodyReport`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyWindows {
    /// The character's name.
    pub name: String,
    /// Its test windows.
    pub windows: usize,
}

/// One model or curve of a [`BodyReport`], body by body (mean and spread over its seeds).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyRow {
    /// The row's label, as in the summary table.
    pub name: String,
    /// Mean joint position error per body, centimetres.
    pub position_cm: Vec<crate::MeanStd>,
    /// Mean deepest self-penetration per masked frame per body, millimetres (with a meter).
    pub penetration_mm: Vec<Option<crate::MeanStd>>,
}

impl BodyRow {
    /// Summarises one [`Metrics`] list per seed (each holding one entry per body).
    pub fn of_seeds(name: String, per_seed: &[Vec<Metrics>]) -> BodyRow {
        let n_bodies = per_seed.first().map_or(0, Vec::len);
        let values = |b: usize, f: &dyn Fn(&Metrics) -> Option<f64>| -> Option<crate::MeanStd> {
            let values: Option<Vec<f64>> = per_seed.iter().map(|seed| f(&seed[b])).collect();
            values.map(|v| crate::MeanStd::of(&v))
        };
        BodyRow {
            name,
            position_cm: (0..n_bodies)
                .map(|b| values(b, &|m| Some(m.position_error_cm)).unwrap_or_default())
                .collect(),
            penetration_mm: (0..n_bodies)
                .map(|b| values(b, &|m| m.penetration_mm))
                .collect(),
        }
    }
}

/// Position error and self-penetration per test body, for every model and curve.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BodyReport {
    /// The test characters, in manifest order.
    pub bodies: Vec<BodyWindows>,
    /// The models' rows, then the curves', then the ground truth's (penetration only).
    pub rows: Vec<BodyRow>,
}

impl BodyReport {
    /// The report as Markdown: one line per body, one column per row ("position / penetration").
    pub fn markdown(&self) -> String {
        let mut md = String::from(
            "Per test body: mean joint position error (cm) / mean deepest self-penetration per \
             masked frame (mm; the ground truth's own in the last column).\n\n| body | windows |",
        );
        for row in &self.rows {
            md.push_str(&format!(" {} |", row.name));
        }
        md.push_str("\n|---|---:|");
        md.push_str(&"---:|".repeat(self.rows.len()));
        md.push('\n');
        for (b, body) in self.bodies.iter().enumerate() {
            md.push_str(&format!("| {} | {} |", body.name, body.windows));
            for row in &self.rows {
                let position = row.position_cm.get(b);
                let penetration = row.penetration_mm.get(b).copied().flatten();
                let cell = match (row.is_truth(), position, penetration) {
                    (true, _, Some(p)) => p.show(2),
                    (true, _, None) => "-".into(),
                    (false, Some(x), Some(p)) => format!("{} / {}", x.show(2), p.show(2)),
                    (false, Some(x), None) => x.show(2),
                    (false, None, _) => "-".into(),
                };
                md.push_str(&format!(" {cell} |"));
            }
            md.push('\n');
        }
        md
    }
}

/// The label of the ground truth's row (its position error is zero by definition).
pub const TRUTH_ROW: &str = "Ground truth";

impl BodyRow {
    fn is_truth(&self) -> bool {
        self.name == TRUTH_ROW
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic_dataset;

    #[test]
    fn groups_follow_the_characters_and_rows_render_per_body() {
        let dataset = synthetic_dataset(4, 2);
        let test: Vec<usize> = (0..dataset.character.len()).collect();
        let groups = BodyGroups::of(&dataset, &test);
        let n_characters = dataset.manifest.characters.len();
        assert!(n_characters >= 2);
        assert_eq!(groups.len(), n_characters);
        let bodies = groups.bodies(&dataset);
        assert_eq!(
            bodies.iter().map(|b| b.windows).sum::<usize>(),
            test.len(),
            "every test window in exactly one body"
        );
        let truth: Vec<Motion> = test
            .iter()
            .map(|&w| Motion::from_dataset(&dataset, w))
            .collect();
        let stats = PositionStats::from_windows(&dataset, &test);
        let exact = groups
            .evaluate(&dataset, &test, &truth, &stats, None)
            .unwrap();
        assert_eq!(exact.len(), n_characters);
        assert!(exact.iter().all(|m| m.position_error_cm < 1e-6));
        // A prediction off by 0.1 rad on every angle of the first character's windows only.
        let mut off = truth.clone();
        for (at, &w) in test.iter().enumerate() {
            if dataset.character[w] == 0 {
                off[at].euler.iter_mut().for_each(|v| *v += 0.1);
            }
        }
        let per_body = groups
            .evaluate(&dataset, &test, &off, &stats, None)
            .unwrap();
        assert!(per_body[0].position_error_cm > 0.1);
        assert!(per_body[1..].iter().all(|m| m.position_error_cm < 1e-6));
        let report = BodyReport {
            bodies,
            rows: vec![BodyRow::of_seeds(
                "model".into(),
                &[per_body.clone(), exact],
            )],
        };
        let md = report.markdown();
        let first = md
            .lines()
            .find(|l| l.starts_with(&format!("| {} |", report.bodies[0].name)))
            .unwrap();
        assert!(first.contains(" ± "), "two seeds give a spread: {first}");
        assert!(groups
            .evaluate(&dataset, &test[1..], &off, &stats, None)
            .is_err());
    }
}
