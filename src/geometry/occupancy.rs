//! Depth unprojection → BEV occupancy with observed-free space.
//!
//! Each valid depth pixel is unprojected to the robot frame. Its cell is **occupied** when the
//! point's height is inside `[min_height, max_height]`, otherwise (floor, overhead) **free**. Cells
//! the ray crosses before it (in the BEV plane, sampled every half cell from the camera) are
//! **free**. Depth beyond `max_depth` clears the ray up to `max_depth` and marks nothing occupied.
//! Invalid depth (NaN, ±Inf, below `min_depth`, which covers 0 and negatives) is masked: it says
//! nothing. Cells nobody saw stay **unknown**.
//!
//! States combine by maximum (unknown < free < occupied), so the result does not depend on the
//! order pixels are processed in: the GPU's atomics and the CPU loop agree.

use crate::gpu::{groups, Dispatch, GpuContext, GpuStruct, Pool, Shader, TensorId, UniformId, COMMON_WGSL};
use crate::error::{Error, Result};
use crate::geometry::camera::{unproject_params, CameraParams};
use crate::geometry::grid::GridParams;

/// Cell never observed.
pub const UNKNOWN: u32 = 0;
/// Cell observed free.
pub const FREE: u32 = 1;
/// Cell observed occupied.
pub const OCCUPIED: u32 = 2;

/// Height band, depth range and ray density.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OccupancyConfig {
    /// Depth below this (m) is invalid.
    pub min_depth: f32,
    /// Depth above this (m) only clears free space up to it.
    pub max_depth: f32,
    /// Points at or above this height (m) can be obstacles (below: floor).
    pub min_height: f32,
    /// Points at or below this height (m) are obstacles (above: overhead, the robot passes under).
    pub max_height: f32,
    /// Free-space rays are cast from every `free_ray_stride`-th pixel in x and y (obstacle marking
    /// uses every pixel). 2 keeps ray spacing under 3 cm at 5 m for the default camera.
    pub free_ray_stride: u32,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        Self {
            min_depth: 0.1,
            max_depth: 5.0,
            min_height: 0.05,
            max_height: 1.0,
            free_ray_stride: 2,
        }
    }
}

impl OccupancyConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let ok = self.min_depth.is_finite()
            && self.max_depth.is_finite()
            && self.min_depth > 0.0
            && self.max_depth > self.min_depth;
        if !ok {
            return Err(Error::config(
                "occupancy.depth range",
                format!(
                    "need 0 < min_depth < max_depth, finite; got [{}, {}]",
                    self.min_depth, self.max_depth
                ),
            ));
        }
        if !(self.min_height.is_finite()
            && self.max_height.is_finite()
            && self.max_height > self.min_height)
        {
            return Err(Error::config(
                "occupancy.height band",
                format!("need min_height < max_height, got [{}, {}]", self.min_height, self.max_height),
            ));
        }
        if self.free_ray_stride == 0 || self.free_ray_stride > 64 {
            return Err(Error::config("occupancy.free_ray_stride", "must be in 1..=64"));
        }
        Ok(())
    }

    /// Uniform values.
    pub fn params(&self) -> OccupancyParams {
        OccupancyParams {
            min_depth: self.min_depth,
            max_depth: self.max_depth,
            min_height: self.min_height,
            max_height: self.max_height,
            free_stride: self.free_ray_stride,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
        }
    }
}

crate::gpu_struct! {
    /// GPU twin of [`OccupancyConfig`].
    pub struct OccupancyParams {
        pub min_depth: f32,
        pub max_depth: f32,
        pub min_height: f32,
        pub max_height: f32,
        pub free_stride: u32,
        pub _pad0: u32,
        pub _pad1: u32,
        pub _pad2: u32,
    }
}

/// Cap on samples per free-space ray (guards tiny resolutions).
pub fn max_ray_samples(g: &GridParams) -> u32 {
    4 * (g.rows + g.cols)
}

/// What one depth value says.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DepthReading {
    /// Unusable: NaN, ±Inf, or below `min_depth` (includes 0 and negatives).
    Invalid,
    /// A surface at this depth.
    Hit(f32),
    /// Nothing within `max_depth`.
    Far,
}

/// Classifies a depth value (same tests as the shader, which works on the bit pattern).
pub fn classify(d: f32, c: &OccupancyParams) -> DepthReading {
    if !d.is_finite() || d < c.min_depth {
        DepthReading::Invalid
    } else if d > c.max_depth {
        DepthReading::Far
    } else {
        DepthReading::Hit(d)
    }
}

