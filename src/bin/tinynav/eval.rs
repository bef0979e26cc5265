//! `tinynav eval`: a benchmark suite with one planner (point goal or exploration), its tables,
//! pictures and plan traces; the planners' construction from the command line.

use std::path::PathBuf;
use std::sync::Arc;

use clap::ValueEnum;
use tinynav::encoder::Precision;
use tinynav::gpu::GpuContext;

use tinynav::sim::bench::{PlannerFactory, RunConfig, run_suite};
use tinynav::sim::draw::Canvas;
use tinynav::sim::robot::RobotSpec;
use tinynav::sim::{Family, Planner, Scene, Suite};
use tinynav::{Error, Result};

use crate::{
    Backend, NoiseArgs, check_out_dir, io_err, load_models, png_scale, progress_bar, weights_file,
    write_report,
};

/// Makes a [`tinynav::sim::baselines::PlanHook`] for each tinynav planner an evaluation creates
/// (`eval --mcap` records through it).
type HookFactory = Arc<dyn Fn() -> tinynav::sim::baselines::PlanHook + Send + Sync>;

/// `tinynav eval`: run a benchmark suite with one planner.
#[derive(clap::Args)]
pub(crate) struct EvalArgs {
    /// smoke, standard or full.
    #[arg(long, default_value = "smoke")]
    suite: String,
    /// Episodes per scene instead of the suite's (the first N of each scene's list).
    #[arg(long)]
    episodes: Option<u32>,
    /// Only the scenes of these families (comma-separated: cluttered-easy, cluttered-hard,
    /// home, commercial).
    #[arg(long, value_delimiter = ',')]
    family: Vec<String>,
    /// Only scene K of each family (0-based; repeatable, comma-separated) — to rerun chosen
    /// episodes.
    #[arg(long, value_delimiter = ',')]
    scene: Vec<u32>,
    /// Run shard K of N (0-based): every N-th scene from the K-th, all its episodes; `tinynav
    /// merge` joins the N output folders into the unsharded run's (Slurm: the array task id,
    /// Kubernetes: JOB_COMPLETION_INDEX).
    #[arg(long)]
    shard: Option<String>,
    /// Planner.
    #[arg(long, value_enum, default_value = "oracle")]
    planner: PlannerArg,
    /// What the episodes ask for.
    #[arg(long, value_enum, default_value = "pointnav")]
    task: Task,
    /// `--task explore`: time limit per respawn (s).
    #[arg(long, default_value_t = 60.0)]
    time_limit: f32,
    /// Output folder (summary.md, results.json, png/).
    #[arg(long)]
    out: PathBuf,
    /// Top-down PNGs of the first N episodes of each family (with every replanning step's
    /// chosen trajectory, candidates and local goal).
    #[arg(long, default_value_t = 1)]
    png: usize,
    /// Also PNGs of the first N failed episodes of each family (png/fail_*).
    #[arg(long, default_value_t = 0)]
    png_failures: usize,
    /// Replanning rate of simulated time (Hz).
    #[arg(long, default_value_t = 2.0)]
    replan_hz: f32,
    /// The path tracker's look-ahead (m) for every planner (default: `control::PurePursuit`'s,
    /// 0.30 m; recorded in results.json).
    #[arg(long)]
    lookahead: Option<f32>,
    #[command(flatten)]
    opts: PlannerOpts,
    /// Run episodes one at a time (default: in parallel).
    #[arg(long)]
    serial: bool,
    #[command(flatten)]
    noise: NoiseArgs,
    /// Record every replanning step of the tinynav planner for Foxglove (MCAP; the
    /// episodes then run one after the other on one timeline).
    #[cfg(feature = "mcap")]
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Stream every replanning step of the tinynav planner to the Foxglove app while the run
    /// goes (the recording's topics; a WebSocket server on host:port, e.g. 127.0.0.1:8765).
    #[cfg(feature = "live")]
    #[arg(long, value_name = "HOST:PORT")]
    live: Option<String>,
}

