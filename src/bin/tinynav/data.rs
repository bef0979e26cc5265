//! `tinynav dataset` and `tinynav train`: training frames with the feature cache, then the
//! PyTorch phases.

use std::path::PathBuf;

use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, InputSize};
use tinynav::{Error, Result};

use crate::{NoiseArgs, progress_bar, weights_file};

/// Export training frames from the training scenes (sharded safetensors + manifest.json).
#[derive(clap::Args)]
pub(crate) struct DatasetArgs {
    /// Frames in all.
    #[arg(long, default_value_t = 1000)]
    frames: usize,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Frames per shard.
    #[arg(long, default_value_t = 256)]
    shard_size: usize,
    /// Export part K of N (0-based): the shard files whose number is K mod N, frame ids as in
    /// the whole export (each part a complete, resumable folder); `tinynav merge` joins the
    /// N folders into the whole export's (Slurm: the array task id, Kubernetes: the index).
    #[arg(long = "shard", value_name = "K/N")]
    part: Option<String>,
    /// Seed of the rollouts (start states, kicks) and route choice.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also cache the frozen encoder's patch tokens (f16) beside each shard.
    #[arg(long)]
    features: bool,
    /// Encoder weights for the feature cache (default: the seeded stand-in, seed 0).
    #[arg(long)]
    encoder: Option<PathBuf>,
    /// Leave RGB and depth out of the shards (needs --features).
    #[arg(long)]
    no_images: bool,
    /// The feature cache's encoder in bf16 on the CPU's matrix units (run the heads trained
    /// on it with `eval --bf16`).
    #[arg(long)]
    bf16: bool,
    #[command(flatten)]
    noise: NoiseArgs,
}

/// Runs `tinynav dataset`.
pub(crate) fn dataset(a: DatasetArgs) -> Result<()> {
    let DatasetArgs {
        frames,
        out,
        shard_size,
        part,
        seed,
        features,
        encoder,
        no_images,
        bf16,
        noise,
    } = a;
    let part = part
        .as_deref()
        .map(tinynav::sim::shard::Shard::parse)
        .transpose()?;
    let cfg = tinynav::sim::dataset::DatasetConfig {
        frames,
        shard_size,
        seed,
        noise: noise.noise(),
        store_images: !no_images,
        ..Default::default()
    };
    let fe = if features || no_images {
        Some(feature_encoder(&encoder, &cfg, bf16)?)
    } else {
        None
    };
    export_dataset(&cfg, &out, fe.as_ref(), part)?;
    Ok(())
}

/// The frozen encoder for a feature cache, with its identity: `standin-vits14-seed0` or the
/// checkpoint file's FNV-1a 64 hash.
fn feature_encoder(
    encoder: &Option<PathBuf>,
    cfg: &tinynav::sim::dataset::DatasetConfig,
    bf16: bool,
) -> Result<tinynav::sim::dataset::FeatureEncoder> {
    let ec = EncoderConfig::vits();
    let file = encoder
        .as_deref()
        .map(|e| weights_file(e, "model.safetensors"))
        .transpose()?;
    let (w, identity) = EncoderWeights::load_or_standin(file.as_deref(), &ec)?;
    let cam = cfg.geometry.camera.intrinsics;
    let size = InputSize::for_image(cam.width as usize, cam.height as usize, 224, ec.patch)?;
    Ok(tinynav::sim::dataset::FeatureEncoder {
        encoder: tinynav::encoder::cpu::CpuEncoder::with_precision(
            std::sync::Arc::new(w),
            if bf16 {
                tinynav::encoder::Precision::Bf16Weights
            } else {
                tinynav::encoder::Precision::F32
            },
        )?,
        size,
        identity,
    })
}

fn export_dataset(
    cfg: &tinynav::sim::dataset::DatasetConfig,
    out: &std::path::Path,
    fe: Option<&tinynav::sim::dataset::FeatureEncoder>,
    part: Option<tinynav::sim::shard::Shard>,
) -> Result<()> {
    let bar = progress_bar(cfg.frames as u64, "frames");
    let m = tinynav::sim::dataset::export_shard(cfg, out, fe, part, &|d, n| {
        bar.set_length(n as u64);
        bar.set_position(d as u64)
    })?;
    bar.finish();
    note!(
        "wrote {} frames in {} shards ({} walk labels, the rest turn labels) from {} training \
         scenes to {} in {:.1} s ({:.1} frames/s){}",
        m.frames,
        m.shards.len(),
        m.with_walk_label,
        m.scenes.len(),
        out.display(),
        m.wall_s,
        m.frames_per_s,
        m.encoder
            .as_ref()
            .map(|e| format!(", features of {e}"))
            .unwrap_or_default()
    );
    Ok(())
}

