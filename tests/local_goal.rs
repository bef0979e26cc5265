//! The local goal g_t (soft arg-max pixel → ray ∩ ground → depth clamp), the egress label splat
//! it inverts, and the Greville straight-line prior.

mod common;

use common::Rng;
use glam::Vec2;
use tinynav::geometry::bspline::{self, BsplineParams, GREVILLE_8};
use tinynav::geometry::{Camera, GridSpec};
use tinynav::navigator::local_goal::{
    LocalGoal, OCCLUSION_MARGIN, goal_from_pixel, soft_argmax_pixel, splat_target,
};

/// Patch centres of the default camera's 9×16 grid (40-pixel patches in the raw image).
fn patch_pixels(gh: usize, gw: usize, w: f32, h: f32) -> Vec<Vec2> {
    (0..gh * gw)
        .map(|i| {
            Vec2::new(
                ((i % gw) as f32 + 0.5) * w / gw as f32,
                ((i / gw) as f32 + 0.5) * h / gh as f32,
            )
        })
        .collect()
}

#[test]
fn soft_argmax_recovers_the_splatted_label_pixel() {
    let (gh, gw, w, h) = (9, 16, 640.0, 360.0);
    let px = patch_pixels(gh, gw, w, h);
    let mut rng = Rng::fresh("soft_argmax");
    for _ in 0..200 {
        // Anywhere between the outer patch centres.
        let p = Vec2::new(rng.range(20.0, 620.0), rng.range(20.0, 340.0));
        let t = splat_target(p, gh, gw, w, h);
        assert!((t.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let logits: Vec<f32> = t
            .iter()
            .map(|&v| if v > 0.0 { v.ln() } else { -1e30 })
            .collect();
        let (best, q) = soft_argmax_pixel(&logits, gh, gw, &px).unwrap();
        assert!((q - p).length() < 1e-2, "{p} -> {q}");
        assert!(t.iter().all(|&v| v <= t[best]));
    }
    // Beyond the outer centres the splat clamps to the edge patch.
    let t = splat_target(Vec2::new(0.0, 359.0), gh, gw, w, h);
    assert_eq!(t[8 * gw], 1.0);
    // A single dominant patch: its centre; no finite logit: none.
    let mut logits = vec![-5.0f32; gh * gw];
    logits[3 * gw + 7] = 20.0;
    let (b, q) = soft_argmax_pixel(&logits, gh, gw, &px).unwrap();
    assert_eq!(b, 3 * gw + 7);
    assert!((q - px[b]).length() < 1e-3);
    assert!(soft_argmax_pixel(&[f32::NAN; 144], gh, gw, &px).is_none());
}

#[test]
fn local_goal_is_accurate_within_5m_and_stops_before_occluders() {
    let cam = Camera::default();
    let cp = cam.params();
    let grid = GridSpec::default();
    let range = grid.x_max() - cam.position().x;
    let (gh, gw) = (9, 16);
    let (w, h) = (cam.intrinsics.width as f32, cam.intrinsics.height as f32);
    let lg = LocalGoal::new(&cam, grid, gh, gw);
    let mut rng = Rng::fresh("local_goal");
    let mut worst = 0.0f32;
    let mut n = 0;
    while n < 300 {
        // A ground point 1.4–5 m ahead inside the view: its label target → runtime g_t.
        let q = Vec2::new(rng.range(1.4, 5.0), rng.range(-2.0, 2.0));
        let Some((uv, _)) = cam.project(q.extend(0.0)) else {
            continue;
        };
        if !(20.0..=620.0).contains(&uv.x) || !(20.0..=340.0).contains(&uv.y) {
            continue;
        }
        n += 1;
        let t = splat_target(uv, gh, gw, w, h);
        let (_, _, g) = lg.from_target(&t, &[]).unwrap();
        worst = worst.max((g - q).length());
    }
    eprintln!("worst g_t error over 300 label points within 5 m: {worst:.4} m");
    assert!(
        worst <= 0.05,
        "g_t error {worst} m (the issue asks ≤ 0.3 m)"
    );
    // An occluder at camera depth 2 m in front of a ground point at ~4 m: g_t stops
    // OCCLUSION_MARGIN in front of it, on the same bearing.
    let ground = Vec2::new(4.0, 0.5);
    let (uv, _) = cam.project(ground.extend(0.0)).unwrap();
    let mut depth = vec![f32::NAN; (w * h) as usize];
    depth[uv.y as usize * w as usize + uv.x as usize] = 2.0;
    let g = goal_from_pixel(&cp, &grid, uv, &depth, range);
    let free = goal_from_pixel(&cp, &grid, uv, &[], range);
    assert!((free - ground).length() < 1e-3);
    let zc = g.x - cam.position().x; // camera z along the ray at zero pitch
    assert!(
        (zc - (2.0 - OCCLUSION_MARGIN)).abs() < 0.01,
        "{g}: camera z {zc}"
    );
    assert!(
        (g.y / g.x - ground.y / ground.x).abs() < 1e-4,
        "same bearing"
    );
    // Depth at the floor itself (no occluder) leaves g_t alone.
    depth[uv.y as usize * w as usize + uv.x as usize] = 4.0;
    assert!((goal_from_pixel(&cp, &grid, uv, &depth, range) - ground).length() < 1e-3);
}

#[test]
fn greville_prior_is_a_uniform_speed_straight_line() {
    let goal = Vec2::new(5.0, -1.5);
    let ctrl: Vec<f32> = GREVILLE_8
        .iter()
        .flat_map(|&t| [goal.x * t, goal.y * t])
        .collect();
    let p = BsplineParams::new(1, 8, 33);
    let s = bspline::eval_cpu(&p, &ctrl).unwrap();
    let step = goal.length() / 32.0;
    for k in 0..33 {
        let q = Vec2::new(s[2 * k], s[2 * k + 1]);
        let expect = goal * (k as f32 / 32.0);
        assert!((q - expect).length() < 1e-4, "sample {k}: {q} vs {expect}");
        if k > 0 {
            let prev = Vec2::new(s[2 * k - 2], s[2 * k - 1]);
            assert!(((q - prev).length() - step).abs() < 1e-4);
        }
    }
}

#[test]
fn episode_goal_is_clamped_along_its_bearing_into_the_window() {
    use tinynav::navigator::local_goal::clamp_into_window;
    let grid = GridSpec::default();
    // Inside: unchanged.
    let p = Vec2::new(3.0, -1.0);
    assert!((clamp_into_window(&grid, p) - p).length() < 1e-6);
    // Far ahead: on the far edge, same bearing.
    let q = clamp_into_window(&grid, Vec2::new(12.8, 2.0));
    assert!((q.x - (grid.x_max() - 1e-3)).abs() < 1e-4);
    assert!((q.y / q.x - 2.0 / 12.8).abs() < 1e-5);
    // Far to the side: on the side edge, same bearing.
    let q = clamp_into_window(&grid, Vec2::new(2.0, -8.0));
    assert!((q.y - (grid.y_min + 1e-3)).abs() < 1e-4);
    assert!((q.y / q.x - -4.0).abs() < 1e-3);
    // Behind: the near edge on its side.
    let q = clamp_into_window(&grid, Vec2::new(-5.0, 1.0));
    assert!(q.x < 0.01 && q.y > 0.0);
}
