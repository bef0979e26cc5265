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

/// The CPU backend's pixel-major convolutions (`ConvHwc`, f32 and — where the CPU has AMX — bf16,
/// and a channel part of a layer) and `depthwise_hwc` against the channel-major reference
/// `conv2d_cpu`, on fresh random inputs of odd sizes.
#[test]
fn pixel_major_convolutions_match_the_reference() {
    use tinynav::nn::conv2d::{ConvHwc, depthwise_hwc, to_chw, to_hwc};
    let mut rng = Rng::fresh("pixel_major_convolutions");
    let tier = tinynav::nn::bf16::tier();
    let mut bf16_cases = 0;
    // (cin, cout, h, w, k, stride, gelu, channel part)
    let cases = [
        (5, 32, 17, 13, 3, 2, true, 0..5),
        (7, 9, 11, 19, 3, 1, false, 0..7),
        (65, 33, 9, 7, 3, 1, true, 0..65),
        (129, 64, 5, 6, 3, 1, false, 64..129),
        (129, 64, 5, 6, 3, 1, false, 0..64),
        (64, 3, 16, 15, 1, 1, false, 0..64),
        (1, 16, 31, 33, 3, 2, true, 0..1),
    ];
    let n_cases = cases.len();
    for (cin_all, cout, h, w, k, stride, gelu, part) in cases {
        let wgt: Vec<f32> = (0..cout * cin_all * k * k)
            .map(|_| rng.range(-0.5, 0.5))
            .collect();
        let bias: Vec<f32> = (0..cout).map(|_| rng.range(-0.3, 0.3)).collect();
        let cin = part.len();
        let x: Vec<f32> = (0..cin * h * w).map(|_| rng.range(-1.0, 1.0)).collect();
        // Reference: the part's channels of the weight, channel-major.
        let mut wpart = Vec::with_capacity(cout * cin * k * k);
        for o in 0..cout {
            for c in part.clone() {
                let at = (o * cin_all + c) * k * k;
                wpart.extend_from_slice(&wgt[at..at + k * k]);
            }
        }
        let p = Conv2dParams::new(
            cin as u32,
            cout as u32,
            h as u32,
            w as u32,
            k as u32,
            stride as u32,
            1,
            gelu,
        )
        .unwrap();
        let want = conv2d_cpu(&p, &x, &wpart, &bias).unwrap();
        let mut conv =
            ConvHwc::new(&wgt, [cout, cin_all, k, k], part.clone(), Some(&bias)).unwrap();
        let xh = to_hwc(&x, cin, h * w);
        let (y, ho, wo) = conv.run(&xh, h, w, stride, gelu).unwrap();
        assert_eq!((ho, wo), (p.ho as usize, p.wo as usize));
        let got = to_chw(&y, cout, ho * wo);
        assert!(got.iter().all(|v| v.is_finite()));
        let e = rel_err(&got, &want);
        assert!(
            e <= 1e-5,
            "ConvHwc f32 {cin_all}->{cout} {h}x{w} k{k} s{stride} part {part:?}: {e}"
        );
        if conv.use_bf16() {
            bf16_cases += 1;
            let (y, _, _) = conv.run(&xh, h, w, stride, gelu).unwrap();
            let e = rel_err(&to_chw(&y, cout, ho * wo), &want);
            assert!(
                e <= 1e-2,
                "ConvHwc bf16 {cin_all}->{cout} part {part:?}: {e}"
            );
        }
        // Wrong input size: a typed error.
        assert!(conv.run(&xh[1..], h, w, stride, gelu).is_err());
    }
    eprintln!(
        "tier {}: {bf16_cases} of {} cases also ran in bf16",
        tier.name(),
        n_cases
    );
    assert!(ConvHwc::new(&[0.0; 10], [2, 5, 3, 3], 0..5, None).is_err());
    assert!(ConvHwc::new(&vec![0.0; 90], [2, 5, 3, 3], 3..6, None).is_err());
    // Depthwise, pixel-major, equals the grouped reference bit for bit.
    for (h, w, c) in [(9, 16, 160), (7, 5, 3), (1, 1, 17)] {
        let x: Vec<f32> = (0..c * h * w).map(|_| rng.range(-1.0, 1.0)).collect();
        let wgt: Vec<f32> = (0..c * 9).map(|_| rng.range(-0.5, 0.5)).collect();
        let bias: Vec<f32> = (0..c).map(|_| rng.range(-0.3, 0.3)).collect();
        let p = Conv2dParams::new(
            c as u32, c as u32, h as u32, w as u32, 3, 1, c as u32, false,
        )
        .unwrap();
        let want = conv2d_cpu(&p, &x, &wgt, &bias).unwrap();
        let got = depthwise_hwc(&to_hwc(&x, c, h * w), (h, w, c), 3, &wgt, &bias).unwrap();
        assert_eq!(to_chw(&got, c, h * w), want, "depthwise {h}x{w}x{c}");
    }
    assert!(depthwise_hwc(&[0.0; 5], (1, 2, 3), 3, &[0.0; 27], &[0.0; 3]).is_err());
}
