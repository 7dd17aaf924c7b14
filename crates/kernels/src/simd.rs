//! Row kernels of the fused ops (layer norm, softmax, their backward passes), written so that the
//! compiler vectorises them, and compiled three times: for AVX-512, for AVX2 with FMA, and for the
//! baseline x86-64 (or any other target). The widest the CPU has is picked once, at run time.
//!
//! Sums run over 16 independent lanes, reduced in a fixed order, so every version computes the
//! same value bit for bit (Rust never contracts `a * b + c` into a fused multiply-add); the exp is
//! a branch-free polynomial (Cephes' `expf`) instead of the C library's scalar call.

/// Lanes of the partial sums (one AVX-512 register of f32).
const LANES: usize = 16;

/// Values per group of rows in [`softmax_rows`] (8 KiB, well inside the first-level cache).
const SOFTMAX_GROUP: usize = 2048;

/// 2: AVX-512 (F, VL), 1: AVX2 + FMA, 0: neither (or not x86-64). Read once.
#[cfg(target_arch = "x86_64")]
fn level() -> u8 {
    static LEVEL: std::sync::OnceLock<u8> = std::sync::OnceLock::new();
    *LEVEL.get_or_init(|| {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            2
        } else if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            1
        } else {
            0
        }
    })
}

/// Defines `pub fn NAME(args)` whose body is compiled for each vector level and dispatched
/// at run time.
macro_rules! multiversion {
    ($(#[$meta:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        pub fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
                unsafe fn v4($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn v3($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                match level() {
                    // Safety: the CPU has the features these versions are compiled for.
                    2 => return unsafe { v4($($arg),*) },
                    1 => return unsafe { v3($($arg),*) },
                    _ => {}
                }
            }
            body($($arg),*)
        }
    };
}

#[inline(always)]
fn reduce_sum(mut acc: [f32; LANES]) -> f32 {
    let mut width = LANES / 2;
    while width > 0 {
        for i in 0..width {
            acc[i] += acc[i + width];
        }
        width /= 2;
    }
    acc[0]
}

/// `Σ f(a_i)`, in 16 lanes. A short last chunk goes through a zero-padded copy, so the lanes stay
/// in registers (a masked update of the accumulators stalled on store forwarding); adding the
/// padding's zeros leaves the sums unchanged.
#[inline(always)]
fn sum_by(a: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut chunks = a.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (slot, v) in acc.iter_mut().zip(chunk) {
            *slot += f(*v);
        }
    }
    let rest = chunks.remainder();
    if !rest.is_empty() {
        let mut tail = [0.0f32; LANES];
        for (t, v) in tail.iter_mut().zip(rest) {
            *t = f(*v);
        }
        for (slot, t) in acc.iter_mut().zip(&tail) {
            *slot += t;
        }
    }
    reduce_sum(acc)
}

/// `Σ a_i b_i`, in 16 lanes (the short last chunk as in [`sum_by`]).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut ca = a.chunks_exact(LANES);
    let mut cb = b.chunks_exact(LANES);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for ((slot, u), v) in acc.iter_mut().zip(x).zip(y) {
            *slot += u * v;
        }
    }
    let (ra, rb) = (ca.remainder(), cb.remainder());
    if !ra.is_empty() {
        let mut tail = [0.0f32; LANES];
        for ((t, u), v) in tail.iter_mut().zip(ra).zip(rb) {
            *t = u * v;
        }
        for (slot, t) in acc.iter_mut().zip(&tail) {
            *slot += t;
        }
    }
    reduce_sum(acc)
}

