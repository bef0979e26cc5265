//! No-goal exploration (the paper's exploration table): respawn at a free pose, drive until the
//! first contact, a stuck robot or the time limit, and measure the floor the robot has seen.
//!
//! **Explored area** is measured by the runner, the same way for every planner: at each
//! replanning step the runtime's geometry stage runs on the rendered depth, and every
//! observed-free BEV cell whose centre is floor marks its cell of a world grid (0.1 m); the area
//! is the marked cells' total. Planners get no goal: [`Observation::goal`] is a point
//! [`ExploreConfig::hint`] metres straight ahead (heads trained without the goal ignore it; it
//! keeps the planners' fallbacks defined), and no privileged information.

use std::time::Instant;

use glam::Vec2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::geometry::GeometryConfig;
use crate::geometry::occupancy::FREE;
use crate::geometry::stage::geometry_cpu;
use crate::navigator::Pose2;
use crate::sim::bench::{
    Episode, Observation, PlanRecord, PlannerFactory, PlannerOutput, Privileged, RunConfig, Suite,
};
use crate::sim::render::{self, Renderer};
use crate::sim::robot;
use crate::sim::scene::{Family, Scene};

/// Exploration settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExploreConfig {
    /// Time limit per respawn (s of simulated time).
    pub time_limit: f32,
    /// World-grid resolution of the explored-area count (m).
    pub map_res: f32,
    /// Distance of the straight-ahead pseudo-goal handed to planners (m).
    pub hint: f32,
}

impl Default for ExploreConfig {
    fn default() -> Self {
        Self {
            time_limit: 60.0,
            map_res: 0.1,
            hint: 5.0,
        }
    }
}

/// How a respawn ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ExploreEnd {
    /// The first contact with an obstacle.
    Contact,
    /// Moved less than the stuck distance over the stuck window.
    Stuck,
    /// Reached the time limit.
    TimeLimit,
}

/// One respawn.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExploreResult {
    /// The respawn (its goal is unused).
    pub episode: Episode,
    /// How it ended.
    pub end: ExploreEnd,
    /// Floor area seen free (m²).
    pub area_m2: f32,
    /// Simulated time of the first contact (s), if any.
    pub time_to_contact: Option<f32>,
    /// Simulated duration (s).
    pub time: f32,
    /// Path length driven (m).
    pub path_length: f32,
    /// Planner calls.
    pub planner_calls: u32,
    /// Planner wall time per call (ms, mean).
    pub planner_ms: f64,
    /// Robot positions every control step (world).
    #[serde(skip)]
    pub robot_path: Vec<Vec2>,
    /// Every replanning step, when [`RunConfig::record_plans`] is set.
    #[serde(skip)]
    pub plans: Vec<PlanRecord>,
}

