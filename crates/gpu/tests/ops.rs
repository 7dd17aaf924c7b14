//! The encoder layer's shaders (the linear layer with and without its ReLU, the residual and
//! layer norm) against the same arithmetic in f64, on the machine's adapter (lavapipe where
//! there is no GPU). Without an adapter the tests say so and pass, unless
//! `INBETWEEN_REQUIRE_GPU` is set (CI sets it after installing lavapipe): then they fail.
#![cfg(feature = "wgpu")]

use gpu::{Error, Gpu};

fn device() -> Option<Gpu> {
    match Gpu::new() {
        Ok(gpu) => {
            eprintln!("adapter: {}", gpu.adapter());
            Some(gpu)
        }
        Err(e) if std::env::var_os("INBETWEEN_REQUIRE_GPU").is_none() => {
            eprintln!("not run: {e}");
            None
        }
        Err(e) => panic!("INBETWEEN_REQUIRE_GPU is set and {e}"),
    }
}

/// Values in [-1, 1) from a seeded SplitMix64.
fn values(seed: u64, count: usize) -> Vec<f32> {
    let mut state = seed;
    (0..count)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

#[test]
fn the_linear_shader_computes_the_product_within_f32_rounding() {
    let Some(gpu) = device() else { return };
    // The encoder's widths (256 to 1,024, a batch of 40 frames) and sizes that are no multiple
    // of the shader's 16-wide tiles.
    for (m, k, n, bias) in [
        (40, 256, 768, true),
        (37, 250, 83, true),
        (1, 1024, 256, false),
        (65, 17, 1, true),
        (3, 5, 7, false),
    ] {
        let x = values(1 + m as u64, m * k);
        let w = values(2 + n as u64, n * k);
        let b = values(3, n);
        let y = gpu.linear(&x, m, k, &w, n, bias.then_some(&b[..])).unwrap();
        assert_eq!(y.len(), m * n);
        let mut worst = 0.0f64;
        for r in 0..m {
            for c in 0..n {
                let mut exact = if bias { f64::from(b[c]) } else { 0.0 };
                let mut scale = exact.abs();
                for i in 0..k {
                    let p = f64::from(x[r * k + i]) * f64::from(w[c * k + i]);
                    exact += p;
                    scale += p.abs();
                }
                let off = (f64::from(y[r * n + c]) - exact).abs() / scale.max(1e-30);
                worst = worst.max(off);
            }
        }
        // f32 accumulation over k terms: a few ulps of the terms' magnitude each.
        assert!(
            worst < 1e-5,
            "{m} x {k} x {n}: off by {worst:e} of the terms' magnitude"
        );
    }
}

#[test]
fn products_that_do_not_fit_are_refused_and_empty_ones_are_empty() {
    let Some(gpu) = device() else { return };
    let x = values(1, 6);
    let w = values(2, 6);
    for (m, k, n, b, says) in [
        (2, 4, 2, None, "x holds 6 values"),
        (2, 3, 3, None, "w holds 6 values"),
        (2, 3, 2, Some(&[1.0f32][..]), "the bias holds 1 values"),
    ] {
        match gpu.linear(&x, m, k, &w, n, b) {
            Err(Error::Shape(text)) => assert!(text.contains(says), "{text}"),
            other => panic!("{m} x {k} x {n}: {other:?}"),
        }
    }
    assert!(gpu.linear(&[], 0, 3, &w[..3], 1, None).unwrap().is_empty());
    // No inner dimension: every row is the bias.
    assert_eq!(
        gpu.linear(&[], 2, 0, &[], 2, Some(&[1.0, 2.0])).unwrap(),
        [1.0, 2.0, 1.0, 2.0]
    );
}

#[test]
fn the_relu_epilogue_clamps_what_the_product_gives() {
    let Some(gpu) = device() else { return };
    let (m, k, n) = (19, 64, 33);
    let x = values(5, m * k);
    let w = values(6, n * k);
    let b = values(7, n);
    let plain = gpu.linear(&x, m, k, &w, n, Some(&b)).unwrap();
    let relu = gpu.linear_relu(&x, m, k, &w, n, Some(&b)).unwrap();
    assert_eq!(relu, plain.iter().map(|v| v.max(0.0)).collect::<Vec<_>>());
    assert!(plain.iter().any(|&v| v < 0.0) && plain.iter().any(|&v| v > 0.0));
    assert_eq!(
        gpu.linear_relu(&[], 2, 0, &[], 2, Some(&[-1.0, 2.0]))
            .unwrap(),
        [0.0, 2.0, 0.0, 2.0]
    );
}

#[test]
fn the_residual_layer_norm_matches_its_definition() {
    let Some(gpu) = device() else { return };
    // The encoder's width (256) and widths that are no multiple of the 64-wide workgroup.
    for (rows, d) in [(40, 256), (7, 100), (3, 1), (2, 1031)] {
        let x = values(11 + d as u64, rows * d);
        // An offset and a spread unlike the unit ones, so that the mean and variance matter.
        let r: Vec<f32> = values(12, rows * d).iter().map(|v| 3.0 * v + 0.5).collect();
        let gamma = values(13, d);
        let beta = values(14, d);
        let eps = 1e-5f32;
        let y = gpu
            .add_layer_norm(&x, &r, rows, d, (&gamma, &beta), eps)
            .unwrap();
        let mut worst = 0.0f64;
        for row in 0..rows {
            let v: Vec<f64> = (0..d)
                .map(|i| f64::from(x[row * d + i]) + f64::from(r[row * d + i]))
                .collect();
            let mean = v.iter().sum::<f64>() / d as f64;
            let var = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / d as f64;
            for i in 0..d {
                let exact = (v[i] - mean) / (var + f64::from(eps)).sqrt() * f64::from(gamma[i])
                    + f64::from(beta[i]);
                worst = worst.max((f64::from(y[row * d + i]) - exact).abs());
            }
        }
        assert!(worst < 2e-5, "{rows} x {d}: off by {worst:e}");
    }
    let ones = [1.0f32; 4];
    for (x, r, g, eps, says) in [
        (&ones[..3], &ones[..], &ones[..2], 1e-5, "x holds 3 values"),
        (
            &ones[..],
            &ones[..],
            &ones[..1],
            1e-5,
            "the scale holds 1 values",
        ),
        (&ones[..], &ones[..], &ones[..2], 0.0, "eps must be above 0"),
    ] {
        match gpu.add_layer_norm(x, r, 2, 2, (g, &ones[..2]), eps) {
            Err(Error::Shape(text)) => assert!(text.contains(says), "{text}"),
            other => panic!("{says}: {other:?}"),
        }
    }
}

#[test]
fn the_attention_matches_its_definition() {
    let Some(gpu) = device() else { return };
    // One-token's 41 tokens with the paper's 4 heads of 64, a Bone-token-like 23, and a small
    // odd case.
    for (batch, tokens, heads, d) in [(2, 41, 4, 256), (1, 23, 8, 256), (3, 5, 2, 6)] {
        let dh = d / heads;
        let qkv: Vec<f32> = values(21 + tokens as u64, batch * tokens * 3 * d)
            .iter()
            .map(|v| 2.0 * v)
            .collect();
        let context = gpu.attention(&qkv, (batch, tokens), heads, d).unwrap();
        assert_eq!(context.len(), batch * tokens * d);
        let at = |row: usize, part: usize, h: usize, i: usize| {
            f64::from(qkv[row * 3 * d + part * d + h * dh + i])
        };
        let mut worst = 0.0f64;
        for s in 0..batch {
            for q in 0..tokens {
                let row = s * tokens + q;
                for h in 0..heads {
                    let scores: Vec<f64> = (0..tokens)
                        .map(|j| {
                            (0..dh)
                                .map(|i| at(row, 0, h, i) * at(s * tokens + j, 1, h, i))
                                .sum::<f64>()
                                / (dh as f64).sqrt()
                        })
                        .collect();
                    let top = scores.iter().cloned().fold(f64::MIN, f64::max);
                    let weights: Vec<f64> = scores.iter().map(|s| (s - top).exp()).collect();
                    let total: f64 = weights.iter().sum();
                    for i in 0..dh {
                        let exact: f64 = (0..tokens)
                            .map(|j| weights[j] * at(s * tokens + j, 2, h, i))
                            .sum::<f64>()
                            / total;
                        let got = f64::from(context[row * d + h * dh + i]);
                        worst = worst.max((got - exact).abs());
                    }
                }
            }
        }
        assert!(
            worst < 1e-5,
            "{batch} x {tokens}, {heads} heads of {dh}: off by {worst:e}"
        );
    }
    for (len, heads, says) in [
        (3 * 6 * 5, 4, "multiple of the heads"),
        (7, 2, "hold 7 values"),
    ] {
        match gpu.attention(&vec![0.0; len], (1, 5), heads, 6) {
            Err(Error::Shape(text)) => assert!(text.contains(says), "{text}"),
            other => panic!("{says}: {other:?}"),
        }
    }
}
