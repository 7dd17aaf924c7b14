//! Fused CPU kernels with backward passes for the encoder's hot spots: the dense layer, layer norm
//! of a residual sum, softmax over the last dimension, attention, and a bias add (optionally
//! followed by ReLU).
//!
//! candle builds these from many small tensor operations when it must differentiate them (layer
//! norm is about ten, each allocating its output and, in the backward pass, a zeroed gradient), and
//! its fused `layer_norm` / `softmax_last_dim` kernels have no backward pass. Each op here is one
//! pass over rows forward and one backward, spread over rayon's threads for large inputs. On other
//! devices (the `cuda` feature) and other dtypes the wrappers fall back to candle's composite ops,
//! so results agree everywhere up to rounding (the tests compare both paths, values and gradients).

use candle_core::{
    bail, CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Storage,
    Tensor, D,
};
use rayon::prelude::*;

/// Rows per parallel task; below `PARALLEL_MIN` values a kernel runs on the calling thread.
const CHUNK_ROWS: usize = 32;
const PARALLEL_MIN: usize = 1 << 17;

thread_local! {
    /// Set on threads that already run one shard of a data-parallel batch: kernels stay serial.
    static SERIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with every kernel on this thread serial (for one shard of a batch split over threads).
pub(crate) fn serially<R>(f: impl FnOnce() -> R) -> R {
    // Shards run here on rayon's threads: make sure they flush subnormals even where the pool
    // was built without `configure_process`'s start handler (tests, libraries).
    crate::flush_denormals();
    let before = SERIAL.with(|s| s.replace(true));
    let out = f();
    SERIAL.with(|s| s.set(before));
    out
}

/// `(start, len)` shards of a batch of `batch` sequences, one per thread (a single shard when
/// the batch, the device or the thread count does not allow more).
pub(crate) fn batch_shards(batch: usize, device: &candle_core::Device) -> Vec<(usize, usize)> {
    let shards = if device.is_cpu() && may_parallelise() {
        num_threads().min(batch).max(1)
    } else {
        1
    };
    (0..shards)
        .map(|i| {
            let start = batch * i / shards;
            (start, batch * (i + 1) / shards - start)
        })
        .collect()
}

/// Runs `f` on one of rayon's worker threads (at once when already on one).
///
/// A parallel kernel called from a thread outside the pool queues its tasks and puts the caller
/// to sleep until they finish: one sleep and wake-up per kernel, which at batch 1 costs as much
/// as the small products themselves. From a worker, a kernel runs one part itself while the
/// other workers, still awake from the previous kernel, steal the rest.
pub(crate) fn on_worker<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() || !may_parallelise() || num_threads() < 2 {
        f()
    } else {
        rayon::join(f, || ()).0
    }
}

/// Whether kernels on this thread may spread work over rayon's threads.
pub(crate) fn may_parallelise() -> bool {
    !SERIAL.with(|s| s.get())
}

/// Whether a kernel over `len` values should spread over threads.
fn parallel(len: usize) -> bool {
    len >= PARALLEL_MIN && may_parallelise()
}

fn cpu_slice<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        bail!("{op}: only f32 is supported")
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("{op}: the input must be contiguous"),
    }
}

/// Runs `f` on the contiguous f32 values of a CPU tensor.
fn with_values<R>(tensor: &Tensor, op: &str, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let tensor = tensor.contiguous()?;
    let (storage, layout) = tensor.storage_and_layout();
    match &*storage {
        Storage::Cpu(cpu) => Ok(f(cpu_slice(cpu, layout, op)?)),
        _ => bail!("{op}: the fused kernel runs on the CPU only"),
    }
}

fn on_cpu_f32(tensors: &[&Tensor]) -> bool {
    tensors
        .iter()
        .all(|t| t.device().is_cpu() && t.dtype() == DType::F32)
}

