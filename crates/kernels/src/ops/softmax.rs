//! Softmax over the last dimension as a differentiable op: the harness that tests the row
//! kernels the attention op uses (`simd::softmax_rows` and its backward) against candle's softmax.

#[allow(unused_imports)]
use super::*;

pub(super) struct SoftmaxOp;

impl CustomOp1 for SoftmaxOp {
    fn name(&self) -> &'static str {
        "fused-softmax"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = cpu_slice(storage, layout, self.name())?;
        let d = last_dim(layout.shape(), self.name())?;
        let mut out = vec![0.0f32; x.len()];
        map_rows(x, &mut out, d, |inp, outp| {
            outp.copy_from_slice(inp);
            crate::simd::softmax_rows(outp, d);
        });
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let d = last_dim(res.shape(), self.name())?;
        let dx = with_values(res, self.name(), |y| {
            with_values(grad, self.name(), |g| {
                map_rows2(y, g, d, |y, g, dx| {
                    crate::simd::softmax_backward_rows(y, g, dx, d)
                })
            })
        })??;
        Ok(Some(Tensor::from_vec(dx, res.shape(), res.device())?))
    }
}

/// Softmax over the last dimension, differentiable.
pub fn softmax_last_dim(xs: &Tensor) -> Result<Tensor> {
    if on_cpu_f32(&[xs]) {
        xs.contiguous()?.apply_op1(SoftmaxOp)
    } else {
        candle_nn::ops::softmax(xs, D::Minus1)
    }
}
