//! Whole pipeline: the GPU navigator's plan equals the CPU navigator's (same seed), on lavapipe in CI.

mod common;

use common::*;
use glam::Vec2;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, Precision};
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::{Navigator, NavigatorConfig};

#[test]
fn gpu_plan_equals_cpu_plan() {
    let _g = gpu_lock();
    let ctx = ctx();
    let cfg = NavigatorConfig {
        seed: 3,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let boxes = vec![tinynav::geometry::synthetic::Box3 {
        lo: [2.5, -0.4, 0.0],
        hi: [2.8, 0.1, 0.8],
    }];
    let scenes = [demo_scene(), boxes];
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let (heads, _) = fixture_heads();
    let mut cpu = Navigator::new_cpu(enc.clone(), heads.clone(), cfg.clone()).unwrap();
    let mut gpu = Navigator::new_gpu(ctx.clone(), enc, heads, cfg, Precision::F32).unwrap();
    assert!(gpu.is_gpu() && !cpu.is_gpu());
    for (i, scene) in scenes.iter().enumerate() {
        let (rgb, depth) = (render_rgb(&cam, scene), render_depth(&cam, scene));
        let goal = Vec2::new(6.0, 1.5 - i as f32);
        let c = cpu.plan(&rgb, &depth, goal, [0.2, 0.05]).unwrap();
        let g = gpu.plan(&rgb, &depth, goal, [0.2, 0.05]).unwrap();
        eprintln!(
            "frame {i}: egress {:?}, g_t {}, best {:?}, GPU timings {:?}",
            g.egress_cell, g.local_goal, g.best, g.timings
        );
        assert_eq!(g.egress_cell, c.egress_cell, "frame {i}: egress patch");
        assert!(
            (g.local_goal - c.local_goal).length() < 1e-4,
            "frame {i}: g_t {} vs {}",
            g.local_goal,
            c.local_goal
        );
        assert_eq!(g.occupancy, c.occupancy, "frame {i}: occupancy");
        assert!(
            rel_err(&g.posterior, &c.posterior) <= 1e-4,
            "frame {i}: posterior"
        );
        for (a, b) in g.candidates.iter().zip(&c.candidates) {
            for (p, q) in a.iter().zip(b) {
                assert!(
                    (*p - *q).length() <= 1e-3,
                    "frame {i}: candidate point {p} vs {q}"
                );
            }
        }
        for (a, b) in g.scores.iter().zip(&c.scores) {
            assert!(
                a == b || (a - b).abs() <= 1e-4,
                "frame {i}: score {a} vs {b}"
            );
        }
        match (g.best, c.best) {
            (Some(a), Some(b)) => assert!(a == b || (c.scores[a] - c.scores[b]).abs() <= 1e-4),
            (a, b) => assert_eq!(a, b),
        }
        assert_eq!(g.fallback, c.fallback);
    }
}
