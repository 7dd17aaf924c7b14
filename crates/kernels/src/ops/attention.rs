//! Multi-head self-attention on the packed `[B*T, 3*d]` output of the query/key/value layer
//! (columns: q heads, then k heads, then v heads, each head `dh` wide), straight into the
//! `[B*T, d]` context, without the permute/transpose copies: one task per (batch, head), each
//! with small strided gemms on views of the packed buffer.

#[allow(unused_imports)]
use super::*;

pub(super) struct AttentionOp {
    batch: usize,
    tokens: usize,
    heads: usize,
    /// The tokens `first_query..first_query + queries` of each sequence are those whose outputs
    /// are computed (every token but in the last layer at inference, where only the masked
    /// frames' outputs are read). Forward only when fewer than `tokens`.
    first_query: usize,
    /// See `first_query`.
    queries: usize,
    /// `[B, H, T, T]` dropout factors on the attention weights (0 or `1 / (1 - p)`), training only.
    dropout: Option<std::sync::Arc<Vec<f32>>>,
}

impl AttentionOp {
    fn check(&self, len: usize) -> Result<(usize, usize)> {
        let (b, t, h) = (self.batch, self.tokens, self.heads);
        if b * t == 0 || h == 0 || !len.is_multiple_of(b * t * 3 * h) {
            bail!("fused-attention: {len} values do not make [{b}*{t}, 3*{h}*dh]");
        }
        let dh = len / (b * t * 3 * h);
        if self.queries == 0 || self.first_query + self.queries > t {
            bail!(
                "fused-attention: queries {}..{} of {t} tokens",
                self.first_query,
                self.first_query + self.queries
            );
        }
        if self.queries < t && self.dropout.is_some() {
            bail!("fused-attention: dropout needs every token's output");
        }
        if let Some(mask) = &self.dropout {
            if mask.len() != b * h * t * t {
                bail!(
                    "fused-attention: dropout mask of {} values, expected {}",
                    mask.len(),
                    b * h * t * t
                );
            }
        }
        Ok((dh, h * dh))
    }

    /// Softmax of the scaled scores of (batch `bi`, head `hi`) into `probs` `[rows, T]` (the
    /// `rows` queries from `first_query` on).
    ///
    /// # Safety
    ///
    /// `qkv` must hold `[B*T, 3*d]` values, `probs` `rows * T`, and `first_query + rows <= T`.
    unsafe fn probs(&self, qkv: *const f32, bi: usize, hi: usize, dh: usize, probs: &mut [f32]) {
        head_probs(
            qkv,
            (self.tokens, self.heads, dh),
            self.first_query,
            (bi, hi),
            probs,
        );
    }

    fn mask(&self, bi: usize, hi: usize) -> Option<&[f32]> {
        let tt = self.tokens * self.tokens;
        let start = (bi * self.heads + hi) * tt;
        self.dropout.as_ref().map(|m| &m[start..start + tt])
    }
}

/// Softmax of the scaled scores of (batch `bi`, head `hi`) into `probs` `[rows, T]`: the `rows`
/// queries from `first_query` on against every key.
///
/// # Safety
///
/// `qkv` must hold `[B*T, 3*h*dh]` values with `bi < B`, `hi < h`, `probs` `rows * T` values, and
/// `first_query + rows <= T`.
unsafe fn head_probs(
    qkv: *const f32,
    (t, h, dh): (usize, usize, usize),
    first_query: usize,
    (bi, hi): (usize, usize),
    probs: &mut [f32],
) {
    let rows = probs.len() / t;
    let d = h * dh;
    let row0 = bi * t * 3 * d;
    let q = qkv.add(row0 + first_query * 3 * d + hi * dh);
    let k = qkv.add(row0 + d + hi * dh);
    let scale = 1.0 / (dh as f32).sqrt();
    gemm_raw(
        (rows, t, dh),
        probs.as_mut_ptr(),
        (t, 1),
        false,
        (q, 3 * d, 1),
        (k, 1, 3 * d),
        scale,
    );
    crate::simd::softmax_rows(probs, t);
}

