//! The encoder-only transformer of the paper (Wu et al., "Learning with morphology: a study of
//! token designs for motion in-betweening"): frame and morphology tokens in, frame values out.
//!
//! The layers follow PyTorch's `TransformerEncoderLayer` defaults (post-norm, ReLU), which the
//! paper most likely used. Layer norm, softmax and the bias adds (with the feed-forward ReLU) are
//! the fused kernels of [`kernels::ops`], which have backward passes, in training and inference.

use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::VarBuilder;
use tokens::{TokenBatch, WINDOW};

use kernels::Rng;

pub use crate::config::{Base, Config};

/// Whether a forward pass trains (dropout from this generator, differentiable ops) or predicts.
pub enum Mode<'a> {
    /// Training: dropout on, backward-capable operations.
    Train(&'a mut Rng),
    /// Training on sequences `start..start + len` of a batch of `batch`: each dropout mask is
    /// that slice of the mask the whole batch would draw, and the generator advances as for the
    /// whole batch, so shards trained apart draw what the batch trained at once would.
    TrainShard {
        /// The generator, at the state the whole batch would start from.
        rng: &'a mut Rng,
        /// Sequences in the whole batch.
        batch: usize,
        /// First sequence of this shard.
        start: usize,
        /// Sequences in this shard.
        len: usize,
    },
    /// Inference: no dropout, fused kernels.
    Predict,
}

impl Mode<'_> {
    /// Dropout factors for `n` values of this pass (`None` in inference or with `p = 0`).
    fn mask(&mut self, n: usize, p: f32) -> Option<Vec<f32>> {
        if p <= 0.0 {
            return None;
        }
        match self {
            Mode::Train(rng) => Some(rng.dropout_mask(n, p)),
            Mode::TrainShard {
                rng,
                batch,
                start,
                len,
            } => {
                let per_sequence = n / (*len).max(1);
                Some(rng.dropout_mask_slice(per_sequence * *batch, per_sequence * *start, n, p))
            }
            Mode::Predict => None,
        }
    }

    fn dropout(&mut self, xs: &Tensor, p: f32) -> Result<Tensor> {
        match self.mask(xs.elem_count(), p) {
            Some(mask) => xs * Tensor::from_vec(mask, xs.shape(), xs.device())?,
            None => Ok(xs.clone()),
        }
    }
}

/// A batch moved to the device.
pub struct BatchTensors {
    /// `[B, 40, frame_width]`.
    pub frames: Tensor,
    /// `[B, n_morph, morph_width]`, absent for Time-Bone.
    pub morph: Option<Tensor>,
    /// `[B, 40, D]` normalised targets.
    pub targets: Tensor,
}

impl BatchTensors {
    /// Sequences `start..start + len` (views, no copy).
    pub fn narrow(&self, start: usize, len: usize) -> Result<BatchTensors> {
        Ok(BatchTensors {
            frames: self.frames.narrow(0, start, len)?,
            morph: match &self.morph {
                Some(morph) => Some(morph.narrow(0, start, len)?),
                None => None,
            },
            targets: self.targets.narrow(0, start, len)?,
        })
    }

    /// Copies a token batch into tensors.
    pub fn new(batch: &TokenBatch, device: &Device) -> Result<BatchTensors> {
        let b = batch.batch_size;
        let frames = Tensor::from_slice(&batch.frames, (b, WINDOW, batch.frame_width()), device)?;
        let morph = if batch.n_morph_tokens() > 0 {
            Some(Tensor::from_slice(
                &batch.morph,
                (b, batch.n_morph_tokens(), batch.morph_width()),
                device,
            )?)
        } else {
            None
        };
        let d = tokens::frame_values_width(batch.n_joints);
        let targets = Tensor::from_slice(&batch.targets, (b, WINDOW, d), device)?;
        Ok(BatchTensors {
            frames,
            morph,
            targets,
        })
    }
}

