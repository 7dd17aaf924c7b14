//! The radius-swap test of the paper's Figure 6, over a dataset's test windows: a heavy
//! character's windows predicted with a light character's radii should move like the light one.
//! The measure is the shoulder abduction (docs/DECISIONS.md, "tokens, model and evaluation"): how far the upper arms are raised
//! from hanging straight down, averaged over both arms and the masked frames.

use glam::Vec3;
use motion_data::Dataset;
use serde::{Deserialize, Serialize};

use crate::metrics::{forward_kinematics, Motion};
use crate::table::MeanStd;
use crate::Error;
use contract::masked_frames;
use contract::Topology;

/// Test windows of two characters, paired by take and first frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SwapPairs {
    /// Index of the heavy character (whose windows are predicted with swapped radii).
    pub heavy: usize,
    /// Index of the light character (whose radii are swapped in).
    pub light: usize,
    /// `(heavy window, light window)` pairs of the same take and start.
    pub pairs: Vec<(usize, usize)>,
}

impl SwapPairs {
    /// Pairs the windows of `heavy` and `light` among `windows` (typically the test windows).
    pub fn find(
        dataset: &Dataset,
        windows: &[usize],
        heavy: &str,
        light: &str,
    ) -> Result<SwapPairs, Error> {
        let index = |name: &str| {
            dataset
                .manifest
                .character_index(name)
                .map_err(Error::Mismatch)
        };
        let (h, l) = (index(heavy)?, index(light)?);
        let pairs: Vec<(usize, usize)> = windows
            .iter()
            .filter(|&&w| dataset.character[w] as usize == h)
            .filter_map(|&w| {
                windows
                    .iter()
                    .find(|&&v| {
                        dataset.character[v] as usize == l
                            && dataset.take[v] == dataset.take[w]
                            && dataset.start[v] == dataset.start[w]
                    })
                    .map(|&v| (w, v))
            })
            .collect();
        if pairs.is_empty() {
            return Err(Error::Mismatch(format!(
                "no windows of '{heavy}' and '{light}' share a take and start"
            )));
        }
        Ok(SwapPairs {
            heavy: h,
            light: l,
            pairs,
        })
    }
}

/// Mean upper-arm elevation over the masked frames of `motion`, posed on the skeleton of window
/// `window`'s character: degrees from hanging straight down, both arms.
pub fn arm_elevation_deg(dataset: &Dataset, window: usize, motion: &Motion) -> Result<f64, Error> {
    let names: Vec<&str> = dataset
        .manifest
        .joints
        .iter()
        .map(|j| j.name.as_str())
        .collect();
    let offsets = &dataset.manifest.characters[dataset.character[window] as usize].rest_offsets_m;
    arm_elevation_of(&crate::topology_of(dataset), &names, offsets, motion)
}

/// [`arm_elevation_deg`] on a skeleton with these joint names and rest offsets.
pub fn arm_elevation_of(
    skeleton: &Topology,
    names: &[&str],
    rest_offsets_m: &[[f32; 3]],
    motion: &Motion,
) -> Result<f64, Error> {
    let joint = |name: &str| names.iter().position(|j| *j == name);
    let arms: Vec<(usize, usize)> = [("upperarm_l", "forearm_l"), ("upperarm_r", "forearm_r")]
        .iter()
        .filter_map(|(a, b)| Some((joint(a)?, joint(b)?)))
        .collect();
    if arms.is_empty() {
        return Err(Error::Mismatch(
            "the skeleton has no upperarm_l/forearm_l or upperarm_r/forearm_r joints".into(),
        ));
    }
    let mut total = 0.0f64;
    let mut count = 0usize;
    for frame in masked_frames() {
        let (_, positions) = forward_kinematics(skeleton, rest_offsets_m, motion, frame);
        for &(shoulder, elbow) in &arms {
            let direction = (positions[elbow] - positions[shoulder]).normalize_or_zero();
            total += direction.dot(-Vec3::Y).clamp(-1.0, 1.0).acos().to_degrees() as f64;
            count += 1;
        }
    }
    Ok(total / count.max(1) as f64)
}

/// One model's swap measurements, means over the paired windows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SwapMeasure {
    /// Heavy windows predicted with heavy's radii: arm elevation, degrees.
    pub own_deg: f64,
    /// Heavy windows predicted with light's radii: arm elevation, degrees.
    pub swapped_deg: f64,
    /// The paired light windows predicted with light's radii: arm elevation, degrees.
    pub light_deg: f64,
    /// Heavy's self-penetration with its own radii, mm (when measured).
    pub own_penetration_mm: Option<f64>,
    /// Heavy's self-penetration with light's radii, mm (when measured).
    pub swapped_penetration_mm: Option<f64>,
}

impl SwapMeasure {
    /// How far the swap moves heavy's arms towards light's prediction, percent of the gap between
    /// the two (100: like light; 0: no effect; negative: away from it).
    pub fn shift_pct(&self) -> f64 {
        let gap = self.light_deg - self.own_deg;
        if gap.abs() < 1e-9 {
            0.0
        } else {
            100.0 * (self.swapped_deg - self.own_deg) / gap
        }
    }
}

/// Swap measurements of one configuration, one per seed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SwapRow {
    /// Configuration label.
    pub name: String,
    /// Per seed.
    pub measures: Vec<SwapMeasure>,
}

