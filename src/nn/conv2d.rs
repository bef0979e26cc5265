//! 2-D convolution with a 3×3 (or 1×1) kernel, padding `k/2`, stride 1 or 2, groups (depthwise
//! when `groups == cin`), optional fused GELU; and bilinear upsampling (PyTorch
//! `align_corners=False`). Channel-major `C × H × W`, batch 1 (the reference and the WGSL
//! kernels); [`ConvHwc`] and [`depthwise_hwc`] are the CPU backend's pixel-major versions. What the
//! navigation predictor and the generator's posterior encoder are built from.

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

/// The input, weight and bias lengths `p` asks for (both CPU convolutions).
fn check_operands(p: &Conv2dParams, x: &[f32], weight: &[f32], bias: &[f32]) -> Result<()> {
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
    Ok(())
}

/// CPU reference of `conv2d` (direct loops, f32 accumulation in PyTorch's tap order).
pub fn conv2d_cpu(p: &Conv2dParams, x: &[f32], weight: &[f32], bias: &[f32]) -> Result<Vec<f32>> {
    check_operands(p, x, weight, bias)?;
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

/// The same convolution through im2col + GEMM ([`crate::nn::matmul::linear_cpu`]) on
/// channel-major activations, grouped convolutions group by group (tested against the direct
/// [`conv2d_cpu`]). The CPU heads run [`ConvHwc`] instead, on pixel-major activations.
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
    check_operands(p, x, weight, bias)?;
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

/// im2col of group `g`: row = output pixel, column = (c, ky, kx) as in the weight layout, zero
/// outside the image.
fn im2col(p: &Conv2dParams, x: &[f32], g: usize, cols: &mut [f32]) {
    let cg = (p.cin / p.groups) as usize;
    let (k, pad, s) = (p.k as usize, p.k as usize / 2, p.stride as usize);
    let (h, w, wo) = (p.h as usize, p.w as usize, p.wo as usize);
    let kk = cg * k * k;
    for (i, row) in cols[..p.ho as usize * wo * kk]
        .chunks_exact_mut(kk)
        .enumerate()
    {
        let (oy, ox) = (i / wo, i % wo);
        for (j, v) in row.iter_mut().enumerate() {
            let (cl, ky, kx) = (j / (k * k), j / k % k, j % k);
            let (iy, ix) = (
                (oy * s + ky).wrapping_sub(pad),
                (ox * s + kx).wrapping_sub(pad),
            );
            *v = if iy < h && ix < w {
                x[((g * cg + cl) * h + iy) * w + ix]
            } else {
                0.0
            };
        }
    }
}

/// A one-group convolution on **pixel-major** (`H × W × C`) activations, the CPU backend's layout
/// for the navigation predictor and the posterior encoder: the GEMM's rows are pixels, so its
/// output is already the next layer's input (no scatter), and an im2col row is `k·k` contiguous
/// runs of `C` values (copies, not a gather per tap). Weights are packed once in
/// `(ky, kx, c) × cout` order; on an AMX CPU ([`ConvHwc::use_bf16`]) the im2col rounds to bf16
/// as it gathers and the product runs on the tiles. The channel-major [`conv2d_cpu`] is the
/// reference it is tested against.
#[derive(Clone, Debug)]
pub struct ConvHwc {
    cin: usize,
    cout: usize,
    k: usize,
    /// `(ky, kx, c) × cout`.
    wt: Vec<f32>,
    bias: Option<Vec<f32>>,
    bf16: Option<crate::nn::bf16::PackedBf16>,
}

impl ConvHwc {
    /// From a PyTorch weight `[cout, cin_all, k, k]`, keeping the input channels `channels`
    /// (a part of a layer whose input is a concatenation; all of them for a whole layer).
    pub fn new(
        weight: &[f32],
        shape: [usize; 4],
        channels: std::ops::Range<usize>,
        bias: Option<&[f32]>,
    ) -> Result<Self> {
        let [cout, cin_all, k, k2] = shape;
        if k != k2
            || weight.len() != cout * cin_all * k * k
            || channels.end > cin_all
            || channels.is_empty()
            || bias.is_some_and(|b| b.len() != cout)
        {
            return Err(Error::Shape {
                what: "ConvHwc weight",
                expected: format!("[cout, cin, k, k] = {shape:?}, channels {channels:?} inside"),
                got: format!("{} values", weight.len()),
            });
        }
        let cin = channels.len();
        let mut wt = vec![0.0f32; k * k * cin * cout];
        for o in 0..cout {
            for (cl, c) in channels.clone().enumerate() {
                for t in 0..k * k {
                    wt[(t * cin + cl) * cout + o] = weight[(o * cin_all + c) * k * k + t];
                }
            }
        }
        Ok(Self {
            cin,
            cout,
            k,
            wt,
            bias: bias.map(<[f32]>::to_vec),
            bf16: None,
        })
    }

    /// Packs the weight for the bf16 matrix units when [`crate::nn::bf16::tier`] has them;
    /// returns whether it did.
    pub fn use_bf16(&mut self) -> bool {
        use crate::nn::bf16::{PackedBf16, tier};
        if tier().has_bf16() {
            let kk = self.k * self.k * self.cin;
            self.bf16 = Some(PackedBf16::new(&self.wt, kk, self.cout));
        }
        self.bf16.is_some()
    }

    /// Input channels.
    pub fn cin(&self) -> usize {
        self.cin
    }

    /// Output channels.
    pub fn cout(&self) -> usize {
        self.cout
    }

    /// `x` (`h × w × cin`) → `(ho·wo × cout, ho, wo)`, padding `k/2`, with the bias and, when
    /// `gelu`, [`crate::nn::gelu_fast`].
    pub fn run(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        stride: usize,
        gelu: bool,
    ) -> Result<(Vec<f32>, usize, usize)> {
        let p = Conv2dParams::new(
            self.cin as u32,
            self.cout as u32,
            h as u32,
            w as u32,
            self.k as u32,
            stride as u32,
            1,
            gelu,
        )?;
        if x.len() != h * w * self.cin {
            return Err(Error::Shape {
                what: "ConvHwc input",
                expected: format!("{h}×{w}×{}", self.cin),
                got: format!("{} values", x.len()),
            });
        }
        let (ho, wo) = (p.ho as usize, p.wo as usize);
        let (npix, kk) = (ho * wo, self.k * self.k * self.cin);
        let mut out = vec![0.0f32; npix * self.cout];
        match &self.bf16 {
            Some(packed) => {
                use crate::nn::bf16::{Bf16Rows, Epilogue, Sink, linear_bf16_rows, to_bf16_slice};
                // The scratch is taken out of the thread-local, not borrowed across the
                // product: a pool thread waiting inside the product's parallel region may run
                // another convolution (work stealing), which then starts from an empty buffer.
                thread_local! {
                    static ROWS: std::cell::Cell<Bf16Rows> = std::cell::Cell::new(Bf16Rows::new());
                }
                let mut rows = ROWS.take();
                {
                    let xa = &mut rows;
                    // Each tap's run rounded straight from the input into the A operand.
                    xa.write_rows(npix, kk, |i, dst| {
                        for (d, run) in dst.chunks_exact_mut(self.cin).zip(hwc_taps(&p, x, i)) {
                            match run {
                                Some(src) => to_bf16_slice(src, d),
                                None => d.fill(0),
                            }
                        }
                    });
                    let e = if gelu {
                        Epilogue::Gelu
                    } else {
                        Epilogue::Store
                    };
                    linear_bf16_rows(xa, packed, self.bias.as_deref(), Sink::F32(&mut out, e));
                }
                ROWS.set(rows);
            }
            None => {
                // Taken, not borrowed, as in the bf16 arm.
                thread_local! {
                    static COLS: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
                }
                let mut cols = COLS.take();
                {
                    let cols = &mut cols;
                    cols.resize(npix * kk, 0.0);
                    for (i, row) in cols.chunks_exact_mut(kk).enumerate() {
                        for (d, run) in row.chunks_exact_mut(self.cin).zip(hwc_taps(&p, x, i)) {
                            match run {
                                Some(src) => d.copy_from_slice(src),
                                None => d.fill(0.0),
                            }
                        }
                    }
                    crate::nn::matmul::linear_cpu(
                        cols,
                        &self.wt,
                        self.bias.as_deref(),
                        npix,
                        self.cout,
                        kk,
                        &mut out,
                    );
                }
                COLS.set(cols);
                if gelu {
                    crate::nn::gelu_slice(&mut out);
                }
            }
        }
        Ok((out, ho, wo))
    }
}

/// Row `i` (output pixel) of the pixel-major im2col, tap by tap `(ky, kx)`: the `cin` input
/// values under the tap, or `None` outside the image (zero padding).
fn hwc_taps<'a>(
    p: &Conv2dParams,
    x: &'a [f32],
    i: usize,
) -> impl Iterator<Item = Option<&'a [f32]>> + 'a {
    let (c, k, s) = (p.cin as usize, p.k as usize, p.stride as usize);
    let (h, w, wo) = (p.h as usize, p.w as usize, p.wo as usize);
    let pad = k / 2;
    let (oy, ox) = (i / wo, i % wo);
    (0..k * k).map(move |t| {
        let (iy, ix) = (
            (oy * s + t / k).wrapping_sub(pad),
            (ox * s + t % k).wrapping_sub(pad),
        );
        (iy < h && ix < w).then(|| &x[(iy * w + ix) * c..(iy * w + ix + 1) * c])
    })
}

