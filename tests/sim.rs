//! The simulator and benchmark: renderer vs analytic and brute-force ray casting, collision
//! handling (no tunnelling at full speed, sliding), the grid planner vs Bellman–Ford, metric
//! formulas on hand-made episodes, determinism, and the smoke suite.
#![cfg(feature = "sim")]

mod common;

use common::Rng as TestRng;
use glam::{Vec2, Vec3};
use tinynav::navigator::Pose2;
use tinynav::sim::baselines::{AstarCostmap, Dwa, Oracle, StraightLine};
use tinynav::sim::bench::{
    Contact, Episode, EpisodeResult, MAP_RES, Metrics, Observation, Planner, PlannerOutput,
    RunConfig, Suite, Termination, candidate_spread, candidates_on_both_sides, rate95, run_episode,
    run_suite, spl, wilson95,
};
use tinynav::sim::gridplan::{self, PlanCost, TrueMap};
use tinynav::sim::render::{self, Renderer, SensorNoise, Surface};
use tinynav::sim::robot::{self, RobotSpec};
use tinynav::sim::scene::{Family, Kind, Obstacle, Scene, Shape};

fn empty_scene(size: f32) -> Scene {
    Scene {
        family: Family::ClutteredEasy,
        seed: 7,
        min: Vec2::ZERO,
        max: Vec2::splat(size),
        obstacles: Vec::new(),
        floor: [[0.5; 3], [0.4; 3]],
        tile: 0.5,
        ceiling: 3.0,
    }
}

fn obstacle(shape: Shape, height: f32) -> Obstacle {
    Obstacle {
        shape,
        height,
        color: [0.5, 0.3, 0.2],
        kind: Kind::Clutter,
    }
}

/// Independent ray–prism intersection for axis-aligned boxes and cylinders (3D slabs and the
/// cylinder quadratic), plus the floor and the ceiling.
fn analytic_t(scene: &Scene, o: Vec3, d: Vec3) -> f32 {
    let mut best = f32::INFINITY;
    if d.z < 0.0 {
        best = best.min(-o.z / d.z);
    }
    if d.z > 0.0 {
        best = best.min((scene.ceiling - o.z) / d.z);
    }
    for ob in &scene.obstacles {
        let t = match ob.shape {
            Shape::Box { c, half, yaw } => {
                assert_eq!(yaw, 0.0);
                let lo = Vec3::new(c.x - half.x, c.y - half.y, 0.0);
                let hi = Vec3::new(c.x + half.x, c.y + half.y, ob.height);
                let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
                let mut miss = false;
                for k in 0..3 {
                    if d[k].abs() < 1e-12 {
                        miss |= o[k] < lo[k] || o[k] > hi[k];
                    } else {
                        let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
                        t0 = t0.max(a.min(b));
                        t1 = t1.min(a.max(b));
                    }
                }
                if miss || t0 > t1 || t0 <= 0.0 {
                    f32::INFINITY
                } else {
                    t0
                }
            }
            Shape::Cylinder { c, r } => {
                // Side: |o.xy + t d.xy − c| = r; top: z = h inside the disc.
                let (m, dd) = ((o.truncate() - c), d.truncate());
                let (a, b, cc) = (dd.dot(dd), 2.0 * m.dot(dd), m.dot(m) - r * r);
                let mut t = f32::INFINITY;
                let disc = b * b - 4.0 * a * cc;
                if a > 0.0 && disc >= 0.0 {
                    let ts = (-b - disc.sqrt()) / (2.0 * a);
                    let z = o.z + ts * d.z;
                    if ts > 0.0 && (0.0..=ob.height).contains(&z) {
                        t = ts;
                    }
                }
                if d.z < 0.0 {
                    let tt = (ob.height - o.z) / d.z;
                    let p = o + d * tt;
                    if tt > 0.0 && (p.truncate() - c).length() <= r {
                        t = t.min(tt);
                    }
                }
                t
            }
        };
        best = best.min(t);
    }
    best
}

fn random_scene(rng: &mut TestRng, rotated: bool) -> Scene {
    let mut s = empty_scene(12.0);
    for _ in 0..12 {
        let c = Vec2::new(rng.range(1.0, 11.0), rng.range(1.0, 11.0));
        let h = rng.range(0.1, 2.0);
        let shape = if rng.range(0.0, 1.0) < 0.5 {
            Shape::Cylinder {
                c,
                r: rng.range(0.1, 0.8),
            }
        } else {
            Shape::Box {
                c,
                half: Vec2::new(rng.range(0.05, 1.0), rng.range(0.05, 1.0)),
                yaw: if rotated { rng.range(0.0, 3.1) } else { 0.0 },
            }
        };
        s.obstacles.push(obstacle(shape, h));
    }
    s
}