/// A dense layer, weights `[out, in]` as in PyTorch, applied to the flattened batch (one gemm).
struct Linear {
    weight: Tensor,
    bias: Tensor,
    /// `[in, out]` copy of the weight for inference, made by [`Encoder::freeze`].
    weight_t: Option<Tensor>,
    /// The weight in 64-column panels with its bias, for inference on CPUs with the packed kernel (made by
    /// [`Encoder::freeze`]; `kernels::packed`).
    packed: Option<(
        std::sync::Arc<kernels::packed::PackedWeight>,
        std::sync::Arc<Vec<f32>>,
    )>,
}

impl Linear {
    fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Linear {
            weight: vb.get((out_dim, in_dim), "weight")?,
            bias: vb.get(out_dim, "bias")?,
            weight_t: None,
            packed: None,
        })
    }

    fn freeze(&mut self) -> Result<()> {
        self.weight_t = Some(self.weight.t()?.contiguous()?);
        if self.weight.device().is_cpu()
            && self.weight.dtype() == candle_core::DType::F32
            && kernels::packed::PackedWeight::available()
        {
            let (out, k) = self.weight.dims2()?;
            let values = self.weight.flatten_all()?.to_vec1::<f32>()?;
            self.packed = Some((
                std::sync::Arc::new(kernels::packed::PackedWeight::new(&values, out, k)),
                std::sync::Arc::new(self.bias.to_vec1::<f32>()?),
            ));
        }
        Ok(())
    }

    fn apply(&self, xs: &Tensor, relu: bool) -> Result<Tensor> {
        if let Some((weight, bias)) = &self.packed {
            let rows = xs.elem_count() / weight.in_dim().max(1);
            if xs.device().is_cpu()
                && xs.dtype() == candle_core::DType::F32
                && kernels::packed::handles(rows, weight.in_dim())
                && kernels::packed::PackedWeight::available()
            {
                return xs
                    .contiguous()?
                    .apply_op1_no_bwd(&kernels::packed::PackedLinearOp {
                        weight: weight.clone(),
                        bias: bias.clone(),
                        relu,
                    });
            }
        }
        match &self.weight_t {
            Some(weight_t) => kernels::ops::linear_transposed(xs, weight_t, &self.bias, relu),
            None => kernels::ops::linear(xs, &self.weight, &self.bias, relu),
        }
    }
}

impl Linear {
    /// The packed weight and the bias, when frozen on a CPU with the packed kernel.
    fn dense(&self) -> Option<crate::frozen::Dense<'_>> {
        self.packed
            .as_ref()
            .map(|(w, bias)| (&**w, bias.as_slice()))
    }

    /// `xs`: `[N, in]` -> `relu([N, out])`.
    fn forward_relu(&self, xs: &Tensor) -> Result<Tensor> {
        self.apply(xs, true)
    }
}

impl Module for Linear {
    /// `xs`: `[N, in]` -> `[N, out]`: one gemm with the bias folded in.
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        self.apply(xs, false)
    }
}

struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
    /// Weight and bias as values, for the frozen layer stack (set by `freeze`).
    frozen: Option<(Vec<f32>, Vec<f32>)>,
}

impl LayerNorm {
    fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(LayerNorm {
            weight: vb.get(dim, "weight")?,
            bias: vb.get(dim, "bias")?,
            eps,
            frozen: None,
        })
    }

    fn freeze(&mut self) -> Result<()> {
        if self.weight.device().is_cpu() && self.weight.dtype() == candle_core::DType::F32 {
            self.frozen = Some((self.weight.to_vec1()?, self.bias.to_vec1()?));
        }
        Ok(())
    }

    /// `norm(xs + residual)`, the residual add fused into the normalisation.
    fn forward_residual(&self, xs: &Tensor, residual: &Tensor) -> Result<Tensor> {
        kernels::ops::add_layer_norm(xs, residual, &self.weight, &self.bias, self.eps as f32)
    }
}

struct SelfAttention {
    qkv: Linear,
    out: Linear,
    n_heads: usize,
    dropout: f32,
}

