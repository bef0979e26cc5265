//! `tinynav encode` (one image through the encoder) and `tinynav standin` (seeded stand-in
//! weights in a checkpoint layout).

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use clap::ValueEnum;
use safetensors::tensor::{Dtype, TensorView};
use tinynav::encoder::cpu::CpuEncoder;
use tinynav::encoder::gpu::{GpuEncoder, GpuEncoderOptions};
use tinynav::encoder::weights::{EncoderWeights, Layout};
use tinynav::encoder::{EncoderConfig, InputSize, Precision};
use tinynav::gpu::GpuContext;
use tinynav::{Error, Result};

use crate::{Backend, check_out_file, weights_file};

/// Encode one image into patch tokens (grid_h × grid_w × 384) and write them as safetensors.
#[derive(clap::Args)]
pub(crate) struct EncodeArgs {
    /// Encoder weights (Depth-Anything-V2-Small HF or original layout, or a stand-in file):
    /// a path, or `hf:owner/name[@revision][/file]` from the Hugging Face cache (feature `hf`).
    #[arg(long)]
    weights: PathBuf,
    /// Input image (PNG or JPEG, RGB).
    #[arg(long)]
    image: PathBuf,
    /// Output safetensors file.
    #[arg(long)]
    out: PathBuf,
    /// Encoder input size WxH (multiples of 14); default: long side 224, aspect kept.
    #[arg(long)]
    size: Option<String>,
    /// Backend.
    #[arg(long, value_enum, default_value = "gpu")]
    backend: Backend,
    /// Also write the taps after blocks 2, 5, 8, 11.
    #[arg(long)]
    taps: bool,
    /// GPU backend: keep the matmul weights in f16 (needs SHADER_F16).
    #[arg(long)]
    f16: bool,
}

/// Runs `tinynav encode`.
pub(crate) fn encode(a: EncodeArgs) -> Result<()> {
    let EncodeArgs {
        weights,
        image,
        out,
        size,
        backend,
        taps,
        f16,
    } = a;
    let weights = weights_file(&weights, "model.safetensors")?;
    check_out_file(&out, &[&weights, &image])?;
    if f16 && backend == Backend::Cpu {
        return Err(Error::config(
            "--f16",
            "f16 weights are a GPU-backend option (add --backend gpu); the CPU backend \
             runs f32",
        ));
    }
    let cfg = EncoderConfig::vits();
    let w = EncoderWeights::load(&weights, &cfg)?;
    let (img, iw, ih) = tinynav::frames::load_rgb(&image)?;
    let (iw, ih) = (iw as usize, ih as usize);
    let size = match size {
        Some(s) => parse_size(&s)?,
        None => InputSize::for_image(iw, ih, 224, cfg.patch)?,
    };
    size.validate(cfg.patch)?;
    let t0 = Instant::now();
    let (o, name) = match backend {
        Backend::Cpu => (
            CpuEncoder::new(Arc::new(w))?.encode_rgb(&img, iw, ih, size)?,
            "cpu".to_string(),
        ),
        Backend::Gpu => {
            let ctx = Arc::new(GpuContext::new()?);
            let e = GpuEncoder::new(
                ctx.clone(),
                &w,
                size,
                GpuEncoderOptions {
                    src: Some((iw, ih)),
                    precision: if f16 {
                        Precision::F16Weights
                    } else {
                        Precision::F32
                    },
                    profile: false,
                },
            )?;
            (e.encode_rgb(&img)?.0, format!("gpu: {}", ctx.describe()))
        }
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let (gh, gw) = o.grid;
    let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = vec![(
        "tokens".into(),
        vec![gh, gw, cfg.dim],
        bytemuck::cast_slice(&o.tokens).to_vec(),
    )];
    if taps {
        for (i, t) in cfg.taps.iter().zip(&o.taps) {
            bufs.push((
                format!("tap.{i}"),
                vec![gh, gw, cfg.dim],
                bytemuck::cast_slice(t).to_vec(),
            ));
        }
    }
    let views: Vec<(String, TensorView<'_>)> = bufs
        .iter()
        .map(|(k, s, b)| TensorView::new(Dtype::F32, s.clone(), b).map(|v| (k.clone(), v)))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| Error::Weights {
            what: "output".into(),
            reason: e.to_string(),
        })?;
    let meta: HashMap<String, String> = [
        ("weights", weights.display().to_string()),
        ("image", image.display().to_string()),
        ("input_size", format!("{}x{}", size.width, size.height)),
        ("backend", name.clone()),
        (
            "encoder",
            "dinov2-vits14 (depth-anything-v2-small layout)".into(),
        ),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let bytes = safetensors::tensor::serialize(views, Some(meta)).map_err(|e| Error::Weights {
        what: "output".into(),
        reason: e.to_string(),
    })?;
    write(&out, &bytes)?;
    out!(
        "encoded {} ({iw}×{ih} → {}×{}, grid {gh}×{gw}) on {name} in {ms:.1} ms → {}",
        image.display(),
        size.width,
        size.height,
        out.display()
    );
    Ok(())
}

#[derive(Clone, Copy, ValueEnum)]
enum LayoutArg {
    Hf,
    Bare,
    Original,
}

#[derive(Clone, Copy, ValueEnum)]
enum DtypeArg {
    F32,
    F16,
    Bf16,
}

fn parse_size(s: &str) -> Result<InputSize> {
    let bad = || Error::InvalidInput {
        what: "--size",
        reason: format!("expected WxH, got {s:?}"),
    };
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    Ok(InputSize {
        width: w.trim().parse().map_err(|_| bad())?,
        height: h.trim().parse().map_err(|_| bad())?,
    })
}

fn write(path: &PathBuf, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|e| Error::Io {
        path: path.display().to_string(),
        source: e,
    })
}

/// Write seeded stand-in encoder weights in a real checkpoint layout.
#[derive(clap::Args)]
pub(crate) struct StandinArgs {
    /// Output safetensors file.
    #[arg(long)]
    out: PathBuf,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Key layout.
    #[arg(long, value_enum, default_value = "hf")]
    layout: LayoutArg,
    /// Stored dtype.
    #[arg(long, value_enum, default_value = "f32")]
    dtype: DtypeArg,
}

/// Runs `tinynav standin`.
pub(crate) fn standin(a: StandinArgs) -> Result<()> {
    let StandinArgs {
        out,
        seed,
        layout,
        dtype,
    } = a;
    let cfg = EncoderConfig::vits();
    let w = EncoderWeights::standin(&cfg, seed)?;
    let layout = match layout {
        LayoutArg::Hf => Layout::HfBackbone,
        LayoutArg::Bare => Layout::HfBare,
        LayoutArg::Original => Layout::Original,
    };
    let dt = match dtype {
        DtypeArg::F32 => Dtype::F32,
        DtypeArg::F16 => Dtype::F16,
        DtypeArg::Bf16 => Dtype::BF16,
    };
    write(&out, &w.to_safetensors(layout, dt)?)?;
    out!(
        "wrote stand-in ViT-S weights (seed {seed}, {layout:?}, {dt:?}, {} params) to {}",
        cfg.parameter_count(),
        out.display()
    );
    Ok(())
}
