//! Optional depth pre-filter: a 3×3 median over each pixel's valid neighbours, before
//! unprojection.
//!
//! Why: with depth noise σ ∝ z² a level camera's far floor pixels scatter up and down by several
//! centimetres, and the occupancy's height band (obstacles from 5 cm up) turns the high ones into
//! obstacles all over the window. A median keeps edges (a box's outline moves by at most a pixel)
//! while it removes isolated outliers, which a mean filter would smear into their neighbours.
//!
//! **Semantics** (CPU and WGSL alike): the window is the 3×3 neighbourhood with coordinates
//! clamped at the border (edge pixels repeat, as `scipy.ndimage`'s `mode="nearest"`). A value is
//! valid when finite and > 0; invalid ones (NaN, ±Inf, 0 = a dropout, negatives) are left out.
//! The output is the median of the valid values — the middle one for an odd count, the mean of
//! the two middle ones for an even count (`numpy.nanmedian`) — or 0 (invalid) when none is
//! valid. So holes of one pixel are filled from their neighbours and larger holes stay holes.

use crate::error::Result;
use crate::geometry::camera::CameraParams;
use crate::geometry::grid::GridParams;
use crate::geometry::occupancy::check_depth_shape;
use crate::gpu::{
    COMMON_WGSL, Dispatch, GpuContext, GpuStruct, Graph, OpId, Pool, Runner, Shader, TensorId,
    UniformId, groups,
};

/// Which filter runs on the depth before the geometry stage (part of [`GeometryConfig`]).
///
/// [`GeometryConfig`]: crate::geometry::GeometryConfig
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DepthFilter {
    /// The depth as given.
    #[default]
    None,
    /// 3×3 median over the valid neighbours (see the module docs).
    Median3,
}

fn valid(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

/// CPU reference of `depth_filter.wgsl`: the 3×3 median of the valid neighbours, per pixel
/// (`cam` gives the image size; `depth` must have it).
pub fn median3_cpu(depth: &[f32], cam: &CameraParams) -> Result<Vec<f32>> {
    check_depth_shape(depth, cam)?;
    use rayon::prelude::*;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let mut v = [0.0f32; 9];
            let mut n = 0;
            for dy in -1i64..=1 {
                let yy = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                for dx in -1i64..=1 {
                    let xx = (x as i64 + dx).clamp(0, w as i64 - 1) as usize;
                    let d = depth[yy * w + xx];
                    if valid(d) {
                        // Insertion into the sorted prefix.
                        let mut k = n;
                        while k > 0 && v[k - 1] > d {
                            v[k] = v[k - 1];
                            k -= 1;
                        }
                        v[k] = d;
                        n += 1;
                    }
                }
            }
            *o = match n {
                0 => 0.0,
                n if n % 2 == 1 => v[n / 2],
                n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
            };
        }
    });
    Ok(out)
}

/// Applies `filter` on the CPU (borrowing the input when there is nothing to do).
pub fn apply_cpu<'a>(
    filter: DepthFilter,
    depth: &'a [f32],
    cam: &CameraParams,
) -> Result<std::borrow::Cow<'a, [f32]>> {
    Ok(match filter {
        DepthFilter::None => std::borrow::Cow::Borrowed(depth),
        DepthFilter::Median3 => std::borrow::Cow::Owned(median3_cpu(depth, cam)?),
    })
}

/// `depth_filter.wgsl`.
pub const SHADER: Shader = Shader {
    name: "depth_filter",
    source: include_str!("../../shaders/depth_filter.wgsl"),
    prelude: &[CameraParams::WGSL, GridParams::WGSL, COMMON_WGSL],
    specialise: &[],
    f16: false,
};

/// The median op: `src` (f32, the camera's image size) into `dst` (same size).
pub fn declare(
    g: &mut Graph,
    cam_uniform: UniformId,
    cam: &CameraParams,
    src: TensorId,
    dst: TensorId,
) -> Result<OpId> {
    g.op(&SHADER, "depth_median3")
        .uniform("cam", cam_uniform)
        .bind("src_bits", src)
        .bind("dst", dst)
        .dispatch([groups(cam.width, 16), groups(cam.height, 16), 1])
}

/// The 3×3 median on its own pool (tests, benches, apps that only filter).
pub struct MedianGpu {
    runner: Runner,
    cam: CameraParams,
}

impl MedianGpu {
    /// A median filter for images of `cam`'s size.
    pub fn new(ctx: &GpuContext, cam: &crate::geometry::Camera) -> Result<Self> {
        cam.validate()?;
        let p = cam.params();
        let bytes = (p.width * p.height) as u64 * 4;
        let mut g = Graph::new();
        let src = g.input("depth_filter.src", bytes)?;
        let dst = g.output("depth_filter.dst", bytes)?;
        let u = g.uniform("camera", &p);
        declare(&mut g, u, &p, src, dst)?;
        Ok(Self {
            runner: Runner::new(g, ctx, &[src], &[dst])?,
            cam: p,
        })
    }

    /// Filters one depth image (upload, one submission, read-back).
    pub fn run(&self, ctx: &GpuContext, depth: &[f32]) -> Result<Vec<f32>> {
        check_depth_shape(depth, &self.cam)?;
        self.runner.run_one(ctx, depth)
    }

    /// The output tensor (tests poison it).
    pub fn output(&self) -> TensorId {
        self.runner.outputs()[0]
    }

    /// The pool.
    pub fn pool(&self) -> &Pool {
        self.runner.pool()
    }

    /// The dispatch (benches time it).
    pub fn dispatch(&self) -> &Dispatch {
        &self.runner.built().dispatches[0]
    }
}