impl SelfAttention {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        Ok(SelfAttention {
            qkv: Linear::new(cfg.d_model, 3 * cfg.d_model, vb.pp("qkv"))?,
            out: Linear::new(cfg.d_model, cfg.d_model, vb.pp("out"))?,
            n_heads: cfg.n_heads,
            dropout: cfg.dropout,
        })
    }

    /// `xs`: `[B*T, d]` -> `[B*Q, d]`, the outputs of the tokens `queries` (Q of them) of each
    /// sequence.
    fn forward(
        &self,
        xs: &Tensor,
        (b, t, queries): (usize, usize, std::ops::Range<usize>),
        mode: &mut Mode,
    ) -> Result<Tensor> {
        let h = self.n_heads;
        // Dropout on the attention weights, drawn as before the fused op: `[B, H, T, T]`.
        let dropout = mode.mask(b * h * t * t, self.dropout);
        let qkv = self.qkv.forward(xs)?;
        let context = kernels::ops::attention_queries(&qkv, b, t, h, queries, dropout)?;
        self.out.forward(&context)
    }
}

struct EncoderLayer {
    attention: SelfAttention,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    dropout: f32,
}

impl EncoderLayer {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        Ok(EncoderLayer {
            attention: SelfAttention::new(cfg, vb.pp("attention"))?,
            linear1: Linear::new(cfg.d_model, cfg.d_ff, vb.pp("linear1"))?,
            linear2: Linear::new(cfg.d_ff, cfg.d_model, vb.pp("linear2"))?,
            norm1: LayerNorm::new(cfg.d_model, cfg.layer_norm_eps, vb.pp("norm1"))?,
            norm2: LayerNorm::new(cfg.d_model, cfg.layer_norm_eps, vb.pp("norm2"))?,
            dropout: cfg.dropout,
        })
    }

    /// Post-norm layer: `x = norm1(x + attn(x)); x = norm2(x + ff(x))`, on `[B*T, d]`, for the
    /// tokens `queries` of each sequence: `[B*queries.len(), d]`.
    fn forward(
        &self,
        xs: &Tensor,
        (b, t, queries): (usize, usize, std::ops::Range<usize>),
        mode: &mut Mode,
    ) -> Result<Tensor> {
        let (first, n_queries) = (queries.start, queries.len());
        let attended = self.attention.forward(xs, (b, t, queries), mode)?;
        let attended = mode.dropout(&attended, self.dropout)?;
        let xs = if n_queries < t {
            let d = xs.dim(1)?;
            let rows = xs.reshape((b, t, d))?.narrow(1, first, n_queries)?;
            rows.contiguous()?.reshape((b * n_queries, d))?
        } else {
            xs.clone()
        };
        let xs = self.norm1.forward_residual(&xs, &attended)?;
        let hidden = self.linear1.forward_relu(&xs)?;
        let hidden = mode.dropout(&hidden, self.dropout)?;
        let hidden = self.linear2.forward(&hidden)?;
        let hidden = mode.dropout(&hidden, self.dropout)?;
        self.norm2.forward_residual(&xs, &hidden)
    }
}

/// The in-betweening encoder.
pub struct Encoder {
    cfg: Config,
    frame_in: Linear,
    morph_in: Option<Linear>,
    type_embedding: Tensor,
    frame_position_embedding: Tensor,
    morph_position_embedding: Option<Tensor>,
    mask_embedding: Tensor,
    /// `[40, 1]`: 1 for masked frames.
    mask_indicator: Tensor,
    /// `[40, D]` weights of frames 8, 9, 30 and 31 in the base curve (absent without a base).
    base_weights: Option<[Tensor; 4]>,
    layers: Vec<EncoderLayer>,
    head: Linear,
    /// The values `forward_frozen` adds, set by `freeze` on the CPU.
    frozen_adds: Option<FrozenAdds>,
}

/// The observed frames the base curve is made from: 8, 9, 30 and 31.
const BASE_FRAMES: [usize; 4] = [
    tokens::LAST_OBSERVED - 1,
    tokens::LAST_OBSERVED,
    tokens::END_MASKED,
    tokens::END_MASKED + 1,
];

