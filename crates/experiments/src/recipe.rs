//! What decides a run's training, written beside its checkpoints (`recipe.json`), so that a
//! reused or resumed folder trained with other options is refused instead of being reported,
//! or continued, under the wrong ones.
//!
//! Folders written before the recipe existed are checked on what their checkpoint records
//! (dataset variant, model sizes, dropout, base, batch size, learning rate, position term);
//! the rest (mirror, schedule, budget, held-out character) cannot be checked there.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{anyhow, Context, Result};

use crate::run::RunSpec;
use crate::{BaseChoice, Protocol, Schedule};

/// The recipe's file name in a run folder.
pub const RECIPE_FILE: &str = "recipe.json";

/// Option name -> value, as the run was asked for.
pub(crate) type Recipe = BTreeMap<String, String>;

fn on_off(value: bool) -> String {
    if value { "on" } else { "off" }.to_string()
}

fn base_name(base: BaseChoice) -> &'static str {
    match base {
        BaseChoice::None => "none",
        BaseChoice::Linear => "linear",
        BaseChoice::Cubic => "cubic",
    }
}

/// The options of `spec` that decide what it trains. Epochs, patience and `stop_at` are left
/// out: they say how long to go on, and a finished or stopped run may be continued.
pub(crate) fn recipe_of(spec: &RunSpec) -> Recipe {
    let o = &spec.options;
    let mut recipe = Recipe::new();
    let mut put = |key: &str, value: String| {
        recipe.insert(key.to_string(), value);
    };
    put("dataset", spec.dataset.manifest.variant.clone());
    put(
        "data-protocol",
        spec.dataset.manifest.protocol.number().to_string(),
    );
    put(
        "protocol",
        match spec.schedule.protocol() {
            Protocol::Paper => "paper",
            Protocol::Full => "full",
            Protocol::Scale => "scale",
        }
        .into(),
    );
    put("design", spec.tokens.design.name().into());
    put("radius", on_off(spec.tokens.radius));
    put("seed", spec.seed.to_string());
    put("train windows", spec.splits.train.len().to_string());
    put("validation windows", spec.splits.val.len().to_string());
    put("d-model", o.d_model.to_string());
    put("layers", o.layers.to_string());
    put("heads", o.heads.to_string());
    put("d-ff", o.d_ff.to_string());
    put("batch-size", o.batch_size.to_string());
    put("learning-rate", o.learning_rate.to_string());
    put("base", base_name(o.base).into());
    put("mirror", on_off(o.mirror));
    put("reverse", on_off(spec.schedule.reverse()));
    put("dropout", o.dropout.to_string());
    put("precision", o.precision.name().into());
    put("position-loss", spec.schedule.position_loss().to_string());
    put("radius-input", o.radius_input.name().into());
    put("relative-input", on_off(o.relative_input));
    put("framing", o.framing.name().into());
    put("std-floor", o.std_floor_deg.to_string());
    if let Schedule::Scale(scale) = &spec.schedule {
        put("steps", scale.steps.to_string());
        put("warmup", scale.warmup.to_string());
        put("eval-every", scale.eval_every.to_string());
        put("final-lr-ratio", scale.final_lr_ratio.to_string());
        put("speed", scale.speed.name());
        put("sampling", scale.sampling.name().into());
    }
    recipe
}

/// Writes the recipe of a run starting afresh.
pub(crate) fn write(spec: &RunSpec) -> Result<()> {
    let path = spec.out.join(RECIPE_FILE);
    let text = serde_json::to_string_pretty(&recipe_of(spec))?;
    makehuman::write_atomically(&path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// What a folder without a recipe records of its training, from its `last` checkpoint.
fn recorded_by_checkpoint(dir: &Path) -> Result<Recipe> {
    let mut recipe = Recipe::new();
    let last = dir.join("last");
    let config_path = last.join(model::CONFIG_FILE);
    if let Ok(text) = std::fs::read_to_string(&config_path) {
        let config: model::CheckpointConfig = serde_json::from_str(&text)
            .map_err(|e| anyhow!("{}: not a checkpoint config: {e}", config_path.display()))?;
        let m = &config.model;
        recipe.insert("dataset".into(), config.dataset.clone());
        recipe.insert("d-model".into(), m.d_model.to_string());
        recipe.insert("layers".into(), m.n_layers.to_string());
        recipe.insert("heads".into(), m.n_heads.to_string());
        recipe.insert("d-ff".into(), m.d_ff.to_string());
        recipe.insert("dropout".into(), m.dropout.to_string());
        recipe.insert("relative-input".into(), on_off(m.relative_input));
        for choice in [BaseChoice::None, BaseChoice::Linear, BaseChoice::Cubic] {
            if choice.base() == m.base {
                recipe.insert("base".into(), base_name(choice).into());
            }
        }
        recipe.insert(
            "radius-input".into(),
            config.normalisation.radius_input.name().into(),
        );
        recipe.insert("framing".into(), config.normalisation.framing.name().into());
    }
    let state_path = last.join(training::TRAINER_FILE);
    if let Ok(text) = std::fs::read_to_string(&state_path) {
        let state: training::TrainerState = serde_json::from_str(&text)
            .map_err(|e| anyhow!("{}: not a trainer state: {e}", state_path.display()))?;
        recipe.insert("batch-size".into(), state.train.batch_size.to_string());
        recipe.insert(
            "learning-rate".into(),
            state.train.learning_rate.to_string(),
        );
        recipe.insert(
            "position-loss".into(),
            state
                .train
                .position_loss
                .as_ref()
                .map_or(0.0, |p| p.weight)
                .to_string(),
        );
    }
    Ok(recipe)
}

/// The options on which the folder's training differs from `spec`'s, as `(option, trained
/// with, asked for)`: from its recipe, or, for a folder written before recipes, from what its
/// checkpoint records. An option only one side knows is not a difference.
pub(crate) fn differences(spec: &RunSpec) -> Result<Vec<(String, String, String)>> {
    let path = spec.out.join(RECIPE_FILE);
    let mut trained: Recipe = match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .map_err(|e| anyhow!("{}: not a run recipe: {e}", path.display()))?,
        Err(_) => recorded_by_checkpoint(&spec.out)?,
    };
    // A run recorded before these options existed trained as their defaults did.
    trained
        .entry("std-floor".to_string())
        .or_insert_with(|| "0".to_string());
    if trained.get("protocol").is_none_or(|p| p == "scale") {
        for (key, default) in [
            ("speed", crate::SpeedRange::RECORDED.name()),
            ("sampling", crate::Sampling::Windows.name().to_string()),
        ] {
            trained.entry(key.to_string()).or_insert(default);
        }
    }
    let asked = recipe_of(spec);
    Ok(trained
        .iter()
        .filter_map(|(key, was)| {
            asked
                .get(key)
                .filter(|now| *now != was)
                .map(|now| (key.clone(), was.clone(), now.clone()))
        })
        .collect())
}

/// An error when the folder was trained otherwise than `spec` asks (see [`differences`]).
pub(crate) fn check(spec: &RunSpec) -> Result<()> {
    let differences = differences(spec)?;
    if differences.is_empty() {
        return Ok(());
    }
    let listed: Vec<String> = differences
        .iter()
        .map(|(key, was, now)| format!("{key} {was} (asked for {now})"))
        .collect();
    Err(anyhow!(
        "{} was trained with {}: continue it with the same options, or train into another folder",
        spec.out.display(),
        listed.join(", ")
    ))
}
