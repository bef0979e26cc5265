//! The CPU navigator end to end on the synthetic scene with stand-in encoder weights and
//! random-init heads (the fixtures): plans are well-formed, deterministic, and bad input is typed.

mod common;

use common::heads_with;
use glam::Vec2;
use tinynav::encoder::EncoderConfig;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::geometry::occupancy::OCCUPIED;
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::heads::HeadsWeights;
use tinynav::{Error, Navigator, NavigatorConfig};

/// Navigators in these tests keep their plans' grids and candidates (what they compare).
fn detailed(cfg: NavigatorConfig) -> NavigatorConfig {
    NavigatorConfig {
        plan_detail: true,
        ..cfg
    }
}

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");

fn navigator(seed: u64) -> Navigator {
    navigator_with(NavigatorConfig {
        seed,
        ..Default::default()
    })
}

/// The stand-in encoder and the random-init heads with `cfg`, keeping the plans' detail.
fn navigator_with(cfg: NavigatorConfig) -> Navigator {
    lean_navigator_with(detailed(cfg))
}

/// As [`navigator_with`], with `cfg` as it is (a lean navigator unless it asks for detail).
fn lean_navigator_with(cfg: NavigatorConfig) -> Navigator {
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let heads = HeadsWeights::load(
        format!("{FIX}heads_random.safetensors"),
        format!("{FIX}heads_random.json"),
    )
    .unwrap();
    Navigator::new_cpu(enc, heads, cfg).unwrap()
}

#[test]
fn plans_are_well_formed_and_deterministic() {
    let cfg = NavigatorConfig::default();
    let cam = cfg.geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let mut nav = navigator(7);
    let plan = nav
        .plan(&rgb, &depth, Vec2::new(8.0, 1.0), [0.2, 0.0])
        .unwrap();
    assert_eq!(plan.detail().unwrap().candidates.len(), 16);
    assert_eq!(plan.scores.len(), 16);
    let g = plan.local_goal;
    let grid = cfg.geometry.grid;
    assert!(
        grid.cell_of(g.x, g.y).is_some(),
        "g_t {g} inside the BEV window"
    );
    for c in &plan.detail().unwrap().candidates {
        assert_eq!(c.len(), 32);
        assert!(c[0].length() < 1e-5, "starts at the robot");
        assert!((c[31] - g).length() < 1e-4, "ends at g_t");
    }
    let s: f32 = plan.detail().unwrap().posterior.iter().sum();
    assert!((s - 1.0).abs() < 1e-4, "posterior sums to 1");
    match plan.best {
        Some(b) => {
            assert!(!plan.fallback && plan.trajectory == plan.detail().unwrap().candidates[b]);
            for p in &plan.trajectory {
                if let Some((r, c)) = grid.cell_of(p.x, p.y) {
                    assert_ne!(
                        plan.detail().unwrap().occupancy[(r * grid.cols + c) as usize],
                        OCCUPIED,
                        "chosen path crosses an obstacle"
                    );
                }
            }
            assert!(
                plan.scores
                    .iter()
                    .all(|&x| x >= plan.scores[b] || !x.is_finite())
            );
        }
        // No admissible candidate: a route search's way, or nothing to follow.
        None => assert!(
            plan.fallback
                && plan.trajectory.is_empty() != (plan.recovery == tinynav::Recovery::Route)
        ),
    }
    assert!(plan.timings.total >= plan.timings.encoder);
    // Same seed and frame → same plan.
    let again = navigator(7)
        .plan(&rgb, &depth, Vec2::new(8.0, 1.0), [0.2, 0.0])
        .unwrap();
    assert_eq!(
        again.detail().unwrap().candidates,
        plan.detail().unwrap().candidates
    );
    // Bad input.
    assert!(matches!(
        nav.plan(&rgb[1..], &depth, Vec2::new(3.0, 0.0), [0.0, 0.0]),
        Err(Error::Shape { .. })
    ));
    assert!(matches!(
        nav.plan(&rgb, &depth[1..], Vec2::new(3.0, 0.0), [0.0, 0.0]),
        Err(Error::Shape { .. })
    ));
    assert!(matches!(
        nav.plan(&rgb, &depth, Vec2::ZERO, [0.0, 0.0]),
        Err(Error::InvalidInput { .. })
    ));
    assert!(matches!(
        nav.plan(&rgb, &depth, Vec2::new(f32::NAN, 0.0), [0.0, 0.0]),
        Err(Error::InvalidInput { .. })
    ));
    // A goal behind the robot with all-invalid depth: a plan, and it is a stop (blind frame).
    let nan = vec![f32::NAN; depth.len()];
    let p = nav
        .plan(&rgb, &nan, Vec2::new(-4.0, 0.5), [0.0, 0.0])
        .unwrap();
    assert!(p.detail().unwrap().occupancy.iter().all(|&s| s == 0));
    assert_eq!(p.detail().unwrap().candidates.len(), 16);
    assert!(p.fallback && p.turn == 0.0 && p.trajectory.is_empty() && p.best.is_none());
    assert_eq!(p.recovery, tinynav::Recovery::Stop);
    assert_eq!(p.depth_valid_fraction, 0.0);
    // Zero, negative and infinite depth are invalid too; the real frame is not blind.
    let mut bad = depth.clone();
    for (i, d) in bad.iter_mut().enumerate() {
        *d = [0.0, -1.0, f32::INFINITY, f32::NEG_INFINITY][i % 4];
    }
    let p = nav
        .plan(&rgb, &bad, Vec2::new(4.0, 0.5), [0.0, 0.0])
        .unwrap();
    assert!(p.fallback && p.recovery == tinynav::Recovery::Stop && p.depth_valid_fraction == 0.0);
    let p = nav
        .plan(&rgb, &depth, Vec2::new(4.0, 0.5), [0.0, 0.0])
        .unwrap();
    assert!(p.depth_valid_fraction > 0.5, "{}", p.depth_valid_fraction);
}