/// Runs `tinynav eval`.
pub(crate) fn eval(a: EvalArgs) -> Result<()> {
    let EvalArgs {
        suite,
        episodes,
        family,
        scene,
        shard,
        planner,
        task,
        time_limit,
        out,
        png,
        png_failures,
        replan_hz,
        lookahead,
        opts,
        serial,
        noise,
        #[cfg(feature = "mcap")]
        mcap,
        #[cfg(feature = "live")]
        live,
    } = a;
    let (suite, shard) = select_suite(&suite, episodes, &family, &scene, shard.as_deref())?;
    let mut cfg = RunConfig {
        replan_hz,
        noise: noise.noise(),
        record_plans: png > 0 || png_failures > 0,
        ..Default::default()
    };
    if let Some(l) = lookahead {
        if !(l.is_finite() && l > 0.0) {
            return Err(Error::config(
                "--lookahead",
                format!("{l}: a distance > 0 (m)"),
            ));
        }
        cfg.tracker.lookahead = l;
    }
    #[cfg(all(feature = "mcap", not(feature = "live")))]
    let live: Option<String> = None;
    #[cfg(feature = "mcap")]
    let (recorder, hook) = if mcap.is_none() && live.is_none() {
        (None, None)
    } else {
        if planner != PlannerArg::Tinynav {
            return Err(Error::config(
                "--mcap / --live",
                "records the tinynav planner",
            ));
        }
        let (rec, hook) = recording_hook(mcap.as_deref(), live.as_deref(), replan_hz)?;
        (Some(rec), Some(hook))
    };
    #[cfg(not(feature = "mcap"))]
    let hook = None;
    // One recording, one timeline: episodes run one after the other.
    let serial = serial || hook.is_some();
    let make = make_planner(planner, &opts, hook)?;
    check_out_dir(&out)?;
    if task == Task::Explore {
        return explore(&suite, &cfg, make.as_ref(), time_limit, &out, png);
    }
    let total = suite.scenes.len() as u64 * suite.episodes as u64;
    let bar = progress_bar(total, "episodes");
    let mut report = run_suite(&suite, &cfg, make.as_ref(), !serial, &|d, _| {
        bar.set_position(d as u64)
    })?;
    report.shard = shard;
    bar.finish();
    #[cfg(feature = "mcap")]
    if let Some(rec) = recorder {
        let rec = rec
            .lock()
            .map_err(|_| Error::config("--mcap", "the recorder failed"))?
            .take();
        if let Some(rec) = rec {
            crate::close_recorder(rec, mcap.as_deref())?;
        }
    }
    let md = report.markdown();
    write_report(&out, &md, &report)?;
    draw_episodes(&report, &out, png, png_failures, cfg.success)?;
    out!("{md}");
    out!("wrote {}/summary.md, results.json, png/", out.display());
    Ok(())
}

/// The suite's episodes the flags select: `--episodes` per scene, `--family`, `--scene`, then
/// `--shard K/N` of what is left (returned with the suite).
fn select_suite(
    name: &str,
    episodes: Option<u32>,
    family: &[String],
    scene: &[u32],
    shard: Option<&str>,
) -> Result<(Suite, Option<tinynav::sim::shard::Shard>)> {
    let mut suite = Suite::named(name)?;
    if let Some(n) = episodes {
        // Episodes are sampled up front: bound them (the full suite has 101 per scene).
        if !(1..=1000).contains(&n) {
            return Err(Error::config("--episodes", "must be in 1..=1000"));
        }
        suite.episodes = n;
        suite.name = format!("{}-{n}", suite.name);
    }
    if !family.is_empty() {
        let fams = family
            .iter()
            .map(|f| Family::parse(f))
            .collect::<Result<Vec<_>>>()?;
        suite.scenes.retain(|(f, _)| fams.contains(f));
        suite.name = format!("{} ({})", suite.name, family.join(","));
    }
    if !scene.is_empty() {
        let mut kept = Vec::new();
        for fam in Family::ALL {
            let of: Vec<_> = suite.scenes.iter().filter(|(f, _)| *f == fam).collect();
            kept.extend(scene.iter().filter_map(|&k| of.get(k as usize).copied()));
        }
        suite.scenes = kept.into_iter().copied().collect();
        suite.name = format!("{} (scenes {scene:?})", suite.name);
    }
    if suite.scenes.is_empty() {
        return Err(Error::config(
            "--family / --scene",
            "no scene of the suite is left",
        ));
    }
    let shard = shard.map(tinynav::sim::shard::Shard::parse).transpose()?;
    if let Some(sh) = shard {
        suite = sh.of(&suite)?;
    }
    Ok((suite, shard))
}

