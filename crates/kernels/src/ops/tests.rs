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
