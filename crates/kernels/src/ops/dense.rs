//! Dense layer: `x · wᵀ + b` as one gemm (the bias and ReLU added to each block of columns right
//! after it), and its backward as two gemms and a column sum.

#[allow(unused_imports)]
use super::*;

/// Matrix products smaller than this many multiply-adds run on the calling thread; larger ones
/// are split by blocks of output columns, one per thread (each block a serial gemm, so there is
/// one fork and one join per product, and no synchronisation inside it).
pub const GEMM_SPLIT_MIN: usize = 1 << 20;
/// Output columns per block are a multiple of this (the gemm microkernel's width).
pub(super) const GEMM_COLUMN_ALIGN: usize = 16;

/// candle's thread count (`RAYON_NUM_THREADS`, else the physical cores), read once: finding the
/// physical cores parses `/proc/cpuinfo`, which costs more than a small matrix product.
pub fn num_threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(candle_core::utils::get_num_threads)
}

/// Column blocks `[start, end)` of an `n`-wide product of `m * n * k` multiply-adds, for
/// `threads` threads.
pub(super) fn column_blocks(m: usize, n: usize, k: usize, threads: usize) -> Vec<(usize, usize)> {
    let blocks = if m * n * k >= GEMM_SPLIT_MIN {
        threads.min(n / GEMM_COLUMN_ALIGN).max(1)
    } else {
        1
    };
    let width = n
        .div_ceil(blocks)
        .next_multiple_of(GEMM_COLUMN_ALIGN)
        .min(n);
    (0..n)
        .step_by(width.max(1))
        .map(|start| (start, (start + width).min(n)))
        .collect()
}

/// A raw pointer that may cross threads: each task writes a disjoint block of the buffer.
#[derive(Clone, Copy)]
pub struct SharedMut(pub *mut f32);
// Safety: the tasks that receive it write disjoint blocks only.
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// A read-only raw pointer that may cross threads.
#[derive(Clone, Copy)]
pub(super) struct SharedConst(*const f32);
// Safety: only read, while the owner keeps the buffer alive (for the duration of the call).
unsafe impl Send for SharedConst {}
unsafe impl Sync for SharedConst {}

/// `dst[m, n] (+)= lhs[m, k] · rhs[k, n]` with explicit row and column strides.
#[allow(clippy::too_many_arguments)]
#[cfg(test)]
pub(super) fn gemm_f32(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
) {
    assert!(
        dst.len() >= strided_extent(dst_rs, dst_cs, m, n),
        "gemm: destination too small"
    );
    // Safety: `dst` holds every element the strides reach (asserted), is initialised, and is
    // borrowed mutably, so it aliases neither input.
    unsafe {
        gemm_blocks(
            (m, n, k),
            dst.as_mut_ptr(),
            (dst_rs, dst_cs),
            accumulate,
            (lhs, lhs_rs, lhs_cs),
            (rhs, rhs_rs, rhs_cs),
            |_, _| {},
        )
    }
}

/// `lhs[m, k] · rhs[k, n]` (strided inputs) as a fresh row-major `[m, n]`, written into
/// uninitialised memory (no accumulation: the product does not read its destination).
pub(super) fn product(
    (m, n, k): (usize, usize, usize),
    (lhs, lhs_rs, lhs_cs): (&[f32], usize, usize),
    (rhs, rhs_rs, rhs_cs): (&[f32], usize, usize),
) -> Vec<f32> {
    let mut out: Vec<f32> = Vec::with_capacity(m * n);
    // Safety: `out` has room for `[m, n]` row-major, which the product writes in full without
    // reading it; it aliases nothing.
    unsafe {
        gemm_blocks(
            (m, n, k),
            out.as_mut_ptr(),
            (n, 1),
            false,
            (lhs, lhs_rs, lhs_cs),
            (rhs, rhs_rs, rhs_cs),
            |_, _| {},
        );
        out.set_len(m * n);
    }
    out
}

/// Elements from the first to the last of a strided `[rows, cols]` matrix.
pub(super) fn strided_extent(rs: usize, cs: usize, rows: usize, cols: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * rs + (cols - 1) * cs + 1
    }
}