/// Side-conditioned candidates condition only their own rows: the candidates on the whole
/// posterior are those of a navigator without sides (≤ 1e-5 m), the side ones differ (> 1 mm),
/// and a count above half the candidates is half of them.
#[test]
fn side_candidates_condition_only_their_own_rows() {
    let cam = NavigatorConfig::default().geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let goal = Vec2::new(6.0, 0.5);
    let plan = |side_candidates: u32, candidates: u32| {
        navigator_with(NavigatorConfig {
            seed: 9,
            side_candidates,
            candidates,
            ..Default::default()
        })
        .plan(&rgb, &depth, goal, [0.2, 0.0])
        .unwrap()
    };
    let (p0, p4) = (plan(0, 16), plan(4, 16));
    let (d0, d4) = (p0.detail().unwrap(), p4.detail().unwrap());
    // The same within 1e-5 m: the CPU GEMM blocks 8 rows differently from 16, so the sums'
    // order (not the inputs) differs.
    let far = |a: &[Vec2], b: &[Vec2]| {
        a.iter()
            .zip(b)
            .map(|(p, q)| (*p - *q).length())
            .fold(0.0f32, f32::max)
    };
    for k in 0..8 {
        let d = far(&d0.candidates[k], &d4.candidates[k]);
        assert!(d <= 1e-5, "candidate {k} on P moved {d} m");
    }
    for k in 8..16 {
        let d = far(&d0.candidates[k], &d4.candidates[k]);
        assert!(d > 1e-3, "side candidate {k} moved only {d} m");
    }
    // 3 candidates, 8 a side asked: one on P, one on each half.
    let (q0, q8) = (plan(0, 3), plan(8, 3));
    let (e0, e8) = (q0.detail().unwrap(), q8.detail().unwrap());
    assert_eq!(e8.candidates.len(), 3);
    assert!(far(&e0.candidates[0], &e8.candidates[0]) <= 1e-5);
    for k in 1..3 {
        assert!(far(&e0.candidates[k], &e8.candidates[k]) > 1e-3, "{k}");
    }
}

