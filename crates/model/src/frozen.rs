//! Inference of a frozen encoder's layer stack at small batches as one schedule of phases.
//!
//! On the candle path every kernel is its own parallel region: at batch 1 rayon wakes the other
//! thread for each product and puts it back to sleep after, and in a profile of One-token calls
//! a fifth of the samples were the kernel's futex and scheduler paths. Here the whole stack is
//! one plan: per layer the query/key/value product, attention, the output product, add + norm,
//! the two feed-forward products and add + norm, each phase cut into chunks (a panel of 64
//! output columns, a head, a block of rows). Threads claim chunks in order from one counter and
//! wait, spinning, only for the phases before; the calling thread can finish the plan alone, so
//! a helper that starts late (or never) costs nothing but its share. Each chunk runs the kernel
//! the candle path runs, on the same values: the outputs are the same bit for bit (tested).

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};

use kernels::packed::{dense_panel, PackedWeight};

/// Runs `work(phase, chunk)` for every chunk of every phase (`chunks[phase]` of them), a phase's
/// chunks only after every chunk of the phases before it has finished, on the calling thread and
/// on up to `helpers` tasks of rayon's pool.
///
/// Chunks are claimed in order; a thread waits only for the phase before its chunk's, which the
/// threads working on it finish: no chunk of a phase completes before every earlier chunk has,
/// so the count of finished chunks tells when a phase may start.
pub(crate) fn run_phases(chunks: &[usize], helpers: usize, work: impl Fn(usize, usize) + Sync) {
    let mut starts = Vec::with_capacity(chunks.len() + 1);
    let mut total = 0;
    for &n in chunks {
        starts.push(total);
        total += n;
    }
    starts.push(total);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let worker = || loop {
        let claimed = next.fetch_add(1, Ordering::Relaxed);
        if claimed >= total {
            break;
        }
        // The chunk's phase: the last one starting at or before it (empty phases share a start).
        let phase = starts.partition_point(|&s| s <= claimed) - 1;
        wait_until(&done, starts[phase]);
        // Counted as finished even if `work` panics, so that no thread waits for it forever
        // (rayon's scope then passes the panic on).
        let _finished = Finished(&done);
        work(phase, claimed - starts[phase]);
    };
    if helpers == 0 || total < 2 {
        worker();
        return;
    }
    rayon::in_place_scope(|scope| {
        for _ in 0..helpers {
            scope.spawn(|_| worker());
        }
        worker();
        // A helper may still be on its last chunk: wait for it here, spinning, rather than in
        // the scope, which may put this thread to sleep.
        wait_until(&done, total);
    });
}

/// Spins until `count` reaches `target`, yielding the core once the wait passes
/// [`SPIN_LIMIT`] (a thread it waits for may be off its core when there are more threads than
/// cores).
fn wait_until(count: &AtomicUsize, target: usize) {
    let mut spins = 0u32;
    let mut since: Option<std::time::Instant> = None;
    while count.load(Ordering::Acquire) < target {
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(64) {
            let start = *since.get_or_insert_with(std::time::Instant::now);
            if start.elapsed() > SPIN_LIMIT {
                std::thread::yield_now();
                continue;
            }
        }
        std::hint::spin_loop();
    }
}

/// Longer than a wait at a phase boundary takes when both threads have a core (at batch 1 the
/// helper waited about 40 us in all per call, over some 80 chunks).
const SPIN_LIMIT: std::time::Duration = std::time::Duration::from_micros(50);

/// Adds one to the count of finished chunks when dropped.
struct Finished<'a>(&'a AtomicUsize);

impl Drop for Finished<'_> {
    fn drop(&mut self) {
        self.0.fetch_add(1, Ordering::Release);
    }
}

/// A dense layer packed for [`dense_panel`]: the weight and its bias.
pub(crate) type Dense<'a> = (&'a PackedWeight, &'a [f32]);

