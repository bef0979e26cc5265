//! Any bytes as one frame's inputs (goal, command, pose, contact, depth values) to the CPU
//! navigator with the stand-in encoder and the shipped heads.
#![no_main]

use std::sync::{Mutex, OnceLock};

use glam::Vec2;
use libfuzzer_sys::fuzz_target;
use tinynav::encoder::EncoderConfig;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::heads::HeadsWeights;
use tinynav::navigator::{ContactReport, Pose2};
use tinynav::{Navigator, NavigatorConfig};

fn navigator() -> &'static Mutex<Navigator> {
    static NAV: OnceLock<Mutex<Navigator>> = OnceLock::new();
    NAV.get_or_init(|| {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/");
        let heads = HeadsWeights::load(
            format!("{root}heads.safetensors"),
            format!("{root}heads.json"),
        )
        .unwrap();
        let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
        Mutex::new(Navigator::new_cpu(enc, heads, NavigatorConfig::default()).unwrap())
    })
}

fuzz_target!(|data: &[u8]| {
    let f = |i: usize| {
        data.get(4 * i..4 * i + 4)
            .map_or(1.0, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    let mut nav = navigator().lock().unwrap();
    let cam = nav.config().geometry.camera.intrinsics;
    let n = (cam.width * cam.height) as usize;
    let rgb = vec![128u8; n * 3];
    // The depth repeats the values after the first 9 floats.
    let tail: Vec<f32> = (9..data.len() / 4).map(f).collect();
    let depth: Vec<f32> = (0..n)
        .map(|i| {
            if tail.is_empty() {
                2.0
            } else {
                tail[i % tail.len()]
            }
        })
        .collect();
    let contact = match data.first().map(|b| b % 3) {
        Some(0) => ContactReport::Ahead,
        Some(1) => ContactReport::Towards(Vec2::new(f(7), f(8))),
        _ => ContactReport::None,
    };
    let odom = Pose2 {
        x: f(4),
        y: f(5),
        yaw: f(6),
    };
    let _ = nav.plan_with_odometry(
        &rgb,
        &depth,
        Vec2::new(f(0), f(1)),
        [f(2), f(3)],
        Some(odom),
        contact,
    );
});
