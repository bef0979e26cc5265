//! 2-D convolution with a 3×3 (or 1×1) kernel, padding `k/2`, stride 1 or 2, groups (depthwise
//! when `groups == cin`), optional fused GELU; and bilinear upsampling (PyTorch
//! `align_corners=False`). Channel-major `C × H × W`, batch 1. What the navigation predictor and
//! the generator's posterior encoder are built from.

use crate::error::{Error, Result};
use crate::gpu::GpuStruct;

crate::gpu_struct! {
    /// Shape of one convolution (`act`: 0 none, 1 GELU, 2 residual `y += conv(x)`).
    pub struct Conv2dParams {
        pub cin: u32,
        pub cout: u32,
        pub h: u32,
        pub w: u32,
        pub ho: u32,
        pub wo: u32,
        pub k: u32,
        pub stride: u32,
        pub groups: u32,
        pub act: u32,
    }
}

crate::gpu_struct! {
    /// Bilinear resize `c × h × w → c × ho × wo` (align_corners = False).
    pub struct UpsampleParams {
        pub c: u32,
        pub h: u32,
        pub w: u32,
        pub ho: u32,
        pub wo: u32,
    }
}

/// `conv2d.wgsl`.
pub const SHADER: crate::gpu::Shader = crate::gpu::Shader {
    name: "conv2d",
    source: include_str!("../../shaders/conv2d.wgsl"),
    prelude: &[
        Conv2dParams::WGSL,
        UpsampleParams::WGSL,
        crate::gpu::GELU_WGSL,
    ],
    specialise: &[],
    f16: false,
};

impl Conv2dParams {
    /// A convolution of a `cin × h × w` input; checks the shape rules.
    #[allow(clippy::too_many_arguments)] // the eight numbers that define a convolution
    pub fn new(
        cin: u32,
        cout: u32,
        h: u32,
        w: u32,
        k: u32,
        stride: u32,
        groups: u32,
        gelu: bool,
    ) -> Result<Self> {
        let ok = cin > 0
            && cout > 0
            && h > 0
            && w > 0
            && (k == 1 || k == 3)
            && (stride == 1 || stride == 2)
            && groups > 0
            && cin.is_multiple_of(groups)
            && cout.is_multiple_of(groups);
        if !ok {
            return Err(Error::config(
                "conv2d",
                format!("unsupported conv {cin}->{cout} {h}x{w} k{k} s{stride} g{groups}"),
            ));
        }
        let pad = k / 2;
        Ok(Self {
            cin,
            cout,
            h,
            w,
            ho: (h + 2 * pad - k) / stride + 1,
            wo: (w + 2 * pad - k) / stride + 1,
            k,
            stride,
            groups,
            act: gelu as u32,
            ..Default::default()
        })
    }

    /// Weight element count (`cout × cin/groups × k × k`).
    pub fn weight_len(&self) -> usize {
        (self.cout * (self.cin / self.groups) * self.k * self.k) as usize
    }
}

/// CPU reference of `conv2d` (direct loops, f32 accumulation in PyTorch's tap order).
pub fn conv2d_cpu(p: &Conv2dParams, x: &[f32], weight: &[f32], bias: &[f32]) -> Result<Vec<f32>> {
    if x.len() != (p.cin * p.h * p.w) as usize
        || weight.len() != p.weight_len()
        || bias.len() != p.cout as usize
    {
        return Err(Error::Shape {
            what: "conv2d operands",
            expected: format!(
                "x {}×{}×{}, w {}, b {}",
                p.cin,
                p.h,
                p.w,
                p.weight_len(),
                p.cout
            ),
            got: format!("x {}, w {}, b {}", x.len(), weight.len(), bias.len()),
        });
    }
    let (cg, og) = (p.cin / p.groups, p.cout / p.groups);
    let pad = (p.k / 2) as i64;
    let mut out = vec![0.0f32; (p.cout * p.ho * p.wo) as usize];
    for co in 0..p.cout {
        let g = co / og;
        for oy in 0..p.ho {
            for ox in 0..p.wo {
                let mut acc = bias[co as usize];
                for cl in 0..cg {
                    let ci = g * cg + cl;
                    for ky in 0..p.k {
                        let iy = (oy * p.stride + ky) as i64 - pad;
                        if iy < 0 || iy >= p.h as i64 {
                            continue;
                        }
                        for kx in 0..p.k {
                            let ix = (ox * p.stride + kx) as i64 - pad;
                            if ix < 0 || ix >= p.w as i64 {
                                continue;
                            }
                            let wv = weight[(((co * cg + cl) * p.k + ky) * p.k + kx) as usize];
                            acc += wv
                                * x[((ci * p.h) as i64 * p.w as i64 + iy * p.w as i64 + ix)
                                    as usize];
                        }
                    }
                }
                out[((co * p.ho + oy) * p.wo + ox) as usize] =
                    if p.act == 1 { super::gelu(acc) } else { acc };
            }
        }
    }
    Ok(out)
}