/// One post-norm encoder layer's frozen weights (`x = norm1(x + attn(x)); x = norm2(x + ff(x))`).
pub(crate) struct FrozenLayer<'a> {
    pub(crate) qkv: Dense<'a>,
    pub(crate) out: Dense<'a>,
    pub(crate) ff1: Dense<'a>,
    pub(crate) ff2: Dense<'a>,
    /// Weight and bias of the first norm.
    pub(crate) norm1: (&'a [f32], &'a [f32]),
    /// Weight and bias of the second norm.
    pub(crate) norm2: (&'a [f32], &'a [f32]),
    pub(crate) eps: f32,
}

/// Rows per chunk of a layer norm.
const NORM_ROWS: usize = 8;

/// Phases per layer (after the two of the tokens).
const STAGES: usize = 7;

/// Where one layer's phases read and write: offsets into one scratch allocation.
#[derive(Clone, Copy)]
struct Buffers {
    /// `[B*T, 3d]`.
    qkv: usize,
    /// `[B*Q, d]`: attention context.
    context: usize,
    /// `[B*Q, d]`: the output product.
    attended: usize,
    /// `[B*Q, d]`: after the first norm.
    x1: usize,
    /// `[B*Q, d_ff]`.
    hidden: usize,
    /// `[B*Q, d]`.
    ff: usize,
    /// `[B*Q, d]`: the layer's output.
    x2: usize,
}

/// A raw pointer to the scratch allocation that may cross threads (each chunk writes its own
/// block, and reads only blocks that earlier phases finished).
#[derive(Clone, Copy)]
struct Scratch(*mut f32);
// Safety: see the type's comment; `run_phases` orders the phases.
unsafe impl Send for Scratch {}
unsafe impl Sync for Scratch {}

/// The input side of the encoder: the frame tokens' layer and the values added to every token.
pub(crate) struct Embedding<'a> {
    /// `[b*40, frame_width]` frame values.
    pub(crate) frames: &'a [f32],
    /// The frame tokens' dense layer.
    pub(crate) frame_in: Dense<'a>,
    /// `[40, d]`: added to each sequence's frame tokens (position, type, mask).
    pub(crate) frame_add: &'a [f32],
    /// The morphology tokens, when the design has them: their dense layer's outputs
    /// `[b*n_morph, d]` and the `[n_morph, d]` values added to them (position, type).
    pub(crate) morph: Option<(&'a [f32], &'a [f32])>,
}

/// The encoder from its frame values to the head's outputs on the tokens `last_queries` of each
/// sequence (`[b * last_queries.len(), n_out]`, before the base curve): the frame layer, the
/// tokens (frames, then morphology), every layer (the last on `last_queries` only, every token
/// still serving as key and value), the head. Every product must be one the packed kernel takes
/// (`kernels::packed::handles`), and the CPU must run the packed kernel
/// (`kernels::packed::PackedWeight::available`).
pub(crate) fn forward(
    embedding: &Embedding,
    layers: &[FrozenLayer],
    head: Dense,
    heads: usize,
    (b, t): (usize, usize),
    last_queries: Range<usize>,
    helpers: usize,
) -> Vec<f32> {
    let (plan, size) = Plan::new(embedding, layers, head, heads, (b, t), last_queries);
    let mut scratch: Vec<f32> = Vec::with_capacity(size);
    let base = Scratch(scratch.as_mut_ptr());
    run_phases(&plan.chunks(), helpers, |phase, chunk| {
        let ptr = { base }.0;
        // Safety: each buffer is read only after the phase that writes it has finished
        // (`run_phases`), in full (every panel, head, sequence and block of rows of it), and
        // each chunk writes a block no other chunk of its phase writes.
        unsafe { plan.run(ptr, phase, chunk) }
    });
    // Safety: the head's phase wrote its output in full.
    unsafe { std::slice::from_raw_parts(base.0.add(plan.out), plan.head_rows * plan.n_out) }
        .to_vec()
}

