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

pub mod amx;
mod attention;
mod bias;
pub mod dense;
mod layer_norm;
#[cfg(test)]
mod softmax;
#[cfg(test)]
mod tests;
mod threads;

pub use attention::*;
pub use bias::*;
pub use dense::*;
pub use layer_norm::*;
#[cfg(test)]
pub use softmax::*;
pub use threads::*;

pub(super) fn cpu_slice<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    op: &str,
) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        bail!("{op}: only f32 is supported")
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("{op}: the input must be contiguous"),
    }
}

/// Runs `f` on the contiguous f32 values of a CPU tensor.
pub(super) fn with_values<R>(tensor: &Tensor, op: &str, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let tensor = tensor.contiguous()?;
    let (storage, layout) = tensor.storage_and_layout();
    match &*storage {
        Storage::Cpu(cpu) => Ok(f(cpu_slice(cpu, layout, op)?)),
        _ => bail!("{op}: the fused kernel runs on the CPU only"),
    }
}

pub(super) fn on_cpu_f32(tensors: &[&Tensor]) -> bool {
    tensors
        .iter()
        .all(|t| t.device().is_cpu() && t.dtype() == DType::F32)
}

/// Applies `row_fn(input_rows, output_rows)` to chunks of `width`-wide rows, in parallel when large.
pub(super) fn map_rows(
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
pub(super) fn map_rows2(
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
pub(super) fn column_sums(values: &[f32], width: usize) -> Vec<f32> {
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

pub(super) fn last_dim(shape: &Shape, op: &str) -> Result<usize> {
    match shape.dims().last() {
        Some(&d) if d > 0 => Ok(d),
        _ => bail!("{op}: needs a non-empty last dimension, got {shape:?}"),
    }
}
