//! DDPM schedule and step vs diffusers' DDPMScheduler (fixture from tools/make_ddpm_fixtures.py),
//! the GPU sampler (Philox noise) vs the CPU one, and the GPU sampler with diffusers' own noise
//! injected vs diffusers.

mod common;

use common::*;
use safetensors::SafeTensors;
use tinynav::Error;
use tinynav::diffusion::ddpm::{self, DdpmConfig, DdpmGpu, DdpmSchedule, NoiseSource};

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
        let g0 = k.run(&ctx, &[]).unwrap();
        let c0 = ddpm::initial_noise(seed, streams, dim);
        for (a, b) in g0.iter().zip(&c0) {
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "init {a} vs {b}");
        }
        // Fewer steps need only their own x0 predictions.
        let g2 = k.run(&ctx, &x0[..2]).unwrap();
        let mut c2 = c0.clone();
        for (i, st) in s.steps.iter().take(2).enumerate() {
            ddpm::step_cpu(st, cfg.clip, &x0[i], &mut c2, dim, seed);
        }
        for (a, b) in g2.iter().zip(&c2) {
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                "2 steps {a} vs {b}"
            );
        }
        let g = k.run(&ctx, &x0).unwrap();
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
    let g = k.run(&ctx, &x0).unwrap();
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

/// The GPU sampler with diffusers' noise injected gives diffusers' samples, step by step and
/// chained; too many steps, a missing ε, a non-finite ε and the wrong `run` are typed errors.
#[test]
fn gpu_sampler_with_injected_noise_matches_diffusers() {
    let _g = gpu_lock();
    let ctx = ctx();
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ddpm_diffusers.safetensors"
    ))
    .unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let s = DdpmSchedule::new(DdpmConfig::default()).unwrap();
    let x_init = f32s(&st, "x_init");
    let n = x_init.len() as u32;
    let k = DdpmGpu::with_noise(&ctx, &s, 1, n, NoiseSource::Injected).unwrap();
    let model: Vec<Vec<f32>> = (0..s.steps.len())
        .map(|i| f32s(&st, &format!("model.{i}")))
        .collect();
    let noise: Vec<Vec<f32>> = (0..s.steps.len())
        .map(|i| f32s(&st, &format!("noise.{i}")))
        .collect();
    // One step from diffusers' previous sample at a time (no drift), then the whole chain.
    let mut x = x_init.clone();
    for i in 0..s.steps.len() {
        let one = DdpmGpu::with_noise(
            &ctx,
            &DdpmSchedule {
                steps: s.steps[i..].to_vec(),
                ..s.clone()
            },
            1,
            n,
            NoiseSource::Injected,
        )
        .unwrap();
        let got = one
            .run_with_noise(&ctx, &x, &model[i..=i], &noise[i..=i])
            .unwrap();
        let want = f32s(&st, &format!("prev.{i}"));
        for (a, b) in got.iter().zip(&want) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "step {i}: {a} vs {b}"
            );
        }
        x = want;
    }
    let chained = k.run_with_noise(&ctx, &x_init, &model, &noise).unwrap();
    let want = f32s(&st, &format!("prev.{}", s.steps.len() - 1));
    for (a, b) in chained.iter().zip(&want) {
        assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "chain: {a} vs {b}");
    }
    let mut too_many = model.clone();
    too_many.push(model[0].clone());
    assert!(matches!(
        k.run_with_noise(&ctx, &x_init, &too_many, &noise),
        Err(Error::Shape { .. })
    ));
    assert!(matches!(
        k.run_with_noise(&ctx, &x_init, &model, &noise[..3]),
        Err(Error::Shape { .. })
    ));
    let mut bad = noise.clone();
    bad[2][1] = f32::NAN;
    assert!(matches!(
        k.run_with_noise(&ctx, &x_init, &model, &bad),
        Err(Error::InvalidConfig { .. })
    ));
    assert!(matches!(
        k.run(&ctx, &model),
        Err(Error::InvalidConfig { .. })
    ));
    let philox = DdpmGpu::new(&ctx, &s, 1, n, 7).unwrap();
    assert!(matches!(
        philox.run_with_noise(&ctx, &x_init, &model, &noise),
        Err(Error::InvalidConfig { .. })
    ));
}
