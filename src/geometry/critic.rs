//! Trajectory critic: `J(τ) = mean over samples of exp(−d(x)/λ_d)`, with `exp(−d/λ)` interpolated
//! bilinearly between cell centres (interpolating the bounded proximity rather than `d` keeps
//! "no obstacle" = `+∞` harmless) — or, with `view_cost`, of the costmap `C = max(exp(−d/λ), ρ)`
//! so that leaving the camera's view costs too. A candidate with any sample in an occupied cell, any sample
//! closer to an obstacle than the footprint's clearance (`min_clearance`, relaxed to the start's
//! own distance when the robot is already closer), or any non-finite sample, is rejected (score
//! `+∞`). The best is the lowest score, ties to the lowest
//! index; `None` when every candidate is rejected (the caller then stops or rotates in place).
//! Samples outside the window read the nearest edge values and are not occupancy-checked, up to
//! one window extent beyond each edge ([`far_outside`]); a sample farther out rejects its
//! candidate (an overflowed generator, not a path the robot can follow).

use crate::error::{Error, Result};
use crate::geometry::costmap::proximity;
use crate::geometry::grid::GridSpec;
use crate::geometry::grid::{Bilinear, GridParams};
use crate::geometry::occupancy::OCCUPIED;
use crate::gpu::{
    Built, COMMON_WGSL, Dispatch, GpuContext, GpuStruct, Graph, OpId, Pool, Shader, TensorId,
    UniformId,
};

crate::gpu_struct! {
    /// Shape and λ for the critic kernel; `min_clearance` (m): a sample whose cell is closer
    /// than this to an obstacle (the EDT at the cell) rejects its candidate too (0 = only
    /// samples in occupied cells do) — or closer than the candidate's first sample's cell is,
    /// where that is less: a robot already that close (after a contact) may keep its distance
    /// or move away, and is not left with every candidate rejected.
    pub struct CriticParams {
        pub n_curves: u32,
        pub n_samples: u32,
        pub inv_lambda: f32,
        pub min_clearance: f32,
        pub view_cost: u32,
    }
}

impl CriticParams {
    /// `n_curves` candidates of `n_samples` points each, the costmap's `1/λ_d` and the clearance
    /// (m) below which a sample rejects its candidate.
    pub const fn new(n_curves: u32, n_samples: u32, inv_lambda: f32, min_clearance: f32) -> Self {
        Self::from_fields(n_curves, n_samples, inv_lambda, min_clearance, 0)
    }

    /// The same critic scoring each sample on the costmap `C = max(exp(−d/λ), ρ)` (bilinear
    /// between cell centres) instead of `exp(−d/λ)` alone, so a candidate that leaves the
    /// camera's view costs as it does for A* on `C` (`view_cost = 1`; the kernel then reads the
    /// costmap, [`critic_cpu_on`] takes it).
    pub const fn with_view_cost(mut self, on: bool) -> Self {
        self.view_cost = on as u32;
        self
    }
}

/// Scores and the chosen candidate.
#[derive(Clone, Debug, PartialEq)]
pub struct CriticResult {
    /// Score per candidate (`+∞` = rejected).
    pub scores: Vec<f32>,
    /// Index of the best candidate, or `None` if all were rejected.
    pub best: Option<usize>,
}

/// Bilinear `exp(−d/λ)` at a robot-frame point (edges clamped).
pub fn sample_proximity(g: &GridParams, dist: &[f32], inv_lambda: f32, x: f32, y: f32) -> f32 {
    let b = Bilinear::at(g, x, y);
    b.value(b.corners(|i| proximity(dist[i], inv_lambda)))
}

/// Index of the lowest finite score (ties to the lowest index).
pub fn argmin(scores: &[f32]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, &s) in scores.iter().enumerate() {
        if s.is_finite() && best.is_none_or(|b| s < scores[b]) {
            best = Some(i);
        }
    }
    best
}

/// Index of the highest finite value (ties to the lowest index).
pub fn argmax(v: &[f32]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, &s) in v.iter().enumerate() {
        if s.is_finite() && best.is_none_or(|b| s > v[b]) {
            best = Some(i);
        }
    }
    best
}

/// True for a point more than one window extent beyond the window's edges (same arithmetic as
/// `far_outside` in `critic.wgsl`).
pub fn far_outside(g: &GridParams, x: f32, y: f32) -> bool {
    let ex = g.rows as f32 * g.res;
    let ey = g.cols as f32 * g.res;
    x > g.x_max + ex || x < g.x_max - 2.0 * ex || y > g.y_max + ey || y < g.y_max - 2.0 * ey
}