#[inline(always)]
fn lane_max(row: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let mut chunks = row.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (slot, v) in acc.iter_mut().zip(chunk) {
            *slot = if *v > *slot { *v } else { *slot };
        }
    }
    let rest = chunks.remainder();
    if !rest.is_empty() && row.len() >= LANES {
        // The last full-width window, overlapping values already seen: a max does not mind, and
        // a vector load from the row avoids the stall of reloading a freshly copied tail.
        for (slot, v) in acc.iter_mut().zip(&row[row.len() - LANES..]) {
            *slot = if *v > *slot { *v } else { *slot };
        }
    } else if !rest.is_empty() {
        let mut tail = [f32::NEG_INFINITY; LANES];
        tail[..rest.len()].copy_from_slice(rest);
        for (slot, v) in acc.iter_mut().zip(&tail) {
            *slot = if *v > *slot { *v } else { *slot };
        }
    }
    let mut width = LANES / 2;
    while width > 0 {
        for i in 0..width {
            acc[i] = if acc[i + width] > acc[i] {
                acc[i + width]
            } else {
                acc[i]
            };
        }
        width /= 2;
    }
    acc[0]
}

/// `v = f(v)` for every value, the short last chunk through a padded copy so that all of it runs
/// in vector registers.
#[inline(always)]
fn map_in_place(values: &mut [f32], f: impl Fn(f32) -> f32) {
    let mut chunks = values.chunks_exact_mut(LANES);
    for chunk in &mut chunks {
        for v in chunk.iter_mut() {
            *v = f(*v);
        }
    }
    let rest = chunks.into_remainder();
    if !rest.is_empty() {
        let mut tail = [0.0f32; LANES];
        tail[..rest.len()].copy_from_slice(rest);
        for v in tail.iter_mut() {
            *v = f(*v);
        }
        let n = rest.len();
        rest.copy_from_slice(&tail[..n]);
    }
}

/// `e^x` to about 1 ulp for `x` in [-87.3, 88]; inputs beyond are clamped there, NaN stays NaN.
/// Cephes' `expf`: `x = n ln2 + r`, a degree-7 polynomial in `r`, and `2^n` built in the exponent bits.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    // 1.5 * 2^23: adding it rounds to an integer held in the low mantissa bits.
    const SHIFTER: f32 = 12_582_912.0;
    let x = if x < -87.336_54 { -87.336_54 } else { x };
    let x = if x > 88.0 { 88.0 } else { x };
    let z = x * std::f32::consts::LOG2_E + SHIFTER;
    let n = z - SHIFTER;
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let e = p * r * r + r + 1.0;
    let exponent = ((z.to_bits() as i32) - 0x4B40_0000 + 127) << 23;
    e * f32::from_bits(exponent as u32)
}

multiversion! {
    /// Softmax of each `width`-wide row of `rows`, in place.
    ///
    /// Rows go in groups of about [`SOFTMAX_GROUP`] values, and each step runs over the whole
    /// group: first every row's max is subtracted, then the exp runs over the group as one flat
    /// array, then every row is scaled. Row by row, the exp's long chain of dependent operations
    /// ran on two or three vectors at a time (a row of 41 attention weights), and the processor
    /// waited on it; over a group the vectors are independent. The values are those of the row
    /// by row order, bit for bit (the same operations on each value).
    fn softmax_rows(rows: &mut [f32], width: usize) {
        if width == 0 {
            return;
        }
        let group = (SOFTMAX_GROUP / width).max(1) * width;
        for block in rows.chunks_mut(group) {
            for row in block.chunks_exact_mut(width) {
                let max = lane_max(row);
                row.iter_mut().for_each(|v| *v -= max);
            }
            map_in_place(block, exp);
            for row in block.chunks_exact_mut(width) {
                let inv = 1.0 / sum_by(row, |v| v);
                // A plain loop: the compiler's own remainder handling beats a padded copy here.
                row.iter_mut().for_each(|v| *v *= inv);
            }
        }
    }
}

