//! Side-conditioned sampling: the posterior `P_K` split along the straight line robot → `g_t`.
//!
//! The generator reads the posterior strongly (a detour in `P` moves its curve by as much) but
//! its noise weakly, so when `P` holds a way round either side of an obstacle, sixteen samples
//! conditioned on the whole `P` fall on one side or average the two. Conditioning some of the
//! candidates on each half of `P` — the cells left of the line and the cells right of it, each
//! renormalised to the whole's mass — gives the critic a candidate on each side whenever the
//! posterior has one there; on a one-way frame the halves both hold that way and the candidates
//! agree. Cells within half a cell of the line belong to both halves.

use crate::error::Result;
use crate::geometry::grid::{Grid, GridParams, GridSpec};
use crate::gpu::{
    COMMON_WGSL, GpuContext, GpuStruct, Graph, OpId, Pool, Runner, Shader, TensorId, UniformId,
};
use glam::Vec2;

/// A half holding less than this share of `P`'s mass is not a way: its candidates use the
/// whole posterior instead of an amplified remnant.
pub const MIN_SIDE_MASS: f32 = 0.02;

/// Which half of the posterior a candidate group is conditioned on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// Cells left of the line robot → `g_t` (robot frame: +y is left).
    Left,
    /// Cells right of it.
    Right,
}

/// The half of `post` on `side` of the line from the robot to `gt`, scaled to `post`'s own
/// mass; `None` when that half holds less than [`MIN_SIDE_MASS`] of it (or `gt` is the origin,
/// which has no line).
pub fn side_posterior(post: &Grid<f32>, gt: Vec2, side: Side) -> Option<Grid<f32>> {
    let grid = post.spec();
    let len = gt.length();
    if len.is_nan() || len <= 0.0 {
        return None;
    }
    let dir = gt / len;
    let sign = match side {
        Side::Left => 1.0,
        Side::Right => -1.0,
    };
    let half_cell = 0.5 * grid.resolution;
    let mut out = vec![0.0f32; post.len()];
    let (mut total, mut kept) = (0.0f64, 0.0f64);
    for (i, (&p, o)) in post.iter().zip(out.iter_mut()).enumerate() {
        let c = grid.cell_centre(i as u32 / grid.cols, i as u32 % grid.cols);
        // Signed distance to the line (positive left of it).
        let d = sign * (dir.x * c.y - dir.y * c.x);
        total += p as f64;
        if d > -half_cell {
            *o = p;
            kept += p as f64;
        }
    }
    if kept.is_nan() || kept < MIN_SIDE_MASS as f64 * total || kept <= 0.0 {
        return None;
    }
    let s = (total / kept) as f32;
    for o in &mut out {
        *o *= s;
    }
    Grid::new("side posterior", *grid, out).ok()
}

/// The candidates `0..n` split into the groups the generator conditions differently: the first
/// `n − 2·side` on the whole posterior, then `side` on its left half, then `side` on its right
/// (`side` is at most `n / 2`).
pub fn groups(n: u32, side: u32) -> [(std::ops::Range<u32>, Option<Side>); 3] {
    let side = side.min(n / 2);
    let whole = n - 2 * side;
    [
        (0..whole, None),
        (whole..whole + side, Some(Side::Left)),
        (whole + side..n, Some(Side::Right)),
    ]
}

/// The WGSL twin of [`side_posterior`] (`shaders/sides.wgsl`, entry `side_posterior`).
pub const SHADER: Shader = Shader {
    name: "sides",
    source: include_str!("../../shaders/sides.wgsl"),
    prelude: &[GridParams::WGSL, COMMON_WGSL],
    specialise: &[],
    f16: false,
};

/// Pool tensors the side kernel reads and writes (each `cells` f32 but `goal`).
#[derive(Clone, Copy, Debug)]
pub struct SideTensors {
    /// The posterior P.
    pub post: TensorId,
    /// `[g_x, g_y, …]`: the frame's local goal.
    pub goal: TensorId,
    /// P's left half (or P).
    pub left: TensorId,
    /// P's right half (or P).
    pub right: TensorId,
}

/// The side-posterior op: `post` and `goal` into `left` and `right` (one workgroup: the masses
/// are a reduction).
pub fn declare(g: &mut Graph, grid: UniformId, t: &SideTensors) -> Result<OpId> {
    g.op(&SHADER, "side_posterior")
        .uniform("grid", grid)
        .bind("post", t.post)
        .bind("goal", t.goal)
        .bind("left", t.left)
        .bind("right", t.right)
        .dispatch([1, 1, 1])
}

/// Standalone GPU side kernel with its own pool (tests).
pub struct SidesGpu {
    runner: Runner,
    grid: GridSpec,
    tensors: SideTensors,
}