/// Bilinear value of a per-cell grid at a robot-frame point (edges clamped), as
/// [`sample_proximity`] interpolates.
pub fn sample_grid(g: &GridParams, grid: &[f32], x: f32, y: f32) -> f32 {
    let b = Bilinear::at(g, x, y);
    b.value(b.corners(|i| grid[i]))
}

/// CPU reference of `critic.wgsl`. `samples` is `[n_curves][n_samples][2]` (robot frame, m);
/// `dist` the EDT in metres; `state` the occupancy grid.
pub fn critic_cpu(
    p: &CriticParams,
    g: &GridParams,
    samples: &[f32],
    dist: &[f32],
    state: &[u32],
) -> Result<CriticResult> {
    critic_cpu_on(p, g, samples, dist, state, None)
}

/// The critic's grids checked against `cells` (both backends): the distances and states, and the
/// costmap where `p` scores on it — returned then, `None` otherwise (a costmap given to a critic
/// that does not read it is ignored).
fn check_grids<'c>(
    p: &CriticParams,
    cells: usize,
    dist: &[f32],
    state: &[u32],
    cost: Option<&'c [f32]>,
) -> Result<Option<&'c [f32]>> {
    let cost = match (p.view_cost != 0, cost) {
        (false, _) => None,
        (true, Some(c)) if c.len() == cells => Some(c),
        (true, c) => {
            return Err(Error::Shape {
                what: "critic costmap",
                expected: format!("{cells} cells"),
                got: c.map_or("none".into(), |c| c.len().to_string()),
            });
        }
    };
    if dist.len() != cells || state.len() != cells {
        return Err(Error::Shape {
            what: "critic grids",
            expected: format!("{cells} cells"),
            got: format!("dist {} / state {}", dist.len(), state.len()),
        });
    }
    Ok(cost)
}

/// [`critic_cpu`] with the costmap `cost` that a critic with `view_cost` set scores on
/// ([`CriticParams::with_view_cost`]; required then).
pub fn critic_cpu_on(
    p: &CriticParams,
    g: &GridParams,
    samples: &[f32],
    dist: &[f32],
    state: &[u32],
    cost: Option<&[f32]>,
) -> Result<CriticResult> {
    let cost = check_grids(p, (g.rows * g.cols) as usize, dist, state, cost)?;
    let want = (p.n_curves * p.n_samples * 2) as usize;
    if samples.len() != want || p.n_samples == 0 {
        return Err(Error::Shape {
            what: "critic samples",
            expected: format!("{}×{}×2 = {want}", p.n_curves, p.n_samples),
            got: format!("{}", samples.len()),
        });
    }
    let mut scores = Vec::with_capacity(p.n_curves as usize);
    let cell = |x: f32, y: f32| -> Option<usize> {
        let fr = ((g.x_max - x) / g.res).floor();
        let fc = ((g.y_max - y) / g.res).floor();
        (fr >= 0.0 && fc >= 0.0 && fr < g.rows as f32 && fc < g.cols as f32)
            .then(|| fr as usize * g.cols as usize + fc as usize)
    };
    for cand in samples.chunks_exact(p.n_samples as usize * 2) {
        let mut sum = 0.0f32;
        let mut rejected = false;
        // A robot already closer than min_clearance (after a contact) may keep its distance.
        let start = cell(cand[0], cand[1]).map_or(f32::INFINITY, |i| dist[i]);
        let need = p.min_clearance.min(start);
        for q in cand.chunks_exact(2) {
            let (x, y) = (q[0], q[1]);
            if !(x.is_finite() && y.is_finite()) || far_outside(g, x, y) {
                rejected = true;
                break;
            }
            if let Some(i) = cell(x, y)
                && (state[i] == OCCUPIED || dist[i] < need)
            {
                rejected = true;
                break;
            }
            sum += match cost {
                Some(c) => sample_grid(g, c, x, y),
                None => sample_proximity(g, dist, p.inv_lambda, x, y),
            };
        }
        scores.push(if rejected {
            f32::INFINITY
        } else {
            sum / p.n_samples as f32
        });
    }
    let best = argmin(&scores);
    Ok(CriticResult { scores, best })
}

/// `critic.wgsl`.
pub const SHADER: Shader = Shader {
    name: "critic",
    source: include_str!("../../shaders/critic.wgsl"),
    prelude: &[GridParams::WGSL, CriticParams::WGSL, COMMON_WGSL],
    specialise: &[],
    f16: false,
};

