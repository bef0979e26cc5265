//! ROS 2 bags in (replay) and Foxglove recordings out (feature `mcap`): a bag written by the
//! independent `rosbags` library (tools/make_bag_fixture.py) decodes to what it holds; bags the
//! test writes itself with the `mcap` crate and tinynav's CDR encoder — with a corrupt chunk, wrong
//! encodings, mismatched sizes, a truncated tail and random mutations — are replayed with every
//! problem reported and nothing panicking; a recording reads back with the right channels,
//! schemas, counts and contents; `tinynav replay` runs end to end.

use std::collections::BTreeMap;
use std::io::Cursor;

use foxglove::Decode as _;
use foxglove::messages as fox;
use glam::Vec2;
use tinynav::encoder::EncoderConfig;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::geometry::Camera;
use tinynav::navigator::{Navigator, NavigatorConfig, Pose2};
use tinynav::robot::msgs::{self, CameraInfo, Header, Image, MsgType, Odometry, Time};
use tinynav::robot::record::{RecordStep, Recorder, TOPICS};
use tinynav::robot::replay::{Bag, BagFrame, ReplayConfig, ReplayEvent, Skipped};

mod common;

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");
const T0: i64 = 1_750_000_000_000_000_000;

/// `name` in a scratch directory of its own, removed when the returned path is dropped.
fn tmp(name: &str) -> common::TempPath {
    common::TempPath::new("tinynav-bag-", name)
}

fn replay_all(bag: &Bag, cfg: &ReplayConfig) -> (Vec<BagFrame>, Vec<Skipped>) {
    let (mut frames, mut skipped) = (Vec::new(), Vec::new());
    bag.replay(cfg, |e| {
        match e {
            ReplayEvent::Frame(f) => frames.push(*f),
            ReplayEvent::Skipped(s) => skipped.push(s),
        }
        Ok(())
    })
    .unwrap();
    (frames, skipped)
}

#[test]
fn a_bag_written_by_rosbags_decodes_as_written() {
    let bag = Bag::open(format!("{FIX}rosbags_small")).unwrap();
    assert!(bag.is_indexed());
    let want: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{FIX}rosbags_small/expected.json")).unwrap(),
    )
    .unwrap();
    let topics = bag.topics();
    let schema = |t: &str| topics.iter().find(|x| x.topic == t).unwrap().schema.clone();
    assert_eq!(schema("/odom"), "nav_msgs/msg/Odometry");
    assert_eq!(schema("/camera/color/image_raw"), "sensor_msgs/msg/Image");
    let ci = bag
        .camera_info("/camera/color/camera_info")
        .unwrap()
        .unwrap();
    let i = ci.intrinsics().unwrap();
    let wi = &want["intrinsics"];
    assert_eq!((i.width, i.height), (20, 12));
    for (a, k) in [(i.fx, "fx"), (i.fy, "fy"), (i.cx, "cx"), (i.cy, "cy")] {
        assert_eq!(a as f64, wi[k].as_f64().unwrap(), "{k}");
    }
    assert!(!ci.is_distorted());
    let mut cfg = ReplayConfig::new("/camera/color/image_raw", "/camera/depth/image_rect_raw");
    cfg.odom_topic = Some("/odom".into());
    let (frames, skipped) = replay_all(&bag, &cfg);
    let wf = want["frames"].as_array().unwrap();
    assert_eq!(frames.len(), wf.len(), "skipped: {skipped:?}");
    for (f, w) in frames.iter().zip(wf) {
        let enc = w["encoding"].as_str().unwrap();
        assert_eq!(f.stamp.as_nanos(), w["stamp_ns"].as_i64().unwrap());
        assert_eq!(
            f.depth_stamp.as_nanos(),
            w["depth_stamp_ns"].as_i64().unwrap()
        );
        let hex: String = f.rgb.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, w["rgb_hex"].as_str().unwrap(), "RGB of a {enc} frame");
        let nan = f.depth.iter().filter(|d| d.is_nan()).count();
        assert_eq!(nan as u64, w["depth_nan"].as_u64().unwrap());
        let sum: f64 = f
            .depth
            .iter()
            .filter(|d| !d.is_nan())
            .map(|&d| d as f64)
            .sum();
        let ws = w["depth_sum"].as_f64().unwrap();
        assert!((sum - ws).abs() <= 1e-6 * ws, "depth sum {sum} vs {ws}");
        for (a, b) in f.depth.iter().zip(w["depth_first"].as_array().unwrap()) {
            assert_eq!(*a as f64, b.as_f64().unwrap() as f32 as f64);
        }
        let o = f.odom.as_ref().unwrap();
        let p = o.pose2();
        let wo = &w["odom"];
        assert!((p.x as f64 - wo["x"].as_f64().unwrap()).abs() < 1e-6);
        assert!((p.y as f64 - wo["y"].as_f64().unwrap()).abs() < 1e-6);
        assert!((p.yaw as f64 - wo["yaw"].as_f64().unwrap()).abs() < 1e-6);
        assert_eq!(o.velocity(), [0.5, 0.2]);
    }
    // The unsupported encoding and the frame without depth, each reported with its stamp.
    let stamps: Vec<i64> = skipped
        .iter()
        .filter_map(|s| s.stamp.map(|t| t.as_nanos()))
        .collect();
    let ws: Vec<i64> = want["skipped_rgb_stamps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    assert_eq!(stamps, ws, "{skipped:?}");
    assert!(
        skipped[0].reason.contains("yuv422"),
        "{}",
        skipped[0].reason
    );
    assert!(
        skipped[1].reason.contains("no depth"),
        "{}",
        skipped[1].reason
    );
}

