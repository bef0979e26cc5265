// DDPM sampling with counter-based noise. CPU twins: diffusion::ddpm::{initial_noise, step_cpu}
// and diffusion::rng (Philox4x32-10 + Box-Muller, the same integer stream).
// ddpm_init: x = N(0,1). ddpm_step: x = c_x0 * clamp(x0, ±clip) + c_xt * x + sigma * N(0,1);
// a non-finite x0 or x (an overflowed generator) gives NaN, tested on the bits (WGSL may assume
// no NaN, and clamp would turn it into a finite value): the critic then rejects the candidate,
// as on the CPU. ddpm_step_injected: the same step with the caller's noise `eps` instead of
// Philox (CPU twin: step_with_noise).

@group(0) @binding(0) var<uniform> p: DdpmStepParams;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> x0: array<f32>;
@group(0) @binding(3) var<storage, read_write> eps: array<f32>;

fn mulhilo(a: u32, b: u32) -> vec2<u32> {
    // 32x32 -> 64-bit product from 16-bit halves (no u64 in WGSL).
    let a_lo = a & 0xffffu;
    let a_hi = a >> 16u;
    let b_lo = b & 0xffffu;
    let b_hi = b >> 16u;
    let ll = a_lo * b_lo;
    let lh = a_lo * b_hi;
    let hl = a_hi * b_lo;
    let hh = a_hi * b_hi;
    let mid = (ll >> 16u) + (lh & 0xffffu) + (hl & 0xffffu);
    let hi = hh + (lh >> 16u) + (hl >> 16u) + (mid >> 16u);
    let lo = (mid << 16u) | (ll & 0xffffu);
    return vec2<u32>(hi, lo);
}

fn philox(ctr_in: vec4<u32>, key_in: vec2<u32>) -> vec4<u32> {
    var c = ctr_in;
    var k = key_in;
    for (var r = 0u; r < 10u; r++) {
        let p0 = mulhilo(0xD2511F53u, c.x);
        let p1 = mulhilo(0xCD9E8D57u, c.z);
        c = vec4<u32>(p1.x ^ c.y ^ k.x, p1.y, p0.x ^ c.w ^ k.y, p0.y);
        k = k + vec2<u32>(0x9E3779B9u, 0xBB67AE85u);
    }
    return c;
}

fn normal(stream: u32, step: u32, element: u32) -> f32 {
    let r = philox(vec4<u32>(element, step, stream, 0u), vec2<u32>(p.seed_lo, p.seed_hi));
    let u1 = f32((r.x >> 8u) + 1u) * (1.0 / 16777216.0);
    let u2 = f32(r.y >> 8u) * (1.0 / 16777216.0);
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}

@compute @workgroup_size(64, 1, 1)
fn ddpm_init(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= p.n) {
        return;
    }
    x[i] = normal(i / p.dim, p.step_id, i % p.dim);
}

// One step with the noise value `e` (read only where σ > 0); NaN, written by its bits, for a
// non-finite input.
fn step_value(i: u32, e: f32) -> f32 {
    let m = x0[i];
    let xt = x[i];
    if (!is_finite2(vec2<f32>(m, xt))) {
        return bitcast<f32>(F32_NAN_BITS);
    }
    var v = p.c_x0 * clamp(m, -p.clip, p.clip) + p.c_xt * xt;
    if (p.sigma > 0.0) {
        v += p.sigma * e;
    }
    return v;
}

@compute @workgroup_size(64, 1, 1)
fn ddpm_step(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= p.n) {
        return;
    }
    var e = 0.0;
    if (p.sigma > 0.0) {
        e = normal(i / p.dim, p.step_id, i % p.dim);
    }
    x[i] = step_value(i, e);
}

@compute @workgroup_size(64, 1, 1)
fn ddpm_step_injected(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= p.n) {
        return;
    }
    var e = 0.0;
    if (p.sigma > 0.0) {
        e = eps[i];
    }
    x[i] = step_value(i, e);
}
