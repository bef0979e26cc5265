//! `tinynav replay`: the navigator over a ROS 2 bag (see [`ReplayArgs`]).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::Vec2;
use tinynav::encoder::Precision;
use tinynav::geometry::Camera;
use tinynav::gpu::GpuContext;
use tinynav::navigator::panel::plan_panel;
use tinynav::navigator::{ContactReport, Navigator, NavigatorConfig};
use tinynav::robot::msgs::goal_in_robot_frame;
use tinynav::robot::record::{McapRecorder, RecordStep};
use tinynav::robot::replay::{Bag, ReplayConfig, ReplayEvent};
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
    let goal: Vec<f32> = a
        .goal
        .split(',')
        .map(|s| s.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| Error::config("--goal", format!("x,y in metres, got {:?}", a.goal)))?;
    let [gx, gy] = goal[..] else {
        return Err(Error::config(
            "--goal",
            format!("x,y in metres, got {:?}", a.goal),
        ));
    };
    let goal = Vec2::new(gx, gy);
    if !(a.tolerance_ms.is_finite() && a.tolerance_ms >= 0.0) {
        return Err(Error::config("--tolerance-ms", "must be ≥ 0"));
    }
    let bag = Bag::open(&a.bag)?;
    if let Some(out) = &a.out {
        crate::check_out_dir(out)?;
    }
    // The camera: CameraInfo (explicit, or beside the colour topic), else the default one.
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
    // A bad CameraInfo is skipped with its reason; the first good one is used.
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
    let mut files = match &a.out {
        Some(out) => {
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
            Some((csv, open("plans.jsonl")?, open("skipped.txt")?))
        }
        None => None,
    };
    let mut rec = match &a.mcap {
        Some(p) => Some(McapRecorder::create(p)?),
        None => None,
    };
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let grid = nav.config().geometry.grid;
    let (mut planned, mut skipped, mut fallbacks) = (0usize, 0usize, 0usize);
    let stop = std::cell::Cell::new(false);
    let mut skip_line = |files: &mut Option<_>, line: String| -> Result<()> {
        skipped += 1;
        note!("skipped: {line}");
        if let Some((_, _, s)) = files {
            let s: &mut std::io::BufWriter<std::fs::File> = s;
            writeln!(s, "{line}").map_err(|e| Error::Io {
                path: "skipped.txt".into(),
                source: e,
            })?;
        }
        Ok(())
    };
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
                return skip_line(&mut files, format!("{}{at}: {}", s.topic, s.reason));
            }
            ReplayEvent::Frame(f) => f,
        };
        let stamp = f.stamp.as_nanos();
        if (f.width, f.height) != (w, h) {
            return skip_line(
                &mut files,
                format!(
                    "frame {} at {stamp} ns: {}×{} but the camera is {w}×{h} (CameraInfo or \
                     --camera-info)",
                    f.index, f.width, f.height
                ),
            );
        }
        let pose = f.odom.as_ref().map(|o| o.pose2());
        let velocity = f.odom.as_ref().map(|o| o.velocity()).unwrap_or([0.0; 2]);
        let g = goal_in_robot_frame(goal, pose);
        let plan = match nav.plan_with_odometry(
            &f.rgb,
            &f.depth,
            g,
            velocity,
            pose,
            ContactReport::None,
        ) {
            Ok(p) => p,
            Err(e) => {
                return skip_line(
                    &mut files,
                    format!("frame {} at {stamp} ns: not planned: {e}", f.index),
                );
            }
        };
        planned += 1;
        fallbacks += plan.fallback as usize;
        if let Some((csv, jsonl, _)) = &mut files {
            let p = pose.unwrap_or_default();
            let end = plan.trajectory.last().copied().unwrap_or(Vec2::ZERO);
            let e = |e: std::io::Error| Error::Io {
                path: "plans".into(),
                source: e,
            };
            writeln!(
                csv,
                "{},{stamp},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{:.4},{:.4},{},{:.4},{:.4},{:.4},{:.2}",
                f.index,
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
                "frame": f.index, "stamp_ns": stamp, "goal_robot": [g.x, g.y],
                "odom": pose.map(|p| [p.x, p.y, p.yaw]), "velocity": velocity,
                "fallback": plan.fallback, "turn": plan.turn, "best": plan.best,
                "local_goal": [plan.local_goal.x, plan.local_goal.y],
                "control_points": pts(&plan.control_points), "trajectory": pts(&plan.trajectory),
                "depth_valid_fraction": plan.depth_valid_fraction, "total_ms": plan.timings.total,
            });
            writeln!(jsonl, "{j}").map_err(e)?;
        }
        if let Some(out) = &a.out
            && a.panel_every > 0
            && (planned - 1) % a.panel_every == 0
        {
            let p = out.join(format!("panel_{:05}.png", f.index));
            plan_panel(nav.config(), &f.rgb, &plan, Some(g)).save(&p)?;
        }
        if let Some(r) = &mut rec {
            r.record(&RecordStep {
                time_ns: stamp.max(0) as u64,
                camera: &cam,
                grid: &grid,
                rgb: &f.rgb,
                depth: &f.depth,
                plan: &plan,
                pose,
            })?;
        }
        if a.max_frames.is_some_and(|m| planned >= m) {
            stop.set(true);
        }
        Ok(())
    })?;
    if let Some((mut csv, mut jsonl, mut sk)) = files {
        for f in [&mut csv, &mut jsonl, &mut sk] {
            f.flush().map_err(|e| Error::Io {
                path: "replay output".into(),
                source: e,
            })?;
        }
    }
    if let Some(r) = rec {
        let steps = r.steps();
        r.finish()?;
        if let Some(p) = &a.mcap {
            out!("recorded {steps} steps to {}", p.display());
        }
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