/// The top-down PNGs (and plan traces) of the first `png` episodes and the first
/// `png_failures` failed ones of each family.
fn draw_episodes(
    report: &tinynav::sim::bench::SuiteReport,
    out: &std::path::Path,
    png: usize,
    png_failures: usize,
    success: f32,
) -> Result<()> {
    let planner_tag = report.planner.split(' ').next().unwrap_or("planner");
    for fam in Family::ALL {
        let of_fam = || report.episodes.iter().filter(|r| r.episode.family == fam);
        let firsts = of_fam().take(png).map(|r| ("", r));
        let failures = of_fam().filter(|r| !r.success).take(png_failures);
        for (prefix, r) in firsts.chain(failures.map(|r| ("fail_", r))) {
            let scene = Scene::generate(r.episode.family, r.episode.scene_seed);
            let mut c = Canvas::scene(&scene, png_scale(&scene));
            c.plans(r);
            c.episode(r, success);
            let name = format!(
                "{prefix}{planner_tag}_{}_{}_{}.png",
                fam.name(),
                r.episode.scene_seed,
                r.episode.index
            );
            c.save(&out.join("png").join(&name))?;
            let trace = plans_json(r);
            let path = out.join("png").join(name.replace(".png", ".plans.json"));
            std::fs::write(&path, trace.to_string()).map_err(io_err(&path))?;
        }
    }
    Ok(())
}

#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum Task {
    /// Point-goal navigation (the main table).
    Pointnav,
    /// No-goal exploration: explored area and time to the first contact per respawn.
    Explore,
}

#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum PlannerArg {
    /// Follows the ground-truth reference path (validates the simulator).
    Oracle,
    /// Straight line to the goal.
    Straight,
    /// A* on the local costmap from tinynav's geometry stage.
    Astar,
    /// Dynamic window approach on the same costmap.
    Dwa,
    /// Frontier exploration on the same costmap (for `--task explore`).
    Frontier,
    /// The tinynav navigator (CPU backend; stand-in encoder and the heads in weights/ unless
    /// given).
    Tinynav,
}

/// The paper's ablations of the navigator (`--planner tinynav`; CPU backend).
#[derive(Clone, Copy, ValueEnum, PartialEq, Debug)]
enum Ablation {
    /// The full system.
    None,
    /// No egress predictor: g_t = the episode goal clamped along its bearing into the window.
    NoEgress,
    /// g_t from a patch sampled from the egress distribution instead of the soft arg-max.
    EgressSampling,
    /// Collision memory off (no contact is marked in the occupancy, not even this frame's).
    NoCollisionMemory,
}