/// One (batch `bi`, head `hi`) task of the attention's forward pass: the context of the `nq`
/// queries from `first_query` on, written to rows `bi*nq..(bi+1)*nq`, columns
/// `hi*dh..(hi+1)*dh` of the `[B*nq, h*dh]` output `out`; `probs` (`nq * T` values) is scratch,
/// `dropout` the `[T, T]` factors of this task, if any.
///
/// # Safety
///
/// As [`head_probs`]; `out` has room for `[B*nq, h*dh]` and no other thread writes this task's
/// block meanwhile.
#[allow(clippy::too_many_arguments)]
pub unsafe fn attention_head(
    qkv: *const f32,
    (t, h, dh): (usize, usize, usize),
    (first_query, nq): (usize, usize),
    (bi, hi): (usize, usize),
    probs: &mut [f32],
    dropout: Option<&[f32]>,
    out: *mut f32,
) {
    let d = h * dh;
    head_probs(qkv, (t, h, dh), first_query, (bi, hi), probs);
    if let Some(mask) = dropout {
        probs.iter_mut().zip(mask).for_each(|(p, m)| *p *= m);
    }
    let v = qkv.add(bi * t * 3 * d + 2 * d + hi * dh);
    let dst = out.add(bi * nq * d + hi * dh);
    gemm_raw(
        (nq, dh, t),
        dst,
        (d, 1),
        false,
        (probs.as_ptr(), t, 1),
        (v, 3 * d, 1),
        1.0,
    );
}

