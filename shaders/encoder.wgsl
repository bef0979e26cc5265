// Encoder glue kernels: patchify (im2col in conv-weight order), token assembly with the position
// embeddings, and K transposed per head for the attention scores. CPU twins in encoder::cpu.

@group(0) @binding(0) var<uniform> p: EncoderParams;
@group(0) @binding(1) var<storage, read_write> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;
@group(0) @binding(3) var<storage, read_write> aux: array<f32>;
@group(0) @binding(4) var<storage, read_write> aux2: array<f32>;

// src: pixels 3 x H x W; dst: patches (gh*gw) x (3*P*P), element (c, ky, kx).
@compute @workgroup_size(64, 1, 1)
fn patchify(@builtin(global_invocation_id) gid: vec3<u32>) {
    let k = 3u * p.patch_size * p.patch_size;
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= p.n_patches * k) {
        return;
    }
    let pi = i / k;
    let e = i % k;
    let c = e / (p.patch_size * p.patch_size);
    let ky = (e / p.patch_size) % p.patch_size;
    let kx = e % p.patch_size;
    let py = pi / p.grid_w;
    let px = pi % p.grid_w;
    dst[i] = src[(c * p.height + py * p.patch_size + ky) * p.width + px * p.patch_size + kx];
}

// dst: tokens T x D, rows 1.. already hold the patch projections. aux: pos (T x D), aux2: cls.
@compute @workgroup_size(64, 1, 1)
fn embed(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= p.tokens * p.dim) {
        return;
    }
    if (i < p.dim) {
        dst[i] = aux2[i] + aux[i];
    } else {
        dst[i] = dst[i] + aux[i];
    }
}

// src: qkv T x 3D; dst: Kt heads x head_dim x T.
@compute @workgroup_size(64, 1, 1)
fn transpose_k(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= p.tokens * p.dim) {
        return;
    }
    let j = i % p.tokens;
    let hd = i / p.tokens;
    dst[i] = src[j * 3u * p.dim + p.dim + hd];
}
