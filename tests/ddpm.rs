//! DDPM schedule and step vs diffusers' DDPMScheduler (fixture from tools/make_ddpm_fixtures.py),
//! and the GPU sampler (Philox noise) vs the CPU one.

mod common;

use common::*;
use safetensors::SafeTensors;
use tinynav::Error;
use tinynav::diffusion::ddpm::{self, DdpmConfig, DdpmGpu, DdpmSchedule};

#[test]
fn schedule_and_steps_match_diffusers() {
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ddpm_diffusers.safetensors"
    ))
    .unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let s = DdpmSchedule::new(DdpmConfig::default()).unwrap();
    for (a, b) in s.betas.iter().zip(f32s(&st, "betas")) {
        assert!((a - b).abs() <= 1e-7 * b.abs().max(1e-3), "beta {a} vs {b}");
    }
    for (a, b) in s.alphas_cumprod.iter().zip(f32s(&st, "alphas_cumprod")) {
        assert!((a - b).abs() <= 2e-7, "alpha_bar {a} vs {b}");
    }
    let ts: Vec<i32> = bytemuck::pod_collect_to_vec(st.tensor("timesteps").unwrap().data());
    assert_eq!(s.steps.iter().map(|c| c.t as i32).collect::<Vec<_>>(), ts);
    let mut x = f32s(&st, "x_init");
    for (i, c) in s.steps.iter().enumerate() {
        let model = f32s(&st, &format!("model.{i}"));
        let noise = f32s(&st, &format!("noise.{i}"));
        ddpm::step_with_noise(c, 1.0, &model, &mut x, |j| noise[j]);
        let want = f32s(&st, &format!("prev.{i}"));
        for (a, b) in x.iter().zip(&want) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "step {i}: {a} vs {b}"
            );
        }
        x = want; // continue from diffusers' exact sample
    }
    // 1000 training steps: β identical and ᾱ within 1 ulp (an f32 running product drifts 19).
    let big = DdpmSchedule::new(DdpmConfig {
        train_steps: 1000,
        inference_steps: 10,
        clip: 1.0,
    })
    .unwrap();
    assert_eq!(big.betas, f32s(&st, "betas_1000"));
    let want = f32s(&st, "alphas_cumprod_1000");
    assert_eq!(big.alphas_cumprod.len(), 1000);
    for (i, (a, b)) in big.alphas_cumprod.iter().zip(&want).enumerate() {
        let ulps = (a.to_bits() as i64 - b.to_bits() as i64).abs();
        assert!(ulps <= 1, "alpha_bar[{i}] {a} vs {b}: {ulps} ulp");
    }
    assert!(matches!(
        DdpmSchedule::new(DdpmConfig {
            inference_steps: 11,
            ..Default::default()
        }),
        Err(Error::InvalidConfig { .. })
    ));
}

#[test]
fn gpu_sampler_matches_cpu() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("ddpm_gpu");
    for (cfg, streams, dim) in [
        (DdpmConfig::default(), 16u32, 12u32),
        (
            DdpmConfig {
                train_steps: 20,
                inference_steps: 5,
                clip: 1.0,
            },
            7,
            5,
        ),
    ] {
        let s = DdpmSchedule::new(cfg).unwrap();
        let seed = rng.next_u64();
        let n = (streams * dim) as usize;
        let x0: Vec<Vec<f32>> = s
            .steps
            .iter()
            .map(|_| (0..n).map(|_| rng.range(-1.5, 1.5)).collect())
            .collect();
        let k = DdpmGpu::new(&ctx, &s, streams, dim, seed).unwrap();
        // Initial noise alone: the same Philox stream.
        let g0 = k.run(&ctx, &x0, Some(0)).unwrap();
        let c0 = ddpm::initial_noise(seed, streams, dim);
        for (a, b) in g0.iter().zip(&c0) {
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "init {a} vs {b}");
        }
        let g = k.run(&ctx, &x0, None).unwrap();
        let mut c = c0;
        for (i, st) in s.steps.iter().enumerate() {
            ddpm::step_cpu(st, cfg.clip, &x0[i], &mut c, dim, seed);
        }
        for (a, b) in g.iter().zip(&c) {
            assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "final {a} vs {b}");
        }
        assert!(
            c.iter().all(|v| v.abs() <= cfg.clip + 1e-5),
            "last step is the clipped x0 prediction"
        );
    }
}

/// A sampler past 65 535 workgroups of 64 (4.2 M values, folded into y), with non-finite model
/// outputs: they poison their value (NaN) on both backends, everything else matches.
#[test]
fn gpu_sampler_past_the_workgroup_limit_and_with_non_finite_x0() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("ddpm_gpu_big");
    let cfg = DdpmConfig {
        train_steps: 10,
        inference_steps: 2,
        clip: 1.0,
    };
    let (streams, dim) = (350_001u32, 12u32);
    let n = (streams * dim) as usize;
    assert!(n > 65_535 * 64);
    let s = DdpmSchedule::new(cfg).unwrap();
    let seed = rng.next_u64();
    let mut x0: Vec<Vec<f32>> = s
        .steps
        .iter()
        .map(|_| (0..n).map(|_| rng.range(-1.5, 1.5)).collect())
        .collect();
    for (k, v) in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY]
        .into_iter()
        .enumerate()
    {
        x0[0][7 + 1000 * k] = v;
        x0[1][n - 1 - k] = v;
    }
    let k = DdpmGpu::new(&ctx, &s, streams, dim, seed).unwrap();
    let g = k.run(&ctx, &x0, None).unwrap();
    let mut c = ddpm::initial_noise(seed, streams, dim);
    for (i, st) in s.steps.iter().enumerate() {
        ddpm::step_cpu(st, cfg.clip, &x0[i], &mut c, dim, seed);
    }
    assert_eq!(c.iter().filter(|v| v.is_nan()).count(), 6);
    for (i, (a, b)) in g.iter().zip(&c).enumerate() {
        if b.is_nan() {
            assert!(a.is_nan(), "value {i}: GPU {a}, CPU NaN");
        } else {
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                "value {i}: {a} vs {b}"
            );
        }
    }
    assert!(matches!(
        DdpmGpu::new(&ctx, &s, u32::MAX, 12, 0),
        Err(Error::InvalidConfig { .. })
    ));
}