/// RGB, depth (m) and the pose they were seen from.
type SimFrame = (Vec<u8>, Vec<f32>, Pose2);

/// Frames of the simulator's first Home scene along a short drive.
fn sim_frames(n: usize) -> (Camera, Vec<SimFrame>) {
    use tinynav::sim::bench::MAP_RES;
    use tinynav::sim::gridplan::TrueMap;
    use tinynav::sim::render::Renderer;
    use tinynav::sim::robot::RobotSpec;
    use tinynav::sim::{Episode, Family, Scene};
    let cam = Camera::default();
    let fam = Family::Home;
    let scene = Scene::generate(fam, fam.eval_seed(0));
    let map = TrueMap::new(&scene, MAP_RES);
    let ep = Episode::sample(&scene, &map, 0, fam.goal_range(), &RobotSpec::default()).unwrap();
    let start: Pose2 = ep.start.into();
    let r = Renderer::new(cam);
    let frames = (0..n)
        .map(|k| {
            let pose = Pose2 {
                x: start.x + 0.1 * k as f32,
                y: start.y,
                yaw: start.yaw + 0.05 * k as f32,
            };
            let f = r.render(&scene, pose);
            (f.rgb, f.depth, pose)
        })
        .collect();
    (cam, frames)
}

struct BagWriter {
    w: mcap::Writer<Cursor<Vec<u8>>>,
    ch: BTreeMap<&'static str, u16>,
    seq: u32,
}

impl BagWriter {
    fn new(chunk: Option<u64>, compression: Option<mcap::Compression>) -> Self {
        let w = mcap::WriteOptions::new()
            .chunk_size(chunk)
            .compression(compression)
            .create(Cursor::new(Vec::new()))
            .unwrap();
        let mut b = Self {
            w,
            ch: BTreeMap::new(),
            seq: 0,
        };
        for (topic, t) in [
            ("/rgb", MsgType::Image),
            ("/depth", MsgType::Image),
            ("/camera_info", MsgType::CameraInfo),
            ("/odom", MsgType::Odometry),
            ("/compressed", MsgType::CompressedImage),
        ] {
            let s =
                b.w.add_schema(t.schema_name(), "ros2msg", msgs::schema_text(t).as_bytes())
                    .unwrap();
            let c = b.w.add_channel(s, topic, "cdr", &BTreeMap::new()).unwrap();
            b.ch.insert(topic, c);
        }
        b
    }

    fn put(&mut self, topic: &'static str, t: i64, data: &[u8]) {
        self.seq += 1;
        self.w
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: self.ch[topic],
                    sequence: self.seq,
                    log_time: t as u64,
                    publish_time: t as u64,
                },
                data,
            )
            .unwrap();
    }

    fn finish(mut self) -> Vec<u8> {
        self.w.finish().unwrap();
        self.w.into_inner().into_inner()
    }
}

fn header(t: i64) -> Header {
    Header {
        stamp: Time::from_nanos(t),
        frame_id: "camera".into(),
    }
}

