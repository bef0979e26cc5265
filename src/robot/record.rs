//! Recording runs for Foxglove on the Foxglove SDK: every replanning step logged once to typed
//! channels on a context of the recording's own, whose sinks are an MCAP file, a live view
//! (feature `live`, [`super::live`]), or both — each message encoded once for all of them.
//!
//! | topic | schema (encoding) | frame |
//! |---|---|---|
//! | `/camera/rgb` | `foxglove.CompressedImage` (protobuf; JPEG) | `camera` |
//! | `/camera/depth` | `foxglove.RawImage` (protobuf; `16UC1`, mm) | `camera` |
//! | `/tinynav/occupancy` | `foxglove.Grid` (protobuf; `state` u8 + RGBA colour) | `base_link` |
//! | `/tinynav/costmap` | `foxglove.Grid` (protobuf; `cost` f32) | `base_link` |
//! | `/tinynav/plan` | `foxglove.SceneUpdate` (protobuf; candidates, trajectory, g_t) | `base_link` |
//! | `/tf` | `foxglove.FrameTransforms` (protobuf; `odom → base_link`, `base_link → camera`) | |
//! | `/tinynav/plan_info` | `tinynav.PlanInfo` (JSON; fallback, recovery, scores, timings) | |
//!
//! Foxglove's own schemas are the SDK's generated protobuf types, so their fields and types are
//! Foxglove's by construction. `tinynav.PlanInfo` is ours: a JSON schema written here, because
//! the SDK's derived protobuf schemas are not meant to evolve and JSON reads as is in Foxglove's
//! Raw Messages and Plot panels.
//!
//! BEV grids are written with the grid's x axis along the robot's x (forward) and its y axis
//! along the robot's y (left), origin at the window's rear-right corner — tinynav's own row-major
//! order runs the other way (row 0 is the far edge, column 0 the left edge).

use std::io::{BufWriter, Seek, Write};
use std::sync::Arc;

use foxglove::bytes::{BufMut, Bytes};
use foxglove::messages::{
    Color, CompressedImage, Duration, FrameTransform, FrameTransforms, Grid, LinePrimitive,
    PackedElementField, Point3, Pose, Quaternion, RawImage, SceneEntity, SceneUpdate,
    SpherePrimitive, Timestamp, Vector2, Vector3, line_primitive, packed_element_field,
};
use foxglove::{
    Channel, ChannelBuilder, Context, Encode, McapWriteOptions, McapWriter, McapWriterHandle,
    PartialMetadata, Schema,
};
use glam::{Quat, Vec2};
use serde_json::{Value, json};

use crate::error::{Error, Result};
use crate::geometry::{Camera, GridSpec};
use crate::navigator::PlanDetail;
use crate::navigator::{Plan, Pose2, Recovery};

fn rec_err(reason: impl Into<String>) -> Error {
    Error::Bag {
        what: "MCAP recording".into(),
        reason: reason.into(),
    }
}

/// One replanning step to record.
#[derive(Clone, Copy, Debug)]
pub struct RecordStep<'a> {
    /// Log time (ns; simulated or the sensor stamp).
    pub time_ns: u64,
    /// The navigator's camera (image size, mounting).
    pub camera: &'a Camera,
    /// The BEV grid of `plan`'s occupancy and costmap.
    pub grid: &'a GridSpec,
    /// `H × W × 3` RGB.
    pub rgb: &'a [u8],
    /// `H × W` depth (m).
    pub depth: &'a [f32],
    /// The plan of this step.
    pub plan: &'a Plan,
    /// The robot's odometry pose (`None`: `odom → base_link` is the identity).
    pub pose: Option<Pose2>,
}

/// The channels a recording has: topic and schema name, one message of each per step (what
/// [`Recorder`] logs; tests read it back).
pub const TOPICS: [(&str, &str); 7] = [
    ("/camera/rgb", "foxglove.CompressedImage"),
    ("/camera/depth", "foxglove.RawImage"),
    ("/tinynav/occupancy", "foxglove.Grid"),
    ("/tinynav/costmap", "foxglove.Grid"),
    ("/tinynav/plan", "foxglove.SceneUpdate"),
    ("/tf", "foxglove.FrameTransforms"),
    ("/tinynav/plan_info", "tinynav.PlanInfo"),
];

/// The plan's status (`tinynav.PlanInfo`, JSON): fallback, pick, g_t, every score (`null` where
/// rejected), depth validity, turn, recovery and stage timings.
struct PlanInfo(Value);

