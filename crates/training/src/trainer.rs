//! Training: deterministic initialisation, Adam, epochs over shuffled windows, and resumable
//! checkpoints.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{backprop::GradStore, DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use tokens::Sample;

use kernels::Rng;
use model::{
    loss_weight_tensor, masked_l1_over, read_config, read_tensors, write_json, write_tensors,
    BatchTensors, CheckpointConfig, Encoder, Error, Mode, Model, Prediction, CONFIG_FILE,
    WEIGHTS_FILE,
};

/// File name of the optimiser moments in a checkpoint folder.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// File name of the trainer state (epoch, generator, history) in a checkpoint folder.
pub const TRAINER_FILE: &str = "trainer.json";

/// Optimisation settings (the paper's: Adam, learning rate 1e-3, batch 32).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Windows per step.
    pub batch_size: usize,
    /// Seed of initialisation, shuffling and dropout.
    pub seed: u64,
    /// Start the output layer at zero, so that the untrained model predicts exactly its
    /// interpolation base and training only adds corrections (off in checkpoints written before
    /// this setting existed).
    #[serde(default)]
    pub zero_head: bool,
    /// The position term of the loss (forward kinematics of the masked frames), a departure from
    /// the paper; `None`: the paper's loss alone.
    #[serde(default)]
    pub position_loss: Option<crate::fk::PositionLoss>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            learning_rate: 1e-3,
            batch_size: 32,
            seed: 0,
            zero_head: true,
            position_loss: None,
        }
    }
}

/// A learning-rate schedule over a step budget: linear warm-up from `peak / warmup` to `peak`
/// over the first `warmup` steps, then a cosine decay to `peak * final_ratio` at step `total`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    /// Largest learning rate, reached at the end of the warm-up.
    pub peak: f64,
    /// Warm-up steps.
    pub warmup: usize,
    /// The step budget.
    pub total: usize,
    /// Learning rate at the end, as a share of `peak`.
    pub final_ratio: f64,
}

impl Schedule {
    /// The learning rate of the step with 0-based index `step`.
    pub fn at(&self, step: usize) -> f64 {
        if step < self.warmup {
            return self.peak * (step + 1) as f64 / self.warmup as f64;
        }
        let span = self.total.saturating_sub(self.warmup).max(1) as f64;
        let progress = ((step - self.warmup) as f64 / span).clamp(0.0, 1.0);
        let floor = self.peak * self.final_ratio;
        floor + (self.peak - floor) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
    }
}

/// One line of the training log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Mean training loss of the epoch (with dropout); NaN where none was measured (stored as
    /// `null`).
    #[serde(deserialize_with = "nan_from_null")]
    pub train_loss: f32,
    /// Validation loss after the epoch (no dropout), NaN without validation windows.
    #[serde(deserialize_with = "nan_from_null")]
    pub val_loss: f32,
    /// Wall time of the epoch, seconds.
    pub seconds: f64,
}

/// JSON has no NaN: serde_json writes it as `null`, read back here as NaN.
fn nan_from_null<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<f32, D::Error> {
    Ok(Option::<f32>::deserialize(deserializer)?.unwrap_or(f32::NAN))
}

/// The resumable state besides weights and moments: `trainer.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainerState {
    /// Optimisation settings.
    pub train: TrainConfig,
    /// Completed epochs.
    pub epoch: usize,
    /// Adam steps taken.
    pub step: usize,
    /// The generator, as it is after `epoch` epochs.
    pub rng: Rng,
    /// The log so far.
    pub history: Vec<EpochLog>,
    /// Gradient norms per layer at the measured steps (see [`Trainer::measure_gradients`]).
    #[serde(default)]
    pub gradient_norms: Vec<GradientNorms>,
}

/// The L2 norm of one step's whole-batch gradient over each layer's variables.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GradientNorms {
    /// The Adam step (from 1) whose gradient this is.
    pub step: usize,
    /// `(layer, norm)` in the order of the variables' names: `layers.N` for an encoder layer,
    /// else the variable's first name component (`frame_in`, `head`, `mask_embedding`, ...).
    pub layers: Vec<(String, f32)>,
}