#[test]
fn renderer_depth_matches_analytic_ray_prism_distances() {
    let mut rng = TestRng::fresh("sim renderer");
    let scene = random_scene(&mut rng, false);
    // Random rays: the renderer's caster vs the independent slabs/quadratic.
    for _ in 0..4000 {
        let o = Vec3::new(
            rng.range(0.0, 12.0),
            rng.range(0.0, 12.0),
            rng.range(0.05, 2.5),
        );
        if scene.clearance(o.truncate()) < 0.0 {
            continue;
        }
        let d = Vec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-0.6, 0.6),
        );
        let want = analytic_t(&scene, o, d);
        let got = render::cast(&scene, o, d, 1e6, None).map_or(f32::INFINITY, |h| h.t);
        assert!(
            (got - want).abs() <= 1e-4 * want.max(1.0),
            "ray {o} {d}: {got} vs analytic {want}"
        );
    }
    // The rendered depth image: per pixel, the analytic z-depth along the pixel's ray.
    let cam = tinynav::geometry::Camera::default();
    let r = Renderer::new(cam);
    let pose = Pose2 {
        x: 0.5,
        y: 6.0,
        yaw: 0.1,
    };
    let frame = r.render(&scene, pose);
    let i = cam.intrinsics;
    let o = r.camera_origin(pose);
    for _ in 0..500 {
        let (u, v) = (
            rng.below(i.width) as f32 + 0.5,
            rng.below(i.height) as f32 + 0.5,
        );
        // Robot-frame point at z-depth 1 along the pixel → world direction with camera z = 1.
        let p1 = cam.unproject(u, v, 1.0) - cam.position();
        let dw = pose.to_odom(p1.truncate()) - Vec2::new(pose.x, pose.y);
        let d = Vec3::new(dw.x, dw.y, p1.z);
        let want = analytic_t(&scene, o, d);
        let want = if want > r.max_range {
            f32::INFINITY
        } else {
            want
        };
        let got = frame.depth[(v as usize) * i.width as usize + u as usize];
        assert!(
            got == want || (got - want).abs() <= 1e-3 * want.max(1.0),
            "pixel ({u}, {v}): depth {got} vs analytic {want}"
        );
    }
    assert_eq!(frame.rgb.len(), frame.depth.len() * 3);
}

/// Rotated boxes have no closed form in the test: march the ray in 1 mm steps and find the first
/// point inside a prism (or past the floor/ceiling).
#[test]
fn rotated_boxes_match_ray_marching() {
    let mut rng = TestRng::fresh("sim rotated");
    let scene = random_scene(&mut rng, true);
    let inside = |p: Vec3| {
        p.z <= 0.0
            || p.z >= scene.ceiling
            || scene
                .obstacles
                .iter()
                .any(|o| p.z <= o.height && o.distance(p.truncate()) <= 0.0)
    };
    let mut checked = 0;
    while checked < 150 {
        let o = Vec3::new(
            rng.range(0.0, 12.0),
            rng.range(0.0, 12.0),
            rng.range(0.05, 2.5),
        );
        if inside(o) {
            continue;
        }
        let d = Vec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-0.4, 0.4),
        )
        .normalize();
        let hit = render::cast(&scene, o, d, 30.0, None);
        let step = 1e-3;
        let mut t = 0.0;
        while t < 30.0 && !inside(o + d * t) {
            t += step;
        }
        let got = hit.map_or(30.0, |h| h.t);
        assert!(
            (got - t).abs() <= 2.0 * step,
            "ray {o} {d}: cast {got} vs marched {t} ({:?})",
            hit.map(|h| h.surface)
        );
        checked += 1;
    }
}

#[test]
fn sensor_noise_is_deterministic_and_as_configured() {
    let scene = Scene::generate(Family::Home, Family::Home.eval_seed(3));
    let r = Renderer::new(tinynav::geometry::Camera::default());
    let pose = Pose2 {
        x: (scene.min.x + scene.max.x) * 0.5,
        y: (scene.min.y + scene.max.y) * 0.5,
        yaw: 0.3,
    };
    let clean = r.render(&scene, pose);
    let noise = SensorNoise {
        depth_k: 0.01,
        dropout: 0.1,
        darken: 0.5,
        rgb_sigma: 4.0,
    };
    let (mut a, mut b) = (clean.clone(), clean.clone());
    render::corrupt(&mut a, &noise, 9);
    render::corrupt(&mut b, &noise, 9);
    assert_eq!(a, b, "same seed, same corruption");
    let dropped = a.depth.iter().filter(|&&z| z == 0.0).count() as f32 / a.depth.len() as f32;
    assert!((dropped - 0.1).abs() < 0.01, "dropout {dropped}");
    let mean = |v: &[u8]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    let ratio = mean(&a.rgb) / mean(&clean.rgb);
    assert!((ratio - 0.5).abs() < 0.03, "darkening {ratio}");
    assert!(
        SensorNoise {
            dropout: 1.5,
            ..noise
        }
        .validate()
        .is_err()
    );
    assert!(
        SensorNoise {
            depth_k: f32::NAN,
            ..noise
        }
        .validate()
        .is_err()
    );
}

/// A 10 m empty scene with a 2 cm wall along x = 3 (y from 1 to 9).
fn wall_at_x3() -> Scene {
    let mut scene = empty_scene(10.0);
    scene.obstacles.push(obstacle(
        Shape::Box {
            c: Vec2::new(3.0, 5.0),
            half: Vec2::new(0.01, 4.0),
            yaw: 0.0,
        },
        1.0,
    ));
    scene
}

#[test]
fn collisions_never_tunnel_and_slide() {
    let spec = RobotSpec::default();
    // A 2 cm wall at x = 3.
    let scene = wall_at_x3();
    // Head-on at full speed, far more steps than needed to cross.
    let mut p = Pose2 {
        x: 1.0,
        y: 5.0,
        yaw: 0.0,
    };
    let mut onsets = 0;
    let mut was = false;
    for _ in 0..200 {
        let (np, out) = robot::step(&scene, &spec, p, 10.0, 0.0);
        assert!(scene.clearance(Vec2::new(np.x, np.y)) >= spec.radius - 1e-5);
        assert!(
            np.x < 3.0 - 0.01 - spec.radius + 1e-4,
            "tunnelled to {}",
            np.x
        );
        if out.contact && !was {
            onsets += 1;
            assert!(
                out.approach_speed > 0.4,
                "head-on at 0.5 m/s: {}",
                out.approach_speed
            );
        }
        if out.contact {
            let n = out.contact_normal.expect("a contact has a normal");
            assert!(
                (n - Vec2::new(-1.0, 0.0)).length() < 1e-3,
                "wall normal {n}"
            );
        }
        was = out.contact;
        p = np;
    }
    assert_eq!(onsets, 1, "one continuous contact");
    assert!(
        p.x > 3.0 - 0.01 - spec.radius - 0.03,
        "stopped at the wall: {}",
        p.x
    );
    // At 45°: slides along the wall (y keeps growing), never through it.
    let mut p = Pose2 {
        x: 2.5,
        y: 2.0,
        yaw: std::f32::consts::FRAC_PI_4,
    };
    let mut slid = 0.0;
    for _ in 0..40 {
        let (np, out) = robot::step(&scene, &spec, p, 0.5, 0.0);
        assert!(np.x < 3.0 - 0.01 - spec.radius + 1e-4);
        if out.contact {
            slid += np.y - p.y;
        }
        p = np;
    }
    assert!(slid > 0.3, "slid {slid} m along the wall");
}

