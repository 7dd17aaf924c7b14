//! The packed kernel against the definition and against gemm, on each version and layout the
//! CPU runs.

use super::*;

/// Reference: the same products in f64.
fn reference(x: &[f32], w: &[f32], bias: &[f32], out: usize, k: usize, relu: bool) -> Vec<f32> {
    let rows = x.len() / k;
    let mut y = vec![0.0; rows * out];
    for r in 0..rows {
        for o in 0..out {
            let s: f64 = (0..k)
                .map(|i| f64::from(x[r * k + i]) * f64::from(w[o * k + i]))
                .sum::<f64>()
                + f64::from(bias[o]);
            y[r * out + o] = if relu { s.max(0.0) as f32 } else { s as f32 };
        }
    }
    y
}

fn values(n: usize, seed: u32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let h = (i as u32)
                .wrapping_mul(2654435761)
                .wrapping_add(seed.wrapping_mul(97));
            (h % 2001) as f32 / 1000.0 - 1.0
        })
        .collect()
}

/// The versions of the kernel this CPU runs (the narrower ones too).
fn paths() -> Vec<KernelPath> {
    let paths: Vec<KernelPath> = [KernelPath::Avx512, KernelPath::Avx2]
        .into_iter()
        .filter(|&p| p <= detected_kernel_path())
        .collect();
    if paths.is_empty() {
        eprintln!("no AVX2 with FMA on this CPU: the packed kernel is not used, nothing to test");
    }
    paths
}

#[test]
fn packed_products_match_the_definition() {
    // Odd rows (every tile height), a partial last panel (of 5 and of 2 columns past a
    // vector), both ReLU settings, serial and (large enough to split) parallel.
    for path in paths() {
        for (rows, out, k) in [
            (1, 69, 256),
            (13, 130, 40),
            (62, 768, 256),
            (20, 256, 1024),
            (7, 74, 9),
        ] {
            let x = values(rows * k, 1);
            let w = values(out * k, 2);
            let bias = values(out, 3);
            for parts in [false, true] {
                if path == KernelPath::Avx512 && parts {
                    // Runs the AVX2 kernel, checked with the AVX2 path.
                    continue;
                }
                let packed = PackedWeight::with_layout(&w, out, k, parts);
                for relu in [false, true] {
                    let got = dense_at(path, &x, &packed, &bias, relu);
                    let want = reference(&x, &w, &bias, out, k, relu);
                    assert_eq!(got.len(), want.len());
                    let worst = got
                        .iter()
                        .zip(&want)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0f32, f32::max);
                    assert!(
                        worst < 1e-4 * (k as f32).sqrt(),
                        "{path:?} parts {parts} {rows}x{out}x{k}: {worst}"
                    );
                    if relu {
                        assert!(got.iter().all(|&v| v >= 0.0));
                        assert!(got.contains(&0.0));
                    }
                }
            }
        }
    }
}

#[test]
fn packed_products_equal_gemms_bit_for_bit() {
    let paths = paths();
    if paths.is_empty() {
        return;
    }
    // The encoder's layers (inputs: 3, 44, a frame of 69 values, Time-Bone's 91 and 113, the
    // model width, the feed-forward width, one deeper than two of gemm's depth blocks), at
    // row counts from 2 to 256, with and without the ReLU.
    let dev = candle_core::Device::Cpu;
    let mut checked = 0;
    for k in [3, 44, 69, 91, 113, 256, 1024, 2048] {
        for out in [16, 69, 256, 768] {
            if k * out > 256 * 768 {
                continue;
            }
            for rows in [2, 3, 5, 7, 20, 40, 41, 62, 100, 160, 205, 248, 256] {
                assert!(handles(rows, k));
                let x = values(rows * k, 4);
                let w = values(out * k, 5);
                let bias = values(out, 6);
                let xt = candle_core::Tensor::from_vec(x.clone(), (rows, k), &dev).unwrap();
                let wt = candle_core::Tensor::from_vec(w.clone(), (out, k), &dev).unwrap();
                let wt_t = wt.t().unwrap().contiguous().unwrap();
                let bt = candle_core::Tensor::from_vec(bias.clone(), out, &dev).unwrap();
                let layouts =
                    [false, true].map(|parts| PackedWeight::with_layout(&w, out, k, parts));
                for relu in [false, true] {
                    let gemm = crate::ops::linear_transposed(&xt, &wt_t, &bt, relu)
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap();
                    // Each version on each layout (AVX-512 on weights in parts runs AVX2).
                    for (&path, packed_w) in paths
                        .iter()
                        .flat_map(|p| layouts.iter().map(move |l| (p, l)))
                    {
                        let packed = dense_at(path, &x, packed_w, &bias, relu);
                        // Equal values (a ReLU's zero may carry either sign).
                        let differing = packed.iter().zip(&gemm).filter(|(a, b)| a != b).count();
                        assert_eq!(
                            differing, 0,
                            "{path:?} parts {} {rows}x{out}x{k}, relu {relu}: {differing} values differ",
                            packed_w.parts
                        );
                        checked += 1;
                    }
                }
            }
        }
    }
    assert!(checked > 100);
    // What the kernel leaves to gemm.
    assert!(!handles(1, 256) && !handles(62, 2) && !handles(257, 256));
}
