//! Training-frame export: single-frame states from perturbed rollouts of the oracle tracker in
//! the training scenes (start offset and turned — a fraction at a uniform yaw, as the benchmark
//! starts — then 0–`rollout_steps` tracker steps with random kicks), each with the goal, the
//! executed velocity, the 0–6 m ground-truth path from the robot, the egress label (walking the
//! path forward, [`egress_label`]) with its patch target and the runtime's `g_t`, the runtime's
//! occupancy and costmap, optionally RGB and depth, and the frozen encoder's patch tokens (f16,
//! the feature cache). Sharded safetensors + a JSON manifest.
//!
//! Frame `f` is a pure function of (seed, f): it uses training scene `f / FRAMES_PER_SCENE`
//! (families in turn), one of the scene's `EPISODES_PER_SCENE` reference routes, and a point
//! along it — so shards can be made in parallel or resumed.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use glam::{Vec2, Vec3};
use rayon::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;

use crate::encoder::InputSize;
use crate::encoder::cpu::CpuEncoder;
use crate::error::{Error, Result};
use crate::geometry::GeometryConfig;
use crate::geometry::stage::geometry_cpu;
use crate::navigator::Pose2;
use crate::navigator::local_goal::{self, LocalGoal};
use crate::sim::bench::INFLATE_MARGIN;
use crate::sim::bench::{Episode, MAP_RES};
use crate::sim::gridplan::{PlanCost, TrueMap, dijkstra, resample};
use crate::sim::render::{self, Renderer, SensorNoise};
use crate::sim::robot::RobotSpec;
use crate::sim::robot::{self, PurePursuit};
use crate::sim::scene::{Family, Scene};
use crate::sim::shard::{PartSet, Shard};
use crate::sim::{Rng, render::wrap};

mod export;
pub use export::*;

/// Consecutive frames drawn from one training scene.
pub const FRAMES_PER_SCENE: usize = 64;
/// Reference routes sampled per training scene.
pub const EPISODES_PER_SCENE: u32 = 8;
/// Format tag of the manifest (3: `true_clearance` per frame, `encoder_precision`).
pub const FORMAT: &str = "tinynav-dataset/3";
/// Points of the stored 0–6 m path (every 0.1 m).
pub const PATH_POINTS: usize = 61;

/// Dataset settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DatasetConfig {
    /// Frames in all.
    pub frames: usize,
    /// Frames per shard file.
    pub shard_size: usize,
    /// Seed of the start states, rollouts, kicks and route choice.
    pub seed: u64,
    /// Lateral offset σ of a rollout's start from the route (m).
    pub lateral_sigma: f32,
    /// Heading σ of a rollout's start about the route tangent (rad)...
    pub heading_sigma: f32,
    /// ... except for this fraction of rollouts, which start at a uniform yaw (the benchmark's
    /// episode starts).
    pub uniform_yaw_fraction: f32,
    /// Control steps of a rollout before the frame is taken: uniform in `0..=rollout_steps`.
    pub rollout_steps: u32,
    /// Per-step probability of a kick (a random command replaces the tracker's).
    pub kick_prob: f32,
    /// Length of the stored reference path (m).
    pub path_length: f32,
    /// Egress targets farther than this from the robot are not used (m).
    pub egress_cap: f32,
    /// Sensor corruption of the stored images.
    pub noise: SensorNoise,
    /// Store RGB and depth in the shards (1.1 MB per frame; training needs neither once the
    /// feature cache exists).
    pub store_images: bool,
    /// Camera, grid and occupancy settings (the runtime's).
    #[serde(skip)]
    pub geometry: GeometryConfig,
    /// Encoder patch grid (rows, cols) the egress cell is expressed in.
    pub patch_grid: (usize, usize),
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            frames: 1000,
            shard_size: 256,
            seed: 0,
            lateral_sigma: 0.15,
            heading_sigma: 0.3,
            uniform_yaw_fraction: 0.3,
            rollout_steps: 30,
            kick_prob: 0.08,
            path_length: 6.0,
            egress_cap: 6.0,
            noise: SensorNoise::default(),
            store_images: true,
            geometry: GeometryConfig::default(),
            patch_grid: (9, 16),
        }
    }
}

