//! Dense layers of a frozen model from weights packed once into panels of 64 output columns, with
//! a kernel that reads them in place and adds the bias (and the ReLU) as it stores, in two
//! versions picked at run time ([`kernel_path`]): AVX-512 (a tile of 6 rows by the panel's 64
//! columns) and AVX2 with FMA (6 rows by 16 columns, four of them across a panel). Both compute
//! each output as the same chain of fused multiply-adds, so they agree bit for bit.
//!
//! `gemm` packs the weight of every product whose rows outnumber 48 (so at batch 1 for the
//! Bone-token design's 62 tokens, where the packing was 14% of the samples): a frozen weight never
//! changes, so it is packed here once, in the layout gemm's kernel reads, and the kernel runs
//! straight over it. Each output is one fused multiply-add chain over the input in order, as in
//! gemm's kernel for inputs of up to its depth block.

/// Output columns per panel (four AVX-512 vectors of f32).
pub const PANEL: usize = 64;

/// Products with more rows than this go to `gemm`, whose cache blocking is faster on many rows
/// (at batch 64 the packed kernel was slower: 71 to 89 against 62 to 78 ms per Bone-token batch).
const MAX_ROWS: usize = 256;

/// Whether the packed kernel takes a product of `rows` rows of `in_dim` inputs. Besides the
/// large ones, gemm keeps the shapes it computes by other routes than its kernel (in another
/// order of operations): two inputs or fewer (Bone-token's morphology layer) and a single row
/// (One-token's morphology token at batch 1).
pub fn handles(rows: usize, in_dim: usize) -> bool {
    (2..=MAX_ROWS).contains(&rows) && in_dim > 2
}

/// Rows per tile of the kernel (AVX-512: 6 x 4 accumulators, 4 weight vectors, 1 broadcast: 29
/// of the 32 vector registers; AVX2: 6 x 2, 2 and 1, 15 of 16).
const TILE_ROWS: usize = 6;

/// Columns of a panel one AVX2 tile covers (two vectors of 8).
const AVX2_COLUMNS: usize = 16;

/// Which version of the packed kernel runs, the widest this CPU has unless capped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum KernelPath {
    /// No packed kernel: every product goes to gemm (a CPU without AVX2 and FMA, or not x86-64).
    General = 0,
    /// AVX2 with FMA.
    Avx2 = 1,
    /// AVX-512 F.
    Avx512 = 2,
}

impl KernelPath {
    /// Name in benchmarks and in `INBETWEEN_KERNEL`: `general`, `avx2`, `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::General => "general",
            KernelPath::Avx2 => "avx2",
            KernelPath::Avx512 => "avx512",
        }
    }

    fn from_u8(v: u8) -> KernelPath {
        match v {
            0 => KernelPath::General,
            1 => KernelPath::Avx2,
            _ => KernelPath::Avx512,
        }
    }
}

