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
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::geometry::GeometryConfig;
use crate::geometry::occupancy::FREE;
use crate::geometry::stage::geometry_cpu;
use crate::sim::bench::{
    Drive, Episode, Observation, PlanRecord, PlannerFactory, Privileged, RunConfig, Suite,
    mean_per_call, run_jobs,
};
use crate::sim::render::Renderer;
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
    let mut d = Drive::new(ep.start.into());
    let (end, time_to_contact) = loop {
        if d.t >= ex.time_limit {
            break (ExploreEnd::TimeLimit, None);
        }
        if d.plan_due(cfg) {
            let frame = d.observe(planner, renderer, scene, ep, cfg, true);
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
                let w = d.pose.to_odom(c);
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
                velocity: d.vel,
                pose: d.pose,
                collision: false,
                contact_direction: None,
                time: d.t,
                privileged: &privileged,
            };
            d.plan(planner, &obs, cfg)?;
        }
        // No goal to turn towards: "rotate" turns left.
        if d.step(scene, cfg, 1.0).contact {
            break (ExploreEnd::Contact, Some(d.t));
        }
        if d.stuck(cfg) {
            break (ExploreEnd::Stuck, None);
        }
    };
    let cells = seen.iter().filter(|s| **s).count();
    Ok(ExploreResult {
        episode: ep.clone(),
        end,
        area_m2: cells as f32 * ex.map_res * ex.map_res,
        time_to_contact,
        time: d.t,
        path_length: d.length,
        planner_calls: d.calls,
        planner_ms: d.planner_ms(),
        robot_path: d.robot_path,
        plans: d.plans,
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
        Self {
            respawns: n,
            area_mean: area.iter().sum::<f32>() / nf,
            area_median: median(area),
            ttc_mean: ttc.iter().sum::<f32>() / nf,
            ttc_median: median(ttc),
            contact: 100.0 * r.iter().filter(|e| e.end == ExploreEnd::Contact).count() as f32 / nf,
            stuck: 100.0 * r.iter().filter(|e| e.end == ExploreEnd::Stuck).count() as f32 / nf,
            path_length: r.iter().map(|e| e.path_length).sum::<f32>() / nf,
            planner_ms: mean_per_call(r.iter().map(|e| (e.planner_calls, e.planner_ms))),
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
    if !(ex.time_limit.is_finite() && ex.time_limit > 0.0 && ex.map_res > 0.0 && ex.hint > 0.0) {
        return Err(crate::error::Error::config(
            "explore config",
            "time limit, map resolution and hint must be > 0",
        ));
    }
    let t0 = Instant::now();
    let (name, results) = run_jobs(suite, cfg, make, true, progress, &|scene, ep, p, r| {
        run_explore(scene, ep, p, r, cfg, ex)
    })?;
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