fn rgb_msg(t: i64, cam: &Camera, rgb: &[u8], encoding: &str) -> Vec<u8> {
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let data = match encoding {
        "bgr8" => rgb
            .chunks_exact(3)
            .flat_map(|p| [p[2], p[1], p[0]])
            .collect(),
        _ => rgb.to_vec(),
    };
    Image {
        header: header(t),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: 0,
        step: w * 3,
        data,
    }
    .encode()
}

fn depth_msg(t: i64, w: u32, h: u32, depth: &[f32]) -> Vec<u8> {
    Image {
        header: header(t),
        height: h,
        width: w,
        encoding: "16UC1".into(),
        is_bigendian: 0,
        step: w * 2,
        data: depth
            .iter()
            .flat_map(|&d| {
                let mm = if d.is_finite() {
                    (d * 1000.0).round().clamp(0.0, 65535.0)
                } else {
                    0.0
                };
                (mm as u16).to_le_bytes()
            })
            .collect(),
    }
    .encode()
}

fn info_msg(cam: &Camera) -> Vec<u8> {
    let i = cam.intrinsics;
    CameraInfo {
        header: header(T0),
        height: i.height,
        width: i.width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [
            i.fx as f64,
            0.0,
            i.cx as f64,
            0.0,
            i.fy as f64,
            i.cy as f64,
            0.0,
            0.0,
            1.0,
        ],
        ..Default::default()
    }
    .encode()
}

/// A bag of `frames` at 10 Hz: RGB (rgb8), depth (16UC1, 4 ms later), odometry, CameraInfo.
fn write_bag(
    cam: &Camera,
    frames: &[SimFrame],
    chunk: Option<u64>,
    compression: Option<mcap::Compression>,
) -> Vec<u8> {
    let mut b = BagWriter::new(chunk, compression);
    b.put("/camera_info", T0, &info_msg(cam));
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    for (k, (rgb, depth, pose)) in frames.iter().enumerate() {
        let t = T0 + k as i64 * 100_000_000;
        b.put(
            "/odom",
            t,
            &Odometry::planar(Time::from_nanos(t), *pose, [0.3, 0.1]).encode(),
        );
        b.put(
            "/rgb",
            t,
            &rgb_msg(t, cam, rgb, if k % 2 == 0 { "rgb8" } else { "bgr8" }),
        );
        b.put(
            "/depth",
            t + 4_000_000,
            &depth_msg(t + 4_000_000, w, h, depth),
        );
    }
    b.finish()
}

fn cfg() -> ReplayConfig {
    let mut c = ReplayConfig::new("/rgb", "/depth");
    c.odom_topic = Some("/odom".into());
    c
}

#[test]
fn a_bag_round_trips_frames_poses_and_the_camera() {
    let (cam, frames) = sim_frames(4);
    let p = tmp("roundtrip.mcap");
    std::fs::write(
        &p,
        write_bag(&cam, &frames, None, Some(mcap::Compression::Zstd)),
    )
    .unwrap();
    let bag = Bag::open(&p).unwrap();
    let ci = bag.camera_info("/camera_info").unwrap().unwrap();
    assert_eq!(ci.intrinsics().unwrap(), cam.intrinsics);
    let (got, skipped) = replay_all(&bag, &cfg());
    assert!(skipped.is_empty(), "{skipped:?}");
    assert_eq!(got.len(), frames.len());
    for (g, (rgb, depth, pose)) in got.iter().zip(&frames) {
        assert_eq!(&g.rgb, rgb, "rgb8 and bgr8 both decode to the same RGB");
        for (a, b) in g.depth.iter().zip(depth) {
            assert!((a - b).abs() <= 0.0005 + 1e-6, "depth {a} vs {b}");
        }
        let q = g.odom.as_ref().unwrap().pose2();
        let dyaw = (q.yaw - pose.yaw + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU)
            - std::f32::consts::PI;
        assert!(
            (q.x - pose.x).abs() < 1e-5 && dyaw.abs() < 1e-5,
            "{q:?} vs {pose:?}"
        );
        assert_eq!(g.depth_stamp.as_nanos() - g.stamp.as_nanos(), 4_000_000);
    }
}