/// The widest version this CPU runs.
pub fn detected_kernel_path() -> KernelPath {
    #[cfg(target_arch = "x86_64")]
    {
        static DETECTED: std::sync::OnceLock<KernelPath> = std::sync::OnceLock::new();
        *DETECTED.get_or_init(|| {
            if std::arch::is_x86_feature_detected!("avx512f") {
                KernelPath::Avx512
            } else if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                KernelPath::Avx2
            } else {
                KernelPath::General
            }
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        KernelPath::General
    }
}

/// The cap on the version (`u8::MAX`: not read yet from `INBETWEEN_KERNEL`).
static CAP: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(u8::MAX);

/// The version that runs: the widest this CPU has, at most the cap ([`cap_kernel_path`], else
/// the environment variable `INBETWEEN_KERNEL` = `general`, `avx2` or `avx512`, read once; an
/// unknown value caps nothing).
pub fn kernel_path() -> KernelPath {
    use std::sync::atomic::Ordering;
    let mut cap = CAP.load(Ordering::Relaxed);
    if cap == u8::MAX {
        let from_env = match std::env::var("INBETWEEN_KERNEL").as_deref() {
            Ok("general") => KernelPath::General,
            Ok("avx2") => KernelPath::Avx2,
            _ => KernelPath::Avx512,
        };
        // A cap set meanwhile by `cap_kernel_path` wins.
        let _ = CAP.compare_exchange(
            u8::MAX,
            from_env as u8,
            Ordering::Relaxed,
            Ordering::Relaxed,
        );
        cap = CAP.load(Ordering::Relaxed);
    }
    detected_kernel_path().min(KernelPath::from_u8(cap))
}

/// Caps the version that runs from now on (a benchmark's or a test's choice; the versions give
/// the same values bit for bit, so a model frozen under one cap runs under another). A model
/// frozen with the cap at `General` has no packed weights and keeps to gemm.
pub fn cap_kernel_path(cap: KernelPath) {
    CAP.store(cap as u8, std::sync::atomic::Ordering::Relaxed);
}

/// A weight `[out, in]` as panels of 64 columns, in one of two layouts: rows of the panel
/// (value `(o, i)` at `(o / 64) * 64 * in + i * 64 + o % 64`, the AVX-512 kernel's: one 256-byte
/// row per input) or four parts of 16 columns, each `[in, 16]` in turn (value `(o, i)` at
/// `(o / 64) * 64 * in + (o % 64 / 16) * 16 * in + i * 16 + o % 16`, the AVX2 kernel's: each of
/// its tiles reads one contiguous stream). Zero past `out` in the last panel.
#[derive(Debug)]
pub struct PackedWeight {
    in_dim: usize,
    out_dim: usize,
    /// The layout of parts of 16 columns.
    parts: bool,
    panels: Vec<f32>,
}

impl PackedWeight {
    /// Whether this CPU runs the kernel: [`kernel_path`] is AVX-512 or AVX2.
    pub fn available() -> bool {
        kernel_path() != KernelPath::General
    }

    /// Packs a row-major `[out, in]` weight in the layout of the kernel that runs now
    /// ([`kernel_path`]), so that a process capped to AVX2 on an AVX-512 CPU
    /// (`INBETWEEN_KERNEL=avx2`) runs the AVX2 kernel on its own layout, as an AVX2 CPU does.
    pub fn new(weight: &[f32], out_dim: usize, in_dim: usize) -> PackedWeight {
        Self::with_layout(weight, out_dim, in_dim, kernel_path() != KernelPath::Avx512)
    }

    /// Packs a row-major `[out, in]` weight in rows of the panel, or in parts of 16 columns
    /// when `parts`.
    pub fn with_layout(weight: &[f32], out_dim: usize, in_dim: usize, parts: bool) -> PackedWeight {
        assert_eq!(weight.len(), out_dim * in_dim, "packed weight: size");
        let n_panels = out_dim.div_ceil(PANEL);
        let mut panels = vec![0.0; n_panels * PANEL * in_dim];
        for o in 0..out_dim {
            let (panel, column) = (o / PANEL, o % PANEL);
            let (base, stride) = if parts {
                let (part, lane) = (column / AVX2_COLUMNS, column % AVX2_COLUMNS);
                (
                    panel * PANEL * in_dim + part * AVX2_COLUMNS * in_dim + lane,
                    AVX2_COLUMNS,
                )
            } else {
                (panel * PANEL * in_dim + column, PANEL)
            };
            for i in 0..in_dim {
                panels[base + i * stride] = weight[o * in_dim + i];
            }
        }
        PackedWeight {
            in_dim,
            out_dim,
            parts,
            panels,
        }
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.in_dim
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// Panels of 64 output columns.
    pub fn n_panels(&self) -> usize {
        self.out_dim.div_ceil(PANEL)
    }
}

/// `x[rows, in] · Wᵀ + bias`, through a ReLU when `relu`, as a fresh row-major `[rows, out]`.
/// Panels are shared out between threads when the product is large enough (as
/// `ops::gemm_blocks` shares columns). Panics if [`PackedWeight::available`] is false.
pub fn dense(x: &[f32], w: &PackedWeight, bias: &[f32], relu: bool) -> Vec<f32> {
    dense_at(kernel_path(), x, w, bias, relu)
}

/// [`dense`] with the given version of the kernel. Panics if it is `General` or wider than this
/// CPU runs.
fn dense_at(path: KernelPath, x: &[f32], w: &PackedWeight, bias: &[f32], relu: bool) -> Vec<f32> {
    assert!(
        path <= detected_kernel_path(),
        "packed dense: {} is not on this CPU",
        path.name()
    );
    assert!(
        path != KernelPath::General,
        "packed dense: needs AVX-512 or AVX2 with FMA"
    );
    let (k, out) = (w.in_dim, w.out_dim);
    assert!(
        k > 0 && x.len().is_multiple_of(k) && bias.len() == out,
        "packed dense: sizes"
    );
    let rows = x.len() / k;
    let mut y: Vec<f32> = Vec::with_capacity(rows * out);
    let y_ptr = crate::ops::SharedMut(y.as_mut_ptr());
    let n_panels = w.n_panels();
    let threads = if crate::ops::may_parallelise() && rows * out * k >= crate::ops::GEMM_SPLIT_MIN {
        crate::ops::num_threads().min(n_panels).max(1)
    } else {
        1
    };
    let per = n_panels.div_ceil(threads);
    let blocks: Vec<(usize, usize)> = (0..n_panels)
        .step_by(per.max(1))
        .map(|p| (p, (p + per).min(n_panels)))
        .collect();
    let block = |&(first, end): &(usize, usize)| {
        for panel in first..end {
            // Safety: the asserts above checked the kernel and the sizes; this block writes only
            // the columns of its own panels, of every row of `y`, which has room for `[rows, out]`.
            unsafe { dense_panel(path, x, rows, w, panel, bias, relu, { y_ptr }.0) };
        }
    };
    if blocks.len() > 1 {
        use rayon::prelude::*;
        blocks.par_iter().for_each(block);
    } else {
        blocks.iter().for_each(block);
    }
    // Safety: the panels cover every column and every row was stored.
    unsafe { y.set_len(rows * out) };
    y
}

/// One panel's columns (`panel * 64..`) of `x[rows, in] · Wᵀ + bias` (through a ReLU when
/// `relu`), written into the row-major `[rows, out]` output `y`: the part of [`dense`] that one
/// task of a caller's own schedule computes.
///
/// # Safety
///
/// `path` is not `General` and at most [`detected_kernel_path`]; `x` holds `rows * in` values,
/// `bias` `out` values, `y` has room for `[rows, out]`, `panel < out.div_ceil(64)`, and no other
/// thread touches this panel's columns of `y` meanwhile.
#[allow(clippy::too_many_arguments)]
pub unsafe fn dense_panel(
    path: KernelPath,
    x: &[f32],
    rows: usize,
    w: &PackedWeight,
    panel: usize,
    bias: &[f32],
    relu: bool,
    y: *mut f32,
) {
    debug_assert!(x.len() == rows * w.in_dim && bias.len() == w.out_dim);
    #[cfg(target_arch = "x86_64")]
    match path {
        // Weights in parts (packed for the AVX2 kernel) go to it on any CPU that has AVX-512.
        KernelPath::Avx512 if !w.parts => panel_all_rows_avx512(x, rows, w, panel, bias, relu, y),
        KernelPath::Avx512 | KernelPath::Avx2 => {
            panel_all_rows_avx2(x, rows, w, panel, bias, relu, y)
        }
        KernelPath::General => unreachable!("packed dense: no kernel on this CPU"),
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (path, x, rows, w, panel, bias, relu, y);
}

/// Depth of a block of the input (64 x 128 weights, 32 KiB, stay in the first-level cache while
/// every tile of rows passes over them).
const DEPTH_BLOCK: usize = 128;

/// gemm's depth block for these products on this machine (`gemm_common::cache::kernel_params`:
/// at least 512, at most the depth, evenly split): its sums restart from zero every this many
/// inputs and are added to the output. This kernel does the same, so that it computes gemm's
/// values bit for bit (a test checks it); only the feed-forward's second layer (1,024 inputs) is
/// deeper than one block.
const SUM_BLOCK: usize = 512;

/// One panel's columns of every row.
///
/// Within a sum block ([`SUM_BLOCK`]) the input is taken in blocks of [`DEPTH_BLOCK`]; between
/// them each tile's accumulators are stored in `y` and loaded again, which leaves each output's
/// chain of fused multiply-adds in input order (the stored values are exact). After a sum block
/// that is not the last, its values are added to a running total.
///
/// `tile(n, args, block)` computes `n` rows (at most [`TILE_ROWS`]) of the panel over one block.
///
/// # Safety
///
/// `tile` is safe to call on this CPU with arguments as documented at [`tile_avx512`]; `x` holds
/// `[rows, w.in_dim]`, `y` has room for `[rows, w.out_dim]`, and nothing else writes this
/// panel's columns meanwhile.
#[inline(always)]
unsafe fn panel_all_rows(
    (x, rows): (&[f32], usize),
    w: &PackedWeight,
    panel: usize,
    (bias, relu): (&[f32], bool),
    y: *mut f32,
    tile: impl Fn(usize, TileArgs, Block),
) {
    let k = w.in_dim;
    let out = w.out_dim;
    let weights = w.panels.as_ptr().add(panel * PANEL * k);
    let col0 = panel * PANEL;
    let valid = (out - col0).min(PANEL);
    let bias = &bias[col0..col0 + valid];
    // `[rows, 64]`: the sum of the finished sum blocks (only for inputs deeper than one).
    let mut total: Vec<f32> = if k > SUM_BLOCK {
        vec![0.0; rows * PANEL]
    } else {
        Vec::new()
    };
    let n_sums = k.div_ceil(SUM_BLOCK);
    for s in 0..n_sums {
        let sum_start = s * SUM_BLOCK;
        let sum_end = (sum_start + SUM_BLOCK).min(k);
        let final_sum = s + 1 == n_sums;
        let mut depth = sum_start;
        while depth < sum_end {
            let len = (sum_end - depth).min(DEPTH_BLOCK);
            let block = Block {
                depth,
                len,
                first: depth == sum_start,
                last: final_sum && depth + len == sum_end,
                total: (final_sum && s > 0).then_some(total.as_ptr()),
            };
            let mut row = 0;
            while row < rows {
                let n = (rows - row).min(TILE_ROWS);
                let args = TileArgs {
                    xs: x.as_ptr().add(row * k),
                    k,
                    weights,
                    bias,
                    relu,
                    w_stride: PANEL,
                    ys: y.add(row * out + col0),
                    y_stride: out,
                    valid,
                    // The first tile of each block fetches the next block of the same sum
                    // block or the next one (no further: its rows lie inside the panel).
                    prefetch: if row == 0 && depth + len < k {
                        (
                            weights.add((depth + len) * PANEL),
                            (k - depth - len).min(DEPTH_BLOCK),
                        )
                    } else {
                        (std::ptr::null(), 0)
                    },
                };
                let block = Block {
                    total: block.total.map(|t| t.add(row * PANEL)),
                    ..block
                };
                tile(n, args, block);
                row += n;
            }
            depth += len;
        }
        if !final_sum {
            // gemm's `dst = dst + block`: the block's sums added to the running total.
            for r in 0..rows {
                for c in 0..valid {
                    let v = *y.add(r * out + col0 + c);
                    let t = &mut total[r * PANEL + c];
                    *t = if s == 0 { v } else { *t + v };
                }
            }
        }
    }
}

/// [`panel_all_rows`] with the AVX-512 tile.
///
/// # Safety
///
/// AVX-512 F is available; otherwise as [`panel_all_rows`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn panel_all_rows_avx512(
    x: &[f32],
    rows: usize,
    w: &PackedWeight,
    panel: usize,
    bias: &[f32],
    relu: bool,
    y: *mut f32,
) {
    panel_all_rows((x, rows), w, panel, (bias, relu), y, |n, args, block| {
        // Safety: as this function's.
        unsafe {
            match n {
                6 => tile_avx512::<6>(args, block),
                5 => tile_avx512::<5>(args, block),
                4 => tile_avx512::<4>(args, block),
                3 => tile_avx512::<3>(args, block),
                2 => tile_avx512::<2>(args, block),
                _ => tile_avx512::<1>(args, block),
            }
        }
    });
}

/// [`panel_all_rows`] with the AVX2 tile, once per 16 columns of the panel's valid ones.
///
/// # Safety
///
/// AVX2 and FMA are available; otherwise as [`panel_all_rows`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn panel_all_rows_avx2(
    x: &[f32],
    rows: usize,
    w: &PackedWeight,
    panel: usize,
    bias: &[f32],
    relu: bool,
    y: *mut f32,
) {
    let k = w.in_dim;
    panel_all_rows((x, rows), w, panel, (bias, relu), y, |n, args, block| {
        let mut col = 0;
        while col < args.valid {
            let (weights, w_stride, prefetch) = if w.parts {
                // The part's own stream, and the next block of it.
                let weights = args.weights.wrapping_add(col * k);
                let next = block.depth + block.len;
                let prefetch = if args.prefetch.1 > 0 {
                    (
                        weights.wrapping_add(next * AVX2_COLUMNS),
                        (k - next).min(DEPTH_BLOCK),
                    )
                } else {
                    (std::ptr::null(), 0)
                };
                (weights, AVX2_COLUMNS, prefetch)
            } else if col == 0 {
                // One part fetches the next block for the whole panel.
                (args.weights, PANEL, args.prefetch)
            } else {
                (args.weights.wrapping_add(col), PANEL, (std::ptr::null(), 0))
            };
            let part = TileArgs {
                weights,
                w_stride,
                bias: &args.bias[col..],
                ys: args.ys.wrapping_add(col),
                valid: (args.valid - col).min(AVX2_COLUMNS),
                prefetch,
                ..args
            };
            let block = Block {
                total: block.total.map(|t| t.wrapping_add(col)),
                ..block
            };
            // Safety: as this function's; the part's pointers stay inside the panel's rows.
            unsafe {
                match n {
                    6 => tile_avx2::<6>(part, block),
                    5 => tile_avx2::<5>(part, block),
                    4 => tile_avx2::<4>(part, block),
                    3 => tile_avx2::<3>(part, block),
                    2 => tile_avx2::<2>(part, block),
                    _ => tile_avx2::<1>(part, block),
                }
            }
            col += AVX2_COLUMNS;
        }
    });
}

/// The part of the input one pass of a tile covers.
#[derive(Clone, Copy)]
struct Block {
    /// First input index.
    depth: usize,
    /// Input values in the block.
    len: usize,
    /// The first block of a sum block: the accumulators start at zero (else they are loaded
    /// from the output).
    first: bool,
    /// The last block of the product: add the total of the earlier sum blocks (when there are
    /// any), the bias and the ReLU, and store the final values.
    last: bool,
    /// `[R, 64]` (row stride 64) totals of the earlier sum blocks, on the last block.
    total: Option<*const f32>,
}

/// Where one tile reads and writes.
#[derive(Clone, Copy)]
struct TileArgs<'a> {
    /// The tile's first input row (row stride `k`).
    xs: *const f32,
    /// Input width.
    k: usize,
    /// The panel, `[k, 64]` (rows of `w_stride` values: 64, or 16 in parts).
    weights: *const f32,
    /// Values between one input's weights and the next's.
    w_stride: usize,
    /// Bias of the panel's valid columns.
    bias: &'a [f32],
    /// Through a ReLU.
    relu: bool,
    /// The tile's first output value.
    ys: *mut f32,
    /// Output row stride.
    y_stride: usize,
    /// Columns of the panel inside the output (64 but in the last panel).
    valid: usize,
    /// The next block of the panel and its number of input rows, prefetched row by row as this
    /// tile runs (null and 0: none).
    prefetch: (*const f32, usize),
}