/// Planner settings shared by `eval` and `explore`.
#[derive(clap::Args, Clone)]
struct PlannerOpts {
    /// tinynav planner: encoder weights, a path or `hf:owner/name` (default: seeded stand-in).
    #[arg(long)]
    encoder: Option<PathBuf>,
    /// tinynav planner: heads weights, a path or `hf:owner/name` (default: the shipped trained
    /// weights/heads.safetensors; the JSON config beside it with the same stem).
    #[arg(long)]
    heads: Option<PathBuf>,
    /// tinynav planner: run heads next to an encoder other than the one they were trained on.
    #[arg(long)]
    allow_encoder_mismatch: bool,
    /// tinynav planner: run heads with a camera, grid or sampler other than the ones their JSON
    /// says they were trained for.
    #[arg(long)]
    allow_heads_mismatch: bool,
    /// tinynav planner: where its stages run (gpu: every stage as WGSL kernels, one
    /// submission per frame; one GPU context shared by the episodes).
    #[arg(long, value_enum, default_value = "cpu")]
    backend: Backend,
    /// tinynav planner: one of the paper's ablations.
    #[arg(long, value_enum, default_value = "none")]
    ablation: Ablation,
    /// tinynav planner, CPU backend: the encoder's linear layers in bf16 on the CPU's matrix
    /// units (AMX) where it has them, else f32 (the run's name says which).
    #[arg(long)]
    bf16: bool,
    /// Costmap planners and tinynav: obstacle points a BEV cell needs to be occupied.
    #[arg(long, default_value_t = 1)]
    min_points: u32,
    /// Costmap planners and tinynav: 3×3 median filter on the depth before the geometry stage.
    #[arg(long)]
    depth_median: bool,
    /// tinynav planner: a g_t closer than this (m) is replaced by the goal clamped into the window.
    #[arg(long)]
    min_local_goal: Option<f32>,
    /// tinynav planner: the critic also rejects candidates passing closer than this (m) to an
    /// obstacle.
    #[arg(long)]
    critic_clearance: Option<f32>,
    /// tinynav planner: the critic scores on the costmap C (A*'s cost: leaving the view costs).
    #[arg(long)]
    critic_view_cost: bool,
    /// tinynav planner: refine the candidates towards this clearance (m) from obstacles before
    /// the critic (0 = off, the paper's planner).
    #[arg(long)]
    refine_clearance: Option<f32>,
    /// tinynav planner: rounds of that refinement.
    #[arg(long)]
    refine_iters: Option<u32>,
    /// tinynav planner: this many candidates from the posterior's left half and as many from
    /// its right half (of the line to g_t), the rest from the whole (0 = the paper's sampler).
    #[arg(long)]
    side_candidates: Option<u32>,
    /// tinynav and A*: remember the cells the depth saw occupied for this many frames where the
    /// current frame knows nothing (out of view, occluded); 0 = single-frame map. Without it
    /// tinynav uses its config's default and A* the single-frame map (the paper's row).
    #[arg(long)]
    obstacle_frames: Option<u32>,
    /// tinynav planner: fallback frames that back up after a contact ahead (0 = spin only).
    #[arg(long)]
    back_up_frames: Option<u32>,
    /// tinynav planner: on a frame whose candidates were all rejected, search a route to g_t on
    /// the map with cells this close to an obstacle blocked (m) before spinning (0 = spin).
    #[arg(long)]
    route_clearance: Option<f32>,
    /// tinynav planner: the route search's weight on the posterior (low P costs more).
    #[arg(long)]
    route_posterior_weight: Option<f32>,
    /// tinynav planner: the route search's weight on the costmap.
    #[arg(long)]
    route_cost_weight: Option<f32>,
}

/// `eval --task explore`: the respawns of `suite`, a table, JSON and PNGs of the driven paths.
fn explore(
    suite: &Suite,
    cfg: &RunConfig,
    make: &PlannerFactory,
    time_limit: f32,
    out: &std::path::Path,
    png: usize,
) -> Result<()> {
    use tinynav::sim::explore::{ExploreConfig, run_explore_suite};
    let ex = ExploreConfig {
        time_limit,
        ..Default::default()
    };
    let total = suite.scenes.len() as u64 * suite.episodes as u64;
    let bar = progress_bar(total, "respawns");
    let report = run_explore_suite(suite, cfg, &ex, make, &|d, _| bar.set_position(d as u64))?;
    bar.finish();
    let md = report.markdown();
    write_report(out, &md, &report)?;
    let tag = report.planner.split(' ').next().unwrap_or("planner");
    for fam in Family::ALL {
        for r in report
            .respawns
            .iter()
            .filter(|r| r.episode.family == fam)
            .take(png)
        {
            let scene = Scene::generate(fam, r.episode.scene_seed);
            let mut c = Canvas::scene(&scene, png_scale(&scene));
            c.polyline(&r.robot_path, [40, 80, 220]);
            c.disc(
                glam::Vec2::new(r.episode.start.x, r.episode.start.y),
                0.25,
                [40, 80, 220],
            );
            if let Some(p) = r.robot_path.last().filter(|_| r.time_to_contact.is_some()) {
                c.disc(*p, 0.12, [220, 30, 30]);
            }
            let name = format!(
                "explore_{tag}_{}_{}_{}.png",
                fam.name(),
                r.episode.scene_seed,
                r.episode.index
            );
            c.save(&out.join("png").join(name))?;
        }
    }
    out!("{md}");
    out!("wrote {}/summary.md, results.json, png/", out.display());
    Ok(())
}

