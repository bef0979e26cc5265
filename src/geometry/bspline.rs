//! Clamped uniform cubic B-splines: `n` control points (8 in the generator), knots
//! `[0,0,0,0,1,…,n−4,n−3,n−3,n−3,n−3]`, `S` samples at `u_k = (n−3)·k/(S−1)`. The curve starts at
//! the first control point and ends at the last (endpoint interpolation) and is C² inside.
//! Evaluated with de Boor's algorithm; [`basis_matrix`] gives the same curve as `B·P`.

use crate::error::{Error, Result};
use crate::gpu::{
    Dispatch, GpuContext, GpuStruct, Graph, OpId, Pool, Runner, Shader, TensorId, UniformId,
    flat_groups,
};

/// Most control points a curve may have (the shader keeps de Boor's 4 points in registers, but the
/// span search is bounded to keep the kernel simple).
pub const MAX_CONTROL_POINTS: u32 = 64;

crate::gpu_struct! {
    /// Shape of a batched B-spline evaluation.
    pub struct BsplineParams {
        pub n_curves: u32,
        pub n_ctrl: u32,
        pub n_samples: u32,
    }
}

impl BsplineParams {
    /// `n_curves` curves of `n_ctrl` control points, each sampled at `n_samples` parameters
    /// (checked by [`check`] when used).
    pub const fn new(n_curves: u32, n_ctrl: u32, n_samples: u32) -> Self {
        Self::from_fields(n_curves, n_ctrl, n_samples)
    }
}

/// Greville abscissae of the 8-point clamped cubic B-spline, as fractions of the curve:
/// `ξ_i = (t_{i+1} + t_{i+2} + t_{i+3}) / 3 / 5` = (0, 1/3, 1, 2, 3, 4, 14/3, 5) / 5. Control points
/// `ξ_i · g` give the straight segment origin → `g` at **uniform speed** (the spline of a linear
/// function's Greville samples is that function), so a straight path has a zero residual and the
/// critic's samples are evenly spaced along it. The generator's straight-line prior τ₀(g_t).
pub const GREVILLE_8: [f32; 8] = [0.0, 1.0 / 15.0, 0.2, 0.4, 0.6, 0.8, 14.0 / 15.0, 1.0];

/// Knot `i` of the clamped uniform cubic knot vector for `n` control points.
pub fn knot(i: i32, n: u32) -> f32 {
    (i - 3).clamp(0, n as i32 - 3) as f32
}

/// Parameter of sample `k` of `s`.
pub fn sample_param(k: u32, s: u32, n: u32) -> f32 {
    (n - 3) as f32 * k as f32 / (s - 1) as f32
}

/// Validates a batch shape.
pub fn check(p: &BsplineParams, ctrl_len: usize) -> Result<()> {
    if p.n_ctrl < 4 || p.n_ctrl > MAX_CONTROL_POINTS {
        return Err(Error::config(
            "bspline.n_ctrl",
            format!("must be in 4..={MAX_CONTROL_POINTS}, got {}", p.n_ctrl),
        ));
    }
    if p.n_samples < 2 {
        return Err(Error::config("bspline.n_samples", "must be ≥ 2"));
    }
    if p.n_curves == 0 {
        return Err(Error::config("bspline.n_curves", "must be ≥ 1"));
    }
    let want = p.n_curves as usize * p.n_ctrl as usize * 2;
    if ctrl_len != want {
        return Err(Error::Shape {
            what: "control points",
            expected: format!("{}×{}×2 = {want} values", p.n_curves, p.n_ctrl),
            got: format!("{ctrl_len}"),
        });
    }
    Ok(())
}

/// de Boor evaluation of one curve (`ctrl` = `n` points) at parameter `u ∈ [0, n−3]`.
pub fn de_boor(ctrl: &[[f32; 2]], u: f32) -> [f32; 2] {
    let n = ctrl.len() as u32;
    let k = (u.floor() as i32).clamp(0, n as i32 - 4) + 3;
    let mut d = [[0.0f32; 2]; 4];
    for (j, dj) in d.iter_mut().enumerate() {
        *dj = ctrl[(j as i32 + k - 3) as usize];
    }
    for r in 1..=3i32 {
        for j in (r..=3i32).rev() {
            let lo = knot(j + k - 3, n);
            let hi = knot(j + 1 + k - r, n);
            let a = (u - lo) / (hi - lo);
            let (p, q) = (d[j as usize - 1], d[j as usize]);
            d[j as usize] = [(1.0 - a) * p[0] + a * q[0], (1.0 - a) * p[1] + a * q[1]];
        }
    }
    d[3]
}