/// The same convolution through im2col + GEMM ([`crate::nn::matmul::linear_cpu`]): what the CPU
/// backend runs (the direct [`conv2d_cpu`] is the reference it is tested against). Grouped
/// convolutions run group by group.
pub fn conv2d_gemm(p: &Conv2dParams, x: &[f32], weight: &[f32], bias: &[f32]) -> Result<Vec<f32>> {
    conv2d_gemm_prepared(p, x, &prepare_weights(p, weight), bias)
}

/// Conv weights rearranged for [`conv2d_gemm_prepared`]: per group, `(cin/groups·k·k) × (cout/groups)`.
pub fn prepare_weights(p: &Conv2dParams, weight: &[f32]) -> Vec<f32> {
    let (og, kk) = (
        (p.cout / p.groups) as usize,
        ((p.cin / p.groups) * p.k * p.k) as usize,
    );
    weight
        .chunks(og * kk)
        .flat_map(|wg| crate::nn::matmul::transpose(wg, og, kk))
        .collect()
}

/// [`conv2d_gemm`] with weights from [`prepare_weights`] (done once at load time).
pub fn conv2d_gemm_prepared(
    p: &Conv2dParams,
    x: &[f32],
    weight_t: &[f32],
    bias: &[f32],
) -> Result<Vec<f32>> {
    let weight = weight_t; // per group `kk × og` (see prepare_weights)
    if x.len() != (p.cin * p.h * p.w) as usize
        || weight.len() != p.weight_len()
        || bias.len() != p.cout as usize
    {
        return Err(Error::Shape {
            what: "conv2d operands",
            expected: format!(
                "x {}×{}×{}, w {}, b {}",
                p.cin,
                p.h,
                p.w,
                p.weight_len(),
                p.cout
            ),
            got: format!("x {}, w {}, b {}", x.len(), weight.len(), bias.len()),
        });
    }
    let (cg, og) = ((p.cin / p.groups) as usize, (p.cout / p.groups) as usize);
    let kk = cg * p.k as usize * p.k as usize;
    let (ho, wo) = (p.ho as usize, p.wo as usize);
    if cg == 1 && og == 1 {
        // Depthwise: one tiny GEMM per channel would cost more in calls than the arithmetic.
        return conv2d_cpu(p, x, weight, bias);
    }
    let npix = ho * wo;
    let mut out = vec![0.0f32; p.cout as usize * npix];
    let mut cols = vec![0.0f32; npix * kk];
    let mut res = vec![0.0f32; npix * og];
    for g in 0..p.groups as usize {
        im2col(p, x, g, &mut cols);
        let wt = &weight[g * og * kk..(g + 1) * og * kk];
        crate::nn::matmul::linear_cpu(
            &cols,
            wt,
            Some(&bias[g * og..(g + 1) * og]),
            npix,
            og,
            kk,
            &mut res,
        );
        scatter_channels(&res, og, npix, p.act == 1, &mut out[g * og * npix..]);
    }
    Ok(out)
}