/// The replanning steps of an episode as JSON (world frame): what its PNG shows, in numbers.
fn plans_json(r: &tinynav::sim::bench::EpisodeResult) -> serde_json::Value {
    use tinynav::sim::bench::PlannerOutput;
    let xy = |p: &glam::Vec2| [p.x, p.y];
    let steps: Vec<serde_json::Value> = r
        .plans
        .iter()
        .map(|p| {
            let (kind, traj) = match &p.output {
                PlannerOutput::Trajectory(t) => ("trajectory", t.iter().map(xy).collect()),
                PlannerOutput::Rotate => ("rotate", Vec::new()),
                PlannerOutput::Turn(_) => ("turn", Vec::new()),
                PlannerOutput::Stop => ("stop", Vec::new()),
                PlannerOutput::Reverse(_) => ("reverse", Vec::new()),
            };
            let d = p.detail.as_ref();
            serde_json::json!({
                "time": p.time,
                "pose": [p.pose.x, p.pose.y, p.pose.yaw],
                "output": kind,
                "trajectory": traj,
                "local_goal": d.and_then(|d| d.local_goal).map(|g| xy(&g)),
                "candidates": d.map_or(0, |d| d.candidates.len()),
                "rejected": d.map_or(0, |d| d.rejected.iter().filter(|x| **x).count()),
            })
        })
        .collect();
    serde_json::json!({
        "goal": xy(&r.episode.goal),
        "termination": format!("{:?}", r.termination),
        "success": r.success,
        "steps": steps,
    })
}

/// `eval --mcap` / `--live`: a recording shared by the episodes' planners, and the hook factory
/// that feeds it. Steps are stamped `k / replan_hz` seconds (one timeline over all episodes).
#[cfg(feature = "mcap")]
fn recording_hook(
    path: Option<&std::path::Path>,
    live: Option<&str>,
    replan_hz: f32,
) -> Result<(
    Arc<std::sync::Mutex<Option<tinynav::robot::record::Recorder>>>,
    HookFactory,
)> {
    use std::sync::atomic::{AtomicU64, Ordering};
    use tinynav::robot::record::RecordStep;
    let rec = Arc::new(std::sync::Mutex::new(crate::open_recorder(path, live)?));
    let step = Arc::new(AtomicU64::new(0));
    let dt_ns = (1e9 / replan_hz.max(1e-3) as f64) as u64;
    let r2 = rec.clone();
    let hook: HookFactory = Arc::new(move || {
        let (rec, step) = (r2.clone(), step.clone());
        Box::new(move |obs, plan, cfg| {
            let k = step.fetch_add(1, Ordering::Relaxed);
            let mut guard = rec
                .lock()
                .map_err(|_| Error::config("--mcap", "the recorder failed"))?;
            let Some(r) = guard.as_mut() else {
                return Ok(());
            };
            r.record(&RecordStep {
                time_ns: k * dt_ns,
                camera: &cfg.geometry.camera,
                grid: &cfg.geometry.grid,
                rgb: obs.rgb,
                depth: obs.depth,
                plan,
                pose: Some(obs.pose),
            })
        })
    });
    Ok((rec, hook))
}

fn make_planner(
    planner: PlannerArg,
    opts: &PlannerOpts,
    hook: Option<HookFactory>,
) -> Result<Box<PlannerFactory>> {
    let nav_cfg = navigator_config(opts)?;
    let geometry = nav_cfg.geometry;
    // A* keeps the paper's single-frame map unless the flag asks for the memory.
    let astar_memory = opts.obstacle_frames.unwrap_or(0);
    use tinynav::sim::baselines::{AstarCostmap, Dwa, FrontierExplorer, Oracle, StraightLine};
    Ok(match planner {
        PlannerArg::Oracle => Box::new(|| Ok(Box::new(Oracle) as Box<dyn Planner + Send>)),
        PlannerArg::Straight => Box::new(|| Ok(Box::new(StraightLine) as Box<dyn Planner + Send>)),
        PlannerArg::Astar => Box::new(move || {
            let r = RobotSpec::default();
            Ok(
                Box::new(AstarCostmap::new(geometry, r.radius).with_obstacle_memory(astar_memory))
                    as Box<dyn Planner + Send>,
            )
        }),
        PlannerArg::Dwa => Box::new(move || {
            let r = RobotSpec::default();
            Ok(Box::new(Dwa::new(geometry, r.radius, r.v_max, r.w_max)) as Box<dyn Planner + Send>)
        }),
        PlannerArg::Frontier => Box::new(move || {
            let r = RobotSpec::default();
            Ok(Box::new(FrontierExplorer::new(geometry, r.radius)) as Box<dyn Planner + Send>)
        }),
        PlannerArg::Tinynav => tinynav_factory(opts, nav_cfg, hook)?,
    })
}

