//! `tinynav` command-line tool.
//!
//! - `tinynav encode --weights W.safetensors --image I.png --out F.safetensors [--size 224x126]
//!   [--backend gpu|cpu]`: patch tokens of one image (users cache features for training with it).
//! - `tinynav standin --out W.safetensors [--seed 0] [--layout hf|bare|original] [--dtype f32|f16|bf16]`:
//!   seeded random encoder weights in a real checkpoint layout, for machines without the checkpoint.
//! - `tinynav eval --suite smoke|standard|full --planner oracle|straight|astar|dwa|tinynav --out DIR`:
//!   the closed-loop benchmark (Markdown table, JSON, top-down PNGs), with a progress bar.
//! - `tinynav scene --family home --seed 3 --png scene.png [--view view.png]`: look at a scene.
//! - `tinynav dataset --frames N --out DIR`: training frames from the training scenes.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use clap::{Parser, Subcommand, ValueEnum};
use safetensors::tensor::{Dtype, TensorView};
use tinynav::encoder::cpu::CpuEncoder;
use tinynav::encoder::gpu::{GpuEncoder, GpuEncoderOptions};
use tinynav::encoder::weights::{EncoderWeights, Layout};
use tinynav::encoder::{EncoderConfig, InputSize, Precision};
use tinynav::gpu::GpuContext;
use tinynav::sim::bench::{PlannerFactory, RunConfig, run_suite};
use tinynav::sim::draw::Canvas;
use tinynav::sim::gridplan::TrueMap;
use tinynav::sim::render::Renderer;
use tinynav::sim::robot::RobotSpec;
use tinynav::sim::{Episode, Family, Planner, Scene, Suite};
use tinynav::{Error, Result};

/// `println!` that returns an error instead of panicking when stdout is closed or full (`| head`,
/// `> /dev/full`): a robot's wrapper script must see a non-zero exit, not an abort.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*).map_err(|e| Error::Io {
            path: "stdout".into(),
            source: e,
        })?
    }};
}

/// `eprintln!` that never panics (a closed stderr is ignored).
macro_rules! note {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), $($arg)*);
    }};
}

mod merge;
#[cfg(feature = "mcap")]
mod replay;

