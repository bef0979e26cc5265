// In-place row softmax (max-subtracted): one workgroup of 64 per row. CPU twin: softmax_row.

@group(0) @binding(0) var<uniform> p: SoftmaxParams;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;

var<workgroup> red: array<f32, 64>;

@compute @workgroup_size(64, 1, 1)
fn softmax(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let row = wg.x + wg.y * 65535u;
    if (row >= p.rows) {
        return;
    }
    let lid = lid3.x;
    let base = row * p.stride;
    var m = -3.0e38;
    for (var j = lid; j < p.len; j += 64u) {
        m = max(m, x[base + j]);
    }
    red[lid] = m;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s /= 2u) {
        if (lid < s) {
            red[lid] = max(red[lid], red[lid + s]);
        }
        workgroupBarrier();
    }
    m = red[0];
    workgroupBarrier();
    var sum = 0.0;
    for (var j = lid; j < p.len; j += 64u) {
        let e = exp(x[base + j] - m);
        x[base + j] = e;
        sum += e;
    }
    red[lid] = sum;
    workgroupBarrier();
    for (var s = 32u; s > 0u; s /= 2u) {
        if (lid < s) {
            red[lid] += red[lid + s];
        }
        workgroupBarrier();
    }
    let inv = 1.0 / red[0];
    for (var j = lid; j < p.len; j += 64u) {
        x[base + j] *= inv;
    }
}