/// The layer a variable belongs to, for [`GradientNorms`].
fn layer_of(name: &str) -> &str {
    let mut parts = name.splitn(3, '.');
    let first = parts.next().unwrap_or(name);
    match (first, parts.next()) {
        ("layers", Some(index)) => &name[..first.len() + 1 + index.len()],
        _ => first,
    }
}

/// Adam (Kingma and Ba), written out so that its moments can be saved and resumed. The moments
/// live on the host and each variable is updated in place in one pass (candle would spend a dozen
/// whole-tensor operations per variable); other devices take the tensor-op path.
struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    learning_rate: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

/// One Adam update of a variable in place, from its gradient and its moments.
struct AdamUpdate<'a> {
    m: std::cell::RefCell<&'a mut [f32]>,
    v: std::cell::RefCell<&'a mut [f32]>,
    beta1: f32,
    beta2: f32,
    eps: f32,
    /// `learning_rate / (1 - beta1^t)`.
    step_size: f32,
    /// `1 / (1 - beta2^t)`.
    inv_bias2: f32,
}

impl candle_core::InplaceOp2 for AdamUpdate<'_> {
    fn name(&self) -> &'static str {
        "adam-update"
    }

    fn cpu_fwd(
        &self,
        dst: &mut candle_core::CpuStorage,
        dst_l: &candle_core::Layout,
        grad: &candle_core::CpuStorage,
        grad_l: &candle_core::Layout,
    ) -> candle_core::Result<()> {
        let (candle_core::CpuStorage::F32(w), candle_core::CpuStorage::F32(g)) = (dst, grad) else {
            candle_core::bail!("adam-update: f32 only");
        };
        let (Some((w0, w1)), Some((g0, g1))) =
            (dst_l.contiguous_offsets(), grad_l.contiguous_offsets())
        else {
            candle_core::bail!("adam-update: needs contiguous tensors");
        };
        let (w, g) = (&mut w[w0..w1], &g[g0..g1]);
        let mut m = self.m.borrow_mut();
        let mut v = self.v.borrow_mut();
        if w.len() != g.len() || m.len() != w.len() || v.len() != w.len() {
            candle_core::bail!("adam-update: sizes differ");
        }
        kernels::simd::adam_update(
            w,
            g,
            &mut m,
            &mut v,
            [
                self.beta1,
                self.beta2,
                self.eps,
                self.step_size,
                self.inv_bias2,
            ],
        );
        Ok(())
    }
}

/// A variable's gradient summed over the shards' stores (`None` when no store has one).
fn summed_gradient(grads: &[GradStore], var: &Var) -> candle_core::Result<Option<Tensor>> {
    let mut sum: Option<Tensor> = None;
    for store in grads {
        if let Some(grad) = store.get(var.as_tensor()) {
            sum = Some(match sum {
                Some(s) => (s + grad)?,
                None => grad.clone(),
            });
        }
    }
    Ok(sum)
}

impl Adam {
    fn new(vars: Vec<(String, Var)>, learning_rate: f64) -> candle_core::Result<Adam> {
        let m: Vec<Vec<f32>> = vars
            .iter()
            .map(|(_, var)| vec![0.0; var.elem_count()])
            .collect();
        let v = m.clone();
        Ok(Adam {
            vars,
            m,
            v,
            learning_rate,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        })
    }

    /// The L2 norm of the summed gradient (over the shards' stores) per layer.
    fn gradient_norms(&self, grads: &[GradStore]) -> candle_core::Result<Vec<(String, f32)>> {
        let mut layers: Vec<(String, f64)> = Vec::new();
        for (name, var) in &self.vars {
            let squares = match summed_gradient(grads, var)? {
                Some(g) => g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64,
                None => 0.0,
            };
            let layer = layer_of(name);
            match layers.last_mut() {
                Some((last, total)) if last == layer => *total += squares,
                _ => layers.push((layer.to_string(), squares)),
            }
        }
        Ok(layers
            .into_iter()
            .map(|(layer, squares)| (layer, squares.sqrt() as f32))
            .collect())
    }