/// How a frame's egress target was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum EgressKind {
    /// The last visible point walking the path forward from the robot, before it leaves the BEV
    /// window, passes behind an obstacle, leaves the image or reaches the cap.
    Walk = 0,
    /// No point of the path is visible (it turns sideways or behind the robot, or is hidden
    /// right after the blind zone in front of the robot): the bottom-row patch in the path's
    /// direction (its edge column when that is outside the view), so the head learns to turn the
    /// robot towards the route.
    Turn = 1,
}

/// One exported frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Family and training-scene seed.
    pub family: Family,
    /// Scene seed.
    pub scene_seed: u64,
    /// World pose of the robot.
    pub pose: Pose2,
    /// RGB `H × W × 3`.
    pub rgb: Vec<u8>,
    /// Depth (mm, 0 = invalid) `H × W`.
    pub depth_mm: Vec<u16>,
    /// Goal in the robot frame.
    pub goal: Vec2,
    /// (v, ω): the command the robot executed last in its rollout ((0, 0) at a rollout's start).
    pub velocity: [f32; 2],
    /// Ground-truth path from the robot's position (its first point) towards the goal, robot
    /// frame, every 0.1 m, `PATH_POINTS` points (padded with the last).
    pub path: Vec<Vec2>,
    /// Valid points of `path`.
    pub path_valid: u32,
    /// Egress label: its pixel (u, v), how it was found, the patch target (bilinear splat of the
    /// pixel over the patch centres, `gh × gw`), and its arg-max cell (row, col).
    pub egress_pixel: Vec2,
    /// See [`EgressKind`].
    pub egress_kind: EgressKind,
    /// See `egress_pixel`.
    pub egress_target: Vec<f32>,
    /// See `egress_pixel`.
    pub egress_cell: (usize, usize),
    /// The local goal `g_t` the runtime derives from `egress_target` (the same function and
    /// depth clamp as at inference): what the navigation predictor and generator train on.
    pub local_goal: Vec2,
    /// The same before the depth clamp (ray ∩ ground only), to score predictions without depth.
    pub local_goal_ray: Vec2,
    /// Occupancy (0 unknown, 1 free, 2 occupied) from the runtime's geometry stage.
    pub occupancy: Vec<u8>,
    /// The runtime's costmap C_t (row 0 = far, column 0 = left).
    pub costmap: Vec<f32>,
    /// The true map's clearance (m, distance to the nearest obstacle, ≤ 0 inside one) at each BEV
    /// cell centre, same layout: what the route labels are planned on (training side), so routes
    /// to any local goal can be replanned there without the scene.
    pub true_clearance: Vec<f32>,
    /// Encoder input pixels (for the feature cache; not stored).
    pub rgb_for_cache: Vec<u8>,
}

struct SceneData {
    scene: Scene,
    map: TrueMap,
    episodes: Vec<Episode>,
    /// Per episode: predecessors of the reference-cost Dijkstra from its goal, so the route from
    /// any free cell to the goal is a walk along them.
    to_goal: Vec<Vec<usize>>,
}

fn scene_of(k: usize) -> (Family, u64) {
    let f = Family::ALL[k % 4];
    (f, f.train_seed((k / 4) as u32))
}

fn build_scene(k: usize, spec: &RobotSpec) -> SceneData {
    let (family, seed) = scene_of(k);
    let scene = Scene::generate(family, seed);
    let map = TrueMap::new(&scene, MAP_RES);
    let episodes: Vec<Episode> = (0..EPISODES_PER_SCENE)
        .filter_map(|i| Episode::sample(&scene, &map, i, family.goal_range(), spec))
        .collect();
    let cost = PlanCost::reference(spec.radius + INFLATE_MARGIN);
    let to_goal = episodes
        .iter()
        .map(|ep| match map.cell(ep.goal) {
            Some(g) => dijkstra(&map, &cost, g).1,
            None => vec![usize::MAX; map.w * map.h],
        })
        .collect();
    SceneData {
        scene,
        map,
        episodes,
        to_goal,
    }
}