/// `R` rows times one panel over one block of the input: `R x 4` accumulators (from zero or
/// from the output), then either a plain store or the final values.
///
/// # Safety
///
/// AVX-512 F is available; `xs` holds `R` rows of `k`, `weights` a panel of `k x 64`, `ys` has
/// room for `R` rows (stride `y_stride`) of `valid <= 64` columns, `bias` holds `valid` values,
/// and `total`, when given, `R` rows of 64.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tile_avx512<const R: usize>(args: TileArgs, block: Block) {
    use std::arch::x86_64::*;
    let TileArgs {
        xs,
        k,
        weights,
        w_stride,
        bias,
        relu,
        ys,
        y_stride,
        valid,
        prefetch,
    } = args;
    let mask_of = |j: usize| -> __mmask16 {
        let start = j * 16;
        if start >= valid {
            0
        } else if valid - start >= 16 {
            0xffff
        } else {
            (1u16 << (valid - start)) - 1
        }
    };
    debug_assert_eq!(w_stride, PANEL);
    let masks = [mask_of(0), mask_of(1), mask_of(2), mask_of(3)];
    let mut acc = [[_mm512_setzero_ps(); 4]; R];
    if !block.first {
        for (r, acc) in acc.iter_mut().enumerate() {
            for (j, a) in acc.iter_mut().enumerate() {
                *a = _mm512_maskz_loadu_ps(masks[j], ys.add(r * y_stride + j * 16));
            }
        }
    }
    for i in block.depth..block.depth + block.len {
        let wp = weights.add(i * PANEL);
        let (next_block, next_rows) = prefetch;
        if i - block.depth < next_rows {
            let next = next_block.add((i - block.depth) * PANEL) as *const i8;
            _mm_prefetch::<_MM_HINT_T0>(next);
            _mm_prefetch::<_MM_HINT_T0>(next.add(64));
            _mm_prefetch::<_MM_HINT_T0>(next.add(128));
            _mm_prefetch::<_MM_HINT_T0>(next.add(192));
        }
        let w = [
            _mm512_loadu_ps(wp),
            _mm512_loadu_ps(wp.add(16)),
            _mm512_loadu_ps(wp.add(32)),
            _mm512_loadu_ps(wp.add(48)),
        ];
        for (r, acc) in acc.iter_mut().enumerate() {
            let b = _mm512_set1_ps(*xs.add(r * k + i));
            for (a, w) in acc.iter_mut().zip(&w) {
                *a = _mm512_fmadd_ps(*w, b, *a);
            }
        }
    }
    let zero = _mm512_setzero_ps();
    for (r, acc) in acc.iter().enumerate() {
        let dst = ys.add(r * y_stride);
        for (j, a) in acc.iter().enumerate() {
            if masks[j] == 0 {
                break;
            }
            let mut v = *a;
            if block.last {
                if let Some(total) = block.total {
                    v = _mm512_add_ps(
                        _mm512_maskz_loadu_ps(masks[j], total.add(r * PANEL + j * 16)),
                        v,
                    );
                }
                v = _mm512_add_ps(
                    v,
                    _mm512_maskz_loadu_ps(masks[j], bias.as_ptr().add(j * 16)),
                );
                if relu {
                    v = _mm512_max_ps(v, zero);
                }
            }
            _mm512_mask_storeu_ps(dst.add(j * 16), masks[j], v);
        }
    }
}