#[derive(Parser)]
#[command(
    name = "tinynav",
    version,
    about = "tinynav: point-goal navigation kernels on wgpu"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum Task {
    /// Point-goal navigation (the main table).
    Pointnav,
    /// No-goal exploration: explored area and time to the first contact per respawn.
    Explore,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum Backend {
    Gpu,
    Cpu,
}

#[derive(Clone, Copy, ValueEnum)]
enum LayoutArg {
    Hf,
    Bare,
    Original,
}

#[derive(Clone, Copy, ValueEnum)]
enum DtypeArg {
    F32,
    F16,
    Bf16,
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
}

/// Sensor corruption flags (all off by default).
#[derive(clap::Args, Clone, Copy)]
struct NoiseArgs {
    /// Depth Gaussian noise σ = k·z² (m).
    #[arg(long, default_value_t = 0.0)]
    depth_noise: f32,
    /// Depth dropout probability.
    #[arg(long, default_value_t = 0.0)]
    dropout: f32,
    /// RGB darkening factor (1 = none).
    #[arg(long, default_value_t = 1.0)]
    darken: f32,
    /// RGB Gaussian noise σ (0–255 units).
    #[arg(long, default_value_t = 0.0)]
    rgb_noise: f32,
}

impl NoiseArgs {
    fn noise(&self) -> tinynav::sim::render::SensorNoise {
        tinynav::sim::render::SensorNoise {
            depth_k: self.depth_noise,
            dropout: self.dropout,
            darken: self.darken,
            rgb_sigma: self.rgb_noise,
        }
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a benchmark suite with one planner.
    Eval {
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
    },
    /// Merge the output folders of `eval --shard K/N` runs into one (refuses mismatched,
    /// overlapping or missing shards).
    Merge(merge::MergeArgs),
    /// A grouped bar chart (SVG) of SR per family from `eval` output folders.
    Chart {
        /// `eval --out` folders (each with results.json), one bar series each.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// SVG file to write.
        #[arg(long)]
        out: PathBuf,
        /// Chart title.
        #[arg(long, default_value = "Success rate per family")]
        title: String,
    },
    /// Export training frames from the training scenes (sharded safetensors + manifest.json).
    Dataset {
        /// Frames in all.
        #[arg(long, default_value_t = 1000)]
        frames: usize,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Frames per shard.
        #[arg(long, default_value_t = 256)]
        shard_size: usize,
        /// Export part K of N (0-based): the shard files whose number is K mod N, frame ids as in
        /// the whole export (each part a complete, resumable folder); `tinynav merge` joins the
        /// N folders into the whole export's (Slurm: the array task id, Kubernetes: the index).
        #[arg(long = "shard", value_name = "K/N")]
        part: Option<String>,
        /// Seed of the rollouts (start states, kicks) and route choice.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also cache the frozen encoder's patch tokens (f16) beside each shard.
        #[arg(long)]
        features: bool,
        /// Encoder weights for the feature cache (default: the seeded stand-in, seed 0).
        #[arg(long)]
        encoder: Option<PathBuf>,
        /// Leave RGB and depth out of the shards (needs --features).
        #[arg(long)]
        no_images: bool,
        /// The feature cache's encoder in bf16 on the CPU's matrix units (run the heads trained
        /// on it with `eval --bf16`).
        #[arg(long)]
        bf16: bool,
        #[command(flatten)]
        noise: NoiseArgs,
    },
    /// Train the three heads end to end: export frames with the feature cache (resumable), then
    /// the PyTorch phases (egress, navigation predictor, posterior targets, generator) and the
    /// export of safetensors + JSON into `--out`.
    Train {
        /// Output folder of heads.safetensors / heads.json.
        #[arg(long, default_value = "weights")]
        out: PathBuf,
        /// Working folder (dataset shards, feature cache, checkpoints).
        #[arg(long, default_value = "train_work")]
        work: PathBuf,
        /// Training frames.
        #[arg(long, default_value_t = 12288)]
        frames: usize,
        /// Encoder checkpoint (default: the seeded stand-in, seed 0 — the weights are then
        /// labelled as trained against it).
        #[arg(long)]
        encoder: Option<PathBuf>,
        /// Seed of the dataset and of training.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The feature cache's encoder in bf16 on the CPU's matrix units (run the heads trained
        /// on it with `eval --bf16`).
        #[arg(long)]
        bf16: bool,
        /// Extra arguments for `python3 -m tinynav_training.train` (e.g. "--epochs-scale 0.1").
        #[arg(long, default_value = "", allow_hyphen_values = true)]
        train_args: String,
        /// Train in N processes on this machine with PyTorch's launcher (`torchrun
        /// --standalone`, DDP: gloo on the CPU, NCCL with GPUs); the checkpoints resume either
        /// way. Across machines, run the torchrun command of docs/SCALE.md.
        #[arg(long, default_value_t = 1)]
        nproc: u32,
    },
    /// Generate a scene and draw it from above (and optionally render a camera view).
    Scene {
        /// home, commercial, cluttered-easy or cluttered-hard.
        #[arg(long, default_value = "home")]
        family: String,
        /// Scene seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Top-down PNG.
        #[arg(long)]
        png: PathBuf,
        /// Also render the camera view of the first episode's start (RGB PNG beside depth).
        #[arg(long)]
        view: Option<PathBuf>,
    },
    /// Encode one image into patch tokens (grid_h × grid_w × 384) and write them as safetensors.
    Encode {
        /// Encoder weights (Depth-Anything-V2-Small HF or original layout, or a stand-in file):
        /// a path, or `hf:owner/name[@revision][/file]` from the Hugging Face cache (feature `hf`).
        #[arg(long)]
        weights: PathBuf,
        /// Input image (PNG or JPEG, RGB).
        #[arg(long)]
        image: PathBuf,
        /// Output safetensors file.
        #[arg(long)]
        out: PathBuf,
        /// Encoder input size WxH (multiples of 14); default: long side 224, aspect kept.
        #[arg(long)]
        size: Option<String>,
        /// Backend.
        #[arg(long, value_enum, default_value = "gpu")]
        backend: Backend,
        /// Also write the taps after blocks 2, 5, 8, 11.
        #[arg(long)]
        taps: bool,
        /// GPU backend: keep the matmul weights in f16 (needs SHADER_F16).
        #[arg(long)]
        f16: bool,
    },
    /// The navigator over a ROS 2 bag (MCAP): RGB and depth paired by stamp, odometry, the
    /// camera from CameraInfo; plans to CSV/JSON, panels, a Foxglove recording (`--mcap`).
    #[cfg(feature = "mcap")]
    Replay(replay::ReplayArgs),
    /// Soak: plan N frames in a loop (rendered views of a Home scene, odometry, contacts, and a
    /// bad frame now and then) and print the resident memory and the GPU buffers created over
    /// time — both must stay flat after warm-up.
    Soak {
        /// Frames to plan.
        #[arg(long, default_value_t = 1000)]
        frames: u64,
        /// Where the stages run.
        #[arg(long, value_enum, default_value = "cpu")]
        backend: Backend,
        /// Print a line every this many frames (default: frames / 20).
        #[arg(long)]
        every: Option<u64>,
        /// Heads weights (default: the shipped weights/heads.safetensors, JSON beside it).
        #[arg(long)]
        heads: Option<PathBuf>,
        /// CPU backend: the encoder in bf16 on the CPU's matrix units where it has them.
        #[arg(long)]
        bf16: bool,
    },
    /// Write seeded stand-in encoder weights in a real checkpoint layout.
    Standin {
        /// Output safetensors file.
        #[arg(long)]
        out: PathBuf,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Key layout.
        #[arg(long, value_enum, default_value = "hf")]
        layout: LayoutArg,
        /// Stored dtype.
        #[arg(long, value_enum, default_value = "f32")]
        dtype: DtypeArg,
    },
}

fn parse_size(s: &str) -> Result<InputSize> {
    let bad = || Error::InvalidInput {
        what: "--size",
        reason: format!("expected WxH, got {s:?}"),
    };
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    Ok(InputSize {
        width: w.trim().parse().map_err(|_| bad())?,
        height: h.trim().parse().map_err(|_| bad())?,
    })
}

fn write(path: &PathBuf, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|e| Error::Io {
        path: path.display().to_string(),
        source: e,
    })
}

/// An eval-style output folder: `png/` (created), `summary.md` and `results.json`.
pub(crate) fn write_report(
    out: &std::path::Path,
    md: &str,
    report: &impl serde::Serialize,
) -> Result<()> {
    std::fs::create_dir_all(out.join("png")).map_err(io_err(out))?;
    std::fs::write(out.join("summary.md"), md).map_err(io_err(out))?;
    let json = serde_json::to_string_pretty(report).map_err(|e| Error::InvalidInput {
        what: "report",
        reason: e.to_string(),
    })?;
    std::fs::write(out.join("results.json"), json).map_err(io_err(out))
}

pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |e| Error::Io {
        path: path.display().to_string(),
        source: e,
    }
}

