// Clearance refinement of the candidates' control points: samples closer than `clearance` to an
// obstacle push their control points along the distance gradient. One invocation per candidate.
// CPU twin: refine::refine_cpu (same order of operations). Every binding is read_write: the pool
// is one buffer, and wgpu refuses read-only and read-write ranges of it in one dispatch.

@group(0) @binding(0) var<uniform> grid: GridParams;
@group(0) @binding(1) var<uniform> cfg: RefineParams;
@group(0) @binding(2) var<storage, read_write> basis: array<f32>;
@group(0) @binding(3) var<storage, read_write> dist_bits: array<u32>;
@group(0) @binding(4) var<storage, read_write> ctrl: array<vec2<f32>>;

// refine::MAX_CTRL.
const MAX_CTRL: u32 = 16u;

// Bilinear distance and gradient (d, ∂d/∂x, ∂d/∂y, 1) at (x, y); w = 0 when a corner has no
// finite distance. CPU twin: refine::distance_and_gradient.
fn distance_and_gradient(x: f32, y: f32) -> vec4<f32> {
    let b = bilinear_at(grid, x, y);
    let bits = vec4<u32>(dist_bits[b.cells.x], dist_bits[b.cells.y], dist_bits[b.cells.z], dist_bits[b.cells.w]);
    if (!(is_finite_bits(bits.x) && is_finite_bits(bits.y) && is_finite_bits(bits.z) && is_finite_bits(bits.w))) {
        return vec4<f32>(0.0);
    }
    let v = bitcast<vec4<f32>>(bits);
    let g = bilinear_gradient(b, v, grid.res);
    return vec4<f32>(bilinear_value(b, v), g.x, g.y, 1.0);
}

@compute @workgroup_size(64, 1, 1)
fn refine(@builtin(global_invocation_id) gid: vec3<u32>) {
    let cand = gid.x;
    if (cand >= cfg.n_curves) {
        return;
    }
    let nk = cfg.n_ctrl;
    let base = cand * nk;
    var c: array<vec2<f32>, MAX_CTRL>;
    for (var i = 0u; i < nk; i++) {
        c[i] = ctrl[base + i];
        if (!is_finite2(c[i])) {
            return;
        }
    }
    for (var it = 0u; it < cfg.iters; it++) {
        var num: array<vec2<f32>, MAX_CTRL>;
        var den: array<f32, MAX_CTRL>;
        var moved = false;
        for (var k = 0u; k < cfg.n_samples; k++) {
            var x = 0.0;
            var y = 0.0;
            for (var i = 0u; i < nk; i++) {
                let b = basis[k * nk + i];
                x += b * c[i].x;
                y += b * c[i].y;
            }
            var e = vec2<f32>(0.0);
            let dg = distance_and_gradient(x, y);
            if (dg.w > 0.5) {
                let n = sqrt(dg.y * dg.y + dg.z * dg.z);
                if (dg.x < cfg.clearance && n > 1e-6) {
                    let s = (cfg.clearance - dg.x) / n;
                    e = vec2<f32>(s * dg.y, s * dg.z);
                    moved = true;
                }
            }
            for (var i = 1u; i + 1u < nk; i++) {
                let b = basis[k * nk + i];
                num[i] += b * e;
                den[i] += b;
            }
        }
        if (!moved) {
            break;
        }
        for (var i = 1u; i + 1u < nk; i++) {
            if (den[i] > 0.0) {
                c[i] += num[i] / den[i];
            }
        }
    }
    for (var i = 0u; i < nk; i++) {
        ctrl[base + i] = c[i];
    }
}
