//! Ray-cast renderer: RGB (u8) and metric z-depth (f32) of a [`Scene`] for the runtime's pinhole
//! [`Camera`] on a robot pose, rows in parallel (rayon).
//!
//! Surfaces: a tiled floor (checker + grout lines), a panelled ceiling, and the obstacles' sides
//! and tops (base colour, baseboards on walls, darkened vertical and top edges). Shading: ambient +
//! a directional light + a small headlight term, then distance fog — so RGB carries floor vs
//! obstacle, edges and distance cues. Per frame the obstacles are culled to the view wedge and,
//! per image column, to the columns' azimuth range, so each pixel tests a handful of prisms.

use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Camera;
use crate::navigator::Pose2;
use crate::sim::Rng;
use crate::sim::scene::{Kind, Scene, Shape, rotate};

/// Optional sensor corruption (all off by default).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SensorNoise {
    /// Depth Gaussian noise σ = k·z² (m).
    pub depth_k: f32,
    /// Probability that a depth pixel drops out (reads 0, i.e. invalid).
    pub dropout: f32,
    /// RGB darkening factor (1 or 0 = none).
    pub darken: f32,
    /// RGB Gaussian noise σ (in 0–255 units).
    pub rgb_sigma: f32,
}

impl SensorNoise {
    /// Checks the values are finite and in range.
    pub fn validate(&self) -> Result<()> {
        let ok = [self.depth_k, self.dropout, self.darken, self.rgb_sigma]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
            && self.dropout <= 1.0;
        if ok {
            Ok(())
        } else {
            Err(Error::config("sensor noise", format!("{self:?}")))
        }
    }

    fn is_off(&self) -> bool {
        self.depth_k == 0.0
            && self.dropout == 0.0
            && (self.darken == 0.0 || self.darken == 1.0)
            && self.rgb_sigma == 0.0
    }
}

/// One rendered frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    /// `H × W × 3` u8, row-major.
    pub rgb: Vec<u8>,
    /// `H × W` z-depth (m); 0 where a sensor dropout happened.
    pub depth: Vec<f32>,
}

/// A ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter (z-depth for camera rays).
    pub t: f32,
    /// World point.
    pub point: Vec3,
    /// Surface normal.
    pub normal: Vec3,
    /// What was hit.
    pub surface: Surface,
}

/// The surface a ray hit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// The floor.
    Floor,
    /// The ceiling.
    Ceiling,
    /// Obstacle `i`'s side.
    Side(usize),
    /// Obstacle `i`'s top.
    Top(usize),
}

/// Casts the ray `o + t·d` (t > 0) against the scene's floor, ceiling and the obstacles `cand`
/// (indices; all when `None`). Nearest hit within `max_t`.
pub fn cast(scene: &Scene, o: Vec3, d: Vec3, max_t: f32, cand: Option<&[u32]>) -> Option<Hit> {
    const EPS: f32 = 1e-5;
    let mut best_t = max_t;
    let mut best: Option<Surface> = None;
    if d.z < -1e-9 {
        let t = -o.z / d.z;
        if t > EPS && t < best_t {
            best_t = t;
            best = Some(Surface::Floor);
        }
    } else if d.z > 1e-9 {
        let t = (scene.ceiling - o.z) / d.z;
        if t > EPS && t < best_t {
            best_t = t;
            best = Some(Surface::Ceiling);
        }
    }
    let (o2, d2) = (o.truncate(), d.truncate());
    let mut test = |i: usize| {
        let ob = &scene.obstacles[i];
        let Some((t0, t1)) = ob.ray_interval(o2, d2) else {
            return;
        };
        // z range of the prism along the ray.
        let (z0, z1) = if d.z.abs() < 1e-9 {
            if o.z < 0.0 || o.z > ob.height {
                return;
            }
            (f32::NEG_INFINITY, f32::INFINITY)
        } else {
            let (a, b) = (-o.z / d.z, (ob.height - o.z) / d.z);
            (a.min(b), a.max(b))
        };
        let enter = t0.max(z0);
        let exit = t1.min(z1);
        if enter <= exit && enter > EPS && enter < best_t {
            best_t = enter;
            best = Some(if t0 >= z0 {
                Surface::Side(i)
            } else {
                Surface::Top(i)
            });
        }
    };
    match cand {
        Some(c) => c.iter().for_each(|&i| test(i as usize)),
        None => (0..scene.obstacles.len()).for_each(&mut test),
    }
    let surface = best?;
    let point = o + d * best_t;
    let normal = match surface {
        Surface::Floor => Vec3::Z,
        Surface::Ceiling => -Vec3::Z,
        Surface::Top(_) => Vec3::Z,
        Surface::Side(i) => scene.obstacles[i].normal(point.truncate()).extend(0.0),
    };
    Some(Hit {
        t: best_t,
        point,
        normal,
        surface,
    })
}

