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
    let tracker = PurePursuit::default();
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
            costmap: geo.cost,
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

/// The frozen encoder for the feature cache, with the identity recorded beside its features.
pub struct FeatureEncoder {
    /// The CPU encoder.
    pub encoder: CpuEncoder,
    /// Encoder input size.
    pub size: InputSize,
    /// Identity (e.g. `standin-seed0`, or the checkpoint's hash), checked by the training side.
    pub identity: String,
}

/// The manifest written beside the shards.
#[derive(Clone, Debug, Serialize)]
pub struct Manifest {
    /// Format tag.
    pub format: &'static str,
    /// Frames written.
    pub frames: usize,
    /// Which part of the dataset this folder holds (`export_shard`; absent when whole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// Shard files and their frame counts.
    pub shards: Vec<(String, usize)>,
    /// Frames whose egress label is a walk-end point (the rest are turn labels).
    pub with_walk_label: usize,
    /// Encoder identity of the feature cache (`None`: no cache).
    pub encoder: Option<String>,
    /// What the cache's encoder ran on (`cpu f32`, `cpu amx-bf16`, …): heads trained on a bf16
    /// cache are best run with the bf16 encoder.
    pub encoder_precision: Option<String>,
    /// Training scenes used: (family, seed).
    pub scenes: Vec<(Family, u64)>,
    /// Settings.
    pub config: DatasetConfig,
    /// Camera: width, height, fx, fy, cx, cy, height (m), pitch (rad), forward offset (m).
    pub camera: BTreeMap<&'static str, f32>,
    /// BEV grid: rows, cols, resolution, x_min, y_min.
    pub grid: BTreeMap<&'static str, f32>,
    /// Tensor names → meaning.
    pub tensors: BTreeMap<&'static str, &'static str>,
    /// Wall time (s) and frames per second of the export.
    pub wall_s: f64,
    /// See `wall_s`.
    pub frames_per_s: f64,
}

/// A finished shard of `n` frames already in `out` (and its features by the same encoder):
/// returns its count of walk-labelled frames; `None` means make it (again).
fn existing_shard(
    out: &Path,
    name: &str,
    n: usize,
    features: Option<(&str, &FeatureEncoder)>,
) -> Option<usize> {
    let bytes = std::fs::read(out.join(name)).ok()?;
    let st = safetensors::SafeTensors::deserialize(&bytes).ok()?;
    let kind = st.tensor("egress_kind").ok()?;
    if kind.shape() != [n] || st.tensor("true_clearance").is_err() {
        return None;
    }
    if let Some((fname, fe)) = features {
        let fb = std::fs::read(out.join(fname)).ok()?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&fb).ok()?;
        let m = meta.metadata().as_ref()?;
        if *m.get("encoder")? != fe.identity || *m.get("precision")? != fe.encoder.backend() {
            return None;
        }
    }
    Some(kind.data().iter().filter(|&&k| k == 0).count())
}

fn serialize(
    views: Vec<(String, TensorView<'_>)>,
    meta: std::collections::HashMap<String, String>,
    what: &str,
) -> Result<Vec<u8>> {
    safetensors::tensor::serialize(views, Some(meta)).map_err(|e| Error::Weights {
        what: what.into(),
        reason: e.to_string(),
    })
}

fn view<'a>(dt: Dtype, shape: Vec<usize>, data: &'a [u8]) -> Result<TensorView<'a>> {
    TensorView::new(dt, shape, data).map_err(|e| Error::Weights {
        what: "dataset shard".into(),
        reason: e.to_string(),
    })
}

