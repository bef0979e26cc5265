//! `tinynav replay`: the navigator over a ROS 2 bag (see [`ReplayArgs`]).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::Vec2;
use tinynav::encoder::Precision;
use tinynav::geometry::Camera;
use tinynav::gpu::GpuContext;
use tinynav::navigator::panel::plan_panel;
use tinynav::navigator::{ContactReport, Navigator, NavigatorConfig, Plan, Pose2};
use tinynav::robot::msgs::goal_in_robot_frame;
use tinynav::robot::record::{RecordStep, Recorder};
use tinynav::robot::replay::{Bag, BagFrame, ReplayConfig, ReplayEvent};
use tinynav::{Error, Result};

use crate::Backend;

/// Arguments of `tinynav replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The bag: an `.mcap` file or a rosbag2 folder holding one.
    pub bag: PathBuf,
    /// Colour topic (sensor_msgs/msg/Image rgb8/bgr8/rgba8/bgra8, or CompressedImage).
    #[arg(long)]
    pub rgb: String,
    /// Depth topic (sensor_msgs/msg/Image 16UC1 mm or 32FC1 m, registered to the colour camera).
    #[arg(long)]
    pub depth: String,
    /// Odometry topic (nav_msgs/msg/Odometry): with it the goal is a point in the odometry frame.
    #[arg(long)]
    pub odom: Option<String>,
    /// CameraInfo topic for the intrinsics (default: `camera_info` beside the colour topic when
    /// the bag has it, else the default 640×360 camera).
    #[arg(long)]
    pub camera_info: Option<String>,
    /// Goal `x,y` (m): in the odometry frame with `--odom`, else in the robot frame.
    #[arg(long)]
    pub goal: String,
    /// Camera height above the ground (m; from your TF tree).
    #[arg(long, default_value_t = 0.45)]
    pub camera_height: f32,
    /// Camera pitch, degrees, positive looking down.
    #[arg(long, default_value_t = 0.0)]
    pub camera_pitch_deg: f32,
    /// Camera forward offset from the robot centre (m).
    #[arg(long, default_value_t = 0.0)]
    pub camera_forward: f32,
    /// RGB and depth stamps further apart than this (ms) are not a pair.
    #[arg(long, default_value_t = 20.0)]
    pub tolerance_ms: f64,
    /// Stop after this many paired frames (planned, or skipped with a reason); the rest of the
    /// bag is not read.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Output folder: plans.csv, plans.jsonl, skipped.txt and a panel PNG every `--panel-every`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A panel every N planned frames (0 = none).
    #[arg(long, default_value_t = 10)]
    pub panel_every: usize,
    /// Record every planned frame for Foxglove (MCAP, Foxglove schemas).
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// Stream every planned frame to the Foxglove app while the replay goes (the recording's
    /// topics; a WebSocket server on host:port, e.g. 127.0.0.1:8765).
    #[cfg(feature = "live")]
    #[arg(long, value_name = "HOST:PORT")]
    pub live: Option<String>,
    /// Encoder weights: a path or hf:owner/name (default: the seeded stand-in).
    #[arg(long)]
    pub encoder: Option<String>,
    /// Heads weights: a path (JSON beside it) or hf:owner/name (default: the shipped heads).
    #[arg(long)]
    pub heads: Option<String>,
    /// Run heads next to an encoder other than the one they were trained on.
    #[arg(long)]
    pub allow_encoder_mismatch: bool,
    /// Run heads with a camera, grid or sampler other than the ones they were trained for (a
    /// bag's camera usually differs from the simulator's).
    #[arg(long)]
    pub allow_heads_mismatch: bool,
    /// Where the stages run.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    /// CPU backend: the encoder's linear layers in bf16 on the CPU's matrix units.
    #[arg(long)]
    pub bf16: bool,
}

