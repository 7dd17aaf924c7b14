//! The correction gap: how much of the body-specific adaptation inside the gap of a
//! window can be read off the observed frames around it.
//!
//! The morph dataset is the plain one with each frame corrected for the body (limbs pushed out of
//! it). In-betweening sees frames 0..10 and 30..40. If the correction inside the gap were the
//! interpolation of the corrections at frames 9 and 30, the observed frames would already carry
//! everything the body changes there, and the radius tokens would have nothing left to add. This
//! command measures, per character, the mean correction inside the gap and what remains of it
//! after subtracting that interpolation.

use anyhow::{bail, Result};
use glam::Quat;

/// The unexplained part of a window's adaptation inside the gap: the angle between each
/// joint-frame's correction and the slerp of the corrections at frames 9 and 30, summed, degrees.
pub fn window_unexplained(
    plain: &motion_data::Dataset,
    morph: &motion_data::Dataset,
    w: usize,
) -> f64 {
    let n = plain.n_joints();
    let (pe, me) = (plain.window_euler(w), morph.window_euler(w));
    let correction = |f: usize, j: usize| rotation(pe, f, j, n).inverse() * rotation(me, f, j, n);
    let mut total = 0.0;
    for j in 0..n {
        let (start, end) = (correction(BEFORE, j), correction(AFTER, j));
        for f in BEFORE + 1..AFTER {
            let t = (f - BEFORE) as f32 / (AFTER - BEFORE) as f32;
            total += angle_deg(start.slerp(end, t).inverse() * correction(f, j));
        }
    }
    total
}

/// Correction statistics of one character.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct GapRow {
    /// Character name.
    pub character: String,
    /// Windows measured.
    pub windows: usize,
    /// Mean correction angle inside the gap over corrected joints, degrees.
    pub correction_deg: f64,
    /// Mean angle between the correction and its interpolation from frames 9 and 30, degrees.
    pub unexplained_deg: f64,
    /// Share of gap frames (joint-frames with any correction) whose correction differs from the
    /// interpolation by more than 2 degrees.
    pub over_2deg_share: f64,
}

const BEFORE: usize = contract::LAST_OBSERVED;
const AFTER: usize = contract::END_MASKED;

/// The local rotation of `joint` at `frame` of a window's `[frames, n, 3]` Euler angles.
pub(crate) fn rotation(euler: &[f32], frame: usize, joint: usize, n: usize) -> Quat {
    let e = &euler[(frame * n + joint) * 3..(frame * n + joint) * 3 + 3];
    contract::euler_to_quat(e)
}

/// Angle of a rotation, degrees (from the vector part, which stays precise for small angles where
/// `acos(w)` in f32 does not).
fn angle_deg(q: Quat) -> f64 {
    angle_rad(q).to_degrees()
}

/// [`angle_deg`] in radians.
pub(crate) fn angle_rad(q: Quat) -> f64 {
    let q = q.as_dquat();
    2.0 * q.xyz().length().atan2(q.w.abs())
}

/// Measures every window of both datasets (which must list the same windows).
pub fn measure(plain: &motion_data::Dataset, morph: &motion_data::Dataset) -> Result<Vec<GapRow>> {
    measure_where(plain, morph, &|_| true)
}

/// [`measure`] over the windows `keep` accepts.
pub fn measure_where(
    plain: &motion_data::Dataset,
    morph: &motion_data::Dataset,
    keep: &dyn Fn(usize) -> bool,
) -> Result<Vec<GapRow>> {
    if plain.n_windows() != morph.n_windows()
        || plain.character != morph.character
        || plain.take != morph.take
        || plain.start != morph.start
        || plain.n_joints() != morph.n_joints()
    {
        bail!("the plain and morph datasets do not list the same windows");
    }
    let n = plain.n_joints();
    let mut rows: Vec<GapRow> = morph
        .manifest
        .characters
        .iter()
        .map(|c| GapRow {
            character: c.name.clone(),
            ..GapRow::default()
        })
        .collect();
    let mut counts = vec![0usize; rows.len()];
    for w in (0..plain.n_windows()).filter(|&w| keep(w)) {
        let c = plain.character[w] as usize;
        let (pe, me) = (plain.window_euler(w), morph.window_euler(w));
        let correction =
            |f: usize, j: usize| rotation(pe, f, j, n).inverse() * rotation(me, f, j, n);
        rows[c].windows += 1;
        for j in 0..n {
            let (start, end) = (correction(BEFORE, j), correction(AFTER, j));
            for f in BEFORE + 1..AFTER {
                let actual = correction(f, j);
                let size = angle_deg(actual);
                if size < 0.01 && angle_deg(start) < 0.01 && angle_deg(end) < 0.01 {
                    continue;
                }
                let t = (f - BEFORE) as f32 / (AFTER - BEFORE) as f32;
                let interpolated = start.slerp(end, t);
                let unexplained = angle_deg(interpolated.inverse() * actual);
                rows[c].correction_deg += size;
                rows[c].unexplained_deg += unexplained;
                rows[c].over_2deg_share += if unexplained > 2.0 { 1.0 } else { 0.0 };
                counts[c] += 1;
            }
        }
    }
    for (row, &count) in rows.iter_mut().zip(&counts) {
        let count = count.max(1) as f64;
        row.correction_deg /= count;
        row.unexplained_deg /= count;
        row.over_2deg_share /= count;
    }
    Ok(rows)
}