#[test]
fn a_corrupt_chunk_costs_only_its_own_frames() {
    let (cam, frames) = sim_frames(4);
    // zstd chunks fail to decompress; uncompressed ones fail their CRC (checked before use).
    for compression in [Some(mcap::Compression::Zstd), None] {
        // One chunk per message (each image is larger than the chunk size).
        let mut bytes = write_bag(&cam, &frames, Some(4096), compression);
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let rgb_id = summary
            .channels
            .values()
            .find(|c| c.topic == "/rgb")
            .unwrap()
            .id;
        let rgb_chunks: Vec<_> = summary
            .chunk_indexes
            .iter()
            .filter(|c| c.message_index_offsets.contains_key(&rgb_id))
            .collect();
        assert_eq!(rgb_chunks.len(), 4);
        let c = rgb_chunks[1];
        let mid = (c.chunk_start_offset + c.chunk_length / 2) as usize;
        for b in &mut bytes[mid..mid + 64] {
            *b ^= 0x5a;
        }
        let p = tmp("corrupt.mcap");
        std::fs::write(&p, &bytes).unwrap();
        let bag = Bag::open(&p).unwrap();
        let (got, skipped) = replay_all(&bag, &cfg());
        assert_eq!(got.len(), 3, "{skipped:?}");
        assert!(
            skipped
                .iter()
                .any(|s| s.topic == "bag" && s.reason.contains("chunk at offset")),
            "{skipped:?}"
        );
        for g in &got {
            let k = ((g.stamp.as_nanos() - T0) / 100_000_000) as usize;
            assert_ne!(k, 1, "the corrupt frame is not replayed");
            assert_eq!(g.rgb, frames[k].0);
        }
    }
}

#[test]
fn wrong_encodings_sizes_and_missing_partners_are_reported_and_skipped() {
    let (cam, frames) = sim_frames(1);
    let (rgb, depth, pose) = &frames[0];
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let mut b = BagWriter::new(None, None);
    let t = |k: i64| T0 + k * 100_000_000;
    for k in 0..6 {
        b.put(
            "/odom",
            t(k),
            &Odometry::planar(Time::from_nanos(t(k)), *pose, [0.0; 2]).encode(),
        );
    }
    // 0: RGB in mono8.
    b.put("/rgb", t(0), &{
        let mut m = Image::decode(&rgb_msg(t(0), &cam, rgb, "rgb8")).unwrap();
        m.encoding = "mono8".into();
        m.encode()
    });
    b.put("/depth", t(0), &depth_msg(t(0), w, h, depth));
    // 1: depth in 8UC1.
    b.put("/rgb", t(1), &rgb_msg(t(1), &cam, rgb, "rgb8"));
    b.put("/depth", t(1), &{
        let mut m = Image::decode(&depth_msg(t(1), w, h, depth)).unwrap();
        m.encoding = "8UC1".into();
        m.encode()
    });
    // 2: depth of another size.
    b.put("/rgb", t(2), &rgb_msg(t(2), &cam, rgb, "rgb8"));
    b.put(
        "/depth",
        t(2),
        &depth_msg(t(2), w / 2, h, &depth[..(w / 2 * h) as usize]),
    );
    // 3: a step and data too short for the image; 4: not CDR at all.
    b.put("/rgb", t(3), &{
        let mut m = Image::decode(&rgb_msg(t(3), &cam, rgb, "rgb8")).unwrap();
        m.data.truncate(100);
        m.encode()
    });
    b.put("/depth", t(3), &depth_msg(t(3), w, h, depth));
    b.put("/rgb", t(4), b"\xff\xff\xff");
    // 5: a good frame.
    b.put("/rgb", t(5), &rgb_msg(t(5), &cam, rgb, "rgb8"));
    b.put("/depth", t(5), &depth_msg(t(5), w, h, depth));
    let p = tmp("wrong.mcap");
    std::fs::write(&p, b.finish()).unwrap();
    let (got, skipped) = replay_all(&Bag::open(&p).unwrap(), &cfg());
    assert_eq!(got.len(), 1, "{skipped:?}");
    assert_eq!(got[0].stamp.as_nanos(), t(5));
    let reasons: Vec<&str> = skipped.iter().map(|s| s.reason.as_str()).collect();
    for want in [
        "mono8",
        "8UC1",
        "register the depth",
        "do not hold",
        "encapsulation",
    ] {
        assert!(
            reasons.iter().any(|r| r.contains(want)),
            "no {want:?} in {reasons:?}"
        );
    }
    // Topics that are not in the bag, or the wrong type, are errors before any frame.
    let mut c = cfg();
    c.depth_topic = "/nope".into();
    let e = Bag::open(&p).unwrap().replay(&c, |_| Ok(())).unwrap_err();
    assert!(e.to_string().contains("/nope"), "{e}");
    let mut c = cfg();
    c.rgb_topic = "/odom".into();
    c.odom_topic = None;
    let (got, skipped) = replay_all(&Bag::open(&p).unwrap(), &c);
    assert!(got.is_empty());
    assert!(
        skipped
            .iter()
            .any(|s| s.reason.contains("nav_msgs/msg/Odometry")),
        "{skipped:?}"
    );
}