/// [`tile_avx512`]'s work on 16 columns with AVX2: `R x 2` accumulators of 8 lanes, the same
/// chain of fused multiply-adds for each output, so the same values bit for bit.
///
/// # Safety
///
/// AVX2 and FMA are available; `xs` holds `R` rows of `k`, `weights` points at the part's first
/// column, `k` rows of `w_stride` values (a panel's rows of 64, or a part's of 16), `ys` has room
/// for `R` rows (stride `y_stride`) of `valid <= 16` columns, `bias` holds at least `valid` values, and `total`, when given, points at
/// the part's first column of `R` rows of 64.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile_avx2<const R: usize>(args: TileArgs, block: Block) {
    use std::arch::x86_64::*;
    let TileArgs {
        xs,
        k,
        weights,
        w_stride,
        bias,
        relu,
        ys,
        y_stride,
        valid,
        prefetch,
    } = args;
    debug_assert!(valid > 0 && valid <= AVX2_COLUMNS && bias.len() >= valid);
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    // Lane masks of the two vectors (all set: a full vector) and how many vectors hold columns.
    let masks = [
        _mm256_cmpgt_epi32(_mm256_set1_epi32(valid as i32), lanes),
        _mm256_cmpgt_epi32(_mm256_set1_epi32(valid as i32 - 8), lanes),
    ];
    let full = [valid >= 8, valid >= 16];
    let vectors = valid.div_ceil(8);
    let load = |p: *const f32, j: usize| {
        if full[j] {
            _mm256_loadu_ps(p)
        } else {
            _mm256_maskload_ps(p, masks[j])
        }
    };
    let mut acc = [[_mm256_setzero_ps(); 2]; R];
    if !block.first {
        for (r, acc) in acc.iter_mut().enumerate() {
            for (j, a) in acc.iter_mut().enumerate().take(vectors) {
                *a = load(ys.add(r * y_stride + j * 8), j);
            }
        }
    }
    for i in block.depth..block.depth + block.len {
        let wp = weights.add(i * w_stride);
        let (next_block, next_rows) = prefetch;
        if i - block.depth < next_rows {
            // The next block's row of this input: 4 lines of a panel's row, 1 of a part's.
            let next = next_block.add((i - block.depth) * w_stride) as *const i8;
            for line in 0..w_stride / 16 {
                _mm_prefetch::<_MM_HINT_T0>(next.add(line * 64));
            }
        }
        let w = [_mm256_loadu_ps(wp), _mm256_loadu_ps(wp.add(8))];
        for (r, acc) in acc.iter_mut().enumerate() {
            let b = _mm256_broadcast_ss(&*xs.add(r * k + i));
            for (a, w) in acc.iter_mut().zip(&w) {
                *a = _mm256_fmadd_ps(*w, b, *a);
            }
        }
    }
    let zero = _mm256_setzero_ps();
    for (r, acc) in acc.iter().enumerate() {
        let dst = ys.add(r * y_stride);
        for (j, a) in acc.iter().enumerate().take(vectors) {
            let mut v = *a;
            if block.last {
                if let Some(total) = block.total {
                    v = _mm256_add_ps(load(total.add(r * PANEL + j * 8), j), v);
                }
                v = _mm256_add_ps(v, load(bias.as_ptr().add(j * 8), j));
                if relu {
                    v = _mm256_max_ps(v, zero);
                }
            }
            if full[j] {
                _mm256_storeu_ps(dst.add(j * 8), v);
            } else {
                _mm256_maskstore_ps(dst.add(j * 8), masks[j], v);
            }
        }
    }
}

