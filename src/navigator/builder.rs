//! [`Navigator::builder`]: one place that finds the weights, checks that the heads were trained
//! on this encoder, picks the backend and warms the navigator up — so a robot app cannot skip the
//! check or pay for the first frame's one-off costs on its first real frame.
//!
//! ```no_run
//! use tinynav::navigator::builder::Backend;
//! use tinynav::Navigator;
//!
//! // The seeded stand-in encoder and the heads shipped inside the crate (trained on it), on the CPU.
//! let mut nav = Navigator::builder().build()?;
//! // A real checkpoint (a path or `hf:owner/name`) with heads trained on it, on the GPU.
//! let nav = Navigator::builder()
//!     .encoder("depth_anything_v2_small.safetensors")
//!     .heads("my_heads.safetensors") // my_heads.json beside it
//!     .backend(Backend::Gpu)
//!     .build()?;
//! # Ok::<(), tinynav::Error>(())
//! ```

use std::path::PathBuf;
use std::sync::Arc;

use super::{Navigator, NavigatorConfig};
use crate::encoder::weights::{EncoderWeights, file_identity, standin_identity};
use crate::encoder::{EncoderConfig, Precision};
use crate::error::Result;
use crate::gpu::GpuContext;
use crate::heads::HeadsWeights;

/// The trained heads shipped in the crate (`weights/heads.*`, trained against the seeded
/// stand-in encoder with seed 0 — see `weights/README.md`), embedded so a deployed binary finds
/// them without the source tree.
const SHIPPED_WEIGHTS: &[u8] = include_bytes!("../../weights/heads.safetensors");
const SHIPPED_JSON: &str = include_str!("../../weights/heads.json");

/// The heads shipped in the crate (see [`NavigatorBuilder::heads`]).
pub fn shipped_heads() -> Result<HeadsWeights> {
    HeadsWeights::from_json_and_bytes(SHIPPED_JSON, SHIPPED_WEIGHTS, "shipped weights/heads.json")
}

/// Where the frame runs.
#[derive(Clone, Default)]
pub enum Backend {
    /// Plain Rust on the CPU (the reference; bf16 on AMX with [`Precision::Bf16Weights`]).
    #[default]
    Cpu,
    /// WGSL kernels on a GPU adapter chosen by [`GpuContext::new`].
    Gpu,
    /// WGSL kernels on this context (shared with other GPU work).
    GpuWith(Arc<GpuContext>),
}

/// Builds a [`Navigator`] (see the module docs).
#[derive(Clone)]
pub struct NavigatorBuilder {
    encoder: Option<String>,
    standin_seed: u64,
    heads: Option<String>,
    backend: Backend,
    precision: Precision,
    config: NavigatorConfig,
    allow_encoder_mismatch: bool,
    warm_up: bool,
}

impl Default for NavigatorBuilder {
    fn default() -> Self {
        Self {
            encoder: None,
            standin_seed: 0,
            heads: None,
            backend: Backend::Cpu,
            precision: Precision::F32,
            config: NavigatorConfig::default(),
            allow_encoder_mismatch: false,
            warm_up: true,
        }
    }
}

impl Navigator {
    /// A [`NavigatorBuilder`]: stand-in encoder, shipped heads, CPU, f32, default config,
    /// warmed up.
    pub fn builder() -> NavigatorBuilder {
        NavigatorBuilder::default()
    }
}

impl NavigatorBuilder {
    /// The encoder checkpoint: a safetensors path or `hf:owner/name[@rev][/file]` (resolved in
    /// the Hugging Face cache, feature `hf`). Default: the seeded stand-in.
    pub fn encoder(mut self, spec: impl Into<String>) -> Self {
        self.encoder = Some(spec.into());
        self
    }

    /// The seeded stand-in encoder (random ViT-S weights) with `seed`, the default with seed 0.
    pub fn standin_encoder(mut self, seed: u64) -> Self {
        self.encoder = None;
        self.standin_seed = seed;
        self
    }

    /// The heads: a safetensors path whose JSON sits beside it with the same stem, or an `hf:`
    /// spec; `"shipped"` (the default) is the crate's own trained heads.
    pub fn heads(mut self, spec: impl Into<String>) -> Self {
        let s = spec.into();
        self.heads = (s != "shipped").then_some(s);
        self
    }

    /// CPU (default) or GPU.
    pub fn backend(mut self, backend: Backend) -> Self {
        self.backend = backend;
        self
    }

    /// Weight precision ([`Precision::Bf16Weights`] on the CPU, [`Precision::F16Weights`] on
    /// the GPU); default f32.
    pub fn precision(mut self, precision: Precision) -> Self {
        self.precision = precision;
        self
    }

    /// The navigator's settings.
    pub fn config(mut self, config: NavigatorConfig) -> Self {
        self.config = config;
        self
    }

    /// Runs heads next to an encoder other than the one they were trained on (their plans mean
    /// little): the explicit override of the identity check.
    pub fn allow_encoder_mismatch(mut self) -> Self {
        self.allow_encoder_mismatch = true;
        self
    }

    /// Plans one synthetic frame at build time and forgets it (default on): the first real
    /// frame then costs what every later one does.
    pub fn warm_up(mut self, on: bool) -> Self {
        self.warm_up = on;
        self
    }

    /// Loads, checks and builds; every failure is a typed error naming what is wrong.
    pub fn build(self) -> Result<Navigator> {
        let vits = EncoderConfig::vits();
        let (encoder, identity) = match &self.encoder {
            Some(spec) => {
                let path: PathBuf = crate::robot::hub::resolve(spec, "model.safetensors")?;
                (EncoderWeights::load(&path, &vits)?, file_identity(&path)?)
            }
            None => (
                EncoderWeights::standin(&vits, self.standin_seed)?,
                standin_identity(self.standin_seed),
            ),
        };
        let heads = match &self.heads {
            None => shipped_heads()?,
            Some(spec) => {
                let (w, j) = crate::robot::hub::resolve_heads(spec)?;
                HeadsWeights::load(w, j)?
            }
        };
        if !self.allow_encoder_mismatch {
            heads.check_encoder(&identity)?;
        }
        let mut nav = match self.backend {
            Backend::Cpu => {
                Navigator::new_cpu_with_precision(encoder, heads, self.config, self.precision)?
            }
            Backend::Gpu => Navigator::new_gpu(
                Arc::new(GpuContext::new()?),
                encoder,
                heads,
                self.config,
                self.precision,
            )?,
            Backend::GpuWith(ctx) => {
                Navigator::new_gpu(ctx, encoder, heads, self.config, self.precision)?
            }
        };
        if self.warm_up {
            nav.warm_up()?;
        }
        Ok(nav)
    }
}

impl Navigator {
    /// Plans one synthetic frame (mid-grey, a wall 3 m ahead, the goal beyond it) and forgets it
    /// ([`Navigator::reset`]): buffers, pipelines, packed weights and thread teams are made on
    /// this frame, not the first real one. Later plans equal a fresh navigator's.
    pub fn warm_up(&mut self) -> Result<()> {
        let cam = self.config().geometry.camera;
        let n = (cam.intrinsics.width * cam.intrinsics.height) as usize;
        let (rgb, depth) = (vec![128u8; 3 * n], vec![3.0f32; n]);
        self.plan(&rgb, &depth, glam::Vec2::new(4.0, 0.0), [0.0, 0.0])?;
        self.reset();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_heads_load_and_say_what_they_were_trained_on() {
        let h = shipped_heads().unwrap();
        assert!(h.check_encoder(&standin_identity(0)).is_ok());
        assert!(h.check_encoder(&standin_identity(1)).is_err());
    }
}
