//! Whole pipeline: the GPU navigator's plan equals the CPU navigator's (same seed), on lavapipe in CI.

mod common;

use common::*;
use glam::Vec2;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, Precision};
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::heads::HeadsWeights;
use tinynav::navigator::{Plan, Pose2};
use tinynav::{Navigator, NavigatorConfig};

/// Navigators in these tests keep their plans' grids and candidates (what they compare).
fn detailed(cfg: NavigatorConfig) -> NavigatorConfig {
    NavigatorConfig {
        plan_detail: true,
        ..cfg
    }
}

/// Asserts the GPU plan equals the CPU plan within the written tolerances: egress patch and
/// occupancy identical, g_t ≤ 1e-4 m, posterior ≤ 1e-4 relative, candidate points ≤ 1e-3 m,
/// scores ≤ 1e-4, the same best candidate (or one scoring within 1e-4).
fn assert_same_plan(g: &Plan, c: &Plan, what: &str) {
    assert_eq!(g.egress_cell, c.egress_cell, "{what}: egress patch");
    assert!(
        (g.local_goal - c.local_goal).length() < 1e-4,
        "{what}: g_t {} vs {}",
        g.local_goal,
        c.local_goal
    );
    assert_eq!(
        g.detail().unwrap().occupancy,
        c.detail().unwrap().occupancy,
        "{what}: occupancy"
    );
    let cost_err = g
        .detail()
        .unwrap()
        .cost
        .iter()
        .zip(&c.detail().unwrap().cost)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(cost_err <= 1e-5, "{what}: costmap differs by {cost_err}");
    assert!(
        rel_err(
            &g.detail().unwrap().posterior,
            &c.detail().unwrap().posterior
        ) <= 1e-4,
        "{what}: posterior"
    );
    assert_eq!(
        g.detail().unwrap().candidates.len(),
        c.detail().unwrap().candidates.len()
    );
    for (a, b) in g
        .detail()
        .unwrap()
        .candidates
        .iter()
        .zip(&c.detail().unwrap().candidates)
    {
        for (p, q) in a.iter().zip(b) {
            assert!(
                (*p - *q).length() <= 1e-3,
                "{what}: candidate point {p} vs {q}"
            );
        }
    }
    for (a, b) in g.scores.iter().zip(&c.scores) {
        assert!(a == b || (a - b).abs() <= 1e-4, "{what}: score {a} vs {b}");
    }
    match (g.best, c.best) {
        (Some(a), Some(b)) => assert!(a == b || (c.scores[a] - c.scores[b]).abs() <= 1e-4),
        (a, b) => assert_eq!(a, b),
    }
    assert_eq!(g.fallback, c.fallback);
    assert_eq!(g.recovery, c.recovery, "{what}: recovery");
    if g.recovery == tinynav::Recovery::Route {
        for (p, q) in g.trajectory.iter().zip(&c.trajectory) {
            assert!((*p - *q).length() <= 1e-4, "{what}: route {p} vs {q}");
        }
    }
    if let Some(b) = g.best {
        assert_eq!(g.trajectory, g.detail().unwrap().candidates[b]);
        assert_eq!(g.control_points.len(), 8);
    }
}

fn navigators(cfg: &NavigatorConfig) -> (Navigator, Navigator) {
    navigators_with(cfg, fixture_heads().0)
}

fn navigators_with(cfg: &NavigatorConfig, heads: HeadsWeights) -> (Navigator, Navigator) {
    lean_navigators_with(&detailed(cfg.clone()), heads)
}

/// As [`navigators_with`], with `cfg` as it is (lean unless it asks for the plans' detail).
fn lean_navigators_with(cfg: &NavigatorConfig, heads: HeadsWeights) -> (Navigator, Navigator) {
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let cpu = Navigator::new_cpu(enc.clone(), heads.clone(), cfg.clone()).unwrap();
    let gpu = Navigator::new_gpu(ctx(), enc, heads, cfg.clone(), Precision::F32).unwrap();
    assert!(gpu.is_gpu() && !cpu.is_gpu());
    (cpu, gpu)
}

