//! Layer norm over the last dimension, optionally of the sum of two inputs (a residual add fused
//! in: the sum is recomputed in the backward pass instead of stored).

#[allow(unused_imports)]
use super::*;

/// Layer norm of the `d`-wide rows of `x` (+ `residual`), by blocks of rows over the threads.
pub(super) fn layer_norm_forward(
    x: &[f32],
    residual: Option<&[f32]>,
    weight: &[f32],
    bias: &[f32],
    eps: f32,
) -> Vec<f32> {
    let d = weight.len();
    let mut out = vec![0.0f32; x.len()];
    let chunk = CHUNK_ROWS * d;
    let block = |index: usize, out: &mut [f32]| {
        let range = index * chunk..index * chunk + out.len();
        let residual = residual.map(|r| &r[range.clone()]);
        crate::simd::layer_norm_rows(&x[range], residual, weight, bias, eps, out);
    };
    if parallel(x.len()) {
        out.par_chunks_mut(chunk)
            .enumerate()
            .for_each(|(i, out)| block(i, out));
    } else {
        block(0, &mut out);
    }
    out
}

/// Gradients of [`layer_norm_forward`]: `(dx, dweight, dbias)`; `dx` is also the residual's.
pub(super) fn layer_norm_backward(
    x: &[f32],
    residual: Option<&[f32]>,
    g: &[f32],
    weight: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let d = weight.len();
    let mut dx = vec![0.0f32; x.len()];
    let chunk = CHUNK_ROWS * d;
    let block = |index: usize, dx: &mut [f32]| {
        let range = index * chunk..index * chunk + dx.len();
        let residual = residual.map(|r| &r[range.clone()]);
        let (mut dw, mut db) = (vec![0.0f32; d], vec![0.0f32; d]);
        crate::simd::layer_norm_backward_rows(
            &x[range.clone()],
            residual,
            &g[range],
            weight,
            eps,
            dx,
            &mut dw,
            &mut db,
        );
        (dw, db)
    };
    let add = |(mut a, mut b): (Vec<f32>, Vec<f32>), (c, e): (Vec<f32>, Vec<f32>)| {
        a.iter_mut().zip(&c).for_each(|(p, q)| *p += q);
        b.iter_mut().zip(&e).for_each(|(p, q)| *p += q);
        (a, b)
    };
    let (dw, db) = if parallel(x.len()) {
        dx.par_chunks_mut(chunk)
            .enumerate()
            .map(|(i, dx)| block(i, dx))
            .reduce(|| (vec![0.0; d], vec![0.0; d]), add)
    } else {
        block(0, &mut dx)
    };
    (dx, dw, db)
}

/// `layer_norm(x + residual)` with the weight and bias stacked as `[2, d]`.
pub(super) struct AddLayerNormOp {
    eps: f32,
}

impl CustomOp3 for AddLayerNormOp {
    fn name(&self) -> &'static str {
        "fused-add-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = cpu_slice(s1, l1, self.name())?;
        let residual = cpu_slice(s2, l2, self.name())?;
        let packed = cpu_slice(s3, l3, self.name())?;
        let d = last_dim(l1.shape(), self.name())?;
        if l1.shape() != l2.shape() || packed.len() != 2 * d {
            bail!(
                "{}: inputs {:?} and {:?}, weight and bias {:?} (expected [2, {d}])",
                self.name(),
                l1.shape(),
                l2.shape(),
                l3.shape()
            );
        }
        let out = layer_norm_forward(x, Some(residual), &packed[..d], &packed[d..], self.eps);
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        residual: &Tensor,
        packed: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let values = packed.flatten_all()?.to_vec1::<f32>()?;
        let d = values.len() / 2;
        let (dx, mut dw, db) = with_values(x, self.name(), |x| {
            with_values(residual, self.name(), |r| {
                with_values(grad, self.name(), |g| {
                    layer_norm_backward(x, Some(r), g, &values[..d], self.eps)
                })
            })
        })???;
        dw.extend_from_slice(&db);
        let device = x.device();
        let dx = Tensor::from_vec(dx, x.shape(), device)?;
        Ok((
            Some(dx.clone()),
            Some(dx),
            Some(Tensor::from_vec(dw, packed.shape(), device)?),
        ))
    }
}

/// `layer_norm(xs + residual)` in one pass (the sum is never stored), differentiable in all four.
pub fn add_layer_norm(
    xs: &Tensor,
    residual: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f32,
) -> Result<Tensor> {
    if on_cpu_f32(&[xs, residual, weight, bias]) {
        let packed = Tensor::stack(&[weight, bias], 0)?;
        xs.contiguous()?
            .apply_op3(&residual.contiguous()?, &packed, AddLayerNormOp { eps })
    } else {
        candle_nn::ops::layer_norm_slow(&(xs + residual)?, weight, bias, eps)
    }
}
