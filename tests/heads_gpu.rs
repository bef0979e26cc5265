//! GPU heads vs the CPU twins (which match PyTorch), on lavapipe in CI.

mod common;

use common::*;
use safetensors::SafeTensors;
use tinynav::heads::gpu::NavPredictorGpu;

#[test]
fn navpred_gpu_matches_cpu_and_pytorch() {
    let _g = gpu_lock();
    let ctx = ctx();
    let (h, bytes) = fixture_heads();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let k = NavPredictorGpu::new(&ctx, &h).unwrap();
    let bev = f32s(&st, "bev");
    let gpu = k.run(&ctx, &bev).unwrap();
    let cpu = h.navpred(&bev).unwrap();
    for (s, ((gl, gh), (cl, ch))) in gpu.iter().zip(&cpu).enumerate() {
        let (e1, e2) = (rel_err(gl, cl), rel_err(gh, ch));
        eprintln!("navpred step {s}: GPU vs CPU logits {e1:.2e} heading {e2:.2e}");
        assert!(e1 <= 1e-4 && e2 <= 1e-4, "step {s}: {e1} {e2}");
        assert!(rel_err(gl, &f32s(&st, &format!("navpred.{s}.logits"))) <= 1e-4);
    }
    // A second frame with other input: the recurrent state is reset, not carried over.
    let mut rng = Rng::fresh("navpred_gpu");
    let bev2: Vec<f32> = (0..bev.len())
        .map(|_| (rng.f32() < 0.3) as u32 as f32)
        .collect();
    let g2 = k.run(&ctx, &bev2).unwrap();
    let c2 = h.navpred(&bev2).unwrap();
    assert!(rel_err(&g2[3].0, &c2[3].0) <= 1e-4);
}

#[test]
fn generator_and_sampler_gpu_match_cpu() {
    use tinynav::diffusion::ddpm::{self, DdpmConfig, DdpmSchedule};
    use tinynav::heads::gpu::GeneratorGpu;
    let _g = gpu_lock();
    let ctx = ctx();
    let (h, bytes) = fixture_heads();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let post = f32s(&st, "posterior");
    let mut rng = Rng::fresh("generator_gpu");
    let seed = rng.next_u64();
    let schedule = DdpmSchedule::new(DdpmConfig::default()).unwrap();
    for (cands, goal, vel) in [
        (16u32, [3.5f32, -1.25f32], [0.3f32, 0.1f32]),
        (5, [1.0, 2.0], [0.0, -0.4]),
    ] {
        let k = GeneratorGpu::new(&ctx, &h, &schedule, cands, seed).unwrap();
        let gpu = k.sample(&ctx, &post, goal, vel).unwrap();
        let code = h.encode_posterior(&post).unwrap();
        let mut x = ddpm::initial_noise(seed, cands, 12);
        for s in &schedule.steps {
            let x0 = h.generator(&x, s.t, &code, goal, vel).unwrap();
            ddpm::step_cpu(s, 1.0, &x0, &mut x, 12, seed);
        }
        let e = rel_err(&gpu, &x);
        eprintln!("{cands} candidates: GPU vs CPU sampled residuals rel err {e:.2e}");
        assert!(e <= 1e-4, "{e}");
    }
}

#[test]
fn egress_gpu_matches_cpu() {
    use tinynav::heads::gpu::EgressGpu;
    let _g = gpu_lock();
    let ctx = ctx();
    let (h, bytes) = fixture_heads();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (t, g, p) = (
        f32s(&st, "tokens"),
        f32s(&st, "goal_feat"),
        f32s(&st, "patch_feat"),
    );
    let k = EgressGpu::new(&ctx, &h, 9, 16).unwrap();
    let gpu = k.run(&ctx, &t, &g, &p).unwrap();
    let e = rel_err(&gpu, &f32s(&st, "egress.logits"));
    eprintln!("egress GPU vs PyTorch rel err {e:.2e}");
    assert!(e <= 1e-4);
    let mut rng = Rng::fresh("egress_gpu");
    let (gh, gw) = (5usize, 7usize);
    let t2: Vec<f32> = (0..gh * gw * 384).map(|_| rng.range(-2.0, 2.0)).collect();
    let p2: Vec<f32> = (0..gh * gw * 4).map(|_| rng.range(-1.0, 1.0)).collect();
    let k2 = EgressGpu::new(&ctx, &h, gh, gw).unwrap();
    let a = k2.run(&ctx, &t2, &g, &p2).unwrap();
    let b = h.egress(&t2, &g, &p2, gh, gw).unwrap();
    assert!(rel_err(&a, &b) <= 1e-4);
}