/// The navigator's configuration from the flags (the benchmark's diagnostics, recording and
/// panels read the candidates and grids, so with the plan's detail).
fn navigator_config(opts: &PlannerOpts) -> Result<tinynav::NavigatorConfig> {
    let mut nav_cfg = tinynav::NavigatorConfig {
        plan_detail: true,
        ..Default::default()
    };
    match opts.ablation {
        Ablation::None => {}
        Ablation::NoEgress => nav_cfg.goal_source = tinynav::navigator::GoalSource::EpisodeGoal,
        Ablation::EgressSampling => {
            nav_cfg.goal_source = tinynav::navigator::GoalSource::EgressSample
        }
        Ablation::NoCollisionMemory => nav_cfg.collision_frames = 0,
    }
    if let Some(m) = opts.min_local_goal {
        nav_cfg.min_local_goal = m;
    }
    if let Some(c) = opts.critic_clearance {
        nav_cfg.critic_clearance = c;
    }
    if let Some(c) = opts.refine_clearance {
        nav_cfg.refine_clearance = c;
    }
    nav_cfg.critic_view_cost |= opts.critic_view_cost;
    if let Some(n) = opts.refine_iters {
        nav_cfg.refine_iters = n;
    }
    if let Some(n) = opts.side_candidates {
        nav_cfg.side_candidates = n;
    }
    if let Some(n) = opts.obstacle_frames {
        nav_cfg.obstacle_frames = n;
    }
    if let Some(n) = opts.back_up_frames {
        nav_cfg.recovery.back_up_frames = n;
    }
    let route = &mut nav_cfg.recovery.route;
    if let Some(c) = opts.route_clearance {
        route.clearance = c;
    }
    if let Some(w) = opts.route_posterior_weight {
        route.posterior_weight = w;
    }
    if let Some(w) = opts.route_cost_weight {
        route.cost_weight = w;
    }
    if opts.depth_median {
        nav_cfg.geometry.depth_filter = tinynav::geometry::DepthFilter::Median3;
    }
    nav_cfg.geometry.occupancy.min_points = opts.min_points;
    nav_cfg.geometry.validate()?;
    nav_cfg.validate()?;
    Ok(nav_cfg)
}

/// What the run ablates: at run time (flags) or in training (the heads' JSON says so).
fn ablated_parts(opts: &PlannerOpts, inputs: &tinynav::heads::HeadsInputs) -> Vec<&'static str> {
    [
        (opts.ablation == Ablation::NoEgress, "no egress predictor"),
        (opts.ablation == Ablation::EgressSampling, "egress sampling"),
        (
            opts.ablation == Ablation::NoCollisionMemory,
            "no collision memory",
        ),
        (
            inputs.generator == tinynav::heads::GeneratorInput::Occupancy,
            "no navigation predictor",
        ),
        (!inputs.velocity, "no velocity conditioning"),
        (!inputs.goal, "no goal conditioning"),
    ]
    .into_iter()
    .filter_map(|(on, what)| on.then_some(what))
    .collect()
}