/// Train the three heads end to end: export frames with the feature cache (resumable), then
/// the PyTorch phases (egress, navigation predictor, posterior targets, generator) and the
/// export of safetensors + JSON into `--out`.
#[derive(clap::Args)]
pub(crate) struct TrainArgs {
    /// Output folder of heads.safetensors / heads.json.
    #[arg(long, default_value = "weights")]
    out: PathBuf,
    /// Working folder (dataset shards, feature cache, checkpoints).
    #[arg(long, default_value = "train_work")]
    work: PathBuf,
    /// Training frames.
    #[arg(long, default_value_t = 12288)]
    frames: usize,
    /// Encoder checkpoint (default: the seeded stand-in, seed 0 — the weights are then
    /// labelled as trained against it).
    #[arg(long)]
    encoder: Option<PathBuf>,
    /// Seed of the dataset and of training.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The feature cache's encoder in bf16 on the CPU's matrix units (run the heads trained
    /// on it with `eval --bf16`).
    #[arg(long)]
    bf16: bool,
    /// Extra arguments for `python3 -m tinynav_training.train` (e.g. "--epochs-scale 0.1").
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    train_args: String,
    /// Train in N processes on this machine with PyTorch's launcher (`torchrun
    /// --standalone`, DDP: gloo on the CPU, NCCL with GPUs); the checkpoints resume either
    /// way. Across machines, run the torchrun command of docs/SCALE.md.
    #[arg(long, default_value_t = 1)]
    nproc: u32,
}

/// Runs `tinynav train`.
pub(crate) fn train(a: TrainArgs) -> Result<()> {
    let TrainArgs {
        out,
        work,
        frames,
        encoder,
        seed,
        bf16,
        train_args,
        nproc,
    } = a;
    if nproc == 0 {
        return Err(Error::config("--nproc", "must be ≥ 1"));
    }
    let t0 = std::time::Instant::now();
    let cfg = tinynav::sim::dataset::DatasetConfig {
        frames,
        shard_size: 512,
        seed,
        store_images: false,
        ..Default::default()
    };
    let fe = feature_encoder(&encoder, &cfg, bf16)?;
    let data = work.join("data");
    note!("== phase 1/2: frames + feature cache ({}) ==", fe.identity);
    export_dataset(&cfg, &data, Some(&fe), None)?;
    let t_data = t0.elapsed().as_secs_f64();
    note!(
        "== phase 2/2: PyTorch training (python3 -m tinynav_training.train{}) ==",
        if nproc > 1 {
            format!(", {nproc} processes under torchrun")
        } else {
            String::new()
        }
    );
    let mut py = std::process::Command::new("python3");
    if nproc > 1 {
        py.args(["-m", "torch.distributed.run", "--standalone"])
            .arg(format!("--nproc-per-node={nproc}"));
    }
    let status = py
        .args(["-m", "tinynav_training.train", "--data"])
        .arg(&data)
        .arg("--work")
        .arg(work.join("train"))
        .arg("--out")
        .arg(&out)
        .args(["--seed", &seed.to_string()])
        .args(["--data-wall-s", &format!("{t_data:.1}")])
        .arg("--loss-png")
        .arg(out.join("training_losses.png"))
        .args(train_args.split_whitespace())
        .status()
        .map_err(|e| Error::Io {
            path: "python3".into(),
            source: e,
        })?;
    if !status.success() {
        return Err(Error::config(
            "train",
            format!(
                "the PyTorch phase failed ({status}); finished phases are kept, rerun to resume"
            ),
        ));
    }
    note!(
        "trained heads in {} ({:.1} min in all, frames + cache {:.1} min)",
        out.display(),
        t0.elapsed().as_secs_f64() / 60.0,
        t_data / 60.0
    );
    Ok(())
}
