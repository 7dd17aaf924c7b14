//! A seeded family of bodies: each member's slider values and extra targets drawn from ranges, so
//! that a dataset can hold many bodies where a hand-written spec holds six.
//!
//! Every dimension (a slider, or a trait: a pair of decreasing and increasing targets) is drawn by
//! a Latin hypercube within a group: with `n` members, each dimension's range is cut into `n`
//! equal strata and every stratum is used by exactly one member (in a seeded order, at a seeded
//! place inside it). So a group of 48 covers each slider's range from end to end however the
//! draws fall, and the extremes (very heavy, very thin, short, tall, a large belly) are always in
//! it. Each group draws from a generator of its own (the family's seed mixed with the group's
//! prefix), so adding or resizing one group leaves the others' bodies as they were.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

#[cfg(test)]
use crate::generate::CharacterFile;
use crate::generate::CharacterSpec;
use crate::Error;

/// A family spec file: groups of members, the sliders' ranges and the traits.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilySpec {
    /// Seed of every group's draws.
    pub seed: u64,
    /// The groups, in order (for example `train` and `test`).
    pub group: Vec<FamilyGroup>,
    /// Each slider's range `[low, high]` within MakeHuman's 0..1.
    pub sliders: SliderRanges,
    /// Traits: pairs of extra targets drawn as one signed weight.
    #[serde(default, rename = "trait")]
    pub traits: Vec<Trait>,
    /// Members given by hand, after the drawn ones (for example a heavy and a slim test body that
    /// differ in girth alone, for the radius swap).
    #[serde(default)]
    pub member: Vec<CharacterSpec>,
}

/// One group of members: `count` bodies named `<prefix>-00`, `<prefix>-01`, ...
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilyGroup {
    /// Name prefix (letters, digits, `_`).
    pub prefix: String,
    /// Number of members.
    pub count: usize,
}

/// The range of each macro slider.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SliderRanges {
    /// 0 female, 1 male.
    pub gender: [f32; 2],
    /// 0.5 young adult, 0.875 old.
    pub age: [f32; 2],
    /// 0 thin, 1 heavy.
    pub weight: [f32; 2],
    /// 0 little, 1 much muscle.
    pub muscle: [f32; 2],
    /// 0 short, 1 tall.
    pub height: [f32; 2],
    /// 0 uncommon, 1 ideal proportions.
    pub proportions: [f32; 2],
}

impl SliderRanges {
    fn named(&self) -> [(&'static str, [f32; 2]); 6] {
        [
            ("gender", self.gender),
            ("age", self.age),
            ("weight", self.weight),
            ("muscle", self.muscle),
            ("height", self.height),
            ("proportions", self.proportions),
        ]
    }
}

/// A trait: one signed weight `w` drawn in `range` (within -1..1); `w > 0` applies every `incr`
/// target at weight `w`, `w < 0` every `decr` target at weight `-w`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trait {
    /// What it changes (for the reader).
    pub name: String,
    /// Targets applied for a positive weight (paths under `targets/`, no `.target.gz`).
    pub incr: Vec<String>,
    /// Targets applied for a negative weight.
    #[serde(default)]
    pub decr: Vec<String>,
    /// The weight's range `[low, high]` within -1..1.
    pub range: [f32; 2],
}

/// Largest group a family spec may ask for.
pub const MAX_GROUP: usize = 1000;

