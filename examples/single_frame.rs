//! One frame through the whole navigator (CPU or GPU backend), with a PNG panel.
//!
//! No arguments: renders a frame of the built-in simulator (the first Home evaluation scene, from
//! its first episode's start; the synthetic box scene when built without the `sim` feature), uses
//! seeded **stand-in** encoder weights and the shipped **trained** heads in `weights/` (trained
//! against that stand-in encoder by `tinynav train`), plans towards that episode's goal,
//! prints the plan and per-stage timings and writes `single_frame.png`:
//! RGB with the egress patch | occupancy | costmap | posterior P_K | candidates (grey) and the
//! chosen trajectory (green) on the costmap. Heads trained on the stand-in encoder's features need
//! the stand-in encoder: with `--weights` (a real checkpoint) retrain first, or pass
//! `--allow-encoder-mismatch`.
//!
//! With arguments: `--rgb a.png --depth d.png --goal x,y [--weights encoder.safetensors]
//! [--heads h.safetensors --heads-config h.json] [--depth-scale 0.001] [--out p.png]`; depth is a
//! 16-bit PNG in millimetres (scaled by `--depth-scale` to metres); the images must be 640×360
//! (the default camera). `--backend gpu` runs every stage as WGSL kernels (default: cpu);
//! `--bf16` runs the CPU encoder's linear layers in bf16 on AMX where the CPU has it.
//!
//! `--mcap run.mcap` (feature `mcap`) also records the frame and its plan for Foxglove.
//!
//! `--record N [--out run.gif]`: drives the first N episodes of the simulator's smoke suite (one
//! per family, then the next of each) with the navigator in closed loop and writes the panel of
//! every replanning step, at a third of its size, as an animated GIF (one frame per plan, 0.25 s
//! each).

use glam::Vec2;
use image::RgbImage;
use tinynav::encoder::EncoderConfig;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::heads::HeadsWeights;
use tinynav::{Error, Navigator, NavigatorConfig, Plan, Result};

type Frame = (Vec<u8>, Vec<f32>, (String, Option<Vec2>));

/// The frame used without arguments: the simulator's first Home evaluation scene seen from its
/// first episode's start, with that episode's goal (the synthetic scene without `sim`).
#[cfg(feature = "sim")]
fn default_frame(cam: &tinynav::geometry::Camera) -> Frame {
    use tinynav::sim::bench::MAP_RES;
    use tinynav::sim::gridplan::TrueMap;
    use tinynav::sim::render::Renderer;
    use tinynav::sim::robot::RobotSpec;
    use tinynav::sim::{Episode, Family, Scene};
    let fam = Family::Home;
    let scene = Scene::generate(fam, fam.eval_seed(0));
    let map = TrueMap::new(&scene, MAP_RES);
    match Episode::sample(&scene, &map, 0, fam.goal_range(), &RobotSpec::default()) {
        Some(ep) => {
            let pose: tinynav::navigator::Pose2 = ep.start.into();
            let f = Renderer::new(*cam).render(&scene, pose);
            let label = format!(
                "simulator: home scene {}, episode 0 start ({:.1}, {:.1}), goal {:.1} m away",
                scene.seed, pose.x, pose.y, ep.straight
            );
            (f.rgb, f.depth, (label, Some(pose.to_robot(ep.goal))))
        }
        None => synthetic_frame(cam),
    }
}

#[cfg(not(feature = "sim"))]
fn default_frame(cam: &tinynav::geometry::Camera) -> Frame {
    synthetic_frame(cam)
}

#[allow(dead_code)]
fn synthetic_frame(cam: &tinynav::geometry::Camera) -> Frame {
    let scene = demo_scene();
    (
        render_rgb(cam, &scene),
        render_depth(cam, &scene),
        ("built-in synthetic scene".into(), None),
    )
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .cloned()
}