#[test]
fn grid_planner_matches_bellman_ford() {
    let mut rng = TestRng::fresh("sim planner");
    for trial in 0..3 {
        let mut scene = empty_scene(4.0);
        for _ in 0..5 {
            let c = Vec2::new(rng.range(0.5, 3.5), rng.range(0.5, 3.5));
            scene.obstacles.push(obstacle(
                Shape::Box {
                    c,
                    half: Vec2::new(rng.range(0.1, 0.6), rng.range(0.1, 0.6)),
                    yaw: rng.range(0.0, 3.0),
                },
                1.0,
            ));
        }
        let map = TrueMap::new(&scene, 0.1);
        for cost in [PlanCost::length(0.3), PlanCost::reference(0.3)] {
            let free: Vec<usize> = (0..map.w * map.h)
                .filter(|&i| map.clearance[i] >= cost.inflate)
                .collect();
            let src = free[rng.below(free.len() as u32) as usize];
            let (dj, _) = gridplan::dijkstra(&map, &cost, src);
            let bf = gridplan::bellman_ford(&map, &cost, src);
            for (i, (a, b)) in dj.iter().zip(&bf).enumerate() {
                assert!(
                    a == b || (a - b).abs() <= 1e-4 * b.max(1.0),
                    "trial {trial}, cell {i}: Dijkstra {a} vs Bellman–Ford {b}"
                );
            }
        }
    }
    // Routes: geodesic ≥ straight line, and the reference path keeps the robot clear.
    let scene = Scene::generate(Family::Home, Family::Home.eval_seed(1));
    let map = TrueMap::new(&scene, MAP_RES);
    let spec = RobotSpec::default();
    for i in 0..5 {
        let ep = Episode::sample(&scene, &map, i, (4.0, 10.0), &spec).unwrap();
        assert!(
            ep.geodesic >= ep.straight - 1e-3,
            "{} < {}",
            ep.geodesic,
            ep.straight
        );
        for p in &ep.reference {
            assert!(
                scene.clearance(*p) >= spec.radius,
                "reference path through an obstacle at {p}"
            );
        }
    }
}

fn result(
    success: bool,
    straight: f32,
    geodesic: f32,
    length: f32,
    contacts: &[bool],
) -> EpisodeResult {
    EpisodeResult {
        episode: Episode {
            family: Family::Home,
            scene_seed: 0,
            index: 0,
            start: Default::default(),
            goal: Vec2::ZERO,
            straight,
            geodesic,
            reference: Vec::new(),
        },
        termination: if success {
            Termination::Arrived
        } else {
            Termination::Timeout
        },
        success,
        final_distance: if success { 0.5 } else { 5.0 },
        path_length: length,
        spl_straight: spl(success, straight, length),
        spl_geodesic: spl(success, geodesic, length),
        contacts: contacts
            .iter()
            .map(|&hard| Contact {
                at: Vec2::ZERO,
                speed: if hard { 0.4 } else { 0.05 },
                hard,
                time: 0.0,
                mode: None,
                bearing_deg: None,
                plan_clearance: None,
                off_plan: None,
                plan_age: None,
                routed: None,
                previous_routed: None,
            })
            .collect(),
        time: 10.0,
        planner_calls: 4,
        planner_ms: 2.5,
        fallbacks: 0,
        candidate_plans: 0,
        candidate_spread_sum: 0.0,
        mixed_plans: 0,
        picked_other_plans: 0,
        both_sides_plans: 0,
        route_plans: 0,
        plans: Vec::new(),
        robot_path: Vec::new(),
    }
}

