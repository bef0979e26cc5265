//! Matrix multiply with fused epilogues: `C = act(A·B + bias)` or `C = R + γ ⊙ (A·B + bias)`.
//!
//! Layouts (row-major, strided, batched over `z`): `A` is `M×K`, `B` is `K×N`, `C` is `M×N`.
//! PyTorch `Linear` weights (`N×K`) are transposed once at load time so `B` reads contiguously along
//! `N`, the dimension neighbouring GPU invocations walk. The CPU reference uses the `gemm` crate
//! (multi-threaded, SIMD) and reads PyTorch layouts directly through strides.

use crate::gpu::GpuStruct;

/// Epilogue of a matmul.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Epilogue {
    /// `C = A·B (+ bias)`.
    None = 0,
    /// `C = gelu(A·B + bias)` (exact GELU).
    Gelu = 1,
    /// `C = C + γ ⊙ (A·B + bias)`: LayerScale residual, in place on `C`.
    ScaledResidual = 2,
}

crate::gpu_struct! {
    /// Shape, strides and options of one (batched) matmul dispatch. Offsets and strides are in
    /// elements of the bound tensors.
    pub struct MatmulParams {
        pub m: u32,
        pub n: u32,
        pub k: u32,
        pub lda: u32,
        pub ldb: u32,
        pub ldc: u32,
        pub batch_a: u32,
        pub batch_b: u32,
        pub batch_c: u32,
        pub off_a: u32,
        pub off_b: u32,
        pub off_c: u32,
        pub alpha: f32,
        pub epilogue: u32,
        /// 0 none, 1 per column (`bias[j]`), 2 per row (`bias[i]`).
        pub has_bias: u32,
    }
}

/// Rows per workgroup tile.
pub const TILE_M: u32 = 8;
/// Columns per workgroup tile (64 invocations × 4 columns).
pub const TILE_N: u32 = 256;

impl MatmulParams {
    /// A dense, unbatched `M×K · K×N` with contiguous rows.
    pub fn dense(m: u32, n: u32, k: u32) -> Self {
        Self {
            m,
            n,
            k,
            lda: k,
            ldb: n,
            ldc: n,
            alpha: 1.0,
            ..Default::default()
        }
    }

    /// Workgroup counts for `batches` batches.
    pub fn workgroups(&self, batches: u32) -> [u32; 3] {
        [
            self.n.div_ceil(TILE_N),
            self.m.div_ceil(TILE_M),
            batches.max(1),
        ]
    }
}

/// Shader source.
pub const SHADER: crate::gpu::Shader = crate::gpu::Shader {
    name: "matmul",
    source: include_str!("../../shaders/matmul.wgsl"),
    prelude: &[MatmulParams::WGSL, crate::gpu::GELU_WGSL],
    specialise: &[("BTYPE", "f32")],
    f16: false,
};

/// The f16-weight variant: `B` (the weights) is f16, `A`, `C` and accumulation stay f32.
pub const SHADER_F16: crate::gpu::Shader = crate::gpu::Shader {
    name: "matmul_f16",
    source: include_str!("../../shaders/matmul.wgsl"),
    prelude: &[MatmulParams::WGSL, crate::gpu::GELU_WGSL],
    specialise: &[("BTYPE", "f16")],
    f16: true,
};

