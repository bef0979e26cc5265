//! Analytic depth for demos and tests: a floor plus axis-aligned boxes, ray-cast exactly.
//! (The full procedural simulator is a separate, feature-gated part; this is the minimum needed to
//! exercise the geometry stage with known answers.)

use glam::Vec3;

use crate::geometry::camera::Camera;

/// An axis-aligned box in the robot frame: `[lo, hi]` per axis (z up from the floor).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Box3 {
    /// Minimum corner.
    pub lo: [f32; 3],
    /// Maximum corner.
    pub hi: [f32; 3],
}

/// Z-depth per pixel (row-major, camera image size) of the floor `z = 0` and `boxes`; `+∞` where a
/// ray hits nothing.
pub fn render_depth(cam: &Camera, boxes: &[Box3]) -> Vec<f32> {
    let i = cam.intrinsics;
    let r = cam.rotation();
    let o = cam.position();
    let mut out = Vec::with_capacity((i.width * i.height) as usize);
    for v in 0..i.height {
        for u in 0..i.width {
            let dc = Vec3::new(
                (u as f32 + 0.5 - i.cx) / i.fx,
                (v as f32 + 0.5 - i.cy) / i.fy,
                1.0,
            );
            // With the camera-frame direction's z = 1, the ray parameter is the z-depth.
            let d = r * dc;
            let mut t = if d.z < -1e-9 {
                -o.z / d.z
            } else {
                f32::INFINITY
            };
            for b in boxes {
                if let Some(tb) = ray_box(o, d, b) {
                    t = t.min(tb);
                }
            }
            out.push(t);
        }
    }
    out
}

/// Entry parameter of the ray `o + t·d` into box `b` (slab method), if it enters at `t > 0`.
pub fn ray_box(o: Vec3, d: Vec3, b: &Box3) -> Option<f32> {
    let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a] < b.lo[a] || o[a] > b.hi[a] {
                return None;
            }
        } else {
            let (mut ta, mut tb) = ((b.lo[a] - o[a]) / d[a], (b.hi[a] - o[a]) / d[a]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
    }
    (t0 <= t1 && t0 > 0.0).then_some(t0)
}

/// A small fixed scene: a wall segment, a table-height box, a low step and a pillar.
pub fn demo_scene() -> Vec<Box3> {
    vec![
        Box3 {
            lo: [4.2, -2.5, 0.0],
            hi: [4.5, 0.4, 2.0],
        },
        Box3 {
            lo: [2.0, 0.6, 0.0],
            hi: [2.6, 1.3, 0.7],
        },
        Box3 {
            lo: [1.6, -1.2, 0.0],
            hi: [1.9, -0.7, 0.12],
        },
        Box3 {
            lo: [3.0, -0.3, 0.0],
            hi: [3.25, -0.05, 1.8],
        },
    ]
}

/// RGB of the same scene (`H × W × 3` u8): a checkered floor, each box a colour of its own,
/// darkened with distance, and a pale sky where nothing is hit.
pub fn render_rgb(cam: &Camera, boxes: &[Box3]) -> Vec<u8> {
    const PALETTE: [[f32; 3]; 6] = [
        [200.0, 80.0, 60.0],
        [70.0, 140.0, 200.0],
        [90.0, 170.0, 90.0],
        [210.0, 180.0, 70.0],
        [150.0, 90.0, 170.0],
        [80.0, 180.0, 170.0],
    ];
    let i = cam.intrinsics;
    let r = cam.rotation();
    let o = cam.position();
    let mut out = Vec::with_capacity((i.width * i.height * 3) as usize);
    for v in 0..i.height {
        for u in 0..i.width {
            let d = r * Vec3::new(
                (u as f32 + 0.5 - i.cx) / i.fx,
                (v as f32 + 0.5 - i.cy) / i.fy,
                1.0,
            );
            let mut best = (f32::INFINITY, None);
            if d.z < -1e-9 {
                best = (-o.z / d.z, None);
            }
            for (k, b) in boxes.iter().enumerate() {
                if let Some(t) = ray_box(o, d, b)
                    && t < best.0
                {
                    best = (t, Some(k));
                }
            }
            let rgb = match best {
                (t, _) if !t.is_finite() => [200.0, 215.0, 235.0],
                (t, Some(k)) => PALETTE[k % PALETTE.len()].map(|c| c / (1.0 + 0.15 * t)),
                (t, None) => {
                    let p = o + d * t;
                    let check = ((p.x * 2.0).floor() + (p.y * 2.0).floor()) as i64 & 1;
                    let g = if check == 0 { 150.0 } else { 110.0 };
                    [g / (1.0 + 0.1 * t); 3]
                }
            };
            out.extend(rgb.map(|c| c.clamp(0.0, 255.0) as u8));
        }
    }
    out
}