/// [`gemm_f32`] into a raw destination, split by blocks of output columns (one per thread when
/// large), with `after(start, end)` run on the thread that computed columns `start..end`, right
/// after them.
///
/// # Safety
///
/// `dst` must be valid for writes (and, when accumulating, reads) of every element the strides
/// reach, must not overlap the inputs, and `after` may touch only the columns it is given.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_blocks(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    (lhs, lhs_rs, lhs_cs): (&[f32], usize, usize),
    (rhs, rhs_rs, rhs_cs): (&[f32], usize, usize),
    after: impl Fn(usize, usize) + Sync,
) {
    assert!(
        lhs.len() >= strided_extent(lhs_rs, lhs_cs, m, k),
        "gemm: left matrix too small"
    );
    assert!(
        rhs.len() >= strided_extent(rhs_rs, rhs_cs, k, n),
        "gemm: right matrix too small"
    );
    let threads = if may_parallelise() { num_threads() } else { 1 };
    let blocks = column_blocks(m, n, k, threads);
    let (dst_ptr, lhs_ptr, rhs_ptr) = (
        SharedMut(dst),
        SharedConst(lhs.as_ptr()),
        SharedConst(rhs.as_ptr()),
    );
    // Safety: the asserts above and the caller keep every index the strides reach inside the
    // allocations; the blocks write disjoint columns.
    let block = |&(start, end): &(usize, usize)| {
        unsafe {
            gemm_raw(
                (m, end - start, k),
                { dst_ptr }.0.add(start * dst_cs),
                (dst_rs, dst_cs),
                accumulate,
                ({ lhs_ptr }.0, lhs_rs, lhs_cs),
                ({ rhs_ptr }.0.add(start * rhs_cs), rhs_rs, rhs_cs),
                1.0,
            )
        };
        after(start, end);
    };
    if blocks.len() > 1 {
        blocks.par_iter().for_each(block);
    } else {
        blocks.iter().for_each(block);
    }
}

/// `x[rows, k] · w + bias`, through a ReLU when `relu`, as a fresh row-major `[rows, out]`.
///
/// The product is written into uninitialised memory (gemm does not read the destination when it
/// does not accumulate), and the thread that computed a block of columns then adds the bias (and
/// applies the ReLU) to it while it is still in its cache. Pre-filling the output with the bias
/// cost a pass over the whole output, and the ReLU another. (Rounding differs from the pre-filled
/// version where gemm splits `k` into several passes: the bias now comes last.)
pub(super) fn dense_forward(
    (rows, out, k): (usize, usize, usize),
    x: &[f32],
    (w, w_rs, w_cs): (&[f32], usize, usize),
    bias: &[f32],
    relu: bool,
) -> Vec<f32> {
    assert!(x.len() >= rows * k && bias.len() == out, "dense: sizes");
    let mut y: Vec<f32> = Vec::with_capacity(rows * out);
    let y_ptr = SharedMut(y.as_mut_ptr());
    let epilogue = |start: usize, end: usize| {
        for r in 0..rows {
            // Safety: row `r`, columns `start..end` were just written by this thread's block,
            // and no other block touches them.
            let row = unsafe {
                std::slice::from_raw_parts_mut({ y_ptr }.0.add(r * out + start), end - start)
            };
            crate::simd::add_bias_row(row, &bias[start..end], relu);
        }
    };
    // Safety: `y` has room for `[rows, out]` row-major, which gemm writes in full (it does not
    // read it: no accumulation); it aliases nothing; the epilogue touches only its block.
    unsafe {
        gemm_blocks(
            (rows, out, k),
            y.as_mut_ptr(),
            (out, 1),
            false,
            (x, k, 1),
            (w, w_rs, w_cs),
            epilogue,
        );
        y.set_len(rows * out);
    }
    y
}

/// With bf16 precision, products with every side at least this long and at least
/// [`BF16_MIN_WORK`] multiply-adds run on AMX; smaller ones stay in fp32 (packing would cost more
/// than it saves).
pub(super) const BF16_MIN_SIDE: usize = 16;
/// See [`BF16_MIN_SIDE`].
pub(super) const BF16_MIN_WORK: usize = 1 << 16;

/// `dst = (accumulate ? dst : 0) + beta · lhs · rhs` on raw strided matrices (in bf16 on AMX when
/// the process's precision is bf16 and the product is large enough).
///
/// # Safety
///
/// Every element the sizes and strides reach must lie inside live allocations, and `dst` must not
/// overlap `lhs`, `rhs`, or anything another thread writes meanwhile.
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gemm_raw(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    (lhs, lhs_rs, lhs_cs): (*const f32, usize, usize),
    (rhs, rhs_rs, rhs_cs): (*const f32, usize, usize),
    beta: f32,
) {
    if m.min(n) >= BF16_MIN_SIDE
        && k >= BF16_MIN_SIDE
        && m * n * k >= BF16_MIN_WORK
        && crate::precision() == crate::Precision::Bf16
    {
        return super::amx::gemm_bf16(
            (m, n, k),
            dst,
            (dst_rs, dst_cs),
            accumulate,
            (lhs, lhs_rs, lhs_cs),
            (rhs, rhs_rs, rhs_cs),
            beta,
        );
    }
    gemm::gemm(
        m,
        n,
        k,
        dst,
        dst_cs as isize,
        dst_rs as isize,
        accumulate,
        lhs,
        lhs_cs as isize,
        lhs_rs as isize,
        rhs,
        rhs_cs as isize,
        rhs_rs as isize,
        1.0f32,
        beta,
        false,
        false,
        false,
        gemm::Parallelism::None,
    );
}

