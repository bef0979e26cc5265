//! Recording runs for Foxglove: every replanning step as MCAP messages in Foxglove's well-known
//! schemas (JSON encoding, `jsonschema` schemas), so a run opens in Foxglove as is.
//!
//! | topic | schema | frame |
//! |---|---|---|
//! | `/camera/rgb` | `foxglove.CompressedImage` (JPEG) | `camera` |
//! | `/camera/depth` | `foxglove.RawImage` (`16UC1`, mm) | `camera` |
//! | `/tinynav/occupancy` | `foxglove.Grid` (`state` u8 + RGBA colour) | `base_link` |
//! | `/tinynav/costmap` | `foxglove.Grid` (`cost` f32) | `base_link` |
//! | `/tinynav/plan` | `foxglove.SceneUpdate` (candidates, trajectory, g_t) | `base_link` |
//! | `/tf` | `foxglove.FrameTransform` (`odom → base_link`, `base_link → camera`) | |
//! | `/tinynav/plan_info` | `tinynav.PlanInfo` (fallback, recovery, scores, timings) | |
//!
//! BEV grids are written with the grid's x axis along the robot's x (forward) and its y axis
//! along the robot's y (left), origin at the window's rear-right corner — tinynav's own row-major
//! order runs the other way (row 0 is the far edge, column 0 the left edge).

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use base64::Engine as _;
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

fn mcap_err(e: mcap::McapError) -> Error {
    rec_err(e.to_string())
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

/// The channels a recording has, by topic (what [`McapRecorder`] writes; tests read it back).
pub const TOPICS: [(&str, &str); 7] = [
    ("/camera/rgb", "foxglove.CompressedImage"),
    ("/camera/depth", "foxglove.RawImage"),
    ("/tinynav/occupancy", "foxglove.Grid"),
    ("/tinynav/costmap", "foxglove.Grid"),
    ("/tinynav/plan", "foxglove.SceneUpdate"),
    ("/tf", "foxglove.FrameTransform"),
    ("/tinynav/plan_info", "tinynav.PlanInfo"),
];

/// Writes [`RecordStep`]s to an MCAP file.
pub struct McapRecorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: Vec<u16>,
    sequence: u32,
    steps: usize,
}

impl McapRecorder<std::io::BufWriter<std::fs::File>> {
    /// Creates (truncates) `path`.
    pub fn create(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let p = path.as_ref();
        let f = std::fs::File::create(p).map_err(|e| Error::Io {
            path: p.display().to_string(),
            source: e,
        })?;
        Self::new(std::io::BufWriter::new(f))
    }
}

fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn pose_json(x: f64, y: f64, z: f64, q: Quat) -> Value {
    json!({
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w},
    })
}