#[test]
fn a_truncated_bag_is_read_up_to_the_damage() {
    let (cam, frames) = sim_frames(4);
    let bytes = write_bag(&cam, &frames, Some(4096), None);
    let cut = &bytes[..bytes.len() * 6 / 10];
    let p = tmp("truncated.mcap");
    std::fs::write(&p, cut).unwrap();
    let bag = Bag::open(&p).unwrap();
    assert!(!bag.is_indexed(), "the summary is gone with the tail");
    let (got, skipped) = replay_all(&bag, &cfg());
    assert!(!got.is_empty() && got.len() < 4, "{} frames", got.len());
    for g in &got {
        let k = ((g.stamp.as_nanos() - T0) / 100_000_000) as usize;
        assert_eq!(g.rgb, frames[k].0);
    }
    assert!(
        skipped.iter().any(|s| s.reason.contains("no usable index")),
        "{skipped:?}"
    );
    // Not MCAP at all, and a folder without one: typed errors.
    let q = tmp("not.mcap");
    std::fs::write(&q, b"hello").unwrap();
    assert!(matches!(Bag::open(&q), Err(tinynav::Error::Bag { .. })));
    let d = tmp("empty_dir");
    std::fs::create_dir_all(&d).unwrap();
    assert!(matches!(Bag::open(&d), Err(tinynav::Error::Bag { .. })));
}