/// A frozen dense layer as a candle op on `[..., in]` inputs (forward only).
pub struct PackedLinearOp {
    /// The packed `[out, in]` weight.
    pub weight: std::sync::Arc<PackedWeight>,
    /// The `out` biases.
    pub bias: std::sync::Arc<Vec<f32>>,
    /// Whether a ReLU follows.
    pub relu: bool,
}

impl candle_core::CustomOp1 for PackedLinearOp {
    fn name(&self) -> &'static str {
        "packed-linear"
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let candle_core::CpuStorage::F32(data) = storage else {
            candle_core::bail!("packed-linear: only f32 is supported");
        };
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("packed-linear: the input must be contiguous");
        };
        let dims = layout.shape().dims();
        if dims.last() != Some(&self.weight.in_dim) {
            candle_core::bail!(
                "packed-linear: input {:?}, weight of {} inputs",
                dims,
                self.weight.in_dim
            );
        }
        let y = dense(&data[start..end], &self.weight, &self.bias, self.relu);
        let mut out_dims = dims.to_vec();
        if let Some(last) = out_dims.last_mut() {
            *last = self.weight.out_dim;
        }
        Ok((
            candle_core::CpuStorage::F32(y),
            candle_core::Shape::from(out_dims),
        ))
    }
}

#[cfg(test)]
mod tests;