/// Resident set size of this process (MiB), from /proc/self/statm; `None` elsewhere.
fn rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: f64 = s.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096.0 / (1024.0 * 1024.0))
}

/// `tinynav soak`: see [`Cmd::Soak`].
fn soak(
    frames: u64,
    backend: Backend,
    every: Option<u64>,
    heads: Option<PathBuf>,
    bf16: bool,
) -> Result<()> {
    use glam::Vec2;
    use tinynav::navigator::{ContactReport, Navigator, NavigatorConfig, Pose2};
    if frames == 0 {
        return Err(Error::config("--frames", "must be > 0"));
    }
    let every = every.unwrap_or((frames / 20).max(1)).max(1);
    let cfg = NavigatorConfig::default();
    let (enc, _) = EncoderWeights::load_or_standin(None, &EncoderConfig::vits())?;
    let (hp, hj) = heads_files(heads.as_deref())?;
    let hw = tinynav::heads::HeadsWeights::load(&hp, &hj)?;
    let ctx = match backend {
        Backend::Gpu => Some(Arc::new(GpuContext::new()?)),
        Backend::Cpu => None,
    };
    let mut nav = match &ctx {
        Some(c) => Navigator::new_gpu(c.clone(), enc, hw, cfg.clone(), Precision::F32)?,
        None => {
            let p = if bf16 {
                Precision::Bf16Weights
            } else {
                Precision::F32
            };
            Navigator::new_cpu_with_precision(enc, hw, cfg.clone(), p)?
        }
    };
    // Eight views of one Home scene from free poses, rendered once.
    let scene = Scene::generate(Family::Home, 1);
    let renderer = Renderer::new(cfg.geometry.camera);
    let c = (scene.min + scene.max) * 0.5;
    let mut views = Vec::new();
    for k in 0..64 {
        if views.len() == 8 {
            break;
        }
        let a = k as f32 * 2.399;
        let p = c + Vec2::new(a.cos(), a.sin()) * (0.5 + 0.15 * k as f32);
        if scene.clearance(p) > 0.5 {
            let pose = Pose2 {
                x: p.x,
                y: p.y,
                yaw: a,
            };
            views.push(renderer.render(&scene, pose));
        }
    }
    if views.is_empty() {
        return Err(Error::config("soak", "no free pose in the soak scene"));
    }
    let blind = vec![f32::NAN; views[0].depth.len()];
    let device = match &ctx {
        Some(_) => nav.encoder_backend(),
        None => format!(
            "{} ({} threads)",
            nav.encoder_backend(),
            rayon::current_num_threads()
        ),
    };
    out!("soak: {frames} frames on {device}, a line every {every}");
    out!(
        "| frame | RSS MiB | GPU buffers created | ms/frame (last {every}) | fallbacks | errors |"
    );
    out!("|---|---|---|---|---|---|");
    let buffers = || ctx.as_ref().map_or(0, |c| c.buffers_created());
    let (mut fallbacks, mut errors) = (0u64, 0u64);
    let mut t = Instant::now();
    // (RSS MiB, GPU buffers created) at the first report and after warm-up (two reports in).
    let mut first: Option<(f64, u64)> = None;
    let mut warm: Option<(f64, u64)> = None;
    let mut peak = 0.0f64;
    for i in 0..frames {
        let v = &views[(i % views.len() as u64) as usize];
        let a = i as f32 * 0.37;
        let goal = Vec2::new(4.0 + 2.0 * a.cos(), 2.0 * a.sin());
        let odom = Pose2 {
            x: 0.05 * i as f32,
            y: 0.0,
            yaw: 0.01 * i as f32,
        };
        let contact = if i % 97 == 3 {
            ContactReport::Ahead
        } else {
            ContactReport::None
        };
        // Every 50th frame a bad goal (refused), every 53rd a blind one (a stop).
        let (goal, depth) = match i {
            i if i % 50 == 49 => (Vec2::new(f32::NAN, 0.0), &v.depth),
            i if i % 53 == 52 => (goal, &blind),
            _ => (goal, &v.depth),
        };
        match nav.plan_with_odometry(&v.rgb, depth, goal, [0.3, 0.1], Some(odom), contact) {
            Ok(p) => fallbacks += u64::from(p.fallback),
            Err(_) => errors += 1,
        }
        if (i + 1) % every == 0 || i + 1 == frames {
            let rss = rss_mib().unwrap_or(f64::NAN);
            peak = peak.max(rss);
            let ms = t.elapsed().as_secs_f64() * 1e3 / every as f64;
            t = Instant::now();
            first.get_or_insert((rss, buffers()));
            if i + 1 >= every * 2 {
                warm.get_or_insert((rss, buffers()));
            }
            out!(
                "| {} | {rss:.1} | {} | {ms:.1} | {fallbacks} | {errors} |",
                i + 1,
                buffers()
            );
        }
    }
    let (r0, b0) = warm.or(first).unwrap_or((f64::NAN, 0));
    let (r1, b1) = (rss_mib().unwrap_or(f64::NAN), buffers());
    out!(
        "soak done: RSS {r0:.1} → {r1:.1} MiB after warm-up (peak {peak:.1}), GPU buffers created \
         {b0} → {b1}, {fallbacks} fallbacks, {errors} refused frames (expected {})",
        frames / 50
    );
    if b1 > b0 {
        return Err(Error::config(
            "soak",
            format!("{} GPU buffers were created after warm-up", b1 - b0),
        ));
    }
    Ok(())
}

