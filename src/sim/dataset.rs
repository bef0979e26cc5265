//! Training-frame export: single-frame states sampled along reference paths in the training
//! scenes (with pose noise), each with RGB, depth, camera pose, goal, velocity, the 0–6 m
//! reference path in the robot frame, the egress target and the occupancy computed by the
//! runtime's own geometry stage. Sharded safetensors + a JSON manifest.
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

use crate::error::{Error, Result};
use crate::geometry::GeometryConfig;
use crate::geometry::stage::geometry_cpu;
use crate::navigator::Pose2;
use crate::sim::bench::{Episode, MAP_RES};
use crate::sim::gridplan::{TrueMap, resample};
use crate::sim::render::{self, Renderer, SensorNoise};
use crate::sim::robot::RobotSpec;
use crate::sim::scene::{Family, Scene};
use crate::sim::{Rng, render::wrap};

/// Consecutive frames drawn from one training scene.
pub const FRAMES_PER_SCENE: usize = 64;
/// Reference routes sampled per training scene.
pub const EPISODES_PER_SCENE: u32 = 8;
/// Points of the stored 0–6 m path (every 0.1 m).
pub const PATH_POINTS: usize = 61;

/// Dataset settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DatasetConfig {
    /// Frames in all.
    pub frames: usize,
    /// Frames per shard file.
    pub shard_size: usize,
    /// Seed of the pose noise, velocities and route choice.
    pub seed: u64,
    /// Lateral offset noise σ (m).
    pub lateral_sigma: f32,
    /// Heading noise σ (rad).
    pub heading_sigma: f32,
    /// Length of the stored reference path (m).
    pub path_length: f32,
    /// Egress targets farther than this from the robot are not used (m).
    pub egress_cap: f32,
    /// Sensor corruption of the stored images.
    pub noise: SensorNoise,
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
            path_length: 6.0,
            egress_cap: 6.0,
            noise: SensorNoise::default(),
            geometry: GeometryConfig::default(),
            patch_grid: (9, 16),
        }
    }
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
    /// (v, ω).
    pub velocity: [f32; 2],
    /// Reference path from the robot's projection onto it, robot frame, `PATH_POINTS` points
    /// (padded with the last).
    pub path: Vec<Vec2>,
    /// Valid points of `path`.
    pub path_valid: u32,
    /// Egress target (robot frame), its pixel and its patch cell (row, col); `None` when no
    /// point of the path is visible.
    pub egress: Option<(Vec2, Vec2, (usize, usize))>,
    /// Occupancy (0 unknown, 1 free, 2 occupied) from the runtime's geometry stage.
    pub occupancy: Vec<u8>,
}

struct SceneData {
    scene: Scene,
    episodes: Vec<Episode>,
}

fn scene_of(k: usize) -> (Family, u64) {
    let f = Family::ALL[k % 4];
    (f, f.train_seed((k / 4) as u32))
}

fn build_scene(k: usize, spec: &RobotSpec) -> SceneData {
    let (family, seed) = scene_of(k);
    let scene = Scene::generate(family, seed);
    let map = TrueMap::new(&scene, MAP_RES);
    let episodes = (0..EPISODES_PER_SCENE)
        .filter_map(|i| Episode::sample(&scene, &map, i, family.goal_range(), spec))
        .collect();
    SceneData { scene, episodes }
}