/// `out[o][i] = act(res[i][o])`: pixel-major GEMM rows back to channel-major planes (serial: at
/// the heads' sizes a parallel region costs more than the copy).
fn scatter_channels(res: &[f32], og: usize, npix: usize, act: bool, out: &mut [f32]) {
    for (o, dst) in out[..og * npix].chunks_exact_mut(npix).enumerate() {
        for (i, d) in dst.iter_mut().enumerate() {
            let v = res[i * og + o];
            *d = if act { super::gelu_fast(v) } else { v };
        }
    }
}

/// im2col of group `g`: row = output pixel, column = (c, ky, kx) as in the weight layout. Kernel
/// rows inside the image are copied whole, the border tested per tap; output rows run in
/// parallel when the matrix is large enough to pay for it.
fn im2col(p: &Conv2dParams, x: &[f32], g: usize, cols: &mut [f32]) {
    use rayon::prelude::*;
    let cg = (p.cin / p.groups) as usize;
    let (k, pad, s) = (p.k as usize, (p.k / 2) as i64, p.stride as usize);
    let (h, w, wo) = (p.h as usize, p.w as usize, p.wo as usize);
    let kk = cg * k * k;
    let fill_row = |oy: usize, rows: &mut [f32]| {
        for (ox, row) in rows.chunks_exact_mut(kk).enumerate() {
            let ix0 = (ox * s) as i64 - pad;
            let inside_x = ix0 >= 0 && ix0 as usize + k <= w;
            for cl in 0..cg {
                let plane = &x[(g * cg + cl) * h * w..];
                for ky in 0..k {
                    let iy = (oy * s + ky) as i64 - pad;
                    let dst = &mut row[(cl * k + ky) * k..(cl * k + ky + 1) * k];
                    if iy < 0 || iy >= h as i64 {
                        dst.fill(0.0);
                        continue;
                    }
                    let line = &plane[iy as usize * w..(iy as usize + 1) * w];
                    if inside_x {
                        let src = &line[ix0 as usize..ix0 as usize + k];
                        if k == 3 {
                            // The heads' kernels: three stores, not a call to memcpy.
                            (dst[0], dst[1], dst[2]) = (src[0], src[1], src[2]);
                        } else {
                            dst.copy_from_slice(src);
                        }
                        continue;
                    }
                    for (kx, d) in dst.iter_mut().enumerate() {
                        let ix = ix0 + kx as i64;
                        *d = if ix >= 0 && ix < w as i64 {
                            line[ix as usize]
                        } else {
                            0.0
                        };
                    }
                }
            }
        }
    };
    let all = &mut cols[..p.ho as usize * wo * kk];
    if all.len() >= 1 << 17 {
        all.par_chunks_mut(wo * kk)
            .enumerate()
            .for_each(|(oy, rows)| fill_row(oy, rows));
    } else {
        for (oy, rows) in all.chunks_mut(wo * kk).enumerate() {
            fill_row(oy, rows);
        }
    }
}