/// Runs one respawn of `ep` (its start pose) with `planner`.
pub fn run_explore(
    scene: &Scene,
    ep: &Episode,
    planner: &mut dyn crate::sim::Planner,
    renderer: &Renderer,
    cfg: &RunConfig,
    ex: &ExploreConfig,
) -> Result<ExploreResult> {
    planner.reset();
    let spec = &cfg.robot;
    let geometry = GeometryConfig {
        camera: cfg.camera,
        ..Default::default()
    };
    let privileged = Privileged {
        reference: Vec::new(),
    };
    let origin = scene.min - Vec2::splat(1.0);
    let ext = scene.max - scene.min + Vec2::splat(2.0);
    let (mw, mh) = (
        (ext.x / ex.map_res).ceil() as usize,
        (ext.y / ex.map_res).ceil() as usize,
    );
    let mut seen = vec![false; mw * mh];
    let mut pose: Pose2 = ep.start.into();
    let (mut t, mut next_plan, mut length) = (0.0f32, 0.0f32, 0.0f32);
    let mut mode = PlannerOutput::Stop;
    let mut world_path: Vec<Vec2> = Vec::new();
    let mut vel = [0.0f32; 2];
    let mut robot_path = vec![Vec2::new(pose.x, pose.y)];
    let mut history: Vec<(f32, Vec2)> = vec![(0.0, Vec2::new(pose.x, pose.y))];
    let (mut calls, mut plan_ms) = (0u32, 0.0f64);
    let mut plans = Vec::new();
    let period = 1.0 / cfg.replan_hz;
    let mut frame_no = 0u64;
    let (end, time_to_contact) = loop {
        if t >= ex.time_limit {
            break (ExploreEnd::TimeLimit, None);
        }
        let here = Vec2::new(pose.x, pose.y);
        if t + 1e-4 >= next_plan {
            next_plan += period;
            let mut frame = if planner.needs_rgb() {
                renderer.render(scene, pose)
            } else {
                render::Frame {
                    rgb: Vec::new(),
                    depth: renderer.render_depth(scene, pose),
                }
            };
            let seed = ep.scene_seed ^ ((ep.index as u64) << 32) ^ frame_no;
            render::corrupt(&mut frame, &cfg.noise, seed);
            frame_no += 1;
            // The runner's own measurement of what is seen free (the same for every planner).
            let geo = geometry_cpu(&geometry, &frame.depth)?;
            let g = geometry.grid;
            for (i, _) in geo
                .occupancy
                .iter()
                .enumerate()
                .filter(|(_, s)| **s == FREE)
            {
                let c = g.cell_centre(i as u32 / g.cols, i as u32 % g.cols);
                let w = pose.to_odom(c);
                let q = ((w - origin) / ex.map_res).floor();
                if q.x >= 0.0
                    && q.y >= 0.0
                    && (q.x as usize) < mw
                    && (q.y as usize) < mh
                    && scene.clearance(w) > 0.0
                {
                    seen[q.y as usize * mw + q.x as usize] = true;
                }
            }
            let obs = Observation {
                rgb: &frame.rgb,
                depth: &frame.depth,
                goal: Vec2::new(ex.hint, 0.0),
                velocity: vel,
                pose,
                collision: false,
                contact_direction: None,
                time: t,
                privileged: &privileged,
            };
            let t0 = Instant::now();
            mode = planner.plan(&obs)?;
            plan_ms += t0.elapsed().as_secs_f64() * 1e3;
            calls += 1;
            if cfg.record_plans {
                plans.push(PlanRecord::new(t, pose, &mode, planner.detail()));
            }
            if let PlannerOutput::Trajectory(tr) = &mode {
                world_path = std::iter::once(here)
                    .chain(tr.iter().map(|p| pose.to_odom(*p)))
                    .collect();
            }
        }
        let (v, w) = match &mode {
            PlannerOutput::Trajectory(_) => cfg.tracker.command(spec, pose, &world_path),
            PlannerOutput::Rotate => (0.0, spec.w_max),
            PlannerOutput::Turn(side) => (0.0, spec.w_max * side.signum()),
            PlannerOutput::Stop => (0.0, 0.0),
        };
        let (np, out) = robot::step(scene, spec, pose, v, w);
        pose = np;
        vel = [v, w];
        t += spec.dt;
        length += out.travelled;
        let p = Vec2::new(pose.x, pose.y);
        robot_path.push(p);
        history.push((t, p));
        if out.contact {
            break (ExploreEnd::Contact, Some(t));
        }
        if t >= cfg.stuck_window.max(cfg.stuck_grace) {
            let k = history.partition_point(|(ht, _)| *ht < t - cfg.stuck_window - 1e-4);
            let old = history[k.saturating_sub(1).min(history.len() - 1)].1;
            if (p - old).length() < cfg.stuck_dist {
                break (ExploreEnd::Stuck, None);
            }
        }
    };
    let cells = seen.iter().filter(|s| **s).count();
    Ok(ExploreResult {
        episode: ep.clone(),
        end,
        area_m2: cells as f32 * ex.map_res * ex.map_res,
        time_to_contact,
        time: t,
        path_length: length,
        planner_calls: calls,
        planner_ms: if calls > 0 {
            plan_ms / calls as f64
        } else {
            0.0
        },
        robot_path,
        plans,
    })
}

/// Aggregates of a set of respawns.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ExploreMetrics {
    /// Respawns.
    pub respawns: usize,
    /// Explored area, mean and median (m²).
    pub area_mean: f32,
    /// See `area_mean`.
    pub area_median: f32,
    /// Time to the first contact, mean and median (s) over all respawns, a respawn without
    /// contact counting as its full duration (a lower bound, as in a survival time).
    pub ttc_mean: f32,
    /// See `ttc_mean`.
    pub ttc_median: f32,
    /// Respawns that ended in a contact (%).
    pub contact: f32,
    /// Respawns that ended stuck (%).
    pub stuck: f32,
    /// Mean path length (m).
    pub path_length: f32,
    /// Mean planner time per call (ms).
    pub planner_ms: f64,
}

fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f32::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