#[inline]
fn mark(state: &mut [u32], g: &GridParams, x: f32, y: f32, v: u32) {
    let fr = ((g.x_max - x) / g.res).floor();
    let fc = ((g.y_max - y) / g.res).floor();
    if fr >= 0.0 && fc >= 0.0 && fr < g.rows as f32 && fc < g.cols as f32 {
        let i = fr as usize * g.cols as usize + fc as usize;
        state[i] = state[i].max(v);
    }
}

/// Marks the cells from the camera to `(bx, by)` (exclusive) free: samples every half cell.
fn free_ray(state: &mut [u32], g: &GridParams, ax: f32, ay: f32, bx: f32, by: f32) {
    let (dx, dy) = (bx - ax, by - ay);
    let len = (dx * dx + dy * dy).sqrt();
    let n = ((len / (0.5 * g.res)).ceil() as u32).min(max_ray_samples(g));
    for k in 0..n {
        let s = k as f32 / n as f32;
        mark(state, g, ax + dx * s, ay + dy * s, FREE);
    }
}

/// Checks that `depth` has the camera's image size.
pub fn check_depth_shape(depth: &[f32], cam: &CameraParams) -> Result<()> {
    let n = cam.width as usize * cam.height as usize;
    if depth.len() != n {
        return Err(Error::Shape {
            what: "depth image",
            expected: format!("{}×{} = {n} values", cam.width, cam.height),
            got: format!("{} values", depth.len()),
        });
    }
    Ok(())
}

/// CPU reference of `occupancy.wgsl`: the state grid (row-major, [`UNKNOWN`]/[`FREE`]/[`OCCUPIED`]).
pub fn occupancy_cpu(
    depth: &[f32],
    cam: &CameraParams,
    grid: &GridParams,
    cfg: &OccupancyParams,
) -> Result<Vec<u32>> {
    check_depth_shape(depth, cam)?;
    let mut state = vec![UNKNOWN; grid.rows as usize * grid.cols as usize];
    let w = cam.width as usize;
    for (idx, &d) in depth.iter().enumerate() {
        let (i, j) = ((idx % w) as u32, (idx / w) as u32);
        let (u, v) = (i as f32 + 0.5, j as f32 + 0.5);
        let on_stride = i % cfg.free_stride == 0 && j % cfg.free_stride == 0;
        match classify(d, cfg) {
            DepthReading::Invalid => {}
            DepthReading::Far => {
                if on_stride {
                    let p = unproject_params(cam, u, v, cfg.max_depth);
                    free_ray(&mut state, grid, cam.tx, cam.ty, p.x, p.y);
                }
            }
            DepthReading::Hit(z) => {
                let p = unproject_params(cam, u, v, z);
                if on_stride {
                    free_ray(&mut state, grid, cam.tx, cam.ty, p.x, p.y);
                }
                let obstacle = p.z >= cfg.min_height && p.z <= cfg.max_height;
                mark(&mut state, grid, p.x, p.y, if obstacle { OCCUPIED } else { FREE });
            }
        }
    }
    Ok(state)
}

/// `occupancy.wgsl`.
pub const SHADER: Shader = Shader {
    name: "occupancy",
    source: include_str!("../../shaders/occupancy.wgsl"),
    prelude: &[CameraParams::WGSL, GridParams::WGSL, OccupancyParams::WGSL, COMMON_WGSL],
};

/// The unprojection dispatch: `depth` (f32, camera image size) into `state` (cleared before).
pub fn dispatch(
    ctx: &GpuContext,
    pool: &Pool,
    uniforms: [UniformId; 3],
    cam: &CameraParams,
    depth: TensorId,
    state: TensorId,
) -> Result<Dispatch> {
    let pipeline = ctx.pipeline(&SHADER, "occupancy")?;
    let bind_group = ctx.bind_group(
        "occupancy",
        &pipeline,
        vec![
            (0, pool.uniform_binding(uniforms[0])),
            (1, pool.uniform_binding(uniforms[1])),
            (2, pool.uniform_binding(uniforms[2])),
            (3, pool.binding(depth)),
            (4, pool.binding(state)),
        ],
    )?;
    Ok(Dispatch {
        label: "occupancy",
        pipeline,
        bind_group,
        workgroups: [groups(cam.width, 16), groups(cam.height, 16), 1],
    })
}
