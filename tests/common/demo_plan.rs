//! One planned frame with every detail — the CPU navigator (stand-in encoder, shipped heads,
//! `plan_detail`) on the demo scene, goal 4 m ahead — for the recording's tests and bench.

use glam::Vec2;
use tinynav::encoder::EncoderConfig;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::geometry::{Camera, GridSpec};
use tinynav::navigator::builder::shipped_heads;
use tinynav::navigator::{Navigator, NavigatorConfig, Plan, Pose2};
use tinynav::robot::record::RecordStep;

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
    let heads = shipped_heads().unwrap();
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

impl DemoPlan {
    /// The frame as a recording step at `time_ns`, the robot at the odometry origin.
    pub fn step(&self, time_ns: u64) -> RecordStep<'_> {
        RecordStep {
            time_ns,
            camera: &self.camera,
            grid: &self.grid,
            rgb: &self.rgb,
            depth: &self.depth,
            plan: &self.plan,
            pose: Some(Pose2::default()),
        }
    }
}
