// Glue kernels of the learned heads. CPU twin: heads::HeadsWeights::egress.
// film_gelu: x (n × w, token-major) = gelu(x * (1 + gamma) + beta), also written channel-major to xc.
// add_transposed: x (n × w) += transpose(d) where d is w × n (the depthwise conv's output).

@group(0) @binding(0) var<uniform> p: HeadsGlueParams;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> film: array<f32>;
@group(0) @binding(3) var<storage, read_write> xc: array<f32>;


@compute @workgroup_size(64, 1, 1)
fn film_gelu(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.n * p.w) {
        return;
    }
    let tok = i / p.w;
    let ch = i % p.w;
    let v = x[i] * (1.0 + film[ch]) + film[p.w + ch];
    let g = gelu(v);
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