impl SidesGpu {
    /// The kernel for posteriors on `grid`.
    pub fn new(ctx: &GpuContext, grid: &GridSpec) -> Result<Self> {
        grid.validate()?;
        let bytes = grid.cells() as u64 * 4;
        let mut g = Graph::new();
        let tensors = SideTensors {
            post: g.input("sides.post", bytes)?,
            goal: g.input("sides.goal", 16)?,
            left: g.output("sides.left", bytes)?,
            right: g.output("sides.right", bytes)?,
        };
        let ugrid = g.uniform("grid", &grid.params());
        declare(&mut g, ugrid, &tensors)?;
        let t = &tensors;
        Ok(Self {
            runner: Runner::new(g, ctx, &[t.post, t.goal], &[t.left, t.right])?,
            grid: *grid,
            tensors,
        })
    }

    /// Both halves of `post` for the line to `gt` (each P itself where [`side_posterior`] says
    /// `None`).
    pub fn run(&self, ctx: &GpuContext, post: &Grid<f32>, gt: Vec2) -> Result<[Vec<f32>; 2]> {
        post.check_spec("posterior", &self.grid)?;
        let t = &self.tensors;
        let goal = [gt.x, gt.y, 0.0, 0.0];
        let inputs = [bytemuck::cast_slice(post), bytemuck::cast_slice(&goal)];
        let r = self.runner.run(ctx, &inputs)?;
        Ok([r.get(t.left)?, r.get(t.right)?])
    }

    /// Tensors (tests poison the outputs).
    pub fn tensors(&self) -> &SideTensors {
        &self.tensors
    }

    /// The pool.
    pub fn pool(&self) -> &Pool {
        self.runner.pool()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> GridSpec {
        GridSpec::default()
    }

    #[test]
    fn halves_split_at_the_line_and_keep_the_mass() {
        let g = grid();
        let n = g.cells();
        // Two blobs: one left (+y), one right (−y) of the x axis, and a ridge on the axis.
        let mut p = vec![0.0f32; n];
        for (i, v) in p.iter_mut().enumerate() {
            let c = g.cell_centre(i as u32 / g.cols, i as u32 % g.cols);
            let left = (-(c - Vec2::new(2.0, 1.0)).length_squared() * 8.0).exp();
            let right = 0.5 * (-(c - Vec2::new(2.0, -1.0)).length_squared() * 8.0).exp();
            *v = left + right;
        }
        let s: f32 = p.iter().sum();
        p.iter_mut().for_each(|v| *v /= s);
        let p = Grid::new("P", g, p).unwrap();
        let gt = Vec2::new(4.0, 0.0);
        let l = side_posterior(&p, gt, Side::Left).unwrap();
        let r = side_posterior(&p, gt, Side::Right).unwrap();
        for half in [&l, &r] {
            let m: f32 = half.iter().sum();
            assert!((m - 1.0).abs() < 1e-4, "mass {m}");
        }
        let centroid = |q: &[f32]| {
            q.iter().enumerate().fold(Vec2::ZERO, |a, (i, &v)| {
                a + v * g.cell_centre(i as u32 / g.cols, i as u32 % g.cols)
            })
        };
        assert!((centroid(&l).y - 1.0).abs() < 0.1, "{:?}", centroid(&l));
        assert!((centroid(&r).y + 1.0).abs() < 0.1, "{:?}", centroid(&r));
    }

    #[test]
    fn an_empty_half_is_not_a_way() {
        let g = grid();
        let mut p = vec![0.0f32; g.cells()];
        // All the mass at (2, 1): left of the line to (4, 0).
        let (r, c) = g.cell_of(2.0, 1.0).unwrap();
        p[(r * g.cols + c) as usize] = 1.0;
        let p = Grid::new("P", g, p).unwrap();
        assert!(side_posterior(&p, Vec2::new(4.0, 0.0), Side::Right).is_none());
        assert_eq!(
            side_posterior(&p, Vec2::new(4.0, 0.0), Side::Left).unwrap(),
            p
        );
        assert!(side_posterior(&p, Vec2::ZERO, Side::Left).is_none());
    }

    #[test]
    fn groups_cover_every_candidate_once() {
        for (n, s) in [(16, 0), (16, 4), (16, 8), (5, 2), (1, 0), (1, 8), (5, 8)] {
            let gs = groups(n, s);
            let mut seen = vec![0; n as usize];
            for (r, _) in &gs {
                for i in r.clone() {
                    seen[i as usize] += 1;
                }
            }
            assert!(seen.iter().all(|&k| k == 1), "{n} {s}");
            assert_eq!(gs[1].0.len() as u32, s.min(n / 2));
            assert_eq!(gs[2].0.len() as u32, s.min(n / 2));
        }
    }
}