fn spec_error(path: &Path, problem: impl Into<String>) -> Error {
    Error::Spec {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

impl FamilySpec {
    /// Reads and checks a family spec file.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let text = std::fs::read_to_string(path)
            .map_err(|err| spec_error(path, format!("cannot read: {err}")))?;
        Self::parse(&text, path)
    }

    /// Parses and checks a family spec's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, Error> {
        let spec: FamilySpec =
            toml::from_str(text).map_err(|err| spec_error(path, err.to_string()))?;
        spec.validate()
            .map_err(|problem| spec_error(path, problem))?;
        Ok(spec)
    }

    /// Checks the groups, ranges and traits.
    pub fn validate(&self) -> Result<(), String> {
        if self.group.is_empty() {
            return Err("a family needs at least one [[group]]".into());
        }
        let mut prefixes = std::collections::BTreeSet::new();
        for group in &self.group {
            if group.prefix.is_empty()
                || !group
                    .prefix
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_')
            {
                return Err(format!(
                    "group prefix '{}' must be non-empty letters, digits or '_'",
                    group.prefix
                ));
            }
            if !(1..=MAX_GROUP).contains(&group.count) {
                return Err(format!(
                    "group '{}': count {} is outside 1..={MAX_GROUP}",
                    group.prefix, group.count
                ));
            }
            if !prefixes.insert(group.prefix.as_str()) {
                return Err(format!("two groups have the prefix '{}'", group.prefix));
            }
        }
        for (name, [low, high]) in self.sliders.named() {
            if !(low.is_finite() && high.is_finite() && 0.0 <= low && low <= high && high <= 1.0) {
                return Err(format!(
                    "slider {name} = [{low}, {high}]: a range needs 0 <= low <= high <= 1"
                ));
            }
        }
        let mut names = std::collections::BTreeSet::new();
        for t in &self.traits {
            let [low, high] = t.range;
            if !(low.is_finite() && high.is_finite() && -1.0 <= low && low <= high && high <= 1.0) {
                return Err(format!(
                    "trait '{}': range [{low}, {high}] needs -1 <= low <= high <= 1",
                    t.name
                ));
            }
            if t.incr.is_empty() && high > 0.0 || t.decr.is_empty() && low < 0.0 {
                return Err(format!(
                    "trait '{}': its range [{low}, {high}] reaches a side with no targets",
                    t.name
                ));
            }
            if !names.insert(t.name.as_str()) {
                return Err(format!("two traits are named '{}'", t.name));
            }
            for target in t.incr.iter().chain(&t.decr) {
                if target.is_empty() || target.contains("..") || target.starts_with('/') {
                    return Err(format!(
                        "trait '{}': target '{target}' must be a path under targets/",
                        t.name
                    ));
                }
            }
        }
        let drawn: Vec<String> = self
            .group
            .iter()
            .flat_map(|g| self.draw_group(g))
            .map(|m| m.name)
            .collect();
        let mut names: std::collections::BTreeSet<&str> =
            drawn.iter().map(String::as_str).collect();
        for member in &self.member {
            member.validate()?;
            if !names.insert(member.name.as_str()) {
                return Err(format!("two members are named '{}'", member.name));
            }
        }
        Ok(())
    }

    /// Every member of every group, in group order, then the members given by hand: the same
    /// spec gives the same bodies.
    pub fn members(&self) -> Vec<CharacterSpec> {
        let mut members: Vec<CharacterSpec> =
            self.group.iter().flat_map(|g| self.draw_group(g)).collect();
        members.extend(self.member.iter().cloned());
        members
    }

    /// The members as a character file's text (what `inbetween characters --family` writes
    /// beside the bodies, so that each body's values can be read and regenerated one by one with
    /// `--spec`); `source` names the family spec in its header.
    pub fn members_toml(&self, source: &str) -> String {
        use std::fmt::Write;
        let mut text = format!(
            "# The members of the body family {source} (seed {}), as drawn by\n\
             # `inbetween characters --family {source}`. Each is regenerated alone with\n\
             # `inbetween characters --spec THIS_FILE --only NAME`.\n",
            self.seed
        );
        for m in self.members() {
            let _ = write!(
                text,
                "\n[[character]]\nname = \"{}\"\ngender = {}\nage = {}\nweight = {}\nmuscle = {}\nheight = {}\nproportions = {}\n",
                m.name, m.gender, m.age, m.weight, m.muscle, m.height, m.proportions
            );
            if !m.targets.is_empty() {
                text.push_str("[character.targets]\n");
                for (target, weight) in &m.targets {
                    let _ = writeln!(text, "\"{target}\" = {weight}");
                }
            }
        }
        text
    }

    fn draw_group(&self, group: &FamilyGroup) -> Vec<CharacterSpec> {
        let n = group.count;
        let mut state = self.seed ^ contract::splitmix_mix(fnv1a(group.prefix.as_bytes()));
        let sliders = self.sliders.named();
        let dims = sliders.len() + self.traits.len();
        // One column of strata per dimension: member i takes stratum column[d][i].
        let columns: Vec<Vec<f32>> = (0..dims)
            .map(|_| {
                let mut order: Vec<usize> = (0..n).collect();
                for i in (1..n).rev() {
                    let j = (contract::splitmix64(&mut state) % (i as u64 + 1)) as usize;
                    order.swap(i, j);
                }
                order
                    .into_iter()
                    .map(|stratum| {
                        let u = unit(contract::splitmix64(&mut state));
                        (stratum as f32 + u) / n as f32
                    })
                    .collect()
            })
            .collect();
        let width = (n - 1).max(1).to_string().len().max(2);
        (0..n)
            .map(|i| {
                let at = |d: usize, [low, high]: [f32; 2]| low + (high - low) * columns[d][i];
                let slider = |d: usize| round3(at(d, sliders[d].1));
                let mut targets = BTreeMap::new();
                for (t, spec) in self.traits.iter().enumerate() {
                    let w = round3(at(sliders.len() + t, spec.range));
                    let (list, weight) = if w >= 0.0 {
                        (&spec.incr, w)
                    } else {
                        (&spec.decr, -w)
                    };
                    if weight > 0.0 {
                        for target in list {
                            targets.insert(target.clone(), weight);
                        }
                    }
                }
                CharacterSpec {
                    name: format!("{}-{i:0width$}", group.prefix),
                    gender: slider(0),
                    age: slider(1),
                    weight: slider(2),
                    muscle: slider(3),
                    height: slider(4),
                    proportions: slider(5),
                    targets,
                }
            })
            .collect()
    }
}

