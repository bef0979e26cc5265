//! Pinhole camera on the robot: intrinsics, extrinsics, projection, unprojection and the
//! pixel-ray ∩ ground-plane query used to turn an egress patch into a BEV goal.
//!
//! Frames: robot x forward, y left, z up (origin on the ground under the robot centre); camera
//! OpenCV (x right, y down, z forward). Pixel coordinates are continuous with the centre of pixel
//! column `i` at `u = i + 0.5`. Depth is z-depth along the optical axis, in metres.

use glam::{Mat3, Vec2, Vec3};

use crate::error::{Error, Result};
use crate::geometry::grid::GridSpec;
use crate::gpu::{Built, GpuContext, GpuStruct, Graph, Shader, TensorId, UniformId, flat_groups};

/// Pinhole intrinsics in pixels of the raw image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length x.
    pub fx: f32,
    /// Focal length y.
    pub fy: f32,
    /// Principal point x.
    pub cx: f32,
    /// Principal point y.
    pub cy: f32,
}

impl Intrinsics {
    /// Square pixels, centred principal point, given horizontal field of view in degrees.
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f32) -> Self {
        let f = (width as f32 / 2.0) / (hfov_deg.to_radians() / 2.0).tan();
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
        }
    }

    /// Angle from the optical axis to the left image edge (u = 0), radians.
    pub fn half_fov_left(&self) -> f32 {
        (self.cx / self.fx).atan()
    }

    /// Angle from the optical axis to the right image edge (u = width), radians.
    pub fn half_fov_right(&self) -> f32 {
        ((self.width as f32 - self.cx) / self.fx).atan()
    }
}

/// Camera mounting on the robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Extrinsics {
    /// Height of the optical centre above the ground (m).
    pub height: f32,
    /// Downward pitch (radians; positive looks down).
    pub pitch: f32,
    /// Forward offset of the optical centre from the robot centre (m).
    pub forward_offset: f32,
}

/// A camera: intrinsics plus mounting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Extrinsics.
    pub extrinsics: Extrinsics,
}

impl Default for Camera {
    /// The NavDP wheeled-benchmark camera: 640×360, HFOV 67.8°, 0.45 m high, level.
    fn default() -> Self {
        Self {
            intrinsics: Intrinsics::from_hfov(640, 360, 67.8),
            extrinsics: Extrinsics {
                height: 0.45,
                pitch: 0.0,
                forward_offset: 0.0,
            },
        }
    }
}

crate::gpu_struct! {
    /// GPU twin of [`Camera`]: intrinsics and the robot-from-camera rotation (row-major) and
    /// translation.
    pub struct CameraParams {
        pub width: u32,
        pub height: u32,
        pub fx: f32,
        pub fy: f32,
        pub cx: f32,
        pub cy: f32,
        pub r00: f32,
        pub r01: f32,
        pub r02: f32,
        pub r10: f32,
        pub r11: f32,
        pub r12: f32,
        pub r20: f32,
        pub r21: f32,
        pub r22: f32,
        pub tx: f32,
        pub ty: f32,
        pub tz: f32,
    }
}

/// How [`Camera::ray_ground`] found its point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct GroundFlags(pub u32);

impl GroundFlags {
    /// The ray missed the ground within range (horizon or beyond): the point was placed at the
    /// range limit along the ray's bearing.
    pub const CLAMPED_RANGE: u32 = 1;
    /// The point was pulled back along its bearing into the BEV window.
    pub const CLIPPED_WINDOW: u32 = 2;
    /// True when the ray hit the ground within range and inside the window.
    pub fn is_direct_hit(self) -> bool {
        self.0 == 0
    }
}

/// Margin kept inside the BEV window by the window clip (m).
pub const WINDOW_EPS: f32 = 1e-3;

/// Fixed-order 3×3 product used by CPU and GPU alike (keeps results comparable).
#[inline]
fn rot(p: &CameraParams, x: f32, y: f32, z: f32) -> [f32; 3] {
    [
        p.r00 * x + p.r01 * y + p.r02 * z,
        p.r10 * x + p.r11 * y + p.r12 * z,
        p.r20 * x + p.r21 * y + p.r22 * z,
    ]
}