/// `out[M×N] = x[M×K] · wt[K×N] + b` on the CPU (gemm). `wt` is a PyTorch `Linear` weight
/// transposed once with [`transpose`]: gemm runs 10–60% faster on `K×N` than on `N×K` at the
/// encoder's shapes. Large products are split into column (or, when N is narrow, row) blocks over
/// the threads ([`crate::nn::team::par_tasks`]), each block a single-threaded gemm: at M = 145 that beat gemm's own rayon mode by 1.1–1.6× (measured on the
/// 2-core CI machine, e.g. 145×1536×384: 233 vs 144 GFLOP/s).
///
/// # Panics
/// When a slice is shorter than its shape (the assert guards the unsafe GEMM): a precondition of
/// this low-level kernel, not user data — the encoder and the heads validate their weights at load.
pub fn linear_cpu(
    x: &[f32],
    wt: &[f32],
    b: Option<&[f32]>,
    m: usize,
    n: usize,
    k: usize,
    out: &mut [f32],
) {
    assert!(
        x.len() >= m * k
            && wt.len() >= n * k
            && out.len() >= m * n
            && b.is_none_or(|b| b.len() >= n),
        "linear_cpu: operands shorter than {m}×{k} · {k}×{n}"
    );
    if let Some(b) = b {
        for row in out[..m * n].chunks_exact_mut(n) {
            row.copy_from_slice(&b[..n]);
        }
    }
    let threads = rayon::current_num_threads();
    // Below ~2M multiply-adds (the heads' products) a parallel region costs more than it saves.
    let small = m * n * k < 1 << 21 || threads < 2;
    // Split the wider side: column blocks when N is wide, row blocks when it is narrow (a
    // 32-column GEMM block wastes the micro-kernel).
    let by_rows = n < 128 * threads && m >= 2 * threads;
    let (rows_blk, cols_blk) = if small {
        (m, n)
    } else if by_rows {
        (m.div_ceil(threads), n)
    } else {
        (m, n.div_ceil(threads).div_ceil(16) * 16)
    };
    struct Ptr(*mut f32, *const f32, *const f32);
    // SAFETY: the blocks write disjoint parts of `out`; inputs are only read.
    unsafe impl Sync for Ptr {}
    let p = Ptr(out.as_mut_ptr(), x.as_ptr(), wt.as_ptr());
    let run = |(i0, j0): (usize, usize)| {
        let (mb, nb) = (rows_blk.min(m - i0), cols_blk.min(n - j0));
        let p = &p;
        // SAFETY: rows of `out` have stride n, of `x` stride k, of `wt` stride n; the block
        // [i0, i0+mb) × [j0, j0+nb) is in bounds (asserted above) and no other block touches it.
        unsafe {
            gemm::gemm(
                mb,
                nb,
                k,
                p.0.add(i0 * n + j0),
                1,
                n as isize,
                b.is_some(),
                p.1.add(i0 * k),
                1,
                k as isize,
                p.2.add(j0),
                1,
                n as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    };
    let blocks: Vec<(usize, usize)> = (0..m)
        .step_by(rows_blk)
        .flat_map(|i| (0..n).step_by(cols_blk).map(move |j| (i, j)))
        .collect();
    // On the encoder's spinning team inside a frame, else on rayon (nn::team).
    crate::nn::team::par_tasks(blocks.len(), |i| run(blocks[i]));
}

/// Transposes a row-major `rows × cols` matrix (a PyTorch `Linear` weight `out × in` becomes
/// `in × out`).
///
/// # Panics
/// When `w` is shorter than `rows × cols` (a precondition, as for [`linear_cpu`]).
pub fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0f32; rows * cols];
    for i in 0..rows {
        for j in 0..cols {
            t[j * rows + i] = w[i * cols + j];
        }
    }
    t
}