multiversion! {
    /// `row += bias`, then `max(row, 0)` when `relu`.
    fn add_bias_row(row: &mut [f32], bias: &[f32], relu: bool) {
        if relu {
            for (v, b) in row.iter_mut().zip(bias) {
                let s = *v + b;
                *v = if s > 0.0 { s } else { 0.0 };
            }
        } else {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
    }
}

multiversion! {
    /// The gradient through a ReLU: `dx = g` where `y > 0`, else `+0.0` (as
    /// `if y > 0.0 { g } else { 0.0 }`, NaN and infinite gradients included), written so that it
    /// vectorises (a mask of the comparison and-ed with `g`'s bits).
    fn relu_gate(y: &[f32], g: &[f32], dx: &mut [f32]) {
        for ((o, y), g) in dx.iter_mut().zip(y).zip(g) {
            let keep = if *y > 0.0 { u32::MAX } else { 0 };
            *o = f32::from_bits(g.to_bits() & keep);
        }
    }
}

// Only the softmax op that tests the row kernels against candle uses it.
#[cfg(test)]
multiversion! {
    /// Backward of a row softmax: `dx = y * (g - Σ y g)` per `width`-wide row; `dx` may be `g`'s
    /// own buffer only through [`softmax_backward_in_place`].
    fn softmax_backward_rows(y: &[f32], g: &[f32], dx: &mut [f32], width: usize) {
        for ((yr, gr), dr) in y
            .chunks_exact(width)
            .zip(g.chunks_exact(width))
            .zip(dx.chunks_exact_mut(width))
        {
            let dot = dot(yr, gr);
            for ((d, y), g) in dr.iter_mut().zip(yr).zip(gr) {
                *d = y * (g - dot);
            }
        }
    }
}

multiversion! {
    /// [`softmax_backward_rows`] with the result written over `g`.
    fn softmax_backward_in_place(y: &[f32], g: &mut [f32], width: usize) {
        for (yr, gr) in y.chunks_exact(width).zip(g.chunks_exact_mut(width)) {
            let dot = dot(yr, gr);
            for (g, y) in gr.iter_mut().zip(yr) {
                *g = y * (*g - dot);
            }
        }
    }
}

/// Mean and reciprocal standard deviation of a row (population variance, as layer norm uses).
#[inline(always)]
fn moments(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = sum_by(row, |v| v) / n;
    let var = sum_by(row, |v| (v - mean) * (v - mean)) / n;
    (mean, 1.0 / (var + eps).sqrt())
}

/// Row `r` of `x`, or of `x + residual` (computed into `sum`).
#[inline(always)]
fn row_of<'a>(
    x: &'a [f32],
    residual: Option<&[f32]>,
    r: usize,
    d: usize,
    sum: &'a mut [f32],
) -> &'a [f32] {
    let row = &x[r * d..(r + 1) * d];
    match residual {
        Some(res) => {
            for ((s, a), b) in sum.iter_mut().zip(row).zip(&res[r * d..(r + 1) * d]) {
                *s = a + b;
            }
            sum
        }
        None => row,
    }
}

multiversion! {
    /// Layer norm of each row of `x` (width `weight.len()`) into `out`; with `residual`, of
    /// `x + residual` (the sum is not stored).
    fn layer_norm_rows(
        x: &[f32],
        residual: Option<&[f32]>,
        weight: &[f32],
        bias: &[f32],
        eps: f32,
        out: &mut [f32],
    ) {
        let d = weight.len();
        let mut sum = vec![0.0f32; d];
        for (r, y) in out.chunks_exact_mut(d).enumerate() {
            let row = row_of(x, residual, r, d, &mut sum);
            let (mean, rstd) = moments(row, eps);
            for (((y, v), w), b) in y.iter_mut().zip(row).zip(weight).zip(bias) {
                *y = (v - mean) * rstd * w + b;
            }
        }
    }
}

