//! CPU navigator end to end at the defaults (640×360, 224×126 encoder input, 16 candidates, 10
//! DDPM steps), with the encoder in f32 and in bf16 (the tier it found): median per-stage times
//! over frames and the end-to-end / encoder ratio. `cargo bench --bench navigator`
//! (`TINYNAV_BENCH_ONLY=f32` or `bf16`: one row).

use glam::Vec2;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, Precision};
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::heads::HeadsWeights;
use tinynav::{Navigator, NavigatorConfig};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let root = env!("CARGO_MANIFEST_DIR");
    let cfg = NavigatorConfig::default();
    let cam = cfg.geometry.camera;
    let scene = demo_scene();
    let (rgb, depth) = (render_rgb(&cam, &scene), render_depth(&cam, &scene));
    let heads = HeadsWeights::load(
        format!("{root}/weights/heads.safetensors"),
        format!("{root}/weights/heads.json"),
    )
    .unwrap();
    let frames: usize = std::env::var("TINYNAV_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    println!(
        "| encoder, sampler | ms: encoder | egress | geometry | navpred | generator (10 steps × 16) | critic | outside stages | total | total/encoder |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    // The default sampler (side-conditioned candidates) and the paper's (all on the whole P);
    // then a frame whose candidates are all rejected (the critic's clearance beyond the room),
    // with the route search (the default: its host time is in "outside stages") and without.
    let rejected = |route| NavigatorConfig {
        critic_clearance: 100.0,
        recovery: tinynav::RecoveryConfig {
            route,
            ..cfg.recovery
        },
        ..cfg.clone()
    };
    let samplers = [
        ("side candidates 8", cfg.clone()),
        (
            "side candidates 0",
            NavigatorConfig {
                side_candidates: 0,
                ..cfg.clone()
            },
        ),
        (
            "all rejected, route search",
            rejected(tinynav::navigator::route::RouteConfig::default()),
        ),
        (
            "all rejected, spin",
            rejected(tinynav::navigator::route::RouteConfig::OFF),
        ),
    ];
    // TINYNAV_BENCH_ONLY=f32|bf16 runs one row (e.g. to profile it).
    let only = std::env::var("TINYNAV_BENCH_ONLY").unwrap_or_default();
    for (precision, (sampler, cfg)) in [Precision::F32, Precision::Bf16Weights]
        .into_iter()
        .flat_map(|p| samplers.iter().map(move |s| (p, s)))
    {
        if (only == "f32" && precision != Precision::F32)
            || (only == "bf16" && precision == Precision::F32)
        {
            continue;
        }
        let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
        let mut nav =
            Navigator::new_cpu_with_precision(enc, heads.clone(), cfg.clone(), precision).unwrap();
        nav.plan(&rgb, &depth, Vec2::new(8.0, 1.0), [0.0, 0.0])
            .unwrap();
        let plans: Vec<_> = (0..frames)
            .map(|_| {
                nav.plan(&rgb, &depth, Vec2::new(8.0, 1.0), [0.2, 0.0])
                    .unwrap()
                    .timings
            })
            .collect();
        let m =
            |f: fn(&tinynav::navigator::StageTimings) -> f64| median(plans.iter().map(f).collect());
        let (enc, total) = (m(|t| t.encoder), m(|t| t.total));
        let glue = median(
            plans
                .iter()
                .map(|t| {
                    // The geometry runs beside encoder + egress: the longer branch counts.
                    t.total
                        - ((t.encoder + t.egress).max(t.geometry)
                            + t.navpred
                            + t.generator
                            + t.critic)
                })
                .collect(),
        );
        let ratio = median(plans.iter().map(|t| t.total / t.encoder).collect());
        println!(
            "| {}, {sampler} | {enc:.1} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {glue:.2} | {total:.1} | {ratio:.2} |",
            nav.encoder_backend(),
            m(|t| t.egress),
            m(|t| t.geometry),
            m(|t| t.navpred),
            m(|t| t.generator),
            m(|t| t.critic),
        );
    }
    println!(
        "(median of {frames} frames each; the geometry runs beside encoder + egress on the same two cores, so those overlap; outside stages = total − (max(encoder + egress, geometry) + the rest); total/encoder is the median of the per-frame ratios)"
    );
}
