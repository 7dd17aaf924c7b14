//! How far a body lies from the bodies a model was trained on: each bone's length and radius (as
//! the model measures it) in standard deviations of the training windows' bodies, from the
//! statistics the checkpoint keeps for its inputs.

use tokens::{Normalisation, Sample};

/// One bone's distance from the training bodies.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BoneDistance {
    /// The joint the bone starts at.
    pub joint: String,
    /// Its length, in standard deviations from the training mean.
    pub length_sd: f32,
    /// Its radius as the model reads it (absolute, or over the length), likewise; `None` for a
    /// model without radius.
    pub radius_sd: Option<f32>,
}

/// A bone and its distance: `(joint, sd)`.
pub type Farthest<'a> = (&'a str, f32);

/// Every bone's distance from the training bodies.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FamilyDistance {
    /// The bones, in skeleton order.
    pub bones: Vec<BoneDistance>,
}

impl FamilyDistance {
    /// The distances of `sample`'s body (its lengths and radii) under `normalisation` (a
    /// checkpoint's), for a model that reads radii when `radius`.
    pub fn of(
        normalisation: &Normalisation,
        names: &[String],
        sample: &Sample,
        radius: bool,
    ) -> FamilyDistance {
        let values = sample.morph_values_as(normalisation.radius_input);
        let n = names.len();
        let sd = |i: usize| (values[i] - normalisation.morph_mean[i]) / normalisation.morph_std[i];
        FamilyDistance {
            bones: (0..n)
                .map(|j| BoneDistance {
                    joint: names[j].clone(),
                    length_sd: sd(j),
                    radius_sd: radius.then(|| sd(n + j)),
                })
                .collect(),
        }
    }

    /// The farthest bone by length and by radius.
    pub fn farthest(&self) -> (Option<Farthest<'_>>, Option<Farthest<'_>>) {
        let pick = |f: &dyn Fn(&BoneDistance) -> Option<f32>| {
            self.bones
                .iter()
                .filter_map(|b| f(b).map(|v| (b.joint.as_str(), v)))
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        };
        (pick(&|b| Some(b.length_sd)), pick(&|b| b.radius_sd))
    }

    /// One line for `predict`: the largest distances, by length and by radius.
    pub fn line(&self) -> String {
        let (length, radius) = self.farthest();
        let part = |label: &str, far: Option<Farthest>| {
            far.map(|(joint, sd)| {
                format!(
                    "{label} within {:.1} sd (farthest: {joint}, {sd:+.1})",
                    sd.abs()
                )
            })
        };
        let parts: Vec<String> = [part("lengths", length), part("radii", radius)]
            .into_iter()
            .flatten()
            .collect();
        format!(
            "against the training bodies (each bone in their spread): {}",
            parts.join("; ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_body_is_measured_in_the_training_bodies_spread() {
        let names: Vec<String> = ["hips", "spine"].iter().map(|s| s.to_string()).collect();
        let normalisation = Normalisation {
            frame_mean: Vec::new(),
            frame_std: Vec::new(),
            morph_mean: vec![0.1, 0.2, 0.15, 0.25],
            morph_std: vec![0.01, 0.02, 0.01, 0.05],
            radius_input: tokens::RadiusInput::Absolute,
            framing: tokens::Framing::World,
        };
        let (lengths, radii) = ([0.1, 0.26], [0.12, 0.35]);
        let sample = Sample {
            euler: &[],
            root: &[],
            bone_lengths_m: &lengths,
            radii_m: &radii,
        };
        let d = FamilyDistance::of(&normalisation, &names, &sample, true);
        assert!((d.bones[1].length_sd - 3.0).abs() < 1e-4);
        assert!((d.bones[0].radius_sd.unwrap() + 3.0).abs() < 1e-4);
        assert!((d.bones[1].radius_sd.unwrap() - 2.0).abs() < 1e-4);
        let line = d.line();
        assert!(
            line.contains("lengths within 3.0 sd (farthest: spine, +3.0)")
                && line.contains("radii within 3.0 sd (farthest: hips, -3.0)"),
            "{line}"
        );
        let without = FamilyDistance::of(&normalisation, &names, &sample, false);
        assert!(without.bones.iter().all(|b| b.radius_sd.is_none()));
        assert!(!without.line().contains("radii"), "{}", without.line());
        // Over-length radii are measured as the model reads them.
        let over = Normalisation {
            radius_input: tokens::RadiusInput::OverLength,
            ..normalisation
        };
        let d = FamilyDistance::of(&over, &names, &sample, true);
        let expected = (0.35 / 0.26 - 0.25) / 0.05;
        assert!((d.bones[1].radius_sd.unwrap() - expected).abs() < 1e-3);
    }
}
