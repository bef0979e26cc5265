//! A tour of the simulator: per family, scene statistics, rendering speed (frames/s at the
//! camera's 640×360) and one oracle episode. `cargo run --release --example sim_tour`.

use std::time::Instant;

use tinynav::sim::baselines::Oracle;
use tinynav::sim::bench::{MAP_RES, RunConfig, run_episode};
use tinynav::sim::gridplan::TrueMap;
use tinynav::sim::render::Renderer;
use tinynav::sim::scene::Kind;
use tinynav::sim::{Episode, Family, Scene};

fn main() -> tinynav::Result<()> {
    let cfg = RunConfig::default();
    let renderer = Renderer::new(cfg.camera);
    for fam in Family::ALL {
        let scene = Scene::generate(fam, fam.eval_seed(0));
        let count = |k: Kind| scene.obstacles.iter().filter(|o| o.kind == k).count();
        let t = Instant::now();
        let map = TrueMap::new(&scene, MAP_RES);
        let map_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let ep =
            Episode::sample(&scene, &map, 0, fam.goal_range(), &cfg.robot).expect("an episode");
        let ep_ms = t.elapsed().as_secs_f64() * 1e3;
        let n = 20;
        let t = Instant::now();
        for k in 0..n {
            let mut p: tinynav::navigator::Pose2 = ep.start.into();
            p.yaw += k as f32 * 0.3;
            std::hint::black_box(renderer.render(&scene, p));
        }
        let fps = n as f64 / t.elapsed().as_secs_f64();
        let t = Instant::now();
        let r = run_episode(&scene, &ep, &mut Oracle, &renderer, &cfg)?;
        println!(
            "{:<15} {:.0}×{:.0} m: {} walls, {} furniture, {} low, {} pillars, {} clutter | map {map_ms:.0} ms, \
             episode sampling {ep_ms:.0} ms | render {fps:.1} frames/s | oracle: {:?}, {:.1} m driven \
             (straight {:.1}, geodesic {:.1}), {} contacts, {:.2} s wall",
            fam.name(),
            scene.max.x - scene.min.x,
            scene.max.y - scene.min.y,
            count(Kind::Wall),
            count(Kind::Furniture),
            count(Kind::Low),
            count(Kind::Pillar),
            count(Kind::Clutter),
            r.termination,
            r.path_length,
            ep.straight,
            ep.geodesic,
            r.contacts.len(),
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