/// The table as Markdown.
pub fn markdown(rows: &[GapRow], command: &str) -> String {
    let mut out = format!(
        "Made by `{command}`. Per character, over every window and every joint-frame of the gap (frames 10 to 29) that the adaptation touches: the mean correction (angle between plain and adapted local rotation), and what is left of it after subtracting the slerp of the corrections at the observed frames 9 and 30.\n\n| character | windows | mean correction in the gap (deg) | not explained by frames 9 and 30 (deg) | joint-frames off by > 2 deg |\n|---|---:|---:|---:|---:|\n"
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {:.2} | {:.2} | {:.1}% |\n",
            r.character,
            r.windows,
            r.correction_deg,
            r.unexplained_deg,
            100.0 * r.over_2deg_share
        ));
    }
    out
}

/// Runs `cargo xtask correction-gap`.
/// Reads a dataset to measure: a dataset stored as sequences is measured in place (rotations are
/// read off the Euler angles, which whole turns do not change), without cutting its windows into
/// memory.
pub fn read_dataset(dir: &std::path::Path) -> Result<motion_data::Dataset> {
    match motion_data::Dataset::read(dir) {
        Ok(d) if d.manifest.layout == motion_data::Layout::Sequences => Ok(d),
        _ => experiments::load_dataset(dir),
    }
}

/// The correction-gap table as Markdown (one table per motion source when the takes name their
/// sources), and the name of the RESULTS.md section it belongs in.
pub fn report(
    plain: &motion_data::Dataset,
    morph: &motion_data::Dataset,
    command: &str,
) -> Result<(String, &'static str)> {
    let mut sources: Vec<String> = morph
        .manifest
        .takes
        .iter()
        .map(|t| t.source.clone())
        .filter(|s| !s.is_empty())
        .collect();
    sources.dedup();
    Ok(if sources.is_empty() {
        (markdown(&measure(plain, morph)?, command), "correction-gap")
    } else {
        let mut md = String::new();
        for source in &sources {
            let rows = measure_where(plain, morph, &|w| {
                &morph.manifest.takes[morph.take[w] as usize].source == source
            })?;
            md.push_str(&format!("**Source {source}.** "));
            md.push_str(&markdown(&rows, command));
            md.push('\n');
        }
        (md, "correction-gap-scale")
    })
}

/// The body-dependent test subset: the fifth of the test windows whose in-gap adaptation the
/// observed frames explain least (largest [`window_unexplained`]), as the text of a window list
/// (`take character start` per line, for the ablation's `test_windows`), with how many of how
/// many test windows it keeps.
pub fn body_dependent_subset(
    plain: &motion_data::Dataset,
    morph: &motion_data::Dataset,
) -> (String, usize, usize) {
    let test: Vec<usize> = (0..morph.n_windows())
        .filter(|&w| morph.split_of(w) == motion_data::Split::Test)
        .collect();
    let mut scored: Vec<(f64, usize)> = test
        .iter()
        .map(|&w| (window_unexplained(plain, morph, w), w))
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let keep = test.len().div_ceil(5);
    let kept: Vec<usize> = scored[..keep].iter().map(|&(_, w)| w).collect();
    let text = experiments::WindowList::of(
        morph,
        &kept,
        "body-dependent test subset: take character start (the fifth of the test windows with the largest in-gap adaptation unexplained by frames 9 and 30)",
    )
    .to_text();
    (text, keep, test.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use motion_data::WINDOW;

    #[test]
    fn a_correction_that_grows_linearly_is_explained_and_a_bump_is_not() {
        let plain = eval::synthetic_dataset(4, 1);
        let n = plain.n_joints();
        let mut linear = plain.clone();
        let mut bump = plain.clone();
        let joint = 3;
        for w in 0..plain.n_windows() {
            for f in 0..WINDOW {
                let i = ((w * WINDOW + f) * n + joint) * 3 + 2;
                // Linear in time: interpolation explains it (up to slerp vs. Euler rounding).
                linear.euler[i] += 0.002 * f as f32;
                // Zero at the observed frames, 20 degrees in the middle of the gap.
                let bump_deg = if (BEFORE + 1..AFTER).contains(&f) {
                    20.0 * (std::f32::consts::PI * (f - BEFORE) as f32 / (AFTER - BEFORE) as f32)
                        .sin()
                } else {
                    0.0
                };
                bump.euler[i] += bump_deg.to_radians();
            }
        }
        let explained = measure(&plain, &linear).unwrap();
        let unexplained = measure(&plain, &bump).unwrap();
        for (a, b) in explained.iter().zip(&unexplained) {
            assert!(a.correction_deg > 1.0 && a.unexplained_deg < 0.2, "{a:?}");
            assert!(b.unexplained_deg > 5.0 && b.over_2deg_share > 0.5, "{b:?}");
        }
        let mut other = plain.clone();
        other.start[0] += 1;
        assert!(measure(&plain, &other).is_err());
        assert!(markdown(&explained, "x").contains("| slim |"));
    }
}
