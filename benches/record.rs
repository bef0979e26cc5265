//! The cost of recording a planning step for Foxglove (`--mcap`, `--live`): one step of the
//! default 640×360 camera and 64×64 grids with every candidate — built and logged to an
//! in-memory MCAP file; with no sink; and (feature `live`) with a live view no client watches.
//! Prints the file's bytes per step (the same frame each step: zstd makes that smaller than a
//! run's). `cargo bench --features live --bench record`.

use std::hint::black_box;
use std::io::Cursor;

use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec2;
use tinynav::encoder::EncoderConfig;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::heads::HeadsWeights;
use tinynav::navigator::{Navigator, NavigatorConfig, Pose2};
use tinynav::robot::record::{RecordStep, Recorder};

fn bench(c: &mut Criterion) {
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
    let cam = cfg.geometry.camera;
    let (rgb, depth) = (
        render_rgb(&cam, &demo_scene()),
        render_depth(&cam, &demo_scene()),
    );
    let mut nav = Navigator::new_cpu(enc, heads, cfg).unwrap();
    let plan = nav
        .plan(&rgb, &depth, Vec2::new(4.0, 0.0), [0.0, 0.0])
        .unwrap();
    let grid = nav.config().geometry.grid;
    let step = |k: u64| RecordStep {
        time_ns: k * 500_000_000,
        camera: &cam,
        grid: &grid,
        rgb: &rgb,
        depth: &depth,
        plan: &plan,
        pose: Some(Pose2::default()),
    };

    let steps = 20;
    let mut rec = Recorder::new()
        .with_writer(Cursor::new(Vec::new()))
        .unwrap();
    for k in 0..steps {
        rec.record(&step(k)).unwrap();
    }
    let bytes = rec.finish().unwrap().unwrap().into_inner().len();
    println!(
        "record: {} bytes per step over {steps} steps ({} candidates)",
        bytes / steps as usize,
        plan.scores.len()
    );

    let mut g = c.benchmark_group("record");
    let mut rec = Recorder::new()
        .with_writer(Cursor::new(Vec::new()))
        .unwrap();
    let mut k = 0;
    g.bench_function("step to an MCAP file", |b| {
        b.iter(|| {
            rec.record(black_box(&step(k))).unwrap();
            k += 1;
        })
    });
    drop(rec.finish().unwrap());
    let mut idle: Recorder<Cursor<Vec<u8>>> = Recorder::new();
    g.bench_function("step with no sink", |b| {
        b.iter(|| idle.record(black_box(&step(0))).unwrap())
    });
    #[cfg(feature = "live")]
    {
        let mut live: Recorder = Recorder::new().with_live("127.0.0.1:0").unwrap();
        g.bench_function("step to a live view with no client", |b| {
            b.iter(|| live.record(black_box(&step(0))).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