/// Creates `dir` and checks a file can be written in it, before a long run that ends by writing
/// there.
/// A weights argument as a local file: an existing path as is, `hf:owner/name[@rev][/file]`
/// resolved in the Hugging Face cache (`default_file` when the spec names none).
pub(crate) fn weights_file(p: &std::path::Path, default_file: &str) -> Result<PathBuf> {
    tinynav::robot::hub::resolve(&p.to_string_lossy(), default_file)
}

/// A heads argument as its safetensors and JSON files (`None`: the shipped heads; `hf:` specs
/// take both files from the repo).
pub(crate) fn heads_files(p: Option<&std::path::Path>) -> Result<(PathBuf, PathBuf)> {
    match p {
        Some(p) => tinynav::robot::hub::resolve_heads(&p.to_string_lossy()),
        None => {
            let p = PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/weights/heads.safetensors"
            ));
            let j = p.with_extension("json");
            Ok((p, j))
        }
    }
}

/// The ViT-S encoder (`encoder`, else the seeded stand-in) and the heads (`heads`, else the
/// shipped ones), the heads checked against the encoder and their recorded setup unless allowed.
pub(crate) fn load_models(
    encoder: Option<&std::path::Path>,
    heads: Option<&std::path::Path>,
    allow_encoder_mismatch: bool,
    allow_heads_mismatch: bool,
) -> Result<(EncoderWeights, tinynav::heads::HeadsWeights)> {
    let (enc, identity) = EncoderWeights::load_or_standin(encoder, &EncoderConfig::vits())?;
    let (hp, hj) = heads_files(heads)?;
    let mut hw = tinynav::heads::HeadsWeights::load(&hp, &hj)?;
    if !allow_encoder_mismatch {
        hw.check_encoder(&identity)?;
    }
    if allow_heads_mismatch {
        hw.trained_for = Default::default();
    }
    Ok((enc, hw))
}

pub(crate) fn check_out_dir(dir: &std::path::Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let probe = dir.join(".tinynav-write-test");
    std::fs::write(&probe, b"").map_err(io_err(dir))?;
    std::fs::remove_file(&probe).map_err(io_err(&probe))
}

/// Refuses an output file that is one of the inputs (it would be overwritten), and checks its
/// folder exists, before the work.
fn check_out_file(out: &std::path::Path, inputs: &[&std::path::Path]) -> Result<()> {
    let canon = |p: &std::path::Path| std::fs::canonicalize(p).ok();
    if let Some(o) = canon(out)
        && let Some(i) = inputs.iter().find(|i| canon(i).as_ref() == Some(&o))
    {
        return Err(Error::config(
            "--out",
            format!(
                "{} is also an input ({}): it would be overwritten",
                out.display(),
                i.display()
            ),
        ));
    }
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(p) = parent
        && !p.is_dir()
    {
        return Err(Error::config(
            "--out",
            format!("folder {} does not exist", p.display()),
        ));
    }
    Ok(())
}