#[test]
fn collision_memory_follows_odometry_and_expires() {
    use tinynav::Pose2;
    let cfg = NavigatorConfig {
        collision_frames: 2,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let grid = cfg.geometry.grid;
    let rgb = render_rgb(&cam, &[]);
    let depth = vec![f32::NAN; (cam.intrinsics.width * cam.intrinsics.height) as usize]; // sees nothing
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let heads = HeadsWeights::load(
        format!("{FIX}heads_random.safetensors"),
        format!("{FIX}heads_random.json"),
    )
    .unwrap();
    let mut nav = Navigator::new_cpu(enc, heads, detailed(cfg)).unwrap();
    let goal = Vec2::new(5.0, 0.0);
    let occupied_near = |p: &tinynav::Plan, at: Vec2| {
        let (r, c) = grid.cell_of(at.x, at.y).unwrap();
        p.detail().unwrap().occupancy[(r * grid.cols + c) as usize] == OCCUPIED
    };
    let home = Pose2 {
        x: 2.0,
        y: 1.0,
        yaw: std::f32::consts::FRAC_PI_2,
    };
    let p = nav
        .plan_with_odometry(&rgb, &depth, goal, [0.3, 0.0], Some(home), true)
        .unwrap();
    assert!(
        occupied_near(&p, Vec2::new(0.3, 0.0)),
        "contact 0.3 m ahead is occupied"
    );
    assert!(
        p.detail()
            .unwrap()
            .occupancy
            .iter()
            .filter(|&&s| s == OCCUPIED)
            .count()
            > 3
    );
    let q = nav.remembered_contacts()[0];
    assert!(
        (q - Vec2::new(2.0, 1.3)).length() < 1e-5,
        "stored in the odometry frame: {q}"
    );
    // The robot (facing odom +y) backed up 1 m: the remembered contact is now 1.3 m ahead.
    let back = Pose2 {
        x: 2.0,
        y: 0.0,
        yaw: std::f32::consts::FRAC_PI_2,
    };
    let p = nav
        .plan_with_odometry(&rgb, &depth, goal, [0.0, 0.0], Some(back), false)
        .unwrap();
    assert!(occupied_near(&p, Vec2::new(1.3, 0.0)) && !occupied_near(&p, Vec2::new(0.3, 0.0)));
    assert!(
        p.detail().unwrap().cost[{
            let (r, c) = grid.cell_of(1.3, 0.0).unwrap();
            (r * grid.cols + c) as usize
        }] == 1.0
    );
    // A failing frame (wrong depth size) in contact leaves the memory as it was.
    let before = nav.remembered_contacts();
    for _ in 0..5 {
        assert!(
            nav.plan_with_odometry(&rgb, &depth[1..], goal, [0.0, 0.0], Some(back), true)
                .is_err()
        );
    }
    assert_eq!(
        nav.remembered_contacts(),
        before,
        "failed frames remember nothing"
    );
    // Expired after collision_frames frames.
    let p = nav
        .plan_with_odometry(&rgb, &depth, goal, [0.0, 0.0], Some(back), false)
        .unwrap();
    assert!(
        p.detail().unwrap().occupancy.iter().all(|&s| s != OCCUPIED),
        "memory expired"
    );
    assert!(nav.remembered_contacts().is_empty());
    let bad = Pose2 {
        x: f32::NAN,
        ..back
    };
    assert!(matches!(
        nav.plan_with_odometry(&rgb, &depth, goal, [0.0, 0.0], Some(bad), false),
        Err(Error::InvalidInput { .. })
    ));
    // A contact with a known direction (the robot's left side) is remembered on that side, not
    // ahead.
    use tinynav::ContactReport;
    nav.reset();
    let p = nav
        .plan_with_odometry(
            &rgb,
            &depth,
            goal,
            [0.0, 0.0],
            Some(home),
            ContactReport::Towards(Vec2::new(0.0, 2.0)),
        )
        .unwrap();
    let q = nav.remembered_contacts()[0];
    assert!(
        (q - Vec2::new(1.7, 1.0)).length() < 1e-5,
        "left of a robot facing odom +y is odom -x: {q}"
    );
    assert!(!occupied_near(&p, Vec2::new(0.3, 0.0)));
    // collision_frames = 0: no memory at all, not even this frame.
    let mut off = Navigator::new_cpu(
        EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap(),
        HeadsWeights::load(
            format!("{FIX}heads_random.safetensors"),
            format!("{FIX}heads_random.json"),
        )
        .unwrap(),
        detailed(NavigatorConfig {
            collision_frames: 0,
            ..Default::default()
        }),
    )
    .unwrap();
    let p = off
        .plan_with_odometry(&rgb, &depth, goal, [0.3, 0.0], Some(home), true)
        .unwrap();
    assert!(p.detail().unwrap().occupancy.iter().all(|&s| s != OCCUPIED));
    assert!(off.remembered_contacts().is_empty());
    assert!(matches!(
        nav.plan_with_odometry(
            &rgb,
            &depth,
            goal,
            [0.0, 0.0],
            Some(home),
            ContactReport::Towards(Vec2::ZERO)
        ),
        Err(Error::InvalidInput { .. })
    ));
}

/// Obstacle memory: the cells the depth saw occupied are marked again, moved with the odometry,
/// where a later frame knows nothing — never where it sees free — for `obstacle_frames` frames
/// after the last sighting; failed frames, frames without odometry and `reset` behave.
#[test]
fn obstacle_memory_remembers_what_left_the_view() {
    use tinynav::Pose2;
    use tinynav::geometry::occupancy::FREE;
    let cfg = NavigatorConfig {
        obstacle_frames: 3,
        collision_frames: 0,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let grid = cfg.geometry.grid;
    let rgb = render_rgb(&cam, &demo_scene());
    let depth = render_depth(&cam, &demo_scene());
    let floor = render_depth(&cam, &[]);
    let blind = vec![f32::NAN; depth.len()];
    let mut nav = navigator_with(cfg.clone());
    let goal = Vec2::new(5.0, 0.0);
    let occupied = |p: &tinynav::Plan| -> Vec<usize> {
        (0..p.detail().unwrap().occupancy.len())
            .filter(|&i| p.detail().unwrap().occupancy[i] == OCCUPIED)
            .collect()
    };
    let home = Pose2 {
        x: 1.0,
        y: -2.0,
        yaw: 0.3,
    };
    let plan = |nav: &mut Navigator, d: &[f32], pose: Option<Pose2>| {
        nav.plan_with_odometry(&rgb, d, goal, [0.3, 0.0], pose, false)
            .unwrap()
    };
    // Frame 0 sees the boxes.
    let seen = occupied(&plan(&mut nav, &depth, Some(home)));
    assert!(
        seen.len() > 20,
        "the demo scene has obstacles: {}",
        seen.len()
    );
    assert_eq!(nav.remembered_obstacles().len(), seen.len());
    // Frame 1, blind, same pose: exactly the same cells.
    assert_eq!(occupied(&plan(&mut nav, &blind, Some(home))), seen);
    // Frame 2, the robot turned 45° left and moved: each remembered cell where odometry puts it.
    let turned = Pose2 {
        x: 1.2,
        y: -1.9,
        yaw: 0.3 + std::f32::consts::FRAC_PI_4,
    };
    let p = plan(&mut nav, &blind, Some(turned));
    let mut want: Vec<usize> = seen
        .iter()
        .filter_map(|&i| {
            let q = home.to_odom(grid.cell_centre(i as u32 / grid.cols, i as u32 % grid.cols));
            let r = turned.to_robot(q);
            grid.cell_of(r.x, r.y)
                .map(|(r, c)| (r * grid.cols + c) as usize)
        })
        .collect();
    want.sort();
    want.dedup();
    assert!(want.len() > 10);
    assert_eq!(occupied(&p), want);
    // Frame 3 back home sees the floor: what it sees free stays free, unknown cells remembered.
    let single = navigator_with(cfg.clone())
        .plan(&rgb, &floor, goal, [0.3, 0.0])
        .unwrap();
    let p = plan(&mut nav, &floor, Some(home));
    let mut free_kept = 0;
    for &i in &seen {
        if single.detail().unwrap().occupancy[i] == FREE {
            assert_eq!(
                p.detail().unwrap().occupancy[i],
                FREE,
                "cell {i} seen free now"
            );
            free_kept += 1;
        } else {
            assert_eq!(
                p.detail().unwrap().occupancy[i],
                OCCUPIED,
                "cell {i} unknown now"
            );
        }
    }
    assert!(free_kept > 0 && free_kept < seen.len(), "{free_kept}");
    // Only the depth refreshes the memory: frame 4 is past the last sighting + 3.
    let p = plan(&mut nav, &blind, Some(home));
    assert!(occupied(&p).is_empty(), "expired");
    assert!(nav.remembered_obstacles().is_empty());
    // A failed frame changes nothing; a frame without odometry uses no memory; reset forgets.
    plan(&mut nav, &depth, Some(home));
    let before = nav.remembered_obstacles();
    assert!(
        nav.plan_with_odometry(&rgb, &depth[1..], goal, [0.0; 2], Some(home), false)
            .is_err()
    );
    assert_eq!(nav.remembered_obstacles(), before);
    assert!(occupied(&plan(&mut nav, &blind, None)).is_empty());
    assert_eq!(nav.remembered_obstacles(), before);
    nav.reset();
    assert!(nav.remembered_obstacles().is_empty());
    assert!(occupied(&plan(&mut nav, &blind, Some(home))).is_empty());
    // obstacle_frames = 0 remembers nothing.
    let mut off = navigator_with(NavigatorConfig {
        obstacle_frames: 0,
        ..cfg
    });
    plan(&mut off, &depth, Some(home));
    assert!(off.remembered_obstacles().is_empty());
    assert!(occupied(&plan(&mut off, &blind, Some(home))).is_empty());
}

/// Heads whose JSON records ablated inputs (`training.inputs`) are fed as trained: zero
/// velocity, no goal features, or the occupancy map instead of the posterior (CPU only).
#[test]
fn heads_inputs_from_the_json_are_honoured() {
    use tinynav::heads::GeneratorInput;
    let dir = std::env::temp_dir().join(format!("tinynav_inputs_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{FIX}heads_random.json")).unwrap())
            .unwrap();
    let load = |inputs: serde_json::Value| {
        let mut j = base.clone();
        j["training"] = serde_json::json!({ "trained": true, "inputs": inputs });
        let p = dir.join("heads.json");
        std::fs::write(&p, j.to_string()).unwrap();
        HeadsWeights::load(format!("{FIX}heads_random.safetensors"), &p).unwrap()
    };
    let cfg = NavigatorConfig {
        seed: 4,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let nav = |h: HeadsWeights| Navigator::new_cpu(enc.clone(), h, detailed(cfg.clone())).unwrap();

    // No velocity: two commands give the same plan; with velocity they differ.
    let h = load(serde_json::json!({ "velocity": false }));
    assert!(!h.inputs.velocity && h.inputs.goal);
    let (mut a, mut b) = (nav(h.clone()), nav(h));
    let goal = Vec2::new(7.0, 1.0);
    let pa = a.plan(&rgb, &depth, goal, [0.0, 0.0]).unwrap();
    let pb = b.plan(&rgb, &depth, goal, [0.4, 0.3]).unwrap();
    assert_eq!(
        pa.detail().unwrap().candidates,
        pb.detail().unwrap().candidates
    );
    let full = load(serde_json::json!({}));
    assert_eq!(full.inputs, tinynav::heads::HeadsInputs::default());
    let (mut c, mut d) = (nav(full.clone()), nav(full));
    let pc = c.plan(&rgb, &depth, goal, [0.0, 0.0]).unwrap();
    let pd = d.plan(&rgb, &depth, goal, [0.4, 0.3]).unwrap();
    assert_ne!(
        pc.detail().unwrap().candidates,
        pd.detail().unwrap().candidates,
        "velocity conditions the generator"
    );

    // No goal: the egress cell does not depend on the goal.
    let h = load(serde_json::json!({ "goal": false }));
    let mut e = nav(h);
    let p1 = e
        .plan(&rgb, &depth, Vec2::new(7.0, 3.0), [0.2, 0.0])
        .unwrap();
    let p2 = e
        .plan(&rgb, &depth, Vec2::new(2.0, -4.0), [0.2, 0.0])
        .unwrap();
    assert_eq!(p1.egress_cell, p2.egress_cell);

    // Occupancy instead of the posterior: the "posterior" is the occupancy field.
    let h = load(serde_json::json!({ "generator": "occupancy" }));
    assert_eq!(h.inputs.generator, GeneratorInput::Occupancy);
    let mut f = nav(h.clone());
    let p = f.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap();
    let n = p.detail().unwrap().occupancy.len() as f32;
    for (q, s) in p
        .detail()
        .unwrap()
        .posterior
        .iter()
        .zip(&p.detail().unwrap().occupancy)
    {
        let want = match *s {
            OCCUPIED => 1.0,
            1 => 0.0,
            _ => 0.5,
        } / n;
        assert_eq!(*q, want);
    }
    // A misspelt input is a typed error, not a silent default.
    let mut j = base.clone();
    j["training"] = serde_json::json!({ "trained": true, "inputs": { "generator": "occupncy" } });
    let p = dir.join("bad.json");
    std::fs::write(&p, j.to_string()).unwrap();
    assert!(matches!(
        HeadsWeights::load(format!("{FIX}heads_random.safetensors"), &p),
        Err(Error::Weights { .. })
    ));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn non_finite_head_weights_are_refused_at_load() {
    for v in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let p = heads_with("egress.head2.bias", v, "nonfinite");
        match HeadsWeights::load(&p, format!("{FIX}heads_random.json")) {
            Err(Error::Weights { what, reason }) => {
                assert_eq!(what, "egress.head2.bias");
                assert!(reason.contains("finite"), "{reason}");
            }
            other => panic!("{v}: expected a weights error, got {:?}", other.err()),
        }
    }
}

/// Finite heads that overflow: `egress.head1` at f32::MAX drives every hidden unit to ±∞, so
/// every egress logit is non-finite — a frame that fails after its inputs were accepted.
fn overflowing_egress_heads() -> HeadsWeights {
    let p = heads_with("egress.head1.weight", f32::MAX, "overflow");
    HeadsWeights::load(&p, format!("{FIX}heads_random.json")).unwrap()
}

#[test]
fn a_failed_frame_leaves_the_collision_memory_as_it_was() {
    use tinynav::Pose2;
    let cfg = NavigatorConfig {
        collision_frames: 3,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let (rgb, depth) = (
        render_rgb(&cam, &demo_scene()),
        render_depth(&cam, &demo_scene()),
    );
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let mut nav = Navigator::new_cpu(enc, overflowing_egress_heads(), detailed(cfg)).unwrap();
    let pose = Pose2::default();
    for _ in 0..5 {
        let r = nav.plan_with_odometry(
            &rgb,
            &depth,
            Vec2::new(5.0, 0.0),
            [0.2, 0.0],
            Some(pose),
            true,
        );
        assert!(
            matches!(
                r,
                Err(Error::InvalidInput {
                    what: "egress head output",
                    ..
                })
            ),
            "non-finite egress logits are an error: {:?}",
            r.err()
        );
    }
    assert!(
        nav.remembered_contacts().is_empty(),
        "failed frames remember no contact: {:?}",
        nav.remembered_contacts()
    );
}

/// Every navigator setting is range-checked at construction with the field named: no abort in an
/// allocation (candidates = u32::MAX), no NaN radius accepted.
#[test]
fn navigator_config_is_validated_field_by_field() {
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let heads = HeadsWeights::load(
        format!("{FIX}heads_random.safetensors"),
        format!("{FIX}heads_random.json"),
    )
    .unwrap();
    let d = NavigatorConfig::default;
    let cases: Vec<(&str, NavigatorConfig)> = vec![
        (
            "navigator.candidates",
            NavigatorConfig {
                candidates: u32::MAX,
                ..d()
            },
        ),
        (
            "navigator.candidates",
            NavigatorConfig {
                candidates: 0,
                ..d()
            },
        ),
        (
            "navigator.samples",
            NavigatorConfig {
                samples: u32::MAX,
                ..d()
            },
        ),
        ("navigator.samples", NavigatorConfig { samples: 1, ..d() }),
        (
            "navigator.goal_sigma",
            NavigatorConfig {
                goal_sigma: 0.0,
                ..d()
            },
        ),
        (
            "navigator.goal_sigma",
            NavigatorConfig {
                goal_sigma: -1.0,
                ..d()
            },
        ),
        (
            "navigator.collision_radius",
            NavigatorConfig {
                collision_radius: f32::NAN,
                ..d()
            },
        ),
        (
            "navigator.contact_offset",
            NavigatorConfig {
                contact_offset: f32::NAN,
                ..d()
            },
        ),
        (
            "navigator.contact_offset",
            NavigatorConfig {
                contact_offset: 1e9,
                ..d()
            },
        ),
        (
            "navigator.collision_frames",
            NavigatorConfig {
                collision_frames: u32::MAX,
                ..d()
            },
        ),
        (
            "navigator.min_valid_depth",
            NavigatorConfig {
                min_valid_depth: 1.5,
                ..d()
            },
        ),
        (
            "navigator.encoder_long_side",
            NavigatorConfig {
                encoder_long_side: 1 << 20,
                ..d()
            },
        ),
        (
            "navigator.critic_clearance",
            NavigatorConfig {
                critic_clearance: f32::INFINITY,
                ..d()
            },
        ),
        (
            "navigator.refine_clearance",
            NavigatorConfig {
                refine_clearance: f32::NAN,
                ..d()
            },
        ),
        (
            "navigator.refine_iters",
            NavigatorConfig {
                refine_iters: u32::MAX,
                ..d()
            },
        ),
    ];
    for (field, cfg) in cases {
        match Navigator::new_cpu(enc.clone(), heads.clone(), cfg) {
            Err(Error::InvalidConfig { field: f, reason }) => {
                assert_eq!(f, field, "{reason}")
            }
            other => panic!("{field}: expected a config error, got {:?}", other.err()),
        }
    }
    // The encoder input of a huge camera is refused by the token cap, not an allocation.
    let mut cfg = d();
    cfg.geometry.camera.intrinsics =
        tinynav::geometry::camera::Intrinsics::from_hfov(8000, 6000, 67.8);
    cfg.encoder_long_side = 8000;
    let mut h = heads.clone();
    h.trained_for = Default::default();
    assert!(matches!(
        Navigator::new_cpu(enc, h, cfg),
        Err(Error::InvalidInput {
            what: "encoder input size",
            ..
        })
    ));
}

/// A frame whose every candidate is rejected (a wall right ahead, the critic's clearance larger
/// than the room) right after a bumper contact ahead backs up `back_up_frames` frames, then spins
/// on one side; a contact behind, or backing up switched off, spins at once.
#[test]
fn fallback_after_a_contact_ahead_backs_up_then_spins() {
    use tinynav::{ContactReport, Pose2, Recovery, RecoveryConfig};
    let make = |recovery: RecoveryConfig| {
        navigator_with(NavigatorConfig {
            critic_clearance: 100.0,
            recovery: RecoveryConfig {
                route: tinynav::navigator::route::RouteConfig::OFF,
                ..recovery
            },
            ..Default::default()
        })
    };
    let cam = NavigatorConfig::default().geometry.camera;
    let rgb = render_rgb(&cam, &[]);
    let wall = vec![0.8f32; (cam.intrinsics.width * cam.intrinsics.height) as usize];
    let goal = Vec2::new(5.0, 0.0);
    let pose = Pose2::default();
    let rc = RecoveryConfig::default();
    let mut nav = make(rc);
    let plan = |nav: &mut Navigator, contact: ContactReport| {
        let p = nav
            .plan_with_odometry(&rgb, &wall, goal, [0.3, 0.0], Some(pose), contact)
            .unwrap();
        assert!(
            p.fallback && p.trajectory.is_empty(),
            "every candidate rejected"
        );
        assert!(p.depth_valid_fraction > 0.9);
        p
    };
    let first = plan(&mut nav, ContactReport::Ahead);
    assert_eq!(first.recovery, Recovery::BackUp(rc.back_up_speed));
    assert_eq!(first.turn, 0.0);
    for _ in 1..rc.back_up_frames {
        let p = plan(&mut nav, ContactReport::None);
        assert_eq!(p.recovery, Recovery::BackUp(rc.back_up_speed));
    }
    let spin = plan(&mut nav, ContactReport::None);
    let Recovery::Spin(side) = spin.recovery else {
        panic!("spins after backing up: {:?}", spin.recovery)
    };
    assert!(side.abs() == 1.0 && spin.turn == side);
    assert_eq!(
        plan(&mut nav, ContactReport::None).recovery,
        Recovery::Spin(side)
    );
    // A new episode forgets the contact.
    nav.reset();
    assert!(matches!(
        plan(&mut nav, ContactReport::None).recovery,
        Recovery::Spin(_)
    ));
    // A contact behind (reversing into something) does not back up further.
    nav.reset();
    let behind = ContactReport::Towards(Vec2::new(-1.0, 0.0));
    assert!(matches!(plan(&mut nav, behind).recovery, Recovery::Spin(_)));
    // Off: spin only.
    let mut off = make(RecoveryConfig {
        back_up_frames: 0,
        ..rc
    });
    assert!(matches!(
        plan(&mut off, ContactReport::Ahead).recovery,
        Recovery::Spin(_)
    ));
}

/// With the route search on, a frame whose candidates are all rejected follows a route to `g_t`
/// instead of spinning: `samples` points from the robot on, clear of every occupied cell of the
/// plan's map by the search's clearance (less half a cell's diagonal), the controller's command a
/// `Follow`; a lean navigator (no plan detail) finds the same route; with the search off the
/// same frame spins.
#[test]
fn route_search_replaces_the_spin_when_every_candidate_is_rejected() {
    use tinynav::control::{Command, Limits};
    use tinynav::navigator::route::RouteConfig;
    use tinynav::{Recovery, RecoveryConfig};
    let route = RouteConfig::default();
    assert!(route.enabled(), "on by default");
    let cfg = |route, plan_detail| NavigatorConfig {
        critic_clearance: 100.0,
        recovery: RecoveryConfig {
            route,
            ..Default::default()
        },
        plan_detail,
        ..Default::default()
    };
    let cam = NavigatorConfig::default().geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let goal = Vec2::new(6.0, -1.0);
    let p = navigator_with(cfg(route, true))
        .plan(&rgb, &depth, goal, [0.2, 0.0])
        .unwrap();
    assert!(p.fallback && p.best.is_none() && p.scores.iter().all(|s| !s.is_finite()));
    assert_eq!(p.recovery, Recovery::Route);
    assert_eq!(p.turn, 0.0);
    let samples = NavigatorConfig::default().samples as usize;
    assert_eq!(p.trajectory.len(), samples);
    assert!(p.trajectory[0].length() < 0.5 && p.trajectory.iter().all(|q| q.is_finite()));
    assert!((*p.trajectory.last().unwrap() - p.local_goal).length() < 0.5);
    let d = p.detail().unwrap();
    let g = NavigatorConfig::default().geometry.grid;
    let occupied: Vec<Vec2> = d
        .occupancy
        .iter()
        .enumerate()
        .filter(|(_, s)| **s == OCCUPIED)
        .map(|(i, _)| g.cell_centre(i as u32 / g.cols, i as u32 % g.cols))
        .collect();
    assert!(!occupied.is_empty(), "the frame sees obstacles");
    let clear = p
        .trajectory
        .iter()
        .flat_map(|q| occupied.iter().map(move |o| (*q - *o).length()))
        .fold(f32::INFINITY, f32::min);
    assert!(clear >= 0.25 - 0.071, "route clearance {clear}");
    assert_eq!(
        Command::of(&p, &Limits::default()),
        Command::Follow(p.trajectory.clone())
    );
    let lean = lean_navigator_with(cfg(route, false))
        .plan(&rgb, &depth, goal, [0.2, 0.0])
        .unwrap();
    assert!(lean.detail.is_none());
    assert_eq!(lean.trajectory, p.trajectory);
    let off = navigator_with(cfg(RouteConfig::OFF, true))
        .plan(&rgb, &depth, goal, [0.2, 0.0])
        .unwrap();
    assert!(matches!(off.recovery, Recovery::Spin(_)) && off.trajectory.is_empty());
}

/// Depth in millimetres (a 16UC1 image, 0 = no reading) plans exactly as the same depth in
/// metres; a bad scale is a typed error, and a wrong-sized image the same shape error as f32.
#[test]
fn millimetre_depth_plans_as_metres() {
    use tinynav::DepthImage;
    let cam = NavigatorConfig::default().geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let mm: Vec<u16> = depth
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            if i % 97 == 0 || !d.is_finite() {
                0
            } else {
                (d * 1000.0).round().clamp(1.0, 65535.0) as u16
            }
        })
        .collect();
    let metres: Vec<f32> = mm
        .iter()
        .map(|&c| if c == 0 { f32::NAN } else { c as f32 / 1000.0 })
        .collect();
    let goal = Vec2::new(6.0, -1.0);
    let a = navigator(3).plan(&rgb, &metres, goal, [0.2, 0.0]).unwrap();
    let mut nav = navigator(3);
    let b = nav
        .plan(&rgb, DepthImage::Millimetres(&mm), goal, [0.2, 0.0])
        .unwrap();
    assert_eq!(
        a.detail().unwrap().candidates,
        b.detail().unwrap().candidates
    );
    assert_eq!(a.detail().unwrap().occupancy, b.detail().unwrap().occupancy);
    assert_eq!(a.depth_valid_fraction, b.depth_valid_fraction);
    let bad = DepthImage::Scaled {
        counts: &mm,
        metres_per_count: -1.0,
    };
    assert!(matches!(
        nav.plan(&rgb, bad, goal, [0.0, 0.0]),
        Err(Error::InvalidInput { .. })
    ));
    assert!(matches!(
        nav.plan(&rgb, DepthImage::Millimetres(&mm[1..]), goal, [0.0, 0.0]),
        Err(Error::Shape { .. })
    ));
}
