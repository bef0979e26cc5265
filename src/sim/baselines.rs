//! Baseline planners: the oracle (follows the reference path: validates the simulator), the
//! straight line to the goal, A* on the local costmap C_t that tinynav's own geometry stage builds
//! from the rendered depth (the paper's classical row), and the tinynav [`Navigator`] itself.

use glam::Vec2;

use crate::control::{Command, Limits};
use crate::error::Result;
use crate::geometry::occupancy::OCCUPIED;
use crate::geometry::stage::{geometry_cpu, geometry_cpu_marked};
use crate::geometry::{GeometryConfig, GeometryOutput};
use crate::navigator::memory::{ObstacleMemory, mark_remembered_cpu};
use crate::navigator::route::{astar, nearest_free, target_cell};
use crate::navigator::{ContactReport, Navigator, Plan};
use crate::sim::bench::{Observation, Planner, PlannerDetail, PlannerOutput};

/// Follows the reference path from its point nearest to the robot, 6 m ahead.
#[derive(Clone, Debug, Default)]
pub struct Oracle;

impl Planner for Oracle {
    fn name(&self) -> String {
        "oracle".into()
    }

    fn plan(&mut self, obs: &Observation<'_>) -> Result<PlannerOutput> {
        let path = &obs.privileged.reference;
        let here = Vec2::new(obs.pose.x, obs.pose.y);
        let k = path
            .iter()
            .enumerate()
            .min_by(|a, b| (*a.1 - here).length().total_cmp(&(*b.1 - here).length()))
            .map_or(0, |(k, _)| k);
        let mut out = Vec::new();
        let mut len = 0.0;
        let mut prev = here;
        for p in &path[k..] {
            len += (*p - prev).length();
            prev = *p;
            out.push(obs.pose.to_robot(*p));
            if len > 6.0 {
                break;
            }
        }
        Ok(PlannerOutput::Trajectory(out))
    }
}

/// Drives the straight line towards the goal.
#[derive(Clone, Debug, Default)]
pub struct StraightLine;

impl Planner for StraightLine {
    fn name(&self) -> String {
        "straight".into()
    }

    fn plan(&mut self, obs: &Observation<'_>) -> Result<PlannerOutput> {
        Ok(PlannerOutput::Trajectory(vec![obs.goal]))
    }
}

/// A* on the local costmap: 8-connected over the BEV grid, cells within the robot radius of an
/// occupied cell blocked, step cost `length · (1 + w·C_t)`, towards the goal's cell or, when the
/// goal is outside the window, the window cell along its bearing.
#[derive(Clone, Debug)]
pub struct AstarCostmap {
    /// Geometry settings (must match the rendered camera).
    pub geometry: GeometryConfig,
    /// Cells closer than this to an obstacle are blocked (m).
    pub inflate: f32,
    /// Weight of the costmap in the step cost.
    pub cost_weight: f32,
    /// Obstacle memory length in frames (0 = single-frame map, the paper's row); the same
    /// memory as the navigator's [`NavigatorConfig::obstacle_frames`], so the two compare on
    /// the same map.
    ///
    /// [`NavigatorConfig::obstacle_frames`]: crate::NavigatorConfig::obstacle_frames
    pub obstacle_frames: u32,
    memory: ObstacleMemory,
    memory_mask: Vec<u32>,
    frame: u64,
}

impl AstarCostmap {
    /// With the runtime's default geometry and the robot radius.
    pub fn new(geometry: GeometryConfig, robot_radius: f32) -> Self {
        Self {
            geometry,
            inflate: robot_radius,
            cost_weight: 4.0,
            obstacle_frames: 0,
            memory: ObstacleMemory::new(),
            memory_mask: Vec::new(),
            frame: 0,
        }
    }

    /// With an obstacle memory of `frames` frames (see [`AstarCostmap::obstacle_frames`]).
    pub fn with_obstacle_memory(mut self, frames: u32) -> Self {
        self.obstacle_frames = frames;
        self
    }