    /// One update from the sum of the gradients in `grads` (one store per batch shard).
    fn step(&mut self, grads: &[GradStore], step: usize) -> candle_core::Result<()> {
        let total = |var: &Var| summed_gradient(grads, var);
        let bias1 = 1.0 - self.beta1.powi(step as i32);
        let bias2 = 1.0 - self.beta2.powi(step as i32);
        let on_cpu = |var: &Var| var.device().is_cpu() && var.dtype() == DType::F32;
        if self.vars.iter().all(|(_, var)| on_cpu(var)) {
            // Variables are independent: update them on all threads at once.
            use rayon::prelude::*;
            let (beta1, beta2, eps) = (self.beta1 as f32, self.beta2 as f32, self.eps as f32);
            let (step_size, inv_bias2) =
                ((self.learning_rate / bias1) as f32, (1.0 / bias2) as f32);
            return self
                .vars
                .par_iter()
                .zip(self.m.par_iter_mut().zip(self.v.par_iter_mut()))
                .try_for_each(|((_, var), (m, v))| {
                    let Some(grad) = total(var)? else {
                        return Ok(());
                    };
                    let update = AdamUpdate {
                        m: std::cell::RefCell::new(m),
                        v: std::cell::RefCell::new(v),
                        beta1,
                        beta2,
                        eps,
                        step_size,
                        inv_bias2,
                    };
                    var.as_tensor().inplace_op2(&grad.contiguous()?, &update)
                });
        }
        for (idx, (_, var)) in self.vars.iter().enumerate() {
            let Some(grad) = total(var)? else {
                continue;
            };
            let grad = &grad;
            let shape = var.shape();
            let device = var.device();
            let m_prev = Tensor::from_slice(&self.m[idx], shape, device)?;
            let v_prev = Tensor::from_slice(&self.v[idx], shape, device)?;
            let m = ((m_prev * self.beta1)? + (grad * (1.0 - self.beta1))?)?;
            let v = ((v_prev * self.beta2)? + (grad.sqr()? * (1.0 - self.beta2))?)?;
            let denom = ((&v / bias2)?.sqrt()? + self.eps)?;
            let update = ((&m / denom)? * (self.learning_rate / bias1))?;
            var.set(&var.as_tensor().sub(&update)?)?;
            self.m[idx] = m.flatten_all()?.to_vec1()?;
            self.v[idx] = v.flatten_all()?.to_vec1()?;
        }
        Ok(())
    }
}

/// A model being trained.
pub struct Trainer {
    config: CheckpointConfig,
    state: TrainerState,
    encoder: Encoder,
    adam: Adam,
    weights: Tensor,
    device: Device,
    /// Whether the next step records its gradient norms.
    measure_next: bool,
    /// The position term's denormalisation, when the loss has one.
    position: Option<PositionTerm>,
}

/// What the position term needs besides the batch: the frame values' statistics (to turn the
/// normalised outputs back into radians and metres) and the skeleton.
struct PositionTerm {
    weight: f32,
    parents: Vec<Option<usize>>,
    mean: Tensor,
    std: Tensor,
}