/// CPU reference of `bspline.wgsl`: `ctrl` is `[n_curves][n_ctrl][2]`, the result
/// `[n_curves][n_samples][2]`.
pub fn eval_cpu(p: &BsplineParams, ctrl: &[f32]) -> Result<Vec<f32>> {
    check(p, ctrl.len())?;
    let (n, s) = (p.n_ctrl as usize, p.n_samples);
    let pts: &[[f32; 2]] = bytemuck::cast_slice(ctrl);
    let mut out = Vec::with_capacity(p.n_curves as usize * s as usize * 2);
    for c in pts.chunks_exact(n) {
        for k in 0..s {
            let q = de_boor(c, sample_param(k, s, p.n_ctrl));
            out.extend_from_slice(&q);
        }
    }
    Ok(out)
}

/// The sampled basis matrix `B` (`[n_samples][n_ctrl]`, row-major) from the Cox–de Boor
/// recursion, so that samples = `B · P`. Rows sum to 1. Used by tests as an independent
/// evaluation, and by training code to decode control points linearly.
pub fn basis_matrix(n_ctrl: u32, n_samples: u32) -> Vec<f32> {
    let n = n_ctrl as i32;
    let last = (n - 3) as f64;
    let t = |i: i32| (i - 3).clamp(0, n - 3) as f64;
    // N_{i,p}(u) in f64, with the convention that the last span is closed at u = last.
    fn cox(i: i32, p: i32, u: f64, t: &dyn Fn(i32) -> f64, last: f64, n: i32) -> f64 {
        if p == 0 {
            let (a, b) = (t(i), t(i + 1));
            let inside = (a <= u && u < b) || (u == last && b == last && a < b);
            return if inside && i < n { 1.0 } else { 0.0 };
        }
        let mut v = 0.0;
        let d1 = t(i + p) - t(i);
        if d1 > 0.0 {
            v += (u - t(i)) / d1 * cox(i, p - 1, u, t, last, n);
        }
        let d2 = t(i + p + 1) - t(i + 1);
        if d2 > 0.0 {
            v += (t(i + p + 1) - u) / d2 * cox(i + 1, p - 1, u, t, last, n);
        }
        v
    }
    let mut b = Vec::with_capacity((n_samples * n_ctrl) as usize);
    for k in 0..n_samples {
        let u = last * k as f64 / (n_samples - 1) as f64;
        for i in 0..n {
            b.push(cox(i, 3, u, &t, last, n) as f32);
        }
    }
    b
}

/// `bspline.wgsl`.
pub const SHADER: Shader = Shader {
    name: "bspline",
    source: include_str!("../../shaders/bspline.wgsl"),
    prelude: &[BsplineParams::WGSL, crate::gpu::FINITE_WGSL],
    specialise: &[],
    f16: false,
};

/// The op evaluating `[n_curves][n_ctrl]` control points in `ctrl` into `samples` (`params`
/// holds `shape`).
pub fn declare(
    g: &mut Graph,
    params: UniformId,
    shape: &BsplineParams,
    ctrl: TensorId,
    samples: TensorId,
) -> Result<OpId> {
    g.op(&SHADER, "bspline")
        .uniform("cfg", params)
        .bind("ctrl", ctrl)
        .bind("samples", samples)
        .dispatch(flat_groups(shape.n_curves * shape.n_samples))
}

/// Standalone GPU B-spline evaluation with its own pool (tests, benches).
pub struct BsplineGpu {
    runner: Runner,
    shape: BsplineParams,
    samples: TensorId,
}

impl BsplineGpu {
    /// A kernel for a fixed batch shape.
    pub fn new(ctx: &GpuContext, shape: BsplineParams) -> Result<Self> {
        check(&shape, (shape.n_curves * shape.n_ctrl * 2) as usize)?;
        let mut g = Graph::new();
        let ctrl = g.input("bspline.ctrl", (shape.n_curves * shape.n_ctrl * 8) as u64)?;
        let out_bytes = (shape.n_curves * shape.n_samples * 8) as u64;
        let samples = g.output("bspline.samples", out_bytes)?;
        let params = g.uniform("bspline", &shape);
        declare(&mut g, params, &shape, ctrl, samples)?;
        Ok(Self {
            runner: Runner::new(g, ctx, &[ctrl], &[samples])?,
            shape,
            samples,
        })
    }

    /// Evaluates `ctrl` (`[n_curves][n_ctrl][2]`); returns `[n_curves][n_samples][2]`.
    pub fn run(&self, ctx: &GpuContext, ctrl: &[f32]) -> Result<Vec<f32>> {
        check(&self.shape, ctrl.len())?;
        self.runner.run_one(ctx, ctrl)
    }

    /// Pool tensor of the samples (tests poison it).
    pub fn samples_tensor(&self) -> TensorId {
        self.samples
    }

    /// The pool.
    pub fn pool(&self) -> &Pool {
        self.runner.pool()
    }

    /// The recorded dispatch (benches time it).
    pub fn dispatch(&self) -> &Dispatch {
        &self.runner.built().dispatches[0]
    }
}