/// The swap report of an ablation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SwapReport {
    /// Heavy character's name.
    pub heavy: String,
    /// Light character's name.
    pub light: String,
    /// Paired windows.
    pub n_pairs: usize,
    /// Ground-truth arm elevation of heavy's windows, degrees.
    pub truth_heavy_deg: f64,
    /// Ground-truth arm elevation of light's windows, degrees.
    pub truth_light_deg: f64,
    /// One row per configuration with radius.
    pub rows: Vec<SwapRow>,
}

impl SwapReport {
    /// The ground-truth elevations of the pairs.
    pub fn new(dataset: &Dataset, pairs: &SwapPairs) -> Result<SwapReport, Error> {
        let mut heavy = 0.0;
        let mut light = 0.0;
        for &(h, l) in &pairs.pairs {
            heavy += arm_elevation_deg(dataset, h, &Motion::from_dataset(dataset, h))?;
            light += arm_elevation_deg(dataset, l, &Motion::from_dataset(dataset, l))?;
        }
        let n = pairs.pairs.len().max(1) as f64;
        Ok(SwapReport {
            heavy: dataset.manifest.characters[pairs.heavy].name.clone(),
            light: dataset.manifest.characters[pairs.light].name.clone(),
            n_pairs: pairs.pairs.len(),
            truth_heavy_deg: heavy / n,
            truth_light_deg: light / n,
            rows: Vec::new(),
        })
    }

    /// The report as Markdown: one row per configuration, mean ± standard deviation over seeds.
    pub fn markdown(&self) -> String {
        let (h, l) = (&self.heavy, &self.light);
        let mut out = format!(
            "Radius swap ({} paired test windows): upper-arm elevation over the gap, degrees from hanging down.\n\n| Design | {h}, own radii | {h}, {l}'s radii | {l}, own radii | shift towards {l} | {h} penetration, own / {l}'s radii (mm) |\n|---|---:|---:|---:|---:|---:|\n",
            self.n_pairs
        );
        out.push_str(&format!(
            "| ground truth | {:.2} |  | {:.2} |  |  |\n",
            self.truth_heavy_deg, self.truth_light_deg
        ));
        for row in &self.rows {
            let of = |f: fn(&SwapMeasure) -> f64| {
                MeanStd::of(&row.measures.iter().map(f).collect::<Vec<_>>())
            };
            let penetration = match row
                .measures
                .iter()
                .map(|m| Some((m.own_penetration_mm?, m.swapped_penetration_mm?)))
                .collect::<Option<Vec<_>>>()
            {
                Some(values) if !values.is_empty() => {
                    let own = MeanStd::of(&values.iter().map(|v| v.0).collect::<Vec<_>>());
                    let swapped = MeanStd::of(&values.iter().map(|v| v.1).collect::<Vec<_>>());
                    format!("{} / {}", own.show(2), swapped.show(2))
                }
                _ => String::new(),
            };
            out.push_str(&format!(
                "| {} | {} | {} | {} | {}% | {penetration} |\n",
                row.name,
                of(|m| m.own_deg).show(2),
                of(|m| m.swapped_deg).show(2),
                of(|m| m.light_deg).show(2),
                of(SwapMeasure::shift_pct).show(1),
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic_dataset;

    #[test]
    fn pairs_share_take_and_start_and_elevation_sees_raised_arms() {
        let dataset = synthetic_dataset(4, 2);
        let all: Vec<usize> = (0..dataset.n_windows()).collect();
        let names: Vec<String> = dataset
            .manifest
            .characters
            .iter()
            .map(|c| c.name.clone())
            .collect();
        let pairs = SwapPairs::find(&dataset, &all, &names[1], &names[0]).unwrap();
        assert!(!pairs.pairs.is_empty());
        for &(h, l) in &pairs.pairs {
            assert_eq!(dataset.character[h] as usize, pairs.heavy);
            assert_eq!(dataset.character[l] as usize, pairs.light);
            assert_eq!(
                (dataset.take[h], dataset.start[h]),
                (dataset.take[l], dataset.start[l])
            );
        }
        let err = SwapPairs::find(&dataset, &all, "nobody", &names[0]).unwrap_err();
        assert!(err.to_string().contains("no character 'nobody'"), "{err}");

        // Raising both upper arms by 40 degrees about the forward axis raises the elevation.
        let w = pairs.pairs[0].0;
        let rest = Motion::from_dataset(&dataset, w);
        let n = dataset.n_joints();
        let mut raised = rest.clone();
        for name in ["upperarm_l", "upperarm_r"] {
            let Some(j) = dataset.manifest.joints.iter().position(|x| x.name == name) else {
                continue;
            };
            for f in 0..motion_data::WINDOW {
                raised.euler[(f * n + j) * 3 + 2] +=
                    40f32.to_radians() * if name.ends_with("_l") { 1.0 } else { -1.0 };
            }
        }
        let a = arm_elevation_deg(&dataset, w, &rest).unwrap();
        let b = arm_elevation_deg(&dataset, w, &raised).unwrap();
        assert!((b - a).abs() > 5.0, "{a} -> {b}");

        let m = SwapMeasure {
            own_deg: 30.0,
            swapped_deg: 27.0,
            light_deg: 20.0,
            ..SwapMeasure::default()
        };
        assert!((m.shift_pct() - 30.0).abs() < 1e-9);
        let report = SwapReport {
            rows: vec![SwapRow {
                name: "One-token + radius".into(),
                measures: vec![m, m],
            }],
            ..SwapReport::new(&dataset, &pairs).unwrap()
        };
        let md = report.markdown();
        assert!(
            md.contains("| One-token + radius | 30.00 ± 0.00 | 27.00 ± 0.00 |"),
            "{md}"
        );
        assert!(md.contains("30.0 ± 0.0%"), "{md}");
    }
}