/// Strided GEMM on the CPU: `dst = alpha·dst + beta·lhs·rhs` with explicit (row, column) strides.
/// A thin, documented wrapper over `gemm::gemm`.
///
/// # Safety
/// Every index `r·rs + c·cs` of each operand inside its shape must be in bounds of its pointer.
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm_strided(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: isize,
    dst_cs: isize,
    accumulate: bool,
    lhs: *const f32,
    lhs_rs: isize,
    lhs_cs: isize,
    rhs: *const f32,
    rhs_rs: isize,
    rhs_cs: isize,
    beta: f32,
    threads: bool,
) {
    let par = if threads {
        parallelism(m * n * k)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: forwarded to the caller.
    unsafe {
        gemm::gemm(
            m, n, k, dst, dst_cs, dst_rs, accumulate, lhs, lhs_cs, lhs_rs, rhs, rhs_cs, rhs_rs,
            1.0, beta, false, false, false, par,
        );
    }
}

/// Threads for a product of `work` multiply-adds: one below ~1 M (threading costs more than it
/// saves), all of rayon's otherwise.
pub fn parallelism(work: usize) -> gemm::Parallelism {
    if work < 1 << 20 {
        gemm::Parallelism::None
    } else {
        gemm::Parallelism::Rayon(rayon::current_num_threads())
    }
}

/// Plain reference of the GPU kernel's semantics (slow; tests only): strided, batched, with the
/// epilogue, over `f32` slices that hold the bound tensors.
#[allow(clippy::too_many_arguments)]
pub fn matmul_reference(
    p: &MatmulParams,
    batches: u32,
    a: &[f32],
    b: &[f32],
    bias: &[f32],
    gamma: &[f32],
    c: &mut [f32],
) {
    for z in 0..batches as usize {
        for i in 0..p.m as usize {
            for j in 0..p.n as usize {
                let mut acc = 0.0f64;
                for kk in 0..p.k as usize {
                    let av = a[p.off_a as usize + z * p.batch_a as usize + i * p.lda as usize + kk];
                    let bv = b[p.off_b as usize + z * p.batch_b as usize + kk * p.ldb as usize + j];
                    acc += av as f64 * bv as f64;
                }
                let mut v = acc as f32 * p.alpha;
                match p.has_bias {
                    1 => v += bias[j],
                    2 => v += bias[i],
                    _ => {}
                }
                let ci = p.off_c as usize + z * p.batch_c as usize + i * p.ldc as usize + j;
                c[ci] = match p.epilogue {
                    1 => super::gelu(v),
                    2 => c[ci] + gamma[j] * v,
                    _ => v,
                };
            }
        }
    }
}

/// The graph tensors (or views) one matmul op binds: `a`, `b`, `c`, per-column (or per-row)
/// `bias`, and `gamma` for the scaled-residual epilogue (`a` and `b` are bound twice: `A4`/`B4`
/// are their vec4 views).
#[derive(Clone, Copy, Debug)]
pub struct MatmulArgs {
    /// A (`m × k`).
    pub a: crate::gpu::View,
    /// B (`k × n`; f16 when `half_b`).
    pub b: crate::gpu::View,
    /// C (`m × n`).
    pub c: crate::gpu::View,
    /// Bias (read when `has_bias` ≠ 0).
    pub bias: crate::gpu::View,
    /// LayerScale γ (read by the scaled-residual epilogue).
    pub gamma: crate::gpu::View,
    /// B is stored in f16 (the `SHADER_F16` variant).
    pub half_b: bool,
}

/// A `matmul.wgsl` shape declared once on a graph (its parameters in one uniform) and recorded
/// as often as the frame runs it.
#[derive(Clone, Copy, Debug)]
pub struct MatmulOp {
    label: &'static str,
    u: crate::gpu::UniformId,
    p: MatmulParams,
    batches: u32,
}

impl MatmulOp {
    /// Declares the uniform holding `p` (`label` names it and the op's timings).
    pub fn new(
        g: &mut crate::gpu::Graph,
        label: &'static str,
        p: MatmulParams,
        batches: u32,
    ) -> Self {
        let u = g.uniform(label, &p);
        Self {
            label,
            u,
            p,
            batches,
        }
    }

    /// Records one op on `t`.
    pub fn record(
        &self,
        g: &mut crate::gpu::Graph,
        t: MatmulArgs,
    ) -> crate::Result<crate::gpu::OpId> {
        let shader = if t.half_b { &SHADER_F16 } else { &SHADER };
        // `A4`/`B4` are the vec4 views of `A`/`B` (the same tensors).
        g.op(shader, "matmul")
            .label(self.label)
            .uniform("p", self.u)
            .bind("A", t.a)
            .bind("B", t.b)
            .bind("C", t.c)
            .bind("bias", t.bias)
            .bind("gamma", t.gamma)
            .bind("A4", t.a)
            .bind("B4", t.b)
            .dispatch(self.p.workgroups(self.batches))
    }
}

/// Standalone GPU matmul (tests and benches): `C = epilogue(A·B)` for dense row-major `A`
/// (`M×K`), `B` (`K×N`, f32 or f16), batched — one op on a graph of its own.
pub struct MatmulGpu {
    runner: crate::gpu::Runner,
    params: MatmulParams,
    batches: u32,
    f16: bool,
}

impl MatmulGpu {
    /// A kernel for `params` (dense strides are the caller's choice) over `batches` batches, with
    /// `B` stored in f16 when `f16`.
    pub fn new(
        ctx: &crate::gpu::GpuContext,
        params: MatmulParams,
        batches: u32,
        f16: bool,
    ) -> crate::Result<Self> {
        if params.m == 0 || params.n == 0 || params.k == 0 || batches == 0 {
            return Err(crate::Error::config(
                "matmul",
                "m, n, k and batches must be > 0",
            ));
        }
        if f16 && !ctx.has_f16() {
            return Err(crate::Error::config("matmul", "f16 needs SHADER_F16"));
        }
        let p = params;
        let z = batches as u64 - 1;
        let a_len =
            (p.off_a as u64 + z * p.batch_a as u64 + (p.m as u64 - 1) * p.lda as u64 + p.k as u64)
                * 4;
        let b_elems =
            p.off_b as u64 + z * p.batch_b as u64 + (p.k as u64 - 1) * p.ldb as u64 + p.n as u64;
        let c_len =
            (p.off_c as u64 + z * p.batch_c as u64 + (p.m as u64 - 1) * p.ldc as u64 + p.n as u64)
                * 4;
        let mut g = crate::gpu::Graph::new();
        let a = g.input("mm.a", a_len)?;
        let b = g.input("mm.b", (b_elems * if f16 { 2 } else { 4 }).div_ceil(4) * 4)?;
        // `C` is written by the host too (the residual epilogue reads it) and read back.
        let c = g.input("mm.c", c_len)?;
        g.keep(c);
        let bias = g.input("mm.bias", p.n as u64 * 4)?;
        let gamma = g.input("mm.gamma", p.n as u64 * 4)?;
        let t = MatmulArgs {
            a: a.into(),
            b: b.into(),
            c: c.into(),
            bias: bias.into(),
            gamma: gamma.into(),
            half_b: f16,
        };
        MatmulOp::new(&mut g, "matmul", p, batches).record(&mut g, t)?;
        Ok(Self {
            runner: crate::gpu::Runner::new(g, ctx, &[a, b, bias, gamma, c], &[c])?,
            params: p,
            batches,
            f16,
        })
    }

    /// Uploads inputs (`c_in` is the initial `C`, read by the residual epilogue) and runs once.
    pub fn run(
        &self,
        ctx: &crate::gpu::GpuContext,
        a: &[f32],
        b: &[f32],
        bias: &[f32],
        gamma: &[f32],
        c_in: &[f32],
    ) -> crate::Result<Vec<f32>> {
        let half_b: Vec<u8> = if self.f16 {
            let mut h: Vec<u8> = b
                .iter()
                .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
                .collect();
            h.resize(h.len().div_ceil(4) * 4, 0);
            h
        } else {
            Vec::new()
        };
        let b_bytes: &[u8] = if self.f16 {
            &half_b
        } else {
            bytemuck::cast_slice(b)
        };
        let cast = bytemuck::cast_slice::<f32, u8>;
        let inputs = [cast(a), b_bytes, cast(bias), cast(gamma), cast(c_in)];
        let c = self.runner.outputs()[0];
        self.runner.run(ctx, &inputs)?.get(c)
    }

    /// The dispatch (for timing).
    pub fn dispatch(&self) -> &crate::gpu::Dispatch {
        &self.runner.built().dispatches[0]
    }

    /// The pool (for timing).
    pub fn pool(&self) -> &crate::gpu::Pool {
        self.runner.pool()
    }

    /// Shape.
    pub fn params(&self) -> (&MatmulParams, u32) {
        (&self.params, self.batches)
    }

    /// Element counts of `A`, `B` and `C` as this kernel's strides address them.
    pub fn lens(&self) -> [usize; 3] {
        let (p, z) = (&self.params, self.batches as usize - 1);
        let (m, n, k) = (p.m as usize, p.n as usize, p.k as usize);
        [
            p.off_a as usize + z * p.batch_a as usize + (m - 1) * p.lda as usize + k,
            p.off_b as usize + z * p.batch_b as usize + (k - 1) * p.ldb as usize + n,
            p.off_c as usize + z * p.batch_c as usize + (m - 1) * p.ldc as usize + n,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_cpu_matches_naive_on_odd_shapes() {
        for (m, n, k) in [
            (1usize, 1usize, 1usize),
            (7, 5, 3),
            (145, 33, 64),
            (3, 1152, 17),
            (145, 384, 64),
            (25, 256, 588),
            (300, 64, 100), // row blocks
        ] {
            let x: Vec<f32> = (0..m * k).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
            let w: Vec<f32> = (0..n * k)
                .map(|i| ((i * 13) % 7) as f32 * 0.25 - 0.5)
                .collect();
            let b: Vec<f32> = (0..n).map(|i| i as f32 * 0.1).collect();
            let mut out = vec![f32::NAN; m * n];
            linear_cpu(&x, &transpose(&w, n, k), Some(&b), m, n, k, &mut out);
            for i in 0..m {
                for j in 0..n {
                    let want: f32 = (0..k).map(|t| x[i * k + t] * w[j * k + t]).sum::<f32>() + b[j];
                    assert!(
                        (out[i * n + j] - want).abs() <= 1e-4 * (1.0 + want.abs()),
                        "{m}x{n}x{k} at {i},{j}"
                    );
                }
            }
        }
    }
}