fn progress_bar(total: u64, what: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(total);
    pb.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{what} [{{elapsed_precise}}] {{bar:40}} {{pos}}/{{len}} (eta {{eta}})"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    pb
}

/// Pixels per metre so that a top-down picture is about 640 px wide.
fn png_scale(scene: &Scene) -> f32 {
    (640.0 / (scene.max.x - scene.min.x + 1.0)).clamp(10.0, 60.0)
}

/// The frozen encoder for a feature cache, with its identity: `standin-vits14-seed0` or the
/// checkpoint file's FNV-1a 64 hash.
fn feature_encoder(
    encoder: &Option<PathBuf>,
    cfg: &tinynav::sim::dataset::DatasetConfig,
    bf16: bool,
) -> Result<tinynav::sim::dataset::FeatureEncoder> {
    let ec = EncoderConfig::vits();
    let file = encoder
        .as_deref()
        .map(|e| weights_file(e, "model.safetensors"))
        .transpose()?;
    let (w, identity) = EncoderWeights::load_or_standin(file.as_deref(), &ec)?;
    let cam = cfg.geometry.camera.intrinsics;
    let size = InputSize::for_image(cam.width as usize, cam.height as usize, 224, ec.patch)?;
    Ok(tinynav::sim::dataset::FeatureEncoder {
        encoder: tinynav::encoder::cpu::CpuEncoder::with_precision(
            std::sync::Arc::new(w),
            if bf16 {
                tinynav::encoder::Precision::Bf16Weights
            } else {
                tinynav::encoder::Precision::F32
            },
        )?,
        size,
        identity,
    })
}