/// One frozen pass: its weights, its shapes, and where in the scratch allocation each phase
/// reads and writes.
struct Plan<'p, 'a> {
    embedding: &'p Embedding<'a>,
    layers: &'p [FrozenLayer<'a>],
    head: Dense<'a>,
    /// One version of the kernel for the whole pass (the cap may change meanwhile).
    path: kernels::packed::KernelPath,
    heads: usize,
    b: usize,
    t: usize,
    d: usize,
    d_ff: usize,
    n_out: usize,
    last_queries: Range<usize>,
    /// `[b*40, d]`: the frame layer's output.
    embedded: usize,
    /// `[b*t, d]`: the tokens before the first layer.
    tokens: usize,
    buffers: Vec<Buffers>,
    /// `[head_rows, n_out]`: the head's output.
    out: usize,
    head_rows: usize,
}

impl<'p, 'a> Plan<'p, 'a> {
    /// Checks the sizes and lays out one allocation for every buffer (each written by a phase
    /// before it is read); returns the plan and the allocation's length.
    fn new(
        embedding: &'p Embedding<'a>,
        layers: &'p [FrozenLayer<'a>],
        head: Dense<'a>,
        heads: usize,
        (b, t): (usize, usize),
        last_queries: Range<usize>,
    ) -> (Self, usize) {
        let path = kernels::packed::kernel_path();
        assert!(
            path != kernels::packed::KernelPath::General,
            "frozen forward: needs the packed kernel (AVX-512, or AVX2 with FMA)"
        );
        let window = tokens::WINDOW;
        let frame_in = embedding.frame_in.0;
        let d = frame_in.out_dim();
        let n_morph = t.saturating_sub(window);
        let d_ff = layers.first().map_or(0, |l| l.ff1.0.out_dim());
        assert!(
            d > 0
                && heads > 0
                && d.is_multiple_of(heads)
                && t >= window
                && embedding.frames.len() == b * window * frame_in.in_dim()
                && embedding.frame_add.len() == window * d
                && head.0.in_dim() == d
                && match embedding.morph {
                    Some((values, add)) => {
                        values.len() == b * n_morph * d && add.len() == n_morph * d
                    }
                    None => n_morph == 0,
                },
            "frozen forward: sizes"
        );
        assert!(
            last_queries.end <= t && !last_queries.is_empty(),
            "frozen forward: queries"
        );
        assert!(!layers.is_empty(), "frozen forward: no layers");
        let mut plan = Plan {
            embedding,
            layers,
            head,
            path,
            heads,
            b,
            t,
            d,
            d_ff,
            n_out: head.0.out_dim(),
            head_rows: b * last_queries.len(),
            last_queries,
            embedded: 0,
            tokens: 0,
            buffers: Vec::with_capacity(layers.len()),
            out: 0,
        };
        let mut size = 0;
        let mut take = |len: usize| {
            let offset = size;
            size += len;
            offset
        };
        plan.embedded = take(b * window * d);
        plan.tokens = take(b * t * d);
        for l in 0..layers.len() {
            let rows = b * plan.queries(l).len();
            plan.buffers.push(Buffers {
                qkv: take(b * t * 3 * d),
                context: take(rows * d),
                attended: take(rows * d),
                x1: take(rows * d),
                hidden: take(rows * d_ff),
                ff: take(rows * d),
                x2: take(rows * d),
            });
        }
        plan.out = take(plan.head_rows * plan.n_out);
        (plan, size)
    }

    /// The query tokens of layer `l`: every token, or `last_queries` in the last layer.
    fn queries(&self, l: usize) -> Range<usize> {
        if l + 1 == self.layers.len() {
            self.last_queries.clone()
        } else {
            0..self.t
        }
    }

    /// Chunks per phase: the frame layer, the tokens, each layer's seven, the head.
    fn chunks(&self) -> Vec<usize> {
        let b = self.b;
        let mut chunks = vec![self.embedding.frame_in.0.n_panels(), b];
        for (l, layer) in self.layers.iter().enumerate() {
            let nq = self.queries(l).len();
            chunks.extend([
                layer.qkv.0.n_panels(),
                b * self.heads,
                layer.out.0.n_panels(),
                b * nq.div_ceil(NORM_ROWS),
                layer.ff1.0.n_panels(),
                layer.ff2.0.n_panels(),
                (b * nq).div_ceil(NORM_ROWS),
            ]);
        }
        chunks.push(self.head.0.n_panels());
        chunks
    }

    /// The output of layer `l - 1` (the tokens for the first layer).
    ///
    /// # Safety
    /// `ptr` is the plan's allocation, and the phase that writes that output has finished.
    unsafe fn layer_input(&self, ptr: *mut f32, l: usize) -> &[f32] {
        let (offset, len) = if l == 0 {
            (self.tokens, self.b * self.t * self.d)
        } else {
            (
                self.buffers[l - 1].x2,
                self.b * self.queries(l - 1).len() * self.d,
            )
        };
        unsafe { std::slice::from_raw_parts(ptr.add(offset), len) }
    }

    /// Runs chunk `chunk` of phase `phase`.
    ///
    /// # Safety
    /// `ptr` is the plan's allocation, every phase before `phase` has finished, and no other
    /// thread runs the same chunk.
    unsafe fn run(&self, ptr: *mut f32, phase: usize, chunk: usize) {
        let (b, t, d) = (self.b, self.t, self.d);
        let window = tokens::WINDOW;
        let read =
            |offset: usize, len: usize| unsafe { std::slice::from_raw_parts(ptr.add(offset), len) };
        match phase {
            0 => {
                let (frame_in, frame_bias) = self.embedding.frame_in;
                let frames = self.embedding.frames;
                let dst = unsafe { ptr.add(self.embedded) };
                unsafe {
                    dense_panel(
                        self.path,
                        frames,
                        b * window,
                        frame_in,
                        chunk,
                        frame_bias,
                        false,
                        dst,
                    )
                };
            }
            1 => {
                // Sequence `chunk`: its frame tokens, then its morphology tokens.
                let bi = chunk;
                let dst = unsafe {
                    std::slice::from_raw_parts_mut(ptr.add(self.tokens + bi * t * d), t * d)
                };
                let frames = read(self.embedded + bi * window * d, window * d);
                let (frame_dst, morph_dst) = dst.split_at_mut(window * d);
                for ((y, x), a) in frame_dst
                    .iter_mut()
                    .zip(frames)
                    .zip(self.embedding.frame_add)
                {
                    *y = x + a;
                }
                if let Some((values, add)) = self.embedding.morph {
                    let n_morph = t - window;
                    let values = &values[bi * n_morph * d..(bi + 1) * n_morph * d];
                    for ((y, x), a) in morph_dst.iter_mut().zip(values).zip(add) {
                        *y = x + a;
                    }
                }
            }
            p if p == 2 + STAGES * self.layers.len() => {
                let x = unsafe { self.layer_input(ptr, self.layers.len()) };
                let (w, bias) = self.head;
                let dst = unsafe { ptr.add(self.out) };
                unsafe { dense_panel(self.path, x, self.head_rows, w, chunk, bias, false, dst) };
            }
            p => unsafe { self.layer_stage(ptr, (p - 2) / STAGES, (p - 2) % STAGES, chunk) },
        }
    }

    /// Runs chunk `chunk` of stage `stage` of layer `l`.
    ///
    /// # Safety
    /// As [`Plan::run`].
    unsafe fn layer_stage(&self, ptr: *mut f32, l: usize, stage: usize, chunk: usize) {
        let (b, t, d, path) = (self.b, self.t, self.d, self.path);
        let layer = &self.layers[l];
        let at = self.buffers[l];
        let q = self.queries(l);
        let nq = q.len();
        let rows = b * nq;
        let read =
            |offset: usize, len: usize| unsafe { std::slice::from_raw_parts(ptr.add(offset), len) };
        let write = |offset: usize, len: usize| unsafe {
            std::slice::from_raw_parts_mut(ptr.add(offset), len)
        };
        let input = unsafe { self.layer_input(ptr, l) };
        match stage {
            0 => {
                let (w, bias) = layer.qkv;
                let dst = unsafe { ptr.add(at.qkv) };
                unsafe { dense_panel(path, input, b * t, w, chunk, bias, false, dst) };
            }
            1 => {
                let mut probs = vec![0.0f32; nq * t];
                let heads = self.heads;
                unsafe {
                    kernels::ops::attention_head(
                        ptr.add(at.qkv),
                        (t, heads, d / heads),
                        (q.start, nq),
                        (chunk / heads, chunk % heads),
                        &mut probs,
                        None,
                        ptr.add(at.context),
                    )
                };
            }
            2 => {
                let (w, bias) = layer.out;
                let context = read(at.context, rows * d);
                let dst = unsafe { ptr.add(at.attended) };
                unsafe { dense_panel(path, context, rows, w, chunk, bias, false, dst) };
            }
            3 => {
                // Rows `r0..r1` of sequence `bi`: the input's rows of the queries plus the
                // attention's.
                let blocks = nq.div_ceil(NORM_ROWS);
                let (bi, block) = (chunk / blocks, chunk % blocks);
                let r0 = block * NORM_ROWS;
                let r1 = (r0 + NORM_ROWS).min(nq);
                let x = &input[(bi * t + q.start + r0) * d..(bi * t + q.start + r1) * d];
                let attended = read(at.attended + (bi * nq + r0) * d, (r1 - r0) * d);
                let out = write(at.x1 + (bi * nq + r0) * d, (r1 - r0) * d);
                let (weight, bias) = layer.norm1;
                kernels::simd::layer_norm_rows(x, Some(attended), weight, bias, layer.eps, out);
            }
            4 => {
                let (w, bias) = layer.ff1;
                let x1 = read(at.x1, rows * d);
                let dst = unsafe { ptr.add(at.hidden) };
                unsafe { dense_panel(path, x1, rows, w, chunk, bias, true, dst) };
            }
            5 => {
                let (w, bias) = layer.ff2;
                let hidden = read(at.hidden, rows * self.d_ff);
                let dst = unsafe { ptr.add(at.ff) };
                unsafe { dense_panel(path, hidden, rows, w, chunk, bias, false, dst) };
            }
            _ => {
                let r0 = chunk * NORM_ROWS;
                let r1 = (r0 + NORM_ROWS).min(rows);
                let x1 = read(at.x1 + r0 * d, (r1 - r0) * d);
                let ff = read(at.ff + r0 * d, (r1 - r0) * d);
                let out = write(at.x2 + r0 * d, (r1 - r0) * d);
                let (weight, bias) = layer.norm2;
                kernels::simd::layer_norm_rows(x1, Some(ff), weight, bias, layer.eps, out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_run_in_order_and_every_chunk_once() {
        // Each chunk records the number of chunks finished before it started; a chunk of phase p
        // must see every chunk of the phases before it finished.
        let chunks = [3, 0, 5, 1, 7, 2];
        let starts: Vec<usize> = chunks
            .iter()
            .scan(0, |s, &n| {
                let start = *s;
                *s += n;
                Some(start)
            })
            .collect();
        let total: usize = chunks.iter().sum();
        for helpers in [0, 1, 3] {
            let finished = AtomicUsize::new(0);
            let seen: Vec<AtomicUsize> = (0..total).map(|_| AtomicUsize::new(usize::MAX)).collect();
            run_phases(&chunks, helpers, |phase, chunk| {
                let before = finished.load(Ordering::SeqCst);
                seen[starts[phase] + chunk].store(before, Ordering::SeqCst);
                // A little work, so that threads overlap.
                let mut x = 1.0f64;
                for i in 0..2_000 {
                    x = (x + i as f64).sqrt();
                }
                std::hint::black_box(x);
                finished.fetch_add(1, Ordering::SeqCst);
            });
            assert_eq!(finished.load(Ordering::SeqCst), total, "helpers {helpers}");
            for (phase, &n) in chunks.iter().enumerate() {
                for chunk in 0..n {
                    let before = seen[starts[phase] + chunk].load(Ordering::SeqCst);
                    assert_ne!(
                        before,
                        usize::MAX,
                        "chunk {chunk} of phase {phase} never ran"
                    );
                    assert!(
                        before >= starts[phase],
                        "helpers {helpers}: chunk {chunk} of phase {phase} started after {before} \
                         finished chunks, before the {} of the earlier phases",
                        starts[phase]
                    );
                }
            }
        }
    }
}