/// The reference route from `p` to the goal along the goal-rooted predecessors, world frame,
/// `p` first; `None` when `p`'s cell is blocked or cut off.
fn route_from(sd: &SceneData, ep: usize, p: Vec2) -> Option<Vec<Vec2>> {
    let prev = &sd.to_goal[ep];
    let goal = sd.episodes[ep].goal;
    let g = sd.map.cell(goal)?;
    let mut c = sd.map.cell(p)?;
    let mut out = vec![p];
    let mut guard = 0;
    while c != g {
        c = prev[c];
        if c == usize::MAX || guard > sd.map.w * sd.map.h {
            return None;
        }
        out.push(sd.map.centre(c));
        guard += 1;
    }
    out.push(goal);
    Some(out)
}

/// Moving average over 5 points (keeps the first and last): grid routes turn in 45° steps.
fn smooth(p: &[Vec2]) -> Vec<Vec2> {
    let n = p.len();
    (0..n)
        .map(|i| {
            if i == 0 || i + 1 == n {
                return p[i];
            }
            let h = 2.min(i).min(n - 1 - i);
            let s: Vec2 = p[i - h..=i + h].iter().copied().sum();
            s / (2 * h + 1) as f32
        })
        .collect()
}

/// The oracle tracker's path from the robot: the reference from its nearest point, 6 m ahead.
fn oracle_path(reference: &[Vec2], here: Vec2) -> Vec<Vec2> {
    let k = reference
        .iter()
        .enumerate()
        .min_by(|a, b| (*a.1 - here).length().total_cmp(&(*b.1 - here).length()))
        .map_or(0, |(k, _)| k);
    let mut out = vec![here];
    let mut len = 0.0;
    for w in reference[k..].windows(2) {
        len += (w[1] - w[0]).length();
        out.push(w[1]);
        if len > 6.0 {
            break;
        }
    }
    out
}

/// The egress label for a robot-frame path (see [`EgressKind`]): the label pixel and its kind.
pub fn egress_label(
    renderer: &Renderer,
    scene: &Scene,
    pose: Pose2,
    path: &[Vec2],
    grid: &crate::geometry::GridSpec,
    cap: f32,
) -> (Vec2, EgressKind) {
    let cam = renderer.camera();
    let (iw, ih) = (cam.intrinsics.width as f32, cam.intrinsics.height as f32);
    let mut last: Option<Vec2> = None;
    for q in path {
        let inside =
            q.x >= grid.x_min && q.x < grid.x_max() && q.y >= grid.y_min && q.y < grid.y_max();
        if !inside || q.length() > cap {
            break;
        }
        let w = pose.to_odom(*q);
        match renderer.visible(scene, pose, Vec3::new(w.x, w.y, 0.0), 0.05) {
            Some((u, v)) => last = Some(Vec2::new(u, v)),
            None => {
                // Still in the blind zone (under the image's bottom edge, or within the robot's
                // footprint where the camera cannot look): walk on.
                let below = q.length() < 0.5
                    || cam
                        .project(q.extend(0.0))
                        .is_some_and(|(uv, _)| uv.y >= ih && uv.x >= 0.0 && uv.x < iw);
                if last.is_none() && below {
                    continue;
                }
                break;
            }
        }
    }
    if let Some(px) = last {
        return (px, EgressKind::Walk);
    }
    // Turn label: the path's direction at 1.5 m along it (or its end).
    let mut len = 0.0;
    let mut dir = *path.last().unwrap_or(&Vec2::X);
    for w in path.windows(2) {
        len += (w[1] - w[0]).length();
        if len >= 1.5 {
            dir = w[1];
            break;
        }
    }
    let u = match cam.project(dir.extend(0.0)) {
        Some((uv, _)) if uv.x >= 0.0 && uv.x < iw => uv.x,
        _ if dir.y > 0.0 => 0.0,
        _ => iw - 1.0,
    };
    (Vec2::new(u, ih - 1.0), EgressKind::Turn)
}

