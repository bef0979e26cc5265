// Glue kernels of the learned heads. CPU twin: heads::HeadsWeights::egress.
// film_gelu: x (n × w, token-major) = gelu(x * (1 + gamma) + beta), also written channel-major to xc.
// add_transposed: x (n × w) += transpose(d) where d is w × n (the depthwise conv's output).

@group(0) @binding(0) var<uniform> p: HeadsGlueParams;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> film: array<f32>;
@group(0) @binding(3) var<storage, read_write> xc: array<f32>;

fn erf_approx(v: f32) -> f32 {
    let s = sign(v);
    let a = abs(v);
    let t = 1.0 / (1.0 + 0.3275911 * a);
    let r = 1.0 - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t * exp(-a * a);
    return s * r;
}

@compute @workgroup_size(64, 1, 1)
fn film_gelu(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.n * p.w) {
        return;
    }
    let tok = i / p.w;
    let ch = i % p.w;
    let v = x[i] * (1.0 + film[ch]) + film[p.w + ch];
    let g = 0.5 * v * (1.0 + erf_approx(v * 0.70710678118654752));
    x[i] = g;
    xc[ch * p.n + tok] = g;
}

@compute @workgroup_size(64, 1, 1)
fn add_transposed(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.n * p.w) {
        return;
    }
    let tok = i / p.w;
    let ch = i % p.w;
    x[i] = x[i] + xc[ch * p.n + tok];
}