impl Camera {
    /// Checks intrinsics and extrinsics.
    pub fn validate(&self) -> Result<()> {
        let i = &self.intrinsics;
        if i.width == 0 || i.height == 0 || i.width > 16384 || i.height > 16384 {
            return Err(Error::config(
                "camera.intrinsics",
                format!("image size {}×{} out of range", i.width, i.height),
            ));
        }
        for (name, v) in [("fx", i.fx), ("fy", i.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(
                    "camera.intrinsics",
                    format!("{name} must be finite and > 0, got {v}"),
                ));
            }
        }
        if !(i.cx.is_finite() && i.cy.is_finite()) {
            return Err(Error::config("camera.intrinsics", "cx, cy must be finite"));
        }
        let e = &self.extrinsics;
        if !(e.height.is_finite() && e.height > 0.0) {
            return Err(Error::config(
                "camera.extrinsics.height",
                format!("must be finite and > 0, got {}", e.height),
            ));
        }
        if !(e.pitch.is_finite() && e.pitch.abs() < 1.5 && e.forward_offset.is_finite()) {
            return Err(Error::config(
                "camera.extrinsics",
                "pitch must be finite with |pitch| < 1.5 rad; offset finite",
            ));
        }
        Ok(())
    }

    /// Robot-from-camera rotation: the OpenCV axes mapped to robot axes, then pitched down.
    pub fn rotation(&self) -> Mat3 {
        // Columns are the robot-frame images of camera x (right), y (down), z (forward).
        let base = Mat3::from_cols(
            Vec3::new(0.0, -1.0, 0.0),
            Vec3::new(0.0, 0.0, -1.0),
            Vec3::new(1.0, 0.0, 0.0),
        );
        // Positive pitch about robot +y turns forward (1,0,0) into (cos, 0, -sin): looking down.
        Mat3::from_rotation_y(self.extrinsics.pitch) * base
    }

    /// Optical centre in the robot frame.
    pub fn position(&self) -> Vec3 {
        Vec3::new(self.extrinsics.forward_offset, 0.0, self.extrinsics.height)
    }

    /// Uniform values for the shaders.
    pub fn params(&self) -> CameraParams {
        let r = self.rotation();
        let t = self.position();
        let i = &self.intrinsics;
        CameraParams {
            width: i.width,
            height: i.height,
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            r00: r.x_axis.x,
            r01: r.y_axis.x,
            r02: r.z_axis.x,
            r10: r.x_axis.y,
            r11: r.y_axis.y,
            r12: r.z_axis.y,
            r20: r.x_axis.z,
            r21: r.y_axis.z,
            r22: r.z_axis.z,
            tx: t.x,
            ty: t.y,
            tz: t.z,
            ..Default::default()
        }
    }

    /// Robot-frame point seen at continuous pixel `(u, v)` with z-depth `depth`.
    pub fn unproject(&self, u: f32, v: f32, depth: f32) -> Vec3 {
        unproject_params(&self.params(), u, v, depth)
    }

    /// Pixel `(u, v)` and z-depth of a robot-frame point, or `None` if it is not in front of the
    /// camera.
    pub fn project(&self, p: Vec3) -> Option<(Vec2, f32)> {
        let c = self.rotation().transpose() * (p - self.position());
        if c.z <= 1e-6 {
            return None;
        }
        let i = &self.intrinsics;
        Some((
            Vec2::new(i.fx * c.x / c.z + i.cx, i.fy * c.y / c.z + i.cy),
            c.z,
        ))
    }

    /// Where the ray through pixel `(u, v)` meets the ground (z = 0), in robot-frame x, y.
    ///
    /// If the ray points at or above the horizon, or meets the ground farther than `max_range`
    /// from the camera (horizontally), the point is placed `max_range` along the ray's bearing
    /// ([`GroundFlags::CLAMPED_RANGE`]). The result is then pulled back along the bearing into the
    /// BEV window, [`WINDOW_EPS`] inside its edges ([`GroundFlags::CLIPPED_WINDOW`]).
    pub fn ray_ground(
        &self,
        u: f32,
        v: f32,
        grid: &GridSpec,
        max_range: f32,
    ) -> (Vec2, GroundFlags) {
        ray_ground_params(&self.params(), &grid.params(), u, v, max_range)
    }
}

/// [`Camera::unproject`] on the uniform values (the exact arithmetic of the shaders).
pub fn unproject_params(p: &CameraParams, u: f32, v: f32, depth: f32) -> Vec3 {
    let xc = (u - p.cx) / p.fx * depth;
    let yc = (v - p.cy) / p.fy * depth;
    let r = rot(p, xc, yc, depth);
    Vec3::new(r[0] + p.tx, r[1] + p.ty, r[2] + p.tz)
}