#[test]
fn metric_formulas_on_hand_made_episodes() {
    assert_eq!(spl(true, 5.0, 10.0), 0.5);
    assert_eq!(
        spl(true, 5.0, 4.0),
        1.0,
        "a path shorter than ℓ counts as ℓ"
    );
    assert_eq!(spl(false, 5.0, 5.0), 0.0);
    let eps = [
        result(true, 5.0, 6.0, 10.0, &[]),
        result(true, 4.0, 4.0, 4.0, &[false, true]),
        result(false, 8.0, 9.0, 6.0, &[false]),
    ];
    let m = Metrics::of(&eps);
    assert_eq!(m.episodes, 3);
    assert!((m.sr - 200.0 / 3.0).abs() < 1e-4);
    assert!((m.spl_straight - 100.0 * (0.5 + 1.0) / 3.0).abs() < 1e-4);
    assert!((m.spl_geodesic - 100.0 * (0.6 + 1.0) / 3.0).abs() < 1e-4);
    assert!((m.collisions_per_10m - 10.0 * 3.0 / 20.0).abs() < 1e-5);
    assert!((m.hard_per_10m - 10.0 * 1.0 / 20.0).abs() < 1e-5);
    assert!((m.with_contact - 200.0 / 3.0).abs() < 1e-4);
    // Wilson 95 % of 2 in 3, from the formula in f64 (z = 1.96): (0.2077, 0.9385).
    assert!((m.sr_ci95.0 - 20.77).abs() < 0.01 && (m.sr_ci95.1 - 93.85).abs() < 0.01);
    let (lo, hi) = wilson95(0, 10);
    assert!(lo == 0.0 && (hi - 27.75).abs() < 0.01, "0 of 10: {lo}–{hi}");
    assert_eq!(wilson95(0, 0), (0.0, 100.0));
    // Contact-rate intervals: with the contacts spread evenly (no overdispersion) the Poisson
    // bounds, against scipy's exact ones (chi2.ppf(0.025, 2k) / 2, chi2.ppf(0.975, 2k + 2) / 2)
    // for k = 0, 5, 42 contacts over 100 m in 10 episodes.
    for (k, lo, hi) in [
        (0, 0.0, 3.6889),
        (5, 1.6235, 11.6683),
        (42, 30.2699, 56.7718),
    ] {
        let eps: Vec<(usize, f32)> = (0..10)
            .map(|i| (k / 10 + usize::from(i < k % 10), 10.0))
            .collect();
        let (a, b) = rate95(&eps);
        let (a, b) = (a * 10.0, b * 10.0); // per 10 m → per 100 m = the count's bounds
        assert!(
            (a - lo).abs() <= 0.01 * lo.max(1.0) && (b - hi).abs() <= 0.01 * hi,
            "k = {k}: {a}–{b}"
        );
    }
    // The same 5 contacts all in one episode: overdispersed, a wider interval.
    let clustered: Vec<(usize, f32)> = (0..10)
        .map(|i| (if i == 0 { 5 } else { 0 }, 10.0))
        .collect();
    let (even, wedged) = (
        rate95(&[(1, 20.0), (1, 20.0), (1, 20.0), (1, 20.0), (1, 20.0)]),
        rate95(&clustered),
    );
    assert!(
        wedged.1 - wedged.0 > 1.5 * (even.1 - even.0),
        "{even:?} vs {wedged:?}"
    );
    assert_eq!(rate95(&[(0, 0.0)]), (0.0, 0.0));
    assert!(
        m.collisions_ci95.0 <= m.collisions_per_10m && m.collisions_per_10m <= m.collisions_ci95.1
    );
    // The critic's pick other than candidate 0: a share of the steps that showed candidates.
    let mut picked = eps.clone();
    picked[0].candidate_plans = 4;
    picked[0].picked_other_plans = 1;
    picked[1].candidate_plans = 4;
    picked[1].picked_other_plans = 2;
    assert!((Metrics::of(&picked).picked_other - 100.0 * 3.0 / 8.0).abs() < 1e-4);
    // Candidate spread: the widest pair at half their samples.
    let c = |y: f32| {
        (0..5)
            .map(|k| Vec2::new(k as f32, y * (k == 2) as u8 as f32))
            .collect()
    };
    assert!((candidate_spread(&[c(1.0), c(-0.5), c(0.2)]) - 1.5).abs() < 1e-6);
    assert_eq!(candidate_spread(&[c(1.0)]), 0.0);
    // Both sides: midpoints beyond 0.3 m left and right of the line (0,0) → (4,0); the line's
    // direction sets the sign (the same candidates seen along (−4, 0) swap sides, still both).
    let (o, g) = (Vec2::ZERO, Vec2::new(4.0, 0.0));
    assert!(candidates_on_both_sides(&[c(0.5), c(-0.4), c(0.0)], o, g));
    assert!(candidates_on_both_sides(&[c(0.5), c(-0.4)], o, -g));
    assert!(!candidates_on_both_sides(&[c(0.5), c(0.9), c(-0.2)], o, g));
    assert!(!candidates_on_both_sides(&[c(0.5), c(-0.4)], o, o));
    // Offset from the line, not from the origin: a line along y = 1.
    let up = Vec2::new(0.0, 1.0);
    assert!(!candidates_on_both_sides(&[c(0.5), c(-0.4)], up, g + up));
    assert!(candidates_on_both_sides(&[c(1.5), c(0.5)], up, g + up));
    // One of the two episodes with contact failed (the NavDP split).
    assert!((m.with_contact_failed - 100.0 / 3.0).abs() < 1e-4);
    assert!((m.path_length - 20.0 / 3.0).abs() < 1e-5);
    assert!((m.planner_ms - 2.5).abs() < 1e-9);
}

#[test]
fn scenes_are_seeded_and_train_eval_disjoint() {
    for f in Family::ALL {
        let a = Scene::generate(f, f.eval_seed(2));
        assert_eq!(a, Scene::generate(f, f.eval_seed(2)));
        assert_ne!(a, Scene::generate(f, f.eval_seed(3)));
        assert!(
            a.obstacles.len() > 4,
            "{}: {} obstacles",
            f.name(),
            a.obstacles.len()
        );
        assert!(a.obstacles.iter().any(|o| o.kind == Kind::Low) || f == Family::Home);
    }
    let mut train = std::collections::HashSet::new();
    let mut eval = std::collections::HashSet::new();
    for f in Family::ALL {
        for i in 0..5000 {
            train.insert(f.train_seed(i));
            eval.insert(f.eval_seed(i));
        }
    }
    assert_eq!(train.len(), 20000);
    assert_eq!(eval.len(), 20000);
    assert!(train.is_disjoint(&eval));
    assert!(Family::parse("kitchen").is_err());
    assert!(Suite::named("huge").is_err());
}

/// A planner that stands still, and panics if handed images it did not request (the runner
/// renders only what is needed).
struct Blind;
impl Planner for Blind {
    fn name(&self) -> String {
        "blind".into()
    }
    fn plan(&mut self, obs: &Observation<'_>) -> tinynav::Result<PlannerOutput> {
        assert!(obs.rgb.is_empty() && obs.depth.is_empty());
        Ok(PlannerOutput::Stop)
    }
}