impl PositionTerm {
    /// `weight` times the mean distance between predicted and true global joint positions over
    /// the masked frames of these sequences, summed over them and divided by `batch`.
    fn loss(
        &self,
        predicted: &Tensor,
        targets: &Tensor,
        offsets: &Tensor,
        batch: usize,
    ) -> candle_core::Result<Tensor> {
        let frames = tokens::END_MASKED - tokens::FIRST_MASKED;
        let n = self.parents.len();
        let b = predicted.dim(0)?;
        let motion = |values: &Tensor| -> candle_core::Result<(Tensor, Tensor)> {
            let raw = values
                .narrow(1, tokens::FIRST_MASKED, frames)?
                .broadcast_mul(&self.std)?
                .broadcast_add(&self.mean)?;
            Ok((
                raw.narrow(2, 0, 3 * n)?.reshape((b, frames, n, 3))?,
                raw.narrow(2, 3 * n, 3)?.contiguous()?,
            ))
        };
        let (angles, root) = motion(predicted)?;
        let (true_angles, true_root) = motion(targets)?;
        let p = crate::fk::global_positions(&angles, &root, offsets, &self.parents)?;
        let t = crate::fk::global_positions(&true_angles, &true_root, offsets, &self.parents)?;
        let distance = ((p - t)?.sqr()?.sum(candle_core::D::Minus1)? + 1e-12)?.sqrt()?;
        distance.sum_all()? * (self.weight as f64 / (batch * frames * n) as f64)
    }
}

impl Trainer {
    /// A fresh model, initialised deterministically from `train.seed`.
    pub fn new(
        config: CheckpointConfig,
        train: TrainConfig,
        device: &Device,
    ) -> Result<Trainer, Error> {
        config
            .validate()
            .map_err(|problem| Error::Mismatch(format!("the model options: {problem}")))?;
        if !(train.learning_rate > 0.0 && train.learning_rate.is_finite()) || train.batch_size == 0
        {
            return Err(Error::Mismatch(format!(
                "learning rate {} (positive and finite) and batch size {} (at least 1)",
                train.learning_rate, train.batch_size
            )));
        }
        let position = match &train.position_loss {
            Some(term) => {
                term.validate(config.joint_names.len())
                    .map_err(Error::Mismatch)?;
                let d = config.normalisation.frame_mean.len();
                Some(PositionTerm {
                    weight: term.weight,
                    parents: term.parents.clone(),
                    mean: Tensor::from_slice(&config.normalisation.frame_mean, d, device)?,
                    std: Tensor::from_slice(&config.normalisation.frame_std, d, device)?,
                })
            }
            None => None,
        };
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let encoder = Encoder::new(&config.model, vb)?;
        let mut rng = Rng::new(train.seed);
        let vars = model::initialise(&varmap, train.zero_head, &mut rng)?;
        let adam = Adam::new(vars, train.learning_rate)?;
        let weights = loss_weight_tensor(
            &config.joint_depths,
            &config.normalisation.frame_std,
            device,
        )?;
        Ok(Trainer {
            config,
            state: TrainerState {
                train,
                epoch: 0,
                step: 0,
                rng,
                history: Vec::new(),
                gradient_norms: Vec::new(),
            },
            encoder,
            adam,
            weights,
            device: device.clone(),
            measure_next: false,
            position,
        })
    }

    /// Reopens a folder written by [`Trainer::save`] to continue training.
    pub fn resume(dir: &Path, device: &Device) -> Result<Trainer, Error> {
        let config = read_config(dir)?;
        let state_path = dir.join(TRAINER_FILE);
        let text = std::fs::read_to_string(&state_path).map_err(|source| Error::Io {
            path: state_path.clone(),
            source,
        })?;
        let state: TrainerState = serde_json::from_str(&text).map_err(|err| Error::Checkpoint {
            path: state_path.clone(),
            problem: format!("not a trainer state: {err}"),
        })?;
        let mut trainer = Trainer::new(config, state.train.clone(), device)?;
        let weights = read_tensors(&dir.join(WEIGHTS_FILE), device)?;
        let moments = read_tensors(&dir.join(OPTIMIZER_FILE), device)?;
        for (idx, (name, var)) in trainer.adam.vars.iter().enumerate() {
            let missing = |file: &str| Error::Checkpoint {
                path: dir.join(file),
                problem: format!("no tensor '{name}'"),
            };
            let value = weights.get(name).ok_or_else(|| missing(WEIGHTS_FILE))?;
            if value.dims() != var.dims() {
                return Err(Error::Checkpoint {
                    path: dir.join(WEIGHTS_FILE),
                    problem: format!(
                        "tensor '{name}' has shape {:?}, expected {:?}",
                        value.dims(),
                        var.dims()
                    ),
                });
            }
            var.set(value)?;
            for (moment, target) in [
                ("m", &mut trainer.adam.m[idx]),
                ("v", &mut trainer.adam.v[idx]),
            ] {
                let tensor = moments
                    .get(&format!("{moment}.{name}"))
                    .ok_or_else(|| missing(OPTIMIZER_FILE))?;
                if tensor.elem_count() != target.len() {
                    return Err(Error::Checkpoint {
                        path: dir.join(OPTIMIZER_FILE),
                        problem: format!(
                            "moment '{moment}.{name}' has {} values, expected {}",
                            tensor.elem_count(),
                            target.len()
                        ),
                    });
                }
                *target = tensor.flatten_all()?.to_vec1()?;
            }
        }
        trainer.state = state;
        Ok(trainer)
    }

