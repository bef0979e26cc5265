//! CPU encoder vs transformers' Dinov2Model (fixture from tools/make_encoder_fixtures.py), weight
//! layouts and dtypes, preprocessing vs torch, and bad-input errors.

mod common;

use std::sync::Arc;

use common::*;

use safetensors::{Dtype, SafeTensors};
use tinynav::Error;
use tinynav::encoder::cpu::CpuEncoder;
use tinynav::encoder::preprocess::preprocess_cpu;
use tinynav::encoder::weights::{EncoderWeights, Layout};
use tinynav::encoder::{EncoderConfig, InputSize, PosEmbedRecipe};

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");

#[test]
fn preprocessing_matches_torch_antialiased_bilinear() {
    let bytes = std::fs::read(format!("{FIX}encoder_small.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let img = st.tensor("image").unwrap();
    let (h, w) = (img.shape()[0], img.shape()[1]);
    for (dh, dw) in [(56, 84), (98, 70)] {
        let got = preprocess_cpu(img.data(), w, h, dw, dh).unwrap();
        let want = f32s(&st, &format!("pixels.{dh}x{dw}"));
        let e = rel_err(&got, &want);
        assert!(e <= 1e-5, "{dh}x{dw}: rel err {e}");
    }
    assert!(matches!(
        preprocess_cpu(&[0u8; 10], 4, 4, 14, 14),
        Err(Error::Shape { .. })
    ));
}

#[test]
fn cpu_encoder_matches_transformers() {
    let cfg = small_encoder_config();
    let w = Arc::new(
        EncoderWeights::load(format!("{FIX}encoder_small_weights.safetensors"), &cfg).unwrap(),
    );
    let bytes = std::fs::read(format!("{FIX}encoder_small.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    for (h, wd) in [(56usize, 84usize), (98, 70)] {
        let size = InputSize {
            height: h,
            width: wd,
        };
        let px = f32s(&st, &format!("pixels.{h}x{wd}"));
        for (recipe, tag) in [
            (PosEmbedRecipe::Dinov2Offset, "original"),
            (PosEmbedRecipe::ExactSize, "hf"),
        ] {
            let mut c = cfg.clone();
            c.pos_recipe = recipe;
            let enc = CpuEncoder::new(Arc::new(EncoderWeights {
                config: c,
                ..(*w).clone()
            }))
            .unwrap();
            let out = enc.encode_pixels(&px, size).unwrap();
            assert_eq!(out.grid, (h / 14, wd / 14));
            let e = rel_err(&out.tokens, &f32s(&st, &format!("tokens.{h}x{wd}.{tag}")));
            assert!(e <= 1e-4, "{h}x{wd} {tag}: rel err {e}");
            if tag == "original" {
                let taps = f32s(&st, &format!("taps.{h}x{wd}.original"));
                let n = out.tokens.len();
                for (i, t) in out.taps.iter().enumerate() {
                    let e = rel_err(t, &taps[i * n..(i + 1) * n]);
                    assert!(e <= 1e-4, "tap {i}: rel err {e}");
                }
            }
        }
        // The full path from u8 RGB gives the same tokens as from torch's pixels.
        let img = st.tensor("image").unwrap();
        let enc = CpuEncoder::new(w.clone()).unwrap();
        let a = enc
            .encode_rgb(img.data(), img.shape()[1], img.shape()[0], size)
            .unwrap();
        let e = rel_err(&a.tokens, &f32s(&st, &format!("tokens.{h}x{wd}.original")));
        assert!(e <= 1e-4, "from RGB: rel err {e}");
    }
}

#[test]
fn all_layouts_and_dtypes_load_to_the_same_weights() {
    let cfg = small_encoder_config();
    let w = EncoderWeights::standin(&cfg, 3).unwrap();
    for layout in [Layout::HfBackbone, Layout::HfBare, Layout::Original] {
        let bytes = w.to_safetensors(layout, Dtype::F32).unwrap();
        let (back, found) = EncoderWeights::from_bytes_with_layout(&bytes, &cfg).unwrap();
        assert_eq!(found, layout);
        assert_eq!(back, w, "{layout:?} round trip");
        for dt in [Dtype::F16, Dtype::BF16] {
            let b = w.to_safetensors(layout, dt).unwrap();
            let h = EncoderWeights::from_bytes(&b, &cfg).unwrap();
            let tol = if dt == Dtype::F16 { 1e-3 } else { 8e-3 };
            for (x, y) in h.blocks[0].qkv_w.iter().zip(&w.blocks[0].qkv_w) {
                assert!(
                    (x - y).abs() <= tol * y.abs().max(1e-2),
                    "{dt:?}: {x} vs {y}"
                );
            }
        }
    }
}

#[test]
fn bad_weights_are_named_errors() {
    let cfg = small_encoder_config();
    let w = EncoderWeights::standin(&cfg, 4).unwrap();
    let bytes = w.to_safetensors(Layout::HfBackbone, Dtype::F32).unwrap();
    // Truncated file.
    assert!(matches!(
        EncoderWeights::from_bytes(&bytes[..bytes.len() / 2], &cfg),
        Err(Error::Weights { .. })
    ));
    assert!(matches!(
        EncoderWeights::from_bytes(b"not a safetensors file", &cfg),
        Err(Error::Weights { .. })
    ));
    // Missing tensor: drop one from the map and re-serialise.
    let mut t = w.to_tensors(Layout::HfBackbone);
    t.remove("backbone.encoder.layer.1.mlp.fc2.bias");
    let b = serialize(&t, Dtype::F32);
    match EncoderWeights::from_bytes(&b, &cfg) {
        Err(Error::MissingTensor { name }) => {
            assert!(name.contains("layer.1.mlp.fc2.bias"), "{name}")
        }
        other => panic!("expected MissingTensor, got {other:?}"),
    }
    // Mis-shaped tensor.
    let mut t = w.to_tensors(Layout::Original);
    t.get_mut("pretrained.blocks.0.attn.qkv.weight").unwrap().0 = vec![3 * 64, 32, 2];
    match EncoderWeights::from_bytes(&serialize(&t, Dtype::F32), &cfg) {
        Err(Error::TensorShape { name, .. }) => {
            assert_eq!(name, "pretrained.blocks.0.attn.qkv.weight")
        }
        other => panic!("expected TensorShape, got {other:?}"),
    }
    // Wrong dtype.
    let t = w.to_tensors(Layout::HfBare);
    match EncoderWeights::from_bytes(&serialize(&t, Dtype::F64), &cfg) {
        Err(Error::TensorDtype { .. }) => {}
        other => panic!("expected TensorDtype, got {other:?}"),
    }
    // Config that does not match the file (ViT-S config on the small weights).
    assert!(matches!(
        EncoderWeights::from_bytes(&bytes, &EncoderConfig::vits()),
        Err(Error::TensorShape { .. })
    ));
    // Missing file.
    assert!(matches!(
        EncoderWeights::load("/nonexistent/w.safetensors", &cfg),
        Err(Error::Io { .. })
    ));
}

#[test]
fn bad_encoder_inputs_are_typed_errors() {
    let cfg = small_encoder_config();
    let enc = CpuEncoder::new(Arc::new(EncoderWeights::standin(&cfg, 5).unwrap())).unwrap();
    let size = InputSize {
        height: 28,
        width: 42,
    };
    assert!(matches!(
        enc.encode_pixels(&[0.0; 7], size),
        Err(Error::Shape { .. })
    ));
    let bad = InputSize {
        height: 30,
        width: 42,
    };
    assert!(matches!(
        enc.encode_pixels(&vec![0.0; 3 * 30 * 42], bad),
        Err(Error::InvalidInput { .. })
    ));
    assert!(matches!(
        enc.encode_rgb(&[0; 5], 2, 2, size),
        Err(Error::Shape { .. })
    ));
    assert_eq!(
        InputSize::for_image(640, 360, 224, 14).unwrap(),
        InputSize {
            height: 126,
            width: 224
        }
    );
    assert_eq!(
        InputSize::for_image(1280, 720, 448, 14).unwrap(),
        InputSize {
            height: 252,
            width: 448
        }
    );
    assert!(InputSize::for_image(0, 360, 224, 14).is_err());
}

fn serialize(t: &std::collections::BTreeMap<String, (Vec<usize>, Vec<f32>)>, dt: Dtype) -> Vec<u8> {
    let bufs: Vec<(String, Vec<usize>, Vec<u8>)> = t
        .iter()
        .map(|(k, (s, v))| {
            let b = match dt {
                Dtype::F64 => v.iter().flat_map(|x| (*x as f64).to_le_bytes()).collect(),
                _ => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            };
            (k.clone(), s.clone(), b)
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bufs
        .iter()
        .map(|(k, s, b)| {
            let n: usize = s.iter().product();
            let width = if dt == Dtype::F64 { 8 } else { 4 };
            // A deliberately mis-shaped entry keeps its data; pad/trim so the view is valid.
            let b = &b[..(n * width).min(b.len())];
            (
                k.clone(),
                safetensors::tensor::TensorView::new(dt, s.clone(), b).unwrap(),
            )
        })
        .collect();
    safetensors::tensor::serialize(views, None).unwrap()
}

/// Non-finite values in a checkpoint are refused by the loader, naming the tensor.
#[test]
fn non_finite_checkpoint_values_are_refused() {
    let cfg = small_encoder_config();
    let mut w = EncoderWeights::standin(&cfg, 2).unwrap();
    w.blocks[1].fc1_b[5] = f32::NAN;
    // Written through the same serialiser the stand-in command uses; validate is bypassed.
    let t = w.to_tensors(Layout::HfBackbone);
    let bytes = serialize(&t, Dtype::F32);
    match EncoderWeights::from_bytes(&bytes, &cfg) {
        Err(Error::Weights { what, reason }) => {
            assert_eq!(what, "blocks.1.fc1_b");
            assert!(reason.contains("finite"), "{reason}");
        }
        other => panic!("expected a weights error, got {:?}", other.err()),
    }
    // A directory where a file is expected says so (mmap would say "No such device").
    let dir = std::env::temp_dir();
    match EncoderWeights::load(&dir, &cfg) {
        Err(Error::Weights { reason, .. }) => assert!(reason.contains("not a regular file")),
        other => panic!("expected a weights error, got {:?}", other.err()),
    }
}

/// The bf16 CPU encoder (AMX tiles or AVX-512 BF16 where the CPU has them; `TINYNAV_CPU_TIER`
/// picks the lower tier) vs transformers' f32 tokens on the fixture and vs the f32 CPU encoder on
/// full-size ViT-S stand-in weights: ≤ 1e-2 relative. Says which tier ran; without a bf16 unit it
/// checks the f32 fallback is exact.
#[test]
fn bf16_encoder_matches_f32_within_1e_2() {
    use tinynav::encoder::Precision;
    use tinynav::nn::bf16::CpuTier;
    let cfg = small_encoder_config();
    let w = Arc::new(
        EncoderWeights::load(format!("{FIX}encoder_small_weights.safetensors"), &cfg).unwrap(),
    );
    let bytes = std::fs::read(format!("{FIX}encoder_small.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let enc = CpuEncoder::with_precision(w.clone(), Precision::Bf16Weights).unwrap();
    eprintln!("bf16 encoder runs on: {}", enc.backend());
    let size = InputSize {
        height: 56,
        width: 84,
    };
    let out = enc.encode_pixels(&f32s(&st, "pixels.56x84"), size).unwrap();
    let e = rel_err(&out.tokens, &f32s(&st, "tokens.56x84.original"));
    eprintln!("fixture 56x84: bf16 vs transformers f32 rel err {e:.2e}");
    assert!(e <= 1e-2, "rel err {e}");
    let vits = EncoderConfig::vits();
    let full = Arc::new(EncoderWeights::standin(&vits, 0).unwrap());
    let f32e = CpuEncoder::new(full.clone()).unwrap();
    let bf = CpuEncoder::with_precision(full, Precision::Bf16Weights).unwrap();
    let mut rng = Rng::fresh("bf16_encoder");
    let rgb: Vec<u8> = (0..640 * 360 * 3).map(|_| rng.below(256) as u8).collect();
    let size = InputSize::for_image(640, 360, 224, 14).unwrap();
    let a = f32e.encode_rgb(&rgb, 640, 360, size).unwrap();
    let b = bf.encode_rgb(&rgb, 640, 360, size).unwrap();
    let e = rel_err(&b.tokens, &a.tokens);
    eprintln!("ViT-S 224x126: {} vs cpu f32 rel err {e:.2e}", bf.backend());
    match bf.tier() {
        CpuTier::AmxBf16 | CpuTier::Avx512Bf16 => {
            assert!(e <= 1e-2, "rel err {e}");
            assert!(e > 1e-6, "the bf16 path must round");
        }
        CpuTier::F32 => assert_eq!(e, 0.0, "no bf16 unit: the f32 GEMM runs"),
    }
    assert!(matches!(
        CpuEncoder::with_precision(w, Precision::F16Weights),
        Err(Error::InvalidConfig { .. })
    ));
}