/// What a frozen encoder adds to its tokens and outputs, as values.
struct FrozenAdds {
    /// `[40, d]`: to the frame tokens.
    frame: Vec<f32>,
    /// `[n_morph, d]`: to the morphology tokens, when the design has them.
    morph: Option<Vec<f32>>,
    /// The base curve's `[40, D]` weights of frames 8, 9, 30 and 31, when there is a base.
    base: Option<[Vec<f32>; 4]>,
}

impl Encoder {
    /// Builds the encoder; tensor names mirror the struct (`layers.0.attention.qkv.weight`, ...).
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let d = cfg.d_model;
        if cfg.n_heads == 0 || !d.is_multiple_of(cfg.n_heads) {
            candle_core::bail!("d_model {d} is not a multiple of n_heads {}", cfg.n_heads);
        }
        let j = cfg.n_joints;
        let n_morph = cfg.tokens.n_morph_tokens(j);
        let morph_in = if n_morph > 0 {
            Some(Linear::new(
                cfg.tokens.morph_token_width(j),
                d,
                vb.pp("morph_in"),
            )?)
        } else {
            None
        };
        let morph_position_embedding = if n_morph > 0 {
            Some(vb.get((n_morph, d), "morph_position_embedding")?)
        } else {
            None
        };
        let mask: Vec<f32> = (0..WINDOW)
            .map(|f| if tokens::is_masked(f) { 1.0 } else { 0.0 })
            .collect();
        let layers = (0..cfg.n_layers)
            .map(|i| EncoderLayer::new(cfg, vb.pp(format!("layers.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Encoder {
            cfg: cfg.clone(),
            frame_in: Linear::new(cfg.tokens.frame_token_width(j), d, vb.pp("frame_in"))?,
            morph_in,
            type_embedding: vb.get((2, d), "type_embedding")?,
            frame_position_embedding: vb.get((WINDOW, d), "frame_position_embedding")?,
            morph_position_embedding,
            mask_embedding: vb.get((1, d), "mask_embedding")?,
            mask_indicator: Tensor::from_vec(mask, (WINDOW, 1), vb.device())?,
            base_weights: match cfg.base.weights(cfg.n_outputs()) {
                Some(w) => {
                    let d_out = cfg.n_outputs();
                    let [a, b, c, e] = w.map(|v| Tensor::from_vec(v, (WINDOW, d_out), vb.device()));
                    Some([a?, b?, c?, e?])
                }
                None => None,
            },
            layers,
            head: Linear::new(d, cfg.n_outputs(), vb.pp("head"))?,
            frozen_adds: None,
        })
    }

    /// Prepares the weights for inference (transposed copies of the dense layers, so that the
    /// matrix products read them in place). The encoder can no longer be trained afterwards: call
    /// it only on weights that will not change.
    pub fn freeze(&mut self) -> Result<()> {
        let mut linears: Vec<&mut Linear> = vec![&mut self.frame_in, &mut self.head];
        linears.extend(self.morph_in.as_mut());
        for layer in &mut self.layers {
            linears.extend([
                &mut layer.attention.qkv,
                &mut layer.attention.out,
                &mut layer.linear1,
                &mut layer.linear2,
            ]);
        }
        for linear in linears {
            linear.freeze()?;
        }
        for layer in &mut self.layers {
            layer.norm1.freeze()?;
            layer.norm2.freeze()?;
        }
        if self.frame_in.weight.device().is_cpu()
            && self.frame_in.weight.dtype() == candle_core::DType::F32
        {
            let values = |t: Tensor| t.flatten_all()?.to_vec1::<f32>();
            self.frozen_adds = Some(FrozenAdds {
                frame: values(self.frame_add()?)?,
                morph: self.morph_add()?.map(values).transpose()?,
                base: match &self.base_weights {
                    Some([a, b, c, e]) => Some([
                        values(a.clone())?,
                        values(b.clone())?,
                        values(c.clone())?,
                        values(e.clone())?,
                    ]),
                    None => None,
                },
            });
        }
        Ok(())
    }

    /// The layers' frozen weights when the model is frozen and every product of its layer stack
    /// on `b` sequences of `t` tokens (`n_queries` of them in the last layer) goes to the packed
    /// kernel (small batches on a CPU with the packed kernel); `None` otherwise.
    fn frozen_weights(
        &self,
        (b, t): (usize, usize),
        n_queries: usize,
    ) -> Option<Vec<crate::frozen::FrozenLayer<'_>>> {
        fn norm(norm: &LayerNorm) -> Option<(&[f32], &[f32])> {
            norm.frozen
                .as_ref()
                .map(|(w, bias)| (w.as_slice(), bias.as_slice()))
        }
        let (d, d_ff) = (self.cfg.d_model, self.cfg.d_ff);
        let takes =
            |rows: usize| kernels::packed::handles(rows, d) && kernels::packed::handles(rows, d_ff);
        if self.layers.is_empty()
            || !kernels::packed::PackedWeight::available()
            || !takes(b * t)
            || !takes(b * n_queries)
        {
            return None;
        }
        self.layers
            .iter()
            .map(|layer| {
                Some(crate::frozen::FrozenLayer {
                    qkv: layer.attention.qkv.dense()?,
                    out: layer.attention.out.dense()?,
                    ff1: layer.linear1.dense()?,
                    ff2: layer.linear2.dense()?,
                    norm1: norm(&layer.norm1)?,
                    norm2: norm(&layer.norm2)?,
                    // Every norm of the encoder has the configuration's epsilon.
                    eps: self.cfg.layer_norm_eps as f32,
                })
            })
            .collect()
    }