/// The true map's clearance at the BEV cell centres of a robot at `pose` (row 0 = far edge,
/// column 0 = left edge); cells off the map count as inside an obstacle.
pub fn bev_clearance(map: &TrueMap, pose: Pose2, grid: &crate::geometry::GridSpec) -> Vec<f32> {
    let (rows, cols) = (grid.rows as usize, grid.cols as usize);
    let mut out = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            let q = Vec2::new(
                grid.x_max() - (r as f32 + 0.5) * grid.resolution,
                grid.y_max() - (c as f32 + 0.5) * grid.resolution,
            );
            out.push(
                map.cell(pose.to_odom(q))
                    .map_or(-map.res, |i| map.clearance[i]),
            );
        }
    }
    out
}

/// A rollout's start: a point along the route (not in the last metre), offset across it and
/// turned (`None` where it lands too close to an obstacle).
fn start_pose(
    cfg: &DatasetConfig,
    sd: &SceneData,
    reference: &[Vec2],
    spec: &RobotSpec,
    rng: &mut Rng,
) -> Option<Pose2> {
    let k = rng.below((reference.len() as u32).saturating_sub(10).max(1)) as usize;
    let a = reference[k];
    let b = reference[(k + 2).min(reference.len() - 1)];
    let tan = (b - a).try_normalize().unwrap_or(Vec2::X);
    let nrm = Vec2::new(-tan.y, tan.x);
    let p = a + nrm * (cfg.lateral_sigma * rng.normal());
    if sd.scene.clearance(p) < spec.radius + 0.02 {
        return None;
    }
    let yaw = if rng.unit() < cfg.uniform_yaw_fraction {
        rng.range(-std::f32::consts::PI, std::f32::consts::PI)
    } else {
        wrap(tan.y.atan2(tan.x) + cfg.heading_sigma * rng.normal())
    };
    Some(Pose2 {
        x: p.x,
        y: p.y,
        yaw,
    })
}

/// The oracle tracker with random kicks from `pose` for a random number of steps: the end pose
/// and the last command (the frame's velocity).
fn roll_out(
    cfg: &DatasetConfig,
    sd: &SceneData,
    reference: &[Vec2],
    mut pose: Pose2,
    spec: &RobotSpec,
    tracker: &PurePursuit,
    rng: &mut Rng,
) -> (Pose2, [f32; 2]) {
    let mut vel = [0.0f32; 2];
    for _ in 0..rng.below(cfg.rollout_steps + 1) {
        let here = Vec2::new(pose.x, pose.y);
        let (mut v, mut w) = tracker.command(&spec.limits(), pose, &oracle_path(reference, here));
        if rng.unit() < cfg.kick_prob {
            v = rng.range(0.0, spec.v_max);
            w = rng.range(-spec.w_max, spec.w_max);
        }
        let (np, _) = robot::step(&sd.scene, spec, pose, v, w);
        pose = np;
        vel = [v.clamp(0.0, spec.v_max), w.clamp(-spec.w_max, spec.w_max)];
    }
    (pose, vel)
}

/// The ground-truth path of episode `ei` from `pose`, robot frame, every 0.1 m up to
/// `path_length`, padded to [`PATH_POINTS`] with its last point, and its valid points.
fn path_ahead(
    cfg: &DatasetConfig,
    sd: &SceneData,
    ei: usize,
    pose: Pose2,
) -> Option<(Vec<Vec2>, u32)> {
    let world = route_from(sd, ei, Vec2::new(pose.x, pose.y))?;
    let mut ahead = vec![world[0]];
    let mut len = 0.0;
    for w in smooth(&resample(&world, 0.1)).windows(2) {
        len += (w[1] - w[0]).length();
        ahead.push(w[1]);
        if len >= cfg.path_length {
            break;
        }
    }
    let mut pts: Vec<Vec2> = resample(&ahead, 0.1)
        .into_iter()
        .take(PATH_POINTS)
        .map(|q| pose.to_robot(q))
        .collect();
    let valid = pts.len() as u32;
    let last = *pts.last().unwrap_or(&Vec2::ZERO);
    pts.resize(PATH_POINTS, last);
    Some((pts, valid))
}