multiversion! {
    /// Backward of [`layer_norm_rows`] for a block of rows: writes `dx` (the gradient of the
    /// normalised input, also that of the residual) and adds this block's parts of the weight and
    /// bias gradients to `dw` and `db`.
    #[allow(clippy::too_many_arguments)]
    fn layer_norm_backward_rows(
        x: &[f32],
        residual: Option<&[f32]>,
        g: &[f32],
        weight: &[f32],
        eps: f32,
        dx: &mut [f32],
        dw: &mut [f32],
        db: &mut [f32],
    ) {
        let d = weight.len();
        let mut sum = vec![0.0f32; d];
        let mut xhat = vec![0.0f32; d];
        let mut gw = vec![0.0f32; d];
        for (r, dxrow) in dx.chunks_exact_mut(d).enumerate() {
            let row = row_of(x, residual, r, d, &mut sum);
            let grow = &g[r * d..(r + 1) * d];
            let (mean, rstd) = moments(row, eps);
            for (((((xh, gwi), v), gi), w), (dwi, dbi)) in xhat
                .iter_mut()
                .zip(gw.iter_mut())
                .zip(row)
                .zip(grow)
                .zip(weight)
                .zip(dw.iter_mut().zip(db.iter_mut()))
            {
                *xh = (v - mean) * rstd;
                *gwi = gi * w;
                *dwi += gi * *xh;
                *dbi += gi;
            }
            let mean_gw = sum_by(&gw, |v| v) / d as f32;
            let mean_gwx = dot(&gw, &xhat) / d as f32;
            for ((out, gwi), xh) in dxrow.iter_mut().zip(&gw).zip(&xhat) {
                *out = rstd * (gwi - mean_gw - xh * mean_gwx);
            }
        }
    }
}

multiversion! {
    /// Dropout factors (0 below `threshold`, else `keep`) from SplitMix64 draws `first_draw`,
    /// `first_draw + 1`, ... after `state`: two entries per draw, low half first.
    fn dropout_block(state: u64, first_draw: u64, threshold: u32, keep: f32, block: &mut [f32]) {
        let factor = |half: u32| if half < threshold { 0.0 } else { keep };
        let mut pairs = block.chunks_exact_mut(2);
        let mut draw = first_draw;
        for pair in &mut pairs {
            draw += 1;
            let bits = crate::rng::mix(state.wrapping_add(draw.wrapping_mul(crate::rng::GAMMA)));
            pair[0] = factor(bits as u32);
            pair[1] = factor((bits >> 32) as u32);
        }
        if let [last] = pairs.into_remainder() {
            draw += 1;
            let bits = crate::rng::mix(state.wrapping_add(draw.wrapping_mul(crate::rng::GAMMA)));
            *last = factor(bits as u32);
        }
    }
}

