// Conv2d (k 1 or 3, padding k/2, stride 1|2, groups, act: 0 none, 1 GELU, 2 residual y += conv) and bilinear upsampling
// (align_corners=False). Channel-major, batch 1; one invocation per output value.
// CPU twins: nn::conv2d::{conv2d_cpu, upsample_cpu}.

@group(0) @binding(0) var<uniform> p: Conv2dParams;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> wt: array<f32>;
@group(0) @binding(3) var<storage, read_write> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@group(0) @binding(5) var<uniform> up: UpsampleParams;


@compute @workgroup_size(64, 1, 1)
fn conv2d(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    let n = p.cout * p.ho * p.wo;
    if (i >= n) {
        return;
    }
    let co = i / (p.ho * p.wo);
    let oy = (i / p.wo) % p.ho;
    let ox = i % p.wo;
    let cg = p.cin / p.groups;
    let og = p.cout / p.groups;
    let g = co / og;
    let pad = i32(p.k / 2u);
    var acc = bias[co];
    for (var cl = 0u; cl < cg; cl++) {
        let ci = g * cg + cl;
        for (var ky = 0u; ky < p.k; ky++) {
            let iy = i32(oy * p.stride + ky) - pad;
            if (iy < 0 || iy >= i32(p.h)) {
                continue;
            }
            for (var kx = 0u; kx < p.k; kx++) {
                let ix = i32(ox * p.stride + kx) - pad;
                if (ix < 0 || ix >= i32(p.w)) {
                    continue;
                }
                acc += wt[((co * cg + cl) * p.k + ky) * p.k + kx] * x[(ci * p.h + u32(iy)) * p.w + u32(ix)];
            }
        }
    }
    if (p.act == 1u) {
        acc = gelu(acc);
    }
    if (p.act == 2u) {
        acc += y[i]; // residual: y += conv(x)
    }
    y[i] = acc;
}

fn axis(o: u32, n_in: u32, n_out: u32) -> vec3<f32> {
    let scale = f32(n_in) / f32(n_out);
    let src = max((f32(o) + 0.5) * scale - 0.5, 0.0);
    let i0 = min(u32(floor(src)), n_in - 1u);
    let i1 = min(i0 + 1u, n_in - 1u);
    return vec3<f32>(f32(i0), f32(i1), src - f32(i0));
}

@compute @workgroup_size(64, 1, 1)
fn upsample(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= up.c * up.ho * up.wo) {
        return;
    }
    let c = i / (up.ho * up.wo);
    let oy = (i / up.wo) % up.ho;
    let ox = i % up.wo;
    let ay = axis(oy, up.h, up.ho);
    let ax = axis(ox, up.w, up.wo);
    let y0 = u32(ay.x);
    let y1 = u32(ay.y);
    let x0 = u32(ax.x);
    let x1 = u32(ax.y);
    let base = c * up.h;
    let top = (1.0 - ax.z) * x[(base + y0) * up.w + x0] + ax.z * x[(base + y0) * up.w + x1];
    let bot = (1.0 - ax.z) * x[(base + y1) * up.w + x0] + ax.z * x[(base + y1) * up.w + x1];
    y[i] = (1.0 - ay.z) * top + ay.z * bot;
}

// im2col, transposed: y[(c*k*k + ky*k + kx) * (ho*wo) + pixel] = x[c, iy, ix] (0 outside), so
// that conv(x) = W (cout × cin*k*k, PyTorch layout) · y runs on the tiled matmul kernel.
@compute @workgroup_size(64, 1, 1)
fn im2col_t(@builtin(global_invocation_id) gid: vec3<u32>) {
    let npix = p.ho * p.wo;
    let kk = p.cin * p.k * p.k;
    let i = gid.x + gid.y * 65535u * 64u;
    if (i >= kk * npix) {
        return;
    }
    let row = i / npix;
    let pix = i % npix;
    let c = row / (p.k * p.k);
    let ky = (row / p.k) % p.k;
    let kx = row % p.k;
    let oy = pix / p.wo;
    let ox = pix % p.wo;
    let pad = i32(p.k / 2u);
    let iy = i32(oy * p.stride + ky) - pad;
    let ix = i32(ox * p.stride + kx) - pad;
    var v = 0.0;
    if (iy >= 0 && iy < i32(p.h) && ix >= 0 && ix < i32(p.w)) {
        v = x[(c * p.h + u32(iy)) * p.w + u32(ix)];
    }
    y[i] = v;
}
