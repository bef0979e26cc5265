//! Criterion benches of the geometry kernels, GPU (submit + wait, via `iter_custom`) beside the
//! CPU reference. `cargo bench --bench geometry`.

mod cases;

use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use tinynav::gpu::GpuContext;

fn bench(c: &mut Criterion) {
    let ctx = Arc::new(GpuContext::new().expect("a GPU adapter (lavapipe works)"));
    eprintln!("adapter: {}", ctx.describe());
    for mut case in cases::cases(&ctx) {
        let mut g = c.benchmark_group(case.name.clone());
        g.sample_size(10);
        g.warm_up_time(std::time::Duration::from_millis(300));
        g.measurement_time(std::time::Duration::from_secs(1));
        g.bench_function("gpu", |b| b.iter_custom(|n| (case.gpu)(n)));
        g.bench_function("cpu", |b| b.iter(|| (case.cpu)()));
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
