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

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use clap::{Parser, Subcommand, ValueEnum};
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, Precision};
use tinynav::gpu::GpuContext;
use tinynav::sim::render::Renderer;
use tinynav::sim::{Family, Scene};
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

mod data;
mod encode;
mod eval;
mod merge;
#[cfg(feature = "mcap")]
mod replay;
mod scene;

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

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum Backend {
    Gpu,
    Cpu,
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
    Eval(Box<eval::EvalArgs>),
    /// Merge the output folders of `eval --shard K/N` runs into one (refuses mismatched,
    /// overlapping or missing shards).
    Merge(merge::MergeArgs),
    /// A grouped bar chart (SVG) of SR per family from `eval` output folders.
    Chart(scene::ChartArgs),
    /// Export training frames from the training scenes (sharded safetensors + manifest.json).
    Dataset(data::DatasetArgs),
    /// Train the three heads end to end: export frames with the feature cache (resumable), then
    /// the PyTorch phases (egress, navigation predictor, posterior targets, generator) and the
    /// export of safetensors + JSON into `--out`.
    Train(data::TrainArgs),
    /// Generate a scene and draw it from above (and optionally render a camera view).
    Scene(scene::SceneArgs),
    /// Encode one image into patch tokens (grid_h × grid_w × 384) and write them as safetensors.
    Encode(encode::EncodeArgs),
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
    Standin(encode::StandinArgs),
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

/// The soak's navigator (and the GPU context it runs on, to count buffers).
fn soak_navigator(
    cfg: &tinynav::navigator::NavigatorConfig,
    backend: Backend,
    heads: Option<&std::path::Path>,
    bf16: bool,
) -> Result<(Option<Arc<GpuContext>>, tinynav::navigator::Navigator)> {
    use tinynav::navigator::Navigator;
    let (enc, _) = EncoderWeights::load_or_standin(None, &EncoderConfig::vits())?;
    let (hp, hj) = heads_files(heads)?;
    let hw = tinynav::heads::HeadsWeights::load(&hp, &hj)?;
    let ctx = match backend {
        Backend::Gpu => Some(Arc::new(GpuContext::new()?)),
        Backend::Cpu => None,
    };
    let nav = match &ctx {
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
    Ok((ctx, nav))
}

/// Eight views of one Home scene from free poses, rendered once.
fn soak_views(
    cfg: &tinynav::navigator::NavigatorConfig,
) -> Result<Vec<tinynav::sim::render::Frame>> {
    use glam::Vec2;
    use tinynav::navigator::Pose2;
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
    Ok(views)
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
    use tinynav::navigator::{ContactReport, NavigatorConfig, Pose2};
    if frames == 0 {
        return Err(Error::config("--frames", "must be > 0"));
    }
    let every = every.unwrap_or((frames / 20).max(1)).max(1);
    let cfg = NavigatorConfig::default();
    let (ctx, mut nav) = soak_navigator(&cfg, backend, heads.as_deref(), bf16)?;
    let views = soak_views(&cfg)?;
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

/// Creates `dir` and checks a file can be written in it, before a long run that ends by writing
/// there.
/// `--mcap PATH` / `--live HOST:PORT` (eval, replay): one recorder with the file, the live view
/// (its address said), both, or `None` when neither was asked for.
#[cfg(feature = "mcap")]
pub(crate) fn open_recorder(
    path: Option<&std::path::Path>,
    live: Option<&str>,
) -> Result<Option<tinynav::robot::record::Recorder>> {
    use tinynav::robot::record::Recorder;
    if path.is_none() && live.is_none() {
        return Ok(None);
    }
    let mut rec: Recorder = Recorder::new();
    if let Some(p) = path {
        rec = rec.with_file(p)?;
    }
    #[cfg(feature = "live")]
    if let Some(addr) = live {
        rec = rec.with_live(addr)?;
        if let Some(l) = rec.live() {
            note!("live view: {} (Foxglove: Open connection)", l.url());
        }
    }
    #[cfg(not(feature = "live"))]
    if live.is_some() {
        return Err(Error::config("--live", "needs the `live` feature"));
    }
    Ok(Some(rec))
}

/// Closes a recorder from [`open_recorder`] (the file's summary written) and says what went where.
#[cfg(feature = "mcap")]
pub(crate) fn close_recorder(
    rec: tinynav::robot::record::Recorder,
    path: Option<&std::path::Path>,
) -> Result<()> {
    let steps = rec.steps();
    #[cfg(feature = "live")]
    let live = rec.live().is_some();
    rec.finish()?;
    if let Some(p) = path {
        out!("recorded {steps} replanning steps to {}", p.display());
    }
    #[cfg(feature = "live")]
    if live {
        out!("streamed {steps} replanning steps live");
    }
    Ok(())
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

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Eval(args) => eval::eval(*args)?,
        Cmd::Chart(args) => scene::chart(args)?,
        Cmd::Dataset(args) => data::dataset(args)?,
        Cmd::Train(args) => data::train(args)?,
        Cmd::Scene(args) => scene::scene(args)?,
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
        Cmd::Standin(args) => encode::standin(args)?,
        Cmd::Encode(args) => encode::encode(args)?,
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