/// Hash of integer lattice coordinates → [0, 1).
fn hash2(x: i32, y: i32, s: u32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8DA6_B343) ^ (y as u32).wrapping_mul(0xD816_3841) ^ s;
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297A_2D39);
    h ^= h >> 15;
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Albedo of a hit (before lighting).
fn albedo(scene: &Scene, h: &Hit) -> [f32; 3] {
    let p = h.point;
    match h.surface {
        Surface::Floor => {
            let (fx, fy) = (p.x / scene.tile, p.y / scene.tile);
            let (ix, iy) = (fx.floor() as i32, fy.floor() as i32);
            let mut c = scene.floor[((ix + iy) & 1) as usize];
            let k = 0.92 + 0.12 * hash2(ix, iy, scene.seed as u32);
            let (gx, gy) = (fx - fx.floor(), fy - fy.floor());
            let grout = gx.min(1.0 - gx).min(gy.min(1.0 - gy)) * scene.tile < 0.012;
            let k = if grout { k * 0.55 } else { k };
            c.iter_mut().for_each(|v| *v *= k);
            c
        }
        Surface::Ceiling => {
            let (fx, fy) = (p.x / 1.2, p.y / 1.2);
            let line = (fx - fx.round()).abs() < 0.01 || (fy - fy.round()).abs() < 0.01;
            if line { [0.55; 3] } else { [0.86, 0.86, 0.84] }
        }
        Surface::Side(i) | Surface::Top(i) => {
            let ob = &scene.obstacles[i];
            let mut c = ob.color;
            let top = matches!(h.surface, Surface::Top(_));
            // Edges: near a box's vertical edge, or near the top rim.
            let mut edge = false;
            if let Shape::Box { c: ctr, half, yaw } = ob.shape {
                let q = rotate(p.truncate() - ctr, -yaw);
                let d = half - q.abs();
                edge = if top {
                    d.x.min(d.y) < 0.02
                } else {
                    d.x.min(d.y) < 0.025
                };
            }
            if !top && ob.height - p.z < 0.025 {
                edge = true;
            }
            let mut k = if top { 1.1 } else { 1.0 };
            match ob.kind {
                Kind::Wall if p.z < 0.1 => k *= 0.5,
                Kind::Wall => k *= 0.95 + 0.05 * hash2((p.x * 20.0) as i32, (p.y * 20.0) as i32, 7),
                Kind::Furniture | Kind::Clutter | Kind::Low => {
                    // Horizontal grain bands.
                    k *= 0.9 + 0.1 * (p.z * 31.0 + i as f32).sin().abs();
                }
                Kind::Pillar => k *= 0.9 + 0.1 * ((p.z * 2.0).floor() as i32 & 1) as f32,
            }
            if edge {
                k *= 0.45;
            }
            c.iter_mut().for_each(|v| *v = (*v * k).min(1.0));
            c
        }
    }
}

/// Lit, fogged, gamma-encoded colour of a hit seen along `d`.
fn shade(scene: &Scene, h: &Hit, d: Vec3) -> [u8; 3] {
    let a = albedo(scene, h);
    let light = Vec3::new(0.4, 0.3, 0.85).normalize();
    let view = -d.normalize();
    let lum = 0.42 + 0.4 * h.normal.dot(light).max(0.0) + 0.25 * h.normal.dot(view).abs();
    let dist = h.t * d.length();
    let fog = (-dist * 0.045).exp();
    let fog_c = [0.62, 0.64, 0.68];
    let mut out = [0u8; 3];
    for k in 0..3 {
        let lin = (a[k] * lum).min(1.0) * fog + fog_c[k] * (1.0 - fog);
        out[k] = (lin.max(0.0).powf(1.0 / 2.2) * 255.0 + 0.5) as u8;
    }
    out
}