/// Runs `tinynav replay`.
pub fn replay(a: ReplayArgs) -> Result<()> {
    let goal = parse_goal(&a.goal)?;
    if !(a.tolerance_ms.is_finite() && a.tolerance_ms >= 0.0) {
        return Err(Error::config("--tolerance-ms", "must be ≥ 0"));
    }
    let bag = Bag::open(&a.bag)?;
    if let Some(out) = &a.out {
        crate::check_out_dir(out)?;
    }
    let cam = replay_camera(&a, &bag)?;
    let mut cfg = NavigatorConfig::default();
    cfg.geometry.camera = cam;
    // The recording and the panels draw the grids and candidates.
    cfg.plan_detail = true;
    let mut nav = build_navigator(&a, cfg)?;
    note!("navigator: {}", nav.encoder_backend());

    let mut rc = ReplayConfig::new(&a.rgb, &a.depth);
    rc.odom_topic = a.odom.clone();
    rc.tolerance_ns = (a.tolerance_ms * 1e6) as i64;
    // Reading stops there too: the rest of the bag is neither decoded nor counted.
    rc.max_frames = a.max_frames;
    let mut sinks = Sinks {
        files: a.out.as_deref().map(PlanFiles::create).transpose()?,
        rec: crate::open_recorder(a.mcap.as_deref(), live_addr(&a))?,
        panels: a.out.clone().filter(|_| a.panel_every > 0),
        panel_every: a.panel_every,
        camera: cam,
        planned: 0,
        skipped: 0,
        fallbacks: 0,
    };
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let stop = std::cell::Cell::new(false);
    let stats = bag.replay(&rc, |ev| {
        if stop.get() {
            return Ok(());
        }
        let f = match ev {
            ReplayEvent::Skipped(s) => {
                let at = s
                    .stamp
                    .map(|t| format!(" at {} ns", t.as_nanos()))
                    .unwrap_or_default();
                return sinks.skip(format!("{}{at}: {}", s.topic, s.reason));
            }
            ReplayEvent::Frame(f) => f,
        };
        let stamp = f.stamp.as_nanos();
        if (f.width, f.height) != (w, h) {
            return sinks.skip(format!(
                "frame {} at {stamp} ns: {}×{} but the camera is {w}×{h} (CameraInfo or \
                 --camera-info)",
                f.index, f.width, f.height
            ));
        }
        let pose = f.odom.as_ref().map(|o| o.pose2());
        let velocity = f.odom.as_ref().map(|o| o.velocity()).unwrap_or([0.0; 2]);
        let g = goal_in_robot_frame(goal, pose);
        match nav.plan_with_odometry(&f.rgb, &f.depth, g, velocity, pose, ContactReport::None) {
            Ok(plan) => sinks.plan(nav.config(), &f, g, pose, velocity, &plan)?,
            Err(e) => {
                return sinks.skip(format!("frame {} at {stamp} ns: not planned: {e}", f.index));
            }
        }
        if a.max_frames.is_some_and(|m| sinks.planned >= m) {
            stop.set(true);
        }
        Ok(())
    })?;
    let (planned, skipped, fallbacks) = (sinks.planned, sinks.skipped, sinks.fallbacks);
    if let Some(files) = sinks.files {
        files.flush()?;
    }
    if let Some(r) = sinks.rec {
        crate::close_recorder(r, a.mcap.as_deref())?;
    }
    out!(
        "replay: {} messages, {} frames paired, {planned} planned ({fallbacks} fallback), {skipped} skipped, {} depth images unpaired",
        stats.messages,
        stats.frames,
        stats.unpaired_depth
    );
    if let Some(out) = &a.out {
        out!(
            "wrote {}/plans.csv, plans.jsonl, skipped.txt",
            out.display()
        );
    }
    Ok(())
}

/// Where a replay's frames go: the `--out` files and panels, the `--mcap` recording, and the
/// counts of the summary line.
struct Sinks {
    files: Option<PlanFiles>,
    /// `--mcap` and `--live`: the recording's file, its live view, or both.
    rec: Option<Recorder>,
    /// `--out` when panels are drawn.
    panels: Option<PathBuf>,
    panel_every: usize,
    camera: Camera,
    planned: usize,
    skipped: usize,
    fallbacks: usize,
}

impl Sinks {
    /// A skipped message or frame: counted, noted, and a line of skipped.txt.
    fn skip(&mut self, line: String) -> Result<()> {
        self.skipped += 1;
        note!("skipped: {line}");
        match &mut self.files {
            Some(f) => f.skipped(&line),
            None => Ok(()),
        }
    }

