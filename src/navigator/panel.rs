//! A picture of one plan for people (the demo, `tinynav replay --out`): what the navigator saw,
//! the BEV maps it built and the trajectories it weighed.

use glam::Vec2;
use image::{Rgb, RgbImage};

use crate::navigator::{NavigatorConfig, Plan};

/// A blue → red colour ramp over `[0, 1]`.
pub fn ramp(t: f32) -> Rgb<u8> {
    let t = t.clamp(0.0, 1.0);
    let f = |c: f32| (255.0 * (1.5 - (4.0 * t - c).abs()).clamp(0.0, 1.0)) as u8;
    Rgb([f(3.0), f(2.0), f(1.0)])
}

/// The plan as one picture: RGB with the egress patch | occupancy | costmap | posterior P_K |
/// candidates (grey), the chosen trajectory (green) and g_t (yellow) on the costmap. `rgb` is the
/// frame the plan was made from (`H × W × 3`, the camera's size).
pub fn plan_panel(cfg: &NavigatorConfig, rgb: &[u8], p: &Plan) -> RgbImage {
    let cam = cfg.geometry.camera;
    let g = cfg.geometry.grid;
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let side = h; // BEV panels as tall as the image
    let mut img = RgbImage::from_pixel(w + 4 * (side + 6), h, Rgb([25, 25, 25]));
    // Inputs of the wrong size are drawn as far as they go, never indexed out of bounds.
    if rgb.len() == (w * h * 3) as usize {
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                img.put_pixel(x, y, Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
            }
        }
    }
    // Egress patch outline (encoder grid over the raw image).
    let (gr, gc) = p.egress_cell;
    let size =
        crate::encoder::InputSize::for_image(w as usize, h as usize, cfg.encoder_long_side, 14)
            .unwrap_or(crate::encoder::InputSize {
                height: 126,
                width: 224,
            });
    let (pw, ph) = (
        w as f32 * 14.0 / size.width as f32,
        h as f32 * 14.0 / size.height as f32,
    );
    let (x0, y0) = ((gc as f32 * pw) as u32, (gr as f32 * ph) as u32);
    for k in 0..(pw as u32) {
        for (xx, yy) in [(x0 + k, y0), (x0 + k, y0 + ph as u32 - 1)] {
            if xx < w && yy < h {
                img.put_pixel(xx, yy, Rgb([255, 255, 0]));
            }
        }
    }
    for k in 0..(ph as u32) {
        for (xx, yy) in [(x0, y0 + k), (x0 + pw as u32 - 1, y0 + k)] {
            if xx < w && yy < h {
                img.put_pixel(xx, yy, Rgb([255, 255, 0]));
            }
        }
    }
    let pmax = p
        .posterior
        .iter()
        .copied()
        .fold(0.0f32, f32::max)
        .max(1e-12);
    for k in 0..4u32 {
        let ox = w + 6 + k * (side + 6);
        for y in 0..side {
            for x in 0..side {
                let i = ((y * g.rows / side) * g.cols + x * g.cols / side) as usize;
                let c = match k {
                    0 => match p.occupancy.get(i) {
                        Some(2) => Rgb([220, 40, 40]),
                        Some(1) => Rgb([235, 235, 235]),
                        _ => Rgb([90, 90, 90]),
                    },
                    1 | 3 => ramp(p.cost.get(i).copied().unwrap_or(0.0)),
                    _ => ramp((p.posterior.get(i).copied().unwrap_or(0.0) / pmax).sqrt()),
                };
                img.put_pixel(ox + x, y, c);
            }
        }
    }
    // Candidates and the chosen trajectory on the last panel.
    let ox = w + 6 + 3 * (side + 6);
    let mut dot = |pt: Vec2, c: Rgb<u8>| {
        let fx = (g.y_max() - pt.y) / g.resolution / g.cols as f32 * side as f32;
        let fy = (g.x_max() - pt.x) / g.resolution / g.rows as f32 * side as f32;
        for dy in 0..2 {
            for dx in 0..2 {
                let (xx, yy) = (fx as i64 + dx, fy as i64 + dy);
                if xx >= 0 && yy >= 0 && (xx as u32) < side && (yy as u32) < side {
                    img.put_pixel(ox + xx as u32, yy as u32, c);
                }
            }
        }
    };
    for c in &p.candidates {
        for q in c {
            dot(*q, Rgb([170, 170, 170]));
        }
    }
    for q in &p.trajectory {
        dot(*q, Rgb([40, 230, 60]));
    }
    dot(p.local_goal, Rgb([255, 255, 0]));
    img
}