impl Encode for PlanInfo {
    type Error = serde_json::Error;

    fn get_schema() -> Option<Schema> {
        Some(Schema::new(
            "tinynav.PlanInfo",
            "jsonschema",
            plan_info_schema().to_string().into_bytes(),
        ))
    }

    fn get_message_encoding() -> String {
        "json".into()
    }

    fn encode(&self, buf: &mut impl BufMut) -> std::result::Result<(), Self::Error> {
        serde_json::to_writer(buf.writer(), &self.0)
    }
}

/// `tinynav.PlanInfo`'s JSON schema.
fn plan_info_schema() -> Value {
    let (num, int) = (json!({"type": "number"}), json!({"type": "integer"}));
    json!({"title": "tinynav.PlanInfo", "type": "object", "properties": {
        "timestamp": {"type": "object", "properties": {"sec": int, "nsec": int}},
        "fallback": {"type": "boolean"}, "best": int,
        "local_goal": {"type": "array", "items": num},
        "scores": {"type": "array", "items": {"type": ["number", "null"]}},
        "depth_valid_fraction": num, "turn": num, "recovery": {"type": "string"},
        "timings_ms": {"type": "object", "additionalProperties": num},
    }})
}

/// One typed channel per [`TOPICS`] entry, in its order.
struct Channels {
    rgb: Channel<CompressedImage>,
    depth: Channel<RawImage>,
    occupancy: Channel<Grid>,
    costmap: Channel<Grid>,
    plan: Channel<SceneUpdate>,
    tf: Channel<FrameTransforms>,
    info: Channel<PlanInfo>,
}

impl Channels {
    fn new(context: &Arc<Context>) -> Self {
        fn ch<T: Encode>(context: &Arc<Context>, k: usize) -> Channel<T> {
            ChannelBuilder::new(TOPICS[k].0).context(context).build()
        }
        Self {
            rgb: ch(context, 0),
            depth: ch(context, 1),
            occupancy: ch(context, 2),
            costmap: ch(context, 3),
            plan: ch(context, 4),
            tf: ch(context, 5),
            info: ch(context, 6),
        }
    }

    /// Logs one step whose sizes [`check_step`] passed. A message is built only for a channel
    /// some sink listens to (a live view's topic no client subscribed to is not); the one that
    /// can fail, the JPEG, is built first, so a failure logs nothing.
    fn log(&self, s: &RecordStep<'_>, d: &PlanDetail) -> Result<()> {
        fn put<T: Encode>(ch: &Channel<T>, meta: PartialMetadata, build: impl FnOnce() -> T) {
            if ch.has_sinks() {
                ch.log_with_meta(&build(), meta);
            }
        }
        let meta = PartialMetadata {
            log_time: Some(s.time_ns),
        };
        let rgb = self.rgb.has_sinks().then(|| rgb_message(s)).transpose()?;
        if let Some(m) = rgb {
            self.rgb.log_with_meta(&m, meta);
        }
        let grid = |field| grid_message(s.grid, d, s.time_ns, field);
        put(&self.depth, meta, || depth_message(s));
        put(&self.occupancy, meta, || grid(GridField::Occupancy));
        put(&self.costmap, meta, || grid(GridField::Cost));
        put(&self.plan, meta, || plan_scene(s, d));
        put(&self.tf, meta, || transforms(s));
        put(&self.info, meta, || plan_info(s));
        Ok(())
    }
}

/// A run's recording: [`Recorder::record`] logs each step to the [`TOPICS`] channels, which reach
/// whichever sinks it has — an MCAP file ([`Recorder::with_file`], [`Recorder::with_writer`]) and
/// the live view ([`Recorder::with_live`], feature `live`). A message no sink listens to (a live
/// view's topic no client subscribed to) is not built: with no listener a step costs only its
/// size checks.
///
/// ```
/// # fn main() -> tinynav::Result<()> {
/// use tinynav::robot::record::Recorder;
/// let rec = Recorder::new().with_writer(std::io::Cursor::new(Vec::new()))?;
/// // … rec.record(&RecordStep { … })? per plan (with `NavigatorConfig::plan_detail`) …
/// let bytes = rec.finish()?.expect("a file sink").into_inner();
/// assert_eq!(&bytes[..8], b"\x89MCAP0\r\n");
/// # Ok(()) }
/// ```
pub struct Recorder<W: Write + Seek + Send + 'static = BufWriter<std::fs::File>> {
    channels: Channels,
    file: Option<McapWriterHandle<W>>,
    #[cfg(feature = "live")]
    live: Option<super::live::LiveView>,
    /// The context the channels log to and the sinks listen on (held as long as both).
    context: Arc<Context>,
    steps: usize,
}