/// [`Camera::ray_ground`] on the uniform values (the exact arithmetic of `camera.wgsl`).
pub fn ray_ground_params(
    p: &CameraParams,
    g: &crate::geometry::grid::GridParams,
    u: f32,
    v: f32,
    max_range: f32,
) -> (Vec2, GroundFlags) {
    let d = rot(p, (u - p.cx) / p.fx, (v - p.cy) / p.fy, 1.0);
    let mut flags = 0u32;
    let (mut px, mut py);
    let mut hit = false;
    px = 0.0;
    py = 0.0;
    if d[2] < -1e-6 {
        let s = -p.tz / d[2];
        px = p.tx + s * d[0];
        py = p.ty + s * d[1];
        let r = ((px - p.tx) * (px - p.tx) + (py - p.ty) * (py - p.ty)).sqrt();
        hit = r <= max_range;
    }
    if !hit {
        flags |= GroundFlags::CLAMPED_RANGE;
        let h = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let (dx, dy) = if h > 1e-9 {
            (d[0] / h, d[1] / h)
        } else {
            (1.0, 0.0)
        };
        px = p.tx + max_range * dx;
        py = p.ty + max_range * dy;
    }
    let (lox, hix) = (g.x_min + WINDOW_EPS, g.x_max - WINDOW_EPS);
    let (loy, hiy) = (g.y_min + WINDOW_EPS, g.y_max - WINDOW_EPS);
    if px < lox || px > hix || py < loy || py > hiy {
        flags |= GroundFlags::CLIPPED_WINDOW;
        let (vx, vy) = (px - p.tx, py - p.ty);
        let mut k = 1.0f32;
        if px > hix {
            k = k.min((hix - p.tx) / vx);
        }
        if px < lox {
            k = k.min((lox - p.tx) / vx);
        }
        if py > hiy {
            k = k.min((hiy - p.ty) / vy);
        }
        if py < loy {
            k = k.min((loy - p.ty) / vy);
        }
        k = k.max(0.0);
        px = (p.tx + k * vx).clamp(lox, hix);
        py = (p.ty + k * vy).clamp(loy, hiy);
    }
    (Vec2::new(px, py), GroundFlags(flags))
}

crate::gpu_struct! {
    /// Batch shape and range for `camera.wgsl`.
    pub struct GroundParams {
        pub n_points: u32,
        pub max_range: f32,
    }
}

/// `ground.wgsl`: `ground_point`, the pixel ray ∩ ground function shared by `camera.wgsl` and
/// `navigator.wgsl` (needs `CameraParams` and `GridParams` before it).
pub const GROUND_WGSL: &str = include_str!("../../shaders/ground.wgsl");

/// `camera.wgsl`.
pub const SHADER: Shader = Shader {
    name: "camera",
    source: include_str!("../../shaders/camera.wgsl"),
    prelude: &[
        CameraParams::WGSL,
        crate::geometry::grid::GridParams::WGSL,
        GroundParams::WGSL,
        GROUND_WGSL,
    ],
    specialise: &[],
    f16: false,
};

/// GPU ray ∩ ground for a batch of pixels: a one-op graph.
pub struct RayGroundGpu {
    graph: Built,
    pixels: TensorId,
    out: TensorId,
    params: UniformId,
    capacity: u32,
    max_range: f32,
}

impl RayGroundGpu {
    /// Kernel for up to `capacity` pixels per call.
    pub fn new(
        ctx: &GpuContext,
        cam: &Camera,
        grid: &GridSpec,
        max_range: f32,
        capacity: u32,
    ) -> Result<Self> {
        cam.validate()?;
        grid.validate()?;
        if !(max_range.is_finite() && max_range > 0.0) {
            return Err(Error::config("ground max_range", "must be finite and > 0"));
        }
        let capacity = capacity.max(1);
        let mut g = Graph::new();
        let pixels = g.input("ground.pixels", capacity as u64 * 8)?;
        let out = g.output("ground.out", capacity as u64 * 16)?;
        let ucam = g.uniform("camera", &cam.params());
        let ugrid = g.uniform("grid", &grid.params());
        // Rewritten by every run with its point count.
        let params = g.uniform("ground", &GroundParams::from_fields(capacity, max_range));
        g.op(&SHADER, "ray_ground")
            .uniform("cam", ucam)
            .uniform("grid", ugrid)
            .uniform("cfg", params)
            .bind("pixels", pixels)
            .bind("out", out)
            .dispatch(flat_groups(capacity))?;
        g.read_back(&[out]);
        Ok(Self {
            graph: g.build(ctx)?,
            pixels,
            out,
            params,
            capacity,
            max_range,
        })
    }

    /// Ground points for `pixels` (continuous pixel coordinates).
    pub fn run(
        &mut self,
        ctx: &GpuContext,
        pixels: &[[f32; 2]],
    ) -> Result<Vec<(Vec2, GroundFlags)>> {
        if pixels.is_empty() || pixels.len() > self.capacity as usize {
            return Err(Error::Shape {
                what: "ground query pixels",
                expected: format!("1..={}", self.capacity),
                got: format!("{}", pixels.len()),
            });
        }
        let n = pixels.len() as u32;
        let params = GroundParams::from_fields(n, self.max_range);
        self.graph.pool.write_uniform(ctx, self.params, &params);
        self.graph.dispatches[0].workgroups = flat_groups(n);
        let input = [(self.pixels, bytemuck::cast_slice(pixels))];
        let out = self.graph.run(ctx, &input, |_| {}, &[self.out])?;
        let v: Vec<[f32; 4]> = out.get(self.out)?;
        Ok(v[..n as usize]
            .iter()
            .map(|q| (Vec2::new(q[0], q[1]), GroundFlags(q[2] as u32)))
            .collect())
    }
}
