//! Conv2d and bilinear upsampling: CPU references vs torch (tools/make_nn_fixtures.py) and GPU
//! kernels vs the CPU references on fresh random inputs.

mod common;

use common::*;
use safetensors::SafeTensors;
use tinynav::Error;
use tinynav::nn::conv2d::{
    Conv2dGpu, Conv2dParams, UpsampleGpu, UpsampleParams, conv2d_cpu, conv2d_gemm, upsample_cpu,
};

fn meta(st: &SafeTensors<'_>, name: &str) -> Vec<u32> {
    bytemuck::pod_collect_to_vec::<u8, i32>(st.tensor(name).unwrap().data())
        .into_iter()
        .map(|v| v as u32)
        .collect()
}

#[test]
fn cpu_references_match_torch() {
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/nn_torch.safetensors"
    ))
    .unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    for i in 0..6 {
        let m = meta(&st, &format!("conv.{i}.meta"));
        let p = Conv2dParams::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7] == 1).unwrap();
        let y = conv2d_cpu(
            &p,
            &f32s(&st, &format!("conv.{i}.x")),
            &f32s(&st, &format!("conv.{i}.w")),
            &f32s(&st, &format!("conv.{i}.b")),
        )
        .unwrap();
        let e = rel_err(&y, &f32s(&st, &format!("conv.{i}.y")));
        assert!(e <= 1e-5, "conv {i} {m:?}: rel err {e}");
        let yg = conv2d_gemm(
            &p,
            &f32s(&st, &format!("conv.{i}.x")),
            &f32s(&st, &format!("conv.{i}.w")),
            &f32s(&st, &format!("conv.{i}.b")),
        )
        .unwrap();
        let e = rel_err(&yg, &f32s(&st, &format!("conv.{i}.y")));
        assert!(e <= 1e-5, "conv (gemm) {i} {m:?}: rel err {e}");
    }
    for i in 0..3 {
        let m = meta(&st, &format!("up.{i}.meta"));
        let p = UpsampleParams::from_fields(m[0], m[1], m[2], m[3], m[4]);
        let e = rel_err(
            &upsample_cpu(&p, &f32s(&st, &format!("up.{i}.x"))),
            &f32s(&st, &format!("up.{i}.y")),
        );
        assert!(e <= 1e-6, "upsample {i}: rel err {e}");
    }
    assert!(matches!(
        Conv2dParams::new(3, 4, 8, 8, 5, 1, 1, false),
        Err(Error::InvalidConfig { .. })
    ));
    assert!(matches!(
        Conv2dParams::new(6, 4, 8, 8, 3, 1, 4, false),
        Err(Error::InvalidConfig { .. })
    ));
}

#[test]
fn gpu_kernels_match_cpu() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("conv_gpu");
    for (cin, cout, h, w, k, s, g, act) in [
        (5u32, 32u32, 64u32, 64u32, 3u32, 2u32, 1u32, true),
        (129, 64, 16, 16, 3, 1, 1, true),
        (7, 3, 13, 9, 1, 1, 1, false),
        (12, 12, 11, 7, 3, 2, 12, false),
        (1, 16, 64, 64, 3, 2, 1, true),
    ] {
        let p = Conv2dParams::new(cin, cout, h, w, k, s, g, act).unwrap();
        let x: Vec<f32> = (0..cin * h * w).map(|_| rng.range(-1.0, 1.0)).collect();
        let wt: Vec<f32> = (0..p.weight_len()).map(|_| rng.range(-0.3, 0.3)).collect();
        let b: Vec<f32> = (0..cout).map(|_| rng.range(-0.1, 0.1)).collect();
        let gpu = Conv2dGpu::new(&ctx, p)
            .unwrap()
            .run(&ctx, &x, &wt, &b)
            .unwrap();
        let cpu = conv2d_cpu(&p, &x, &wt, &b).unwrap();
        let e = rel_err(&gpu, &cpu);
        assert!(
            e <= 1e-5,
            "conv {cin}->{cout} {h}x{w} k{k} s{s} g{g}: rel err {e}"
        );
    }
    for (c, h, w, ho, wo) in [(3u32, 16u32, 16u32, 64u32, 64u32), (2, 5, 7, 23, 11)] {
        let p = UpsampleParams::from_fields(c, h, w, ho, wo);
        let x: Vec<f32> = (0..c * h * w).map(|_| rng.range(-1.0, 1.0)).collect();
        let gpu = UpsampleGpu::new(&ctx, p).unwrap().run(&ctx, &x).unwrap();
        assert!(rel_err(&gpu, &upsample_cpu(&p, &x)) <= 1e-6);
    }
}
