//! From egress logits to the local goal `g_t` — the one function the runtime (CPU twin of
//! `local_goal` in `navigator.wgsl`) and the training-set labels share, so that the navigation
//! predictor and generator train on exactly the `g_t` they will see.
//!
//! 1. **Soft arg-max in pixel space**: the arg-max patch, then the softmax-weighted mean of the
//!    patch centres in its 3×3 neighbourhood (clipped at the grid edge). A head trained against the
//!    bilinear splat of the label pixel ([`splat_target`]) puts its mass on the 2×2 patches around
//!    that pixel, and this mean recovers the pixel itself — so `g_t` is not quantised to the four
//!    ground ranges of the patch-row centres (5.36, 2.68, 1.79, 1.34 m at the defaults).
//! 2. **Ray ∩ ground** of that pixel, clamped along its bearing to the range and into the window
//!    ([`crate::geometry::camera::ray_ground_params`]).
//! 3. **No farther than the depth seen along the ray**: when the depth at the pixel is more than
//!    [`OCCLUSION_TOL`] in front of the ground point (an obstacle occludes it), `g_t` moves along
//!    the ray to [`OCCLUSION_MARGIN`] in front of the observed surface.

use glam::{Vec2, Vec3};

use crate::geometry::camera::{CameraParams, ray_ground_params};
use crate::geometry::{Camera, GridSpec};

/// Depth this much (m, camera z) short of the ground point counts as an occluder.
pub const OCCLUSION_TOL: f32 = 0.2;
/// Distance (m, camera z) kept in front of an occluding surface.
pub const OCCLUSION_MARGIN: f32 = 0.3;

/// Arg-max patch (first index of the largest finite logit) and the soft arg-max pixel over its
/// 3×3 neighbourhood; `None` when no logit is finite. `pixels[i]`: centre of patch `i` (raw-image
/// pixels), row-major over the `gh × gw` grid.
pub fn soft_argmax_pixel(
    logits: &[f32],
    gh: usize,
    gw: usize,
    pixels: &[Vec2],
) -> Option<(usize, Vec2)> {
    let best = crate::geometry::critic::argmax(logits)?;
    let (r0, c0) = (best / gw, best % gw);
    let m = logits[best];
    let (mut wsum, mut acc) = (0.0f32, Vec2::ZERO);
    for r in r0.saturating_sub(1)..=(r0 + 1).min(gh - 1) {
        for c in c0.saturating_sub(1)..=(c0 + 1).min(gw - 1) {
            let z = logits[r * gw + c];
            if !z.is_finite() {
                continue;
            }
            let w = (z - m).exp();
            wsum += w;
            acc += pixels[r * gw + c] * w;
        }
    }
    Some((best, acc / wsum))
}

/// `g_t` for a pixel: ray ∩ ground within `max_range` and the window, then clamped along the ray
/// to the observed depth (`depth`: the camera's `H × W` metres; invalid values are ignored).
pub fn goal_from_pixel(
    cam: &CameraParams,
    grid: &GridSpec,
    px: Vec2,
    depth: &[f32],
    max_range: f32,
) -> Vec2 {
    let (g, _) = ray_ground_params(cam, &grid.params(), px.x, px.y, max_range);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let (ui, vi) = (
        (px.x.max(0.0) as usize).min(w - 1),
        (px.y.max(0.0) as usize).min(h - 1),
    );
    let z_obs = depth.get(vi * w + ui).copied().unwrap_or(f32::NAN);
    let t = Vec3::new(cam.tx, cam.ty, cam.tz);
    let fwd = Vec3::new(cam.r02, cam.r12, cam.r22);
    let rel = Vec3::new(g.x, g.y, 0.0) - t;
    let z_g = rel.dot(fwd);
    if z_obs.is_finite() && z_obs > 0.0 && z_g > 0.0 && z_obs < z_g - OCCLUSION_TOL {
        let s = ((z_obs - OCCLUSION_MARGIN) / z_g).max(0.0);
        let q = t + rel * s;
        return Vec2::new(q.x, q.y);
    }
    g
}

/// A robot-frame point clamped along its bearing from the robot into the BEV window (the "no
/// egress predictor" ablation's `g_t`); points behind the robot land on the window's near edge.
pub fn clamp_into_window(grid: &GridSpec, p: Vec2) -> Vec2 {
    const EPS: f32 = 1e-3;
    let (lox, hix) = (grid.x_min + EPS, grid.x_max() - EPS);
    let (loy, hiy) = (grid.y_min + EPS, grid.y_max() - EPS);
    let mut k = 1.0f32;
    if p.x > hix {
        k = k.min(hix / p.x);
    }
    if p.y > hiy {
        k = k.min(hiy / p.y);
    }
    if p.y < loy {
        k = k.min(loy / p.y);
    }
    let q = p * k.max(0.0);
    Vec2::new(q.x.clamp(lox, hix), q.y.clamp(loy, hiy))
}