impl<W: Write + Seek + Send + 'static> Default for Recorder<W> {
    fn default() -> Self {
        Self::new()
    }
}

impl Recorder<BufWriter<std::fs::File>> {
    /// A recorder writing to `path` (created or truncated).
    pub fn create(path: impl AsRef<std::path::Path>) -> Result<Self> {
        Self::new().with_file(path)
    }

    /// Adds an MCAP file sink at `path` (created or truncated).
    pub fn with_file(self, path: impl AsRef<std::path::Path>) -> Result<Self> {
        let p = path.as_ref();
        let f = std::fs::File::create(p).map_err(|e| Error::Io {
            path: p.display().to_string(),
            source: e,
        })?;
        self.with_writer(BufWriter::new(f))
    }
}

impl<W: Write + Seek + Send + 'static> Recorder<W> {
    /// A recorder with its channels declared and no sink yet.
    pub fn new() -> Self {
        let context = Context::new();
        Self {
            channels: Channels::new(&context),
            file: None,
            #[cfg(feature = "live")]
            live: None,
            context,
            steps: 0,
        }
    }

    /// Adds an MCAP sink over `w` (zstd-compressed chunks, with the summary and index at the end).
    /// One file per recorder: a second replaces nothing and is refused.
    pub fn with_writer(mut self, w: W) -> Result<Self> {
        if self.file.is_some() {
            return Err(rec_err("the recorder already writes a file"));
        }
        let options = McapWriteOptions::new().profile("");
        let handle = McapWriter::with_options(options)
            .context(&self.context)
            .create(w)
            .map_err(|e| rec_err(e.to_string()))?;
        self.file = Some(handle);
        Ok(self)
    }

    /// Adds the live view: a Foxglove WebSocket server on `addr` (`host:port`; port 0 picks a
    /// free one, [`Recorder::live`] says which).
    #[cfg(feature = "live")]
    pub fn with_live(mut self, addr: &str) -> Result<Self> {
        if self.live.is_some() {
            return Err(rec_err("the recorder already serves a live view"));
        }
        self.live = Some(super::live::LiveView::start(&self.context, addr)?);
        Ok(self)
    }

    /// The live view, if the recorder serves one.
    #[cfg(feature = "live")]
    pub fn live(&self) -> Option<&super::live::LiveView> {
        self.live.as_ref()
    }

    /// Records one step: the image and grid sizes are checked against the camera and grid
    /// before anything is logged, so a wrong step writes nothing.
    pub fn record(&mut self, s: &RecordStep<'_>) -> Result<()> {
        let d = check_step(s)?;
        self.channels.log(s, d)?;
        self.steps += 1;
        Ok(())
    }

    /// Steps recorded so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Stops the live view, writes the file's summary and index and flushes; returns the file's
    /// writer (`None` without one). The file is complete only after this (a recorder dropped
    /// without it still finishes the file, but cannot report a failure — nor can the SDK report
    /// a write that failed mid-run before this).
    pub fn finish(mut self) -> Result<Option<W>> {
        #[cfg(feature = "live")]
        drop(self.live.take());
        let Some(file) = self.file.take() else {
            return Ok(None);
        };
        let mut w = file.close().map_err(|e| rec_err(e.to_string()))?;
        w.flush()
            .map_err(|e| rec_err(format!("flushing the recording: {e}")))?;
        Ok(Some(w))
    }
}

/// The step's image and grid sizes checked against its camera and grid; its plan's detail.
fn check_step<'a>(s: &RecordStep<'a>) -> Result<&'a PlanDetail> {
    let (w, h) = (s.camera.intrinsics.width, s.camera.intrinsics.height);
    let px = w as usize * h as usize;
    let cells = s.grid.cells();
    if s.rgb.len() != px * 3 || s.depth.len() != px {
        return Err(Error::Shape {
            what: "recorded images",
            expected: format!("{w}×{h}"),
            got: format!("{} RGB bytes, {} depth values", s.rgb.len(), s.depth.len()),
        });
    }
    let d = s.plan.detail()?;
    if d.occupancy.len() != cells || d.cost.len() != cells {
        return Err(Error::Shape {
            what: "recorded grids",
            expected: format!("{cells} cells"),
            got: format!("occupancy {}, costmap {}", d.occupancy.len(), d.cost.len()),
        });
    }
    Ok(d)
}