    /// A planned frame: counted, written, drawn every `panel_every` and recorded.
    fn plan(
        &mut self,
        cfg: &NavigatorConfig,
        f: &BagFrame,
        g: Vec2,
        pose: Option<Pose2>,
        velocity: [f32; 2],
        plan: &Plan,
    ) -> Result<()> {
        let stamp = f.stamp.as_nanos();
        self.planned += 1;
        self.fallbacks += plan.fallback as usize;
        if let Some(files) = &mut self.files {
            files.plan(f.index, stamp, g, pose, velocity, plan)?;
        }
        if let Some(out) = &self.panels
            && (self.planned - 1).is_multiple_of(self.panel_every)
        {
            let p = out.join(format!("panel_{:05}.png", f.index));
            plan_panel(cfg, &f.rgb, plan, Some(g)).save(&p)?;
        }
        let step = RecordStep {
            time_ns: stamp.max(0) as u64,
            camera: &self.camera,
            grid: &cfg.geometry.grid,
            rgb: &f.rgb,
            depth: &f.depth,
            plan,
            pose,
        };
        if let Some(r) = &mut self.rec {
            r.record(&step)?;
        }
        Ok(())
    }
}

/// `--goal x,y` (m).
fn parse_goal(text: &str) -> Result<Vec2> {
    let goal: Vec<f32> = text
        .split(',')
        .map(|s| s.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| Error::config("--goal", format!("x,y in metres, got {:?}", text)))?;
    let [gx, gy] = goal[..] else {
        return Err(Error::config(
            "--goal",
            format!("x,y in metres, got {:?}", text),
        ));
    };
    Ok(Vec2::new(gx, gy))
}

/// The bag's camera: CameraInfo (explicit, or beside the colour topic; a bad message is skipped
/// with its reason, the first good one used), else the default one; the mounting from the
/// arguments.
fn replay_camera(a: &ReplayArgs, bag: &Bag) -> Result<Camera> {
    let mut cam = Camera::default();
    let info_topic = a.camera_info.clone().or_else(|| {
        let sibling = match a.rgb.rsplit_once('/') {
            Some((ns, _)) => format!("{ns}/camera_info"),
            None => "camera_info".into(),
        };
        bag.topics()
            .iter()
            .any(|t| t.topic == sibling)
            .then_some(sibling)
    });
    let info = match &info_topic {
        Some(t) => {
            let (ci, skipped) = bag.camera_info_reporting(t)?;
            for s in skipped {
                note!("skipped: {}: {}", s.topic, s.reason);
            }
            ci
        }
        None => None,
    };
    match &info_topic {
        Some(t) => match info {
            Some(ci) => {
                cam.intrinsics = ci.intrinsics()?;
                note!(
                    "camera: {t}: {}×{}, fx {:.1} fy {:.1} cx {:.1} cy {:.1}{}",
                    cam.intrinsics.width,
                    cam.intrinsics.height,
                    cam.intrinsics.fx,
                    cam.intrinsics.fy,
                    cam.intrinsics.cx,
                    cam.intrinsics.cy,
                    if ci.is_distorted() {
                        " (distortion not modelled: replay rectified images)"
                    } else {
                        ""
                    }
                );
            }
            None => {
                if a.camera_info.is_some() {
                    return Err(Error::config(
                        "--camera-info",
                        format!("no CameraInfo message on {t}"),
                    ));
                }
            }
        },
        None => note!("camera: no CameraInfo, the default 640×360 camera (HFOV 67.8°)"),
    }
    cam.extrinsics.height = a.camera_height;
    cam.extrinsics.pitch = a.camera_pitch_deg.to_radians();
    cam.extrinsics.forward_offset = a.camera_forward;
    Ok(cam)
}

/// `--out`'s files: plans.csv, plans.jsonl and skipped.txt.
struct PlanFiles {
    csv: std::io::BufWriter<std::fs::File>,
    jsonl: std::io::BufWriter<std::fs::File>,
    skipped: std::io::BufWriter<std::fs::File>,
}

impl PlanFiles {
    /// Creates the three files in `out`, the CSV with its header.
    fn create(out: &Path) -> Result<Self> {
        let open = |name: &str| -> Result<std::io::BufWriter<std::fs::File>> {
            let p = out.join(name);
            Ok(std::io::BufWriter::new(
                std::fs::File::create(&p).map_err(crate::io_err(&p))?,
            ))
        };
        let mut csv = open("plans.csv")?;
        writeln!(
            csv,
            "frame,stamp_ns,goal_x,goal_y,odom_x,odom_y,odom_yaw,fallback,best,local_goal_x,\
             local_goal_y,turn,depth_valid,end_x,end_y,total_ms"
        )
        .map_err(crate::io_err(out))?;
        Ok(Self {
            csv,
            jsonl: open("plans.jsonl")?,
            skipped: open("skipped.txt")?,
        })
    }

