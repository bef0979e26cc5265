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