/// Random byte flips, truncations and splices of a small bag: opening and replaying may fail
/// with a typed error or skip messages, never panic.
#[test]
fn mutated_bags_never_panic() {
    let base = std::fs::read(format!("{FIX}rosbags_small/rosbags_small.mcap")).unwrap();
    let seed = std::env::var("TINYNAV_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .unwrap_or(0x9E37_79B9_7F4A_7C15u64 ^ std::process::id() as u64);
    eprintln!("seed {seed} (TINYNAV_FUZZ_SEED reproduces)");
    let mut s = seed | 1;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let iters = 150
        * std::env::var("TINYNAV_FUZZ_ITERS")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .unwrap_or(1);
    let mut c = ReplayConfig::new("/camera/color/image_raw", "/camera/depth/image_rect_raw");
    c.odom_topic = Some("/odom".into());
    let p = tmp("mutated.mcap");
    let (mut opened, mut frames) = (0, 0);
    for _ in 0..iters {
        let mut b = base.clone();
        match next() % 3 {
            0 => {
                for _ in 0..1 + next() % 8 {
                    let i = (next() as usize) % b.len();
                    b[i] ^= 1 << (next() % 8);
                }
            }
            1 => b.truncate((next() as usize) % b.len()),
            _ => {
                let (i, j) = ((next() as usize) % b.len(), (next() as usize) % b.len());
                let n = ((next() as usize) % 64).min(b.len() - i.max(j));
                b.copy_within(i..i + n, j);
            }
        }
        std::fs::write(&p, &b).unwrap();
        if let Ok(bag) = Bag::open(&p) {
            opened += 1;
            let _ = bag.topics();
            let _ = bag.camera_info("/camera/color/camera_info");
            let _ = bag.replay(&c, |e| {
                if let ReplayEvent::Frame(f) = e {
                    frames += 1;
                    assert_eq!(f.rgb.len(), 20 * 12 * 3);
                    assert_eq!(f.depth.len(), 20 * 12);
                }
                Ok(())
            });
        }
    }
    eprintln!("{iters} mutations: {opened} opened, {frames} frames decoded");
    assert!(opened > 0);
}

fn plan_for(cam: &Camera, rgb: &[u8], depth: &[f32]) -> (Navigator, tinynav::Plan) {
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let heads = tinynav::navigator::builder::shipped_heads().unwrap();
    let mut cfg = NavigatorConfig {
        plan_detail: true,
        ..Default::default()
    };
    cfg.geometry.camera = *cam;
    let mut nav = Navigator::new_cpu(enc, heads, cfg).unwrap();
    let plan = nav
        .plan(rgb, depth, Vec2::new(3.0, 0.5), [0.2, 0.0])
        .unwrap();
    (nav, plan)
}

#[test]
fn a_recording_reads_back_with_its_channels_schemas_and_contents() {
    let (cam, frames) = sim_frames(1);
    let (rgb, depth, _) = &frames[0];
    let (nav, plan) = plan_for(&cam, rgb, depth);
    let grid = nav.config().geometry.grid;
    let mut rec = Recorder::new()
        .with_writer(Cursor::new(Vec::new()))
        .unwrap();
    let steps = 3;
    for k in 0..steps {
        rec.record(&RecordStep {
            time_ns: 1_000_000_000 + k * 500_000_000,
            camera: &cam,
            grid: &grid,
            rgb,
            depth,
            plan: &plan,
            pose: Some(Pose2 {
                x: k as f32,
                y: 0.5,
                yaw: 0.1,
            }),
        })
        .unwrap();
    }
    // Wrong sizes are typed errors, not a half-written step.
    assert!(
        rec.record(&RecordStep {
            time_ns: 0,
            camera: &cam,
            grid: &grid,
            rgb: &rgb[3..],
            depth,
            plan: &plan,
            pose: None,
        })
        .is_err()
    );
    assert_eq!(rec.steps(), steps as usize);
    let bytes = rec.finish().unwrap().unwrap().into_inner();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.channels.len(), TOPICS.len());
    let counts = &summary.stats.as_ref().unwrap().channel_message_counts;
    for (topic, schema) in TOPICS {
        let c = summary
            .channels
            .values()
            .find(|c| c.topic == topic)
            .unwrap();
        let s = c.schema.as_ref().unwrap();
        assert_eq!(s.name, schema, "{topic}");
        // Foxglove's schemas as the SDK ships them (protobuf descriptors); ours a JSON schema.
        if schema.starts_with("foxglove.") {
            assert_eq!(
                (s.encoding.as_str(), c.message_encoding.as_str()),
                ("protobuf", "protobuf")
            );
            assert!(!s.data.is_empty(), "{topic}");
        } else {
            assert_eq!(
                (s.encoding.as_str(), c.message_encoding.as_str()),
                ("jsonschema", "json")
            );
            let _: serde_json::Value = serde_json::from_slice(&s.data).unwrap();
        }
        assert_eq!(counts[&c.id], steps, "{topic}");
    }
    let (rows, cols) = (grid.rows as usize, grid.cols as usize);
    let detail = plan.detail().unwrap();
    let mut seen = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let n = seen.entry(m.channel.topic.clone()).or_insert(0u64);
        let k = *n;
        *n += 1;
        let data = &m.data[..];
        match m.channel.topic.as_str() {
            "/camera/rgb" => {
                let msg = fox::CompressedImage::decode(data).unwrap();
                assert_eq!(msg.format, "jpeg");
                let img = image::load_from_memory(&msg.data).unwrap().to_rgb8();
                assert_eq!(
                    img.dimensions(),
                    (cam.intrinsics.width, cam.intrinsics.height)
                );
                let t = msg.timestamp.unwrap();
                assert_eq!(t.total_nanos(), 1_000_000_000 + k * 500_000_000);
                assert_eq!(m.log_time, t.total_nanos());
            }
            "/camera/depth" => {
                let msg = fox::RawImage::decode(data).unwrap();
                assert_eq!(
                    (msg.encoding.as_str(), msg.step),
                    ("16UC1", cam.intrinsics.width * 2)
                );
                assert_eq!(msg.data.len(), depth.len() * 2);
                for (k, (c, want)) in msg.data.chunks_exact(2).zip(depth).enumerate().step_by(997) {
                    let mm = u16::from_le_bytes([c[0], c[1]]) as f32;
                    assert!((mm / 1000.0 - want).abs() <= 0.0005 + 1e-6, "pixel {k}");
                }
            }
            "/tinynav/occupancy" => {
                let msg = fox::Grid::decode(data).unwrap();
                assert_eq!(msg.column_count as usize, rows);
                assert_eq!((msg.cell_stride, msg.row_stride), (5, 5 * rows as u32));
                assert_eq!(msg.fields.len(), 5);
                assert_eq!(msg.data.len(), rows * cols * 5);
                // Foxglove cell (i along x forward, j along y left) = tinynav cell
                // (rows−1−i, cols−1−j).
                for (n, cell) in msg.data.chunks_exact(5).enumerate() {
                    let (i, jj) = (n % rows, n / rows);
                    let want = detail.occupancy[(rows - 1 - i) * cols + (cols - 1 - jj)];
                    assert_eq!(cell[0] as u32, want, "cell {n}");
                }
            }
            "/tinynav/costmap" => {
                let msg = fox::Grid::decode(data).unwrap();
                assert_eq!(msg.fields[0].name, "cost");
                for (n, c) in msg.data.chunks_exact(4).enumerate().step_by(61) {
                    let (i, jj) = (n % rows, n / rows);
                    let got = f32::from_le_bytes(c.try_into().unwrap());
                    assert_eq!(
                        got,
                        detail.cost[(rows - 1 - i) * cols + (cols - 1 - jj)],
                        "cell {n}"
                    );
                }
            }
            "/tinynav/plan" => {
                let msg = fox::SceneUpdate::decode(data).unwrap();
                let lines = &msg.entities[0].lines;
                let traj = usize::from(!plan.trajectory.is_empty());
                assert_eq!(lines.len(), detail.candidates.len() + traj);
                assert_eq!(msg.entities[0].spheres.len(), 1);
            }
            "/tf" => {
                let msg = fox::FrameTransforms::decode(data).unwrap();
                let [odom, camera] = &msg.transforms[..] else {
                    panic!("{} transforms", msg.transforms.len());
                };
                assert_eq!(
                    (odom.parent_frame_id.as_str(), odom.child_frame_id.as_str()),
                    ("odom", "base_link")
                );
                assert_eq!(camera.child_frame_id, "camera");
                let tr = odom.translation.as_ref().unwrap();
                assert_eq!((tr.x, tr.y), (k as f64, 0.5));
                let q = odom.rotation.as_ref().unwrap();
                assert!((2.0 * q.z.atan2(q.w) - 0.1).abs() < 1e-6);
            }
            "/tinynav/plan_info" => {
                let j: serde_json::Value = serde_json::from_slice(data).unwrap();
                assert_eq!(j["fallback"].as_bool().unwrap(), plan.fallback);
                assert_eq!(j["scores"].as_array().unwrap().len(), plan.scores.len());
            }
            t => panic!("unexpected topic {t}"),
        }
    }
    assert_eq!(seen.values().sum::<u64>(), TOPICS.len() as u64 * steps);
}

