//! GPU encoder vs transformers' fixture and vs the CPU encoder, on lavapipe in CI.

mod common;

use std::sync::Arc;

use common::*;
use safetensors::SafeTensors;
use tinynav::Error;
use tinynav::encoder::cpu::CpuEncoder;
use tinynav::encoder::gpu::{GpuEncoder, GpuEncoderOptions};
use tinynav::encoder::weights::{EncoderWeights, Layout};
use tinynav::encoder::{EncoderConfig, InputSize, Precision};

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");

#[test]
fn gpu_encoder_matches_transformers_fixture() {
    let _g = gpu_lock();
    let ctx = ctx();
    let cfg = small_encoder_config();
    let w = EncoderWeights::load(format!("{FIX}encoder_small_weights.safetensors"), &cfg).unwrap();
    let bytes = std::fs::read(format!("{FIX}encoder_small.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let img = st.tensor("image").unwrap();
    let (ih, iw) = (img.shape()[0], img.shape()[1]);
    for (h, wd) in [(56usize, 84usize), (98, 70)] {
        let size = InputSize {
            height: h,
            width: wd,
        };
        let enc = GpuEncoder::new(
            ctx.clone(),
            &w,
            size,
            GpuEncoderOptions {
                src: Some((iw, ih)),
                ..Default::default()
            },
        )
        .unwrap();
        let want = f32s(&st, &format!("tokens.{h}x{wd}.original"));
        let (out, _) = enc
            .encode_pixels(&f32s(&st, &format!("pixels.{h}x{wd}")))
            .unwrap();
        let e = rel_err(&out.tokens, &want);
        eprintln!("{h}x{wd} GPU vs transformers: rel err {e:.2e}");
        assert!(e <= 1e-4, "{h}x{wd}: rel err {e}");
        let taps = f32s(&st, &format!("taps.{h}x{wd}.original"));
        let n = want.len();
        for (i, t) in out.taps.iter().enumerate() {
            assert!(rel_err(t, &taps[i * n..(i + 1) * n]) <= 1e-4, "tap {i}");
        }
        // From u8 RGB, preprocessing on the GPU.
        let (out, _) = enc.encode_rgb(img.data()).unwrap();
        let e = rel_err(&out.tokens, &want);
        assert!(e <= 1e-4, "{h}x{wd} from RGB: rel err {e}");
        assert!(matches!(
            enc.encode_rgb(&img.data()[3..]),
            Err(Error::Shape { .. })
        ));
        assert!(matches!(
            enc.encode_pixels(&[0.0; 3]),
            Err(Error::Shape { .. })
        ));
    }
}

#[test]
fn full_vits_gpu_matches_cpu_in_both_layouts() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("vits_gpu");
    let cfg = EncoderConfig::vits();
    let w = EncoderWeights::standin(&cfg, rng.next_u64()).unwrap();
    // Both published layouts load to identical weights, hence identical tokens.
    let hf = EncoderWeights::from_bytes(
        &w.to_safetensors(Layout::HfBackbone, safetensors::Dtype::F32)
            .unwrap(),
        &cfg,
    )
    .unwrap();
    let orig = EncoderWeights::from_bytes(
        &w.to_safetensors(Layout::Original, safetensors::Dtype::F32)
            .unwrap(),
        &cfg,
    )
    .unwrap();
    assert!(hf == orig && hf == w);
    let cpu = CpuEncoder::new(Arc::new(hf)).unwrap();
    for (size, src) in [
        (
            InputSize {
                height: 126,
                width: 224,
            },
            (640usize, 360usize),
        ),
        (
            InputSize {
                height: 70,
                width: 98,
            },
            (101, 77),
        ),
    ] {
        let rgb: Vec<u8> = (0..src.0 * src.1 * 3)
            .map(|_| rng.below(256) as u8)
            .collect();
        let enc = GpuEncoder::new(
            ctx.clone(),
            &orig,
            size,
            GpuEncoderOptions {
                src: Some(src),
                ..Default::default()
            },
        )
        .unwrap();
        let (g, _) = enc.encode_rgb(&rgb).unwrap();
        let c = cpu.encode_rgb(&rgb, src.0, src.1, size).unwrap();
        let e = rel_err(&g.tokens, &c.tokens);
        eprintln!(
            "ViT-S {}x{}: GPU vs CPU rel err {e:.2e}; {}",
            size.width,
            size.height,
            enc.pool().report()
        );
        assert!(e <= 1e-4, "ViT-S {size:?}: rel err {e}");
        for (a, b) in g.taps.iter().zip(&c.taps) {
            assert!(rel_err(a, b) <= 1e-4);
        }
    }
}

#[test]
fn f16_weights_match_the_fixture_within_1e_2() {
    let _g = gpu_lock();
    let ctx = ctx();
    assert!(
        ctx.has_f16() || !ctx.is_software(),
        "lavapipe has SHADER_F16: the f16 path must be tested there"
    );
    let cfg = small_encoder_config();
    let w = EncoderWeights::load(format!("{FIX}encoder_small_weights.safetensors"), &cfg).unwrap();
    let bytes = std::fs::read(format!("{FIX}encoder_small.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let size = InputSize {
        height: 56,
        width: 84,
    };
    let opts = GpuEncoderOptions {
        precision: Precision::F16Weights,
        ..Default::default()
    };
    if !ctx.has_f16() {
        assert!(matches!(
            GpuEncoder::new(ctx.clone(), &w, size, opts),
            Err(Error::InvalidConfig { .. })
        ));
        return;
    }
    let f16 = GpuEncoder::new(ctx.clone(), &w, size, opts).unwrap();
    let f32e = GpuEncoder::new(ctx.clone(), &w, size, GpuEncoderOptions::default()).unwrap();
    assert!(f16.pool().report().persistent_bytes < f32e.pool().report().persistent_bytes);
    let (out, _) = f16.encode_pixels(&f32s(&st, "pixels.56x84")).unwrap();
    let e = rel_err(&out.tokens, &f32s(&st, "tokens.56x84.original"));
    eprintln!("f16 weights vs transformers f32: rel err {e:.2e}");
    assert!(e <= 1e-2, "f16: rel err {e}");
    assert!(e > 1e-7, "f16 path must actually round the weights");
}

/// Inconsistent or non-finite weights (the fields are public) and oversized inputs: the same
/// typed refusal from both encoder backends, never a panic in a GEMM or NaN tokens.
#[test]
fn both_backends_refuse_bad_weights_and_oversized_inputs() {
    let _g = gpu_lock();
    let ctx = ctx();
    let cfg = small_encoder_config();
    let good = EncoderWeights::standin(&cfg, 3).unwrap();
    let size = InputSize {
        height: 28,
        width: 42,
    };
    type Mutate = fn(&mut EncoderWeights);
    let cases: [(&str, Mutate); 6] = [
        ("short qkv", |w| {
            w.blocks[0].qkv_w.pop();
        }),
        ("long fc2", |w| w.blocks[1].fc2_w.push(0.0)),
        ("a block missing", |w| {
            w.blocks.pop();
        }),
        ("short position table", |w| w.pos.truncate(10)),
        ("NaN LayerScale", |w| w.blocks[0].ls1[3] = f32::NAN),
        ("∞ patch bias", |w| w.patch_b[0] = f32::INFINITY),
    ];
    for (what, mutate) in cases {
        let mut w = good.clone();
        mutate(&mut w);
        let cpu = CpuEncoder::new(Arc::new(w.clone()));
        let gpu = GpuEncoder::new(ctx.clone(), &w, size, GpuEncoderOptions::default());
        let kind = |e: &Error| std::mem::discriminant(e);
        match (cpu, gpu) {
            (Err(c), Err(g)) => {
                eprintln!("{what}: {c}");
                assert_eq!(kind(&c), kind(&g), "{what}: CPU {c} vs GPU {g}");
                assert!(
                    matches!(c, Error::TensorShape { .. } | Error::Weights { .. }),
                    "{what}: {c}"
                );
            }
            (c, g) => panic!(
                "{what}: accepted (CPU ok: {}, GPU ok: {})",
                c.is_ok(),
                g.is_ok()
            ),
        }
    }
    // Past the token cap (here 16 385+ tokens): refused by both before any allocation.
    let big = InputSize {
        height: 14 * 129,
        width: 14 * 128,
    };
    let cpu = CpuEncoder::new(Arc::new(good.clone())).unwrap();
    let c = cpu
        .encode_pixels(&[0.0; 3], big)
        .expect_err("CPU accepted an input past the token cap");
    let g = GpuEncoder::new(ctx.clone(), &good, big, GpuEncoderOptions::default())
        .err()
        .expect("GPU accepted an input past the token cap");
    for e in [&c, &g] {
        assert!(
            matches!(
                e,
                Error::InvalidInput {
                    what: "encoder input size",
                    ..
                }
            ),
            "{e}"
        );
    }
    assert!(format!("{c}").contains("16384"), "{c}");
}
