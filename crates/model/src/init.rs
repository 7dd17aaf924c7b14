//! Deterministic initialisation: every weight drawn in name order from the seeded generator, so
//! that a seed gives the same model on every machine (the trainer starts from it; tests and
//! benchmarks build models with it).

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use kernels::Rng;

use crate::checkpoint::{CheckpointConfig, Model};
use crate::encoder::Encoder;
use crate::Error;

/// The variables of `varmap`, sorted by name.
pub fn sorted_vars(varmap: &VarMap) -> Vec<(String, Var)> {
    let data = varmap.data().lock().unwrap_or_else(|e| e.into_inner());
    let mut vars: Vec<(String, Var)> = data.iter().map(|(n, v)| (n.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// Sets every variable of `varmap` (an encoder's) to its initial value, drawn in name order from
/// `rng`, and returns them sorted by name: layer-norm scales 1 and shifts 0, biases 0, embeddings
/// N(0, 0.02), matrices Xavier-uniform (the output layer's zero with `zero_head`; its draws are
/// still taken, so the other weights do not depend on the setting).
pub fn initialise(
    varmap: &VarMap,
    zero_head: bool,
    rng: &mut Rng,
) -> candle_core::Result<Vec<(String, Var)>> {
    let vars = sorted_vars(varmap);
    for (name, var) in &vars {
        var.set(&initial_value(name, var.as_tensor(), zero_head, rng)?)?;
    }
    Ok(vars)
}

fn initial_value(
    name: &str,
    like: &Tensor,
    zero_head: bool,
    rng: &mut Rng,
) -> candle_core::Result<Tensor> {
    let dims = like.dims().to_vec();
    let n = like.elem_count();
    let is_norm = name.contains(".norm");
    let mut values: Vec<f32> = if is_norm && name.ends_with(".weight") {
        vec![1.0; n]
    } else if name.ends_with(".bias") {
        vec![0.0; n]
    } else if name.ends_with("embedding") {
        (0..n).map(|_| 0.02 * rng.normal()).collect()
    } else {
        let (fan_out, fan_in) = match dims.as_slice() {
            [o, i] => (*o, *i),
            _ => (n, 1),
        };
        let bound = (6.0 / (fan_in + fan_out) as f32).sqrt();
        (0..n).map(|_| rng.uniform(-bound, bound)).collect()
    };
    if zero_head && name.starts_with("head.") {
        values.fill(0.0);
    }
    Tensor::from_vec(values, dims, like.device())
}

impl Model {
    /// A model of `config` with the initial weights of `seed` (the weights a trainer of that
    /// seed starts from), its output layer zero with `zero_head`.
    pub fn initialised(
        config: CheckpointConfig,
        seed: u64,
        zero_head: bool,
        device: &Device,
    ) -> Result<Model, Error> {
        config
            .validate()
            .map_err(|problem| Error::Mismatch(format!("the model options: {problem}")))?;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        Encoder::new(&config.model, vb)?;
        let vars = initialise(&varmap, zero_head, &mut Rng::new(seed))?;
        Model::from_vars(config, &vars, device)
    }

    /// A predict-only model of `config` with a copy of the current values of `vars` (an
    /// encoder's variables by name, as [`initialise`] returns them or a trainer holds them).
    pub fn from_vars(
        config: CheckpointConfig,
        vars: &[(String, Var)],
        device: &Device,
    ) -> Result<Model, Error> {
        let tensors: std::collections::HashMap<String, Tensor> = vars
            .iter()
            .map(|(name, var)| Ok((name.clone(), var.as_tensor().copy()?)))
            .collect::<candle_core::Result<_>>()?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
        let encoder = Encoder::new(&config.model, vb)?;
        Model::from_parts(config, encoder, device.clone())
    }
}
