//! Costmap `C = max(exp(−d/λ_d), ρ(bearing))`.
//!
//! `d` is the EDT distance (m) of each cell centre; `ρ` is 0 inside the camera's horizontal field
//! of view and rises linearly to 1 over `ramp_deg` beyond its edge, so route mass outside the view
//! costs. The bearing is measured from the camera's position; the left and right edges are taken
//! separately so an off-centre principal point is honoured.
//!
//! ρ depends only on the camera and the grid, so it is computed once on the host in f64
//! ([`bearing_ramp_table`]) and both backends read the same table: WGSL's `atan2` may be 4096 ulp
//! off, which on some GPUs alone would exceed the costmap's GPU = CPU tolerance.

use crate::error::{Error, Result};
use crate::geometry::camera::Camera;
use crate::geometry::grid::{GridParams, GridSpec};
use crate::gpu::{
    COMMON_WGSL, GpuContext, GpuStruct, Graph, OpId, Pool, Runner, Shader, TensorId, UniformId,
    flat_groups,
};

/// λ_d and the bearing ramp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostmapConfig {
    /// Length scale of the obstacle term (m).
    pub lambda_d: f32,
    /// Width of the bearing ramp beyond the FOV edge (degrees).
    pub ramp_deg: f32,
}

impl Default for CostmapConfig {
    fn default() -> Self {
        Self {
            lambda_d: 0.3,
            ramp_deg: 20.0,
        }
    }
}

crate::gpu_struct! {
    /// GPU twin of [`CostmapConfig`] with the camera's FOV edges.
    pub struct CostmapParams {
        pub inv_lambda: f32,
        pub inv_ramp: f32,
        pub half_fov_left: f32,
        pub half_fov_right: f32,
        pub cam_x: f32,
        pub cam_y: f32,
    }
}

impl CostmapConfig {
    /// Checks λ_d and the ramp.
    pub fn validate(&self) -> Result<()> {
        if !(self.lambda_d.is_finite() && self.lambda_d > 0.0) {
            return Err(Error::config("costmap.lambda_d", "must be finite and > 0"));
        }
        if !(self.ramp_deg.is_finite() && self.ramp_deg > 0.0) {
            return Err(Error::config("costmap.ramp_deg", "must be finite and > 0"));
        }
        Ok(())
    }

    /// Uniform values for a camera.
    pub fn params(&self, cam: &Camera) -> CostmapParams {
        let p = cam.position();
        CostmapParams {
            inv_lambda: 1.0 / self.lambda_d,
            inv_ramp: 1.0 / self.ramp_deg.to_radians(),
            half_fov_left: cam.intrinsics.half_fov_left(),
            half_fov_right: cam.intrinsics.half_fov_right(),
            cam_x: p.x,
            cam_y: p.y,
            ..Default::default()
        }
    }
}

/// `exp(−d/λ)`, 0 for infinite distance.
pub fn proximity(d: f32, inv_lambda: f32) -> f32 {
    if d.is_finite() {
        (-d * inv_lambda).exp()
    } else {
        0.0
    }
}

/// The bearing ramp ρ for a robot-frame point (in f64, rounded once).
pub fn bearing_ramp(p: &CostmapParams, x: f32, y: f32) -> f32 {
    let b = (y as f64 - p.cam_y as f64).atan2(x as f64 - p.cam_x as f64);
    let edge = if b >= 0.0 {
        p.half_fov_left
    } else {
        p.half_fov_right
    } as f64;
    ((b.abs() - edge) * p.inv_ramp as f64).clamp(0.0, 1.0) as f32
}

/// ρ at every cell centre, row-major: the table both backends read.
pub fn bearing_ramp_table(grid: &GridSpec, p: &CostmapParams) -> Vec<f32> {
    let g: GridParams = grid.params();
    (0..grid.cells())
        .map(|i| {
            let (r, c) = ((i / g.cols as usize) as f32, (i % g.cols as usize) as f32);
            let x = g.x_max - (r + 0.5) * g.res;
            let y = g.y_max - (c + 0.5) * g.res;
            bearing_ramp(p, x, y)
        })
        .collect()
}