/// Refuses an export configuration that cannot make a dataset (sizes, noise, fractions, the
/// encoder's patch grid).
fn validate_export(cfg: &DatasetConfig, features: Option<&FeatureEncoder>) -> Result<()> {
    if cfg.frames == 0 || cfg.shard_size == 0 {
        return Err(Error::config(
            "dataset",
            "frames and shard size must be > 0",
        ));
    }
    let finite_pos = |v: f32| v.is_finite() && v >= 0.0;
    if cfg.patch_grid.0 == 0
        || cfg.patch_grid.1 == 0
        || !finite_pos(cfg.lateral_sigma)
        || !finite_pos(cfg.heading_sigma)
        || !(0.0..=1.0).contains(&cfg.uniform_yaw_fraction)
        || !(0.0..=1.0).contains(&cfg.kick_prob)
        || cfg.rollout_steps > 10_000
        || !(cfg.path_length.is_finite() && cfg.path_length > 0.0)
        || !(cfg.egress_cap.is_finite() && cfg.egress_cap > 0.0)
    {
        return Err(Error::config(
            "dataset",
            "patch grid must be non-empty; noise σ ≥ 0, fractions in [0, 1], rollout ≤ 10000 \
             steps, path length and egress cap > 0, all finite",
        ));
    }
    if !cfg.store_images && features.is_none() {
        return Err(Error::config(
            "dataset",
            "without images the frames need the feature cache (an encoder)",
        ));
    }
    cfg.noise.validate()?;
    cfg.geometry.validate()?;
    if let Some(fe) = features
        && fe.size.grid(fe.encoder.weights().config.patch) != cfg.patch_grid
    {
        return Err(Error::config(
            "dataset",
            "the encoder's patch grid differs from the dataset's",
        ));
    }
    Ok(())
}

/// The feature cache file of one shard: the frozen encoder's patch tokens of every sample as
/// f16 (the samples' cached RGB is dropped as it goes).
fn feature_bytes(
    fe: &FeatureEncoder,
    samples: &mut [Sample],
    start: usize,
    (w, h): (usize, usize),
    (gh, gw): (usize, usize),
) -> Result<Vec<u8>> {
    let n = samples.len();
    let dim = fe.encoder.weights().config.dim;
    let mut tok: Vec<half::f16> = Vec::with_capacity(n * gh * gw * dim);
    for s in samples.iter_mut() {
        let e = fe.encoder.encode_rgb(&s.rgb_for_cache, w, h, fe.size)?;
        tok.extend(e.tokens.iter().map(|&v| half::f16::from_f32(v)));
        s.rgb_for_cache = Vec::new();
    }
    let views = vec![(
        "tokens".to_string(),
        view(Dtype::F16, vec![n, gh, gw, dim], bytemuck::cast_slice(&tok))?,
    )];
    let meta = [
        ("encoder".to_string(), fe.identity.clone()),
        ("precision".to_string(), fe.encoder.backend()),
        ("first_frame".to_string(), start.to_string()),
        (
            "input".to_string(),
            format!("{}x{}", fe.size.width, fe.size.height),
        ),
    ]
    .into_iter()
    .collect();
    serialize(views, meta, "feature cache")
}