/// Depthwise `k × k` convolution (stride 1, padding `k/2`) on pixel-major `h × w × c`
/// activations — the egress head's spatial mixing, where the channels are the GEMM's columns
/// already. The same sums in the same order as [`conv2d_cpu`] with `groups = c` (bias, then the
/// taps row by row), so the same bits, with the channel loop innermost (it vectorises).
/// `weight`: `c × k × k`.
pub fn depthwise_hwc(
    x: &[f32],
    (h, w, c): (usize, usize, usize),
    k: usize,
    weight: &[f32],
    bias: &[f32],
) -> Result<Vec<f32>> {
    if x.len() != h * w * c || weight.len() != c * k * k || bias.len() != c || k.is_multiple_of(2) {
        return Err(Error::Shape {
            what: "depthwise operands",
            expected: format!("x {h}×{w}×{c}, w {c}×{k}×{k} (k odd), b {c}"),
            got: format!("x {}, w {}, b {}", x.len(), weight.len(), bias.len()),
        });
    }
    // Taps major, channels minor, so a tap's weights are contiguous.
    let wt = crate::nn::matmul::transpose(weight, c, k * k);
    let pad = k / 2;
    let mut out = vec![0.0f32; h * w * c];
    for oy in 0..h {
        for ox in 0..w {
            let acc = &mut out[(oy * w + ox) * c..(oy * w + ox + 1) * c];
            acc.copy_from_slice(bias);
            for ky in 0..k {
                let iy = (oy + ky).wrapping_sub(pad);
                if iy >= h {
                    continue;
                }
                for kx in 0..k {
                    let ix = (ox + kx).wrapping_sub(pad);
                    if ix >= w {
                        continue;
                    }
                    let src = &x[(iy * w + ix) * c..(iy * w + ix + 1) * c];
                    let wv = &wt[(ky * k + kx) * c..(ky * k + kx + 1) * c];
                    for ((a, &wv), &xv) in acc.iter_mut().zip(wv).zip(src) {
                        *a += wv * xv;
                    }
                }
            }
        }
    }
    Ok(out)
}

