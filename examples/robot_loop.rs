//! A robot app's loop, against the built-in simulator: a frame in, a command out, contacts from a
//! bumper, odometry — everything a real robot would give, nothing privileged. The parts that
//! touch tinynav are what an app on real hardware writes; the simulator stands in for the
//! camera driver, the wheels and the bumper.
//!
//! `cargo run --release --example robot_loop [-- --steps 40 --gpu]`; prints per-frame plan time
//! (the first frame with and without warm-up, then the rest) and what the robot did.

use std::time::Instant;

use glam::Vec2;
use tinynav::control::{Command, Controller};
use tinynav::navigator::builder::Backend;
use tinynav::sim::Suite;
use tinynav::sim::render::Renderer;
use tinynav::sim::robot::{self, RobotSpec};
use tinynav::{ContactReport, Navigator, NavigatorConfig, Pose2};

fn main() -> tinynav::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let steps: usize = args
        .iter()
        .position(|a| a == "--steps")
        .and_then(|i| args.get(i + 1)?.parse().ok())
        .unwrap_or(40);
    let backend = if args.iter().any(|a| a == "--gpu") {
        Backend::Gpu
    } else {
        Backend::Cpu
    };
    // The world (the simulator's part): the smoke suite's first home and episode.
    let spec = RobotSpec::default();
    let (scene, episodes) = Suite::named("smoke")?
        .episodes(&spec)?
        .into_iter()
        .next()
        .expect("the smoke suite has a scene");
    let (start, goal_world): (Pose2, Vec2) = (episodes[0].start.into(), episodes[0].goal);
    let renderer = Renderer::new(NavigatorConfig::default().geometry.camera);
    let first = renderer.render(&scene, start);
    let goal0 = start.to_robot(goal_world);

    // ---- The app: build once (weights found, encoder checked, warmed up), then plan ----
    // What warm-up buys: the first plan of a navigator built without it, then with it.
    let mut cold = Navigator::builder()
        .backend(backend.clone())
        .warm_up(false)
        .build()?;
    let t = Instant::now();
    let mut nav = Navigator::builder().backend(backend).build()?;
    let warm_up_ms = ms(t);
    let first_ms = |nav: &mut Navigator| -> tinynav::Result<f64> {
        let t = Instant::now();
        nav.plan(&first.rgb, &first.depth, goal0, [0.0, 0.0])?;
        Ok(ms(t))
    };
    let (c1, c2) = (first_ms(&mut cold)?, first_ms(&mut cold)?);
    let w1 = first_ms(&mut nav)?;
    println!(
        "first plan without warm-up {c1:.1} ms, its second {c2:.1} ms; with warm-up (build {warm_up_ms:.0} ms) {w1:.1} ms"
    );
    nav.reset();
    let mut ctl = Controller::new(spec.limits());

    let (mut pose, mut vel, mut bumped) = (start, [0.0f32; 2], ContactReport::None);
    let (mut times, mut kinds) = (Vec::new(), std::collections::BTreeMap::<&str, u32>::new());
    let per_plan = (0.5 / spec.dt).round() as usize; // plan at 2 Hz, control at 1 / dt
    for step in 0..steps {
        // Camera driver → RGB + depth (metres here; DepthImage::Millimetres for a 16UC1 topic).
        let frame = renderer.render(&scene, pose);
        let goal = pose.to_robot(goal_world);
        if goal.length() < 0.5 {
            println!("step {step}: arrived");
            break;
        }
        let t = Instant::now();
        let plan =
            nav.plan_with_odometry(&frame.rgb, &frame.depth, goal, vel, Some(pose), bumped)?;
        times.push(ms(t));
        let command = Command::of(&plan, &ctl.limits);
        *kinds
            .entry(match command {
                Command::Follow(_) => "follow",
                Command::Turn(_) => "turn",
                Command::BackUp(_) => "back up",
                Command::Stop(_) => "stop",
            })
            .or_default() += 1;
        ctl.set(command, pose);
        bumped = ContactReport::None;
        // Wheels and bumper (the simulator's part): the controller's (v, ω) until the next plan.
        for _ in 0..per_plan {
            let (v, w) = ctl.step(pose);
            let (next, out) = robot::step(&scene, &spec, pose, v, w);
            if out.contact {
                // A bumper ring reports the direction of the contact in the robot frame.
                bumped = match out.contact_normal {
                    Some(n) => ContactReport::Towards(next.to_robot(Vec2::new(next.x, next.y) - n)),
                    None => ContactReport::Ahead,
                };
            }
            (pose, vel) = (next, [v, w]);
        }
    }
    let later = &times[1.min(times.len())..];
    let mean = later.iter().sum::<f64>() / later.len().max(1) as f64;
    println!(
        "{} plans: {:?}; plan ms: first {:.1}, later mean {:.1}; {:.2} m from the goal",
        times.len(),
        kinds,
        times.first().copied().unwrap_or(0.0),
        mean,
        (goal_world - Vec2::new(pose.x, pose.y)).length()
    );
    Ok(())
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