/// The shard file of `samples` (frames from `start`): one tensor per field, the images only
/// with `store_images` (the manifest's `tensors` documents each).
fn shard_bytes(cfg: &DatasetConfig, samples: &[Sample], start: usize) -> Result<Vec<u8>> {
    let n = samples.len();
    let (gh, gw) = cfg.patch_grid;
    let cam = cfg.geometry.camera;
    let (w, h) = (
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
    );
    let mut rgb = Vec::new();
    let mut depth: Vec<u16> = Vec::new();
    let (mut pose, mut goal, mut vel, mut path) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut valid, mut cell, mut epix, mut kind) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut target, mut g_t, mut g_ray, mut cost) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut occ, mut seeds, mut fam, mut clear) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for s in samples {
        rgb.extend_from_slice(&s.rgb);
        depth.extend_from_slice(&s.depth_mm);
        pose.extend([s.pose.x, s.pose.y, s.pose.yaw]);
        goal.extend([s.goal.x, s.goal.y]);
        vel.extend(s.velocity);
        path.extend(s.path.iter().flat_map(|p| [p.x, p.y]));
        valid.push(s.path_valid as i32);
        cell.extend([s.egress_cell.0 as i32, s.egress_cell.1 as i32]);
        epix.extend([s.egress_pixel.x, s.egress_pixel.y]);
        kind.push(s.egress_kind as u8);
        target.extend_from_slice(&s.egress_target);
        g_t.extend([s.local_goal.x, s.local_goal.y]);
        g_ray.extend([s.local_goal_ray.x, s.local_goal_ray.y]);
        cost.extend_from_slice(&s.costmap);
        occ.extend_from_slice(&s.occupancy);
        clear.extend(s.true_clearance.iter().map(|&v| half::f16::from_f32(v)));
        seeds.push(s.scene_seed);
        fam.push(Family::ALL.iter().position(|f| *f == s.family).unwrap_or(0) as u8);
    }
    let b = |v: &[f32]| bytemuck::cast_slice::<f32, u8>(v).to_vec();
    let bi = |v: &[i32]| bytemuck::cast_slice::<i32, u8>(v).to_vec();
    let (rows, cols) = (
        cfg.geometry.grid.rows as usize,
        cfg.geometry.grid.cols as usize,
    );
    let mut bufs: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        ("pose", Dtype::F32, vec![n, 3], b(&pose)),
        ("goal", Dtype::F32, vec![n, 2], b(&goal)),
        ("velocity", Dtype::F32, vec![n, 2], b(&vel)),
        ("path", Dtype::F32, vec![n, PATH_POINTS, 2], b(&path)),
        ("path_valid", Dtype::I32, vec![n], bi(&valid)),
        ("egress_cell", Dtype::I32, vec![n, 2], bi(&cell)),
        ("egress_pixel", Dtype::F32, vec![n, 2], b(&epix)),
        ("egress_kind", Dtype::U8, vec![n], kind),
        ("egress_target", Dtype::F32, vec![n, gh, gw], b(&target)),
        ("local_goal", Dtype::F32, vec![n, 2], b(&g_t)),
        ("local_goal_ray", Dtype::F32, vec![n, 2], b(&g_ray)),
        ("occupancy", Dtype::U8, vec![n, rows, cols], occ),
        ("costmap", Dtype::F32, vec![n, rows, cols], b(&cost)),
        (
            "true_clearance",
            Dtype::F16,
            vec![n, rows, cols],
            bytemuck::cast_slice(&clear).to_vec(),
        ),
        (
            "scene_seed",
            Dtype::U64,
            vec![n],
            bytemuck::cast_slice(&seeds).to_vec(),
        ),
        ("family", Dtype::U8, vec![n], fam),
    ];
    if cfg.store_images {
        bufs.push(("rgb", Dtype::U8, vec![n, h, w, 3], rgb));
        bufs.push((
            "depth_mm",
            Dtype::U16,
            vec![n, h, w],
            bytemuck::cast_slice(&depth).to_vec(),
        ));
    }
    let views = bufs
        .iter()
        .map(|(k, dt, s, d)| view(*dt, s.clone(), d).map(|v| (k.to_string(), v)))
        .collect::<Result<Vec<_>>>()?;
    let meta = [("first_frame".to_string(), start.to_string())]
        .into_iter()
        .collect();
    serialize(views, meta, "dataset shard")
}

/// The manifest's camera: intrinsics (px) and mounting (m, rad).
fn camera_entries(cam: &crate::geometry::camera::Camera) -> BTreeMap<&'static str, f32> {
    let (i, e) = (cam.intrinsics, cam.extrinsics);
    [
        ("width", i.width as f32),
        ("height", i.height as f32),
        ("fx", i.fx),
        ("fy", i.fy),
        ("cx", i.cx),
        ("cy", i.cy),
        ("height_m", e.height),
        ("pitch_rad", e.pitch),
        ("forward_offset_m", e.forward_offset),
    ]
    .into_iter()
    .collect()
}