/// `C × H × W` → `H × W × C`.
pub fn to_hwc(x: &[f32], c: usize, npix: usize) -> Vec<f32> {
    crate::nn::matmul::transpose(&x[..c * npix], c, npix)
}

/// `H × W × C` → `C × H × W`.
pub fn to_chw(x: &[f32], c: usize, npix: usize) -> Vec<f32> {
    crate::nn::matmul::transpose(&x[..c * npix], npix, c)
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
    // The column taps once per call (the same values per row and channel).
    let xs: Vec<_> = (0..p.wo).map(|ox| bilinear_axis(ox, p.w, p.wo)).collect();
    for c in 0..p.c {
        for oy in 0..p.ho {
            let (y0, y1, ly) = bilinear_axis(oy, p.h, p.ho);
            for (ox, &(x0, x1, lx)) in xs.iter().enumerate() {
                let ox = ox as u32;
                let at = |y: u32, xx: u32| x[((c * p.h + y) * p.w + xx) as usize];
                let top = (1.0 - lx) * at(y0, x0) + lx * at(y0, x1);
                let bot = (1.0 - lx) * at(y1, x0) + lx * at(y1, x1);
                out[((c * p.ho + oy) * p.wo + ox) as usize] = (1.0 - ly) * top + ly * bot;
            }
        }
    }
    out
}