multiversion! {
    /// One Adam update in place; `[beta1, beta2, eps, step_size, inv_bias2]` as in `AdamUpdate`.
    fn adam_update(w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], h: [f32; 5]) {
        let [b1, b2, eps, step_size, inv_bias2] = h;
        for (((w, g), m), v) in w.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *w -= step_size * *m / ((*v * inv_bias2).sqrt() + eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_relu_gate_passes_the_gradient_where_the_output_is_positive() {
        let y = [
            1.0,
            0.0,
            -0.0,
            -2.0,
            f32::NAN,
            3.0,
            f32::MIN_POSITIVE,
            5.0,
            0.5,
        ];
        let g = [0.5, 1.0, 2.0, 3.0, 4.0, f32::INFINITY, f32::NAN, -0.0, -7.0];
        // Long enough for the vector loop and its tail, on every level this CPU runs.
        let y: Vec<f32> = y.iter().cycle().take(9 * 7).copied().collect();
        let g: Vec<f32> = g.iter().cycle().take(9 * 7).copied().collect();
        let mut dx = vec![1.0f32; y.len()];
        relu_gate(&y, &g, &mut dx);
        for ((d, y), g) in dx.iter().zip(&y).zip(&g) {
            let want = if *y > 0.0 { *g } else { 0.0 };
            assert_eq!(d.to_bits(), want.to_bits(), "y {y}, g {g}");
        }
    }

    #[test]
    fn exp_is_within_two_ulp_of_the_double_precision_exp() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let exact = (x as f64).exp();
            let got = exp(x) as f64;
            worst = worst.max(((got - exact) / exact).abs());
            x += 0.0137;
        }
        // One ulp of f32 is 2^-23 = 1.19e-7 relative (at worst).
        assert!(worst < 2.5e-7, "worst relative error {worst:e}");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(f32::NAN).is_nan());
        assert!(exp(-1000.0) < 1e-37 && exp(-1000.0) >= 0.0);
        assert!(exp(1000.0).is_finite());
    }

    #[test]
    fn grouped_softmax_equals_the_row_by_row_order_bit_for_bit() {
        // Widths below, at and above the group size, with a partial last group.
        for width in [1, 7, 41, 62, SOFTMAX_GROUP, SOFTMAX_GROUP + 5] {
            let n_rows = 2 * SOFTMAX_GROUP / width + 3;
            let input: Vec<f32> = (0..width * n_rows)
                .map(|i| ((i * 7919) % 101) as f32 * 0.37 - 18.0)
                .collect();
            let mut grouped = input.clone();
            softmax_rows(&mut grouped, width);
            let mut reference = input.clone();
            for row in reference.chunks_exact_mut(width) {
                let max = lane_max(row);
                map_in_place(row, |v| exp(v - max));
                let inv = 1.0 / sum_by(row, |v| v);
                map_in_place(row, |v| v * inv);
            }
            assert_eq!(grouped, reference, "width {width}");
        }
    }

    #[test]
    fn softmax_rows_sum_to_one_and_match_the_definition() {
        let width = 37;
        let mut rows: Vec<f32> = (0..width * 3)
            .map(|i| ((i * 7919) % 23) as f32 * 0.4 - 4.0)
            .collect();
        let input = rows.clone();
        softmax_rows(&mut rows, width);
        for (row, inp) in rows.chunks(width).zip(input.chunks(width)) {
            let max = inp.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
            let total: f64 = inp.iter().map(|&v| (v as f64 - max).exp()).sum();
            for (y, x) in row.iter().zip(inp) {
                let expect = (*x as f64 - max).exp() / total;
                assert!((*y as f64 - expect).abs() < 1e-6, "{y} vs {expect}");
            }
            let sum: f32 = row.iter().sum();
            assert!((sum - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn layer_norm_with_a_residual_equals_layer_norm_of_the_sum() {
        let d = 40;
        let x: Vec<f32> = (0..d * 5).map(|i| (i as f32 * 0.37).sin()).collect();
        let y: Vec<f32> = (0..d * 5).map(|i| (i as f32 * 1.3).cos()).collect();
        let sum: Vec<f32> = x.iter().zip(&y).map(|(a, b)| a + b).collect();
        let w: Vec<f32> = (0..d).map(|i| 1.0 + 0.01 * i as f32).collect();
        let b: Vec<f32> = (0..d).map(|i| 0.1 - 0.005 * i as f32).collect();
        let mut fused = vec![0.0; x.len()];
        let mut plain = vec![0.0; x.len()];
        layer_norm_rows(&x, Some(&y), &w, &b, 1e-5, &mut fused);
        layer_norm_rows(&sum, None, &w, &b, 1e-5, &mut plain);
        assert_eq!(fused, plain);
        // Against the definition, in f64.
        for (r, row) in sum.chunks(d).enumerate() {
            let mean = row.iter().map(|&v| v as f64).sum::<f64>() / d as f64;
            let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / d as f64;
            for i in 0..d {
                let expect =
                    (row[i] as f64 - mean) / (var + 1e-5).sqrt() * w[i] as f64 + b[i] as f64;
                assert!((plain[r * d + i] as f64 - expect).abs() < 1e-5);
            }
        }
    }
}
