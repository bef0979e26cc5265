// LayerNorm over rows: one workgroup of 64 per row, two-pass mean/variance in workgroup memory.
// CPU twin: nn::layernorm::layernorm_cpu.

@group(0) @binding(0) var<uniform> p: LayerNormParams;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<storage, read_write> w: array<f32>;
@group(0) @binding(4) var<storage, read_write> b: array<f32>;

var<workgroup> red: array<f32, 64>;

fn reduce(lid: u32, v: f32) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s /= 2u) {
        if (lid < s) {
            red[lid] += red[lid + s];
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

@compute @workgroup_size(64, 1, 1)
fn layernorm(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let row = wg.x + wg.y * 65535u;
    if (row >= p.rows) {
        return;
    }
    let lid = lid3.x;
    let xi = p.in_off + row * p.in_stride;
    let yi = p.out_off + row * p.out_stride;
    var s = 0.0;
    for (var j = lid; j < p.dim; j += 64u) {
        s += x[xi + j];
    }
    let mean = reduce(lid, s) / f32(p.dim);
    var v = 0.0;
    for (var j = lid; j < p.dim; j += 64u) {
        let d = x[xi + j] - mean;
        v += d * d;
    }
    let inv = 1.0 / sqrt(reduce(lid, v) / f32(p.dim) + p.eps);
    for (var j = lid; j < p.dim; j += 64u) {
        y[yi + j] = (x[xi + j] - mean) * inv * w[j] + b[j];
    }
}
