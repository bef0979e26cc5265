//! The cost of recording a planning step for Foxglove (`--mcap`, `--live`): one step of the
//! default 640×360 camera and 64×64 grids with every candidate — built and logged to an
//! in-memory MCAP file; with no sink; and (feature `live`) with a live view no client watches.
//! Prints the file's bytes per step (the same frame each step: zstd makes that smaller than a
//! run's). `cargo bench --features live --bench record`.

use std::hint::black_box;
use std::io::Cursor;

#[path = "../tests/common/demo_plan.rs"]
mod demo_plan;

use criterion::{Criterion, criterion_group, criterion_main};
use demo_plan::demo_plan;
use tinynav::robot::record::Recorder;

fn bench(c: &mut Criterion) {
    let demo = demo_plan();
    let step = |k: u64| demo.step(k * 500_000_000);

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
        demo.plan.scores.len()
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
