//! Exact Euclidean distance transform of the occupied cells (Meijster et al. 2000, the separable
//! lower-envelope method of the Felzenszwalb–Huttenlocher family) in integer arithmetic.
//!
//! Pass 1 (per column): distance along the column to the nearest occupied cell. Pass 2 (per row):
//! lower envelope of the parabolas `(x − i)² + g(i)²`. Everything is integer, so CPU and GPU give
//! identical squared distances, and they equal scipy's `distance_transform_edt(~occupied)²`.
//! With no occupied cell at all the squared distance is [`NO_OBSTACLE`] and the metric distance
//! `+∞`.

use crate::error::{Error, Result};
use crate::geometry::grid::{GridParams, GridSpec};
use crate::geometry::occupancy::OCCUPIED;
use crate::gpu::{
    COMMON_WGSL, Dispatch, GpuContext, GpuStruct, Pool, PoolBuilder, Shader, TensorId, UniformId,
    groups, pool::FOREVER, submit_and_read,
};

/// Squared distance reported when the grid has no occupied cell.
pub const NO_OBSTACLE: u32 = u32::MAX;

fn check(state: &[u32], rows: usize, cols: usize) -> Result<()> {
    if state.len() != rows * cols || rows == 0 || cols == 0 {
        return Err(Error::Shape {
            what: "EDT input",
            expected: format!("{rows}×{cols} cells"),
            got: format!("{} cells", state.len()),
        });
    }
    if rows > crate::geometry::grid::MAX_GRID_SIDE as usize
        || cols > crate::geometry::grid::MAX_GRID_SIDE as usize
    {
        return Err(Error::config("EDT", "grid side above MAX_GRID_SIDE"));
    }
    Ok(())
}

/// Squared distances (in cells²) from each cell to the nearest cell whose state is
/// [`OCCUPIED`], row-major. CPU reference of `edt.wgsl`.
///
/// ```
/// use tinynav::geometry::edt::edt_sq_cpu;
///
/// // A 2 × 3 grid, free (1) but for one occupied cell (2) at row 1, column 1.
/// let state = [1, 1, 1, 1, 2, 1];
/// assert_eq!(edt_sq_cpu(&state, 2, 3)?, [2, 1, 2, 1, 0, 1]); // cells²
/// # Ok::<(), tinynav::Error>(())
/// ```
pub fn edt_sq_cpu(state: &[u32], rows: usize, cols: usize) -> Result<Vec<u32>> {
    check(state, rows, cols)?;
    let inf = (rows + cols) as i32;
    // Pass 1: column distances.
    let mut g = vec![0i32; rows * cols];
    for c in 0..cols {
        g[c] = if state[c] == OCCUPIED { 0 } else { inf };
        for r in 1..rows {
            let i = r * cols + c;
            g[i] = if state[i] == OCCUPIED {
                0
            } else {
                (g[i - cols] + 1).min(inf)
            };
        }
        for r in (0..rows - 1).rev() {
            let i = r * cols + c;
            if g[i + cols] < g[i] {
                g[i] = g[i + cols] + 1;
            }
        }
    }
    // Pass 2: lower envelope per row.
    let mut out = vec![0u32; rows * cols];
    let mut s = vec![0i32; cols];
    let mut t = vec![0i32; cols];
    let inf2 = inf * inf;
    for r in 0..rows {
        let gr = &g[r * cols..(r + 1) * cols];
        let f = |x: i32, i: i32| (x - i) * (x - i) + gr[i as usize] * gr[i as usize];
        let sep = |i: i32, u: i32| {
            let (gu, gi) = (gr[u as usize], gr[i as usize]);
            (u * u - i * i + gu * gu - gi * gi) / (2 * (u - i))
        };
        let m = cols as i32;
        let mut q: i32 = 0;
        s[0] = 0;
        t[0] = 0;
        for u in 1..m {
            while q >= 0 && f(t[q as usize], s[q as usize]) > f(t[q as usize], u) {
                q -= 1;
            }
            if q < 0 {
                q = 0;
                s[0] = u;
            } else {
                let w = 1 + sep(s[q as usize], u);
                if w < m {
                    q += 1;
                    s[q as usize] = u;
                    t[q as usize] = w;
                }
            }
        }
        for u in (0..m).rev() {
            let d = f(u, s[q as usize]);
            out[r * cols + u as usize] = if d >= inf2 { NO_OBSTACLE } else { d as u32 };
            if u == t[q as usize] {
                q -= 1;
            }
        }
    }
    Ok(out)
}

/// Brute-force squared EDT, O(n²) per cell: the independent check for small grids.
pub fn edt_sq_brute(state: &[u32], rows: usize, cols: usize) -> Result<Vec<u32>> {
    check(state, rows, cols)?;
    let occ: Vec<(i64, i64)> = (0..rows * cols)
        .filter(|&i| state[i] == OCCUPIED)
        .map(|i| ((i / cols) as i64, (i % cols) as i64))
        .collect();
    Ok((0..rows * cols)
        .map(|i| {
            let (r, c) = ((i / cols) as i64, (i % cols) as i64);
            occ.iter()
                .map(|&(a, b)| ((a - r) * (a - r) + (b - c) * (b - c)) as u32)
                .min()
                .unwrap_or(NO_OBSTACLE)
        })
        .collect())
}

/// The distance transform of an occupancy grid, the same shape from both backends
/// ([`edt_cpu`], [`EdtGpu::run`]), row-major over the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct EdtOutput {
    /// Squared distances in cells² ([`NO_OBSTACLE`] when the grid has no occupied cell).
    pub sq_dist: Vec<u32>,
    /// Distances in metres (`+∞` when none).
    pub dist: Vec<f32>,
}

