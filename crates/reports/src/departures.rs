//! The departures table: single-flag experiments against a reference run, from the tables and
//! checkpoints the ablation runs left behind (nothing is trained here).
//!
//! A spec (TOML) lists the rows, the reference first:
//!
//! ```toml
//! section = "departures-one-bf16"
//! figure = "docs/figures/departures_one_bf16_validation.png"
//! [[row]]
//! label = "the scale recipe (reference)"
//! flag = ""
//! results = "results/all-morph-one-bf16"
//! run = "runs/all-morph-scale/one-radius-seed0-bf16"
//! ```
//!
//! Each row reads `ablation-scale.json` in its `results` folder (the model row named `model`, or
//! the first row) and the run's history (`run/last/trainer.json`). A row whose table is missing
//! is shown as not yet run, or as the step its training has reached, so the table can be
//! regenerated while the experiments are still under way.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use eval::{Summary, SummaryRow};
use serde::Deserialize;
use training::{EpochLog, TrainerState};

/// The table file every ablation run writes into its results folder.
pub const TABLE_FILE: &str = "ablation-scale.json";
/// The radius-swap report beside it (models with radius only).
pub const SWAP_FILE: &str = "ablation-scale-swap.json";

/// A departures spec.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Name of the generated section in the results Markdown.
    pub section: String,
    /// Where to draw the validation curves of every row (optional).
    #[serde(default)]
    pub figure: Option<PathBuf>,
    /// The rows, the reference first.
    #[serde(rename = "row")]
    pub rows: Vec<RowSpec>,
}

/// One experiment: a flag changed against the reference.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RowSpec {
    /// What the row is, in words.
    pub label: String,
    /// The command-line flag(s) that make it (empty for the reference).
    #[serde(default)]
    pub flag: String,
    /// The ablation's `--out` folder (holds `ablation-scale.json`).
    pub results: PathBuf,
    /// The run's folder (holds `last/trainer.json`).
    pub run: PathBuf,
    /// The model row's name in the table (default: its first row).
    #[serde(default)]
    pub model: Option<String>,
}

impl Spec {
    /// Reads and checks a spec; paths inside it are taken relative to `root`.
    pub fn read(path: &Path, root: &Path) -> Result<Spec> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the departures spec {}", path.display()))?;
        let mut spec: Spec = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: not a departures spec: {e}", path.display()))?;
        if spec.rows.is_empty() {
            bail!(
                "{}: no [[row]] (the reference row comes first)",
                path.display()
            );
        }
        if spec.section.trim().is_empty()
            || !spec
                .section
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            bail!(
                "{}: section '{}' must be letters, digits, '-' or '_'",
                path.display(),
                spec.section
            );
        }
        for row in &mut spec.rows {
            row.results = root.join(&row.results);
            row.run = root.join(&row.run);
        }
        spec.figure = spec.figure.map(|f| root.join(f));
        Ok(spec)
    }
}

/// What is known of one row.
#[derive(Clone, Debug)]
pub struct RowReport {
    /// The spec's row.
    pub spec: RowSpec,
    /// Its model row of the ablation table, once evaluated.
    pub metrics: Option<SummaryRow>,
    /// The run's log (empty before its first checkpoint).
    pub history: Vec<EpochLog>,
    /// How far the radius swap moves heavy's arms towards slim's, percent (mean over seeds;
    /// models with radius only).
    pub swap_shift_pct: Option<f64>,
}

impl RowReport {
    fn best(&self) -> Option<&EpochLog> {
        // Step 0 is the model before training, not a point the run reached.
        experiments::best_entry(self.history.get(1..).unwrap_or_default())
    }
}

/// The whole report: rows, and the baselines of the reference's table.
#[derive(Clone, Debug)]
pub struct Report {
    /// Rows in spec order, the reference first.
    pub rows: Vec<RowReport>,
    /// The reference table's baseline rows (SLERP, linear, cubic).
    pub baselines: Vec<SummaryRow>,
    /// The reference table's protocol sentence.
    pub protocol: Option<String>,
}