#[test]
fn tinynav_replay_runs_end_to_end() {
    let (cam, frames) = sim_frames(3);
    let p = tmp("cli.mcap");
    std::fs::write(
        &p,
        write_bag(&cam, &frames, None, Some(mcap::Compression::Lz4)),
    )
    .unwrap();
    let out = tmp("cli_out");
    let rec = tmp("cli_run.mcap");
    let bin = env!("CARGO_BIN_EXE_tinynav");
    let o = std::process::Command::new(bin)
        .arg("replay")
        .arg(&p)
        .args(["--rgb", "/rgb", "--depth", "/depth", "--odom", "/odom"])
        .args([
            "--camera-info",
            "/camera_info",
            "--goal",
            "4,1",
            "--panel-every",
            "2",
        ])
        .arg("--out")
        .arg(&out)
        .arg("--mcap")
        .arg(&rec)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{text}");
    assert!(text.contains("3 planned"), "{text}");
    let csv = std::fs::read_to_string(out.join("plans.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    assert_eq!(
        std::fs::read_to_string(out.join("plans.jsonl"))
            .unwrap()
            .lines()
            .count(),
        3
    );
    assert!(out.join("panel_00000.png").exists() && out.join("panel_00002.png").exists());
    let bytes = std::fs::read(&rec).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(s.channels.len(), TOPICS.len());
    // The goal is in the odometry frame: the robot-frame goal of each row follows the pose.
    for (line, (_, _, pose)) in csv.lines().skip(1).zip(&frames) {
        let v: Vec<f32> = line
            .split(',')
            .map(|x| x.parse().unwrap_or(f32::NAN))
            .collect();
        let g = pose.to_robot(Vec2::new(4.0, 1.0));
        assert!(
            (v[2] - g.x).abs() < 1e-3 && (v[3] - g.y).abs() < 1e-3,
            "{line}"
        );
    }
    // A bad topic exits non-zero with a message naming it.
    let o = std::process::Command::new(bin)
        .arg("replay")
        .arg(&p)
        .args(["--rgb", "/nope", "--depth", "/depth", "--goal", "1,0"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nope"));
}

/// A bag whose one chunk is cut short reports the damage, not a missing topic; a bad CameraInfo
/// is skipped with its topic and the next good one is used; `max_frames` stops the reading.
#[test]
fn damage_is_named_bad_camera_info_is_skipped_and_max_frames_stops_reading() {
    let (cam, frames) = sim_frames(4);
    let whole = write_bag(&cam, &frames, None, None);
    let p = tmp("one_chunk_cut.mcap");
    std::fs::write(&p, &whole[..whole.len() * 9 / 10]).unwrap();
    let bag = Bag::open(&p).unwrap();
    let (topics, damage) = bag.topics_and_damage();
    assert!(topics.iter().all(|t| t.topic != "/rgb"), "{topics:?}");
    assert!(!damage.is_empty(), "the scan says why it stopped");
    let e = bag.replay(&cfg(), |_| Ok(())).unwrap_err().to_string();
    assert!(e.contains("damaged") && e.contains("\"/rgb\""), "{e}");

    let mut b = BagWriter::new(None, None);
    b.put("/camera_info", T0, b"\x00\x01\x00\x00garbage");
    b.put("/camera_info", T0 + 1, &info_msg(&cam));
    let q = tmp("bad_info.mcap");
    std::fs::write(&q, b.finish()).unwrap();
    let (ci, skipped) = Bag::open(&q)
        .unwrap()
        .camera_info_reporting("/camera_info")
        .unwrap();
    assert_eq!(ci.unwrap().intrinsics().unwrap(), cam.intrinsics);
    assert_eq!(skipped.len(), 1);
    assert_eq!(skipped[0].topic, "/camera_info");

    let r = tmp("max_frames.mcap");
    std::fs::write(&r, &whole).unwrap();
    let bag = Bag::open(&r).unwrap();
    let full = bag.replay(&cfg(), |_| Ok(())).unwrap();
    let mut c = cfg();
    c.max_frames = Some(2);
    let mut got = 0;
    let st = bag
        .replay(&c, |e| {
            got += matches!(e, ReplayEvent::Frame(_)) as usize;
            Ok(())
        })
        .unwrap();
    assert_eq!((got, st.frames), (2, 2));
    assert!(
        st.messages < full.messages,
        "{} of {} messages read",
        st.messages,
        full.messages
    );
}

/// A rosbag2 folder: `metadata.yaml` names the file, says when the storage is not MCAP or the
/// file is compressed whole; without it, a `*.mcap.zstd` is named as compressed.
#[test]
fn rosbag2_folders_follow_their_metadata() {
    let (cam, frames) = sim_frames(2);
    let bytes = write_bag(&cam, &frames, None, None);
    let meta = |storage: &str, file: &str, mode: &str| {
        format!(
            "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: {storage}\n  \
             relative_file_paths:\n    - {file}\n  duration:\n    nanoseconds: 1\n  \
             compression_format: \"zstd\"\n  compression_mode: {mode}\n"
        )
    };
    let d = tmp("rosbag2_ok");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("rec_0.mcap"), &bytes).unwrap();
    std::fs::write(d.join("metadata.yaml"), meta("mcap", "rec_0.mcap", "\"\"")).unwrap();
    assert_eq!(replay_all(&Bag::open(&d).unwrap(), &cfg()).0.len(), 2);
    let refused = |yaml: String| {
        std::fs::write(d.join("metadata.yaml"), yaml).unwrap();
        Bag::open(&d).err().unwrap().to_string()
    };
    let e = refused(meta("sqlite3", "rec_0.db3", "\"\""));
    assert!(
        e.contains("sqlite3") && e.contains("ros2 bag convert"),
        "{e}"
    );
    let e = refused(meta("mcap", "rec_0.mcap.zstd", "FILE"));
    assert!(
        e.contains("compression_mode FILE") && e.contains("rec_0.mcap.zstd"),
        "{e}"
    );
    assert!(!e.contains("  "), "no stray spaces: {e}");
    let z = tmp("rosbag2_zstd");
    std::fs::create_dir_all(&z).unwrap();
    std::fs::write(z.join("rec_0.mcap.zstd"), b"(zstd bytes)").unwrap();
    let e = Bag::open(&z).err().unwrap().to_string();
    assert!(e.contains("compressed whole"), "{e}");
    let empty = tmp("rosbag2_empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = Bag::open(&empty).err().unwrap().to_string();
    assert!(!e.contains("  "), "no stray spaces: {e}");
}
