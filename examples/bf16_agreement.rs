//! The bf16 CPU encoder (AMX tiles where the CPU has them) against the f32 one on simulator
//! frames: the same heads and frame through both navigators, then how often the egress patch
//! agrees, the g_t difference, and the time per frame. Evaluation scenes of every family, poses
//! along each first episode's start heading. `cargo run --release --example bf16_agreement [N]`.

use glam::Vec2;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, Precision};
use tinynav::heads::HeadsWeights;
use tinynav::sim::bench::{MAP_RES, RunConfig};
use tinynav::sim::gridplan::TrueMap;
use tinynav::sim::render::Renderer;
use tinynav::sim::{Episode, Family, Scene};
use tinynav::{Navigator, NavigatorConfig};

fn main() -> tinynav::Result<()> {
    let frames: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(240);
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/");
    let heads = HeadsWeights::load(
        format!("{root}heads.safetensors"),
        format!("{root}heads.json"),
    )?;
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0)?;
    let cfg = NavigatorConfig::default();
    let mut f32n = Navigator::new_cpu(enc.clone(), heads.clone(), cfg.clone())?;
    let mut bf =
        Navigator::new_cpu_with_precision(enc, heads, cfg.clone(), Precision::Bf16Weights)?;
    println!(
        "f32: {}; bf16: {}",
        f32n.encoder_backend(),
        bf.encoder_backend()
    );
    let run = RunConfig::default();
    let renderer = Renderer::new(run.camera);
    let (mut same, mut near, mut n) = (0usize, 0usize, 0usize);
    let mut dg = Vec::new();
    let (mut t32, mut t16, mut e32, mut e16) = (0.0, 0.0, 0.0, 0.0);
    'outer: for k in 0.. {
        for fam in Family::ALL {
            let scene = Scene::generate(fam, fam.eval_seed(k));
            let map = TrueMap::new(&scene, MAP_RES);
            let Some(ep) = Episode::sample(&scene, &map, 0, fam.goal_range(), &run.robot) else {
                continue;
            };
            for step in 0..6 {
                if n == frames {
                    break 'outer;
                }
                let mut pose: tinynav::navigator::Pose2 = ep.start.into();
                pose.yaw += step as f32 * 0.5;
                let f = renderer.render(&scene, pose);
                let goal = pose.to_robot(Vec2::new(ep.goal.x, ep.goal.y));
                let goal = if goal.length() < 0.5 {
                    Vec2::new(3.0, 0.0)
                } else {
                    goal
                };
                let a = f32n.plan(&f.rgb, &f.depth, goal, [0.0; 2])?;
                let b = bf.plan(&f.rgb, &f.depth, goal, [0.0; 2])?;
                (t32, t16) = (t32 + a.timings.total, t16 + b.timings.total);
                (e32, e16) = (e32 + a.timings.encoder, e16 + b.timings.encoder);
                same += usize::from(a.egress_cell == b.egress_cell);
                let (da, db) = (a.egress_cell, b.egress_cell);
                near += usize::from(da.0.abs_diff(db.0) <= 1 && da.1.abs_diff(db.1) <= 1);
                dg.push((a.local_goal - b.local_goal).length());
                n += 1;
            }
        }
    }
    dg.sort_by(|a, b| a.total_cmp(b));
    let pct = |q: f64| dg[((dg.len() - 1) as f64 * q) as usize];
    println!(
        "{n} frames: egress arg-max agrees {:.1} % (within one patch {:.1} %); g_t difference median {:.3} m, 90th pct {:.3} m, max {:.3} m",
        100.0 * same as f64 / n as f64,
        100.0 * near as f64 / n as f64,
        pct(0.5),
        pct(0.9),
        pct(1.0)
    );
    println!(
        "per frame: f32 navigator {:.1} ms (encoder {:.1}), bf16 navigator {:.1} ms (encoder {:.1})",
        t32 / n as f64,
        e32 / n as f64,
        t16 / n as f64,
        e16 / n as f64
    );
    Ok(())
}