/// Reads every row's table and log. A table that exists but cannot be read, or lacks the named
/// model row, is an error naming the file; a missing one is a row not yet evaluated.
pub fn collect(spec: &Spec) -> Result<Report> {
    let mut rows = Vec::new();
    let mut baselines = Vec::new();
    let mut protocol = None;
    for (i, row) in spec.rows.iter().enumerate() {
        let table_path = row.results.join(TABLE_FILE);
        let mut metrics = None;
        if table_path.exists() {
            let text = std::fs::read_to_string(&table_path)
                .with_context(|| format!("cannot read {}", table_path.display()))?;
            let summary: Summary = serde_json::from_str(&text).map_err(|e| {
                anyhow::anyhow!("{}: not an ablation table: {e}", table_path.display())
            })?;
            let found = match &row.model {
                Some(name) => summary.rows.iter().find(|r| &r.name == name),
                None => summary.rows.first(),
            };
            let Some(found) = found else {
                bail!(
                    "{}: no row named '{}' (rows: {})",
                    table_path.display(),
                    row.model.as_deref().unwrap_or(""),
                    summary
                        .rows
                        .iter()
                        .map(|r| r.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            };
            metrics = Some(found.clone());
            if i == 0 {
                baselines = summary
                    .rows
                    .iter()
                    .filter(|r| r.train_minutes.is_none() && r.runtime_ms.is_none())
                    .cloned()
                    .collect();
                protocol = Some(summary.protocol.clone());
            }
        }
        let swap_path = row.results.join(SWAP_FILE);
        let swap_shift_pct = match (&metrics, std::fs::read_to_string(&swap_path)) {
            (Some(m), Ok(text)) => {
                let report: eval::SwapReport = serde_json::from_str(&text).map_err(|e| {
                    anyhow::anyhow!("{}: not a radius-swap report: {e}", swap_path.display())
                })?;
                report
                    .rows
                    .iter()
                    .find(|r| r.name == m.name && !r.measures.is_empty())
                    .map(|r| {
                        r.measures.iter().map(|m| m.shift_pct()).sum::<f64>()
                            / r.measures.len() as f64
                    })
            }
            _ => None,
        };
        let state_path = row.run.join("last").join(training::TRAINER_FILE);
        let history = match std::fs::read_to_string(&state_path) {
            Ok(text) => {
                serde_json::from_str::<TrainerState>(&text)
                    .map_err(|e| {
                        anyhow::anyhow!("{}: not a trainer state: {e}", state_path.display())
                    })?
                    .history
            }
            Err(_) => Vec::new(),
        };
        rows.push(RowReport {
            spec: row.clone(),
            metrics,
            history,
            swap_shift_pct,
        });
    }
    Ok(Report {
        rows,
        baselines,
        protocol,
    })
}

impl Report {
    /// The table as Markdown, with the command that made it.
    pub fn markdown(&self, command: &str) -> String {
        let reference = self.rows.first().and_then(|r| r.metrics.as_ref());
        let mut out = format!("Made by `{command}` from the runs' tables and logs.\n\n");
        if let Some(protocol) = &self.protocol {
            out.push_str(&format!("Reference: {protocol}.\n\n"));
        }
        // The cubic base's validation loss, step 0 of the reference run: every row validates on
        // the same windows, and a run without the base starts elsewhere.
        let base_val = self
            .rows
            .first()
            .and_then(|r| r.history.first())
            .map(|h| h.val_loss);
        out.push_str("| Run | Flag | Loss | Loss against the reference | Rotation (deg) | Position (cm) | Root (cm) | L2P | Penetration (mm) | Radius swap: shift towards slim | Best validation (against the base's) | Best step / steps trained | Training (min) |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
        for row in &self.rows {
            let flag = if row.spec.flag.is_empty() {
                String::new()
            } else {
                format!("`{}`", row.spec.flag)
            };
            let best = row.best();
            let validation = match (best, base_val) {
                (Some(b), Some(base)) if base.is_finite() && base > 0.0 => format!(
                    "{:.5} ({:+.1}%)",
                    b.val_loss,
                    (b.val_loss / base - 1.0) * 100.0
                ),
                _ => String::new(),
            };
            let steps = match (best, row.history.last()) {
                (Some(b), Some(last)) => format!("{} / {}", b.epoch, last.epoch),
                _ => String::new(),
            };
            match &row.metrics {
                Some(m) => {
                    let against = match reference {
                        Some(r) if r.loss.mean > 0.0 => {
                            format!("{:+.1}%", (m.loss.mean / r.loss.mean - 1.0) * 100.0)
                        }
                        _ => String::new(),
                    };
                    out.push_str(&format!(
                        "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                        row.spec.label,
                        flag,
                        show(&m.loss, 5),
                        against,
                        error_cells(m),
                        row.swap_shift_pct
                            .map(|p| format!("{p:.1}%"))
                            .unwrap_or_default(),
                        validation,
                        steps,
                        m.train_minutes
                            .map(|t| format!("{t:.1}"))
                            .unwrap_or_default(),
                    ));
                }
                None => {
                    let state = match row.history.last() {
                        Some(last) => format!("training: step {} so far", last.epoch),
                        None => "not yet run".to_string(),
                    };
                    out.push_str(&format!(
                        "| {} | {} | {} |  |  |  |  |  |  |  | {} | {} |  |\n",
                        row.spec.label, flag, state, validation, steps
                    ));
                }
            }
        }
        for base in &self.baselines {
            out.push_str(&format!(
                "| {} |  | {} |  | {} |  |  |  |  |\n",
                base.name,
                show(&base.loss, 5),
                error_cells(base)
            ));
        }
        out.push_str("\nLoss: the paper's depth-weighted L1 over the masked frames of the test windows; against the reference: relative to the first row. Radius swap: heavy's test windows predicted with slim's radii, how far the mean upper-arm elevation moves from heavy's own prediction towards slim's (100%: all the way; negative: away). Best validation: the lowest validation loss of the run's log (the checkpoint evaluated), against the base's validation loss (step 0 of the reference run: every row validates on the same windows); for a row of several seeds, the log and steps are those of the run named in the spec.\n");
        out
    }

    /// Every row's validation curve, and the reference's base, for [`pictures::plot_curves`].
    pub fn validation_series(&self) -> Vec<pictures::CurveSeries> {
        let mut series: Vec<pictures::CurveSeries> = self
            .rows
            .iter()
            .filter(|r| r.history.len() > 1)
            .map(|r| pictures::CurveSeries {
                label: short_label(&r.spec),
                points: r
                    .history
                    .iter()
                    .skip(1)
                    .filter(|h| h.val_loss.is_finite())
                    .map(|h| (h.epoch as f32, h.val_loss))
                    .collect(),
            })
            .collect();
        let base = self
            .rows
            .first()
            .and_then(|r| r.history.first())
            .map(|h| h.val_loss);
        let last = self
            .rows
            .iter()
            .filter_map(|r| r.history.last())
            .map(|h| h.epoch)
            .max()
            .unwrap_or(1) as f32;
        if let Some(base) = base.filter(|b| b.is_finite()) {
            series.push(pictures::CurveSeries {
                label: "BASE (VAL)".into(),
                points: vec![(1.0, base), (last.max(2.0), base)],
            });
        }
        series
    }
}

/// The rotation, position, root, L2P and penetration cells of a table row.
fn error_cells(m: &SummaryRow) -> String {
    format!(
        "{:.2} | {} | {:.2} | {:.3} | {}",
        m.rotation_deg.mean,
        show(&m.position_cm, 2),
        m.root_cm.mean,
        m.l2p.mean,
        m.penetration_mm
            .map(|p| format!("{:.2}", p.mean))
            .unwrap_or_default()
    )
}

/// A mean, with its standard deviation and seed count when there are several seeds.
fn show(value: &eval::MeanStd, digits: usize) -> String {
    if value.n > 1 {
        format!(
            "{:.*} ± {:.*} ({} seeds)",
            digits, value.mean, digits, value.std, value.n
        )
    } else {
        format!("{:.*}", digits, value.mean)
    }
}

/// The legend label of a row: its flag (the reference: `REFERENCE`), upper case, as the
/// canvas's font draws it.
fn short_label(row: &RowSpec) -> String {
    let text = if row.flag.is_empty() {
        "REFERENCE".to_string()
    } else {
        row.flag.trim_start_matches("--").to_string()
    };
    text.to_uppercase()
}

#[cfg(test)]
mod tests {
    use super::*;
    use eval::MeanStd;

    fn one(v: f64) -> MeanStd {
        MeanStd::of(&[v])
    }

    fn model_row(name: &str, loss: f64) -> SummaryRow {
        SummaryRow {
            name: name.into(),
            loss: one(loss),
            runtime_ms: Some(1.0),
            rotation_deg: one(3.0),
            position_cm: one(2.5),
            root_cm: one(1.5),
            l2p: one(0.6),
            penetration_mm: Some(one(0.5)),
            train_minutes: Some(14.0),
            ..Default::default()
        }
    }

    fn write_table(dir: &Path, rows: Vec<SummaryRow>) {
        std::fs::create_dir_all(dir).unwrap();
        let summary = Summary {
            dataset: "morph".into(),
            protocol: "protocol scale, test".into(),
            rows,
            notes: vec![],
        };
        std::fs::write(
            dir.join(TABLE_FILE),
            serde_json::to_string(&summary).unwrap(),
        )
        .unwrap();
    }

    fn write_state(run: &Path, vals: &[(usize, f32)]) {
        let dir = run.join("last");
        std::fs::create_dir_all(&dir).unwrap();
        let history: Vec<serde_json::Value> = vals
            .iter()
            .map(|&(step, val)| {
                serde_json::json!({"epoch": step, "train_loss": 0.01, "val_loss": val, "seconds": 1.0})
            })
            .collect();
        let state = serde_json::json!({
            "train": serde_json::to_value(training::TrainConfig::default()).unwrap(),
            "epoch": 0, "step": vals.last().map_or(0, |v| v.0),
            "rng": serde_json::to_value(kernels::Rng::new(1)).unwrap(),
            "history": history,
        });
        std::fs::write(dir.join(training::TRAINER_FILE), state.to_string()).unwrap();
    }

    fn spec_text() -> &'static str {
        r#"
section = "departures-test"
figure = "fig.png"
[[row]]
label = "reference"
results = "results/ref"
run = "runs/ref"
[[row]]
label = "longer"
flag = "--steps 24000"
results = "results/long"
run = "runs/long"
[[row]]
label = "not started"
flag = "--dropout 0"
results = "results/none"
run = "runs/none"
"#
    }

    #[test]
    fn rows_compare_with_the_reference_and_unfinished_rows_say_where_they_are() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::write(root.join("spec.toml"), spec_text()).unwrap();
        let mut baseline = model_row("Cubic interpolation (the models' base)", 0.0173);
        baseline.runtime_ms = None;
        baseline.train_minutes = None;
        write_table(
            &root.join("results/ref"),
            vec![model_row("One-token + radius", 0.0100), baseline],
        );
        write_state(
            &root.join("runs/ref"),
            &[(0, 0.0060), (500, 0.0050), (1000, 0.0045)],
        );
        // A run that starts elsewhere (no base) is still compared with the reference's base.
        write_state(&root.join("runs/long"), &[(0, 0.0300), (500, 0.0048)]);
        let spec = Spec::read(&root.join("spec.toml"), root).unwrap();
        assert_eq!(spec.figure.as_deref(), Some(root.join("fig.png").as_path()));
        let report = collect(&spec).unwrap();
        let md = report.markdown("cargo xtask departures --spec spec.toml");
        let lines: Vec<&str> = md.lines().filter(|l| l.starts_with("| ")).collect();
        // Header, reference, the run in training, the one not started, the baseline.
        assert_eq!(lines.len(), 5, "{md}");
        assert!(lines[1].contains("| 0.01000 | +0.0% |"), "{md}");
        assert!(lines[1].contains("0.00450 (-25.0%)"), "{md}");
        assert!(lines[1].contains("| 1000 / 1000 |"), "{md}");
        assert!(lines[2].contains("training: step 500 so far"), "{md}");
        assert!(lines[2].contains("`--steps 24000`"), "{md}");
        assert!(lines[2].contains("0.00480 (-20.0%)"), "{md}");
        assert!(lines[3].contains("not yet run"), "{md}");
        assert!(
            lines[4].contains("Cubic interpolation") && lines[4].contains("0.01730"),
            "{md}"
        );
        // Now the longer run is evaluated: it is compared with the reference.
        write_table(
            &root.join("results/long"),
            vec![model_row("One-token + radius", 0.0095)],
        );
        let md = collect(&spec).unwrap().markdown("x");
        assert!(md.contains("| 0.00950 | -5.0% |"), "{md}");
        // Its radius swap moved heavy's arms a quarter of the way to slim's.
        let swap = eval::SwapReport {
            rows: vec![eval::SwapRow {
                name: "One-token + radius".into(),
                measures: vec![eval::SwapMeasure {
                    own_deg: 50.0,
                    swapped_deg: 49.0,
                    light_deg: 46.0,
                    ..Default::default()
                }],
            }],
            ..Default::default()
        };
        std::fs::write(
            root.join("results/long").join(SWAP_FILE),
            serde_json::to_string(&swap).unwrap(),
        )
        .unwrap();
        let md = collect(&spec).unwrap().markdown("x");
        assert!(md.contains("| 0.50 | 25.0% | 0.00480 (-20.0%) |"), "{md}");
        // A reference of three seeds shows their spread.
        let mut seeds = model_row("One-token + radius", 0.0);
        seeds.loss = MeanStd::of(&[0.0099, 0.0100, 0.0101]);
        write_table(&root.join("results/ref"), vec![seeds]);
        let md = collect(&spec).unwrap().markdown("x");
        assert!(
            md.contains("| 0.01000 ± 0.00010 (3 seeds) | +0.0% |"),
            "{md}"
        );
        assert!(md.contains("| 0.00950 | -5.0% |"), "{md}");
        // Two curves drawn (the third run has no log) and the base's line.
        let series = collect(&spec).unwrap().validation_series();
        let labels: Vec<&str> = series.iter().map(|s| s.label.as_str()).collect();
        assert_eq!(labels, ["REFERENCE", "STEPS 24000", "BASE (VAL)"]);
        assert_eq!(series[0].points, vec![(500.0, 0.0050), (1000.0, 0.0045)]);
    }

    #[test]
    fn bad_specs_and_tables_are_errors_that_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let spec_path = root.join("spec.toml");
        std::fs::write(&spec_path, "section = \"x\"\nrow = []\n").unwrap();
        let err = Spec::read(&spec_path, root).unwrap_err().to_string();
        assert!(
            err.contains("spec.toml") && err.contains("no [[row]]"),
            "{err}"
        );
        std::fs::write(
            &spec_path,
            "section = \"a b\"\n[[row]]\nlabel=\"r\"\nresults=\"r\"\nrun=\"r\"\n",
        )
        .unwrap();
        let err = Spec::read(&spec_path, root).unwrap_err().to_string();
        assert!(err.contains("section 'a b'"), "{err}");
        std::fs::write(
            &spec_path,
            "section = \"x\"\n[[row]]\nlabel=\"r\"\nresult=\"r\"\nrun=\"r\"\n",
        )
        .unwrap();
        let err = Spec::read(&spec_path, root).unwrap_err().to_string();
        assert!(
            err.contains("spec.toml") && err.contains("not a departures spec"),
            "{err}"
        );
        let err = Spec::read(&root.join("missing.toml"), root)
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.toml"), "{err}");
        // A table that is not JSON, and one without the named row.
        std::fs::write(&spec_path, spec_text()).unwrap();
        let spec = Spec::read(&spec_path, root).unwrap();
        std::fs::create_dir_all(root.join("results/ref")).unwrap();
        std::fs::write(root.join("results/ref").join(TABLE_FILE), "{ not json").unwrap();
        let err = collect(&spec).unwrap_err().to_string();
        assert!(
            err.contains(TABLE_FILE) && err.contains("not an ablation table"),
            "{err}"
        );
        let mut named = spec.clone();
        named.rows[0].model = Some("Bone-token".into());
        write_table(
            &root.join("results/ref"),
            vec![model_row("One-token", 0.01)],
        );
        let err = collect(&named).unwrap_err().to_string();
        assert!(
            err.contains("no row named 'Bone-token'") && err.contains("One-token"),
            "{err}"
        );
    }
}