/// The settings off their defaults, for the planner's name.
fn settings_parts(opts: &PlannerOpts, nav_cfg: &tinynav::NavigatorConfig) -> Vec<String> {
    let d = tinynav::NavigatorConfig::default();
    let mut set: Vec<String> = Vec::new();
    if let Some(h) = &opts.heads {
        set.push(format!("heads {}", h.display()));
    }
    if nav_cfg.critic_clearance != d.critic_clearance {
        set.push(format!("critic clearance {} m", nav_cfg.critic_clearance));
    }
    if nav_cfg.critic_view_cost != d.critic_view_cost {
        set.push(format!("critic view cost {}", nav_cfg.critic_view_cost));
    }
    if (nav_cfg.refine_clearance, nav_cfg.refine_iters) != (d.refine_clearance, d.refine_iters) {
        set.push(
            if nav_cfg.refine_clearance > 0.0 && nav_cfg.refine_iters > 0 {
                format!(
                    "refine {} m × {}",
                    nav_cfg.refine_clearance, nav_cfg.refine_iters
                )
            } else {
                "no refinement".into()
            },
        );
    }
    if nav_cfg.side_candidates != d.side_candidates {
        set.push(format!("side candidates {}", nav_cfg.side_candidates));
    }
    if nav_cfg.obstacle_frames != d.obstacle_frames {
        set.push(format!(
            "obstacle memory {} frames",
            nav_cfg.obstacle_frames
        ));
    }
    if nav_cfg.min_local_goal != d.min_local_goal {
        set.push(format!("min local goal {} m", nav_cfg.min_local_goal));
    }
    if nav_cfg.recovery.back_up_frames != d.recovery.back_up_frames {
        set.push(format!(
            "back-up frames {}",
            nav_cfg.recovery.back_up_frames
        ));
    }
    let (r, rd) = (nav_cfg.recovery.route, d.recovery.route);
    if r != rd {
        set.push(match r.enabled() {
            true => format!(
                "route search {} m (cost {} / posterior {})",
                r.clearance, r.cost_weight, r.posterior_weight
            ),
            false => "no route search".into(),
        });
    }
    if nav_cfg.geometry.depth_filter != d.geometry.depth_filter {
        set.push("depth median".into());
    }
    if nav_cfg.geometry.occupancy.min_points != d.geometry.occupancy.min_points {
        set.push(format!(
            "min points {}",
            nav_cfg.geometry.occupancy.min_points
        ));
    }
    set
}

/// The tinynav planner's factory: the models loaded once, one navigator per episode worker.
fn tinynav_factory(
    opts: &PlannerOpts,
    nav_cfg: tinynav::NavigatorConfig,
    hook: Option<HookFactory>,
) -> Result<Box<PlannerFactory>> {
    use tinynav::sim::baselines::NavigatorPlanner;
    let file = opts
        .encoder
        .as_deref()
        .map(|e| weights_file(e, "model.safetensors"))
        .transpose()?;
    let (enc, hw) = load_models(
        file.as_deref(),
        opts.heads.as_deref(),
        opts.allow_encoder_mismatch,
        opts.allow_heads_mismatch,
    )?;
    let mut name = if !hw.trained {
        "tinynav (random-init heads)".to_string()
    } else if hw.trained_on_standin() {
        "tinynav (trained on the stand-in encoder)".to_string()
    } else {
        "tinynav".to_string()
    };
    // What is ablated: at run time (flags) or in training (the heads' JSON says so).
    let ablated = ablated_parts(opts, &hw.inputs);
    if !ablated.is_empty() {
        name = format!("{name}, ablation: {}", ablated.join(", "));
    }
    // Settings off their defaults go in the name too, so `tinynav merge` refuses shards
    // of differently configured runs and the tables say what ran.
    let set = settings_parts(opts, &nav_cfg);
    if !set.is_empty() {
        name = format!("{name}, {}", set.join(", "));
    }
    let precision = if opts.bf16 {
        if opts.backend == Backend::Gpu {
            return Err(Error::config("--bf16", "a CPU-backend option"));
        }
        let tier = tinynav::encoder::cpu_tier(Precision::Bf16Weights)?;
        name = format!("{name}, encoder cpu {}", tier.name());
        Precision::Bf16Weights
    } else {
        Precision::F32
    };
    let ctx = match opts.backend {
        Backend::Gpu => Some(Arc::new(GpuContext::new()?)),
        Backend::Cpu => None,
    };
    Ok(Box::new(move || {
        let nav = match &ctx {
            Some(ctx) => tinynav::Navigator::new_gpu(
                ctx.clone(),
                enc.clone(),
                hw.clone(),
                nav_cfg.clone(),
                Precision::F32,
            )?,
            None => tinynav::Navigator::new_cpu_with_precision(
                enc.clone(),
                hw.clone(),
                nav_cfg.clone(),
                precision,
            )?,
        };
        let mut p = NavigatorPlanner::new(nav, name.clone());
        if let Some(h) = &hook {
            p = p.with_plan_hook(h());
        }
        Ok(Box::new(p) as Box<dyn Planner + Send>)
    }))
}