/// Pool tensors the critic reads and writes.
#[derive(Clone, Copy, Debug)]
pub struct CriticTensors {
    /// `[n_curves][n_samples]` vec2 samples.
    pub samples: TensorId,
    /// EDT distances (m).
    pub dist: TensorId,
    /// Occupancy states.
    pub state: TensorId,
    /// Output scores.
    pub scores: TensorId,
    /// Output best index (i32, −1 = none).
    pub best: TensorId,
    /// The costmap (f32 per cell), read when `view_cost` is set.
    pub cost: TensorId,
}

/// The critic op (one workgroup).
pub fn declare(
    g: &mut Graph,
    grid: UniformId,
    params: UniformId,
    t: &CriticTensors,
) -> Result<OpId> {
    g.op(&SHADER, "critic")
        .uniform("grid", grid)
        .uniform("cfg", params)
        .bind("samples", t.samples)
        .bind("dist_bits", t.dist)
        .bind("state", t.state)
        .bind("scores", t.scores)
        .bind("best", t.best)
        .bind("cost", t.cost)
        .dispatch([1, 1, 1])
}

/// Standalone GPU critic with its own pool (tests, benches).
pub struct CriticGpu {
    graph: Built,
    grid: GridSpec,
    params: CriticParams,
    tensors: CriticTensors,
}

impl CriticGpu {
    /// A critic for `n_curves` candidates of `n_samples` samples on `grid`.
    pub fn new(ctx: &GpuContext, grid: &GridSpec, params: CriticParams) -> Result<Self> {
        grid.validate()?;
        if params.n_curves == 0 || params.n_samples == 0 {
            return Err(Error::config(
                "critic",
                "need at least one candidate and one sample",
            ));
        }
        if !(params.inv_lambda.is_finite() && params.inv_lambda > 0.0) {
            return Err(Error::config("critic.inv_lambda", "must be finite and > 0"));
        }
        let cells = grid.cells() as u64;
        let mut g = Graph::new();
        let samples_bytes = (params.n_curves * params.n_samples * 8) as u64;
        let tensors = CriticTensors {
            samples: g.input("critic.samples", samples_bytes)?,
            dist: g.input("critic.dist", cells * 4)?,
            state: g.input("critic.state", cells * 4)?,
            scores: g.output("critic.scores", params.n_curves as u64 * 4)?,
            best: g.output("critic.best", 4)?,
            // Written only for a `view_cost` critic (the kernel reads it only then).
            cost: g.input("critic.cost", cells * 4)?,
        };
        let ugrid = g.uniform("grid", &grid.params());
        let uparams = g.uniform("critic", &params);
        declare(&mut g, ugrid, uparams, &tensors)?;
        g.read_back(&[tensors.scores, tensors.best]);
        Ok(Self {
            graph: g.build(ctx)?,
            grid: *grid,
            params,
            tensors,
        })
    }

    /// Scores `samples` against `dist` and `state`.
    pub fn run(
        &self,
        ctx: &GpuContext,
        samples: &[f32],
        dist: &[f32],
        state: &[u32],
    ) -> Result<CriticResult> {
        self.run_on(ctx, samples, dist, state, None)
    }

    /// [`run`](Self::run) with the costmap a `view_cost` critic scores on (required then).
    pub fn run_on(
        &self,
        ctx: &GpuContext,
        samples: &[f32],
        dist: &[f32],
        state: &[u32],
        cost: Option<&[f32]>,
    ) -> Result<CriticResult> {
        if let Some(c) = check_grids(&self.params, self.grid.cells(), dist, state, cost)? {
            self.graph.pool.write(ctx, self.tensors.cost, c)?;
        }
        let want = (self.params.n_curves * self.params.n_samples * 2) as usize;
        if samples.len() != want {
            return Err(Error::Shape {
                what: "critic samples",
                expected: format!("{want}"),
                got: format!("{}", samples.len()),
            });
        }
        let t = &self.tensors;
        let inputs = [
            (t.samples, bytemuck::cast_slice(samples)),
            (t.dist, bytemuck::cast_slice(dist)),
            (t.state, bytemuck::cast_slice(state)),
        ];
        let out = self.graph.run(ctx, &inputs, |_| {}, &[t.scores, t.best])?;
        Ok(parse_result(out.bytes(t.scores)?, out.bytes(t.best)?))
    }

    /// Tensors (tests poison the outputs).
    pub fn tensors(&self) -> &CriticTensors {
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

/// Decodes the critic's read-back bytes.
pub fn parse_result(scores: &[u8], best: &[u8]) -> CriticResult {
    let scores: Vec<f32> = bytemuck::cast_slice(scores).to_vec();
    let b: i32 = bytemuck::cast_slice::<u8, i32>(best)[0];
    CriticResult {
        scores,
        best: usize::try_from(b).ok(),
    }
}