/// The manifest's BEV grid.
fn grid_entries(g: &crate::geometry::GridSpec) -> BTreeMap<&'static str, f32> {
    [
        ("rows", g.rows as f32),
        ("cols", g.cols as f32),
        ("resolution", g.resolution),
        ("x_min", g.x_min),
        ("y_min", g.y_min),
    ]
    .into_iter()
    .collect()
}

/// What each tensor of a shard (and of its feature cache) holds, for the manifest.
const TENSOR_DOCS: &[(&str, &str)] = &[
    ("rgb", "u8 [N,H,W,3] (only with store_images)"),
    (
        "depth_mm",
        "u16 [N,H,W] z-depth in mm, 0 = invalid (only with store_images)",
    ),
    ("pose", "f32 [N,3] world x, y (m), yaw (rad) of the robot"),
    ("goal", "f32 [N,2] episode goal, robot frame (m)"),
    (
        "velocity",
        "f32 [N,2] (v m/s, ω rad/s): the last command of the rollout",
    ),
    (
        "path",
        "f32 [N,61,2] ground-truth path from the robot (first point) to the goal, robot frame, every 0.1 m, padded",
    ),
    ("path_valid", "i32 [N] valid points of path"),
    (
        "egress_cell",
        "i32 [N,2] (row, col): arg-max of egress_target",
    ),
    (
        "egress_pixel",
        "f32 [N,2] label pixel (u, v) in the raw image",
    ),
    (
        "egress_kind",
        "u8 [N] 0 = walk-end point, 1 = turn label (no path point visible)",
    ),
    (
        "egress_target",
        "f32 [N,gh,gw] bilinear splat of egress_pixel over the patch centres (sums to 1)",
    ),
    (
        "local_goal",
        "f32 [N,2] g_t the runtime derives from egress_target (soft arg-max, ray ∩ ground, depth clamp)",
    ),
    (
        "local_goal_ray",
        "f32 [N,2] the same before the depth clamp",
    ),
    (
        "occupancy",
        "u8 [N,rows,cols] 0 unknown, 1 free, 2 occupied (runtime geometry stage)",
    ),
    (
        "costmap",
        "f32 [N,rows,cols] the runtime's C_t, row 0 = far, column 0 = left",
    ),
    (
        "true_clearance",
        "f16 [N,rows,cols] the true map's clearance (m; <= 0 inside obstacles) at each cell centre: route labels are planned on it",
    ),
    ("scene_seed", "u64 [N] training scene seed"),
    (
        "family",
        "u8 [N] 0 cluttered-easy, 1 cluttered-hard, 2 home, 3 commercial",
    ),
    (
        "tokens (features_XXXXX)",
        "f16 [N,gh,gw,384] final-norm patch tokens of the frozen encoder",
    ),
];