/// JSON schemas: only the fields written, with the types Foxglove's definitions give them.
fn schema(name: &str) -> Value {
    let num = json!({"type": "number"});
    let int = json!({"type": "integer"});
    let string = json!({"type": "string"});
    let bytes = json!({"type": "string", "contentEncoding": "base64"});
    let t = json!({"type": "object", "properties": {"sec": int, "nsec": int}});
    let v3 = json!({"type": "object", "properties": {"x": num, "y": num, "z": num}});
    let quat = json!({"type": "object", "properties": {"x": num, "y": num, "z": num, "w": num}});
    let pose = json!({"type": "object", "properties": {"position": v3, "orientation": quat}});
    let color = json!({"type": "object", "properties": {"r": num, "g": num, "b": num, "a": num}});
    let obj = |props: Value| json!({"title": name, "type": "object", "properties": props});
    match name {
        "foxglove.CompressedImage" => obj(json!({
            "timestamp": t, "frame_id": string, "data": bytes, "format": string,
        })),
        "foxglove.RawImage" => obj(json!({
            "timestamp": t, "frame_id": string, "width": int, "height": int,
            "encoding": string, "step": int, "data": bytes,
        })),
        "foxglove.Grid" => obj(json!({
            "timestamp": t, "frame_id": string, "pose": pose, "column_count": int,
            "cell_size": {"type": "object", "properties": {"x": num, "y": num}},
            "row_stride": int, "cell_stride": int,
            "fields": {"type": "array", "items": {"type": "object", "properties": {
                "name": string, "offset": int, "type": int}}},
            "data": bytes,
        })),
        "foxglove.SceneUpdate" => {
            let line = json!({"type": "object", "properties": {
                "type": int, "pose": pose, "thickness": num, "scale_invariant": {"type": "boolean"},
                "points": {"type": "array", "items": v3}, "color": color}});
            let sphere = json!({"type": "object", "properties": {
                "pose": pose, "size": v3, "color": color}});
            obj(json!({
                "deletions": {"type": "array", "items": {"type": "object"}},
                "entities": {"type": "array", "items": {"type": "object", "properties": {
                    "timestamp": t, "frame_id": string, "id": string,
                    "lifetime": t, "frame_locked": {"type": "boolean"},
                    "lines": {"type": "array", "items": line},
                    "spheres": {"type": "array", "items": sphere},
                }}},
            }))
        }
        "foxglove.FrameTransform" => obj(json!({
            "timestamp": t, "parent_frame_id": string, "child_frame_id": string,
            "translation": v3, "rotation": quat,
        })),
        _ => obj(json!({
            "timestamp": t, "fallback": {"type": "boolean"}, "best": int,
            "local_goal": {"type": "array", "items": num},
            "scores": {"type": "array", "items": num},
            "depth_valid_fraction": num, "turn": num, "recovery": string,
            "timings_ms": {"type": "object"},
        })),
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

impl<W: Write + Seek> McapRecorder<W> {
    /// A recorder over `w` (zstd-compressed chunks), with every channel declared up front.
    pub fn new(w: W) -> Result<Self> {
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("tinynav ", env!("CARGO_PKG_VERSION")))
            .create(w)
            .map_err(mcap_err)?;
        let mut channels = Vec::new();
        for (topic, name) in TOPICS {
            let s = schema_bytes(name)?;
            let sid = writer
                .add_schema(name, "jsonschema", &s)
                .map_err(mcap_err)?;
            channels.push(
                writer
                    .add_channel(sid, topic, "json", &BTreeMap::new())
                    .map_err(mcap_err)?,
            );
        }
        Ok(Self {
            writer,
            channels,
            sequence: 0,
            steps: 0,
        })
    }

    fn put(&mut self, k: usize, t: u64, v: &Value) -> Result<()> {
        let data = serde_json::to_vec(v).map_err(|e| rec_err(e.to_string()))?;
        self.sequence += 1;
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: self.channels[k],
                    sequence: self.sequence,
                    log_time: t,
                    publish_time: t,
                },
                &data,
            )
            .map_err(mcap_err)
    }

    /// Records one step (checks the image and grid sizes against the camera and grid).
    pub fn record(&mut self, s: &RecordStep<'_>) -> Result<()> {
        for (k, v) in step_messages(s)? {
            self.put(k, s.time_ns, &v)?;
        }
        self.steps += 1;
        Ok(())
    }

    /// Steps recorded so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Writes the summary and index and flushes; returns the inner writer. The file is complete
    /// only after this (a recorder dropped without it still writes the summary, but cannot report
    /// a failure).
    pub fn finish(mut self) -> Result<W> {
        self.writer.finish().map_err(mcap_err)?;
        let mut w = self.writer.into_inner();
        w.flush()
            .map_err(|e| rec_err(format!("flushing the recording: {e}")))?;
        Ok(w)
    }
}

/// Base64 of `b` (Foxglove's JSON encoding of bytes).
/// One step's messages, each with its channel's index in [`TOPICS`], in recording order (checks
/// the image and grid sizes against the camera and grid). The MCAP recording and the live view
/// write the same list.
pub(crate) fn step_messages(s: &RecordStep<'_>) -> Result<Vec<(usize, Value)>> {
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
    let t = s.time_ns;
    let [rgb, depth] = image_messages(s)?;
    let [occupancy, cost] = grid_messages(s.grid, d, t);
    let mut out = vec![
        (0, rgb),
        (1, depth),
        (2, occupancy),
        (3, cost),
        (4, plan_scene(s, d)),
    ];
    out.extend(transforms(s).into_iter().map(|tf| (5, tf)));
    out.push((6, plan_status(s)));
    Ok(out)
}

/// The JSON schema of a [`TOPICS`] schema name, serialised.
pub(crate) fn schema_bytes(name: &str) -> Result<Vec<u8>> {
    serde_json::to_vec(&schema(name)).map_err(|e| rec_err(e.to_string()))
}

fn b64(b: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(b)
}

/// The step's camera image (JPEG) and depth (16UC1 millimetres, 0 = no reading) messages.
fn image_messages(s: &RecordStep<'_>) -> Result<[Value; 2]> {
    let t = s.time_ns;
    let (w, h) = (s.camera.intrinsics.width, s.camera.intrinsics.height);
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85).encode(
        s.rgb,
        w,
        h,
        image::ExtendedColorType::Rgb8,
    )?;
    let mm: Vec<u8> = crate::navigator::to_millimetres(s.depth)
        .flat_map(u16::to_le_bytes)
        .collect();
    Ok([
        json!({"timestamp": time(t), "frame_id": "camera", "format": "jpeg", "data": b64(&jpeg)}),
        json!({"timestamp": time(t), "frame_id": "camera", "width": w, "height": h,
                "encoding": "16UC1", "step": w * 2, "data": b64(&mm)}),
    ])
}