/// A draw as a value in [0, 1).
fn unit(draw: u64) -> f32 {
    ((draw >> 40) as f32) / (1u64 << 24) as f32
}

/// Three decimals, so that the written character file gives back exactly the drawn body.
fn round3(v: f32) -> f32 {
    (v * 1000.0).round() / 1000.0
}

/// FNV-1a over bytes (a group's prefix as a seed).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC: &str = r#"
seed = 7
[[group]]
prefix = "train"
count = 48
[[group]]
prefix = "test"
count = 8
[sliders]
gender = [0.0, 1.0]
age = [0.45, 0.9]
weight = [0.0, 1.0]
muscle = [0.0, 1.0]
height = [0.1, 0.9]
proportions = [0.3, 0.7]
[[trait]]
name = "belly"
incr = ["stomach/stomach-pregnant-incr"]
decr = ["stomach/stomach-pregnant-decr"]
range = [-0.5, 1.0]
[[member]]
name = "test-heavy"
gender = 0.5
age = 0.5
weight = 1.0
muscle = 0.5
height = 0.5
[member.targets]
"stomach/stomach-pregnant-incr" = 0.8
"#;

    fn spec() -> FamilySpec {
        FamilySpec::parse(SPEC, Path::new("family.toml")).unwrap()
    }

    #[test]
    fn a_family_is_drawn_the_same_every_time_and_each_slider_spans_its_range() {
        let members = spec().members();
        assert_eq!(members, spec().members());
        assert_eq!(members.len(), 57);
        assert_eq!(members[56].name, "test-heavy");
        assert_eq!(members[56].targets["stomach/stomach-pregnant-incr"], 0.8);
        assert_eq!(members[0].name, "train-00");
        assert_eq!(members[47].name, "train-47");
        assert_eq!(members[48].name, "test-00");
        let train = &members[..48];
        // One member per stratum of 1/48: the lowest weight below 1/48, the highest above 47/48.
        let weights: Vec<f32> = train.iter().map(|m| m.weight).collect();
        let lowest = weights.iter().cloned().fold(f32::MAX, f32::min);
        let highest = weights.iter().cloned().fold(f32::MIN, f32::max);
        assert!(lowest <= 1.0 / 48.0 + 1e-3 && highest >= 47.0 / 48.0 - 1e-3);
        let mut strata: Vec<usize> = weights
            .iter()
            .map(|w| ((w * 48.0).floor() as usize).min(47))
            .collect();
        strata.sort_unstable();
        strata.dedup();
        assert!(strata.len() >= 46, "strata used: {}", strata.len());
        for m in &members {
            m.validate().unwrap();
            assert!((0.45..=0.9).contains(&m.age), "{}: age {}", m.name, m.age);
        }
        // The trait goes both ways: some bellies larger, some smaller.
        assert!(train
            .iter()
            .any(|m| m.targets.contains_key("stomach/stomach-pregnant-incr")));
        assert!(train
            .iter()
            .any(|m| m.targets.contains_key("stomach/stomach-pregnant-decr")));
    }

    #[test]
    fn groups_draw_apart_and_a_resized_group_leaves_the_others() {
        let base = spec();
        let members = base.members();
        // The test bodies are not training bodies under another name.
        for test in &members[48..56] {
            assert!(members[..48].iter().all(|t| t.weight != test.weight
                || t.height != test.height
                || t.gender != test.gender));
        }
        let mut resized = base.clone();
        resized.group[0].count = 12;
        let after = resized.members();
        assert_eq!(
            &after[12..],
            &members[48..],
            "the test group and the member are unchanged"
        );
        let mut reseeded = base.clone();
        reseeded.seed = 8;
        assert_ne!(reseeded.members(), members);
        // Written as a character file and read back, the bodies are the same.
        let text = base.members_toml("family.toml");
        let back = CharacterFile::parse(&text, Path::new("members.toml")).unwrap();
        assert_eq!(back.character, members);
    }

    #[test]
    fn bad_family_specs_are_refused_naming_the_problem() {
        for (from, to, says) in [
            ("count = 8", "count = 0", "count 0"),
            (
                "weight = [0.0, 1.0]",
                "weight = [0.5, 1.5]",
                "slider weight",
            ),
            (
                "range = [-0.5, 1.0]",
                "range = [-2.0, 1.0]",
                "trait 'belly'",
            ),
            ("prefix = \"test\"", "prefix = \"train\"", "two groups"),
            ("prefix = \"test\"", "prefix = \"te/st\"", "prefix"),
            ("seed = 7", "seed = 7\ncolour = 1", "unknown field"),
            ("name = \"test-heavy\"", "name = \"test-03\"", "two members"),
            (
                "weight = 1.0\nmuscle",
                "weight = 1.5\nmuscle",
                "weight = 1.5",
            ),
        ] {
            let text = SPEC.replace(from, to);
            let err = FamilySpec::parse(&text, Path::new("fam.toml"))
                .unwrap_err()
                .to_string();
            assert!(err.contains("fam.toml") && err.contains(says), "{err}");
        }
    }
}