/// Applies `row_fn(input_rows, output_rows)` to chunks of `width`-wide rows, in parallel when large.
fn map_rows(
    input: &[f32],
    output: &mut [f32],
    width: usize,
    row_fn: impl Fn(&[f32], &mut [f32]) + Sync,
) {
    let chunk = CHUNK_ROWS * width;
    if parallel(input.len()) {
        output
            .par_chunks_mut(chunk)
            .zip(input.par_chunks(chunk))
            .for_each(|(out, inp)| row_fn(inp, out));
    } else {
        row_fn(input, output);
    }
}

/// `row_fn(a_rows, b_rows, out_rows)` over aligned chunks of `width`-wide rows of two inputs and a
/// fresh output, in parallel when large.
fn map_rows2(
    a: &[f32],
    b: &[f32],
    width: usize,
    row_fn: impl Fn(&[f32], &[f32], &mut [f32]) + Sync,
) -> Vec<f32> {
    let mut out = vec![0.0f32; a.len()];
    let chunk = CHUNK_ROWS * width;
    if parallel(a.len()) {
        out.par_chunks_mut(chunk)
            .zip(a.par_chunks(chunk).zip(b.par_chunks(chunk)))
            .for_each(|(out, (a, b))| row_fn(a, b, out));
    } else {
        row_fn(a, b, &mut out);
    }
    out
}

/// Column sums of `[rows, width]` values, computed by chunks (in parallel when large).
fn column_sums(values: &[f32], width: usize) -> Vec<f32> {
    let chunk_sum = |chunk: &[f32]| {
        let mut sums = vec![0.0f32; width];
        for row in chunk.chunks_exact(width) {
            for (s, v) in sums.iter_mut().zip(row) {
                *s += v;
            }
        }
        sums
    };
    let add = |mut a: Vec<f32>, b: Vec<f32>| {
        for (x, y) in a.iter_mut().zip(&b) {
            *x += y;
        }
        a
    };
    if parallel(values.len()) {
        values
            .par_chunks(CHUNK_ROWS * width)
            .map(chunk_sum)
            .reduce(|| vec![0.0; width], add)
    } else {
        chunk_sum(values)
    }
}

