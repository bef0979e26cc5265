//! Depth unprojection → BEV occupancy with observed-free space.
//!
//! **Obstacles.** Each valid depth pixel is unprojected to the robot frame; its cell is
//! **occupied** when the point's height is inside `[min_height, max_height]`.
//!
//! **Free space** is computed by bearing instead of by marching every ray. The view is cut into
//! bearing bins (in image-column units: bin = ⌊(c_x − f_x·tan β + W/2) / bin_px⌋, so with a level
//! camera each bin is exactly `bin_px` image columns). Pass 1 keeps, per bin, the farthest
//! horizontal range at which a pixel saw the floor or an obstacle (a point at height ≤
//! `max_height`; depth beyond `max_depth` counts as seeing up to `max_depth`). Pass 2 marks a cell
//! **free** when its centre lies in front of the camera closer than that range in its bin. That is
//! the union of the BEV rays of all pixels of the bin, but costs O(pixels + cells) instead of
//! O(pixels × ray length), with no gaps between rays. Rays that end above `max_height`
//! (ceilings, wall tops) say nothing about the floor under them and do not clear.
//!
//! Invalid depth (NaN, ±Inf, below `min_depth`, which covers 0 and negatives) is masked: it says
//! nothing. Cells nobody saw stay **unknown**. States combine by maximum (unknown < free <
//! occupied) and ranges by maximum, so the result does not depend on processing order: the GPU's
//! atomics and the CPU loop agree.

use crate::error::{Error, Result};
use crate::geometry::camera::{CameraParams, unproject_params};
use crate::geometry::grid::GridParams;
use crate::gpu::{COMMON_WGSL, GpuStruct, Graph, OpId, Shader, TensorId, UniformId, groups};

/// Cell never observed.
pub const UNKNOWN: u32 = 0;
/// Cell observed free.
pub const FREE: u32 = 1;
/// Cell observed occupied.
pub const OCCUPIED: u32 = 2;

