//! Clearance refinement of the candidates: the generator proposes where to go, this stage keeps
//! each proposal at the robot's clearance from what it passes. For `iters` rounds, every sample
//! `p_k = Σ_i B_ki c_i` of a candidate that lies closer than `clearance` to an obstacle (the EDT
//! interpolated bilinearly between cell centres) asks to move by its deficit along the distance
//! gradient, `e_k = (clearance − d(p_k)) · ∇d/|∇d|`, and each interior control point moves by the
//! basis-weighted mean of its samples' requests, `Δc_i = Σ_k B_ki e_k / Σ_k B_ki`. The first and
//! last control points (the robot, `g_t`) stay. A sample deep inside an obstacle (flat EDT, no
//! gradient) or where the grid has no obstacle asks nothing; the critic still rejects what goes
//! through occupied cells. `iters = 0` or `clearance = 0` is the paper's planner.
//!
//! A* inflates its costmap by the robot's radius; the critic alone can only reject a grazing
//! candidate, and with candidates a few cm apart it rejects all or none. Moving them instead keeps
//! the learned route and gives it the clearance.
//!
//! CPU reference [`refine_cpu`]; GPU twin `refine.wgsl` (one invocation per candidate).

use crate::error::{Error, Result};
use crate::geometry::grid::{Bilinear, GridParams, GridSpec};
use crate::gpu::{
    Built, COMMON_WGSL, Dispatch, GpuContext, GpuStruct, Graph, OpId, Pool, Shader, TensorId,
    UniformId, flat_groups,
};

/// Most control points per curve the refinement takes (the shader keeps a curve in registers).
pub const MAX_CTRL: u32 = 16;

crate::gpu_struct! {
    /// Shape and settings of the refinement: `n_curves` candidates of `n_ctrl` control points,
    /// `n_samples` points each (the rows of the basis matrix), the target `clearance` (m) and
    /// the number of rounds.
    pub struct RefineParams {
        pub n_curves: u32,
        pub n_ctrl: u32,
        pub n_samples: u32,
        pub iters: u32,
        pub clearance: f32,
    }
}

impl RefineParams {
    /// `iters` rounds towards `clearance` (m) for `n_curves` curves of `n_ctrl` control points
    /// sampled at `n_samples` points.
    pub const fn new(
        n_curves: u32,
        n_ctrl: u32,
        n_samples: u32,
        iters: u32,
        clearance: f32,
    ) -> Self {
        Self::from_fields(n_curves, n_ctrl, n_samples, iters, clearance)
    }
}

/// Bilinear EDT distance and its gradient `(d, ∂d/∂x, ∂d/∂y)` at a robot-frame point, between
/// cell centres (edges clamped; the gradient is 0 along a clamped axis). `None` when a corner has
/// no finite distance (a grid without obstacles) or the point is not finite.
pub fn distance_and_gradient(g: &GridParams, dist: &[f32], x: f32, y: f32) -> Option<[f32; 3]> {
    if !(x.is_finite() && y.is_finite()) {
        return None;
    }
    let b = Bilinear::at(g, x, y);
    let v = b.corners(|i| dist[i]);
    if !v.iter().all(|d| d.is_finite()) {
        return None;
    }
    let [gx, gy] = b.gradient(v, g.res);
    Some([b.value(v), gx, gy])
}

/// Validates the shapes of a refinement: the basis, distance grid and control points' lengths
/// (values, not bytes) against `p` and `g`.
pub fn check(
    p: &RefineParams,
    g: &GridParams,
    basis_len: usize,
    dist_len: usize,
    ctrl_len: usize,
) -> Result<()> {
    let (nc, nk, ns) = (p.n_curves as usize, p.n_ctrl as usize, p.n_samples as usize);
    if nk < 3 || nk > MAX_CTRL as usize || ns == 0 || basis_len != ns * nk {
        return Err(Error::Shape {
            what: "refine basis",
            expected: format!("{ns}×{nk} (3..={MAX_CTRL} control points, ≥ 1 sample)"),
            got: format!("{basis_len}"),
        });
    }
    if ctrl_len != nc * nk * 2 {
        return Err(Error::Shape {
            what: "refine control points",
            expected: format!("{nc}×{nk}×2"),
            got: format!("{ctrl_len}"),
        });
    }
    if dist_len != (g.rows * g.cols) as usize {
        return Err(Error::Shape {
            what: "refine distance grid",
            expected: format!("{} cells", g.rows * g.cols),
            got: format!("{dist_len}"),
        });
    }
    if !(p.clearance.is_finite() && p.clearance >= 0.0) {
        return Err(Error::config("refine.clearance", "must be finite and ≥ 0"));
    }
    Ok(())
}

