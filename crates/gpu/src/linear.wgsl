// y[m, n] = sum_k x[m, k] * w[n, k] + b[n], then the ReLU when flags asks for it: the encoder's
// linear layers (candle's `Linear` layout, the weight row-major with one row per output). One invocation per output value;
// each 16 x 16 workgroup stages 16-wide slices of x's rows and w's rows in shared memory.

struct Dims {
    m: u32,
    k: u32,
    n: u32,
    // bit 0: add the bias; bit 1: the ReLU.
    flags: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;
@group(0) @binding(4) var<uniform> dims: Dims;

const TILE: u32 = 16u;

var<workgroup> x_tile: array<array<f32, 16>, 16>;
var<workgroup> w_tile: array<array<f32, 16>, 16>;

@compute @workgroup_size(16, 16, 1)
fn main(
    @builtin(global_invocation_id) global: vec3<u32>,
    @builtin(local_invocation_id) local: vec3<u32>,
    @builtin(workgroup_id) group: vec3<u32>,
) {
    // global.x runs over the outputs' columns (n), global.y over their rows (m).
    let row = group.y * TILE + local.y;
    let col = group.x * TILE + local.x;
    var sum = 0.0;
    let tiles = (dims.k + TILE - 1u) / TILE;
    for (var t = 0u; t < tiles; t = t + 1u) {
        let kk = t * TILE + local.x;
        // x_tile[r][c]: x[row r of the group, k = t*16 + c].
        if (row < dims.m && kk < dims.k) {
            x_tile[local.y][local.x] = x[row * dims.k + kk];
        } else {
            x_tile[local.y][local.x] = 0.0;
        }
        // w_tile[c][r]: w[column c of the group, k = t*16 + r], loaded by (local.y = c, local.x = r).
        let wcol = group.x * TILE + local.y;
        if (wcol < dims.n && kk < dims.k) {
            w_tile[local.y][local.x] = w[wcol * dims.k + kk];
        } else {
            w_tile[local.y][local.x] = 0.0;
        }
        workgroupBarrier();
        for (var i = 0u; i < TILE; i = i + 1u) {
            sum = sum + x_tile[local.y][i] * w_tile[local.x][i];
        }
        workgroupBarrier();
    }
    if (row < dims.m && col < dims.n) {
        if ((dims.flags & 1u) != 0u) {
            sum = sum + b[col];
        }
        if ((dims.flags & 2u) != 0u) {
            sum = max(sum, 0.0);
        }
        y[row * dims.n + col] = sum;
    }
}