/// Height band, depth range and bearing resolution.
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
    /// Width of a free-space bearing bin in image columns. 2 leaves no empty bins for pitches up
    /// to ~0.5 rad and is 2.7 cm wide at 6.4 m for the default camera.
    pub bin_px: u32,
    /// A cell is occupied when at least this many obstacle points fall in it (1 = any point;
    /// more filters depth noise: an isolated noisy floor pixel no longer makes an obstacle).
    pub min_points: u32,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        Self {
            min_depth: 0.1,
            max_depth: 5.0,
            min_height: 0.05,
            max_height: 1.0,
            bin_px: 2,
            min_points: 1,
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
                format!(
                    "need min_height < max_height, got [{}, {}]",
                    self.min_height, self.max_height
                ),
            ));
        }
        if self.bin_px == 0 || self.bin_px > 64 {
            return Err(Error::config("occupancy.bin_px", "must be in 1..=64"));
        }
        if self.min_points == 0 {
            return Err(Error::config("occupancy.min_points", "must be ≥ 1"));
        }
        Ok(())
    }

    /// Number of bearing bins for an image `width` pixels wide (bins span 2·width columns so a
    /// pitched camera's wider bearings still fit).
    pub fn bins(&self, width: u32) -> u32 {
        (2 * width).div_ceil(self.bin_px)
    }

    /// Uniform values.
    pub fn params(&self, width: u32) -> OccupancyParams {
        OccupancyParams {
            min_depth: self.min_depth,
            max_depth: self.max_depth,
            min_height: self.min_height,
            max_height: self.max_height,
            bin_px: self.bin_px as f32,
            n_bins: self.bins(width),
            min_points: self.min_points,
            ..Default::default()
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
        pub bin_px: f32,
        pub n_bins: u32,
        pub min_points: u32,
    }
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

/// Bearing bin and horizontal range of a robot-frame point seen from the camera, or `None` when
/// it is not in front of the camera or outside the bins. Same arithmetic as `bearing_bin` in the
/// shader.
pub fn bearing_bin(
    cam: &CameraParams,
    o: &OccupancyParams,
    x: f32,
    y: f32,
) -> Option<(usize, f32)> {
    let dx = x - cam.tx;
    let dy = y - cam.ty;
    if dx <= 1e-6 {
        return None;
    }
    let col = cam.cx - cam.fx * (dy / dx) + 0.5 * cam.width as f32;
    // floor(q) for q in [0, n_bins) is its truncation; outside, no bin (the shader's floor and
    // range test give the same bins; the cast avoids a libm call per pixel here).
    let q = col / o.bin_px;
    if !(q >= 0.0 && q < o.n_bins as f32) {
        return None;
    }
    Some((q as usize, (dx * dx + dy * dy).sqrt()))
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
    use rayon::prelude::*;
    let cells = grid.rows as usize * grid.cols as usize;
    let w = cam.width as usize;
    // Pass 1: obstacle points per cell and per-bin reach, over bands of rows in parallel; partial
    // grids merge by sum and `max`, so the result does not depend on the split (as with the
    // shader's atomics).
    let band = w * (cam.height as usize).div_ceil(8).max(1);
    let (count, reach) = depth
        .par_chunks(band)
        .enumerate()
        .map(|(k, chunk)| {
            let mut count = vec![0u32; cells];
            let mut reach = vec![0.0f32; cfg.n_bins as usize];
            let pixels = chunk.chunks_exact(w).enumerate().flat_map(|(r, row)| {
                let v = (k * band / w + r) as f32 + 0.5;
                row.iter()
                    .enumerate()
                    .map(move |(c, &d)| (c as f32 + 0.5, v, d))
            });
            for (u, v, d) in pixels {
                let (p, sees_floor) = match classify(d, cfg) {
                    DepthReading::Invalid => continue,
                    DepthReading::Far => (unproject_params(cam, u, v, cfg.max_depth), false),
                    DepthReading::Hit(z) => (unproject_params(cam, u, v, z), true),
                };
                if p.z > cfg.max_height {
                    continue;
                }
                if sees_floor && p.z >= cfg.min_height {
                    // In [0, rows) and [0, cols) the truncation is the floor.
                    let fr = (grid.x_max - p.x) / grid.res;
                    let fc = (grid.y_max - p.y) / grid.res;
                    if fr >= 0.0 && fc >= 0.0 && fr < grid.rows as f32 && fc < grid.cols as f32 {
                        count[fr as usize * grid.cols as usize + fc as usize] += 1;
                    }
                }
                if let Some((b, r)) = bearing_bin(cam, cfg, p.x, p.y) {
                    reach[b] = reach[b].max(r);
                }
            }
            (count, reach)
        })
        .reduce(
            || (vec![0u32; cells], vec![0.0f32; cfg.n_bins as usize]),
            |(mut s1, mut r1), (s2, r2)| {
                s1.iter_mut().zip(&s2).for_each(|(a, b)| *a += *b);
                r1.iter_mut().zip(&r2).for_each(|(a, b)| *a = a.max(*b));
                (s1, r1)
            },
        );
    // Pass 2: occupied cells (enough points), then free cells.
    let mut state: Vec<u32> = count
        .iter()
        .map(|&n| {
            if n >= cfg.min_points {
                OCCUPIED
            } else {
                UNKNOWN
            }
        })
        .collect();
    for (i, s) in state.iter_mut().enumerate() {
        let (r, c) = (
            (i / grid.cols as usize) as f32,
            (i % grid.cols as usize) as f32,
        );
        let x = grid.x_max - (r + 0.5) * grid.res;
        let y = grid.y_max - (c + 0.5) * grid.res;
        if let Some((b, range)) = bearing_bin(cam, cfg, x, y)
            && range < reach[b]
        {
            *s = (*s).max(FREE);
        }
    }
    Ok(state)
}

/// `occupancy.wgsl`.
pub const SHADER: Shader = Shader {
    name: "occupancy",
    source: include_str!("../../shaders/occupancy.wgsl"),
    prelude: &[
        CameraParams::WGSL,
        GridParams::WGSL,
        OccupancyParams::WGSL,
        COMMON_WGSL,
    ],
    specialise: &[],
    f16: false,
};

/// The two occupancy ops (points, then cells): `depth` (f32, camera image size) into `state`;
/// `reach` holds the per-bin ranges. Both `state` and `reach` must be cleared first.
pub fn declare(
    g: &mut Graph,
    [cam_u, grid_u, cfg_u]: [UniformId; 3],
    cam: &CameraParams,
    grid: &GridParams,
    [depth, state, reach]: [TensorId; 3],
) -> Result<[OpId; 2]> {
    let points = g
        .op(&SHADER, "occupancy_points")
        .uniform("cam", cam_u)
        .uniform("grid", grid_u)
        .uniform("cfg", cfg_u)
        .bind("depth_bits", depth)
        .bind("state", state)
        .bind("reach", reach)
        .dispatch([groups(cam.width, 16), groups(cam.height, 16), 1])?;
    let cells = g
        .op(&SHADER, "occupancy_cells")
        .uniform("cam", cam_u)
        .uniform("grid", grid_u)
        .uniform("cfg", cfg_u)
        .bind("state", state)
        .bind("reach", reach)
        .dispatch(crate::gpu::flat_groups(grid.rows * grid.cols))?;
    Ok([points, cells])
}