/// A log time as a Foxglove timestamp (seconds saturate past 2106).
fn stamp(ns: u64) -> Option<Timestamp> {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Some(Timestamp::new(sec, (ns % 1_000_000_000) as u32))
}

fn pose(x: f64, y: f64, z: f64, q: Quat) -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 { x, y, z }),
        orientation: Some(quaternion(q)),
    })
}

fn quaternion(q: Quat) -> Quaternion {
    Quaternion {
        x: q.x as f64,
        y: q.y as f64,
        z: q.z as f64,
        w: q.w as f64,
    }
}

fn color([r, g, b, a]: [f64; 4]) -> Option<Color> {
    Some(Color { r, g, b, a })
}

/// The step's camera image (JPEG).
fn rgb_message(s: &RecordStep<'_>) -> Result<CompressedImage> {
    let (w, h) = (s.camera.intrinsics.width, s.camera.intrinsics.height);
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85).encode(
        s.rgb,
        w,
        h,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(CompressedImage {
        timestamp: stamp(s.time_ns),
        frame_id: "camera".into(),
        data: Bytes::from(jpeg),
        format: "jpeg".into(),
    })
}

/// The step's depth (16UC1 millimetres, 0 = no reading).
fn depth_message(s: &RecordStep<'_>) -> RawImage {
    let (w, h) = (s.camera.intrinsics.width, s.camera.intrinsics.height);
    let mm: Vec<u8> = crate::navigator::to_millimetres(s.depth)
        .flat_map(u16::to_le_bytes)
        .collect();
    RawImage {
        timestamp: stamp(s.time_ns),
        frame_id: "camera".into(),
        width: w,
        height: h,
        encoding: "16UC1".into(),
        step: w * 2,
        data: Bytes::from(mm),
    }
}

/// An occupancy state's display colour (unknown grey, free light, occupied red).
fn state_rgba(s: u32) -> [u8; 4] {
    match s {
        2 => [220, 40, 40, 230],
        1 => [235, 235, 235, 90],
        _ => [90, 90, 90, 60],
    }
}

/// Cells of a tinynav grid in Foxglove order (x forward fastest, then y left): the tinynav index
/// of each.
fn foxglove_order(g: &GridSpec) -> impl Iterator<Item = usize> + '_ {
    let (rows, cols) = (g.rows as usize, g.cols as usize);
    (0..cols).flat_map(move |j| (0..rows).map(move |i| (rows - 1 - i) * cols + (cols - 1 - j)))
}

/// Which grid a [`grid_message`] carries.
#[derive(Clone, Copy, Debug)]
enum GridField {
    /// The occupancy state (u8) and its display colour (RGBA) per cell.
    Occupancy,
    /// The costmap (f32) per cell.
    Cost,
}

/// The occupancy or costmap grid message.
fn grid_message(g: &GridSpec, d: &PlanDetail, t: u64, which: GridField) -> Grid {
    use packed_element_field::NumericType;
    let field = |name: &str, offset: u32, ty: NumericType| PackedElementField {
        name: name.into(),
        offset,
        r#type: ty as i32,
    };
    let (fields, stride, data): (Vec<_>, u32, Vec<u8>) = match which {
        GridField::Occupancy => (
            ["state", "red", "green", "blue", "alpha"]
                .iter()
                .zip(0..)
                .map(|(name, k)| field(name, k, NumericType::Uint8))
                .collect(),
            5,
            foxglove_order(g)
                .flat_map(|i| {
                    let st = d.occupancy[i];
                    let [r, gg, b, a] = state_rgba(st);
                    [st as u8, r, gg, b, a]
                })
                .collect(),
        ),
        GridField::Cost => (
            vec![field("cost", 0, NumericType::Float32)],
            4,
            foxglove_order(g)
                .flat_map(|i| d.cost[i].to_le_bytes())
                .collect(),
        ),
    };
    Grid {
        timestamp: stamp(t),
        frame_id: "base_link".into(),
        pose: pose(g.x_min as f64, g.y_min as f64, 0.0, Quat::IDENTITY),
        column_count: g.rows,
        cell_size: Some(Vector2 {
            x: g.resolution as f64,
            y: g.resolution as f64,
        }),
        row_stride: g.rows * stride,
        cell_stride: stride,
        fields,
        data: Bytes::from(data),
    }
}