    /// The checkpoint configuration.
    pub fn config(&self) -> &CheckpointConfig {
        &self.config
    }

    /// Epochs, steps, generator and log.
    pub fn state(&self) -> &TrainerState {
        &self.state
    }

    /// Number of trainable values.
    pub fn n_parameters(&self) -> usize {
        self.adam.vars.iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// One Adam step on a batch; returns its loss.
    ///
    /// On the CPU with several threads the batch is split into one shard per thread, each
    /// trained forward and backward with serial kernels, and the gradients are summed: the
    /// dropout masks are the whole batch's (see [`Mode::TrainShard`]), so the result differs
    /// from an unsplit step only by floating-point rounding.
    pub fn train_step(&mut self, batch: &tokens::TokenBatch) -> Result<f32, Error> {
        let shards = kernels::ops::batch_shards(batch.batch_size, &self.device);
        self.train_step_in_shards(batch, &shards)
    }

    /// [`Trainer::train_step`] with the batch split into these `(start, len)` shards (one shard:
    /// the whole batch at once).
    pub fn train_step_in_shards(
        &mut self,
        batch: &tokens::TokenBatch,
        shards: &[(usize, usize)],
    ) -> Result<f32, Error> {
        self.train_step_in_shards_with(batch, shards, None)
    }

    /// [`Trainer::train_step`] with each window's rest offsets (`[B, J, 3]`, metres, as the
    /// dataset's characters give them), which the position term of the loss needs.
    pub fn train_step_with_offsets(
        &mut self,
        batch: &tokens::TokenBatch,
        rest_offsets_m: &[f32],
    ) -> Result<f32, Error> {
        let shards = kernels::ops::batch_shards(batch.batch_size, &self.device);
        self.train_step_in_shards_with(batch, &shards, Some(rest_offsets_m))
    }

    /// Whether the loss has the position term (whose steps need [`Trainer::train_step_with_offsets`]).
    pub fn has_position_loss(&self) -> bool {
        self.position.is_some()
    }

    /// [`Trainer::train_step_in_shards`] with the rest offsets the position term needs.
    pub fn train_step_in_shards_with(
        &mut self,
        batch: &tokens::TokenBatch,
        shards: &[(usize, usize)],
        rest_offsets_m: Option<&[f32]>,
    ) -> Result<f32, Error> {
        let tensors = BatchTensors::new(batch, &self.device)?;
        let b = batch.batch_size;
        let offsets =
            match (&self.position, rest_offsets_m) {
                (None, _) => None,
                (Some(_), None) => return Err(Error::Mismatch(
                    "the position loss needs each window's rest offsets (train_step_with_offsets)"
                        .into(),
                )),
                (Some(_), Some(values)) => {
                    if values.len() != b * batch.n_joints * 3 {
                        return Err(Error::Mismatch(format!(
                            "{} rest-offset values for {b} windows of {} joints",
                            values.len(),
                            batch.n_joints
                        )));
                    }
                    Some(Tensor::from_slice(
                        values,
                        (b, batch.n_joints, 3),
                        &self.device,
                    )?)
                }
            };
        let position = self.position.as_ref();
        let objective = |predicted: &Tensor,
                         targets: &Tensor,
                         weights: &Tensor,
                         offsets: Option<Tensor>|
         -> candle_core::Result<Tensor> {
            let loss = masked_l1_over(predicted, targets, weights, b)?;
            match (position, offsets) {
                (Some(term), Some(offsets)) => loss + term.loss(predicted, targets, &offsets, b)?,
                _ => Ok(loss),
            }
        };
        let (loss, grads) = if shards.len() > 1 {
            use rayon::prelude::*;
            let start_rng = self.state.rng.clone();
            let (encoder, weights) = (&self.encoder, &self.weights);
            let parts = shards
                .par_iter()
                .map(|&(start, len)| {
                    kernels::ops::serially(|| -> candle_core::Result<_> {
                        let shard = tensors.narrow(start, len)?;
                        let mut rng = start_rng.clone();
                        let mode = Mode::TrainShard {
                            rng: &mut rng,
                            batch: b,
                            start,
                            len,
                        };
                        let predicted = encoder.forward_whole(&shard, mode)?;
                        let shard_offsets = match &offsets {
                            Some(o) => Some(o.narrow(0, start, len)?),
                            None => None,
                        };
                        let loss = objective(&predicted, &shard.targets, weights, shard_offsets)?;
                        let grads = loss.backward()?;
                        Ok((loss.to_scalar::<f32>()?, grads, rng))
                    })
                })
                .collect::<candle_core::Result<Vec<_>>>()?;
            let mut loss = 0.0f32;
            let mut stores = Vec::with_capacity(parts.len());
            for (part, store, rng) in parts {
                loss += part;
                stores.push(store);
                self.state.rng = rng;
            }
            (loss, stores)
        } else {
            let predicted = self
                .encoder
                .forward_whole(&tensors, Mode::Train(&mut self.state.rng))?;
            let loss = objective(&predicted, &tensors.targets, &self.weights, offsets)?;
            let grads = loss.backward()?;
            (loss.to_scalar::<f32>()?, vec![grads])
        };
        self.state.step += 1;
        if std::mem::take(&mut self.measure_next) {
            let layers = self.adam.gradient_norms(&grads)?;
            self.state.gradient_norms.push(GradientNorms {
                step: self.state.step,
                layers,
            });
        }
        self.adam.step(&grads, self.state.step)?;
        Ok(loss)
    }

    /// One epoch over `samples` in a shuffled order; `progress(done, total, loss)` after each step.
    /// Returns the mean loss.
    pub fn train_epoch(
        &mut self,
        samples: &[Sample],
        mut progress: impl FnMut(usize, usize, f32),
    ) -> Result<f32, Error> {
        let mut order: Vec<usize> = (0..samples.len()).collect();
        self.state.rng.shuffle(&mut order);
        let mut total = 0.0f64;
        let mut done = 0;
        for chunk in order.chunks(self.state.train.batch_size.max(1)) {
            let batch_samples: Vec<Sample> = chunk.iter().map(|&i| samples[i]).collect();
            let batch = tokens::make_batch(
                self.config.model.tokens,
                &self.config.normalisation,
                &batch_samples,
            )?;
            let loss = self.train_step(&batch)?;
            total += loss as f64 * chunk.len() as f64;
            done += chunk.len();
            progress(done, samples.len(), loss);
        }
        self.state.epoch += 1;
        Ok((total / samples.len().max(1) as f64) as f32)
    }

    /// Sets the learning rate of the next steps (a schedule's; the configured rate is kept in
    /// the state as the base).
    pub fn set_learning_rate(&mut self, learning_rate: f64) {
        self.adam.learning_rate = learning_rate;
    }

    /// The learning rate the next step uses.
    pub fn learning_rate(&self) -> f64 {
        self.adam.learning_rate
    }

    /// Makes the next training step record the L2 norm of its whole-batch gradient per layer
    /// in [`TrainerState::gradient_norms`] (one extra pass over the gradients, that step only).
    pub fn measure_gradients(&mut self) {
        self.measure_next = true;
    }

    /// Appends a line to the log.
    pub fn record(&mut self, log: EpochLog) {
        self.state.history.push(log);
    }

    /// The loss without dropout, averaged over `samples`.
    pub fn loss(&self, samples: &[Sample]) -> Result<f32, Error> {
        model::loss_with(&self.encoder, &self.config, &self.device, samples)
    }

    /// Predictions of the current weights.
    pub fn predict(&self, samples: &[Sample]) -> Result<Vec<Prediction>, Error> {
        model::predict_with(&self.encoder, &self.config, &self.device, samples)
    }

    /// Writes a checkpoint folder: weights, config, optimiser moments and trainer state.
    pub fn save(&self, dir: &Path) -> Result<(), Error> {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut weights = BTreeMap::new();
        let mut moments = BTreeMap::new();
        for (idx, (name, var)) in self.adam.vars.iter().enumerate() {
            weights.insert(name.clone(), var.as_tensor().clone());
            for (moment, values) in [("m", &self.adam.m[idx]), ("v", &self.adam.v[idx])] {
                moments.insert(
                    format!("{moment}.{name}"),
                    Tensor::from_slice(values, var.shape(), &self.device)?,
                );
            }
        }
        write_tensors(&dir.join(WEIGHTS_FILE), &weights)?;
        write_tensors(&dir.join(OPTIMIZER_FILE), &moments)?;
        write_json(&dir.join(TRAINER_FILE), &self.state)?;
        write_json(&dir.join(CONFIG_FILE), &self.config)?;
        Ok(())
    }

    /// A predict-only copy of the current weights.
    pub fn to_model(&self) -> Result<Model, Error> {
        Model::from_vars(self.config.clone(), &self.adam.vars, &self.device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variables_group_into_layers() {
        assert_eq!(layer_of("layers.0.attention.qkv.weight"), "layers.0");
        assert_eq!(layer_of("layers.12.norm1.bias"), "layers.12");
        assert_eq!(layer_of("head.weight"), "head");
        assert_eq!(layer_of("mask_embedding"), "mask_embedding");
        assert_eq!(layer_of("layers"), "layers");
    }

    #[test]
    fn in_place_adam_follows_the_formula() {
        let device = Device::Cpu;
        let var = Var::from_vec(vec![1.0f32, -2.0, 0.5], 3, &device).unwrap();
        let mut adam = Adam::new(vec![("w".into(), var.clone())], 0.1).unwrap();
        let grads_per_step = [[0.5f64, -1.0, 0.0], [0.25, 2.0, -0.5]];
        let (mut w, mut m, mut v) = ([1.0f64, -2.0, 0.5], [0.0f64; 3], [0.0f64; 3]);
        for (t, g) in grads_per_step.iter().enumerate() {
            // The gradient of sum(w * g) is g.
            let coeffs = Tensor::from_vec(g.map(|x| x as f32).to_vec(), 3, &device).unwrap();
            let loss = (var.as_tensor() * &coeffs).unwrap().sum_all().unwrap();
            adam.step(&[loss.backward().unwrap()], t + 1).unwrap();
            let (b1, b2) = (
                1.0 - 0.9f64.powi(t as i32 + 1),
                1.0 - 0.999f64.powi(t as i32 + 1),
            );
            for i in 0..3 {
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                w[i] -= 0.1 / b1 * m[i] / ((v[i] / b2).sqrt() + 1e-8);
            }
        }
        let got = var.as_tensor().to_vec1::<f32>().unwrap();
        for i in 0..3 {
            assert!((got[i] as f64 - w[i]).abs() < 1e-5, "{got:?} vs {w:?}");
        }
        // Two steps of 0.1 move the first weight by about 0.2: the comparison is not vacuous.
        assert!((w[0] - 1.0).abs() > 0.1);
    }
}
