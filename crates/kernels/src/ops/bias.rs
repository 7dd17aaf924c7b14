//! Bias add over the last dimension, optionally followed by ReLU.

#[allow(unused_imports)]
use super::*;

pub(super) struct BiasOp {
    relu: bool,
}

impl CustomOp2 for BiasOp {
    fn name(&self) -> &'static str {
        if self.relu {
            "fused-bias-relu"
        } else {
            "fused-bias"
        }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = cpu_slice(s1, l1, self.name())?;
        let bias = cpu_slice(s2, l2, self.name())?;
        let d = last_dim(l1.shape(), self.name())?;
        if bias.len() != d {
            bail!(
                "{}: bias must have {d} values, has {}",
                self.name(),
                bias.len()
            );
        }
        let relu = self.relu;
        let mut out = vec![0.0f32; x.len()];
        map_rows(x, &mut out, d, |inp, outp| {
            for (row, y) in inp.chunks_exact(d).zip(outp.chunks_exact_mut(d)) {
                for i in 0..d {
                    let v = row[i] + bias[i];
                    y[i] = if relu { v.max(0.0) } else { v };
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let d = bias.elem_count();
        let dx = if self.relu {
            let values = with_values(res, self.name(), |y| {
                with_values(grad, self.name(), |g| {
                    map_rows2(y, g, d, crate::simd::relu_gate)
                })
            })??;
            Tensor::from_vec(values, res.shape(), res.device())?
        } else {
            grad.clone()
        };
        let db = with_values(&dx, self.name(), |g| column_sums(g, d))?;
        Ok((
            Some(dx),
            Some(Tensor::from_vec(db, bias.shape(), bias.device())?),
        ))
    }
}

/// `xs + bias` over the last dimension (then ReLU with `relu`), differentiable in both.
pub fn add_bias(xs: &Tensor, bias: &Tensor, relu: bool) -> Result<Tensor> {
    if on_cpu_f32(&[xs, bias]) {
        xs.contiguous()?.apply_op2(bias, BiasOp { relu })
    } else {
        let ys = xs.broadcast_add(bias)?;
        if relu {
            ys.relu()
        } else {
            Ok(ys)
        }
    }
}