    /// The whole inference pass as one schedule of phases (`crate::frozen`), when the model is
    /// frozen on the CPU and every product of it goes to the packed kernel (small batches);
    /// `None` otherwise. The values are [`Encoder::forward_whole`]'s, bit for bit.
    pub(crate) fn forward_frozen(&self, batch: &BatchTensors) -> Result<Option<Tensor>> {
        let Some(adds) = &self.frozen_adds else {
            return Ok(None);
        };
        if self.cfg.relative_input {
            // The frozen schedule takes the tokens as given; the general path makes them relative.
            return Ok(None);
        }
        if !batch.frames.device().is_cpu() || batch.frames.dtype() != candle_core::DType::F32 {
            return Ok(None);
        }
        let (b, _, frame_width) = batch.frames.dims3()?;
        let n_morph = match &batch.morph {
            Some(morph) => morph.dim(1)?,
            None => 0,
        };
        let t = WINDOW + n_morph;
        let masked = tokens::FIRST_MASKED..tokens::END_MASKED;
        let d = self.cfg.d_model;
        let Some(layers) = self.frozen_weights((b, t), masked.len()) else {
            return Ok(None);
        };
        let (Some(frame_in), Some(head)) = (self.frame_in.dense(), self.head.dense()) else {
            return Ok(None);
        };
        if !kernels::packed::handles(b * WINDOW, frame_width)
            || frame_in.0.in_dim() != frame_width
            || !kernels::packed::handles(b * masked.len(), d)
        {
            return Ok(None);
        }
        // The morphology tokens' layer as on the kernel path (its shapes are not the packed
        // kernel's: one row, or two inputs).
        let morph = match (&batch.morph, &self.morph_in, &adds.morph) {
            (Some(morph), Some(morph_in), Some(add)) => {
                if add.len() != n_morph * d {
                    // Not the model's number of morphology tokens: the kernel path says so.
                    return Ok(None);
                }
                let width = morph.dim(2)?;
                let values = morph_in
                    .forward(&morph.reshape((b * n_morph, width))?)?
                    .flatten_all()?
                    .to_vec1::<f32>()?;
                Some((values, add))
            }
            (None, None, None) => None,
            _ => candle_core::bail!(
                "the batch's morphology tokens do not match the model's design ({})",
                self.cfg.tokens.name()
            ),
        };
        let helpers = if kernels::ops::may_parallelise() {
            kernels::ops::num_threads().saturating_sub(1)
        } else {
            0
        };
        let n_out = self.cfg.n_outputs();
        let frames = batch.frames.flatten_all()?.to_vec1::<f32>()?;
        let out = crate::frozen::forward(
            &crate::frozen::Embedding {
                frames: &frames,
                frame_in,
                frame_add: &adds.frame,
                morph: morph.as_ref().map(|(v, a)| (v.as_slice(), a.as_slice())),
            },
            &layers,
            head,
            self.cfg.n_heads,
            (b, t),
            masked.clone(),
            helpers,
        );
        // The observed frames as given, the masked ones the head's plus the base curve: per
        // value `((t8 + t9) + t30) + t31` with `tf = value at frame f * its weight`, then added
        // to the head's, in the kernel path's order.
        let rows = masked.len();
        let mut result = Vec::with_capacity(b * WINDOW * n_out);
        for bi in 0..b {
            let sequence = &frames[bi * WINDOW * frame_width..(bi + 1) * WINDOW * frame_width];
            let value = |f: usize, c: usize| sequence[f * frame_width + c];
            for f in 0..WINDOW {
                if !masked.contains(&f) {
                    result.extend((0..n_out).map(|c| value(f, c)));
                    continue;
                }
                let r = f - masked.start;
                let head_row = &out[(bi * rows + r) * n_out..(bi * rows + r + 1) * n_out];
                match &adds.base {
                    None => result.extend_from_slice(head_row),
                    Some(weights) => {
                        result.extend((0..n_out).map(|c| {
                            let term =
                                |k: usize| value(BASE_FRAMES[k], c) * weights[k][f * n_out + c];
                            let base = ((term(0) + term(1)) + term(2)) + term(3);
                            head_row[c] + base
                        }));
                    }
                }
            }
        }
        Ok(Some(Tensor::from_vec(
            result,
            (b, WINDOW, n_out),
            batch.frames.device(),
        )?))
    }

