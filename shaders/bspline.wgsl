// Batched clamped uniform cubic B-spline evaluation (de Boor). One invocation per
// (curve, sample). CPU twin: bspline::eval_cpu.

@group(0) @binding(0) var<uniform> cfg: BsplineParams;
@group(0) @binding(1) var<storage, read_write> ctrl: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read_write> samples: array<vec2<f32>>;

fn knot(i: i32) -> f32 {
    return f32(clamp(i - 3, 0, i32(cfg.n_ctrl) - 3));
}

@compute @workgroup_size(64, 1, 1)
fn bspline(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * 65535u * 64u;
    if (idx >= cfg.n_curves * cfg.n_samples) {
        return;
    }
    let curve = idx / cfg.n_samples;
    let ks = idx % cfg.n_samples;
    let n = i32(cfg.n_ctrl);
    let u = f32(n - 3) * f32(ks) / f32(cfg.n_samples - 1u);
    let k = clamp(i32(floor(u)), 0, n - 4) + 3;
    let base = curve * cfg.n_ctrl;
    var d: array<vec2<f32>, 4>;
    for (var j = 0; j < 4; j++) {
        d[j] = ctrl[base + u32(j + k - 3)];
        // A non-finite control point gives a NaN sample (by the bits: WGSL may drop NaN), which
        // the critic rejects, as on the CPU.
        if (!is_finite2(d[j])) {
            samples[idx] = vec2<f32>(bitcast<f32>(F32_NAN_BITS));
            return;
        }
    }
    for (var r = 1; r <= 3; r++) {
        for (var j = 3; j >= r; j--) {
            let lo = knot(j + k - 3);
            let hi = knot(j + 1 + k - r);
            let a = (u - lo) / (hi - lo);
            d[j] = vec2<f32>((1.0 - a) * d[j - 1].x + a * d[j].x, (1.0 - a) * d[j - 1].y + a * d[j].y);
        }
    }
    samples[idx] = d[3];
}