#[test]
fn gpu_plan_equals_cpu_plan() {
    let _g = gpu_lock();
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
    let (mut cpu, mut gpu) = navigators(&cfg);
    for (i, scene) in scenes.iter().enumerate() {
        let (rgb, depth) = (render_rgb(&cam, scene), render_depth(&cam, scene));
        let goal = Vec2::new(6.0, 1.5 - i as f32);
        let c = cpu.plan(&rgb, &depth, goal, [0.2, 0.05]).unwrap();
        let g = gpu.plan(&rgb, &depth, goal, [0.2, 0.05]).unwrap();
        eprintln!(
            "frame {i}: egress {:?}, g_t {}, best {:?}, GPU timings {:?}",
            g.egress_cell, g.local_goal, g.best, g.timings
        );
        assert_same_plan(&g, &c, &format!("frame {i}"));
    }
}

/// The depth median on both backends: a noisy frame (σ = 0.05·z², a few dropouts) gives the same
/// plan, and the filter changed the occupancy the plan saw.
#[test]
fn gpu_plan_equals_cpu_plan_with_median_depth() {
    let _g = gpu_lock();
    let mut cfg = NavigatorConfig {
        seed: 11,
        ..Default::default()
    };
    cfg.geometry.depth_filter = tinynav::geometry::DepthFilter::Median3;
    let cam = cfg.geometry.camera;
    let scene = demo_scene();
    let rgb = render_rgb(&cam, &scene);
    let mut depth = render_depth(&cam, &scene);
    let mut rng = Rng::fresh("navigator_median");
    for d in depth.iter_mut() {
        if rng.f32() < 0.03 {
            *d = 0.0;
        } else if d.is_finite() {
            // Uniform with σ = 0.05·z² (√3 σ half-width).
            *d += 0.05 * *d * *d * 1.732 * rng.range(-1.0, 1.0);
        }
    }
    let (mut cpu, mut gpu) = navigators(&cfg);
    let goal = Vec2::new(6.0, 0.5);
    let c = cpu.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
    let g = gpu.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
    assert_same_plan(&g, &c, "median frame");
    let plain = NavigatorConfig {
        geometry: tinynav::geometry::GeometryConfig {
            depth_filter: tinynav::geometry::DepthFilter::None,
            ..cfg.geometry
        },
        ..cfg.clone()
    };
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let mut unfiltered = Navigator::new_cpu(enc, fixture_heads().0, detailed(plain)).unwrap();
    let u = unfiltered.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
    assert_ne!(
        u.detail().unwrap().occupancy,
        c.detail().unwrap().occupancy,
        "the filter acted"
    );
}