pub(super) struct LinearOp {
    relu: bool,
    /// The weight comes as `[in, out]` (pre-transposed for inference: gemm then reads it in
    /// place instead of packing it on every call, which dominates at batch 1). Forward only.
    transposed: bool,
}

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        if self.relu {
            "fused-linear-relu"
        } else {
            "fused-linear"
        }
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
        let w = cpu_slice(s2, l2, self.name())?;
        let bias = cpu_slice(s3, l3, self.name())?;
        let k = last_dim(l1.shape(), self.name())?;
        let (out, w_in) = if self.transposed {
            let (w_in, out) = l2.shape().dims2()?;
            (out, w_in)
        } else {
            l2.shape().dims2()?
        };
        if w_in != k || bias.len() != out {
            bail!(
                "{}: input width {k}, weight {:?}, bias {}",
                self.name(),
                l2.shape(),
                bias.len()
            );
        }
        let rows = x.len() / k;
        let (w_rs, w_cs) = if self.transposed { (out, 1) } else { (1, k) };
        let y = dense_forward((rows, out, k), x, (w, w_rs, w_cs), bias, self.relu);
        let mut dims = l1.shape().dims().to_vec();
        *dims.last_mut().unwrap_or(&mut 0) = out;
        Ok((CpuStorage::F32(y), Shape::from(dims)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        if self.transposed {
            bail!(
                "{}: pre-transposed weights are for inference only",
                self.name()
            );
        }
        let (out, k) = weight.dims2()?;
        // Through the ReLU: the gradient where the output is positive (one pass).
        let gated;
        let grad = if self.relu {
            let values = with_values(res, self.name(), |y| {
                with_values(grad, self.name(), |g| {
                    map_rows2(y, g, out, crate::simd::relu_gate)
                })
            })??;
            gated = Tensor::from_vec(values, res.shape(), res.device())?;
            &gated
        } else {
            grad
        };
        let (dx, dw, db) = with_values(x, self.name(), |x| {
            with_values(weight, self.name(), |w| {
                with_values(grad, self.name(), |g| {
                    let rows = x.len() / k;
                    // dx[rows, k] = g[rows, out] · w[out, k]
                    let dx = product((rows, k, out), (g, out, 1), (w, k, 1));
                    // dw[out, k] = gᵀ[out, rows] · x[rows, k]
                    let dw = product((out, k, rows), (g, 1, out), (x, k, 1));
                    (dx, dw, column_sums(g, out))
                })
            })
        })???;
        let device = x.device();
        Ok((
            Some(Tensor::from_vec(dx, x.shape(), device)?),
            Some(Tensor::from_vec(dw, weight.shape(), device)?),
            Some(Tensor::from_vec(db, bias.shape(), device)?),
        ))
    }
}

/// A dense layer `xs · weightᵀ + bias` over the last dimension (weight `[out, in]`, as PyTorch
/// stores it), then ReLU with `relu`; differentiable in all three.
pub fn linear(xs: &Tensor, weight: &Tensor, bias: &Tensor, relu: bool) -> Result<Tensor> {
    if on_cpu_f32(&[xs, weight, bias]) {
        xs.contiguous()?.apply_op3(
            &weight.contiguous()?,
            bias,
            LinearOp {
                relu,
                transposed: false,
            },
        )
    } else {
        let (dims, k) = (xs.dims().to_vec(), weight.dim(1)?);
        let flat = xs.reshape(((), k))?.matmul(&weight.t()?)?;
        let mut out_dims = dims;
        *out_dims.last_mut().unwrap_or(&mut 0) = weight.dim(0)?;
        add_bias(&flat.reshape(out_dims)?, bias, relu)
    }
}

/// [`linear`] for inference with the weight given transposed, `[in, out]` contiguous (no
/// backward pass).
pub fn linear_transposed(
    xs: &Tensor,
    weight_t: &Tensor,
    bias: &Tensor,
    relu: bool,
) -> Result<Tensor> {
    if on_cpu_f32(&[xs, weight_t, bias]) {
        xs.contiguous()?.apply_op3_no_bwd(
            &weight_t.contiguous()?,
            bias,
            &LinearOp {
                relu,
                transposed: true,
            },
        )
    } else {
        linear(xs, &weight_t.t()?, bias, relu)
    }
}