    /// A* towards the robot-frame `goal` on a geometry stage's output (its costmap, EDT and
    /// occupancy), for callers that already ran the stage.
    pub fn plan_on(&self, geo: &GeometryOutput, goal: Vec2) -> PlannerOutput {
        let grid = self.geometry.grid;
        let (rows, cols) = (grid.rows as usize, grid.cols as usize);
        let blocked: Vec<bool> = geo
            .dist
            .iter()
            .zip(&geo.occupancy)
            .map(|(d, s)| *s == OCCUPIED || *d < self.inflate)
            .collect();
        let factor: Vec<f32> = geo
            .cost
            .iter()
            .map(|c| 1.0 + self.cost_weight * c)
            .collect();
        // Start: the cell just ahead of the robot on the window's near edge.
        let start = (rows - 1) * cols + cols / 2;
        let (tr, tc) = target_cell(&grid, goal);
        let Some(goal) = nearest_free(&blocked, cols, tr * cols + tc) else {
            return PlannerOutput::Rotate;
        };
        let mut blocked = blocked;
        blocked[start] = false;
        match astar(rows, cols, &blocked, &factor, start, goal) {
            Some(cells) => {
                let pts = cells
                    .iter()
                    .skip(1)
                    .map(|&i| grid.cell_centre((i / cols) as u32, (i % cols) as u32))
                    .collect::<Vec<_>>();
                if pts.is_empty() {
                    PlannerOutput::Rotate
                } else {
                    PlannerOutput::Trajectory(pts)
                }
            }
            None => PlannerOutput::Rotate,
        }
    }
}

impl Planner for AstarCostmap {
    fn name(&self) -> String {
        match self.obstacle_frames {
            0 => "astar-costmap".into(),
            n => format!("astar-costmap (obstacle memory {n} frames)"),
        }
    }

    fn needs_depth(&self) -> bool {
        true
    }

    fn reset(&mut self) {
        self.memory.clear();
        self.frame = 0;
    }

    fn plan(&mut self, obs: &Observation<'_>) -> Result<PlannerOutput> {
        if self.obstacle_frames == 0 {
            let geo = geometry_cpu(&self.geometry, obs.depth)?;
            return Ok(self.plan_on(&geo, obs.goal));
        }
        let grid = self.geometry.grid;
        let (frame, frames) = (self.frame, self.obstacle_frames);
        self.memory
            .mask(&grid, obs.pose, frame, frames, &mut self.memory_mask);
        let mut seen = Vec::new();
        let geo = geometry_cpu_marked(&self.geometry, obs.depth, |occ| {
            seen = mark_remembered_cpu(occ, &self.memory_mask);
        })?;
        self.memory.commit(&grid, obs.pose, frame, frames, &seen);
        self.frame += 1;
        Ok(self.plan_on(&geo, obs.goal))
    }
}

/// Dynamic window approach on the local costmap: roll out constant (v, ω) commands from the
/// current velocity's reachable window for `horizon` seconds, drop rollouts that come within the
/// robot radius of an occupied cell (or leave the observed window by more than a cell), score
/// the rest by progress towards the goal (and closeness of the rollout's end to it), clearance and
/// speed, and hand the best rollout to the tracker.
#[derive(Clone, Debug)]
pub struct Dwa {
    /// Geometry settings (must match the rendered camera).
    pub geometry: GeometryConfig,
    /// Robot radius (m).
    pub radius: f32,
    /// Speed and turn-rate limits.
    pub v_max: f32,
    /// See `v_max`.
    pub w_max: f32,
    /// Rollout horizon (s).
    pub horizon: f32,
    /// Weights: goal progress, clearance, speed.
    pub weights: [f32; 3],
}

impl Dwa {
    /// With the runtime's default geometry and the robot's limits.
    pub fn new(geometry: GeometryConfig, radius: f32, v_max: f32, w_max: f32) -> Self {
        Self {
            geometry,
            radius,
            v_max,
            w_max,
            horizon: 3.0,
            weights: [1.0, 0.6, 0.3],
        }
    }
}

impl Planner for Dwa {
    fn name(&self) -> String {
        "dwa-costmap".into()
    }

    fn needs_depth(&self) -> bool {
        true
    }