/// Makes frame `f`.
fn make_frame(
    cfg: &DatasetConfig,
    renderer: &Renderer,
    sd: &SceneData,
    f: usize,
) -> Result<Sample> {
    let spec = RobotSpec::default();
    let mut rng = Rng::new(cfg.seed ^ (f as u64).wrapping_mul(0xD134_2543_DE82_EF95));
    if sd.episodes.is_empty() {
        return Err(Error::config(
            "dataset",
            format!("scene {} has no route", sd.scene.seed),
        ));
    }
    for _ in 0..200 {
        let ep = &sd.episodes[rng.below(sd.episodes.len() as u32) as usize];
        let path = &ep.reference;
        if path.len() < 3 {
            continue;
        }
        // A point along the route (not in the last metre), its tangent, and pose noise.
        let k = rng.below((path.len() as u32).saturating_sub(10).max(1)) as usize;
        let a = path[k];
        let b = path[(k + 2).min(path.len() - 1)];
        let tan = (b - a).try_normalize().unwrap_or(Vec2::X);
        let nrm = Vec2::new(-tan.y, tan.x);
        let p = a + nrm * (cfg.lateral_sigma * rng.normal());
        if sd.scene.clearance(p) < spec.radius {
            continue;
        }
        let yaw = wrap(tan.y.atan2(tan.x) + cfg.heading_sigma * rng.normal());
        let pose = Pose2 {
            x: p.x,
            y: p.y,
            yaw,
        };
        // Reference path ahead, robot frame, every 0.1 m.
        let mut ahead = vec![a];
        let mut len = 0.0;
        for w in path[k..].windows(2) {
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
        // Render, corrupt, occupancy.
        let mut frame = renderer.render(&sd.scene, pose);
        render::corrupt(&mut frame, &cfg.noise, cfg.seed ^ f as u64);
        let geo = geometry_cpu(&cfg.geometry, &frame.depth)?;
        // Egress target: the farthest path point still visible, in the BEV window, within the cap.
        let grid = cfg.geometry.grid;
        let cam = renderer.camera();
        let (gh, gw) = cfg.patch_grid;
        let iw = cam.intrinsics.width as f32;
        let ih = cam.intrinsics.height as f32;
        let mut egress = None;
        for q in pts[..valid as usize].iter().rev() {
            let inside =
                q.x >= grid.x_min && q.x < grid.x_max() && q.y >= grid.y_min && q.y < grid.y_max();
            if !inside || q.length() > cfg.egress_cap {
                continue;
            }
            let w = pose.to_odom(*q);
            if let Some((u, v)) = renderer.visible(&sd.scene, pose, Vec3::new(w.x, w.y, 0.0), 0.05)
            {
                let cell = (
                    ((v / ih * gh as f32) as usize).min(gh - 1),
                    ((u / iw * gw as f32) as usize).min(gw - 1),
                );
                egress = Some((*q, Vec2::new(u, v), cell));
                break;
            }
        }
        let depth_mm = frame
            .depth
            .iter()
            .map(|&z| {
                if z.is_finite() && z > 0.0 {
                    (z * 1000.0).round().min(65535.0) as u16
                } else {
                    0
                }
            })
            .collect();
        return Ok(Sample {
            family: sd.scene.family,
            scene_seed: sd.scene.seed,
            pose,
            rgb: frame.rgb,
            depth_mm,
            goal: pose.to_robot(ep.goal),
            velocity: [
                rng.range(0.0, spec.v_max),
                rng.range(-0.5, 0.5) * spec.w_max,
            ],
            path: pts,
            path_valid: valid,
            egress,
            occupancy: geo.occupancy.iter().map(|&s| s as u8).collect(),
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

/// The manifest written beside the shards.
#[derive(Clone, Debug, Serialize)]
pub struct Manifest {
    /// Format tag.
    pub format: &'static str,
    /// Frames written.
    pub frames: usize,
    /// Shard files and their frame counts.
    pub shards: Vec<(String, usize)>,
    /// Frames with an egress target.
    pub with_egress: usize,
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

fn view<'a>(dt: Dtype, shape: Vec<usize>, data: &'a [u8]) -> Result<TensorView<'a>> {
    TensorView::new(dt, shape, data).map_err(|e| Error::Weights {
        what: "dataset shard".into(),
        reason: e.to_string(),
    })
}

/// Writes `cfg.frames` frames into `out` (shards `shard_XXXXX.safetensors` + `manifest.json`);
/// `progress(done, total)` after each shard.
pub fn export(
    cfg: &DatasetConfig,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest> {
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
        || !(cfg.path_length.is_finite() && cfg.path_length > 0.0)
        || !(cfg.egress_cap.is_finite() && cfg.egress_cap > 0.0)
    {
        return Err(Error::config(
            "dataset",
            "patch grid must be non-empty; noise σ ≥ 0, path length and egress cap > 0, all finite",
        ));
    }
    cfg.noise.validate()?;
    cfg.geometry.validate()?;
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
    let n_scenes = cfg.frames.div_ceil(FRAMES_PER_SCENE);
    let mut shards = Vec::new();
    let mut with_egress = 0;
    let mut done = 0;
    let mut cache: BTreeMap<usize, SceneData> = BTreeMap::new();
    for (si, start) in (0..cfg.frames).step_by(cfg.shard_size).enumerate() {
        let end = (start + cfg.shard_size).min(cfg.frames);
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
        let samples: Vec<Sample> = (start..end)
            .into_par_iter()
            .map(|f| make_frame(cfg, &renderer, &cache[&(f / FRAMES_PER_SCENE)], f))
            .collect::<Result<_>>()?;
        let n = samples.len();
        with_egress += samples.iter().filter(|s| s.egress.is_some()).count();
        let mut rgb = Vec::with_capacity(n * w * h * 3);
        let mut depth: Vec<u16> = Vec::with_capacity(n * w * h);
        let (mut pose, mut goal, mut vel, mut path) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut valid, mut cell, mut epoint, mut epix) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut occ, mut seeds, mut fam) = (Vec::new(), Vec::new(), Vec::new());
        for s in &samples {
            rgb.extend_from_slice(&s.rgb);
            depth.extend_from_slice(&s.depth_mm);
            pose.extend([s.pose.x, s.pose.y, s.pose.yaw]);
            goal.extend([s.goal.x, s.goal.y]);
            vel.extend(s.velocity);
            path.extend(s.path.iter().flat_map(|p| [p.x, p.y]));
            valid.push(s.path_valid as i32);
            match s.egress {
                Some((p, px, (r, c))) => {
                    cell.extend([r as i32, c as i32]);
                    epoint.extend([p.x, p.y]);
                    epix.extend([px.x, px.y]);
                }
                None => {
                    cell.extend([-1, -1]);
                    epoint.extend([f32::NAN; 2]);
                    epix.extend([f32::NAN; 2]);
                }
            }
            occ.extend_from_slice(&s.occupancy);
            seeds.push(s.scene_seed);
            fam.push(Family::ALL.iter().position(|f| *f == s.family).unwrap_or(0) as u8);
        }
        let b = |v: &[f32]| bytemuck::cast_slice::<f32, u8>(v).to_vec();
        let bi = |v: &[i32]| bytemuck::cast_slice::<i32, u8>(v).to_vec();
        let bufs: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            ("rgb", Dtype::U8, vec![n, h, w, 3], rgb),
            (
                "depth_mm",
                Dtype::U16,
                vec![n, h, w],
                bytemuck::cast_slice(&depth).to_vec(),
            ),
            ("pose", Dtype::F32, vec![n, 3], b(&pose)),
            ("goal", Dtype::F32, vec![n, 2], b(&goal)),
            ("velocity", Dtype::F32, vec![n, 2], b(&vel)),
            ("path", Dtype::F32, vec![n, PATH_POINTS, 2], b(&path)),
            ("path_valid", Dtype::I32, vec![n], bi(&valid)),
            ("egress_cell", Dtype::I32, vec![n, 2], bi(&cell)),
            ("egress_point", Dtype::F32, vec![n, 2], b(&epoint)),
            ("egress_pixel", Dtype::F32, vec![n, 2], b(&epix)),
            (
                "occupancy",
                Dtype::U8,
                vec![
                    n,
                    cfg.geometry.grid.rows as usize,
                    cfg.geometry.grid.cols as usize,
                ],
                occ,
            ),
            (
                "scene_seed",
                Dtype::U64,
                vec![n],
                bytemuck::cast_slice(&seeds).to_vec(),
            ),
            ("family", Dtype::U8, vec![n], fam),
        ];
        let views = bufs
            .iter()
            .map(|(k, dt, s, d)| view(*dt, s.clone(), d).map(|v| (k.to_string(), v)))
            .collect::<Result<Vec<_>>>()?;
        let name = format!("shard_{si:05}.safetensors");
        let meta = [("first_frame".to_string(), start.to_string())]
            .into_iter()
            .collect();
        let bytes =
            safetensors::tensor::serialize(views, Some(meta)).map_err(|e| Error::Weights {
                what: "dataset shard".into(),
                reason: e.to_string(),
            })?;
        std::fs::write(out.join(&name), bytes).map_err(io)?;
        shards.push((name, n));
        done += n;
        progress(done, cfg.frames);
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let i = cam.intrinsics;
    let e = cam.extrinsics;
    let g = cfg.geometry.grid;
    let manifest = Manifest {
        format: "tinynav-dataset/1",
        frames: cfg.frames,
        shards,
        with_egress,
        scenes: (0..n_scenes).map(scene_of).collect(),
        config: cfg.clone(),
        camera: [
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
        .collect(),
        grid: [
            ("rows", g.rows as f32),
            ("cols", g.cols as f32),
            ("resolution", g.resolution),
            ("x_min", g.x_min),
            ("y_min", g.y_min),
        ]
        .into_iter()
        .collect(),
        tensors: [
            ("rgb", "u8 [N,H,W,3]"),
            ("depth_mm", "u16 [N,H,W] z-depth in mm, 0 = invalid"),
            ("pose", "f32 [N,3] world x, y (m), yaw (rad) of the robot"),
            ("goal", "f32 [N,2] episode goal, robot frame (m)"),
            ("velocity", "f32 [N,2] (v m/s, ω rad/s), sampled"),
            ("path", "f32 [N,61,2] reference path from the robot's projection, robot frame, every 0.1 m, padded"),
            ("path_valid", "i32 [N] valid points of path"),
            ("egress_cell", "i32 [N,2] (row, col) in the encoder patch grid, -1 = none visible"),
            ("egress_point", "f32 [N,2] egress target, robot frame (NaN = none)"),
            ("egress_pixel", "f32 [N,2] its pixel (u, v)"),
            ("occupancy", "u8 [N,rows,cols] 0 unknown, 1 free, 2 occupied (runtime geometry stage)"),
            ("scene_seed", "u64 [N] training scene seed"),
            ("family", "u8 [N] 0 cluttered-easy, 1 cluttered-hard, 2 home, 3 commercial"),
        ]
        .into_iter()
        .collect(),
        wall_s,
        frames_per_s: cfg.frames as f64 / wall_s.max(1e-9),
    };
    let json = serde_json::to_string_pretty(&manifest).map_err(|e| Error::InvalidInput {
        what: "manifest",
        reason: e.to_string(),
    })?;
    std::fs::write(out.join("manifest.json"), json).map_err(io)?;
    Ok(manifest)
}