    /// One line of skipped.txt.
    fn skipped(&mut self, line: &str) -> Result<()> {
        writeln!(self.skipped, "{line}").map_err(|e| Error::Io {
            path: "skipped.txt".into(),
            source: e,
        })
    }

    /// One planned frame: a CSV row and a JSON line.
    fn plan(
        &mut self,
        index: usize,
        stamp: i64,
        g: Vec2,
        pose: Option<Pose2>,
        velocity: [f32; 2],
        plan: &Plan,
    ) -> Result<()> {
        let (csv, jsonl) = (&mut self.csv, &mut self.jsonl);
        let p = pose.unwrap_or_default();
        let end = plan.trajectory.last().copied().unwrap_or(Vec2::ZERO);
        let e = |e: std::io::Error| Error::Io {
            path: "plans".into(),
            source: e,
        };
        writeln!(
            csv,
            "{},{stamp},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{:.4},{:.4},{},{:.4},{:.4},{:.4},{:.2}",
            index,
            g.x,
            g.y,
            p.x,
            p.y,
            p.yaw,
            plan.fallback as u8,
            plan.best.map(|b| b as i64).unwrap_or(-1),
            plan.local_goal.x,
            plan.local_goal.y,
            plan.turn,
            plan.depth_valid_fraction,
            end.x,
            end.y,
            plan.timings.total
        )
        .map_err(e)?;
        let pts = |v: &[Vec2]| v.iter().map(|q| [q.x, q.y]).collect::<Vec<_>>();
        let j = serde_json::json!({
            "frame": index, "stamp_ns": stamp, "goal_robot": [g.x, g.y],
            "odom": pose.map(|p| [p.x, p.y, p.yaw]), "velocity": velocity,
            "fallback": plan.fallback, "turn": plan.turn, "best": plan.best,
            "local_goal": [plan.local_goal.x, plan.local_goal.y],
            "control_points": pts(&plan.control_points), "trajectory": pts(&plan.trajectory),
            "depth_valid_fraction": plan.depth_valid_fraction, "total_ms": plan.timings.total,
        });
        writeln!(jsonl, "{j}").map_err(e)?;
        Ok(())
    }

    /// Flushes the three files.
    fn flush(mut self) -> Result<()> {
        for f in [&mut self.csv, &mut self.jsonl, &mut self.skipped] {
            f.flush().map_err(|e| Error::Io {
                path: "replay output".into(),
                source: e,
            })?;
        }
        Ok(())
    }
}

fn build_navigator(a: &ReplayArgs, cfg: NavigatorConfig) -> Result<Navigator> {
    let enc_path = a
        .encoder
        .as_deref()
        .map(|e| crate::weights_file(Path::new(e), "model.safetensors"))
        .transpose()?;
    let (enc, hw) = crate::load_models(
        enc_path.as_deref(),
        a.heads.as_deref().map(Path::new),
        a.allow_encoder_mismatch,
        a.allow_heads_mismatch,
    )?;
    if hw.trained_on_standin() {
        note!("heads: trained against the STAND-IN encoder (seeded random weights)");
    }
    let nav = match a.backend {
        Backend::Gpu => {
            if a.bf16 {
                return Err(Error::config("--bf16", "a CPU-backend option"));
            }
            let ctx = Arc::new(GpuContext::new()?);
            Navigator::new_gpu(ctx, enc, hw, cfg, Precision::F32)?
        }
        Backend::Cpu => {
            let p = if a.bf16 {
                Precision::Bf16Weights
            } else {
                Precision::F32
            };
            Navigator::new_cpu_with_precision(enc, hw, cfg, p)?
        }
    };
    Ok(nav)
}

/// `--live`'s address (always `None` without the feature, which has no such flag).
fn live_addr(a: &ReplayArgs) -> Option<&str> {
    #[cfg(feature = "live")]
    return a.live.as_deref();
    #[cfg(not(feature = "live"))]
    {
        let _ = a;
        None
    }
}