impl CustomOp1 for AttentionOp {
    fn name(&self) -> &'static str {
        "fused-attention"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let qkv = cpu_slice(storage, layout, self.name())?;
        let (dh, d) = self.check(qkv.len())?;
        let (b, t, h, nq) = (self.batch, self.tokens, self.heads, self.queries);
        // Written in full by the tasks (each its rows and head columns; `d = h * dh`), so neither
        // the output nor the per-task weights are zeroed first, and each thread reuses one buffer
        // of weights for all its tasks.
        let mut out: Vec<f32> = Vec::with_capacity(b * nq * d);
        let out_ptr = SharedMut(out.as_mut_ptr());
        let qkv_ptr = qkv.as_ptr() as usize;
        let task = |probs: &mut Vec<f32>, job: usize| {
            let (bi, hi) = (job / h, job % h);
            let qkv = qkv_ptr as *const f32;
            // Safety: `check` validated the sizes; task (bi, hi) writes only rows bi*Q..(bi+1)*Q,
            // columns hi*dh..(hi+1)*dh of `out`, which no other task touches; `probs` is written
            // in full by the scores' product before it is read.
            unsafe {
                attention_head(
                    qkv,
                    (t, h, dh),
                    (self.first_query, nq),
                    (bi, hi),
                    probs,
                    self.mask(bi, hi),
                    { out_ptr }.0,
                );
            }
        };
        let weights = || vec![0.0f32; nq * t];
        if b * h > 1 && parallel(b * nq * d * t) {
            (0..b * h).into_par_iter().for_each_init(weights, task);
        } else {
            let mut probs = weights();
            (0..b * h).for_each(|job| task(&mut probs, job));
        }
        // Safety: the tasks above wrote every element of `[B*Q, d]`.
        unsafe { out.set_len(b * nq * d) };
        Ok((CpuStorage::F32(out), Shape::from((b * nq, d))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let dqkv = with_values(arg, self.name(), |qkv| {
            with_values(grad, self.name(), |g| -> Result<Vec<f32>> {
                let (dh, d) = self.check(qkv.len())?;
                let (b, t, h) = (self.batch, self.tokens, self.heads);
                if self.queries != t || self.first_query != 0 {
                    bail!(
                        "fused-attention: no backward pass with {} of {t} queries",
                        self.queries
                    );
                }
                if g.len() != b * t * d {
                    bail!(
                        "fused-attention: gradient of {} values, expected {}",
                        g.len(),
                        b * t * d
                    );
                }
                let mut dqkv = vec![0.0f32; qkv.len()];
                let dst_ptr = SharedMut(dqkv.as_mut_ptr());
                let (qkv_ptr, g_ptr) = (qkv.as_ptr() as usize, g.as_ptr() as usize);
                let scale = 1.0 / (dh as f32).sqrt();
                let task = |job: usize| {
                    let (bi, hi) = (job / h, job % h);
                    let qkv = qkv_ptr as *const f32;
                    let g = g_ptr as *const f32;
                    let mut probs = vec![0.0f32; t * t];
                    let mut dprobs = vec![0.0f32; t * t];
                    // Safety: sizes checked above; task (bi, hi) writes only its own rows and
                    // head columns of the q, k and v blocks of `dqkv`.
                    unsafe {
                        self.probs(qkv, bi, hi, dh, &mut probs);
                        let row0 = bi * t * 3 * d;
                        let (q, k, v) = (
                            qkv.add(row0 + hi * dh),
                            qkv.add(row0 + d + hi * dh),
                            qkv.add(row0 + 2 * d + hi * dh),
                        );
                        let go = g.add(bi * t * d + hi * dh);
                        let dst = { dst_ptr }.0;
                        let (dq, dk, dv) = (
                            dst.add(row0 + hi * dh),
                            dst.add(row0 + d + hi * dh),
                            dst.add(row0 + 2 * d + hi * dh),
                        );
                        // Dropped-out weights `pd = p * mask`; d(pd) = dO · vᵀ; dv = pdᵀ · dO.
                        let mask = self.mask(bi, hi);
                        let dropped: Vec<f32> = match mask {
                            Some(m) => probs.iter().zip(m).map(|(p, m)| p * m).collect(),
                            None => probs.clone(),
                        };
                        gemm_raw(
                            (t, t, dh),
                            dprobs.as_mut_ptr(),
                            (t, 1),
                            false,
                            (go, d, 1),
                            (v, 1, 3 * d),
                            1.0,
                        );
                        gemm_raw(
                            (t, dh, t),
                            dv,
                            (3 * d, 1),
                            false,
                            (dropped.as_ptr(), 1, t),
                            (go, d, 1),
                            1.0,
                        );
                        if let Some(m) = mask {
                            dprobs.iter_mut().zip(m).for_each(|(x, m)| *x *= m);
                        }
                        // Through the softmax: ds = p * (dp - sum(p * dp)), in place.
                        crate::simd::softmax_backward_in_place(&probs, &mut dprobs, t);
                        // dq = scale · ds · k; dk = scale · dsᵀ · q.
                        gemm_raw(
                            (t, dh, t),
                            dq,
                            (3 * d, 1),
                            false,
                            (dprobs.as_ptr(), t, 1),
                            (k, 3 * d, 1),
                            scale,
                        );
                        gemm_raw(
                            (t, dh, t),
                            dk,
                            (3 * d, 1),
                            false,
                            (dprobs.as_ptr(), 1, t),
                            (q, 3 * d, 1),
                            scale,
                        );
                    }
                };
                if b * h > 1 && parallel(b * t * d * t) {
                    (0..b * h).into_par_iter().for_each(task);
                } else {
                    (0..b * h).for_each(task);
                }
                Ok(dqkv)
            })
        })???;
        Ok(Some(Tensor::from_vec(dqkv, arg.shape(), arg.device())?))
    }
}

/// Multi-head self-attention of `[B*T, 3*d]` packed queries, keys and values (the output of one
/// dense layer; per token: all query heads, then key heads, then value heads) into the `[B*T, d]`
/// context: `softmax(q·kᵀ/√dh) · v` per batch and head, with the attention weights multiplied by
/// `dropout` (`[B, H, T, T]` factors) when given. Differentiable in `qkv`. (The encoder calls
/// [`attention_queries`]; the tests call this.)
#[cfg(test)]
pub fn attention(
    qkv: &Tensor,
    batch: usize,
    tokens: usize,
    heads: usize,
    dropout: Option<Vec<f32>>,
) -> Result<Tensor> {
    attention_queries(qkv, batch, tokens, heads, 0..tokens, dropout)
}

/// [`attention`] for the tokens `queries` of each sequence only (all tokens still serve as keys
/// and values): `[B*queries.len(), d]`. With fewer than `tokens` queries, forward only
/// (inference).
pub fn attention_queries(
    qkv: &Tensor,
    batch: usize,
    tokens: usize,
    heads: usize,
    queries: std::ops::Range<usize>,
    dropout: Option<Vec<f32>>,
) -> Result<Tensor> {
    let (first_query, queries) = (queries.start, queries.len());
    if on_cpu_f32(&[qkv]) {
        return qkv.contiguous()?.apply_op1(AttentionOp {
            batch,
            tokens,
            heads,
            first_query,
            queries,
            dropout: dropout.map(std::sync::Arc::new),
        });
    }
    let (n, width) = qkv.dims2()?;
    let d = width / 3;
    let dh = d / heads;
    let qkv = qkv
        .reshape((batch, tokens, 3, heads, dh))?
        .permute((2, 0, 3, 1, 4))?
        .contiguous()?;
    let q = (qkv.get(0)? * (1.0 / (dh as f64).sqrt()))?;
    let probs = candle_nn::ops::softmax(&q.matmul(&qkv.get(1)?.t()?)?, D::Minus1)?;
    let probs = match dropout {
        Some(mask) => (probs.clone() * Tensor::from_vec(mask, probs.shape(), probs.device())?)?,
        None => probs,
    };
    let context = probs.matmul(&qkv.get(2)?)?.transpose(1, 2)?;
    if queries < tokens {
        let context = context
            .reshape((batch, tokens, d))?
            .narrow(1, first_query, queries)?;
        return context.contiguous()?.reshape((batch * queries, d));
    }
    context.reshape((n, d))
}