fn main() {
    if let Err(e) = run() {
        eprintln!("single_frame: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let backend = arg(&args, "--backend").unwrap_or("cpu".into());
    if backend != "cpu" && backend != "gpu" {
        return Err(Error::config(
            "--backend",
            format!("cpu or gpu, got {backend:?}"),
        ));
    }
    let root = env!("CARGO_MANIFEST_DIR");
    // The panel and the recording draw the frame's grids and candidates.
    let cfg = NavigatorConfig {
        plan_detail: true,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let (rgb, depth, source) = match (arg(&args, "--rgb"), arg(&args, "--depth")) {
        (Some(r), Some(d)) => {
            let scale: f32 = match arg(&args, "--depth-scale") {
                Some(s) => s
                    .parse()
                    .map_err(|_| Error::config("--depth-scale", format!("a number, got {s:?}")))?,
                None => 0.001,
            };
            let (rgb, rw, rh) = tinynav::frames::load_rgb(&r)?;
            let (depth, dw, dh) = tinynav::frames::load_depth(&d, scale)?;
            if (rw, rh) != (w, h) || (dw, dh) != (w, h) {
                return Err(Error::Shape {
                    what: "input images",
                    expected: format!("{w}×{h}"),
                    got: format!("rgb {rw}×{rh}, depth {dw}×{dh}"),
                });
            }
            (rgb, depth, (format!("{r} + {d}"), None))
        }
        (None, None) => default_frame(&cam),
        _ => {
            return Err(Error::config(
                "arguments",
                "give both --rgb and --depth, or neither",
            ));
        }
    };
    let (rgb, depth, source, sim_goal) = (rgb, depth, source.0, source.1);
    let goal = match arg(&args, "--goal") {
        Some(g) => {
            let v: Vec<f32> = g.split(',').filter_map(|s| s.trim().parse().ok()).collect();
            if v.len() != 2 {
                return Err(Error::config("--goal", format!("expected x,y, got {g:?}")));
            }
            Vec2::new(v[0], v[1])
        }
        None => sim_goal.unwrap_or(Vec2::new(8.0, 1.0)),
    };
    let enc_cfg = EncoderConfig::vits();
    let weights = arg(&args, "--weights");
    // A path, or `hf:owner/name` from the Hugging Face cache (feature `hf`).
    let file = weights
        .as_deref()
        .map(|w| tinynav::robot::hub::resolve(w, "model.safetensors"))
        .transpose()?;
    let (encoder, identity) = EncoderWeights::load_or_standin(file.as_deref(), &enc_cfg)?;
    let enc_label = weights
        .unwrap_or_else(|| "STAND-IN encoder (seeded random, not the real checkpoint)".into());
    let hw = arg(&args, "--heads").unwrap_or(format!("{root}/weights/heads.safetensors"));
    let (hw_file, hc_file) = tinynav::robot::hub::resolve_heads(&hw)?;
    let hc = arg(&args, "--heads-config")
        .map(std::path::PathBuf::from)
        .unwrap_or(hc_file);
    let heads = HeadsWeights::load(&hw_file, &hc)?;
    if !args.iter().any(|a| a == "--allow-encoder-mismatch") {
        heads.check_encoder(&identity)?;
    }
    println!("input: {source}; goal ({:.2}, {:.2}) m", goal.x, goal.y);
    println!("encoder: {enc_label}");
    let label = match (&heads.encoder_identity, heads.trained) {
        (_, false) => " (RANDOM INIT: untrained, plans are not meaningful)".to_string(),
        (Some(id), true) if id.starts_with("standin") => {
            format!(" (trained against the STAND-IN encoder {id})")
        }
        (Some(id), true) => format!(" (trained against encoder {id})"),
        (None, true) => " (trained)".to_string(),
    };
    println!("heads: {hw}{label}");
    let mut nav = if backend == "gpu" {
        let ctx = std::sync::Arc::new(tinynav::gpu::GpuContext::new()?);
        println!(
            "backend: GPU ({}), stages as separate submissions",
            ctx.describe()
        );
        Navigator::new_gpu(ctx, encoder, heads, cfg, tinynav::encoder::Precision::F32)?
    } else {
        // `--bf16`: the encoder's linear layers in bf16 on the CPU's matrix units (AMX).
        let precision = if args.iter().any(|a| a == "--bf16") {
            tinynav::encoder::Precision::Bf16Weights
        } else {
            tinynav::encoder::Precision::F32
        };
        let nav = Navigator::new_cpu_with_precision(encoder, heads, cfg, precision)?;
        println!("backend: CPU, encoder: {}", nav.encoder_backend());
        nav
    };
    if let Some(n) = arg(&args, "--record") {
        let n: usize = n
            .parse()
            .ok()
            .filter(|n| (1..=40).contains(n))
            .ok_or_else(|| Error::config("--record", format!("episodes in 1..=40, got {n:?}")))?;
        let out = arg(&args, "--out").unwrap_or("single_frame.gif".into());
        return record(nav, n, &out);
    }
    nav.plan(&rgb, &depth, goal, [0.0, 0.0])?; // warm-up (thread pool, caches)
    let plan = nav.plan(&rgb, &depth, goal, [0.0, 0.0])?;
    report(&plan);
    let out = arg(&args, "--out").unwrap_or("single_frame.png".into());
    tinynav::navigator::panel::plan_panel(nav.config(), &rgb, &plan, Some(goal)).save(&out)?;
    println!("wrote {out}");
    if let Some(m) = arg(&args, "--mcap") {
        record_mcap(&nav, &rgb, &depth, &plan, &m)?;
    }
    Ok(())
}

/// `--mcap run.mcap`: the frame and its plan as a Foxglove recording (feature `mcap`).
#[cfg(feature = "mcap")]
fn record_mcap(nav: &Navigator, rgb: &[u8], depth: &[f32], plan: &Plan, path: &str) -> Result<()> {
    let cfg = nav.config();
    let mut rec = tinynav::robot::record::Recorder::create(path)?;
    rec.record(&tinynav::robot::record::RecordStep {
        time_ns: 0,
        camera: &cfg.geometry.camera,
        grid: &cfg.geometry.grid,
        rgb,
        depth,
        plan,
        pose: None,
    })?;
    rec.finish()?;
    println!("recorded the plan to {path} (open it in Foxglove)");
    Ok(())
}

#[cfg(not(feature = "mcap"))]
fn record_mcap(_: &Navigator, _: &[u8], _: &[f32], _: &Plan, _: &str) -> Result<()> {
    Err(Error::config(
        "--mcap",
        "needs the `mcap` feature (cargo run --features mcap --example single_frame)",
    ))
}

/// `--record N`: closed-loop episodes of the smoke suite, the panel of every plan into a GIF.
#[cfg(feature = "sim")]
fn record(nav: Navigator, n: usize, out: &str) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    use image::{Delay, Frame as GifFrame, imageops};
    use tinynav::sim::baselines::NavigatorPlanner;
    use tinynav::sim::bench::{Observation, Planner, PlannerDetail, PlannerOutput, RunConfig};
    use tinynav::sim::render::Renderer;

    /// The navigator as a planner that keeps the panel of every plan.
    struct Recorder {
        inner: NavigatorPlanner,
        frames: Vec<RgbImage>,
    }
    impl Planner for Recorder {
        fn name(&self) -> String {
            self.inner.name()
        }
        fn needs_rgb(&self) -> bool {
            true
        }
        fn needs_depth(&self) -> bool {
            true
        }
        fn reset(&mut self) {
            self.inner.reset();
        }
        fn detail(&self) -> Option<PlannerDetail> {
            self.inner.detail()
        }
        fn plan(&mut self, obs: &Observation<'_>) -> Result<PlannerOutput> {
            let out = self.inner.plan(obs)?;
            if let Some(p) = self.inner.last_plan() {
                let img = tinynav::navigator::panel::plan_panel(
                    self.inner.navigator().config(),
                    obs.rgb,
                    p,
                    Some(obs.goal),
                );
                let (w, h) = (img.width() / 3, img.height() / 3);
                self.frames
                    .push(imageops::resize(&img, w, h, imageops::FilterType::Triangle));
            }
            Ok(out)
        }
    }
    let mut suite = tinynav::sim::Suite::named("smoke")?;
    suite.episodes = n.div_ceil(suite.scenes.len()) as u32;
    let cfg = RunConfig::default();
    let renderer = Renderer::new(cfg.camera);
    let mut rec = Recorder {
        inner: NavigatorPlanner::new(nav, "tinynav"),
        frames: Vec::new(),
    };
    let scenes = suite.episodes(&cfg.robot)?;
    let mut order = Vec::new();
    for k in 0..suite.episodes as usize {
        for (scene, eps) in &scenes {
            if let Some(ep) = eps.get(k) {
                order.push((scene, ep));
            }
        }
    }
    for (scene, ep) in order.into_iter().take(n) {
        let r = tinynav::sim::bench::run_episode(scene, ep, &mut rec, &renderer, &cfg)?;
        println!(
            "{} scene {} episode {}: {:?}, success {}, {} plans",
            ep.family.name(),
            ep.scene_seed,
            ep.index,
            r.termination,
            r.success,
            r.planner_calls
        );
    }
    let file = std::fs::File::create(out).map_err(|e| Error::Io {
        path: out.into(),
        source: e,
    })?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    enc.set_repeat(Repeat::Infinite)?;
    let frames = rec.frames.len();
    for f in rec.frames {
        let rgba = image::DynamicImage::ImageRgb8(f).to_rgba8();
        enc.encode_frame(GifFrame::from_parts(
            rgba,
            0,
            0,
            Delay::from_numer_denom_ms(250, 1),
        ))?;
    }
    println!("wrote {out} ({frames} frames)");
    Ok(())
}

#[cfg(not(feature = "sim"))]
fn record(_nav: Navigator, _n: usize, _out: &str) -> Result<()> {
    Err(Error::config("--record", "needs the `sim` feature"))
}

fn report(p: &Plan) {
    println!(
        "egress patch (row, col) = {:?}; local goal g_t = ({:.2}, {:.2}) m",
        p.egress_cell, p.local_goal.x, p.local_goal.y
    );
    let ok = p.scores.iter().filter(|s| s.is_finite()).count();
    match p.best {
        Some(b) => println!(
            "chosen candidate {b} of {} ({ok} not through obstacles), score {:.4}",
            p.scores.len(),
            p.scores[b]
        ),
        None => println!(
            "all {} candidates rejected: fallback {:?}{}",
            p.scores.len(),
            p.recovery,
            if p.recovery == tinynav::Recovery::Route {
                format!(" ({} points to g_t)", p.trajectory.len())
            } else {
                String::new()
            }
        ),
    }
    if !p.control_points.is_empty() {
        let cps: Vec<String> = p
            .control_points
            .iter()
            .map(|c| format!("({:.2},{:.2})", c.x, c.y))
            .collect();
        println!("control points: {}", cps.join(" "));
    }
    let t = &p.timings;
    println!(
        "timings: encoder {:.1} ms, egress {:.1}, geometry {:.1}, navpred {:.1}, generator {:.1}, critic {:.1}; total {:.1} ms",
        t.encoder, t.egress, t.geometry, t.navpred, t.generator, t.critic, t.total
    );
}