    /// `[40, d]`, added to the frame tokens: position, type and, on masked frames, the mask.
    fn frame_add(&self) -> Result<Tensor> {
        self.frame_position_embedding
            .broadcast_add(&self.type_embedding.get(0)?)?
            .broadcast_add(&self.mask_indicator.broadcast_mul(&self.mask_embedding)?)
    }

    /// `[n_morph, d]`, added to the morphology tokens: position and type.
    fn morph_add(&self) -> Result<Option<Tensor>> {
        match &self.morph_position_embedding {
            Some(position) => Ok(Some(position.broadcast_add(&self.type_embedding.get(1)?)?)),
            None => Ok(None),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Normalised frame values `[B, 40, D]`: in inference the observed frames as given and the
    /// masked frames predicted; in training the head's output for every frame (only the masked
    /// frames are weighed by the loss).
    ///
    /// In inference on the CPU a batch is split into one shard per thread, each run with serial
    /// kernels (no synchronisation inside a shard). A training pass runs the batch it is given;
    /// The trainer (the `training` crate) does the splitting for training, with [`Mode::TrainShard`].
    pub fn forward(&self, batch: &BatchTensors, mode: Mode) -> Result<Tensor> {
        if let Mode::Predict = mode {
            let shards = kernels::ops::batch_shards(batch.frames.dim(0)?, batch.frames.device());
            if shards.len() > 1 {
                return self.predict_in_shards(batch, &shards);
            }
            return kernels::ops::on_worker(|| self.forward_whole(batch, Mode::Predict));
        }
        self.forward_whole(batch, mode)
    }

    /// Inference on `(start, len)` shards of the batch in parallel, each with serial kernels;
    /// the outputs are concatenated in order.
    pub fn predict_in_shards(
        &self,
        batch: &BatchTensors,
        shards: &[(usize, usize)],
    ) -> Result<Tensor> {
        use rayon::prelude::*;
        let outputs = shards
            .par_iter()
            .map(|&(start, len)| {
                let shard = batch.narrow(start, len)?;
                kernels::ops::serially(|| self.forward_whole(&shard, Mode::Predict))
            })
            .collect::<Result<Vec<_>>>()?;
        Tensor::cat(&outputs, 0)
    }

    /// The forward pass on the whole batch, without sharding (kernels may still use threads).
    pub fn forward_whole(&self, batch: &BatchTensors, mode: Mode) -> Result<Tensor> {
        self.forward_whole_with(batch, mode, true)
    }

    /// [`Encoder::forward_whole`], with the layers kernel by kernel when `frozen_stack` is false
    /// (the tests compare both).
    pub(crate) fn forward_whole_with(
        &self,
        batch: &BatchTensors,
        mut mode: Mode,
        frozen_stack: bool,
    ) -> Result<Tensor> {
        if frozen_stack && matches!(mode, Mode::Predict) {
            if let Some(out) = self.forward_frozen(batch)? {
                return Ok(out);
            }
        }
        let (b, _, frame_width) = batch.frames.dims3()?;
        let d = self.cfg.d_model;
        let frame_add = self.frame_add()?;
        let relative;
        let input = if self.cfg.relative_input {
            relative = relative_frames(&batch.frames, self.cfg.n_outputs())?;
            &relative
        } else {
            &batch.frames
        };
        let frames = self
            .frame_in
            .forward(&input.reshape((b * WINDOW, frame_width))?)?
            .reshape((b, WINDOW, d))?
            .broadcast_add(&frame_add)?;
        let tokens = match (&batch.morph, &self.morph_in, &self.morph_position_embedding) {
            (Some(morph), Some(morph_in), Some(position)) => {
                let (_, n_morph, morph_width) = morph.dims3()?;
                let morph_add = position.broadcast_add(&self.type_embedding.get(1)?)?;
                let morph = morph_in
                    .forward(&morph.reshape((b * n_morph, morph_width))?)?
                    .reshape((b, n_morph, d))?
                    .broadcast_add(&morph_add)?;
                Tensor::cat(&[frames, morph], 1)?
            }
            (None, None, None) => frames,
            _ => candle_core::bail!(
                "the batch's morphology tokens do not match the model's design ({})",
                self.cfg.tokens.name()
            ),
        };
        let mut t = tokens.dim(1)?;
        let mut xs = mode.dropout(&tokens.reshape((b * t, d))?, self.cfg.dropout)?;
        let predicting = matches!(mode, Mode::Predict);
        // Only the masked frames' outputs of the last layer are used (predictions keep the
        // observed frames as given, and the loss weighs only the masked ones): in inference the
        // last layer computes just those (every token still serves as key and value), and the
        // observed frames of the output are the input's values. Training runs every token, so
        // that the dropout masks keep their shapes.
        let masked = tokens::FIRST_MASKED..tokens::END_MASKED;
        for (i, layer) in self.layers.iter().enumerate() {
            let queries = if predicting && i + 1 == self.layers.len() {
                masked.clone()
            } else {
                0..t
            };
            let n_queries = queries.len();
            xs = layer.forward(&xs, (b, t, queries), &mut mode)?;
            t = n_queries;
        }
        let n_out = self.cfg.n_outputs();
        let (first, rows) = if predicting {
            (masked.start, masked.len())
        } else {
            (0, WINDOW)
        };
        // After a pruned last layer the masked frames are the only rows; otherwise frame f is
        // row f.
        let start = if predicting && self.layers.is_empty() {
            first
        } else {
            0
        };
        let frames_out = xs.reshape((b, t, d))?.narrow(1, start, rows)?;
        let out = self
            .head
            .forward(&frames_out.reshape((b * rows, d))?)?
            .reshape((b, rows, n_out))?;
        let out = match &self.base_weights {
            None => out,
            Some(weights) => (out + self.base(batch, weights, first, rows)?)?,
        };
        if !predicting {
            return Ok(out);
        }
        let values = batch.frames.narrow(2, 0, n_out)?;
        Tensor::cat(
            &[
                values.narrow(1, 0, masked.start)?,
                out,
                values.narrow(1, masked.end, WINDOW - masked.end)?,
            ],
            1,
        )
    }

    /// The base curve `[B, rows, D]` on frames `first..first + rows` (zero on observed frames).
    fn base(
        &self,
        batch: &BatchTensors,
        weights: &[Tensor; 4],
        first: usize,
        rows: usize,
    ) -> Result<Tensor> {
        // The base uses only the observed frames 8, 9, 30 and 31 of the input.
        let values = batch.frames.narrow(2, 0, self.cfg.n_outputs())?;
        let frames = BASE_FRAMES;
        // Summed first, then added (the order the committed tables were computed in).
        let terms = frames
            .into_iter()
            .zip(weights)
            .map(|(frame, weight)| {
                values
                    .narrow(1, frame, 1)?
                    .broadcast_mul(&weight.narrow(0, first, rows)?)
            })
            .collect::<Result<Vec<_>>>()?;
        terms[1..]
            .iter()
            .try_fold(terms[0].clone(), |sum, term| sum + term)
    }
}

/// Frame tokens `[B, 40, W]` whose first `n_values` channels are, on the observed frames, relative
/// to the mean of frames 9 and 30 of the same window and channel (masked frames stay 0; the
/// channels after `n_values`, Time-Bone's morphology, stay as they are).
pub fn relative_frames(frames: &Tensor, n_values: usize) -> Result<Tensor> {
    let (_, window, width) = frames.dims3()?;
    let values = frames.narrow(2, 0, n_values)?;
    let ends = ((values.narrow(1, tokens::LAST_OBSERVED, 1)?
        + values.narrow(1, tokens::END_MASKED, 1)?)?
        * 0.5)?;
    let observed: Vec<f32> = (0..window)
        .map(|f| if tokens::is_masked(f) { 0.0 } else { 1.0 })
        .collect();
    let observed =
        Tensor::from_vec(observed, (1, window, 1), frames.device())?.to_dtype(frames.dtype())?;
    let values = values.broadcast_sub(&ends.broadcast_mul(&observed)?)?;
    if width == n_values {
        return Ok(values);
    }
    Tensor::cat(&[values, frames.narrow(2, n_values, width - n_values)?], 2)
}

/// The loss weights `[40, D]`: per channel `1 / (1 + depth)` times the channel's standard
/// deviation (so the L1 is in radians and metres), on masked frames only, divided by the number of
/// masked values so that the loss is a mean.
pub fn loss_weight_tensor(depths: &[usize], frame_std: &[f32], device: &Device) -> Result<Tensor> {
    let weights = tokens::loss_weights(depths);
    let d = weights.len();
    let n_masked = (tokens::END_MASKED - tokens::FIRST_MASKED) * d;
    let mut table = Vec::with_capacity(WINDOW * d);
    for frame in 0..WINDOW {
        for (w, s) in weights.iter().zip(frame_std) {
            table.push(if tokens::is_masked(frame) {
                w * s / n_masked as f32
            } else {
                0.0
            });
        }
    }
    Tensor::from_vec(table, (WINDOW, d), device)?.to_dtype(DType::F32)
}

/// The training loss: depth-weighted L1 on the masked frames, averaged over the batch.
pub fn masked_l1(predicted: &Tensor, targets: &Tensor, weights: &Tensor) -> Result<Tensor> {
    masked_l1_over(predicted, targets, weights, predicted.dim(0)?)
}

/// [`masked_l1`] summed over these sequences and divided by `batch` (a shard's part of the
/// loss of a batch of `batch` sequences).
pub fn masked_l1_over(
    predicted: &Tensor,
    targets: &Tensor,
    weights: &Tensor,
    batch: usize,
) -> Result<Tensor> {
    let total = (predicted - targets)?
        .abs()?
        .broadcast_mul(weights)?
        .sum_all()?;
    total / batch as f64
}