/// CPU reference of `refine.wgsl`: refines `ctrl` (`[n_curves][n_ctrl][2]`, robot frame, m) in
/// place. `basis` is the `[n_samples][n_ctrl]` basis matrix
/// ([`crate::geometry::bspline::basis_matrix`]), `dist` the EDT (m). A candidate with a
/// non-finite control point is left as it is (the critic rejects it).
pub fn refine_cpu(
    p: &RefineParams,
    g: &GridParams,
    basis: &[f32],
    dist: &[f32],
    ctrl: &mut [f32],
) -> Result<()> {
    check(p, g, basis.len(), dist.len(), ctrl.len())?;
    let nk = p.n_ctrl as usize;
    for cand in ctrl.chunks_exact_mut(nk * 2) {
        if cand.iter().any(|v| !v.is_finite()) {
            continue;
        }
        for _ in 0..p.iters {
            let mut num = vec![[0.0f32; 2]; nk];
            let mut den = vec![0.0f32; nk];
            let mut moved = false;
            for row in basis.chunks_exact(nk) {
                let (mut x, mut y) = (0.0f32, 0.0f32);
                for (i, b) in row.iter().enumerate() {
                    x += b * cand[2 * i];
                    y += b * cand[2 * i + 1];
                }
                let mut e = [0.0f32; 2];
                if let Some([d, gx, gy]) = distance_and_gradient(g, dist, x, y) {
                    let n = (gx * gx + gy * gy).sqrt();
                    if d < p.clearance && n > 1e-6 {
                        let k = (p.clearance - d) / n;
                        e = [k * gx, k * gy];
                        moved = true;
                    }
                }
                for i in 1..nk - 1 {
                    num[i][0] += row[i] * e[0];
                    num[i][1] += row[i] * e[1];
                    den[i] += row[i];
                }
            }
            if !moved {
                break;
            }
            for i in 1..nk - 1 {
                if den[i] > 0.0 {
                    cand[2 * i] += num[i][0] / den[i];
                    cand[2 * i + 1] += num[i][1] / den[i];
                }
            }
        }
    }
    Ok(())
}

/// `refine.wgsl`.
pub const SHADER: Shader = Shader {
    name: "refine",
    source: include_str!("../../shaders/refine.wgsl"),
    prelude: &[GridParams::WGSL, RefineParams::WGSL, COMMON_WGSL],
    specialise: &[],
    f16: false,
};

/// Pool tensors the refinement reads and writes.
#[derive(Clone, Copy, Debug)]
pub struct RefineTensors {
    /// `[n_samples][n_ctrl]` basis matrix (written once).
    pub basis: TensorId,
    /// EDT distances (m).
    pub dist: TensorId,
    /// `[n_curves][n_ctrl]` vec2 control points, refined in place.
    pub ctrl: TensorId,
}

/// The refinement op (one invocation per candidate).
pub fn declare(
    g: &mut Graph,
    grid: UniformId,
    params: UniformId,
    n_curves: u32,
    t: &RefineTensors,
) -> Result<OpId> {
    g.op(&SHADER, "refine")
        .uniform("grid", grid)
        .uniform("cfg", params)
        .bind("basis", t.basis)
        .bind("dist_bits", t.dist)
        .bind("ctrl", t.ctrl)
        .dispatch(flat_groups(n_curves))
}

/// Standalone GPU refinement with its own pool (tests, benches).
pub struct RefineGpu {
    graph: Built,
    grid: GridSpec,
    params: RefineParams,
    tensors: RefineTensors,
}

impl RefineGpu {
    /// A refinement of `params.n_curves` curves on `grid` with the clamped cubic B-spline's
    /// basis for `params.n_ctrl` points and `params.n_samples` samples.
    pub fn new(ctx: &GpuContext, grid: &GridSpec, params: RefineParams) -> Result<Self> {
        grid.validate()?;
        if params.n_curves == 0 {
            return Err(Error::config("refine", "need at least one candidate"));
        }
        let ctrl_len = (params.n_curves * params.n_ctrl * 2) as usize;
        check(
            &params,
            &grid.params(),
            (params.n_samples * params.n_ctrl) as usize,
            grid.cells(),
            ctrl_len,
        )?;
        let basis = crate::geometry::bspline::basis_matrix(params.n_ctrl, params.n_samples);
        let mut g = Graph::new();
        let tensors = RefineTensors {
            basis: g.persistent("refine.basis", &basis)?,
            dist: g.input("refine.dist", grid.cells() as u64 * 4)?,
            // Refined in place: written by the host, read back.
            ctrl: g.input("refine.ctrl", ctrl_len as u64 * 4)?,
        };
        g.keep(tensors.ctrl);
        let ugrid = g.uniform("grid", &grid.params());
        let uparams = g.uniform("refine", &params);
        declare(&mut g, ugrid, uparams, params.n_curves, &tensors)?;
        g.read_back(&[tensors.ctrl]);
        Ok(Self {
            graph: g.build(ctx)?,
            grid: *grid,
            params,
            tensors,
        })
    }

    /// Refines `ctrl` (`[n_curves][n_ctrl][2]`) against `dist`; returns the refined points.
    pub fn run(&self, ctx: &GpuContext, dist: &[f32], ctrl: &[f32]) -> Result<Vec<f32>> {
        let p = &self.params;
        let basis_len = (p.n_samples * p.n_ctrl) as usize;
        check(p, &self.grid.params(), basis_len, dist.len(), ctrl.len())?;
        let t = &self.tensors;
        let inputs = [
            (t.dist, bytemuck::cast_slice(dist)),
            (t.ctrl, bytemuck::cast_slice(ctrl)),
        ];
        self.graph.run(ctx, &inputs, |_| {}, &[t.ctrl])?.get(t.ctrl)
    }

    /// Tensors (tests poison the control points' buffer).
    pub fn tensors(&self) -> &RefineTensors {
        &self.tensors
    }

    /// The pool.
    pub fn pool(&self) -> &Pool {
        &self.graph.pool
    }

    /// The recorded dispatch (benches time it).
    pub fn dispatch(&self) -> &Dispatch {
        &self.graph.dispatches[0]
    }
}