    fn plan(&mut self, obs: &Observation<'_>) -> Result<PlannerOutput> {
        let geo = geometry_cpu(&self.geometry, obs.depth)?;
        let grid = self.geometry.grid;
        let cols = grid.cols as usize;
        let lookup = |p: Vec2| -> Option<usize> {
            let r = ((grid.x_max() - p.x) / grid.resolution).floor();
            let c = ((grid.y_max() - p.y) / grid.resolution).floor();
            (r >= 0.0 && c >= 0.0 && r < grid.rows as f32 && c < grid.cols as f32)
                .then(|| r as usize * cols + c as usize)
        };
        let goal_dir = obs.goal.normalize_or_zero();
        let dt = 0.1;
        let steps = (self.horizon / dt) as usize;
        let mut best: Option<(f32, Vec<Vec2>)> = None;
        for iv in 0..=5 {
            let v = self.v_max * iv as f32 / 5.0;
            for iw in -6..=6 {
                let w = self.w_max * iw as f32 / 6.0;
                let (mut p, mut yaw) = (Vec2::ZERO, 0.0f32);
                let mut pts = Vec::with_capacity(steps);
                let mut clear = f32::INFINITY;
                let mut ok = true;
                for _ in 0..steps {
                    yaw += w * dt;
                    p += Vec2::new(yaw.cos(), yaw.sin()) * (v * dt);
                    // Outside the BEV window nothing is known: those points are not checked.
                    if let Some(i) = lookup(p) {
                        let d = geo.dist[i];
                        if geo.occupancy[i] == OCCUPIED || d < self.radius {
                            ok = false;
                            break;
                        }
                        clear = clear.min(d);
                    }
                    pts.push(p);
                }
                if !ok || v == 0.0 {
                    continue;
                }
                let end = *pts.last().unwrap_or(&Vec2::ZERO);
                let progress = end.dot(goal_dir) / (self.v_max * self.horizon);
                let miss = (end - obs.goal).length() / obs.goal.length().max(1e-3);
                let score = self.weights[0] * (progress - 0.5 * miss)
                    + self.weights[1] * clear.min(1.0)
                    + self.weights[2] * v / self.v_max;
                if best.as_ref().is_none_or(|(b, _)| score > *b) {
                    best = Some((score, pts));
                }
            }
        }
        Ok(match best {
            Some((_, pts)) => PlannerOutput::Trajectory(pts),
            None => PlannerOutput::Rotate,
        })
    }
}

/// The tinynav navigator as a benchmark planner (RGB + depth, odometry and contacts).
pub struct NavigatorPlanner {
    nav: Navigator,
    name: String,
    last: Option<Plan>,
    on_plan: Option<PlanHook>,
}

