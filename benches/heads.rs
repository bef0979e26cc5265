//! Criterion benches of the heads and the navigator, GPU (standalone kernels, upload + submit +
//! read-back, via `iter_custom`) beside the CPU twins. `cargo bench --bench heads`.

use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec2;
use tinynav::diffusion::ddpm::{self, DdpmConfig, DdpmSchedule};
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, Precision};
use tinynav::geometry::synthetic::{demo_scene, render_depth, render_rgb};
use tinynav::gpu::GpuContext;
use tinynav::heads::HeadsWeights;
use tinynav::heads::gpu::{EgressGpu, GeneratorGpu, NavPredictorGpu};
use tinynav::{Navigator, NavigatorConfig};

fn timed(n: u64, mut f: impl FnMut()) -> Duration {
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    t.elapsed()
}

fn bench(c: &mut Criterion) {
    let root = env!("CARGO_MANIFEST_DIR");
    let h = HeadsWeights::load(
        format!("{root}/weights/heads.safetensors"),
        format!("{root}/weights/heads.json"),
    )
    .unwrap();
    let ctx = Arc::new(GpuContext::new().expect("a GPU adapter (lavapipe works)"));
    eprintln!("adapter: {}", ctx.describe());
    let (t, g, p) = (
        vec![0.1f32; 144 * 384],
        vec![0.2f32; 8],
        vec![0.3f32; 144 * 4],
    );
    let bev = vec![0.5f32; 3 * 64 * 64];
    let post = vec![1.0 / 4096.0; 4096];
    let s = DdpmSchedule::new(DdpmConfig::default()).unwrap();
    let eg = EgressGpu::new(&ctx, &h, 9, 16).unwrap();
    let np = NavPredictorGpu::new(&ctx, &h).unwrap();
    let gn = GeneratorGpu::new(&ctx, &h, &s, 16, 1).unwrap();
    let mut grp = c.benchmark_group("heads");
    grp.sample_size(10);
    grp.warm_up_time(Duration::from_millis(300));
    grp.measurement_time(Duration::from_secs(2));
    grp.bench_function("egress/gpu", |b| {
        b.iter_custom(|n| timed(n, || drop(eg.run(&ctx, &t, &g, &p).unwrap())))
    });
    grp.bench_function("egress/cpu", |b| {
        b.iter(|| h.egress(&t, &g, &p, 9, 16).unwrap())
    });
    grp.bench_function("navpred/gpu", |b| {
        b.iter_custom(|n| timed(n, || drop(np.run(&ctx, &bev).unwrap())))
    });
    grp.bench_function("navpred/cpu", |b| b.iter(|| h.navpred(&bev).unwrap()));
    grp.bench_function("generator+ddpm/gpu", |b| {
        b.iter_custom(|n| {
            timed(n, || {
                drop(gn.sample(&ctx, &post, [3.0, 0.5], [0.2, 0.0]).unwrap())
            })
        })
    });
    grp.bench_function("generator+ddpm/cpu", |b| {
        b.iter(|| {
            let code = h.encode_posterior(&post).unwrap();
            let mut x = ddpm::initial_noise(1, 16, 12);
            for st in &s.steps {
                let x0 = h
                    .generator(&x, st.t, &code, [3.0, 0.5], [0.2, 0.0])
                    .unwrap();
                ddpm::step_cpu(st, 1.0, &x0, &mut x, 12, 1);
            }
            x
        })
    });
    grp.finish();
    // End to end (stand-in encoder, the shipped heads trained against it), both backends.
    let cfg = NavigatorConfig::default();
    let cam = cfg.geometry.camera;
    let (rgb, depth) = (
        render_rgb(&cam, &demo_scene()),
        render_depth(&cam, &demo_scene()),
    );
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let mut cpu = Navigator::new_cpu(enc.clone(), h.clone(), cfg.clone()).unwrap();
    let mut gpu = Navigator::new_gpu(ctx.clone(), enc, h, cfg, Precision::F32).unwrap();
    let mut grp = c.benchmark_group("navigator");
    grp.sample_size(10);
    grp.warm_up_time(Duration::from_millis(500));
    grp.measurement_time(Duration::from_secs(5));
    let goal = Vec2::new(8.0, 1.0);
    grp.bench_function("end_to_end/cpu", |b| {
        b.iter(|| cpu.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap())
    });
    grp.bench_function("end_to_end/gpu", |b| {
        b.iter(|| gpu.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap())
    });
    grp.finish();
    // Per-stage split of the single-submission GPU frame (timestamp queries, where available)
    // beside the CPU backend's host timings, median of 5 frames each.
    let median = |nav: &mut Navigator| {
        let mut frames: Vec<_> = (0..5)
            .map(|_| nav.plan(&rgb, &depth, goal, [0.2, 0.0]).unwrap().timings)
            .collect();
        frames.sort_by(|a, b| a.total.total_cmp(&b.total));
        frames.swap_remove(2)
    };
    if let Some((pool, n)) = gpu.gpu_pool() {
        println!("GPU navigator: {n} dispatches, {}", pool.report());
    }
    let profiled = gpu.set_profiling(true);
    let (g, c) = (median(&mut gpu), median(&mut cpu));
    println!("per stage (ms)      encoder  egress geometry navpred generator critic   total");
    for (name, t) in [("CPU", &c), ("GPU (timestamps)", &g)] {
        if name.starts_with("GPU") && !profiled {
            println!("GPU: adapter has no timestamps; total {:.1} ms", t.total);
            continue;
        }
        println!(
            "{name:<18} {:>8.2} {:>7.2} {:>8.2} {:>7.2} {:>9.2} {:>6.2} {:>7.1}",
            t.encoder, t.egress, t.geometry, t.navpred, t.generator, t.critic, t.total
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
