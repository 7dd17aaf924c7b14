// Multi-head self-attention of packed [B*T, 3d] queries, keys and values (per token: all query
// heads, then the key heads, then the value heads, as the CPU kernel packs them) into the
// [B*T, d] context: softmax(q k^T / sqrt(dh)) v per sequence and head. One invocation per token
// and head, the softmax taken online (a running maximum and sum), the head's context in
// registers (dh at most 128).

struct Params {
    batch: u32,
    tokens: u32,
    heads: u32,
    d: u32,
}

@group(0) @binding(0) var<storage, read> qkv: array<f32>;
@group(0) @binding(1) var<storage, read_write> context: array<f32>;
@group(0) @binding(2) var<uniform> params: Params;

const MAX_HEAD: u32 = 128u;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) global: vec3<u32>) {
    let heads = params.heads;
    let t = params.tokens;
    let d = params.d;
    let item = global.x;
    if (item >= params.batch * t * heads) {
        return;
    }
    let row = item / heads;
    let h = item % heads;
    let dh = d / heads;
    let first = (row / t) * t;
    let q = row * 3u * d + h * dh;
    let scale = 1.0 / sqrt(f32(dh));
    var acc: array<f32, 128>;
    for (var i = 0u; i < dh; i = i + 1u) {
        acc[i] = 0.0;
    }
    var running_max = -3.0e38;
    var running_sum = 0.0;
    for (var j = 0u; j < t; j = j + 1u) {
        let key = (first + j) * 3u * d + d + h * dh;
        let value = key + d;
        var score = 0.0;
        for (var i = 0u; i < dh; i = i + 1u) {
            score = score + qkv[q + i] * qkv[key + i];
        }
        score = score * scale;
        let new_max = max(running_max, score);
        let correction = exp(running_max - new_max);
        let weight = exp(score - new_max);
        running_sum = running_sum * correction + weight;
        for (var i = 0u; i < dh; i = i + 1u) {
            acc[i] = acc[i] * correction + weight * qkv[value + i];
        }
        running_max = new_max;
    }
    let out = row * d + h * dh;
    for (var i = 0u; i < dh; i = i + 1u) {
        context[out + i] = acc[i] / running_sum;
    }
}