/// [`conv2d_gemm_prepared`] on the CPU's bf16 matrix units: the im2col matrix rounded to bf16,
/// weights packed once ([`crate::nn::bf16::PackedBf16`] of the prepared `kk × cout` weight; one
/// group), GELU fused into the product. Only call when [`crate::nn::bf16::tier`] is AMX.
pub fn conv2d_bf16(
    p: &Conv2dParams,
    x: &[f32],
    weight: &crate::nn::bf16::PackedBf16,
    bias: &[f32],
) -> Result<Vec<f32>> {
    use crate::nn::bf16::{Bf16Rows, Epilogue, Sink, linear_bf16_rows};
    let kk = ((p.cin / p.groups) * p.k * p.k) as usize;
    if p.groups != 1
        || x.len() != (p.cin * p.h * p.w) as usize
        || weight.k() != kk
        || weight.n() != p.cout as usize
        || bias.len() != p.cout as usize
    {
        return Err(Error::Shape {
            what: "conv2d operands (bf16)",
            expected: format!(
                "one group, x {}×{}×{}, w {kk}×{}, b {}",
                p.cin, p.h, p.w, p.cout, p.cout
            ),
            got: format!(
                "groups {}, x {}, w {}×{}, b {}",
                p.groups,
                x.len(),
                weight.k(),
                weight.n(),
                bias.len()
            ),
        });
    }
    let (npix, og) = ((p.ho * p.wo) as usize, p.cout as usize);
    thread_local! {
        // The im2col matrix and its bf16 copy, reused across calls (every value is rewritten).
        static SCRATCH: std::cell::RefCell<(Vec<f32>, Bf16Rows)> =
            std::cell::RefCell::new((Vec::new(), Bf16Rows::new()));
    }
    SCRATCH.with_borrow_mut(|(cols, xa)| {
        cols.resize(npix * kk, 0.0);
        im2col(p, x, 0, cols);
        xa.fill(cols, npix, kk);
        let mut res = vec![0.0f32; npix * og];
        let e = if p.act == 1 {
            Epilogue::Gelu
        } else {
            Epilogue::Store
        };
        linear_bf16_rows(xa, weight, Some(bias), Sink::F32(&mut res, e));
        let mut out = vec![0.0f32; og * npix];
        scatter_channels(&res, og, npix, false, &mut out);
        Ok(out)
    })
}

/// Source index and weight of the upper neighbour along one axis (PyTorch bilinear,
/// align_corners = False, negative source clamped to 0).
pub fn bilinear_axis(o: u32, n_in: u32, n_out: u32) -> (u32, u32, f32) {
    let scale = n_in as f32 / n_out as f32;
    let src = ((o as f32 + 0.5) * scale - 0.5).max(0.0);
    let i0 = (src.floor() as u32).min(n_in - 1);
    let i1 = (i0 + 1).min(n_in - 1);
    (i0, i1, src - i0 as f32)
}

/// CPU reference of `upsample` in `conv2d.wgsl`.
pub fn upsample_cpu(p: &UpsampleParams, x: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0f32; (p.c * p.ho * p.wo) as usize];
    for c in 0..p.c {
        for oy in 0..p.ho {
            let (y0, y1, ly) = bilinear_axis(oy, p.h, p.ho);
            for ox in 0..p.wo {
                let (x0, x1, lx) = bilinear_axis(ox, p.w, p.wo);
                let at = |y: u32, xx: u32| x[((c * p.h + y) * p.w + xx) as usize];
                let top = (1.0 - lx) * at(y0, x0) + lx * at(y0, x1);
                let bot = (1.0 - lx) * at(y1, x0) + lx * at(y1, x1);
                out[((c * p.ho + oy) * p.wo + ox) as usize] = (1.0 - ly) * top + ly * bot;
            }
        }
    }
    out
}

/// Standalone GPU convolution (tests, benches) over a pool of its own.
pub struct Conv2dGpu {
    pool: crate::gpu::Pool,
    p: Conv2dParams,
    x: crate::gpu::TensorId,
    w: crate::gpu::TensorId,
    b: crate::gpu::TensorId,
    y: crate::gpu::TensorId,
    dispatch: crate::gpu::Dispatch,
}

impl Conv2dGpu {
    /// A kernel for `p`.
    pub fn new(ctx: &crate::gpu::GpuContext, p: Conv2dParams) -> Result<Self> {
        use crate::gpu::{PoolBuilder, pool::FOREVER};
        let mut pb = PoolBuilder::new();
        let x = pb.activation("conv.x", (p.cin * p.h * p.w) as u64 * 4, 0, FOREVER);
        let w = pb.persistent("conv.w", p.weight_len() as u64 * 4);
        let b = pb.persistent("conv.b", p.cout as u64 * 4);
        let out = (p.cout * p.ho * p.wo) as u64 * 4;
        let y = pb.activation("conv.y", out, 0, FOREVER);
        let u = pb.uniform::<Conv2dParams>("conv");
        pb.readback(out + 256);
        let pool = pb.build(ctx)?;
        pool.write_uniform(ctx, u, &p);
        let pipeline = ctx.pipeline(&SHADER, "conv2d")?;
        let bind_group = ctx.bind_group(
            "conv2d",
            &pipeline,
            vec![
                (0, pool.uniform_binding(u)),
                (1, pool.binding(x)),
                (2, pool.binding(w)),
                (3, pool.binding(b)),
                (4, pool.binding(y)),
            ],
        )?;
        let dispatch = crate::gpu::Dispatch {
            label: "conv2d",
            pipeline,
            bind_group,
            workgroups: crate::gpu::flat_groups(p.cout * p.ho * p.wo),
        };
        Ok(Self {
            pool,
            p,
            x,
            w,
            b,
            y,
            dispatch,
        })
    }