fn export_dataset(
    cfg: &tinynav::sim::dataset::DatasetConfig,
    out: &std::path::Path,
    fe: Option<&tinynav::sim::dataset::FeatureEncoder>,
    part: Option<tinynav::sim::shard::Shard>,
) -> Result<()> {
    let bar = progress_bar(cfg.frames as u64, "frames");
    let m = tinynav::sim::dataset::export_shard(cfg, out, fe, part, &|d, n| {
        bar.set_length(n as u64);
        bar.set_position(d as u64)
    })?;
    bar.finish();
    note!(
        "wrote {} frames in {} shards ({} walk labels, the rest turn labels) from {} training \
         scenes to {} in {:.1} s ({:.1} frames/s){}",
        m.frames,
        m.shards.len(),
        m.with_walk_label,
        m.scenes.len(),
        out.display(),
        m.wall_s,
        m.frames_per_s,
        m.encoder
            .as_ref()
            .map(|e| format!(", features of {e}"))
            .unwrap_or_default()
    );
    Ok(())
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

/// `eval --mcap`: a recorder shared by the episodes' planners, and the hook factory that feeds
/// it. Steps are stamped `k / replan_hz` seconds (one timeline over all episodes).
#[cfg(feature = "mcap")]
#[allow(clippy::type_complexity)]
fn recording_hook(
    path: &std::path::Path,
    replan_hz: f32,
) -> Result<(
    Arc<
        std::sync::Mutex<
            Option<tinynav::robot::record::McapRecorder<std::io::BufWriter<std::fs::File>>>,
        >,
    >,
    HookFactory,
)> {
    use std::sync::atomic::{AtomicU64, Ordering};
    use tinynav::robot::record::{McapRecorder, RecordStep};
    let rec = Arc::new(std::sync::Mutex::new(Some(McapRecorder::create(path)?)));
    let step = Arc::new(AtomicU64::new(0));
    let dt_ns = (1e9 / replan_hz.max(1e-3) as f64) as u64;
    let r2 = rec.clone();
    let hook: HookFactory = Arc::new(move || {
        let (rec, step) = (r2.clone(), step.clone());
        Box::new(move |obs, plan, cfg| {
            let k = step.fetch_add(1, Ordering::Relaxed);
            let mut g = rec
                .lock()
                .map_err(|_| Error::config("--mcap", "the recorder failed"))?;
            match g.as_mut() {
                Some(r) => r.record(&RecordStep {
                    time_ns: k * dt_ns,
                    camera: &cfg.geometry.camera,
                    grid: &cfg.geometry.grid,
                    rgb: obs.rgb,
                    depth: obs.depth,
                    plan,
                    pose: Some(obs.pose),
                }),
                None => Ok(()),
            }
        })
    });
    Ok((rec, hook))
}

/// Makes a [`tinynav::sim::baselines::PlanHook`] for each tinynav planner an evaluation creates
/// (`eval --mcap` records through it).
type HookFactory = Arc<dyn Fn() -> tinynav::sim::baselines::PlanHook + Send + Sync>;

fn make_planner(
    planner: PlannerArg,
    opts: &PlannerOpts,
    hook: Option<HookFactory>,
) -> Result<Box<PlannerFactory>> {
    // The benchmark's diagnostics (candidate spread, mixed accept/reject), recording and panels
    // read the candidates and grids.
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
    if opts.depth_median {
        nav_cfg.geometry.depth_filter = tinynav::geometry::DepthFilter::Median3;
    }
    nav_cfg.geometry.occupancy.min_points = opts.min_points;
    nav_cfg.geometry.validate()?;
    nav_cfg.validate()?;
    let geometry = nav_cfg.geometry;
    // A* keeps the paper's single-frame map unless the flag asks for the memory.
    let astar_memory = opts.obstacle_frames.unwrap_or(0);
    use tinynav::sim::baselines::{
        AstarCostmap, Dwa, FrontierExplorer, NavigatorPlanner, Oracle, StraightLine,
    };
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
        PlannerArg::Tinynav => {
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
            let inputs = hw.inputs;
            let ablated: Vec<&str> = [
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
            .collect();
            if !ablated.is_empty() {
                name = format!("{name}, ablation: {}", ablated.join(", "));
            }
            // Settings off their defaults go in the name too, so `tinynav merge` refuses shards
            // of differently configured runs and the tables say what ran.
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
            if (nav_cfg.refine_clearance, nav_cfg.refine_iters)
                != (d.refine_clearance, d.refine_iters)
            {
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
            if nav_cfg.geometry.depth_filter != d.geometry.depth_filter {
                set.push("depth median".into());
            }
            if nav_cfg.geometry.occupancy.min_points != d.geometry.occupancy.min_points {
                set.push(format!(
                    "min points {}",
                    nav_cfg.geometry.occupancy.min_points
                ));
            }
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
            Box::new(move || {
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
            })
        }
    })
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Eval {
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
            opts,
            serial,
            noise,
            #[cfg(feature = "mcap")]
            mcap,
        } => {
            let mut suite = Suite::named(&suite)?;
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
            let shard = shard
                .as_deref()
                .map(tinynav::sim::shard::Shard::parse)
                .transpose()?;
            if let Some(sh) = shard {
                suite = sh.of(&suite)?;
            }
            let cfg = RunConfig {
                replan_hz,
                noise: noise.noise(),
                record_plans: png > 0 || png_failures > 0,
                ..Default::default()
            };
            #[cfg(feature = "mcap")]
            let (recorder, hook) = match &mcap {
                None => (None, None),
                Some(path) => {
                    if planner != PlannerArg::Tinynav {
                        return Err(Error::config("--mcap", "records the tinynav planner"));
                    }
                    let (rec, hook) = recording_hook(path, replan_hz)?;
                    (Some(rec), Some(hook))
                }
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
            if let (Some(rec), Some(path)) = (recorder, &mcap) {
                let rec = rec
                    .lock()
                    .map_err(|_| Error::config("--mcap", "the recorder failed"))?
                    .take();
                if let Some(rec) = rec {
                    let steps = rec.steps();
                    rec.finish()?;
                    out!("recorded {steps} replanning steps to {}", path.display());
                }
            }
            let md = report.markdown();
            write_report(&out, &md, &report)?;
            let planner_tag = report.planner.split(' ').next().unwrap_or("planner");
            for fam in Family::ALL {
                let of_fam = || report.episodes.iter().filter(|r| r.episode.family == fam);
                let firsts = of_fam().take(png).map(|r| ("", r));
                let failures = of_fam().filter(|r| !r.success).take(png_failures);
                for (prefix, r) in firsts.chain(failures.map(|r| ("fail_", r))) {
                    let scene = Scene::generate(r.episode.family, r.episode.scene_seed);
                    let mut c = Canvas::scene(&scene, png_scale(&scene));
                    c.plans(r);
                    c.episode(r, cfg.success);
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
            out!("{md}");
            out!("wrote {}/summary.md, results.json, png/", out.display());
        }
        Cmd::Chart { runs, out, title } => {
            let mut series = Vec::new();
            let mut groups: Vec<String> = Vec::new();
            for dir in &runs {
                let path = dir.join("results.json");
                let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
                let r: tinynav::sim::SuiteReport =
                    serde_json::from_str(&text).map_err(|e| Error::InvalidInput {
                        what: "eval results.json",
                        reason: format!("{}: {e}", path.display()),
                    })?;
                let mut names: Vec<String> = r
                    .families
                    .iter()
                    .map(|(f, _)| f.name().to_string())
                    .collect();
                names.push("overall".into());
                if groups.is_empty() {
                    groups = names;
                } else if groups != names {
                    return Err(Error::config(
                        "chart",
                        format!("{} has other families than the first run", dir.display()),
                    ));
                }
                let mut vals: Vec<f32> = r.families.iter().map(|(_, m)| m.sr).collect();
                vals.push(r.overall.sr);
                series.push((r.planner.clone(), vals));
            }
            let svg = tinynav::sim::draw::bar_chart_svg(&title, "SR %", &groups, &series);
            std::fs::write(&out, svg).map_err(io_err(&out))?;
            out!("wrote {}", out.display());
        }
        Cmd::Dataset {
            frames,
            out,
            shard_size,
            part,
            seed,
            features,
            encoder,
            no_images,
            bf16,
            noise,
        } => {
            let part = part
                .as_deref()
                .map(tinynav::sim::shard::Shard::parse)
                .transpose()?;
            let cfg = tinynav::sim::dataset::DatasetConfig {
                frames,
                shard_size,
                seed,
                noise: noise.noise(),
                store_images: !no_images,
                ..Default::default()
            };
            let fe = if features || no_images {
                Some(feature_encoder(&encoder, &cfg, bf16)?)
            } else {
                None
            };
            export_dataset(&cfg, &out, fe.as_ref(), part)?;
        }
        Cmd::Train {
            out,
            work,
            frames,
            encoder,
            seed,
            bf16,
            train_args,
            nproc,
        } => {
            if nproc == 0 {
                return Err(Error::config("--nproc", "must be ≥ 1"));
            }
            let t0 = std::time::Instant::now();
            let cfg = tinynav::sim::dataset::DatasetConfig {
                frames,
                shard_size: 512,
                seed,
                store_images: false,
                ..Default::default()
            };
            let fe = feature_encoder(&encoder, &cfg, bf16)?;
            let data = work.join("data");
            note!("== phase 1/2: frames + feature cache ({}) ==", fe.identity);
            export_dataset(&cfg, &data, Some(&fe), None)?;
            let t_data = t0.elapsed().as_secs_f64();
            note!(
                "== phase 2/2: PyTorch training (python3 -m tinynav_training.train{}) ==",
                if nproc > 1 {
                    format!(", {nproc} processes under torchrun")
                } else {
                    String::new()
                }
            );
            let mut py = std::process::Command::new("python3");
            if nproc > 1 {
                py.args(["-m", "torch.distributed.run", "--standalone"])
                    .arg(format!("--nproc-per-node={nproc}"));
            }
            let status = py
                .args(["-m", "tinynav_training.train", "--data"])
                .arg(&data)
                .arg("--work")
                .arg(work.join("train"))
                .arg("--out")
                .arg(&out)
                .args(["--seed", &seed.to_string()])
                .args(["--data-wall-s", &format!("{t_data:.1}")])
                .arg("--loss-png")
                .arg(out.join("training_losses.png"))
                .args(train_args.split_whitespace())
                .status()
                .map_err(|e| Error::Io {
                    path: "python3".into(),
                    source: e,
                })?;
            if !status.success() {
                return Err(Error::config(
                    "train",
                    format!(
                        "the PyTorch phase failed ({status}); finished phases are kept, rerun to resume"
                    ),
                ));
            }
            note!(
                "trained heads in {} ({:.1} min in all, frames + cache {:.1} min)",
                out.display(),
                t0.elapsed().as_secs_f64() / 60.0,
                t_data / 60.0
            );
        }
        Cmd::Scene {
            family,
            seed,
            png,
            view,
        } => {
            let fam = Family::parse(&family)?;
            let scene = Scene::generate(fam, seed);
            let spec = RobotSpec::default();
            let map = TrueMap::new(&scene, tinynav::sim::bench::MAP_RES);
            let mut c = Canvas::scene(&scene, png_scale(&scene));
            let ep = Episode::sample(&scene, &map, 0, fam.goal_range(), &spec);
            if let Some(e) = &ep {
                c.polyline(&e.reference, [40, 170, 60]);
                c.disc(glam::Vec2::new(e.start.x, e.start.y), 0.25, [40, 80, 220]);
                c.disc(e.goal, 0.15, [220, 30, 30]);
            }
            c.save(&png)?;
            out!(
                "{} scene, seed {seed}: {:.1} × {:.1} m, {} obstacles → {}",
                fam.name(),
                scene.max.x - scene.min.x,
                scene.max.y - scene.min.y,
                scene.obstacles.len(),
                png.display()
            );
            if let (Some(view), Some(e)) = (view, ep) {
                let cam = tinynav::geometry::Camera::default();
                let r = Renderer::new(cam);
                let t0 = Instant::now();
                let f = r.render(&scene, e.start.into());
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
                let mut img = image::RgbImage::new(2 * w, h);
                for y in 0..h {
                    for x in 0..w {
                        let i = (y * w + x) as usize;
                        img.put_pixel(
                            x,
                            y,
                            image::Rgb([f.rgb[3 * i], f.rgb[3 * i + 1], f.rgb[3 * i + 2]]),
                        );
                        let d = f.depth[i];
                        let g = if d.is_finite() {
                            (255.0 * (1.0 - (d / 10.0).min(1.0))) as u8
                        } else {
                            0
                        };
                        img.put_pixel(w + x, y, image::Rgb([g, g, g]));
                    }
                }
                img.save(&view)?;
                out!(
                    "camera view at the first episode's start ({ms:.1} ms) → {}",
                    view.display()
                );
            }
        }
        #[cfg(feature = "mcap")]
        Cmd::Replay(args) => replay::replay(args)?,
        Cmd::Merge(args) => merge::merge(args)?,
        Cmd::Soak {
            frames,
            backend,
            every,
            heads,
            bf16,
        } => soak(frames, backend, every, heads, bf16)?,
        Cmd::Standin {
            out,
            seed,
            layout,
            dtype,
        } => {
            let cfg = EncoderConfig::vits();
            let w = EncoderWeights::standin(&cfg, seed)?;
            let layout = match layout {
                LayoutArg::Hf => Layout::HfBackbone,
                LayoutArg::Bare => Layout::HfBare,
                LayoutArg::Original => Layout::Original,
            };
            let dt = match dtype {
                DtypeArg::F32 => Dtype::F32,
                DtypeArg::F16 => Dtype::F16,
                DtypeArg::Bf16 => Dtype::BF16,
            };
            write(&out, &w.to_safetensors(layout, dt)?)?;
            out!(
                "wrote stand-in ViT-S weights (seed {seed}, {layout:?}, {dt:?}, {} params) to {}",
                cfg.parameter_count(),
                out.display()
            );
        }
        Cmd::Encode {
            weights,
            image,
            out,
            size,
            backend,
            taps,
            f16,
        } => {
            let weights = weights_file(&weights, "model.safetensors")?;
            check_out_file(&out, &[&weights, &image])?;
            if f16 && backend == Backend::Cpu {
                return Err(Error::config(
                    "--f16",
                    "f16 weights are a GPU-backend option (add --backend gpu); the CPU backend \
                     runs f32",
                ));
            }
            let cfg = EncoderConfig::vits();
            let w = EncoderWeights::load(&weights, &cfg)?;
            let (img, iw, ih) = tinynav::frames::load_rgb(&image)?;
            let (iw, ih) = (iw as usize, ih as usize);
            let size = match size {
                Some(s) => parse_size(&s)?,
                None => InputSize::for_image(iw, ih, 224, cfg.patch)?,
            };
            size.validate(cfg.patch)?;
            let t0 = Instant::now();
            let (o, name) = match backend {
                Backend::Cpu => (
                    CpuEncoder::new(Arc::new(w))?.encode_rgb(&img, iw, ih, size)?,
                    "cpu".to_string(),
                ),
                Backend::Gpu => {
                    let ctx = Arc::new(GpuContext::new()?);
                    let e = GpuEncoder::new(
                        ctx.clone(),
                        &w,
                        size,
                        GpuEncoderOptions {
                            src: Some((iw, ih)),
                            precision: if f16 {
                                Precision::F16Weights
                            } else {
                                Precision::F32
                            },
                            profile: false,
                        },
                    )?;
                    (e.encode_rgb(&img)?.0, format!("gpu: {}", ctx.describe()))
                }
            };
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            let (gh, gw) = o.grid;
            let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = vec![(
                "tokens".into(),
                vec![gh, gw, cfg.dim],
                bytemuck::cast_slice(&o.tokens).to_vec(),
            )];
            if taps {
                for (i, t) in cfg.taps.iter().zip(&o.taps) {
                    bufs.push((
                        format!("tap.{i}"),
                        vec![gh, gw, cfg.dim],
                        bytemuck::cast_slice(t).to_vec(),
                    ));
                }
            }
            let views: Vec<(String, TensorView<'_>)> = bufs
                .iter()
                .map(|(k, s, b)| TensorView::new(Dtype::F32, s.clone(), b).map(|v| (k.clone(), v)))
                .collect::<std::result::Result<_, _>>()
                .map_err(|e| Error::Weights {
                    what: "output".into(),
                    reason: e.to_string(),
                })?;
            let meta: HashMap<String, String> = [
                ("weights", weights.display().to_string()),
                ("image", image.display().to_string()),
                ("input_size", format!("{}x{}", size.width, size.height)),
                ("backend", name.clone()),
                (
                    "encoder",
                    "dinov2-vits14 (depth-anything-v2-small layout)".into(),
                ),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
            let bytes =
                safetensors::tensor::serialize(views, Some(meta)).map_err(|e| Error::Weights {
                    what: "output".into(),
                    reason: e.to_string(),
                })?;
            write(&out, &bytes)?;
            out!(
                "encoded {} ({iw}×{ih} → {}×{}, grid {gh}×{gw}) on {name} in {ms:.1} ms → {}",
                image.display(),
                size.width,
                size.height,
                out.display()
            );
        }
    }
    Ok(())
}

fn main() {
    let code = match run(Cli::parse()).and_then(|()| {
        use std::io::Write as _;
        std::io::stdout().flush().map_err(|e| Error::Io {
            path: "stdout".into(),
            source: e,
        })
    }) {
        Ok(()) => 0,
        Err(e) => {
            note!("tinynav: {e}");
            1
        }
    };
    std::process::exit(code);
}
