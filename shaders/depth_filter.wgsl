// 3×3 median of each depth pixel's valid neighbours (finite, > 0), coordinates clamped at the
// border; the mean of the two middle values for an even count, 0 when none is valid.
// CPU twin: depth_filter::median3_cpu. Depth is read as bits: WGSL may assume no NaN/Inf.
// (`src` is read_write only because the pool is one buffer: read-only and read-write bindings
// of one buffer in one dispatch conflict.)

@group(0) @binding(0) var<uniform> cam: CameraParams;
@group(0) @binding(1) var<storage, read_write> src_bits: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(16, 16, 1)
fn depth_median3(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = i32(gid.x);
    let y = i32(gid.y);
    let w = i32(cam.width);
    let h = i32(cam.height);
    if (x >= w || y >= h) {
        return;
    }
    var v: array<f32, 9>;
    var n = 0u;
    for (var dy = -1; dy <= 1; dy++) {
        let yy = clamp(y + dy, 0, h - 1);
        for (var dx = -1; dx <= 1; dx++) {
            let xx = clamp(x + dx, 0, w - 1);
            let bits = src_bits[yy * w + xx];
            let d = bitcast<f32>(bits);
            if (is_finite_bits(bits) && d > 0.0) {
                // Insertion into the sorted prefix.
                var k = n;
                while (k > 0u && v[k - 1u] > d) {
                    v[k] = v[k - 1u];
                    k -= 1u;
                }
                v[k] = d;
                n += 1u;
            }
        }
    }
    var out = 0.0;
    if (n > 0u) {
        if ((n & 1u) == 1u) {
            out = v[n / 2u];
        } else {
            out = 0.5 * (v[n / 2u - 1u] + v[n / 2u]);
        }
    }
    dst[u32(y * w + x)] = out;
}
