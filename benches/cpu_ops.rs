//! Where a CPU bf16 encoder frame goes, op by op: the ops of twelve ViT-S blocks with their own
//! (so cold, as in a frame) weights, each op timed per frame, beside the whole encoder and the
//! f32 GEMM. `cargo bench --bench cpu_ops` (`TINYNAV_BENCH_REPS` frames, default 40).

use std::sync::Arc;
use std::time::Instant;

use tinynav::encoder::cpu::CpuEncoder;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, InputSize, Precision};
use tinynav::nn::bf16::{
    Bf16Rows, Epilogue, HeadPacks, PackedBf16, Sink, attention_bf16_packed, layernorm_bf16,
    linear_bf16_rows, tier,
};
use tinynav::nn::matmul::linear_cpu;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// One block's packed weights.
struct Block {
    qkv: PackedBf16,
    proj: PackedBf16,
    fc1: PackedBf16,
    fc2: PackedBf16,
}

const OPS: [&str; 7] = [
    "layernorm → bf16",
    "qkv",
    "attention",
    "proj + residual",
    "layernorm → bf16 (2)",
    "fc1 + gelu → bf16",
    "fc2 + residual",
];

fn main() {
    let reps: usize = std::env::var("TINYNAV_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(40);
    let tier = tier();
    println!(
        "tier: {}; CPU threads: {}",
        tier.name(),
        rayon::current_num_threads()
    );
    let (d, hid, nh, depth) = (384usize, 1536usize, 6usize, 12usize);
    let hd = d / nh;
    let mut s = 0x2545_f491u32;
    let mut rnd = |n: usize, half: f32| -> Vec<f32> {
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                ((s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0) * half
            })
            .collect()
    };
    let blocks: Vec<Block> = (0..depth)
        .map(|_| Block {
            qkv: PackedBf16::new(&rnd(d * 3 * d, 0.05), d, 3 * d),
            proj: PackedBf16::new(&rnd(d * d, 0.05), d, d),
            fc1: PackedBf16::new(&rnd(d * hid, 0.05), d, hid),
            fc2: PackedBf16::new(&rnd(hid * d, 0.05), hid, d),
        })
        .collect();
    let (bq, bp, b1, b2) = (rnd(3 * d, 0.1), rnd(d, 0.1), rnd(hid, 0.1), rnd(d, 0.1));
    let (lw, lb, ls) = (rnd(d, 1.0), rnd(d, 0.1), rnd(d, 0.01));
    let w1 = rnd(d * hid, 0.05);
    let w = Arc::new(EncoderWeights::standin(&EncoderConfig::vits(), 1).unwrap());
    let enc = |p| CpuEncoder::with_precision(w.clone(), p).unwrap();
    println!(
        "| tokens | op | ms per frame (12 blocks) | GFLOP/s | share |\n|---:|---|---:|---:|---:|"
    );
    for (t, size) in [(145usize, (126usize, 224usize)), (257, (224, 224))] {
        let gf =
            |m: usize, k: usize, n: usize, ms: f64| 2.0 * (depth * m * k * n) as f64 / ms / 1e6;
        let flops = [
            None,
            Some(gf(t, d, 3 * d, 1.0)),
            Some(4.0 * (depth * t * t * d) as f64 / 1e6),
            Some(gf(t, d, d, 1.0)),
            None,
            Some(gf(t, d, hid, 1.0)),
            Some(gf(t, hid, d, 1.0)),
        ];
        if tier.has_bf16() {
            let x0 = rnd(t * d, 1.0);
            let (mut xa, mut ha) = (Bf16Rows::new(), Bf16Rows::new());
            // As the encoder runs them: the qkv product writes the heads' packs.
            let mut heads = HeadPacks::new();
            heads.reset(t, nh, hd);
            let mut x = x0.clone();
            let scale = 1.0 / (hd as f32).sqrt();
            let mut per_op: Vec<Vec<f64>> = vec![Vec::new(); OPS.len()];
            tinynav::nn::team::with_team(|| {
                for rep in 0..reps + 2 {
                    x.copy_from_slice(&x0);
                    let mut acc = [0f64; OPS.len()];
                    for b in &blocks {
                        let mut lap = |i: usize, f: &mut dyn FnMut()| {
                            let t0 = Instant::now();
                            f();
                            acc[i] += t0.elapsed().as_secs_f64() * 1e3;
                        };
                        lap(0, &mut || layernorm_bf16(&x, &lw, &lb, d, 1e-6, &mut xa));
                        lap(1, &mut || {
                            linear_bf16_rows(&xa, &b.qkv, Some(&bq), Sink::Heads(&mut heads))
                        });
                        lap(2, &mut || attention_bf16_packed(&heads, &mut ha, scale));
                        lap(3, &mut || {
                            linear_bf16_rows(
                                &ha,
                                &b.proj,
                                Some(&bp),
                                Sink::F32(&mut x, Epilogue::Residual(&ls)),
                            )
                        });
                        lap(4, &mut || layernorm_bf16(&x, &lw, &lb, d, 1e-6, &mut xa));
                        lap(5, &mut || {
                            linear_bf16_rows(&xa, &b.fc1, Some(&b1), Sink::GeluBf16(&mut ha))
                        });
                        lap(6, &mut || {
                            linear_bf16_rows(
                                &ha,
                                &b.fc2,
                                Some(&b2),
                                Sink::F32(&mut x, Epilogue::Residual(&ls)),
                            )
                        });
                    }
                    if rep >= 2 {
                        for (v, a) in per_op.iter_mut().zip(acc) {
                            v.push(a);
                        }
                    }
                }
            });
            let ms: Vec<f64> = per_op.into_iter().map(median).collect();
            let total: f64 = ms.iter().sum();
            for ((op, ms), fl) in OPS.iter().zip(&ms).zip(flops) {
                println!(
                    "| {t} | bf16 {op} | {ms:.2} | {} | {:.0} % |",
                    fl.map_or(String::new(), |f| format!("{:.0}", f / ms)),
                    100.0 * ms / total
                );
            }
            println!("| {t} | bf16 12 blocks | {total:.2} | | |");
        }
        let (hh, ww) = size;
        let size = InputSize {
            height: hh,
            width: ww,
        };
        let px: Vec<f32> = (0..3 * hh * ww)
            .map(|i| ((i * 7919) % 255) as f32 / 128.0 - 1.0)
            .collect();
        let precisions: &[Precision] = if tier.has_bf16() {
            &[Precision::Bf16Weights, Precision::F32]
        } else {
            &[Precision::F32]
        };
        for &p in precisions {
            let e = enc(p);
            e.encode_pixels(&px, size).unwrap();
            let ms = median(
                (0..reps / 4 + 3)
                    .map(|_| {
                        let t0 = Instant::now();
                        e.encode_pixels(&px, size).unwrap();
                        t0.elapsed().as_secs_f64() * 1e3
                    })
                    .collect(),
            );
            println!("| {t} | whole encoder, {} | {ms:.2} | | |", e.backend());
        }
        let xf = rnd(t * d, 1.0);
        let mut out = vec![0f32; t * hid];
        let ms = median(
            (0..reps)
                .map(|_| {
                    let t0 = Instant::now();
                    linear_cpu(&xf, &w1, Some(&b1), t, hid, d, &mut out);
                    t0.elapsed().as_secs_f64() * 1e3
                })
                .collect(),
        );
        println!(
            "| {t} | f32 fc1 (linear_cpu, one layer, hot) | {ms:.3} | {:.0} | |",
            gf(t, d, hid, ms) / depth as f64
        );
    }
}