/// The plan as a scene update in the robot frame: every candidate (grey, red where rejected),
/// the chosen trajectory (green, thicker) and g_t (a yellow sphere).
fn plan_scene(s: &RecordStep<'_>, d: &PlanDetail) -> SceneUpdate {
    let line = |v: &[Vec2], rgba: [f64; 4], thickness: f64| LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: pose(0.0, 0.0, 0.0, Quat::IDENTITY),
        thickness,
        scale_invariant: false,
        points: v
            .iter()
            .map(|p| Point3 {
                x: p.x as f64,
                y: p.y as f64,
                z: 0.02,
            })
            .collect(),
        color: color(rgba),
        ..Default::default()
    };
    let mut lines: Vec<LinePrimitive> = d
        .candidates
        .iter()
        .zip(&s.plan.scores)
        .map(|(c, sc)| match sc.is_finite() {
            true => line(c, [0.7, 0.7, 0.7, 0.6], 0.01),
            false => line(c, [0.9, 0.3, 0.3, 0.5], 0.01),
        })
        .collect();
    if !s.plan.trajectory.is_empty() {
        lines.push(line(&s.plan.trajectory, [0.15, 0.9, 0.25, 1.0], 0.04));
    }
    let lg = s.plan.local_goal;
    let goal = SpherePrimitive {
        pose: pose(lg.x as f64, lg.y as f64, 0.05, Quat::IDENTITY),
        size: Some(Vector3 {
            x: 0.15,
            y: 0.15,
            z: 0.15,
        }),
        color: color([1.0, 0.9, 0.1, 1.0]),
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: stamp(s.time_ns),
            frame_id: "base_link".into(),
            id: "plan".into(),
            lifetime: Some(Duration::new(0, 0)),
            frame_locked: true,
            lines,
            spheres: vec![goal],
            ..Default::default()
        }],
    }
}

/// The transforms: the odometry pose (odom → base_link) and the camera's mounting
/// (base_link → camera).
fn transforms(s: &RecordStep<'_>) -> FrameTransforms {
    let p = s.pose.unwrap_or_default();
    let tf = |parent: &str, child: &str, t: glam::Vec3, q: Quat| FrameTransform {
        timestamp: stamp(s.time_ns),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 {
            x: t.x as f64,
            y: t.y as f64,
            z: t.z as f64,
        }),
        rotation: Some(quaternion(q)),
    };
    FrameTransforms {
        transforms: vec![
            tf(
                "odom",
                "base_link",
                glam::Vec3::new(p.x, p.y, 0.0),
                Quat::from_rotation_z(p.yaw),
            ),
            tf(
                "base_link",
                "camera",
                s.camera.position(),
                Quat::from_mat3(&s.camera.rotation()),
            ),
        ],
    }
}

/// What a plan's recovery is called in the recording.
fn recovery_name(r: Recovery) -> &'static str {
    match r {
        Recovery::None => "none",
        Recovery::Spin(_) => "spin",
        Recovery::BackUp(_) => "back_up",
        Recovery::Stop => "stop",
        Recovery::Route => "route",
    }
}

/// The plan's status message.
fn plan_info(s: &RecordStep<'_>) -> PlanInfo {
    let t = s.time_ns;
    let lg = s.plan.local_goal;
    let tm = &s.plan.timings;
    let finite = |v: f32| if v.is_finite() { json!(v) } else { Value::Null };
    PlanInfo(json!({
        "timestamp": {"sec": t / 1_000_000_000, "nsec": t % 1_000_000_000},
        "fallback": s.plan.fallback,
        "best": s.plan.best.map(|b| b as i64).unwrap_or(-1),
        "local_goal": [lg.x, lg.y],
        "scores": s.plan.scores.iter().map(|&v| finite(v)).collect::<Vec<_>>(),
        "depth_valid_fraction": s.plan.depth_valid_fraction, "turn": s.plan.turn,
        "recovery": recovery_name(s.plan.recovery),
        "timings_ms": {"encoder": tm.encoder, "egress": tm.egress, "geometry": tm.geometry,
                       "navpred": tm.navpred, "generator": tm.generator,
                       "critic": tm.critic, "total": tm.total},
    }))
}
