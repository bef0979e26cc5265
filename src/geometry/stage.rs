//! The geometry stage: depth (→ optional median filter) → occupancy → EDT → costmap, recorded as
//! one submission over the pool.
//!
//! Two-phase construction so it can share a pool with other stages: [`GeometryStage::declare`]
//! records the stage's ops on a [`Graph`] (tensors, uniforms and the bearing-ramp table with
//! them; lifetimes from their uses); after the graph is built, [`GeometryDecl::bind`] takes the
//! stage's dispatches from it. Per frame only the depth upload, one submission and one read-back
//! happen.
//! [`GeometryRunner`] does all of that for standalone use; [`geometry_cpu`] is the CPU path.

use std::sync::Arc;

use crate::error::Result;
use crate::geometry::camera::Camera;
use crate::geometry::costmap::{self, CostmapConfig};
use crate::geometry::depth_filter::{self, DepthFilter};
use crate::geometry::edt::{self, EdtTensors};
use crate::geometry::grid::{Grid, GridSpec};
use crate::geometry::occupancy::{self, OccupancyConfig, check_depth_shape};
use crate::gpu::{
    Built, Dispatch, GpuContext, GpuTimer, GpuTimerDecl, Graph, OpId, Pool, TensorId,
    submit_and_read,
};

/// Everything the geometry stage needs to know.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct GeometryConfig {
    /// Camera model.
    pub camera: Camera,
    /// BEV grid.
    pub grid: GridSpec,
    /// Unprojection / occupancy settings.
    pub occupancy: OccupancyConfig,
    /// Costmap settings.
    pub costmap: CostmapConfig,
    /// Filter on the depth before unprojection (off by default; `Median3` for noisy depth).
    pub depth_filter: DepthFilter,
}

impl GeometryConfig {
    /// Validates every part.
    pub fn validate(&self) -> Result<()> {
        self.camera.validate()?;
        self.grid.validate()?;
        self.occupancy.validate()?;
        self.costmap.validate()
    }
}

/// Pool tensors of the stage.
#[derive(Clone, Copy, Debug)]
pub struct GeometryTensors {
    /// Depth image (f32, metres) as uploaded per frame.
    pub depth_in: TensorId,
    /// The depth the stage unprojects: `depth_in` itself, or the filter's output when
    /// [`GeometryConfig::depth_filter`] is on.
    pub depth: TensorId,
    /// Per-bearing-bin reach (f32 bits), scratch of the occupancy passes.
    pub reach: TensorId,
    /// EDT tensors; `edt.state` is the occupancy grid.
    pub edt: EdtTensors,
    /// Costmap (f32 per cell).
    pub cost: TensorId,
    /// The costmap's bearing ramp per cell (written once at bind).
    pub ramp: TensorId,
}

impl GeometryTensors {
    /// The stage's four output grids as a runner reads them back: occupancy, squared and plain
    /// distance, costmap ([`GeometryOutput`]'s order).
    pub fn outputs(&self) -> [TensorId; 4] {
        [self.edt.state, self.edt.sq, self.edt.dist, self.cost]
    }
}

/// A declared, not yet bound, geometry stage: its tensors and its ops on the graph.
pub struct GeometryDecl {
    cfg: GeometryConfig,
    tensors: GeometryTensors,
    ops: std::ops::Range<OpId>,
}

/// A bound geometry stage: five or six dispatches over pool slices (and any the caller recorded
/// between them with [`GeometryStage::declare_with`]).
pub struct GeometryStage {
    cfg: GeometryConfig,
    tensors: GeometryTensors,
    dispatches: Vec<Dispatch>,
}

impl GeometryDecl {
    /// Pool tensors (declared, not yet bound).
    pub fn tensors(&self) -> &GeometryTensors {
        &self.tensors
    }

    /// The stage's ops on the graph (with any the caller recorded between them).
    pub fn ops(&self) -> std::ops::Range<OpId> {
        self.ops.clone()
    }
}

impl GeometryStage {
    /// Records the stage's ops (5, 6 with the depth filter) with their tensors and uniforms.
    pub fn declare(cfg: &GeometryConfig, g: &mut Graph) -> Result<GeometryDecl> {
        Self::declare_with(cfg, g, |_, _| Ok(()))
    }