/// A distance grid has one value per cell, each ≥ 0 or `+∞` (no obstacle); NaN is refused.
fn check_dist(dist: &[f32], grid: &GridSpec) -> Result<()> {
    if dist.len() != grid.cells() {
        return Err(Error::Shape {
            what: "costmap distance input",
            expected: format!("{} cells", grid.cells()),
            got: format!("{}", dist.len()),
        });
    }
    if let Some(i) = dist.iter().position(|d| d.is_nan() || *d < 0.0) {
        return Err(Error::config(
            "costmap distance input",
            format!("cell {i} is {}: distances are ≥ 0 or +∞", dist[i]),
        ));
    }
    Ok(())
}

/// CPU reference of `costmap.wgsl`: `dist` in metres (the EDT's, `+∞` where no obstacle).
pub fn costmap_cpu(dist: &[f32], grid: &GridSpec, p: &CostmapParams) -> Result<Vec<f32>> {
    check_dist(dist, grid)?;
    Ok(dist
        .iter()
        .zip(bearing_ramp_table(grid, p))
        .map(|(&d, rho)| proximity(d, p.inv_lambda).max(rho))
        .collect())
}

/// `costmap.wgsl`.
pub const SHADER: Shader = Shader {
    name: "costmap",
    source: include_str!("../../shaders/costmap.wgsl"),
    prelude: &[GridParams::WGSL, CostmapParams::WGSL, COMMON_WGSL],
    specialise: &[],
    f16: false,
};

/// The costmap op: `dist` (m) and the [`bearing_ramp_table`] in `ramp` into `cost`.
pub fn declare(
    g: &mut Graph,
    [grid_u, cfg_u]: [UniformId; 2],
    grid: &GridSpec,
    [dist, ramp, cost]: [TensorId; 3],
) -> Result<OpId> {
    g.op(&SHADER, "costmap")
        .uniform("grid", grid_u)
        .uniform("cfg", cfg_u)
        .bind("dist_bits", dist)
        .bind("cost", cost)
        .bind("ramp", ramp)
        .dispatch(flat_groups(grid.cells() as u32))
}

/// Standalone GPU costmap over a pool of its own: an app with its own distance map (or the
/// output of [`crate::geometry::edt::EdtGpu`]) gets `C` without building a pool. The twin of
/// [`costmap_cpu`] with [`CostmapConfig::params`].
pub struct CostmapGpu {
    runner: Runner,
    grid: GridSpec,
    cost: TensorId,
}

impl CostmapGpu {
    /// A costmap for `grid` seen by `camera` with `cfg` (all validated).
    pub fn new(
        ctx: &GpuContext,
        grid: &GridSpec,
        camera: &Camera,
        cfg: &CostmapConfig,
    ) -> Result<Self> {
        grid.validate()?;
        camera.validate()?;
        cfg.validate()?;
        let bytes = grid.cells() as u64 * 4;
        let params = cfg.params(camera);
        let mut g = Graph::new();
        let dist = g.input("costmap.dist", bytes)?;
        let ramp = g.persistent("costmap.bearing_ramp", &bearing_ramp_table(grid, &params))?;
        let cost = g.output("costmap.cost", bytes)?;
        let ug = g.uniform("costmap.grid", &grid.params());
        let uc = g.uniform("costmap.params", &params);
        declare(&mut g, [ug, uc], grid, [dist, ramp, cost])?;
        Ok(Self {
            runner: Runner::new(g, ctx, &[dist], &[cost])?,
            grid: *grid,
            cost,
        })
    }

    /// The costmap of `dist` (metres per cell, `+∞` where no obstacle), row-major.
    pub fn run(&self, ctx: &GpuContext, dist: &[f32]) -> Result<Vec<f32>> {
        check_dist(dist, &self.grid)?;
        self.runner.run_one(ctx, dist)
    }

    /// The pool (tests poison the output).
    pub fn pool(&self) -> &Pool {
        self.runner.pool()
    }

    /// The costmap tensor.
    pub fn output(&self) -> TensorId {
        self.cost
    }
}