fn last_dim(shape: &Shape, op: &str) -> Result<usize> {
    match shape.dims().last() {
        Some(&d) if d > 0 => Ok(d),
        _ => bail!("{op}: needs a non-empty last dimension, got {shape:?}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Layer norm over the last dimension, optionally of the sum of two inputs (a residual add fused
// in: the sum is recomputed in the backward pass instead of stored).

/// Layer norm of the `d`-wide rows of `x` (+ `residual`), by blocks of rows over the threads.
fn layer_norm_forward(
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
fn layer_norm_backward(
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
struct AddLayerNormOp {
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

// ---------------------------------------------------------------------------------------------
// Softmax over the last dimension.

struct SoftmaxOp;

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

// ---------------------------------------------------------------------------------------------
// Bias add over the last dimension, optionally followed by ReLU.

struct BiasOp {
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
                    map_rows2(y, g, d, |y, g, dx| {
                        for ((o, yi), gi) in dx.iter_mut().zip(y).zip(g) {
                            *o = if *yi > 0.0 { *gi } else { 0.0 };
                        }
                    })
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

// ---------------------------------------------------------------------------------------------
// Dense layer: `x · wᵀ + b` as one gemm (the bias and ReLU added to each block of columns right
// after it), and its backward as two gemms and a column sum.

/// Matrix products smaller than this many multiply-adds run on the calling thread; larger ones
/// are split by blocks of output columns, one per thread (each block a serial gemm, so there is
/// one fork and one join per product, and no synchronisation inside it).
pub(crate) const GEMM_SPLIT_MIN: usize = 1 << 20;
/// Output columns per block are a multiple of this (the gemm microkernel's width).
const GEMM_COLUMN_ALIGN: usize = 16;

/// candle's thread count (`RAYON_NUM_THREADS`, else the physical cores), read once: finding the
/// physical cores parses `/proc/cpuinfo`, which costs more than a small matrix product.
pub(crate) fn num_threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(candle_core::utils::get_num_threads)
}

/// Column blocks `[start, end)` of an `n`-wide product of `m * n * k` multiply-adds, for
/// `threads` threads.
fn column_blocks(m: usize, n: usize, k: usize, threads: usize) -> Vec<(usize, usize)> {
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
pub(crate) struct SharedMut(pub(crate) *mut f32);
// Safety: the tasks that receive it write disjoint blocks only.
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// A read-only raw pointer that may cross threads.
#[derive(Clone, Copy)]
struct SharedConst(*const f32);
// Safety: only read, while the owner keeps the buffer alive (for the duration of the call).
unsafe impl Send for SharedConst {}
unsafe impl Sync for SharedConst {}

/// `dst[m, n] (+)= lhs[m, k] · rhs[k, n]` with explicit row and column strides.
#[allow(clippy::too_many_arguments)]
fn gemm_f32(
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

/// Elements from the first to the last of a strided `[rows, cols]` matrix.
fn strided_extent(rs: usize, cs: usize, rows: usize, cols: usize) -> usize {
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
fn dense_forward(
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

/// `dst = (accumulate ? dst : 0) + beta · lhs · rhs` on raw strided matrices.
///
/// # Safety
///
/// Every element the sizes and strides reach must lie inside live allocations, and `dst` must not
/// overlap `lhs`, `rhs`, or anything another thread writes meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_raw(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    (lhs, lhs_rs, lhs_cs): (*const f32, usize, usize),
    (rhs, rhs_rs, rhs_cs): (*const f32, usize, usize),
    beta: f32,
) {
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

struct LinearOp {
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
                    map_rows2(y, g, out, |y, g, dx| {
                        for ((o, yi), gi) in dx.iter_mut().zip(y).zip(g) {
                            *o = if *yi > 0.0 { *gi } else { 0.0 };
                        }
                    })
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
                    let mut dx = vec![0.0f32; rows * k];
                    gemm_f32(
                        (rows, k, out),
                        &mut dx,
                        (k, 1),
                        false,
                        g,
                        (out, 1),
                        w,
                        (k, 1),
                    );
                    // dw[out, k] = gᵀ[out, rows] · x[rows, k]
                    let mut dw = vec![0.0f32; out * k];
                    gemm_f32(
                        (out, k, rows),
                        &mut dw,
                        (k, 1),
                        false,
                        g,
                        (1, out),
                        x,
                        (k, 1),
                    );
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

// ---------------------------------------------------------------------------------------------
// Multi-head self-attention on the packed `[B*T, 3*d]` output of the query/key/value layer
// (columns: q heads, then k heads, then v heads, each head `dh` wide), straight into the
// `[B*T, d]` context, without the permute/transpose copies: one task per (batch, head), each
// with small strided gemms on views of the packed buffer.

struct AttentionOp {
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
        let t = self.tokens;
        let rows = probs.len() / t;
        let d = self.heads * dh;
        let row0 = bi * t * 3 * d;
        let q = qkv.add(row0 + self.first_query * 3 * d + hi * dh);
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

    fn mask(&self, bi: usize, hi: usize) -> Option<&[f32]> {
        let tt = self.tokens * self.tokens;
        let start = (bi * self.heads + hi) * tt;
        self.dropout.as_ref().map(|m| &m[start..start + tt])
    }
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
                self.probs(qkv, bi, hi, dh, probs);
                if let Some(mask) = self.mask(bi, hi) {
                    probs.iter_mut().zip(mask).for_each(|(p, m)| *p *= m);
                }
                let v = qkv.add(bi * t * 3 * d + 2 * d + hi * dh);
                let dst = { out_ptr }.0.add(bi * nq * d + hi * dh);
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
/// `dropout` (`[B, H, T, T]` factors) when given. Differentiable in `qkv`.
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// Values in a fixed pseudo-random pattern (no generator needed).
    fn values(n: usize, scale: f32, phase: f32) -> Vec<f32> {
        (0..n)
            .map(|i| scale * ((i as f32 * 0.37 + phase).sin() + 0.3 * (i as f32 * 1.91).cos()))
            .collect()
    }

    /// The largest absolute difference of two tensors of the same shape.
    pub(crate) fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// Compares the fused op with candle's composite one: values, and gradients of a weighted sum
    /// (weights that are not all equal, so that every gradient term matters). Sizes on both sides
    /// of the parallel threshold.
    fn compare<F, G>(dims: (usize, usize), params: &[usize], fused: F, reference: G)
    where
        F: Fn(&Tensor, &[Tensor]) -> Result<Tensor>,
        G: Fn(&Tensor, &[Tensor]) -> Result<Tensor>,
    {
        let dev = Device::Cpu;
        let (rows, d) = dims;
        let x = Var::from_vec(values(rows * d, 2.0, 0.1), (rows, d), &dev).unwrap();
        let ps: Vec<Var> = params
            .iter()
            .enumerate()
            .map(|(k, &n)| Var::from_vec(values(n, 0.8, 1.0 + k as f32), n, &dev).unwrap())
            .collect();
        let pt: Vec<Tensor> = ps.iter().map(|p| p.as_tensor().clone()).collect();
        let a = fused(x.as_tensor(), &pt).unwrap();
        let w = Tensor::from_vec(values(a.elem_count(), 1.0, 2.5), a.shape(), &dev).unwrap();
        let b = reference(x.as_tensor(), &pt).unwrap();
        assert!(
            max_diff(&a, &b) < 1e-4,
            "forward differs by {}",
            max_diff(&a, &b)
        );
        let ga = (a * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gb = (b * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for var in std::iter::once(&x).chain(&ps) {
            let (da, db) = (
                ga.get(var.as_tensor()).unwrap(),
                gb.get(var.as_tensor()).unwrap(),
            );
            let scale = db.abs().unwrap().flatten_all().unwrap().max(0).unwrap();
            let scale = scale.to_scalar::<f32>().unwrap().max(1.0);
            assert!(
                max_diff(da, db) < 1e-4 * scale,
                "gradient of a {:?} input differs by {} (scale {scale})",
                var.dims(),
                max_diff(da, db)
            );
        }
    }

    #[test]
    fn add_layer_norm_matches_candle_forward_and_backward() {
        for (rows, d) in [(5, 8), (300, 256)] {
            compare(
                (rows, d),
                &[d, d, rows * d],
                |x, p| add_layer_norm(x, &p[2].reshape((rows, d))?, &p[0], &p[1], 1e-5),
                |x, p| {
                    let sum = (x + p[2].reshape((rows, d))?)?;
                    candle_nn::ops::layer_norm_slow(&sum, &p[0], &p[1], 1e-5)
                },
            );
        }
    }

    #[test]
    fn column_blocks_cover_the_columns_in_aligned_disjoint_blocks() {
        for (m, n, k, threads) in [
            (41, 768, 256, 2),
            (7, 50, 3000, 3),
            (4, 10, 4, 2),
            (40, 1024, 256, 1),
        ] {
            let blocks = column_blocks(m, n, k, threads);
            let big = m * n * k >= GEMM_SPLIT_MIN;
            assert_eq!(
                blocks.len() > 1,
                big && threads > 1 && n >= 2 * GEMM_COLUMN_ALIGN
            );
            assert!(blocks.len() <= threads);
            assert_eq!(blocks[0].0, 0);
            assert_eq!(blocks.last().unwrap().1, n);
            for pair in blocks.windows(2) {
                assert_eq!(pair[0].1, pair[1].0);
                assert_eq!(pair[0].1 % GEMM_COLUMN_ALIGN, 0);
            }
        }
    }

    #[test]
    fn a_product_split_into_column_blocks_equals_the_definition() {
        let (m, n, k) = (37, 200, 300);
        assert!(m * n * k >= GEMM_SPLIT_MIN);
        let lhs = values(m * k, 1.0, 0.3);
        // The right matrix stored transposed (`[n, k]`), as the dense layers' weights are.
        let rhs = values(n * k, 1.0, 1.7);
        let mut dst = values(m * n, 1.0, 2.9);
        let before = dst.clone();
        gemm_f32(
            (m, n, k),
            &mut dst,
            (n, 1),
            true,
            &lhs,
            (k, 1),
            &rhs,
            (1, k),
        );
        for i in 0..m {
            for j in 0..n {
                let expect: f64 = before[i * n + j] as f64
                    + (0..k)
                        .map(|l| lhs[i * k + l] as f64 * rhs[j * k + l] as f64)
                        .sum::<f64>();
                let got = dst[i * n + j] as f64;
                assert!((got - expect).abs() < 1e-3, "({i}, {j}): {got} vs {expect}");
            }
        }
    }

    #[test]
    fn softmax_matches_candle_forward_and_backward() {
        for dims in [(3, 7), (2000, 41)] {
            compare(
                dims,
                &[],
                |x, _| softmax_last_dim(x),
                |x, _| candle_nn::ops::softmax(x, D::Minus1),
            );
        }
    }

    #[test]
    fn bias_and_bias_relu_match_candle_forward_and_backward() {
        for dims in [(4, 6), (200, 1024)] {
            for relu in [false, true] {
                compare(
                    dims,
                    &[dims.1],
                    |x, p| add_bias(x, &p[0], relu),
                    |x, p| {
                        let y = x.broadcast_add(&p[0])?;
                        if relu {
                            y.relu()
                        } else {
                            Ok(y)
                        }
                    },
                );
            }
        }
    }

    #[test]
    fn linear_matches_candle_forward_and_backward() {
        // Sizes below and above the threaded-gemm threshold.
        for (rows, k, out) in [(5, 7, 3), (300, 256, 128)] {
            for relu in [false, true] {
                compare(
                    (rows, k),
                    &[out * k, out],
                    |x, p| linear(x, &p[0].reshape((out, k))?, &p[1], relu),
                    |x, p| {
                        let y = x
                            .matmul(&p[0].reshape((out, k))?.t()?)?
                            .broadcast_add(&p[1])?;
                        if relu {
                            y.relu()
                        } else {
                            Ok(y)
                        }
                    },
                );
            }
        }
    }

    /// The composite attention of candle ops, as the encoder computed it before the fused op.
    fn reference_attention(
        qkv: &Tensor,
        (b, t, h): (usize, usize, usize),
        mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let d = qkv.dim(1)? / 3;
        let dh = d / h;
        let qkv = qkv
            .reshape((b, t, 3, h, dh))?
            .permute((2, 0, 3, 1, 4))?
            .contiguous()?;
        let q = (qkv.get(0)? * (1.0 / (dh as f64).sqrt()))?;
        let mut probs = candle_nn::ops::softmax(&q.matmul(&qkv.get(1)?.t()?)?, D::Minus1)?;
        if let Some(mask) = mask {
            probs = (probs * mask)?;
        }
        probs
            .matmul(&qkv.get(2)?)?
            .transpose(1, 2)?
            .reshape((b * t, d))
    }

    #[test]
    fn attention_matches_candle_forward_and_backward() {
        // Small (one thread) and large enough to run in parallel; with and without dropout.
        for (b, t, h, dh) in [(2, 5, 2, 3), (6, 41, 8, 32)] {
            let n = b * h * t * t;
            let mask: Vec<f32> = (0..n)
                .map(|i| if i % 7 == 3 { 0.0 } else { 1.0 / 0.9 })
                .collect();
            for dropout in [None, Some(mask)] {
                let mask_tensor = dropout
                    .clone()
                    .map(|m| Tensor::from_vec(m, (b, h, t, t), &Device::Cpu).unwrap());
                compare(
                    (b * t, 3 * h * dh),
                    &[],
                    |x, _| attention(x, b, t, h, dropout.clone()),
                    |x, _| reference_attention(x, (b, t, h), mask_tensor.as_ref()),
                );
            }
        }
    }

    #[test]
    fn attention_for_some_queries_equals_those_rows_of_the_whole() {
        // Small cases, and one large enough to run in parallel (Bone-token: the 20 masked frames
        // of 62 tokens).
        for (b, t, h, dh, first, nq) in [
            (2, 5, 2, 3, 0, 3),
            (2, 5, 2, 3, 1, 3),
            (2, 5, 2, 3, 2, 3),
            (3, 62, 8, 32, 10, 20),
        ] {
            let x = Tensor::from_vec(
                values(b * t * 3 * h * dh, 1.0, 0.7),
                (b * t, 3 * h * dh),
                &Device::Cpu,
            )
            .unwrap();
            let whole = attention(&x, b, t, h, None).unwrap();
            let rows = whole
                .reshape((b, t, h * dh))
                .unwrap()
                .narrow(1, first, nq)
                .unwrap()
                .reshape((b * nq, h * dh))
                .unwrap();
            let pruned = attention_queries(&x, b, t, h, first..first + nq, None).unwrap();
            assert_eq!(pruned.dims(), &[b * nq, h * dh]);
            assert!(max_diff(&pruned, &rows) < 1e-6);
        }
        // No backward pass and no dropout with fewer queries than tokens.
        let x = Var::from_tensor(
            &Tensor::from_vec(values(2 * 5 * 6, 1.0, 0.1), (10, 6), &Device::Cpu).unwrap(),
        )
        .unwrap();
        let pruned = attention_queries(x.as_tensor(), 2, 5, 1, 1..4, None).unwrap();
        assert!(pruned.sum_all().unwrap().backward().is_err());
        assert!(attention_queries(x.as_tensor(), 2, 5, 1, 0..3, Some(vec![1.0; 50])).is_err());
        assert!(attention_queries(x.as_tensor(), 2, 5, 1, 0..6, None).is_err());
        assert!(attention_queries(x.as_tensor(), 2, 5, 1, 3..6, None).is_err());
    }

    #[test]
    fn linear_with_transposed_weights_matches() {
        let dev = Device::Cpu;
        let (rows, k, out) = (9, 16, 24);
        let x = Tensor::from_vec(values(rows * k, 1.0, 0.3), (rows, k), &dev).unwrap();
        let w = Tensor::from_vec(values(out * k, 0.5, 1.3), (out, k), &dev).unwrap();
        let b = Tensor::from_vec(values(out, 0.5, 2.0), out, &dev).unwrap();
        for relu in [false, true] {
            let plain = linear(&x, &w, &b, relu).unwrap();
            let wt = w.t().unwrap().contiguous().unwrap();
            let fast = linear_transposed(&x, &wt, &b, relu).unwrap();
            assert!(max_diff(&plain, &fast) < 1e-5);
        }
    }

    #[test]
    fn fused_ops_reject_mismatched_parameters() {
        let dev = Device::Cpu;
        let x = Tensor::zeros((2, 4), DType::F32, &dev).unwrap();
        let short = Tensor::zeros(3, DType::F32, &dev).unwrap();
        let err = add_bias(&x, &short, false).unwrap_err().to_string();
        assert!(err.contains("bias must have 4 values"), "{err}");
        let err = add_layer_norm(&x, &x, &short, &short, 1e-5)
            .unwrap_err()
            .to_string();
        assert!(err.contains("weight and bias [2, 3]"), "{err}");
    }

    #[test]
    fn non_contiguous_inputs_are_handled() {
        let dev = Device::Cpu;
        let x = Tensor::from_vec(values(24, 1.0, 0.0), (4, 6), &dev).unwrap();
        let xt = x.t().unwrap();
        let fused = softmax_last_dim(&xt).unwrap();
        let reference = candle_nn::ops::softmax(&xt, D::Minus1).unwrap();
        assert!(max_diff(&fused, &reference) < 1e-6);
    }
}