/// The training target of the egress head for a label pixel: its bilinear splat over the patch
/// centres (`gh × gw` weights summing to 1; pixels beyond the outer centres clamp to the edge).
pub fn splat_target(px: Vec2, gh: usize, gw: usize, width: f32, height: f32) -> Vec<f32> {
    let mut t = vec![0.0f32; gh * gw];
    let fc = (px.x / (width / gw as f32) - 0.5).clamp(0.0, (gw - 1) as f32);
    let fr = (px.y / (height / gh as f32) - 0.5).clamp(0.0, (gh - 1) as f32);
    let (c0, r0) = (fc.floor() as usize, fr.floor() as usize);
    let (c1, r1) = ((c0 + 1).min(gw - 1), (r0 + 1).min(gh - 1));
    let (a, b) = (fc - c0 as f32, fr - r0 as f32);
    t[r0 * gw + c0] += (1.0 - a) * (1.0 - b);
    t[r0 * gw + c1] += a * (1.0 - b);
    t[r1 * gw + c0] += (1.0 - a) * b;
    t[r1 * gw + c1] += a * b;
    t
}

/// Centres of a `gh × gw` patch grid in raw-image pixels, row-major: the pixels the egress head's
/// patches stand for (the navigator's patch rays, the soft arg-max and the training labels all use
/// this one definition).
pub fn patch_centres(cam: &Camera, gh: usize, gw: usize) -> Vec<Vec2> {
    let i = cam.intrinsics;
    let (pw, ph) = (i.width as f32 / gw as f32, i.height as f32 / gh as f32);
    (0..gh * gw)
        .map(|k| Vec2::new(((k % gw) as f32 + 0.5) * pw, ((k / gw) as f32 + 0.5) * ph))
        .collect()
}

/// The local-goal function of one camera, grid and encoder patch grid (fixed at construction).
#[derive(Clone, Debug)]
pub struct LocalGoal {
    cam: CameraParams,
    grid: GridSpec,
    gh: usize,
    gw: usize,
    pixels: Vec<Vec2>,
    max_range: f32,
}

impl LocalGoal {
    /// For `cam`, the BEV `grid` and a `gh × gw` patch grid ([`patch_centres`]); ground points are
    /// clamped to the window's far edge along their bearing.
    pub fn new(cam: &Camera, grid: GridSpec, gh: usize, gw: usize) -> Self {
        Self {
            cam: cam.params(),
            max_range: grid.x_max() - cam.position().x,
            grid,
            gh,
            gw,
            pixels: patch_centres(cam, gh, gw),
        }
    }

    /// The runtime's `g_t` from egress logits: (arg-max patch, soft arg-max pixel, `g_t`);
    /// `None` when no logit is finite.
    pub fn from_logits(&self, logits: &[f32], depth: &[f32]) -> Option<(usize, Vec2, Vec2)> {
        let (best, px) = soft_argmax_pixel(logits, self.gh, self.gw, &self.pixels)?;
        Some((best, px, self.goal_from_pixel(px, depth)))
    }

    /// The paper's "sampling" ablation: a patch drawn from softmax(`logits`) by the uniform `u`
    /// in [0, 1) (inverse CDF), its centre pixel (no soft refinement) → `g_t`. Returns (patch,
    /// pixel, `g_t`); `None` when no logit is finite.
    pub fn sample(&self, logits: &[f32], u: f32, depth: &[f32]) -> Option<(usize, Vec2, Vec2)> {
        let m = crate::geometry::critic::argmax(logits).map(|i| logits[i])?;
        let w: Vec<f32> = logits
            .iter()
            .map(|&z| if z.is_finite() { (z - m).exp() } else { 0.0 })
            .collect();
        let total: f32 = w.iter().sum();
        let mut left = u.clamp(0.0, 1.0) * total;
        let mut pick = w.iter().rposition(|&x| x > 0.0)?;
        for (i, &x) in w.iter().enumerate() {
            if left < x {
                pick = i;
                break;
            }
            left -= x;
        }
        let px = self.pixels[pick];
        Some((pick, px, self.goal_from_pixel(px, depth)))
    }

    /// The `g_t` the runtime derives from a target distribution over the patches (as if the head
    /// output `ln target`): what the navigation predictor and generator are trained on.
    pub fn from_target(&self, target: &[f32], depth: &[f32]) -> Option<(usize, Vec2, Vec2)> {
        let logits: Vec<f32> = target
            .iter()
            .map(|&p| if p > 0.0 { p.ln() } else { -1e30 })
            .collect();
        self.from_logits(&logits, depth)
    }

    /// [`goal_from_pixel`] with this camera and grid.
    pub fn goal_from_pixel(&self, px: Vec2, depth: &[f32]) -> Vec2 {
        goal_from_pixel(&self.cam, &self.grid, px, depth, self.max_range)
    }
}