/// The EDT of `state` (one [`OCCUPIED`]/free/unknown value per cell of `grid`) in cells² and
/// metres: the CPU twin of [`EdtGpu::run`].
pub fn edt_cpu(grid: &GridSpec, state: &[u32]) -> Result<EdtOutput> {
    grid.validate()?;
    let sq_dist = edt_sq_cpu(state, grid.rows as usize, grid.cols as usize)?;
    let dist = sq_dist
        .iter()
        .map(|&s| sq_to_metres(s, grid.resolution))
        .collect();
    Ok(EdtOutput { sq_dist, dist })
}

/// Metric distance of a squared cell distance (`+∞` for [`NO_OBSTACLE`]).
pub fn sq_to_metres(sq: u32, resolution: f32) -> f32 {
    if sq == NO_OBSTACLE {
        f32::INFINITY
    } else {
        (sq as f32).sqrt() * resolution
    }
}

/// `edt.wgsl`.
pub const SHADER: Shader = Shader {
    name: "edt",
    source: include_str!("../../shaders/edt.wgsl"),
    prelude: &[GridParams::WGSL, COMMON_WGSL],
    specialise: &[],
    f16: false,
};

/// Pool tensors of the EDT: input states, scratch, outputs.
#[derive(Clone, Copy, Debug)]
pub struct EdtTensors {
    /// Occupancy states (input).
    pub state: TensorId,
    /// Column distances (scratch, i32 per cell).
    pub g: TensorId,
    /// Envelope parabola sites (scratch, i32 per cell).
    pub env_s: TensorId,
    /// Envelope boundaries (scratch, i32 per cell).
    pub env_t: TensorId,
    /// Squared distances in cells² (u32, [`NO_OBSTACLE`] when none).
    pub sq: TensorId,
    /// Distances in metres (f32, +∞ when none).
    pub dist: TensorId,
}

impl EdtTensors {
    /// Declares the tensors; `first` is the step of the column pass (rows pass = `first + 1`).
    pub fn declare(pb: &mut PoolBuilder, cells: u64, state: TensorId, first: u32) -> Self {
        let b = cells * 4;
        Self {
            state,
            g: pb.activation("edt.columns", b, first, first + 1),
            env_s: pb.activation("edt.env_s", b, first + 1, first + 1),
            env_t: pb.activation("edt.env_t", b, first + 1, first + 1),
            sq: pb.activation("edt.sq", b, first + 1, FOREVER),
            dist: pb.activation("edt.dist", b, first + 1, FOREVER),
        }
    }
}

/// The two EDT dispatches (columns, then rows).
pub fn dispatches(
    ctx: &GpuContext,
    pool: &Pool,
    grid_u: UniformId,
    grid: &GridSpec,
    t: &EdtTensors,
) -> Result<[Dispatch; 2]> {
    let cols = ctx
        .kernel(&SHADER, "edt_columns")?
        .dispatch(ctx)
        .uniform("grid", pool.uniform_binding(grid_u))
        .storage("state", pool.binding(t.state))
        .storage("g", pool.binding(t.g))
        .build([groups(grid.cols, 64), 1, 1])?;
    let rows = ctx
        .kernel(&SHADER, "edt_rows")?
        .dispatch(ctx)
        .uniform("grid", pool.uniform_binding(grid_u))
        .storage("g", pool.binding(t.g))
        .storage("env_s", pool.binding(t.env_s))
        .storage("env_t", pool.binding(t.env_t))
        .storage("sq", pool.binding(t.sq))
        .storage("dist", pool.binding(t.dist))
        .build([groups(grid.rows, 64), 1, 1])?;
    Ok([cols, rows])
}

/// Standalone GPU EDT with its own pool (tests, benches).
pub struct EdtGpu {
    pool: Pool,
    grid: GridSpec,
    tensors: EdtTensors,
    dispatches: [Dispatch; 2],
}

impl EdtGpu {
    /// An EDT for `grid`.
    pub fn new(ctx: &GpuContext, grid: &GridSpec) -> Result<Self> {
        grid.validate()?;
        let cells = grid.cells() as u64;
        let mut pb = PoolBuilder::new();
        let state = pb.activation("edt.state", cells * 4, 0, FOREVER);
        let tensors = EdtTensors::declare(&mut pb, cells, state, 1);
        let u = pb.uniform::<GridParams>("grid");
        pb.readback(cells * 8 + 256);
        let pool = pb.build(ctx)?;
        pool.write_uniform(ctx, u, &grid.params());
        let dispatches = dispatches(ctx, &pool, u, grid, &tensors)?;
        Ok(Self {
            pool,
            grid: *grid,
            tensors,
            dispatches,
        })
    }

    /// Squared distances and metres for an occupancy state grid (the same as [`edt_cpu`]).
    pub fn run(&self, ctx: &GpuContext, state: &[u32]) -> Result<EdtOutput> {
        check(state, self.grid.rows as usize, self.grid.cols as usize)?;
        self.pool.write(ctx, self.tensors.state, state)?;
        let t = &self.tensors;
        let out = submit_and_read(
            ctx,
            &self.pool,
            |_| {},
            &self.dispatches,
            None,
            &[t.sq, t.dist],
        )?;
        Ok(EdtOutput {
            sq_dist: bytemuck::cast_slice(&out.outputs[0]).to_vec(),
            dist: bytemuck::cast_slice(&out.outputs[1]).to_vec(),
        })
    }

    /// Tensors (tests poison the outputs).
    pub fn tensors(&self) -> &EdtTensors {
        &self.tensors
    }

    /// The pool.
    pub fn pool(&self) -> &Pool {
        &self.pool
    }

    /// The two dispatches (benches time them).
    pub fn dispatches(&self) -> &[Dispatch] {
        &self.dispatches
    }
}