/// `min_local_goal` on both backends: a wall 0.5 m ahead clamps g_t onto the robot, so the goal
/// clamped into the window replaces it — the same plan on the CPU and the GPU.
#[test]
fn gpu_plan_equals_cpu_plan_with_min_local_goal() {
    let _g = gpu_lock();
    let cfg = NavigatorConfig {
        seed: 13,
        min_local_goal: 1.0,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let rgb = render_rgb(&cam, &demo_scene());
    let wall = vec![0.5f32; (cam.intrinsics.width * cam.intrinsics.height) as usize];
    let (mut cpu, mut gpu) = navigators(&cfg);
    let goal = Vec2::new(9.0, 2.0);
    let c = cpu.plan(&rgb, &wall, goal, [0.1, 0.0]).unwrap();
    let g = gpu.plan(&rgb, &wall, goal, [0.1, 0.0]).unwrap();
    assert_same_plan(&g, &c, "wall frame");
    let want = tinynav::navigator::local_goal::clamp_into_window(&cfg.geometry.grid, goal);
    assert!(
        (c.local_goal - want).length() < 1e-5,
        "{} vs {want}",
        c.local_goal
    );
    let bad = NavigatorConfig {
        min_local_goal: f32::NAN,
        ..cfg
    };
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    assert!(Navigator::new_cpu(enc, fixture_heads().0, bad).is_err());
}

/// The same on the shipped trained heads, with one frame whose depth is a wall 1.5 m ahead (so
/// the local goal's depth clamp acts on both backends).
#[test]
fn gpu_plan_equals_cpu_plan_on_trained_heads() {
    let _g = gpu_lock();
    let heads = tinynav::navigator::builder::shipped_heads().unwrap();
    let cfg = NavigatorConfig {
        seed: 5,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let (mut cpu, mut gpu) = navigators_with(&cfg, heads);
    // A simulator frame (what the heads were trained on) whose egress lands beyond the blind
    // zone (row ≤ 7: the first such start, turned towards its goal), and the same RGB with its
    // depth replaced by a wall 1.5 m ahead — so the depth clamp of g_t acts on both backends.
    use tinynav::sim::{Episode, Family, Scene, gridplan::TrueMap, render::Renderer};
    let fam = Family::Commercial;
    let scene = Scene::generate(fam, fam.eval_seed(1));
    let map = TrueMap::new(&scene, tinynav::sim::bench::MAP_RES);
    let renderer = Renderer::new(cam);
    let (frame, goal) = (0..10)
        .filter_map(|i| Episode::sample(&scene, &map, i, fam.goal_range(), &Default::default()))
        .find_map(|ep| {
            let mut pose: Pose2 = ep.start.into();
            let to_goal = ep.goal - Vec2::new(pose.x, pose.y);
            pose.yaw = to_goal.y.atan2(to_goal.x);
            let f = renderer.render(&scene, pose);
            let goal = pose.to_robot(ep.goal);
            let p = cpu.plan(&f.rgb, &f.depth, goal, [0.25, -0.1]).unwrap();
            (p.egress_cell.0 <= 7).then_some((f, goal))
        })
        .expect("a start whose egress lands beyond the blind zone");
    cpu.reset();
    let wall = vec![1.5f32; frame.depth.len()];
    let synth = (
        render_rgb(&cam, &demo_scene()),
        render_depth(&cam, &demo_scene()),
    );
    let frames = [
        (&frame.rgb, &frame.depth, goal),
        (&frame.rgb, &wall, goal),
        (&synth.0, &synth.1, Vec2::new(7.0, -1.0)),
    ];
    for (i, (rgb, d, goal)) in frames.into_iter().enumerate() {
        let c = cpu.plan(rgb, d, goal, [0.25, -0.1]).unwrap();
        let g = gpu.plan(rgb, d, goal, [0.25, -0.1]).unwrap();
        eprintln!(
            "trained frame {i}: egress {:?}, g_t {}, best {:?}",
            g.egress_cell, g.local_goal, g.best
        );
        assert_same_plan(&g, &c, &format!("trained frame {i}"));
        if i == 1 {
            // Either clamped to 0.3 m before the wall, or a ground point no more than
            // OCCLUSION_TOL beyond the observed depth.
            assert!(
                c.local_goal.x <= 1.5 + 0.2 + 1e-3,
                "g_t beyond the wall: {}",
                c.local_goal
            );
            assert!(c.egress_cell.0 <= 7);
            assert!(c.local_goal.x <= 1.2 + 1e-3, "clamped: {}", c.local_goal);
        }
    }
}

/// The clearance refinement and the critic on the costmap (`critic_view_cost`) on both backends
/// (the shipped heads, the demo scene, three goals): the same plan, and the refinement moved
/// candidates (a plan without it differs).
#[test]
fn gpu_plan_equals_cpu_plan_with_refinement() {
    let _g = gpu_lock();
    let heads = tinynav::navigator::builder::shipped_heads().unwrap();
    let plain = NavigatorConfig {
        seed: 3,
        refine_clearance: 0.0,
        ..Default::default()
    };
    let cfg = NavigatorConfig {
        refine_clearance: 0.35,
        critic_view_cost: true,
        ..plain.clone()
    };
    let cam = cfg.geometry.camera;
    let (mut cpu, mut gpu) = navigators_with(&cfg, heads.clone());
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let mut unrefined = Navigator::new_cpu(enc, heads, detailed(plain)).unwrap();
    let rgb = render_rgb(&cam, &demo_scene());
    let depth = render_depth(&cam, &demo_scene());
    let mut moved = 0;
    for (i, goal) in [
        Vec2::new(7.0, -1.0),
        Vec2::new(6.0, 2.0),
        Vec2::new(8.0, 0.0),
    ]
    .into_iter()
    .enumerate()
    {
        let c = cpu.plan(&rgb, &depth, goal, [0.25, -0.1]).unwrap();
        let g = gpu.plan(&rgb, &depth, goal, [0.25, -0.1]).unwrap();
        let u = unrefined.plan(&rgb, &depth, goal, [0.25, -0.1]).unwrap();
        assert_same_plan(&g, &c, &format!("refined frame {i}"));
        moved += c
            .detail()
            .unwrap()
            .candidates
            .iter()
            .zip(&u.detail().unwrap().candidates)
            .filter(|(a, b)| a != b)
            .count();
    }
    eprintln!("refinement moved {moved} of 48 candidates");
    assert!(
        moved > 0,
        "the refinement moved no candidate: the test is vacuous"
    );
}

/// Collision memory on the GPU (`mark_contacts` before the EDT) gives the CPU's plan, frame after
/// frame with the robot moving; and a whole frame creates no buffer.
#[test]
fn gpu_collision_memory_and_no_buffers_per_frame() {
    let _g = gpu_lock();
    let cfg = NavigatorConfig {
        seed: 11,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let (mut cpu, mut gpu) = navigators(&cfg);
    let (pool, dispatches) = gpu.gpu_pool().unwrap();
    eprintln!(
        "GPU navigator: {dispatches} dispatches per frame; {}",
        pool.report()
    );
    let ctx = ctx();
    let mut created = None;
    let mut occupied0 = 0;
    for f in 0..4 {
        let pose = Pose2 {
            x: 0.1 * f as f32,
            y: 0.02 * f as f32,
            yaw: 0.05 * f as f32,
        };
        let hit = f == 1 || f == 2;
        let goal = Vec2::new(5.0, -0.5);
        let c = cpu
            .plan_with_odometry(&rgb, &depth, goal, [0.3, 0.0], Some(pose), hit)
            .unwrap();
        let g = gpu
            .plan_with_odometry(&rgb, &depth, goal, [0.3, 0.0], Some(pose), hit)
            .unwrap();
        assert_same_plan(&g, &c, &format!("odometry frame {f}"));
        // Same depth every frame: extra occupied cells come from the remembered contacts.
        let occupied = g
            .detail()
            .unwrap()
            .occupancy
            .iter()
            .filter(|&&s| s == 2)
            .count();
        eprintln!("frame {f}: {occupied} occupied cells");
        if f == 0 {
            occupied0 = occupied;
        } else {
            assert!(occupied > occupied0, "frame {f}: contacts not marked");
        }
        // The first frame may create driver-side objects lazily; none after it.
        match created {
            None => created = Some(ctx.buffers_created()),
            Some(n) => assert_eq!(ctx.buffers_created(), n, "frame {f} created buffers"),
        }
    }
    assert_eq!(cpu.remembered_contacts().len(), 2);
    // Per-stage GPU timestamps where the adapter has them.
    if gpu.set_profiling(true) {
        let g = gpu
            .plan(&rgb, &depth, Vec2::new(5.0, 0.0), [0.0; 2])
            .unwrap();
        let t = &g.timings;
        eprintln!("profiled GPU frame: {t:?}");
        assert!(t.encoder > 0.0 && t.geometry > 0.0 && t.generator > 0.0);
        assert!(t.encoder + t.egress + t.geometry + t.navpred + t.generator + t.critic <= t.total);
    } else {
        eprintln!("adapter has no timestamps: per-stage GPU timings unavailable");
    }
}

/// Bad input to the GPU navigator: typed errors, and all-invalid depth plans without panicking.
#[test]
fn gpu_bad_input() {
    let _g = gpu_lock();
    let cfg = NavigatorConfig::default();
    let cam = cfg.geometry.camera;
    let (mut cpu, mut gpu) = navigators(&cfg);
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let goal = Vec2::new(4.0, 0.0);
    assert!(gpu.plan(&rgb[3..], &depth, goal, [0.0; 2]).is_err());
    assert!(gpu.plan(&rgb, &depth[1..], goal, [0.0; 2]).is_err());
    assert!(gpu.plan(&rgb, &depth, Vec2::ZERO, [0.0; 2]).is_err());
    assert!(gpu.plan(&rgb, &depth, goal, [f32::NAN, 0.0]).is_err());
    let nan = vec![f32::NAN; depth.len()];
    let c = cpu
        .plan(&rgb, &nan, Vec2::new(-3.0, 1.0), [0.0; 2])
        .unwrap();
    let g = gpu
        .plan(&rgb, &nan, Vec2::new(-3.0, 1.0), [0.0; 2])
        .unwrap();
    assert_same_plan(&g, &c, "all-invalid depth, goal behind");
    assert!(
        g.detail().unwrap().occupancy.iter().all(|&s| s == 0),
        "nothing observed"
    );
}

/// A named frame: RGB, depth, goal, last command.
type Frame = (&'static str, Vec<u8>, Vec<f32>, Vec2, [f32; 2]);

/// What a frame came to: an error (its kind and the input it names) or a plan (fallback, the
/// turn side, a trajectory chosen).
#[derive(Debug, PartialEq)]
enum Verdict {
    Error(String),
    Plan {
        fallback: bool,
        turn: f32,
        recovery: tinynav::Recovery,
        chosen: bool,
    },
}

fn verdict(r: tinynav::Result<Plan>) -> Verdict {
    match r {
        Ok(p) => Verdict::Plan {
            fallback: p.fallback,
            turn: p.turn,
            recovery: p.recovery,
            chosen: p.best.is_some(),
        },
        Err(tinynav::Error::InvalidInput { what, .. }) => Verdict::Error(format!("input {what}")),
        Err(tinynav::Error::Shape { what, .. }) => Verdict::Error(format!("shape {what}")),
        Err(e) => Verdict::Error(format!("{e}")),
    }
}

/// The same bad frames (and finite heads that overflow) through both backends give the same
/// verdict: the same typed error, or the same kind of plan.
#[test]
fn bad_frames_get_the_same_verdict_on_both_backends() {
    let _g = gpu_lock();
    let cfg = NavigatorConfig::default();
    let cam = cfg.geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let n = depth.len();
    let goal = Vec2::new(4.0, 0.5);
    // Depth with 3 % valid pixels (below min_valid_depth = 5 %), the rest NaN / 0 / −1 / ±∞.
    let sparse: Vec<f32> = depth
        .iter()
        .enumerate()
        .map(|(i, &d)| match i % 100 {
            0..3 => d,
            k => [f32::NAN, 0.0, -1.0, f32::INFINITY, f32::NEG_INFINITY][k % 5],
        })
        .collect();
    let frames: Vec<Frame> = vec![
        ("clean", rgb.clone(), depth.clone(), goal, [0.2, 0.0]),
        (
            "NaN goal",
            rgb.clone(),
            depth.clone(),
            Vec2::new(f32::NAN, 1.0),
            [0.0; 2],
        ),
        (
            "huge goal",
            rgb.clone(),
            depth.clone(),
            Vec2::new(1e30, 0.0),
            [0.0; 2],
        ),
        (
            "∞ velocity",
            rgb.clone(),
            depth.clone(),
            goal,
            [f32::INFINITY, 0.0],
        ),
        (
            "huge velocity",
            rgb.clone(),
            depth.clone(),
            goal,
            [0.0, 1e6],
        ),
        (
            "short rgb",
            rgb[..rgb.len() - 3].to_vec(),
            depth.clone(),
            goal,
            [0.0; 2],
        ),
        (
            "long depth",
            rgb.clone(),
            [depth.clone(), vec![1.0]].concat(),
            goal,
            [0.0; 2],
        ),
        (
            "all-NaN depth",
            rgb.clone(),
            vec![f32::NAN; n],
            goal,
            [0.0; 2],
        ),
        ("all-zero depth", rgb.clone(), vec![0.0; n], goal, [0.0; 2]),
        ("3 % valid depth", rgb.clone(), sparse, goal, [0.0; 2]),
        ("depth 1e30", rgb.clone(), vec![1e30; n], goal, [0.0; 2]),
        (
            "black image",
            vec![0; rgb.len()],
            depth.clone(),
            goal,
            [0.0; 2],
        ),
    ];
    let (mut cpu, mut gpu) = navigators(&cfg);
    for (what, rgb, depth, goal, vel) in &frames {
        let c = verdict(cpu.plan(rgb, depth, *goal, *vel));
        let g = verdict(gpu.plan(rgb, depth, *goal, *vel));
        eprintln!("{what}: {c:?}");
        assert_eq!(g, c, "{what}: the backends disagree");
    }
    for (what, expect) in [
        ("all-NaN depth", true),
        ("all-zero depth", true),
        ("3 % valid depth", true),
    ] {
        let i = frames.iter().position(|f| f.0 == what).unwrap();
        let (_, rgb, depth, goal, vel) = &frames[i];
        let p = cpu.plan(rgb, depth, *goal, *vel).unwrap();
        assert_eq!(
            p.recovery == tinynav::Recovery::Stop,
            expect,
            "{what}: a blind frame stops"
        );
    }
    // Finite heads that overflow: the egress head (every logit ±∞ / NaN) is an error on both;
    // the generator (x0 ±∞ / NaN) poisons every candidate, so both fall back.
    let fix = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");
    for (tensor, tag) in [
        ("egress.head1.weight", "egress_overflow"),
        ("generator.fc3.weight", "generator_overflow"),
    ] {
        let heads = HeadsWeights::load(
            heads_with(tensor, f32::MAX, tag),
            format!("{fix}heads_random.json"),
        )
        .unwrap();
        let (mut cpu, mut gpu) = navigators_with(&cfg, heads);
        let c = verdict(cpu.plan(&rgb, &depth, goal, [0.2, 0.0]));
        let g = verdict(gpu.plan(&rgb, &depth, goal, [0.2, 0.0]));
        eprintln!("{tensor} at f32::MAX: {c:?}");
        assert_eq!(g, c, "{tensor} overflowing: the backends disagree");
        match tensor {
            "egress.head1.weight" => assert!(matches!(c, Verdict::Error(_))),
            _ => assert!(matches!(
                c,
                Verdict::Plan {
                    fallback: true,
                    chosen: false,
                    ..
                }
            )),
        }
    }
}

/// Obstacle memory on the GPU (`mark_contacts` marks the remembered cells and hands back the
/// depth's own occupied cells): the CPU's plan and the same memory, frame after frame, the robot
/// turning away from what it saw and going blind.
#[test]
fn gpu_obstacle_memory_equals_cpu() {
    let _g = gpu_lock();
    let cfg = NavigatorConfig {
        seed: 5,
        obstacle_frames: 4,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let blind = vec![f32::NAN; depth.len()];
    let (mut cpu, mut gpu) = navigators(&cfg);
    let goal = Vec2::new(4.0, 1.0);
    let mut marked_blind = 0;
    for f in 0..5 {
        let pose = Pose2 {
            x: 0.15 * f as f32,
            y: 0.0,
            yaw: 0.25 * f as f32,
        };
        let d = if f < 2 { &depth } else { &blind };
        let hit = f == 3;
        let c = cpu
            .plan_with_odometry(&rgb, d, goal, [0.3, 0.1], Some(pose), hit)
            .unwrap();
        let g = gpu
            .plan_with_odometry(&rgb, d, goal, [0.3, 0.1], Some(pose), hit)
            .unwrap();
        assert_same_plan(&g, &c, &format!("memory frame {f}"));
        assert_eq!(
            gpu.remembered_obstacles(),
            cpu.remembered_obstacles(),
            "frame {f}: the memories differ"
        );
        if f >= 2 {
            marked_blind += g
                .detail()
                .unwrap()
                .occupancy
                .iter()
                .filter(|&&s| s == 2)
                .count();
        }
    }
    eprintln!("{marked_blind} cells marked from memory on the blind frames");
    assert!(marked_blind > 20, "the memory marked nothing: vacuous");
}

/// `sides.wgsl` vs `sides::side_posterior` on random posteriors, odd grids and lines in every
/// direction (outputs poisoned first). Tolerance 1e-5 relative per cell: the kernel sums the
/// masses in a tree of f32s, the CPU in f64. A half without a way (and a `g_t` at the origin)
/// must come back as P itself, as the CPU's `None` makes the candidates read the whole P.
#[test]
fn gpu_side_posterior_equals_cpu() {
    use tinynav::geometry::Grid;
    use tinynav::geometry::GridSpec;
    use tinynav::navigator::sides::{Side, SidesGpu, side_posterior};
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("side_posterior_gpu");
    let mut halves_seen = [0usize; 2];
    for (rows, cols) in [(64u32, 64u32), (37, 29), (23, 41), (1, 300)] {
        let grid = GridSpec {
            rows,
            cols,
            resolution: 0.1,
            x_min: 0.0,
            y_min: -(cols as f32) * 0.05,
        };
        let k = SidesGpu::new(&ctx, &grid).unwrap();
        let n = grid.cells();
        for trial in 0..6 {
            let mut p: Vec<f32> = (0..n).map(|_| rng.f32().powi(8)).collect();
            if trial == 4 {
                // All the mass on one side of the line: the other half holds no way.
                for (i, v) in p.iter_mut().enumerate() {
                    let c = grid.cell_centre(i as u32 / cols, i as u32 % cols);
                    if c.y < 0.3 {
                        *v = 0.0;
                    }
                }
            }
            let s: f32 = p.iter().sum();
            p.iter_mut().for_each(|v| *v /= s.max(1e-30));
            let p = Grid::new("P", grid, p).unwrap();
            let gt = match trial {
                0 => Vec2::ZERO,
                4 => Vec2::new(2.0, 0.0),
                _ => Vec2::new(rng.range(-4.0, 6.0), rng.range(-3.0, 3.0)),
            };
            for t in [k.tensors().left, k.tensors().right] {
                k.pool().fill_u32(&ctx, t, 0x7fc0_dead).unwrap();
            }
            let [gl, gr] = k.run(&ctx, &p, gt).unwrap();
            for (side, got) in [(Side::Left, &gl), (Side::Right, &gr)] {
                let want = side_posterior(&p, gt, side);
                halves_seen[want.is_some() as usize] += 1;
                let want = want.unwrap_or_else(|| p.clone());
                assert_eq!(got.len(), n);
                for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-5 * b.abs().max(1e-6),
                        "{rows}×{cols} trial {trial} {side:?} cell {i}: GPU {a} vs CPU {b}"
                    );
                }
            }
        }
    }
    // Both outcomes exercised: real halves and "no way on that side".
    assert!(halves_seen[0] > 0 && halves_seen[1] > 0, "{halves_seen:?}");
}

/// Side-conditioned candidates on both backends give the same plans; the candidates on the whole
/// posterior are those of a navigator without sides (≤ 1e-5 m: the halves condition only their
/// own rows), and the side candidates differ from them (> 1 mm: the halves reach the generator).
#[test]
fn gpu_plan_equals_cpu_plan_with_side_candidates() {
    let _g = gpu_lock();
    let cfg = NavigatorConfig {
        seed: 5,
        side_candidates: 4,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let scene = vec![tinynav::geometry::synthetic::Box3 {
        lo: [2.0, -0.4, 0.0],
        hi: [2.4, 0.4, 0.8],
    }];
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let goal = Vec2::new(5.0, 0.0);
    let (mut cpu, mut gpu) = navigators(&cfg);
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let plain = NavigatorConfig {
        side_candidates: 0,
        ..cfg.clone()
    };
    let mut cpu0 = Navigator::new_cpu(enc, fixture_heads().0, detailed(plain)).unwrap();
    let c = cpu.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
    let g = gpu.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
    let c0 = cpu0.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
    assert_same_plan(&g, &c, "side candidates");
    let (cd, c0d) = (c.detail().unwrap(), c0.detail().unwrap());
    // Within 1e-5 m: the CPU GEMM sums 8 rows in another order than 16.
    for k in 0..16 {
        let d = cd.candidates[k]
            .iter()
            .zip(&c0d.candidates[k])
            .map(|(p, q)| (*p - *q).length())
            .fold(0.0f32, f32::max);
        if k < 8 {
            assert!(d <= 1e-5, "candidate {k} on P moved {d} m");
        } else {
            assert!(d > 1e-3, "side candidate {k} moved only {d} m");
        }
    }
}

/// The route search on both backends: with every candidate rejected, a lean GPU navigator (it
/// reads the posterior and the costmap back for the search alone) follows the CPU's route.
#[test]
fn gpu_route_equals_cpu_route() {
    let _g = gpu_lock();
    use tinynav::navigator::route::RouteConfig;
    use tinynav::{Recovery, RecoveryConfig};
    let cfg = NavigatorConfig {
        seed: 3,
        critic_clearance: 100.0,
        recovery: RecoveryConfig {
            route: RouteConfig::default(),
            ..Default::default()
        },
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let (mut cpu, mut gpu) = lean_navigators_with(&cfg, fixture_heads().0);
    let (rgb, depth) = (
        render_rgb(&cam, &demo_scene()),
        render_depth(&cam, &demo_scene()),
    );
    for goal in [Vec2::new(6.0, -1.0), Vec2::new(5.0, 2.0)] {
        let c = cpu.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
        let g = gpu.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
        assert!(g.detail.is_none() && c.detail.is_none());
        assert_eq!(c.recovery, Recovery::Route, "goal {goal}");
        assert_eq!(g.recovery, c.recovery, "goal {goal}");
        assert_eq!(g.trajectory.len(), c.trajectory.len());
        for (p, q) in g.trajectory.iter().zip(&c.trajectory) {
            assert!((*p - *q).length() <= 1e-4, "goal {goal}: route {p} vs {q}");
        }
    }
}
