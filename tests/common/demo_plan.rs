//! One planned frame with every detail — the CPU navigator (stand-in encoder, shipped heads,
//! `plan_detail`) on the demo scene, goal 4 m ahead — for the recording's tests and bench.

use glam::Vec2;
use tinynav::encoder::EncoderConfig;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::geometry::{Camera, GridSpec};
use tinynav::heads::HeadsWeights;
use tinynav::navigator::{Navigator, NavigatorConfig, Plan};

/// The frame, its plan and the navigator's camera and grid.
pub struct DemoPlan {
    pub camera: Camera,
    pub grid: GridSpec,
    pub rgb: Vec<u8>,
    pub depth: Vec<f32>,
    pub plan: Plan,
}

pub fn demo_plan() -> DemoPlan {
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let heads = HeadsWeights::load(
        format!("{root}/weights/heads.safetensors"),
        format!("{root}/weights/heads.json"),
    )
    .unwrap();
    let cfg = NavigatorConfig {
        plan_detail: true,
        ..Default::default()
    };
    let camera = cfg.geometry.camera;
    let (rgb, depth) = (
        render_rgb(&camera, &demo_scene()),
        render_depth(&camera, &demo_scene()),
    );
    let mut nav = Navigator::new_cpu(enc, heads, cfg).unwrap();
    let plan = nav
        .plan(&rgb, &depth, Vec2::new(4.0, 0.0), [0.0, 0.0])
        .unwrap();
    DemoPlan {
        camera,
        grid: nav.config().geometry.grid,
        rgb,
        depth,
        plan,
    }
}