/// Writes `cfg.frames` frames into `out` (shards `shard_XXXXX.safetensors` + `manifest.json`,
/// and with `features` the encoder's patch tokens as f16 in `features_XXXXX.safetensors`);
/// `progress(done, total)` after each shard. Resumable: a shard (and its features, made by the
/// same encoder) already on disk is kept, not remade.
pub fn export(
    cfg: &DatasetConfig,
    out: &Path,
    features: Option<&FeatureEncoder>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest> {
    export_shard(cfg, out, features, None, progress)
}

/// [`export`] of one part of the dataset: with `shard` = `K/N` only the files
/// `shard_XXXXX` whose number is `K` mod `N` (frames keep their ids: frame `f` is the same
/// function of (seed, f) in every part), and the manifest says which part it is and lists only
/// its files, frames and scenes. [`merge_manifests`] joins the parts' manifests into the
/// unsharded export's. Each part is resumable on its own.
pub fn export_shard(
    cfg: &DatasetConfig,
    out: &Path,
    features: Option<&FeatureEncoder>,
    shard: Option<Shard>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest> {
    validate_export(cfg, features)?;
    let io = |e: std::io::Error| Error::Io {
        path: out.display().to_string(),
        source: e,
    };
    std::fs::create_dir_all(out).map_err(io)?;
    let t0 = Instant::now();
    let renderer = Renderer::new(cfg.geometry.camera);
    let spec = RobotSpec::default();
    let cam = cfg.geometry.camera;
    let (w, h) = (
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
    );
    let (gh, gw) = cfg.patch_grid;
    let lg = LocalGoal::new(&cam, cfg.geometry.grid, gh, gw);
    let mine = |si: usize| shard.is_none_or(|s| si as u32 % s.count == s.index);
    let files: Vec<(usize, usize)> = (0..cfg.frames)
        .step_by(cfg.shard_size)
        .enumerate()
        .filter(|&(si, _)| mine(si))
        .collect();
    if files.is_empty() {
        let s = shard.unwrap_or(Shard { index: 0, count: 1 });
        return Err(Error::config(
            "--shard",
            format!(
                "part {}/{} of a {}-frame dataset in files of {} has no file: use fewer parts",
                s.index, s.count, cfg.frames, cfg.shard_size
            ),
        ));
    }
    let total: usize = files
        .iter()
        .map(|&(_, start)| (start + cfg.shard_size).min(cfg.frames) - start)
        .sum();
    let mut scene_ids = std::collections::BTreeSet::new();
    let mut shards = Vec::new();
    let mut with_walk = 0;
    let mut done = 0;
    let mut cache: BTreeMap<usize, SceneData> = BTreeMap::new();
    for (si, start) in files {
        let end = (start + cfg.shard_size).min(cfg.frames);
        scene_ids.extend(start / FRAMES_PER_SCENE..=(end - 1) / FRAMES_PER_SCENE);
        let name = format!("shard_{si:05}.safetensors");
        let fname = format!("features_{si:05}.safetensors");
        if let Some(walk) = existing_shard(out, &name, end - start, features.map(|f| (&*fname, f)))
        {
            with_walk += walk;
            shards.push((name, end - start));
            done += end - start;
            progress(done, total);
            continue;
        }
        // Scenes this shard needs, built in parallel; older ones dropped.
        let need: Vec<usize> = (start / FRAMES_PER_SCENE..=(end - 1) / FRAMES_PER_SCENE)
            .filter(|k| !cache.contains_key(k))
            .collect();
        let built: Vec<(usize, SceneData)> = need
            .par_iter()
            .map(|&k| (k, build_scene(k, &spec)))
            .collect();
        cache.extend(built);
        cache.retain(|&k, _| k >= start / FRAMES_PER_SCENE);
        let mut samples: Vec<Sample> = (start..end)
            .into_par_iter()
            .map(|f| make_frame(cfg, &renderer, &cache[&(f / FRAMES_PER_SCENE)], &lg, f))
            .collect::<Result<_>>()?;
        let n = samples.len();
        // Feature cache: the frozen encoder once per frame (its GEMMs use every core), written
        // first: a shard without its features is remade on resume.
        if let Some(fe) = features {
            let bytes = feature_bytes(fe, &mut samples, start, (w, h), cfg.patch_grid)?;
            std::fs::write(out.join(&fname), bytes).map_err(io)?;
        }
        with_walk += samples
            .iter()
            .filter(|s| s.egress_kind == EgressKind::Walk)
            .count();
        let bytes = shard_bytes(cfg, &samples, start)?;
        // Atomic: a half-written shard never looks finished.
        let tmp = out.join(format!("{name}.tmp"));
        std::fs::write(&tmp, bytes).map_err(io)?;
        std::fs::rename(&tmp, out.join(&name)).map_err(io)?;
        shards.push((name, n));
        done += n;
        progress(done, total);
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let manifest = Manifest {
        format: FORMAT,
        frames: total,
        shard,
        shards,
        with_walk_label: with_walk,
        encoder: features.map(|f| f.identity.clone()),
        encoder_precision: features.map(|f| f.encoder.backend()),
        scenes: scene_ids.into_iter().map(scene_of).collect(),
        config: cfg.clone(),
        camera: camera_entries(&cam),
        grid: grid_entries(&cfg.geometry.grid),
        tensors: TENSOR_DOCS.iter().copied().collect(),
        wall_s,
        frames_per_s: total as f64 / wall_s.max(1e-9),
    };
    let json = serde_json::to_string_pretty(&manifest).map_err(|e| Error::InvalidInput {
        what: "manifest",
        reason: e.to_string(),
    })?;
    std::fs::write(out.join("manifest.json"), json).map_err(io)?;
    Ok(manifest)
}

/// The manifests (`manifest.json` as JSON values) of the parts of one `export_shard` run as the
/// unsharded export's: every file of every part, the frame and walk-label counts summed, the
/// scenes of the whole dataset, the wall time the longest part's. Refuses manifests of other
/// formats, different settings, encoders, cameras or grids, unsharded ones, parts of different
/// splits, a part given twice or a file in two parts, counts that do not add up to the dataset's
/// frames, and names the missing parts.
pub fn merge_manifests(parts: &[serde_json::Value]) -> Result<serde_json::Value> {
    use serde_json::Value;
    let refuse = |why: String| Error::config("merge", why);
    let first = parts
        .first()
        .ok_or_else(|| refuse("no dataset part given".into()))?;
    let part_of = |m: &Value| -> Result<Shard> {
        serde_json::from_value(m.get("shard").cloned().unwrap_or(Value::Null)).map_err(|_| {
            refuse("a dataset manifest without a part (export with `dataset --shard K/N`)".into())
        })
    };
    let count = part_of(first)?.count;
    let same = [
        "format",
        "config",
        "encoder",
        "encoder_precision",
        "camera",
        "grid",
        "tensors",
    ];
    let mut seen = PartSet::new(count, "dataset part");
    let mut files: BTreeMap<String, u64> = BTreeMap::new();
    let (mut frames, mut walk, mut wall) = (0u64, 0u64, 0.0f64);
    for m in parts {
        let sh = part_of(m)?;
        if let Some(k) = same.iter().find(|k| m.get(**k) != first.get(**k)) {
            return Err(refuse(format!(
                "dataset part {}/{count} differs from part {} in {k:?}",
                sh.index,
                part_of(first)?.index
            )));
        }
        seen.add(sh)?;
        let list: Vec<(String, u64)> =
            serde_json::from_value(m.get("shards").cloned().unwrap_or(Value::Null))
                .map_err(|e| refuse(format!("part {}/{count}: shards: {e}", sh.index)))?;
        for (name, n) in list {
            if files.insert(name.clone(), n).is_some() {
                return Err(refuse(format!("{name} is in two dataset parts")));
            }
            frames += n;
        }
        walk += m
            .get("with_walk_label")
            .and_then(Value::as_u64)
            .unwrap_or(0);
        wall = wall.max(m.get("wall_s").and_then(Value::as_f64).unwrap_or(0.0));
    }
    seen.finish()?;
    let want = first
        .pointer("/config/frames")
        .and_then(Value::as_u64)
        .ok_or_else(|| refuse("manifest without config.frames".into()))?;
    if frames != want {
        return Err(refuse(format!(
            "the parts hold {frames} frames, the dataset {want}"
        )));
    }
    let mut out = first.clone();
    let o = out
        .as_object_mut()
        .ok_or_else(|| refuse("a manifest is not a JSON object".into()))?;
    o.remove("shard");
    o.insert("frames".into(), frames.into());
    o.insert(
        "shards".into(),
        serde_json::to_value(files.into_iter().collect::<Vec<_>>()).unwrap_or_default(),
    );
    o.insert("with_walk_label".into(), walk.into());
    let scenes: Vec<(Family, u64)> = (0..(want as usize).div_ceil(FRAMES_PER_SCENE))
        .map(scene_of)
        .collect();
    o.insert(
        "scenes".into(),
        serde_json::to_value(scenes).unwrap_or_default(),
    );
    o.insert("wall_s".into(), wall.into());
    o.insert(
        "frames_per_s".into(),
        (frames as f64 / wall.max(1e-9)).into(),
    );
    Ok(out)
}