/// Called with every plan a [`NavigatorPlanner`] makes (to record a run, say): the observation,
/// the plan and the navigator's configuration. An error ends the episode with it.
pub type PlanHook = Box<
    dyn FnMut(&Observation<'_>, &Plan, &crate::navigator::NavigatorConfig) -> Result<()> + Send,
>;

impl NavigatorPlanner {
    /// Wraps a navigator.
    pub fn new(nav: Navigator, name: impl Into<String>) -> Self {
        Self {
            nav,
            name: name.into(),
            last: None,
            on_plan: None,
        }
    }

    /// Calls `hook` with every plan (see [`PlanHook`]).
    pub fn with_plan_hook(mut self, hook: PlanHook) -> Self {
        self.on_plan = Some(hook);
        self
    }

    /// The navigator.
    pub fn navigator(&self) -> &Navigator {
        &self.nav
    }

    /// The last plan (`None` before the first, or when the goal was reached).
    pub fn last_plan(&self) -> Option<&Plan> {
        self.last.as_ref()
    }
}

impl Planner for NavigatorPlanner {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn needs_rgb(&self) -> bool {
        true
    }

    fn needs_depth(&self) -> bool {
        true
    }

    fn reset(&mut self) {
        self.nav.reset();
        self.last = None;
    }

    fn detail(&self) -> Option<PlannerDetail> {
        self.last.as_ref().map(|p| PlannerDetail {
            rejected: p.scores.iter().map(|s| !s.is_finite()).collect(),
            candidates: p
                .detail
                .as_ref()
                .map(|d| d.candidates.clone())
                .unwrap_or_default(),
            local_goal: Some(p.local_goal),
            routed: p.recovery == crate::navigator::Recovery::Route,
            best: p.best,
        })
    }

    fn plan(&mut self, obs: &Observation<'_>) -> Result<PlannerOutput> {
        self.last = None;
        if obs.goal.length() < 1e-3 {
            return Ok(PlannerOutput::Stop);
        }
        let p = self.nav.plan_with_odometry(
            obs.rgb,
            obs.depth,
            obs.goal,
            obs.velocity,
            Some(obs.pose),
            match (obs.collision, obs.contact_direction) {
                (true, Some(d)) => ContactReport::Towards(d),
                (c, _) => c.into(),
            },
        )?;
        // The library's plan → command mapping, as a robot app gets it.
        let out = match Command::of(&p, &Limits::default()) {
            Command::Follow(t) => PlannerOutput::Trajectory(t),
            Command::Turn(rate) => PlannerOutput::Turn(rate.signum()),
            Command::BackUp(speed) => PlannerOutput::Reverse(speed),
            Command::Stop(_) => PlannerOutput::Stop,
        };
        if let Some(hook) = &mut self.on_plan {
            hook(obs, &p, self.nav.config())?;
        }
        self.last = Some(p);
        Ok(out)
    }
}

/// Classical frontier exploration (Yamauchi) on the same costmap, the baseline of the
/// exploration table: it keeps a world map (odometry frame, 0.1 m) of what the geometry stage
/// saw free or occupied, aims at the nearest frontier cell (seen free, next to never-seen) at
/// least `min_distance` away and `clearance` from any seen obstacle, and drives there with
/// [`AstarCostmap`] on the current frame's costmap.
pub struct FrontierExplorer {
    astar: AstarCostmap,
    res: f32,
    /// Never aim closer than this (m).
    pub min_distance: f32,
    /// Frontier cells this close to a seen obstacle are skipped (m).
    pub clearance: f32,
    /// World cells seen: `true` occupied, `false` free.
    map: std::collections::HashMap<(i32, i32), bool>,
    last: Option<PlannerDetail>,
}

impl FrontierExplorer {
    /// With the runtime's geometry and the robot radius.
    pub fn new(geometry: GeometryConfig, robot_radius: f32) -> Self {
        Self {
            astar: AstarCostmap::new(geometry, robot_radius),
            res: 0.1,
            min_distance: 1.0,
            clearance: robot_radius + 0.1,
            map: Default::default(),
            last: None,
        }
    }

    fn key(&self, p: Vec2) -> (i32, i32) {
        (
            (p.x / self.res).floor() as i32,
            (p.y / self.res).floor() as i32,
        )
    }
}

impl Planner for FrontierExplorer {
    fn name(&self) -> String {
        "frontier".into()
    }

    fn needs_depth(&self) -> bool {
        true
    }

    fn reset(&mut self) {
        self.map.clear();
        self.last = None;
    }

    fn detail(&self) -> Option<PlannerDetail> {
        self.last.clone()
    }

    fn plan(&mut self, obs: &Observation<'_>) -> Result<PlannerOutput> {
        self.last = None;
        let geo = geometry_cpu(&self.astar.geometry, obs.depth)?;
        let g = self.astar.geometry.grid;
        for (i, &s) in geo.occupancy.iter().enumerate() {
            if s == OCCUPIED || s == crate::geometry::occupancy::FREE {
                let w = obs
                    .pose
                    .to_odom(g.cell_centre(i as u32 / g.cols, i as u32 % g.cols));
                let k = self.key(w);
                let occ = self.map.get(&k).copied().unwrap_or(false) || s == OCCUPIED;
                self.map.insert(k, occ);
            }
        }
        let here = Vec2::new(obs.pose.x, obs.pose.y);
        let reach = (self.clearance / self.res).ceil() as i32;
        let mut best: Option<(f32, Vec2)> = None;
        for (&(x, y), &occ) in &self.map {
            if occ {
                continue;
            }
            let frontier = [(1, 0), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(dx, dy)| !self.map.contains_key(&(x + dx, y + dy)));
            if !frontier {
                continue;
            }
            let c = Vec2::new((x as f32 + 0.5) * self.res, (y as f32 + 0.5) * self.res);
            let d = (c - here).length();
            if d < self.min_distance || best.is_some_and(|(bd, _)| d >= bd) {
                continue;
            }
            let near_obstacle = (-reach..=reach).any(|dx| {
                (-reach..=reach).any(|dy| self.map.get(&(x + dx, y + dy)) == Some(&true))
            });
            if !near_obstacle {
                best = Some((d, c));
            }
        }
        let Some((_, target)) = best else {
            return Ok(PlannerOutput::Turn(1.0));
        };
        let local = obs.pose.to_robot(target);
        let out = self.astar.plan_on(&geo, local);
        self.last = Some(PlannerDetail {
            candidates: Vec::new(),
            rejected: Vec::new(),
            local_goal: Some(local),
            routed: false,
            best: None,
        });
        Ok(match out {
            PlannerOutput::Rotate => PlannerOutput::Turn(local.y.signum()),
            o => o,
        })
    }
}
