// u8 RGB (bytes packed 4 per u32) -> antialiased bilinear resize -> ImageNet normalisation,
// written channel-major (3 x dst_h x dst_w). One invocation per output pixel.
// CPU twin: encoder::preprocess::preprocess_cpu (PyTorch's bilinear antialias=True weights).

@group(0) @binding(0) var<uniform> p: PreprocessParams;
@group(0) @binding(1) var<storage, read_write> rgb: array<u32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

fn byte_at(i: u32) -> f32 {
    return f32((rgb[i / 4u] >> ((i % 4u) * 8u)) & 0xffu);
}

// First tap, tap count and 1/sum of weights along one axis.
struct Taps {
    first: u32,
    count: u32,
    center: f32,
    inv: f32,
    norm: f32,
}

fn taps(o: u32, n_in: u32, scale: f32, support: f32) -> Taps {
    var t: Taps;
    t.center = scale * (f32(o) + 0.5);
    t.inv = select(1.0, 1.0 / scale, scale >= 1.0);
    let lo = max(i32(t.center - support + 0.5), 0);
    let hi = max(min(i32(t.center + support + 0.5), i32(n_in)), lo);
    t.first = u32(lo);
    t.count = u32(hi - lo);
    var s = 0.0;
    for (var j = 0u; j < t.count; j++) {
        s += weight(t, j);
    }
    t.norm = select(0.0, 1.0 / s, s > 0.0);
    return t;
}

fn weight(t: Taps, j: u32) -> f32 {
    let x = (f32(t.first + j) - t.center + 0.5) * t.inv;
    return max(1.0 - abs(x), 0.0);
}

@compute @workgroup_size(8, 8, 1)
fn preprocess(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ox = gid.x;
    let oy = gid.y;
    if (ox >= p.dst_w || oy >= p.dst_h) {
        return;
    }
    let tx = taps(ox, p.src_w, p.scale_x, p.support_x);
    let ty = taps(oy, p.src_h, p.scale_y, p.support_y);
    var acc = vec3<f32>(0.0);
    for (var ky = 0u; ky < ty.count; ky++) {
        var row = vec3<f32>(0.0);
        for (var kx = 0u; kx < tx.count; kx++) {
            let wx = weight(tx, kx) * tx.norm;
            let i = ((ty.first + ky) * p.src_w + tx.first + kx) * 3u;
            row += vec3<f32>(byte_at(i), byte_at(i + 1u), byte_at(i + 2u)) * wx;
        }
        acc += row * (weight(ty, ky) * ty.norm);
    }
    let mean = vec3<f32>(0.485, 0.456, 0.406);
    let stdev = vec3<f32>(0.229, 0.224, 0.225);
    let v = (acc / 255.0 - mean) / stdev;
    let plane = p.dst_w * p.dst_h;
    let o = oy * p.dst_w + ox;
    out[o] = v.x;
    out[plane + o] = v.y;
    out[2u * plane + o] = v.z;
}
