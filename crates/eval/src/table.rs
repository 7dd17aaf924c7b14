//! Summary tables: mean and standard deviation over seeds, as Markdown, JSON and CSV.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::Error;

/// Mean and sample standard deviation of a few values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for fewer than two values).
    pub std: f64,
    /// Number of values.
    pub n: usize,
}

impl MeanStd {
    /// Summarises `values`.
    pub fn of(values: &[f64]) -> MeanStd {
        let n = values.len();
        if n == 0 {
            return MeanStd::default();
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        MeanStd { mean, std, n }
    }

    pub(crate) fn show(&self, digits: usize) -> String {
        if self.n > 1 {
            format!("{:.*} ± {:.*}", digits, self.mean, digits, self.std)
        } else {
            format!("{:.*}", digits, self.mean)
        }
    }
}

/// One row of the ablation table (a configuration, or the baseline).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SummaryRow {
    /// Row label, e.g. `Bone-token + radius` or `SLERP baseline`.
    pub name: String,
    /// The paper's loss.
    pub loss: MeanStd,
    /// Relative decrement of the loss with radius against the no-radius twin, percent.
    pub decrement_pct: Option<f64>,
    /// Inference time per 40-frame sequence at batch 1, milliseconds.
    pub runtime_ms: Option<f64>,
    /// Geodesic rotation error, degrees.
    pub rotation_deg: MeanStd,
    /// Global position error, centimetres.
    pub position_cm: MeanStd,
    /// Root position error, centimetres.
    #[serde(default)]
    pub root_cm: MeanStd,
    /// LAFAN1 L2Q.
    pub l2q: MeanStd,
    /// LAFAN1 L2P.
    pub l2p: MeanStd,
    /// LAFAN1 NPSS.
    pub npss: MeanStd,
    /// Self-penetration, millimetres (when measured).
    pub penetration_mm: Option<MeanStd>,
    /// Training time per run, minutes.
    pub train_minutes: Option<f64>,
}

/// A whole table with its context.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Dataset name.
    pub dataset: String,
    /// Protocol description (windows, epochs, seeds).
    pub protocol: String,
    /// Rows, configurations first, the baseline last.
    pub rows: Vec<SummaryRow>,
    /// Sentences printed under the table.
    pub notes: Vec<String>,
}

impl Summary {
    /// The table as Markdown (like the paper's Table 1, plus the other metrics).
    pub fn markdown(&self) -> String {
        let mut out = format!(
            "Dataset `{}`; {}.\n\n| Design | Loss | Decrement with radius | Runtime (ms/seq) | Rotation (deg) | Position (cm) | Root (cm) | L2Q | L2P | NPSS | Penetration (mm) |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
            self.dataset, self.protocol
        );
        for row in &self.rows {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                row.name,
                row.loss.show(4),
                row.decrement_pct
                    .map(|d| format!("{d:.1}%"))
                    .unwrap_or_else(|| "".into()),
                row.runtime_ms
                    .map(|r| format!("{r:.2}"))
                    .unwrap_or_else(|| "".into()),
                row.rotation_deg.show(2),
                row.position_cm.show(2),
                row.root_cm.show(2),
                row.l2q.show(3),
                row.l2p.show(3),
                row.npss.show(4),
                row.penetration_mm
                    .map(|p| p.show(2))
                    .unwrap_or_else(|| "n/a".into()),
            ));
        }
        for note in &self.notes {
            out.push_str(&format!("\n{note}\n"));
        }
        out
    }

    /// The table as CSV (means and standard deviations in separate columns).
    pub fn csv(&self) -> String {
        let mut out = String::from("name,loss_mean,loss_std,decrement_pct,runtime_ms,rotation_deg_mean,rotation_deg_std,position_cm_mean,position_cm_std,root_cm_mean,root_cm_std,l2q_mean,l2q_std,l2p_mean,l2p_std,npss_mean,npss_std,penetration_mm_mean,train_minutes,n_seeds\n");
        let opt = |v: Option<f64>| v.map(|v| format!("{v}")).unwrap_or_default();
        for row in &self.rows {
            out.push_str(&format!(
                "\"{}\",{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                row.name,
                row.loss.mean,
                row.loss.std,
                opt(row.decrement_pct),
                opt(row.runtime_ms),
                row.rotation_deg.mean,
                row.rotation_deg.std,
                row.position_cm.mean,
                row.position_cm.std,
                row.root_cm.mean,
                row.root_cm.std,
                row.l2q.mean,
                row.l2q.std,
                row.l2p.mean,
                row.l2p.std,
                row.npss.mean,
                row.npss.std,
                opt(row.penetration_mm.map(|p| p.mean)),
                opt(row.train_minutes),
                row.loss.n,
            ));
        }
        out
    }
}

/// Writes `stem.md`, `stem.json` and `stem.csv` into `dir` (atomically); returns the paths.
pub fn write_tables(dir: &Path, stem: &str, summary: &Summary) -> Result<Vec<PathBuf>, Error> {
    let json = serde_json::to_vec_pretty(summary).map_err(|err| Error::Serialise {
        path: dir.join(format!("{stem}.json")),
        problem: err.to_string(),
    })?;
    let outputs = [
        (
            dir.join(format!("{stem}.md")),
            summary.markdown().into_bytes(),
        ),
        (dir.join(format!("{stem}.json")), json),
        (dir.join(format!("{stem}.csv")), summary.csv().into_bytes()),
    ];
    let mut paths = Vec::new();
    for (path, bytes) in outputs {
        makehuman::write_atomically(&path, &bytes)?;
        paths.push(path);
    }
    Ok(paths)
}
