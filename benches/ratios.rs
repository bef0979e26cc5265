//! One run, one table: median GPU time, median CPU-reference time and their ratio for every
//! geometry kernel, plus scipy's EDT on the same sizes when python3 + scipy are installed.
//! `cargo bench --bench ratios` (prints Markdown for BENCHMARKS.md).

mod cases;

use std::sync::Arc;
use std::time::{Duration, Instant};

use tinynav::gpu::GpuContext;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let ctx = Arc::new(GpuContext::new().expect("a GPU adapter (lavapipe works)"));
    let reps = 15;
    println!("adapter: {}", ctx.describe());
    println!("| case | GPU ms (median of {reps}) | CPU ref ms | CPU/GPU |");
    println!("|---|---:|---:|---:|");
    for mut case in cases::cases(&ctx) {
        (case.gpu)(2);
        (case.cpu)();
        let gpu = median(
            (0..reps)
                .map(|_| (case.gpu)(1).as_secs_f64() * 1e3)
                .collect(),
        );
        let cpu = median(
            (0..reps)
                .map(|_| {
                    let t = Instant::now();
                    (case.cpu)();
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect(),
        );
        println!("| {} | {gpu:.3} | {cpu:.3} | {:.2} |", case.name, cpu / gpu);
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/bench_scipy_edt.py");
    match std::process::Command::new("python3").arg(script).output() {
        Ok(o) if o.status.success() => print!(
            "\nscipy.ndimage.distance_transform_edt (same machine, same run):\n{}",
            String::from_utf8_lossy(&o.stdout)
        ),
        Ok(o) => println!(
            "\n(scipy comparison unavailable: {})",
            String::from_utf8_lossy(&o.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ),
        Err(e) => println!("\n(scipy comparison unavailable: {e})"),
    }
    let _ = Duration::ZERO;
}