/// The occupancy (state + colour per cell) and costmap grid messages.
fn grid_messages(g: &GridSpec, d: &PlanDetail, t: u64) -> [Value; 2] {
    let origin = pose_json(g.x_min as f64, g.y_min as f64, 0.0, Quat::IDENTITY);
    let grid_msg = |fields: Value, stride: u32, data: &[u8]| {
        json!({"timestamp": time(t), "frame_id": "base_link", "pose": origin,
               "column_count": g.rows, "cell_size": {"x": g.resolution, "y": g.resolution},
               "row_stride": g.rows * stride, "cell_stride": stride,
               "fields": fields, "data": b64(data)})
    };
    let occ: Vec<u8> = foxglove_order(g)
        .flat_map(|i| {
            let st = d.occupancy[i];
            let [r, gg, b, a] = state_rgba(st);
            [st as u8, r, gg, b, a]
        })
        .collect();
    let occ_fields = json!([
        {"name": "state", "offset": 0, "type": 1},
        {"name": "red", "offset": 1, "type": 1},
        {"name": "green", "offset": 2, "type": 1},
        {"name": "blue", "offset": 3, "type": 1},
        {"name": "alpha", "offset": 4, "type": 1},
    ]);
    let cost: Vec<u8> = foxglove_order(g)
        .flat_map(|i| d.cost[i].to_le_bytes())
        .collect();
    [
        grid_msg(occ_fields, 5, &occ),
        grid_msg(json!([{"name": "cost", "offset": 0, "type": 7}]), 4, &cost),
    ]
}

/// The plan as a scene update in the robot frame: every candidate (grey, red where rejected),
/// the chosen trajectory (green, thicker) and g_t (a yellow sphere).
fn plan_scene(s: &RecordStep<'_>, d: &PlanDetail) -> Value {
    let t = s.time_ns;
    let pts = |v: &[Vec2]| -> Value {
        v.iter()
            .map(|p| json!({"x": p.x, "y": p.y, "z": 0.02}))
            .collect()
    };
    let line = |v: &[Vec2], rgba: [f32; 4], thick: f32| {
        json!({"type": 0, "pose": pose_json(0.0, 0.0, 0.0, Quat::IDENTITY),
               "thickness": thick, "scale_invariant": false, "points": pts(v),
               "color": {"r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3]}})
    };
    let mut lines: Vec<Value> = d
        .candidates
        .iter()
        .zip(&s.plan.scores)
        .map(|(c, sc)| {
            let rgba = if sc.is_finite() {
                [0.7, 0.7, 0.7, 0.6]
            } else {
                [0.9, 0.3, 0.3, 0.5]
            };
            line(c, rgba, 0.01)
        })
        .collect();
    if !s.plan.trajectory.is_empty() {
        lines.push(line(&s.plan.trajectory, [0.15, 0.9, 0.25, 1.0], 0.04));
    }
    let lg = s.plan.local_goal;
    let goal = json!({"pose": pose_json(lg.x as f64, lg.y as f64, 0.05, Quat::IDENTITY),
                      "size": {"x": 0.15, "y": 0.15, "z": 0.15},
                      "color": {"r": 1.0, "g": 0.9, "b": 0.1, "a": 1.0}});
    json!({"deletions": [], "entities": [{
        "timestamp": time(t), "frame_id": "base_link", "id": "plan",
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": true,
        "lines": lines, "spheres": [goal]}]})
}

/// The transforms: the odometry pose (odom → base_link) and the camera's mounting
/// (base_link → camera).
fn transforms(s: &RecordStep<'_>) -> [Value; 2] {
    let t = s.time_ns;
    let p = s.pose.unwrap_or_default();
    let odom = json!({"timestamp": time(t), "parent_frame_id": "odom", "child_frame_id": "base_link",
                "translation": {"x": p.x, "y": p.y, "z": 0.0},
                "rotation": {"x": 0.0, "y": 0.0, "z": (p.yaw / 2.0).sin(), "w": (p.yaw / 2.0).cos()}});
    let q = Quat::from_mat3(&s.camera.rotation());
    let c = s.camera.position();
    let camera = json!({"timestamp": time(t), "parent_frame_id": "base_link", "child_frame_id": "camera",
                "translation": {"x": c.x, "y": c.y, "z": c.z},
                "rotation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w}});
    [odom, camera]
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

/// The plan's status: fallback, pick, g_t, every score, depth validity, turn, recovery and stage
/// timings.
fn plan_status(s: &RecordStep<'_>) -> Value {
    let t = s.time_ns;
    let lg = s.plan.local_goal;
    let tm = &s.plan.timings;
    let finite = |v: f32| if v.is_finite() { json!(v) } else { Value::Null };
    json!({"timestamp": time(t), "fallback": s.plan.fallback,
                "best": s.plan.best.map(|b| b as i64).unwrap_or(-1),
                "local_goal": [lg.x, lg.y],
                "scores": s.plan.scores.iter().map(|&v| finite(v)).collect::<Vec<_>>(),
                "depth_valid_fraction": s.plan.depth_valid_fraction, "turn": s.plan.turn,
                "recovery": recovery_name(s.plan.recovery),
                "timings_ms": {"encoder": tm.encoder, "egress": tm.egress, "geometry": tm.geometry,
                               "navpred": tm.navpred, "generator": tm.generator,
                               "critic": tm.critic, "total": tm.total}})
}
