//! Encoder timings in one run: CPU backend in f32 and in bf16 (the tier it found named), GPU
//! (whole encoder, and its matmul kernel alone) and PyTorch eager in fp32 and bf16 (transformers
//! Dinov2Model, if python3 + torch + transformers are installed), at 224×126 (default) and
//! 224×224. Prints Markdown, then one `encoder-ratio` line per size. `cargo bench --bench encoder`.
//!
//! The CPU and PyTorch timings are taken in `TINYNAV_BENCH_ROUNDS` rounds (default 3), each
//! round tinynav then PyTorch back to back: on a shared VM the speed drifts by ±30 % over a
//! minute, so each ratio compares timings seconds apart. Printed: medians over the rounds, and
//! the ratio columns are the median of the per-round ratios.

use std::sync::Arc;
use std::time::Instant;

use tinynav::encoder::cpu::CpuEncoder;
use tinynav::encoder::gpu::{GpuEncoder, GpuEncoderOptions};
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, InputSize, Precision};
use tinynav::gpu::{GpuContext, time_dispatches};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Multiply-adds ×2 of the encoder's matmuls (patch embedding, qkv, scores, P·V, proj, MLP).
fn flops(cfg: &EncoderConfig, size: InputSize) -> f64 {
    let (gh, gw) = size.grid(cfg.patch);
    let np = (gh * gw) as f64;
    let t = np + 1.0;
    let (d, h) = (cfg.dim as f64, cfg.mlp_hidden as f64);
    let block = t * d * 3.0 * d + 2.0 * t * t * d + t * d * d + 2.0 * t * d * h;
    2.0 * (np * 3.0 * (cfg.patch * cfg.patch) as f64 * d + cfg.depth as f64 * block)
}