    /// Runs once (output poisoned first).
    pub fn run(
        &self,
        ctx: &crate::gpu::GpuContext,
        x: &[f32],
        w: &[f32],
        b: &[f32],
    ) -> Result<Vec<f32>> {
        if w.len() != self.p.weight_len() || b.len() != self.p.cout as usize {
            return Err(Error::Shape {
                what: "conv2d weights",
                expected: format!("{}", self.p.weight_len()),
                got: format!("{}", w.len()),
            });
        }
        self.pool.write(ctx, self.x, x)?;
        self.pool.write(ctx, self.w, w)?;
        self.pool.write(ctx, self.b, b)?;
        self.pool.fill_u32(ctx, self.y, 0xDEAD_BEEF)?;
        let o = crate::gpu::submit_and_read(
            ctx,
            &self.pool,
            |_| {},
            std::slice::from_ref(&self.dispatch),
            None,
            &[self.y],
        )?;
        Ok(bytemuck::cast_slice(&o.outputs[0]).to_vec())
    }
}

/// Standalone GPU bilinear upsampling (tests).
pub struct UpsampleGpu {
    pool: crate::gpu::Pool,
    x: crate::gpu::TensorId,
    y: crate::gpu::TensorId,
    dispatch: crate::gpu::Dispatch,
}

impl UpsampleGpu {
    /// A kernel for `p`.
    pub fn new(ctx: &crate::gpu::GpuContext, p: UpsampleParams) -> Result<Self> {
        use crate::gpu::{PoolBuilder, pool::FOREVER};
        if p.c == 0 || p.h == 0 || p.w == 0 || p.ho == 0 || p.wo == 0 {
            return Err(Error::config("upsample", "sizes must be > 0"));
        }
        let mut pb = PoolBuilder::new();
        let x = pb.activation("up.x", (p.c * p.h * p.w) as u64 * 4, 0, FOREVER);
        let out = (p.c * p.ho * p.wo) as u64 * 4;
        let y = pb.activation("up.y", out, 0, FOREVER);
        let u = pb.uniform::<UpsampleParams>("up");
        pb.readback(out + 256);
        let pool = pb.build(ctx)?;
        pool.write_uniform(ctx, u, &p);
        let pipeline = ctx.pipeline(&SHADER, "upsample")?;
        let bind_group = ctx.bind_group(
            "upsample",
            &pipeline,
            vec![
                (1, pool.binding(x)),
                (4, pool.binding(y)),
                (5, pool.uniform_binding(u)),
            ],
        )?;
        let dispatch = crate::gpu::Dispatch {
            label: "upsample",
            pipeline,
            bind_group,
            workgroups: crate::gpu::flat_groups(p.c * p.ho * p.wo),
        };
        Ok(Self {
            pool,
            x,
            y,
            dispatch,
        })
    }

    /// Runs once.
    pub fn run(&self, ctx: &crate::gpu::GpuContext, x: &[f32]) -> Result<Vec<f32>> {
        self.pool.write(ctx, self.x, x)?;
        self.pool.fill_u32(ctx, self.y, 0xDEAD_BEEF)?;
        let o = crate::gpu::submit_and_read(
            ctx,
            &self.pool,
            |_| {},
            std::slice::from_ref(&self.dispatch),
            None,
            &[self.y],
        )?;
        Ok(bytemuck::cast_slice(&o.outputs[0]).to_vec())
    }
}