/// Standalone GPU convolution (tests and benches): one op on a graph of its own.
pub struct Conv2dGpu {
    runner: crate::gpu::Runner,
    p: Conv2dParams,
    y: crate::gpu::TensorId,
}

impl Conv2dGpu {
    /// A kernel for `p`.
    pub fn new(ctx: &crate::gpu::GpuContext, p: Conv2dParams) -> Result<Self> {
        let mut g = crate::gpu::Graph::new();
        let x = g.input("conv.x", (p.cin * p.h * p.w) as u64 * 4)?;
        let w = g.input("conv.w", p.weight_len() as u64 * 4)?;
        let b = g.input("conv.b", p.cout as u64 * 4)?;
        let y = g.output("conv.y", (p.cout * p.ho * p.wo) as u64 * 4)?;
        let u = g.uniform("conv", &p);
        g.op(&SHADER, "conv2d")
            .uniform("p", u)
            .bind("x", x)
            .bind("wt", w)
            .bind("bias", b)
            .bind("y", y)
            .dispatch(crate::gpu::flat_groups(p.cout * p.ho * p.wo))?;
        Ok(Self {
            runner: crate::gpu::Runner::new(g, ctx, &[x, w, b], &[y])?,
            p,
            y,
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
        self.runner.pool().fill_u32(ctx, self.y, 0xDEAD_BEEF)?;
        let inputs = [x, w, b].map(bytemuck::cast_slice);
        self.runner.run(ctx, &inputs)?.get(self.y)
    }
}

/// Standalone GPU bilinear upsampling (tests): one op on a graph of its own.
pub struct UpsampleGpu {
    runner: crate::gpu::Runner,
    y: crate::gpu::TensorId,
}

impl UpsampleGpu {
    /// A kernel for `p`.
    pub fn new(ctx: &crate::gpu::GpuContext, p: UpsampleParams) -> Result<Self> {
        if p.c == 0 || p.h == 0 || p.w == 0 || p.ho == 0 || p.wo == 0 {
            return Err(Error::config("upsample", "sizes must be > 0"));
        }
        let mut g = crate::gpu::Graph::new();
        let x = g.input("up.x", (p.c * p.h * p.w) as u64 * 4)?;
        let y = g.output("up.y", (p.c * p.ho * p.wo) as u64 * 4)?;
        let u = g.uniform("up", &p);
        g.op(&SHADER, "upsample")
            .uniform("up", u)
            .bind("x", x)
            .bind("y", y)
            .dispatch(crate::gpu::flat_groups(p.c * p.ho * p.wo))?;
        Ok(Self {
            runner: crate::gpu::Runner::new(g, ctx, &[x], &[y])?,
            y,
        })
    }

    /// Runs once (output poisoned first).
    pub fn run(&self, ctx: &crate::gpu::GpuContext, x: &[f32]) -> Result<Vec<f32>> {
        self.runner.pool().fill_u32(ctx, self.y, 0xDEAD_BEEF)?;
        self.runner.run_one(ctx, x)
    }
}