fn main() {
    let reps: usize = std::env::var("TINYNAV_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(7);
    let cfg = EncoderConfig::vits();
    let w = EncoderWeights::standin(&cfg, 1).unwrap();
    let ctx = Arc::new(GpuContext::new().expect("a GPU adapter (lavapipe works)"));
    println!(
        "adapter: {}; CPU threads: {}",
        ctx.describe(),
        rayon::current_num_threads()
    );
    let cpu = CpuEncoder::new(Arc::new(w.clone())).unwrap();
    let bf = CpuEncoder::with_precision(Arc::new(w.clone()), Precision::Bf16Weights).unwrap();
    let tier = bf.tier().name();
    println!(
        "| input | GFLOP | CPU f32 ms | CPU bf16 ms ({tier}) | GPU encoder ms | GPU GFLOP/s | matmuls only ms | matmul GFLOP/s | PyTorch fp32 ms | PyTorch bf16 ms | CPU f32/PyTorch fp32 | CPU bf16/PyTorch bf16 |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut ratio_lines = Vec::new();
    let mut per_round = Vec::new();
    let rounds: usize = std::env::var("TINYNAV_BENCH_ROUNDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3)
        .max(1);
    for (hh, ww) in [(126usize, 224usize), (224, 224)] {
        let size = InputSize {
            height: hh,
            width: ww,
        };
        let fl = flops(&cfg, size);
        let px: Vec<f32> = (0..3 * hh * ww)
            .map(|i| ((i * 7919) % 255) as f32 / 128.0 - 1.0)
            .collect();
        let time_cpu = |e: &CpuEncoder| {
            e.encode_pixels(&px, size).unwrap();
            median(
                (0..reps)
                    .map(|_| {
                        let t = Instant::now();
                        e.encode_pixels(&px, size).unwrap();
                        t.elapsed().as_secs_f64() * 1e3
                    })
                    .collect(),
            )
        };
        let g = GpuEncoder::new(ctx.clone(), &w, size, GpuEncoderOptions::default()).unwrap();
        g.encode_pixels(&px).unwrap();
        let gt = median(
            (0..reps.min(5))
                .map(|_| {
                    let t = Instant::now();
                    g.encode_pixels(&px).unwrap();
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect(),
        );
        let mm_ms = {
            let idx: Vec<usize> = (0..g.dispatches().len())
                .filter(|&i| g.dispatches()[i].label == "matmul")
                .collect();
            let sub: Vec<&tinynav::gpu::Dispatch> =
                idx.iter().map(|&i| &g.dispatches()[i]).collect();
            median(
                (0..3)
                    .map(|_| {
                        let mut total = 0.0;
                        for d in &sub {
                            total += time_dispatches(&ctx, std::slice::from_ref(*d), g.pool(), 1)
                                .unwrap()
                                .as_secs_f64()
                                * 1e3;
                        }
                        total
                    })
                    .collect(),
            )
        };
        // PyTorch fp32 and bf16 in one process: "fp32_ms bf16_ms".
        let torch = || -> Option<(f64, f64)> {
            let o = std::process::Command::new("python3")
                .arg(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/tools/bench_torch_encoder.py"
                ))
                .arg(hh.to_string())
                .arg(ww.to_string())
                .arg(reps.to_string())
                .arg("both")
                .output()
                .ok()
                .filter(|o| o.status.success())?;
            let out = String::from_utf8_lossy(&o.stdout);
            let mut v = out.split_whitespace().map(|x| x.parse::<f64>().ok());
            Some((v.next()??, v.next()??))
        };
        let (mut cs, mut cbs, mut t32s, mut t16s, mut r32, mut r16) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for _ in 0..rounds {
            let (c, cb) = (time_cpu(&cpu), time_cpu(&bf));
            cs.push(c);
            cbs.push(cb);
            if let Some((a, b)) = torch() {
                t32s.push(a);
                t16s.push(b);
                r32.push(c / a);
                r16.push(cb / b);
            }
        }
        let med = |v: &[f64]| (!v.is_empty()).then(|| median(v.to_vec()));
        let (c, cb) = (median(cs), median(cbs));
        let (t32, t16) = (med(&t32s), med(&t16s));
        let show = |t: Option<f64>| t.map_or("n/a".to_string(), |t| format!("{t:.1}"));
        let ratio = |r: &[f64]| med(r).map_or("n/a".to_string(), |r| format!("{r:.2}"));
        let each = |r: &[f64]| {
            r.iter()
                .map(|x| format!("{x:.2}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        per_round.push(format!(
            "{ww}x{hh}: bf16/PyTorch-bf16 per round [{}], f32/PyTorch-fp32 [{}]",
            each(&r16),
            each(&r32)
        ));
        println!(
            "| {ww}x{hh} | {:.2} | {c:.1} | {cb:.1} | {gt:.1} | {:.2} | {mm_ms:.1} | {:.2} | {} | {} | {} | {} |",
            fl / 1e9,
            fl / gt / 1e6,
            fl / mm_ms / 1e6,
            show(t32),
            show(t16),
            ratio(&r32),
            ratio(&r16),
        );
        ratio_lines.push(format!(
            "encoder-ratio {ww}x{hh}: tinynav-f32 {c:.1} ms, tinynav-bf16 {cb:.1} ms ({tier}), pytorch-f32 {} ms, pytorch-bf16 {} ms",
            show(t32),
            show(t16)
        ));
    }
    let size = InputSize {
        height: 126,
        width: 224,
    };
    let px: Vec<f32> = (0..3 * 126 * 224)
        .map(|i| ((i * 7919) % 255) as f32 / 128.0 - 1.0)
        .collect();
    // The matmul kernel alone at the size of the notes' baseline (1024×1536×384; a plain 4×4
    // register-tile kernel reaches ~3 GFLOP/s on this lavapipe).
    for f16 in [false, true] {
        let p = tinynav::nn::matmul::MatmulParams::dense(1024, 1536, 384);
        match tinynav::nn::matmul::MatmulGpu::new(&ctx, p, 1, f16) {
            Ok(k) => {
                let [la, lb, lc] = k.lens();
                k.run(
                    &ctx,
                    &vec![0.5; la],
                    &vec![0.25; lb],
                    &[0.0; 1536],
                    &[1.0; 1536],
                    &vec![0.0; lc],
                )
                .unwrap();
                let ms = median(
                    (0..5)
                        .map(|_| {
                            time_dispatches(&ctx, std::slice::from_ref(k.dispatch()), k.pool(), 1)
                                .unwrap()
                                .as_secs_f64()
                                * 1e3
                        })
                        .collect(),
                );
                let fl = 2.0 * 1024.0 * 1536.0 * 384.0;
                let kind = if f16 { "f16 weights" } else { "f32" };
                println!(
                    "\nmatmul 1024x1536x384 ({kind}): {ms:.1} ms, {:.2} GFLOP/s",
                    fl / ms / 1e6
                );
            }
            Err(e) => println!("\nmatmul f16={f16}: {e}"),
        }
    }
    for precision in [Precision::F32, Precision::F16Weights] {
        let opts = GpuEncoderOptions {
            precision,
            ..Default::default()
        };
        match GpuEncoder::new(ctx.clone(), &w, size, opts) {
            Ok(g) => {
                g.encode_pixels(&px).unwrap();
                let ms = median(
                    (0..3)
                        .map(|_| {
                            let t = Instant::now();
                            g.encode_pixels(&px).unwrap();
                            t.elapsed().as_secs_f64() * 1e3
                        })
                        .collect(),
                );
                println!(
                    "\n{precision:?} at 224x126: GPU encoder {ms:.1} ms; {}",
                    g.pool().report()
                );
            }
            Err(e) => println!("\n{precision:?}: {e}"),
        }
    }
    println!();
    for l in per_round {
        println!("{l}");
    }
    for l in ratio_lines {
        println!("{l}");
    }
}