    /// [`Self::declare`], with `after_occupancy` recording ops of the caller's between the
    /// occupancy passes and the EDT (the navigator marks its remembered contacts there); they
    /// are the stage's dispatches too.
    pub fn declare_with(
        cfg: &GeometryConfig,
        g: &mut Graph,
        after_occupancy: impl FnOnce(&mut Graph, &GeometryTensors) -> Result<()>,
    ) -> Result<GeometryDecl> {
        cfg.validate()?;
        let i = &cfg.camera.intrinsics;
        let cells = cfg.grid.cells() as u64;
        let depth_bytes = (i.width * i.height) as u64 * 4;
        let cam = cfg.camera.params();
        let grid = cfg.grid.params();
        let cost_params = cfg.costmap.params(&cfg.camera);
        let cam_u = g.uniform("geometry.camera", &cam);
        let grid_u = g.uniform("geometry.grid", &grid);
        let occ_u = g.uniform("geometry.occupancy", &cfg.occupancy.params(cam.width));
        let cost_u = g.uniform("geometry.costmap", &cost_params);
        let first = OpId(g.op_count());
        // The depth is written by the host and `reach` / `state` are cleared by `record_pre`, all
        // before the frame's first dispatch: inputs, alive from the frame's start.
        let (depth_in, depth) = match cfg.depth_filter {
            DepthFilter::None => {
                let d = g.input("geometry.depth", depth_bytes)?;
                (d, d)
            }
            DepthFilter::Median3 => {
                let d_in = g.input("geometry.depth_in", depth_bytes)?;
                let d = g.tensor("geometry.depth", depth_bytes)?;
                depth_filter::declare(g, cam_u, &cam, d_in, d)?;
                (d_in, d)
            }
        };
        let reach = g.input("geometry.reach", cfg.occupancy.bins(i.width) as u64 * 4)?;
        let state = g.input("geometry.occupancy", cells * 4)?;
        g.keep(state);
        let edt = EdtTensors::declare(g, cells, state)?;
        let cost = g.output("geometry.costmap", cells * 4)?;
        let ramp = g.persistent(
            "geometry.bearing_ramp",
            &costmap::bearing_ramp_table(&cfg.grid, &cost_params),
        )?;
        let tensors = GeometryTensors {
            depth_in,
            depth,
            reach,
            edt,
            cost,
            ramp,
        };
        occupancy::declare(
            g,
            [cam_u, grid_u, occ_u],
            &cam,
            &grid,
            [depth, state, reach],
        )?;
        after_occupancy(g, &tensors)?;
        edt::declare(g, grid_u, &cfg.grid, &edt)?;
        costmap::declare(g, [grid_u, cost_u], &cfg.grid, [edt.dist, ramp, cost])?;
        Ok(GeometryDecl {
            cfg: *cfg,
            tensors,
            ops: first..OpId(g.op_count()),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &GeometryConfig {
        &self.cfg
    }

    /// Pool tensors.
    pub fn tensors(&self) -> &GeometryTensors {
        &self.tensors
    }

    /// The dispatches, in order (depth_median3 when the filter is on, then occupancy_points,
    /// occupancy_cells, edt_columns, edt_rows, costmap).
    pub fn dispatches(&self) -> &[Dispatch] {
        &self.dispatches
    }

    /// Queues the depth upload (checks its size first).
    pub fn upload_depth(&self, ctx: &GpuContext, pool: &Pool, depth: &[f32]) -> Result<()> {
        check_depth_shape(depth, &self.cfg.camera.params())?;
        pool.write(ctx, self.tensors.depth_in, depth)
    }

    /// Records what must precede the dispatches (clearing the occupancy grid and the reach).
    pub fn record_pre(&self, enc: &mut wgpu::CommandEncoder, pool: &Pool) {
        pool.clear(enc, self.tensors.edt.state);
        pool.clear(enc, self.tensors.reach);
    }
}

impl GeometryDecl {
    /// The stage's dispatches from the built graph.
    pub fn bind(self, built: &Built) -> GeometryStage {
        GeometryStage {
            cfg: self.cfg,
            tensors: self.tensors,
            dispatches: built.ops(self.ops).to_vec(),
        }
    }
}

/// The stage's outputs, each a [`Grid`] of the stage's grid spec (row-major cells).
#[derive(Clone, Debug, PartialEq)]
pub struct GeometryOutput {
    /// Occupancy states (0 unknown, 1 free, 2 occupied).
    pub occupancy: Grid<u32>,
    /// Squared EDT in cells² ([`edt::NO_OBSTACLE`] when the grid has no obstacle).
    pub sq_dist: Grid<u32>,
    /// EDT in metres (+∞ when no obstacle).
    pub dist: Grid<f32>,
    /// Costmap.
    pub cost: Grid<f32>,
    /// GPU milliseconds per pass (empty unless profiling on an adapter with timestamps).
    pub pass_ms: Vec<(&'static str, f64)>,
}

impl GeometryOutput {
    /// From the read-back of (state, sq, dist, cost), in that order.
    fn from_read_back(
        spec: GridSpec,
        o: &[Vec<u8>],
        pass_ms: Vec<(&'static str, f64)>,
    ) -> Result<Self> {
        Ok(Self {
            occupancy: Grid::new("occupancy grid", spec, bytemuck::cast_slice(&o[0]).to_vec())?,
            sq_dist: Grid::new("squared EDT", spec, bytemuck::cast_slice(&o[1]).to_vec())?,
            dist: Grid::new("EDT", spec, bytemuck::cast_slice(&o[2]).to_vec())?,
            cost: Grid::new("costmap", spec, bytemuck::cast_slice(&o[3]).to_vec())?,
            pass_ms,
        })
    }
}

/// The geometry stage with its own pool, for standalone use.
pub struct GeometryRunner {
    ctx: Arc<GpuContext>,
    pool: Pool,
    stage: GeometryStage,
    timer: Option<GpuTimer>,
}

impl GeometryRunner {
    /// Builds pool, pipelines and bind groups. `profile` turns on per-pass timestamps when the
    /// adapter has them.
    pub fn new(ctx: Arc<GpuContext>, cfg: &GeometryConfig, profile: bool) -> Result<Self> {
        let mut g = Graph::new();
        let decl = GeometryStage::declare(cfg, &mut g)?;
        let timer = if profile {
            let passes = 5 + u32::from(cfg.depth_filter != DepthFilter::None);
            GpuTimerDecl::declare(&ctx, &mut g, passes)
        } else {
            None
        };
        g.read_back(&decl.tensors().outputs());
        let built = g.build(&ctx)?;
        let stage = decl.bind(&built);
        let pool = built.pool;
        let timer = timer.map(|t| t.build(&ctx)).transpose()?;
        Ok(Self {
            ctx,
            pool,
            stage,
            timer,
        })
    }

    /// The pool (memory report, counters).
    pub fn pool(&self) -> &Pool {
        &self.pool
    }

    /// The bound stage.
    pub fn stage(&self) -> &GeometryStage {
        &self.stage
    }

    /// The context.
    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// Runs one frame: upload depth, one submission, one read-back.
    pub fn run(&self, depth: &[f32]) -> Result<GeometryOutput> {
        let (ctx, pool, st) = (&*self.ctx, &self.pool, &self.stage);
        st.upload_depth(ctx, pool, depth)?;
        let t = &st.tensors;
        let out = submit_and_read(
            ctx,
            pool,
            |enc| st.record_pre(enc, pool),
            &st.dispatches,
            self.timer.as_ref(),
            &t.outputs(),
        )?;
        let pass_ms = st
            .dispatches
            .iter()
            .map(|d| d.label)
            .zip(out.pass_ms.iter().copied())
            .collect();
        GeometryOutput::from_read_back(st.cfg.grid, &out.outputs, pass_ms)
    }
}

impl GeometryRunner {
    /// Runs the EDT and costmap on a given occupancy grid (a robot's own map) instead of depth:
    /// one upload, the last three dispatches, one read-back. The twin of
    /// [`geometry_cpu_from_occupancy`].
    pub fn run_occupancy(&self, occupancy: &[u32]) -> Result<GeometryOutput> {
        let (ctx, pool, st) = (&*self.ctx, &self.pool, &self.stage);
        check_occupancy(&st.cfg.grid, occupancy)?;
        let t = &st.tensors;
        pool.write(ctx, t.edt.state, occupancy)?;
        // edt_columns, edt_rows, costmap: the stage's last three dispatches.
        let tail = &st.dispatches[st.dispatches.len() - 3..];
        let out = submit_and_read(ctx, pool, |_| {}, tail, None, &t.outputs())?;
        GeometryOutput::from_read_back(st.cfg.grid, &out.outputs, Vec::new())
    }
}

/// The CPU path of the whole stage (the references chained), the depth filter included.
///
/// ```
/// use tinynav::geometry::GeometryConfig;
/// use tinynav::geometry::stage::geometry_cpu;
/// use tinynav::geometry::synthetic::{demo_scene, render_depth};
///
/// let cfg = GeometryConfig::default(); // 640×360 camera, 64×64 grid at 0.1 m
/// let depth = render_depth(&cfg.camera, &demo_scene());
/// let out = geometry_cpu(&cfg, &depth)?;
/// assert_eq!(out.occupancy.len(), cfg.grid.cells());
/// // The demo scene's boxes are seen: cells occupied (state 2), distance 0 and the highest
/// // cost there.
/// let hit = out.occupancy.iter().position(|&s| s == 2).expect("an obstacle in view");
/// assert_eq!(out.dist[hit], 0.0);
/// assert!(out.cost.iter().all(|&c| c <= out.cost[hit]));
/// # Ok::<(), tinynav::Error>(())
/// ```
pub fn geometry_cpu(cfg: &GeometryConfig, depth: &[f32]) -> Result<GeometryOutput> {
    // The filter only needs the image size (checked against `depth`); the config is validated
    // once, below.
    let depth = depth_filter::apply_cpu(cfg.depth_filter, depth, &cfg.camera.params())?;
    geometry_cpu_filtered(cfg, &depth)
}

/// [`geometry_cpu`] on a depth image already through [`GeometryConfig::depth_filter`] (the
/// navigator filters once and reads the result twice).
pub fn geometry_cpu_filtered(cfg: &GeometryConfig, depth: &[f32]) -> Result<GeometryOutput> {
    geometry_cpu_marked(cfg, depth, |_| {})
}

/// [`geometry_cpu_filtered`] with `mark` editing the occupancy grid before the distance transform
/// (the navigator's collision memory), so the EDT and costmap run once, on the marked grid.
pub fn geometry_cpu_marked(
    cfg: &GeometryConfig,
    depth: &[f32],
    mark: impl FnOnce(&mut [u32]),
) -> Result<GeometryOutput> {
    cfg.validate()?;
    let g = cfg.grid;
    let mut occupancy = occupancy::occupancy_cpu(
        depth,
        &cfg.camera.params(),
        &g.params(),
        &cfg.occupancy.params(cfg.camera.intrinsics.width),
    )?;
    mark(&mut occupancy);
    from_occupancy(cfg, occupancy)
}

/// The CPU path from an occupancy grid (a robot's own map, or a fused one) instead of depth:
/// EDT and costmap, the twin of [`GeometryRunner::run_occupancy`].
pub fn geometry_cpu_from_occupancy(
    cfg: &GeometryConfig,
    occupancy: &[u32],
) -> Result<GeometryOutput> {
    cfg.validate()?;
    check_occupancy(&cfg.grid, occupancy)?;
    from_occupancy(cfg, occupancy.to_vec())
}

fn from_occupancy(cfg: &GeometryConfig, occupancy: Vec<u32>) -> Result<GeometryOutput> {
    let g = cfg.grid;
    let edt::EdtOutput { sq_dist, dist } = edt::edt_cpu(&g, &occupancy)?;
    let cost = costmap::costmap_cpu(&dist, &g, &cfg.costmap.params(&cfg.camera))?;
    Ok(GeometryOutput {
        occupancy: Grid::new("occupancy grid", g, occupancy)?,
        sq_dist: Grid::new("squared EDT", g, sq_dist)?,
        dist: Grid::new("EDT", g, dist)?,
        cost: Grid::new("costmap", g, cost)?,
        pass_ms: Vec::new(),
    })
}

/// An occupancy grid must have one state per cell, each [`occupancy::UNKNOWN`], [`occupancy::FREE`]
/// or [`occupancy::OCCUPIED`].
pub fn check_occupancy(grid: &GridSpec, occupancy: &[u32]) -> Result<()> {
    if occupancy.len() != grid.cells() {
        return Err(crate::error::Error::Shape {
            what: "occupancy grid",
            expected: format!("{}×{} cells", grid.rows, grid.cols),
            got: format!("{} cells", occupancy.len()),
        });
    }
    if let Some(i) = occupancy.iter().position(|&v| v > occupancy::OCCUPIED) {
        return Err(crate::error::Error::config(
            "occupancy grid",
            format!(
                "cell {i} holds {}: states are 0 unknown, 1 free, 2 occupied",
                occupancy[i]
            ),
        ));
    }
    Ok(())
}
