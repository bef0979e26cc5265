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
    Built, COMMON_WGSL, Dispatch, GpuContext, GpuStruct, Graph, OpId, Pool, Shader, TensorId,
    UniformId, groups,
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
    /// Declares the EDT's tensors on the graph beside `state`: scratch alive from the column
    /// pass to the row pass, the two distance maps outputs (read after the stage).
    pub fn declare(g: &mut Graph, cells: u64, state: TensorId) -> Result<Self> {
        let b = cells * 4;
        Ok(Self {
            state,
            g: g.tensor("edt.columns", b)?,
            env_s: g.tensor("edt.env_s", b)?,
            env_t: g.tensor("edt.env_t", b)?,
            sq: g.output("edt.sq", b)?,
            dist: g.output("edt.dist", b)?,
        })
    }
}

/// The two EDT ops (columns, then rows).
pub fn declare(
    g: &mut Graph,
    grid_u: UniformId,
    grid: &GridSpec,
    t: &EdtTensors,
) -> Result<[OpId; 2]> {
    let cols = g
        .op(&SHADER, "edt_columns")
        .uniform("grid", grid_u)
        .bind("state", t.state)
        .bind("g", t.g)
        .dispatch([groups(grid.cols, 64), 1, 1])?;
    let rows = g
        .op(&SHADER, "edt_rows")
        .uniform("grid", grid_u)
        .bind("g", t.g)
        .bind("env_s", t.env_s)
        .bind("env_t", t.env_t)
        .bind("sq", t.sq)
        .bind("dist", t.dist)
        .dispatch([groups(grid.rows, 64), 1, 1])?;
    Ok([cols, rows])
}

/// Standalone GPU EDT with its own pool (tests, benches).
pub struct EdtGpu {
    graph: Built,
    grid: GridSpec,
    tensors: EdtTensors,
}

impl EdtGpu {
    /// An EDT for `grid`.
    pub fn new(ctx: &GpuContext, grid: &GridSpec) -> Result<Self> {
        grid.validate()?;
        let cells = grid.cells() as u64;
        let mut g = Graph::new();
        let state = g.input("edt.state", cells * 4)?;
        let tensors = EdtTensors::declare(&mut g, cells, state)?;
        let u = g.uniform("grid", &grid.params());
        declare(&mut g, u, grid, &tensors)?;
        g.read_back(&[tensors.sq, tensors.dist]);
        Ok(Self {
            graph: g.build(ctx)?,
            grid: *grid,
            tensors,
        })
    }

    /// Squared distances and metres for an occupancy state grid (the same as [`edt_cpu`]).
    pub fn run(&self, ctx: &GpuContext, state: &[u32]) -> Result<EdtOutput> {
        check(state, self.grid.rows as usize, self.grid.cols as usize)?;
        let t = &self.tensors;
        let input = [(t.state, bytemuck::cast_slice(state))];
        let out = self.graph.run(ctx, &input, |_| {}, &[t.sq, t.dist])?;
        Ok(EdtOutput {
            sq_dist: out.get(t.sq)?,
            dist: out.get(t.dist)?,
        })
    }

    /// Tensors (tests poison the outputs).
    pub fn tensors(&self) -> &EdtTensors {
        &self.tensors
    }

    /// The pool.
    pub fn pool(&self) -> &Pool {
        &self.graph.pool
    }

    /// The two dispatches (benches time them).
    pub fn dispatches(&self) -> &[Dispatch] {
        &self.graph.dispatches
    }
}
