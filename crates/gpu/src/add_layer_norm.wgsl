// y = layer_norm(x + r) * gamma + beta, per row of d values: the mean and the biased variance
// of the row's sums, eps under the square root (candle's and PyTorch's layer norm). One
// 64-wide workgroup per row; each invocation sums a strided share, the shares reduced in
// shared memory, the variance taken about the mean in a second pass.

struct Params {
    rows: u32,
    d: u32,
    eps: f32,
    pad: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> r: array<f32>;
@group(0) @binding(2) var<storage, read> gamma: array<f32>;
@group(0) @binding(3) var<storage, read> beta: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@group(0) @binding(5) var<uniform> params: Params;

const WIDTH: u32 = 64u;

var<workgroup> partial: array<f32, 64>;

// The sum of every invocation's `value` in the workgroup, seen by all of them.
fn workgroup_sum(lane: u32, value: f32) -> f32 {
    partial[lane] = value;
    workgroupBarrier();
    var stride = WIDTH / 2u;
    while (stride > 0u) {
        if (lane < stride) {
            partial[lane] = partial[lane] + partial[lane + stride];
        }
        workgroupBarrier();
        stride = stride / 2u;
    }
    let total = partial[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(64, 1, 1)
fn main(
    @builtin(local_invocation_id) local: vec3<u32>,
    @builtin(workgroup_id) group: vec3<u32>,
) {
    let row = group.x;
    let lane = local.x;
    let d = params.d;
    let start = row * d;
    var sum = 0.0;
    for (var i = lane; i < d; i = i + WIDTH) {
        sum = sum + x[start + i] + r[start + i];
    }
    let mean = workgroup_sum(lane, sum) / f32(d);
    var squares = 0.0;
    for (var i = lane; i < d; i = i + WIDTH) {
        let centred = x[start + i] + r[start + i] - mean;
        squares = squares + centred * centred;
    }
    let variance = workgroup_sum(lane, squares) / f32(d);
    let scale = 1.0 / sqrt(variance + params.eps);
    for (var i = lane; i < d; i = i + WIDTH) {
        let centred = x[start + i] + r[start + i] - mean;
        y[start + i] = centred * scale * gamma[i] + beta[i];
    }
}