/// Makes frame `f`: a perturbed rollout of the oracle tracker, then the frame at its end.
fn make_frame(
    cfg: &DatasetConfig,
    renderer: &Renderer,
    sd: &SceneData,
    lg: &LocalGoal,
    f: usize,
) -> Result<Sample> {
    let spec = RobotSpec::default();
    // The tracker the dataset's frames were drawn with (the default before 2026-12-21): another
    // look-ahead would make another dataset under the same FORMAT.
    let tracker = PurePursuit {
        lookahead: 0.6,
        ..PurePursuit::default()
    };
    let mut rng = Rng::new(cfg.seed ^ (f as u64).wrapping_mul(0xD134_2543_DE82_EF95));
    if sd.episodes.is_empty() {
        return Err(Error::config(
            "dataset",
            format!("scene {} has no route", sd.scene.seed),
        ));
    }
    let grid = cfg.geometry.grid;
    let (gh, gw) = cfg.patch_grid;
    let cam = *renderer.camera();
    let (iw, ih) = (cam.intrinsics.width as f32, cam.intrinsics.height as f32);
    for _ in 0..200 {
        let ei = rng.below(sd.episodes.len() as u32) as usize;
        let ep = &sd.episodes[ei];
        let reference = &ep.reference;
        if reference.len() < 12 {
            continue;
        }
        let Some(start) = start_pose(cfg, sd, reference, &spec, &mut rng) else {
            continue;
        };
        let (pose, vel) = roll_out(cfg, sd, reference, start, &spec, &tracker, &mut rng);
        let here = Vec2::new(pose.x, pose.y);
        if (ep.goal - here).length() < 1.0 || sd.scene.clearance(here) < spec.radius {
            continue;
        }
        let Some((pts, valid)) = path_ahead(cfg, sd, ei, pose) else {
            continue;
        };
        // Render, corrupt, geometry.
        let mut frame = renderer.render(&sd.scene, pose);
        render::corrupt(&mut frame, &cfg.noise, cfg.seed ^ f as u64);
        let geo = geometry_cpu(&cfg.geometry, &frame.depth)?;
        let (px, kind) = egress_label(
            renderer,
            &sd.scene,
            pose,
            &pts[..valid as usize],
            &grid,
            cfg.egress_cap,
        );
        let target = local_goal::splat_target(px, gh, gw, iw, ih);
        let (best, spx, g_t) = lg
            .from_target(&target, &frame.depth)
            .ok_or_else(|| Error::config("dataset", "empty egress target"))?;
        let g_ray = lg.goal_from_pixel(spx, &[]);
        let depth_mm = if cfg.store_images {
            crate::navigator::to_millimetres(&frame.depth).collect()
        } else {
            Vec::new()
        };
        let rgb_for_cache = frame.rgb;
        let true_clearance = bev_clearance(&sd.map, pose, &grid);
        return Ok(Sample {
            family: sd.scene.family,
            scene_seed: sd.scene.seed,
            pose,
            rgb: if cfg.store_images {
                rgb_for_cache.clone()
            } else {
                Vec::new()
            },
            depth_mm,
            goal: pose.to_robot(ep.goal),
            velocity: vel,
            path: pts,
            path_valid: valid,
            egress_pixel: px,
            egress_kind: kind,
            egress_target: target,
            egress_cell: (best / gw, best % gw),
            local_goal: g_t,
            local_goal_ray: g_ray,
            occupancy: geo.occupancy.iter().map(|&s| s as u8).collect(),
            costmap: geo.cost.into_cells(),
            true_clearance,
            rgb_for_cache,
        });
    }
    Err(Error::config(
        "dataset",
        format!(
            "frame {f}: no collision-free pose found in scene {}",
            sd.scene.seed
        ),
    ))
}