#[test]
fn smoke_suite_is_deterministic_and_the_oracle_succeeds() {
    let suite = Suite::named("smoke").unwrap();
    let cfg = RunConfig::default();
    let none = |_: usize, _: usize| {};
    let oracle = run_suite(&suite, &cfg, &|| Ok(Box::new(Oracle)), true, &none).unwrap();
    eprintln!("{}", oracle.markdown());
    assert_eq!(
        oracle.overall.sr, 100.0,
        "the oracle must reach every smoke goal"
    );
    assert_eq!(oracle.overall.collisions_per_10m, 0.0);
    // Same seeds → identical results, whether episodes run in parallel or one by one.
    let a = run_suite(&suite, &cfg, &|| Ok(Box::new(StraightLine)), true, &none).unwrap();
    let b = run_suite(&suite, &cfg, &|| Ok(Box::new(StraightLine)), false, &none).unwrap();
    let strip = |r: &tinynav::sim::SuiteReport| {
        r.episodes
            .iter()
            .map(|e| {
                let mut e = e.clone();
                e.planner_ms = 0.0;
                (e.robot_path.clone(), e)
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(&a), strip(&b));
    // A depth planner through the runtime's geometry stage.
    let astar = run_suite(
        &suite,
        &cfg,
        &|| {
            Ok(Box::new(AstarCostmap::new(
                tinynav::NavigatorConfig::default().geometry,
                0.25,
            )))
        },
        true,
        &none,
    )
    .unwrap();
    eprintln!("{}", astar.markdown());
    assert!(astar.episodes.iter().all(|e| e.planner_calls > 0));
    let dwa = run_suite(
        &suite,
        &cfg,
        &|| {
            Ok(Box::new(Dwa::new(
                tinynav::NavigatorConfig::default().geometry,
                0.25,
                0.5,
                0.5,
            )))
        },
        true,
        &none,
    )
    .unwrap();
    eprintln!("{}", dwa.markdown());
    assert!(
        dwa.episodes
            .iter()
            .all(|e| e.planner_calls > 0 && e.path_length > 0.5)
    );
    // A planner that never moves gets stuck, not a success.
    let scene = Scene::generate(Family::Home, Family::Home.eval_seed(0));
    let map = TrueMap::new(&scene, MAP_RES);
    let ep = Episode::sample(&scene, &map, 0, (4.0, 10.0), &cfg.robot).unwrap();
    let r = run_episode(&scene, &ep, &mut Blind, &Renderer::new(cfg.camera), &cfg).unwrap();
    assert_eq!(r.termination, Termination::Stuck);
    assert!(!r.success && r.path_length < 0.1);
    assert!(
        (r.time - cfg.stuck_grace).abs() < 0.2,
        "stuck after {} s (grace {})",
        r.time,
        cfg.stuck_grace
    );
    // Bad settings are refused.
    let bad = RunConfig {
        replan_hz: 0.0,
        ..Default::default()
    };
    assert!(run_suite(&suite, &bad, &|| Ok(Box::new(Oracle)), true, &none).is_err());
    let _ = Surface::Floor;
}

#[test]
fn dataset_export_writes_consistent_deterministic_shards() {
    use tinynav::sim::dataset::{DatasetConfig, PATH_POINTS, export};
    let dir = std::env::temp_dir().join(format!("tinynav_ds_{}", std::process::id()));
    let cfg = DatasetConfig {
        frames: 6,
        shard_size: 4,
        seed: 5,
        ..Default::default()
    };
    let m = export(&cfg, &dir.join("a"), None, &|_, _| {}).unwrap();
    assert_eq!(m.frames, 6);
    assert_eq!(
        m.shards,
        vec![
            ("shard_00000.safetensors".into(), 4),
            ("shard_00001.safetensors".into(), 2)
        ]
    );
    let again = export(&cfg, &dir.join("b"), None, &|_, _| {}).unwrap();
    assert_eq!(again.with_walk_label, m.with_walk_label);
    let bytes = std::fs::read(dir.join("a/shard_00000.safetensors")).unwrap();
    assert_eq!(
        bytes,
        std::fs::read(dir.join("b/shard_00000.safetensors")).unwrap(),
        "deterministic"
    );
    // Resumable: a finished shard is kept; a missing one is remade identically.
    std::fs::remove_file(dir.join("b/shard_00001.safetensors")).unwrap();
    export(&cfg, &dir.join("b"), None, &|_, _| {}).unwrap();
    assert_eq!(
        std::fs::read(dir.join("a/shard_00001.safetensors")).unwrap(),
        std::fs::read(dir.join("b/shard_00001.safetensors")).unwrap()
    );
    assert!(dir.join("a/manifest.json").exists());
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let cam = cfg.geometry.camera;
    let (w, h) = (
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
    );
    assert_eq!(st.tensor("rgb").unwrap().shape(), &[4, h, w, 3]);
    assert_eq!(st.tensor("depth_mm").unwrap().shape(), &[4, h, w]);
    assert_eq!(st.tensor("path").unwrap().shape(), &[4, PATH_POINTS, 2]);
    assert_eq!(st.tensor("occupancy").unwrap().shape(), &[4, 64, 64]);
    assert_eq!(st.tensor("costmap").unwrap().shape(), &[4, 64, 64]);
    assert_eq!(st.tensor("egress_target").unwrap().shape(), &[4, 9, 16]);
    let f32s = |k: &str| -> Vec<f32> { bytemuck::pod_collect_to_vec(st.tensor(k).unwrap().data()) };
    let i32s = |k: &str| -> Vec<i32> { bytemuck::pod_collect_to_vec(st.tensor(k).unwrap().data()) };
    let seeds: Vec<u64> = bytemuck::pod_collect_to_vec(st.tensor("scene_seed").unwrap().data());
    let fams = st.tensor("family").unwrap().data().to_vec();
    let kinds = st.tensor("egress_kind").unwrap().data().to_vec();
    let (pose, path, valid, cell, px) = (
        f32s("pose"),
        f32s("path"),
        i32s("path_valid"),
        i32s("egress_cell"),
        f32s("egress_pixel"),
    );
    let (target, g_t, vel, cost) = (
        f32s("egress_target"),
        f32s("local_goal"),
        f32s("velocity"),
        f32s("costmap"),
    );
    let renderer = Renderer::new(cam);
    let grid = cfg.geometry.grid;
    for k in 0..4 {
        assert!(seeds[k] < 1_000_000, "training seeds only");
        let scene = Scene::generate(Family::ALL[fams[k] as usize], seeds[k]);
        let p = Pose2 {
            x: pose[3 * k],
            y: pose[3 * k + 1],
            yaw: pose[3 * k + 2],
        };
        assert!(scene.clearance(Vec2::new(p.x, p.y)) >= 0.25);
        let pts: Vec<Vec2> = (0..valid[k] as usize)
            .map(|j| {
                Vec2::new(
                    path[(k * PATH_POINTS + j) * 2],
                    path[(k * PATH_POINTS + j) * 2 + 1],
                )
            })
            .collect();
        // The path starts at the robot.
        assert!(
            pts[0].length() < 1e-4,
            "path starts at the robot: {:?}",
            pts[0]
        );
        assert!(vel[2 * k] >= 0.0 && vel[2 * k] <= 0.5 && vel[2 * k + 1].abs() <= 0.5);
        let t = &target[k * 144..(k + 1) * 144];
        assert!((t.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let best = (cell[2 * k] * 16 + cell[2 * k + 1]) as usize;
        assert!(t.iter().all(|&v| v <= t[best]));
        let g = Vec2::new(g_t[2 * k], g_t[2 * k + 1]);
        assert!(g.x >= grid.x_min && g.x <= grid.x_max() && g.y.abs() <= grid.y_max());
        assert!(
            cost[k * 4096..(k + 1) * 4096]
                .iter()
                .all(|c| (0.0..=1.0).contains(c))
        );
        let pix = Vec2::new(px[2 * k], px[2 * k + 1]);
        if kinds[k] == 0 {
            // A walk label is the projection of a visible path point.
            let hit = pts.iter().any(|q| {
                let wq = p.to_odom(*q);
                renderer
                    .visible(&scene, p, Vec3::new(wq.x, wq.y, 0.0), 0.05)
                    .is_some_and(|(u, v)| (Vec2::new(u, v) - pix).length() < 1e-3)
            });
            assert!(
                hit,
                "frame {k}: walk label {pix:?} is no visible path point"
            );
        } else {
            assert_eq!(pix.y, h as f32 - 1.0, "turn labels sit on the bottom row");
        }
    }
    for bad in [
        DatasetConfig {
            patch_grid: (0, 16),
            ..cfg.clone()
        },
        DatasetConfig {
            lateral_sigma: f32::NAN,
            ..cfg.clone()
        },
        DatasetConfig {
            shard_size: 0,
            ..cfg.clone()
        },
        DatasetConfig {
            uniform_yaw_fraction: 1.5,
            ..cfg.clone()
        },
        DatasetConfig {
            store_images: false,
            ..cfg.clone()
        },
    ] {
        assert!(export(&bad, &dir.join("bad"), None, &|_, _| {}).is_err());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn dataset_parts_merge_into_the_whole_export() {
    use tinynav::sim::dataset::{DatasetConfig, export, export_shard, merge_manifests};
    use tinynav::sim::shard::Shard;
    let dir = std::env::temp_dir().join(format!("tinynav_dsp_{}", std::process::id()));
    let cfg = DatasetConfig {
        frames: 7,
        shard_size: 3,
        seed: 2,
        ..Default::default()
    };
    let whole = export(&cfg, &dir.join("whole"), None, &|_, _| {}).unwrap();
    let part = |k: u32, n: u32| {
        let out = dir.join(format!("p{k}of{n}"));
        let m = export_shard(
            &cfg,
            &out,
            None,
            Some(Shard { index: k, count: n }),
            &|_, _| {},
        )
        .unwrap();
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap())
                .unwrap();
        (m, json, out)
    };
    let (m0, j0, d0) = part(0, 2);
    let (m1, j1, d1) = part(1, 2);
    // Files 0 and 2 (frames 0–2, 6) in part 0, file 1 (frames 3–5) in part 1: the same bytes.
    assert_eq!((m0.frames, m1.frames), (4, 3));
    assert_eq!(m0.shards.len() + m1.shards.len(), whole.shards.len());
    for (d, m) in [(&d0, &m0), (&d1, &m1)] {
        for (name, _) in &m.shards {
            assert_eq!(
                std::fs::read(d.join(name)).unwrap(),
                std::fs::read(dir.join("whole").join(name)).unwrap(),
                "{name}: a part's file is the whole export's"
            );
        }
    }
    let strip = |mut v: serde_json::Value| {
        let o = v.as_object_mut().unwrap();
        o.remove("wall_s");
        o.remove("frames_per_s");
        v
    };
    let whole_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("whole/manifest.json")).unwrap())
            .unwrap();
    let merged = merge_manifests(&[j1.clone(), j0.clone()]).unwrap();
    assert_eq!(strip(merged), strip(whole_json.clone()));
    // Refused: a missing part, a part twice, an unsharded manifest, other settings, another split.
    let err = |parts: &[serde_json::Value]| merge_manifests(parts).unwrap_err().to_string();
    assert!(err(std::slice::from_ref(&j0)).contains("missing dataset parts [1]"));
    assert!(err(&[j0.clone(), j0.clone()]).contains("given twice"));
    assert!(err(&[whole_json, j0.clone()]).contains("without a part"));
    let mut other = j1.clone();
    other["config"]["seed"] = 9.into();
    assert!(err(&[j0.clone(), other]).contains("config"));
    let (_, j3, _) = part(0, 3);
    assert!(err(&[j0.clone(), j3]).contains("different splits"));
    let mut overlap = j1.clone();
    overlap["shards"] = j0["shards"].clone();
    assert!(err(&[j0, overlap]).contains("in two dataset parts"));
    // A part with no file is an error, not an empty folder.
    assert!(
        export_shard(
            &cfg,
            &dir.join("p5"),
            None,
            Some(Shard { index: 5, count: 6 }),
            &|_, _| {}
        )
        .is_err()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// An empty 20 m × 20 m room with optional obstacles.
fn room(obstacles: Vec<Obstacle>) -> Scene {
    Scene {
        family: Family::Home,
        seed: 0,
        min: Vec2::new(-10.0, -10.0),
        max: Vec2::new(10.0, 10.0),
        obstacles,
        floor: [[0.5; 3], [0.4; 3]],
        tile: 0.5,
        ceiling: 2.6,
    }
}

fn line(a: Vec2, b: Vec2) -> Vec<Vec2> {
    let n = ((b - a).length() / 0.1).round() as usize;
    (0..=n)
        .map(|i| a + (b - a) * (i as f32 / n as f32))
        .collect()
}

#[test]
fn egress_label_rules_on_hand_made_scenes() {
    use tinynav::sim::dataset::{EgressKind, egress_label};
    let cam = tinynav::geometry::Camera::default();
    let renderer = Renderer::new(cam);
    let grid = tinynav::geometry::GridSpec::default();
    let pose = Pose2::default();
    let project = |q: Vec2| cam.project(q.extend(0.0)).unwrap().0;
    // Straight ahead in an empty room: the path leaves the window at x = 6.4 m, but the cap (6 m)
    // comes first: the label is the path point at 6 m.
    let path = line(Vec2::ZERO, Vec2::new(8.0, 0.0));
    let (px, kind) = egress_label(&renderer, &room(vec![]), pose, &path, &grid, 6.0);
    assert_eq!(kind, EgressKind::Walk);
    assert!((px - project(Vec2::new(6.0, 0.0))).length() < 0.5, "{px:?}");
    // A box across the path at 3 m: the label is the last point before the path passes behind
    // it, not the farthest visible point beyond.
    let wall = Obstacle {
        shape: Shape::Box {
            c: Vec2::new(3.3, 0.0),
            half: Vec2::new(0.1, 0.5),
            yaw: 0.0,
        },
        height: 1.0,
        color: [0.8; 3],
        kind: Kind::Furniture,
    };
    let (px, kind) = egress_label(&renderer, &room(vec![wall]), pose, &path, &grid, 6.0);
    assert_eq!(kind, EgressKind::Walk);
    let x_label = {
        // Invert the projection along the optical axis: v - cy = fy h / x.
        let i = cam.intrinsics;
        i.fy * cam.extrinsics.height / (px.y - i.cy)
    };
    assert!(
        x_label <= 3.25 && x_label > 2.9,
        "label at {x_label} m, box face at 3.2 m"
    );
    // A path that turns left right away (never in the image): a turn label on the bottom row,
    // left edge.
    let left = line(Vec2::ZERO, Vec2::new(0.0, 3.0));
    let (px, kind) = egress_label(&renderer, &room(vec![]), pose, &left, &grid, 6.0);
    assert_eq!(kind, EgressKind::Turn);
    assert_eq!(px, Vec2::new(0.0, cam.intrinsics.height as f32 - 1.0));
    // Goal behind, route turning right: the right edge.
    let back = line(Vec2::ZERO, Vec2::new(-0.3, -3.0));
    let (px, _) = egress_label(&renderer, &room(vec![]), pose, &back, &grid, 6.0);
    assert_eq!(px.x, cam.intrinsics.width as f32 - 1.0);
}

/// Stands still: sees its first view over and over.
struct StandStill;
impl Planner for StandStill {
    fn name(&self) -> String {
        "stand-still".into()
    }
    fn plan(&mut self, _: &Observation<'_>) -> tinynav::Result<PlannerOutput> {
        Ok(PlannerOutput::Stop)
    }
}

#[test]
fn exploration_measures_seen_floor_and_ends_at_contact_or_stuck() {
    use tinynav::sim::baselines::FrontierExplorer;
    use tinynav::sim::explore::{ExploreConfig, ExploreEnd, ExploreMetrics, run_explore};
    let cfg = RunConfig::default();
    let renderer = Renderer::new(cfg.camera);
    let fam = Family::ClutteredEasy;
    let scene = Scene::generate(fam, fam.eval_seed(0));
    let map = TrueMap::new(&scene, tinynav::sim::bench::MAP_RES);
    let ep = Episode::sample(&scene, &map, 0, fam.goal_range(), &cfg.robot).unwrap();
    let ex = ExploreConfig {
        time_limit: 20.0,
        ..Default::default()
    };
    let still = run_explore(&scene, &ep, &mut StandStill, &renderer, &cfg, &ex).unwrap();
    assert_eq!(
        still.end,
        ExploreEnd::Stuck,
        "a robot that never moves is stuck"
    );
    assert!(still.time_to_contact.is_none() && still.path_length == 0.0);
    // One view of an open arena: several m², at most the window (6.4 × 6.4 m).
    assert!(
        still.area_m2 > 3.0 && still.area_m2 <= 6.4 * 6.4,
        "{}",
        still.area_m2
    );
    let geometry = tinynav::geometry::GeometryConfig {
        camera: cfg.camera,
        ..Default::default()
    };
    let mut frontier = FrontierExplorer::new(geometry, cfg.robot.radius);
    let f = run_explore(&scene, &ep, &mut frontier, &renderer, &cfg, &ex).unwrap();
    assert!(
        f.area_m2 > 1.5 * still.area_m2,
        "frontier exploration sees more: {} vs {}",
        f.area_m2,
        still.area_m2
    );
    assert!(f.path_length > 1.0);
    if f.end == ExploreEnd::Contact {
        assert!(f.time_to_contact.is_some_and(|t| t <= f.time + 1e-3));
    }
    let m = ExploreMetrics::of([&still, &f]);
    assert_eq!(m.respawns, 2);
    assert!((m.area_mean - 0.5 * (still.area_m2 + f.area_m2)).abs() < 1e-3);
    assert_eq!(
        m.stuck,
        if f.end == ExploreEnd::Stuck {
            100.0
        } else {
            50.0
        }
    );
}

#[test]
fn bar_chart_svg_has_one_bar_per_value() {
    let groups = vec!["a".to_string(), "b & c".to_string(), "overall".to_string()];
    let series = vec![
        ("planner <1>".to_string(), vec![10.0, 50.0, 30.0]),
        ("planner 2".to_string(), vec![100.0, f32::NAN, 0.0]),
    ];
    let svg = tinynav::sim::draw::bar_chart_svg("SR", "SR %", &groups, &series).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    // Per series: its finite bars and its legend swatch, in its colour (3 + 1, 2 + 1).
    assert_eq!(svg.matches("fill=\"#4C72B0\"").count(), 3 + 1, "{svg}");
    assert_eq!(svg.matches("fill=\"#DD8452\"").count(), 2 + 1, "{svg}");
    // Labels escaped, the title and the axis named.
    assert!(
        svg.contains("b &amp; c") && svg.contains("planner &lt;1&gt;"),
        "{svg}"
    );
    assert!(svg.contains(">\nSR\n<") && svg.contains("SR %"), "{svg}");
}

#[test]
fn reversing_is_clamped_stops_at_walls_behind_and_can_be_off() {
    let spec = RobotSpec::default();
    // A wall at x = 3; the robot faces +x from x = 4, so the wall is behind it.
    let scene = wall_at_x3();
    let start = Pose2 {
        x: 4.0,
        y: 5.0,
        yaw: 0.0,
    };
    let (np, out) = robot::step(&scene, &spec, start, -10.0, 0.0);
    let moved = start.x - np.x;
    assert!(
        (moved - spec.v_reverse * spec.dt).abs() < 1e-5,
        "reverse clamped to v_reverse: moved {moved} m"
    );
    assert!(!out.contact && (out.travelled - moved).abs() < 1e-5);
    let mut p = start;
    let mut touched = false;
    for _ in 0..100 {
        let (np, out) = robot::step(&scene, &spec, p, -spec.v_reverse, 0.0);
        assert!(
            np.x > 3.0 + 0.01 + spec.radius - 1e-4,
            "reversed into the wall: {}",
            np.x
        );
        touched |= out.contact;
        p = np;
    }
    assert!(touched, "backing into the wall is a contact");
    let n = robot::step(&scene, &spec, p, -spec.v_reverse, 0.0)
        .1
        .contact_normal;
    assert!((n.unwrap() - Vec2::new(1.0, 0.0)).length() < 1e-3);
    let fwd_only = RobotSpec {
        v_reverse: 0.0,
        ..spec
    };
    assert_eq!(robot::step(&scene, &fwd_only, start, -0.2, 0.0).0, start);
}

/// The smoke suite as 3 shards, merged, is the unsharded run: the same episode records in the
/// same order and the same summary once timings are masked; merge refuses a missing, repeated or
/// foreign shard and unsharded reports.
#[test]
fn three_shards_merged_equal_the_unsharded_run() {
    use tinynav::sim::shard::{Shard, merge};
    let suite = Suite::named("smoke").unwrap();
    let cfg = RunConfig::default();
    let make = || Ok(Box::new(Oracle) as Box<dyn Planner + Send>);
    let whole = run_suite(&suite, &cfg, &make, false, &|_, _| {}).unwrap();
    let shards: Vec<_> = (0..3)
        .map(|k| {
            let sh = Shard { index: k, count: 3 };
            let mut r = run_suite(&sh.of(&suite).unwrap(), &cfg, &make, false, &|_, _| {}).unwrap();
            r.shard = Some(sh);
            r
        })
        .collect();
    assert_eq!(shards.iter().map(|r| r.episodes.len()).sum::<usize>(), 4);
    // Timings differ run to run; everything else must not.
    let untimed = |r: &tinynav::sim::SuiteReport| {
        let mut r = r.clone();
        r.wall_s = 0.0;
        for e in &mut r.episodes {
            e.planner_ms = 0.0;
        }
        for m in r
            .families
            .iter_mut()
            .map(|(_, m)| m)
            .chain([&mut r.overall])
        {
            m.planner_ms = 0.0;
        }
        r
    };
    let merged = merge(vec![
        shards[2].clone(),
        shards[0].clone(),
        shards[1].clone(),
    ])
    .unwrap();
    assert_eq!(untimed(&merged).episodes, untimed(&whole).episodes);
    assert_eq!(untimed(&merged).markdown(), untimed(&whole).markdown());
    assert!(merged.shard.is_none());
    let err = |parts: Vec<tinynav::sim::SuiteReport>| merge(parts).unwrap_err().to_string();
    assert!(err(vec![shards[0].clone(), shards[2].clone()]).contains("missing shards [1]"));
    assert!(
        err(vec![
            shards[0].clone(),
            shards[0].clone(),
            shards[1].clone()
        ])
        .contains("twice")
    );
    let mut other = shards[1].clone();
    other.planner = "astar-costmap".into();
    assert!(err(vec![shards[0].clone(), other, shards[2].clone()]).contains("different runs"));
    let mut overlap = shards[1].clone();
    overlap.episodes.push(shards[0].episodes[0].clone());
    assert!(err(vec![shards[0].clone(), overlap, shards[2].clone()]).contains("two shards"));
    assert!(err(vec![whole.clone()]).contains("not a shard"));
    assert!(Shard::parse("3/3").is_err() && Shard::parse("1-3").is_err());
    assert_eq!(Shard::parse("2/5").unwrap(), Shard { index: 2, count: 5 });
    assert!(
        Shard { index: 4, count: 5 }.of(&suite).is_err(),
        "a shard without scenes"
    );
}