impl ExploreMetrics {
    /// Aggregates `results`.
    pub fn of<'a>(results: impl IntoIterator<Item = &'a ExploreResult>) -> Self {
        let r: Vec<&ExploreResult> = results.into_iter().collect();
        let n = r.len();
        if n == 0 {
            return Self::default();
        }
        let nf = n as f32;
        let area: Vec<f32> = r.iter().map(|e| e.area_m2).collect();
        let ttc: Vec<f32> = r
            .iter()
            .map(|e| e.time_to_contact.unwrap_or(e.time))
            .collect();
        let calls: u32 = r.iter().map(|e| e.planner_calls).sum();
        let ms: f64 = r
            .iter()
            .map(|e| e.planner_ms * e.planner_calls as f64)
            .sum();
        Self {
            respawns: n,
            area_mean: area.iter().sum::<f32>() / nf,
            area_median: median(area),
            ttc_mean: ttc.iter().sum::<f32>() / nf,
            ttc_median: median(ttc),
            contact: 100.0 * r.iter().filter(|e| e.end == ExploreEnd::Contact).count() as f32 / nf,
            stuck: 100.0 * r.iter().filter(|e| e.end == ExploreEnd::Stuck).count() as f32 / nf,
            path_length: r.iter().map(|e| e.path_length).sum::<f32>() / nf,
            planner_ms: if calls > 0 { ms / calls as f64 } else { 0.0 },
        }
    }
}

/// An exploration run's results for one planner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExploreReport {
    /// Suite name.
    pub suite: String,
    /// Planner name.
    pub planner: String,
    /// Exploration settings.
    pub explore: ExploreConfig,
    /// Per family, in table order.
    pub families: Vec<(Family, ExploreMetrics)>,
    /// All respawns.
    pub overall: ExploreMetrics,
    /// Wall time (s).
    pub wall_s: f64,
    /// Every respawn.
    pub respawns: Vec<ExploreResult>,
}

impl ExploreReport {
    /// The table as Markdown.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "Exploration on `{}`, planner `{}` ({} respawns, {:.0} s limit, {:.0} s wall)\n\n",
            self.suite, self.planner, self.overall.respawns, self.explore.time_limit, self.wall_s
        );
        s += "| family | respawns | area m² (mean) | area m² (median) | time to contact s (mean) | (median) | ended by contact % | stuck % | path m | planner ms/call |\n";
        s += "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
        let row = |name: &str, m: &ExploreMetrics| {
            format!(
                "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} |\n",
                m.respawns,
                m.area_mean,
                m.area_median,
                m.ttc_mean,
                m.ttc_median,
                m.contact,
                m.stuck,
                m.path_length,
                m.planner_ms
            )
        };
        for (f, m) in &self.families {
            s += &row(f.name(), m);
        }
        s += &row("**overall**", &self.overall);
        s
    }
}

/// Runs every respawn of `suite` (its episodes' start poses) with planners from `make`.
pub fn run_explore_suite(
    suite: &Suite,
    cfg: &RunConfig,
    ex: &ExploreConfig,
    make: &PlannerFactory,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ExploreReport> {
    cfg.validate()?;
    if !(ex.time_limit.is_finite() && ex.time_limit > 0.0 && ex.map_res > 0.0 && ex.hint > 0.0) {
        return Err(crate::error::Error::config(
            "explore config",
            "time limit, map resolution and hint must be > 0",
        ));
    }
    let t0 = Instant::now();
    let scenes = suite.episodes(&cfg.robot)?;
    let renderer = Renderer::new(cfg.camera);
    let jobs: Vec<(usize, &Episode)> = scenes
        .iter()
        .enumerate()
        .flat_map(|(k, (_, eps))| eps.iter().map(move |e| (k, e)))
        .collect();
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let name = make()?.name();
    let results: Vec<ExploreResult> = jobs
        .par_iter()
        .map_init(make, |p, (k, ep)| {
            let p = p
                .as_mut()
                .map_err(|e| crate::error::Error::config("planner", e.to_string()))?;
            let r = run_explore(&scenes[*k].0, ep, p.as_mut(), &renderer, cfg, ex);
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                total,
            );
            r
        })
        .collect::<Result<_>>()?;
    let families = Family::ALL
        .iter()
        .filter(|f| results.iter().any(|r| r.episode.family == **f))
        .map(|f| {
            (
                *f,
                ExploreMetrics::of(results.iter().filter(|r| r.episode.family == *f)),
            )
        })
        .collect();
    Ok(ExploreReport {
        suite: suite.name.clone(),
        planner: name,
        explore: ex.clone(),
        families,
        overall: ExploreMetrics::of(&results),
        wall_s: t0.elapsed().as_secs_f64(),
        respawns: results,
    })
}