/// The renderer for one camera: per-pixel ray directions (robot frame, camera z = 1) and each
/// column's azimuth range, computed once.
pub struct Renderer {
    camera: Camera,
    rays: Vec<Vec3>,
    /// Per column: (min, max) azimuth of its rays in the robot frame.
    col_az: Vec<(f32, f32)>,
    /// Largest |azimuth| of any ray.
    half_fov: f32,
    /// Rays end here (m).
    pub max_range: f32,
}

/// Wraps an angle to (−π, π].
pub fn wrap(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    let mut a = a % t;
    if a > std::f32::consts::PI {
        a -= t;
    } else if a <= -std::f32::consts::PI {
        a += t;
    }
    a
}

impl Renderer {
    /// A renderer for `camera`.
    pub fn new(camera: Camera) -> Self {
        let i = camera.intrinsics;
        let rot = camera.rotation();
        let (w, h) = (i.width as usize, i.height as usize);
        let mut rays = Vec::with_capacity(w * h);
        for r in 0..h {
            for c in 0..w {
                let (u, v) = (c as f32 + 0.5, r as f32 + 0.5);
                rays.push(rot * Vec3::new((u - i.cx) / i.fx, (v - i.cy) / i.fy, 1.0));
            }
        }
        let mut col_az = vec![(f32::INFINITY, f32::NEG_INFINITY); w];
        let mut half_fov = 0.0f32;
        for (k, d) in rays.iter().enumerate() {
            let a = d.y.atan2(d.x);
            let e = &mut col_az[k % w];
            e.0 = e.0.min(a);
            e.1 = e.1.max(a);
            half_fov = half_fov.max(a.abs());
        }
        Self {
            camera,
            rays,
            col_az,
            half_fov,
            max_range: 40.0,
        }
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// World position of the camera on `pose`.
    pub fn camera_origin(&self, pose: Pose2) -> Vec3 {
        let p = self.camera.position();
        let xy = pose.to_odom(p.truncate());
        Vec3::new(xy.x, xy.y, p.z)
    }

    /// Per column, the obstacles whose angular extent overlaps the column's rays.
    fn column_lists(&self, scene: &Scene, pose: Pose2) -> Vec<Vec<u32>> {
        let o = self.camera_origin(pose).truncate();
        let mut cand: Vec<(u32, f32, f32)> = Vec::new(); // (index, bearing, half-width)
        for (i, ob) in scene.obstacles.iter().enumerate() {
            let v = ob.centre() - o;
            let rho = v.length();
            let r = ob.bound_radius() + 0.01;
            if rho - r > self.max_range {
                continue;
            }
            if rho <= r {
                cand.push((i as u32, 0.0, std::f32::consts::PI + 1.0));
                continue;
            }
            let b = wrap(v.y.atan2(v.x) - pose.yaw);
            let hw = (r / rho).asin();
            if b.abs() - hw <= self.half_fov + 1e-3 {
                cand.push((i as u32, b, hw));
            }
        }
        self.col_az
            .iter()
            .map(|&(a0, a1)| {
                cand.iter()
                    .filter(|&&(_, b, hw)| {
                        hw > std::f32::consts::PI || (b + hw >= a0 - 1e-3 && b - hw <= a1 + 1e-3)
                    })
                    .map(|c| c.0)
                    .collect()
            })
            .collect()
    }

    fn run(&self, scene: &Scene, pose: Pose2, with_rgb: bool) -> Frame {
        let i = self.camera.intrinsics;
        let (w, h) = (i.width as usize, i.height as usize);
        let lists = self.column_lists(scene, pose);
        let o = self.camera_origin(pose);
        let mut depth = vec![0.0f32; w * h];
        let mut rgb = if with_rgb {
            vec![0u8; w * h * 3]
        } else {
            Vec::new()
        };
        let body = |r: usize, drow: &mut [f32], crow: Option<&mut [u8]>| {
            let mut crow = crow;
            for c in 0..w {
                let d = rotate(self.rays[r * w + c].truncate(), pose.yaw)
                    .extend(self.rays[r * w + c].z);
                match cast(scene, o, d, self.max_range, Some(&lists[c])) {
                    Some(hit) => {
                        drow[c] = hit.t;
                        if let Some(cr) = crow.as_deref_mut() {
                            cr[3 * c..3 * c + 3].copy_from_slice(&shade(scene, &hit, d));
                        }
                    }
                    None => {
                        drow[c] = f32::INFINITY;
                        if let Some(cr) = crow.as_deref_mut() {
                            cr[3 * c..3 * c + 3].copy_from_slice(&[158, 163, 173]);
                        }
                    }
                }
            }
        };
        if with_rgb {
            depth
                .par_chunks_mut(w)
                .zip(rgb.par_chunks_mut(3 * w))
                .enumerate()
                .for_each(|(r, (dr, cr))| body(r, dr, Some(cr)));
        } else {
            depth
                .par_chunks_mut(w)
                .enumerate()
                .for_each(|(r, dr)| body(r, dr, None));
        }
        Frame { rgb, depth }
    }

    /// Renders RGB and depth on `pose`.
    pub fn render(&self, scene: &Scene, pose: Pose2) -> Frame {
        self.run(scene, pose, true)
    }

    /// Renders depth only (`rgb` empty): what depth-only planners need.
    pub fn render_depth(&self, scene: &Scene, pose: Pose2) -> Vec<f32> {
        self.run(scene, pose, false).depth
    }

    /// True if the world point `p` is visible from the camera on `pose`: inside the image and not
    /// occluded (the first hit along its ray is within `tol` of it).
    pub fn visible(&self, scene: &Scene, pose: Pose2, p: Vec3, tol: f32) -> Option<(f32, f32)> {
        let cam = self.camera;
        let local = pose.to_robot(p.truncate()).extend(p.z);
        let (uv, z) = cam.project(local)?;
        let (u, v) = (uv.x, uv.y);
        let i = cam.intrinsics;
        if !(u >= 0.0 && v >= 0.0 && u < i.width as f32 && v < i.height as f32) {
            return None;
        }
        let o = self.camera_origin(pose);
        let d = p - o;
        let hit = cast(scene, o, d / z, z + 1.0, None)?;
        (hit.t >= z - tol).then_some((u, v))
    }
}

/// Applies sensor corruption to a frame, deterministically from `seed`.
pub fn corrupt(frame: &mut Frame, noise: &SensorNoise, seed: u64) {
    if noise.is_off() {
        return;
    }
    frame
        .depth
        .par_chunks_mut(4096)
        .enumerate()
        .for_each(|(k, chunk)| {
            let mut rng = Rng::new(seed ^ (k as u64).wrapping_mul(0xA24B_AED4_963E_E407));
            for z in chunk {
                if noise.dropout > 0.0 && rng.unit() < noise.dropout {
                    *z = 0.0;
                } else if noise.depth_k > 0.0 && z.is_finite() {
                    *z = (*z + noise.depth_k * *z * *z * rng.normal()).max(0.0);
                }
            }
        });
    let dark = if noise.darken > 0.0 {
        noise.darken
    } else {
        1.0
    };
    if dark != 1.0 || noise.rgb_sigma > 0.0 {
        frame
            .rgb
            .par_chunks_mut(4096)
            .enumerate()
            .for_each(|(k, chunk)| {
                let mut rng = Rng::new(!seed ^ (k as u64).wrapping_mul(0x9FB2_1C65_1E98_DF25));
                for c in chunk {
                    let mut v = *c as f32 * dark;
                    if noise.rgb_sigma > 0.0 {
                        v += noise.rgb_sigma * rng.normal();
                    }
                    *c = v.round().clamp(0.0, 255.0) as u8;
                }
            });
    }
}
