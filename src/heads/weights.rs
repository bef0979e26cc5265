//! Loading and checking the heads' weights: the safetensors file against the JSON config, the
//! tensors by name, the CPU layouts (Linear weights transposed once, convolutions pixel-major).

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::nn::conv2d::ConvHwc;
use crate::nn::matmul::{linear_cpu, transpose};

use super::config::ConfigFile;
use super::step_embedding;
use super::{FORMAT, HeadsConfig, HeadsInputs, TrainedFor};

/// Keys of the navigation predictor's `ref_a` weight split by input (see `HeadsWeights::navpred`).
pub(super) const REF_A_F: &str = "navpred.ref_a/f";
pub(super) const REF_A_HP: &str = "navpred.ref_a/hp";

/// A Linear layer with its weight transposed once for [`linear_cpu`].
#[derive(Clone, Debug)]
pub(super) struct Linear {
    pub wt: Vec<f32>,
    pub b: Vec<f32>,
    pub inp: usize,
    pub out: usize,
}

impl Linear {
    pub(super) fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut y = vec![0.0f32; rows * self.out];
        linear_cpu(x, &self.wt, Some(&self.b), rows, self.out, self.inp, &mut y);
        y
    }
}

/// Loaded heads weights (f32) and their config.
#[derive(Clone, Debug)]
pub struct HeadsWeights {
    /// The architecture.
    pub config: HeadsConfig,
    pub(super) tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    linears: BTreeMap<String, Linear>,
    /// The navigation predictor's and the posterior encoder's convolutions on pixel-major
    /// activations (the CPU backend's path; `navpred.ref_a` in its two input parts, see
    /// `HeadsWeights::navpred`), bf16 on the matrix units after [`HeadsWeights::use_bf16`].
    hwc: BTreeMap<String, ConvHwc>,
    /// The encoder the heads were trained against (`None`: not recorded, e.g. random init).
    pub encoder_identity: Option<String>,
    /// True when the JSON says the heads were trained (false for random-init heads).
    pub trained: bool,
    /// How the heads are fed (ablations change it).
    pub inputs: HeadsInputs,
    /// The camera, grid and sampler they were trained for (see [`HeadsWeights::check_setup`]);
    /// set it to `TrainedFor::default()` to run them elsewhere on purpose.
    pub trained_for: TrainedFor,
}

impl HeadsWeights {
    /// Loads `weights` (safetensors) against `config` (JSON); every tensor is checked.
    ///
    /// ```
    /// use tinynav::heads::HeadsWeights;
    ///
    /// let heads = HeadsWeights::load("weights/heads.safetensors", "weights/heads.json")?;
    /// assert!(heads.trained_on_standin()); // the shipped heads: trained against the stand-in
    /// // The navigation predictor's posterior is a distribution over the BEV grid.
    /// let p = HeadsWeights::posterior(&[0.0, 1.0, 2.0, 3.0]);
    /// assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6 && p[3] > p[0]);
    /// assert!(HeadsWeights::load("weights/heads.safetensors", "no/such.json").is_err());
    /// # Ok::<(), tinynav::Error>(())
    /// ```
    pub fn load(weights: impl AsRef<Path>, config: impl AsRef<Path>) -> Result<Self> {
        let cp = config.as_ref();
        let text =
            String::from_utf8(crate::error::read_regular(cp)?).map_err(|_| Error::Weights {
                what: cp.display().to_string(),
                reason: "the heads JSON is not UTF-8".into(),
            })?;
        let wp = weights.as_ref();
        let bytes = crate::error::read_regular(wp)?;
        Self::from_json_and_bytes(&text, &bytes, &cp.display().to_string())
    }

    /// [`HeadsWeights::load`] from the JSON text and the safetensors bytes; `name` (the JSON's
    /// path) labels errors about the JSON.
    pub fn from_json_and_bytes(json: &str, bytes: &[u8], name: &str) -> Result<Self> {
        let bad = |reason: String| Error::Weights {
            what: name.to_string(),
            reason,
        };
        let cfg: ConfigFile = serde_json::from_str(json).map_err(|e| bad(e.to_string()))?;
        if cfg.format != FORMAT {
            return Err(bad(format!("format {:?}, expected {FORMAT:?}", cfg.format)));
        }
        cfg.heads.validate().map_err(|e| bad(e.to_string()))?;
        if let Some(d) = cfg.encoder.dim
            && d != cfg.heads.token_dim
        {
            return Err(bad(format!(
                "encoder.dim {d} differs from heads.token_dim {}",
                cfg.heads.token_dim
            )));
        }
        // The JSON's tensor list is what the trainer wrote; it must be the one the config implies.
        if let Some(listed) = &cfg.tensors {
            let expected: BTreeMap<String, Vec<usize>> =
                cfg.heads.expected_tensors().into_iter().collect();
            for (name, shape) in &expected {
                match listed.get(name) {
                    None => return Err(bad(format!("tensors: {name} is not listed"))),
                    Some(s) if s != shape => {
                        return Err(bad(format!(
                            "tensors: {name} is listed as {s:?}, the heads config implies {shape:?}"
                        )));
                    }
                    _ => {}
                }
            }
            if let Some(extra) = listed.keys().find(|k| !expected.contains_key(*k)) {
                return Err(bad(format!(
                    "tensors: {extra} is listed but no head of this config has it"
                )));
            }
        }
        let mut h = Self::from_bytes(bytes, cfg.heads)?;
        h.trained_for = TrainedFor {
            camera: cfg.camera,
            grid: cfg.grid,
            diffusion: cfg.diffusion,
        };
        h.encoder_identity = cfg.encoder.identity;
        if let Some(t) = cfg.training {
            h.trained = t.trained;
            h.inputs = t.inputs;
        }
        Ok(h)
    }

    /// Checks that these heads were trained against the encoder `identity` (see
    /// [`crate::encoder::weights::standin_identity`], [`crate::encoder::weights::file_identity`],
    /// [`EncoderWeights::load_or_standin`](crate::encoder::weights::EncoderWeights::load_or_standin)): heads trained on another encoder's features give
    /// meaningless plans. Heads that record no identity (random init) pass.
    pub fn check_encoder(&self, identity: &str) -> Result<()> {
        match &self.encoder_identity {
            Some(id) if id != identity => Err(Error::config(
                "heads",
                format!(
                    "the heads were trained against encoder {id:?} but the navigator runs {identity:?}: \
                     retrain with `tinynav train --encoder <checkpoint>`, or override the check \
                     (--allow-encoder-mismatch) if you know better"
                ),
            )),
            _ => Ok(()),
        }
    }

    /// Checks the navigator's camera, grid and sampler against what the heads were trained for
    /// ([`HeadsWeights::trained_for`]): image size, field of view (±0.05°), mounting height
    /// (±1 cm) and pitch (±0.01 rad); the grid exactly (±1e-4 m); the training steps, schedule,
    /// prediction type and clip range of the diffusion.
    pub fn check_setup(
        &self,
        camera: &crate::geometry::Camera,
        grid: &crate::geometry::GridSpec,
        ddpm: &crate::diffusion::ddpm::DdpmConfig,
    ) -> Result<()> {
        let hint = "heads trained for another setup see inputs they never saw: retrain for this \
                    one, or clear HeadsWeights::trained_for (--allow-heads-mismatch) if you know \
                    better";
        let mismatch = |field: &'static str, what: String| {
            Err(Error::config(field, format!("{what}; {hint}")))
        };
        let near = |a: f32, b: f32, tol: f32| (a - b).abs() <= tol;
        if let Some(c) = &self.trained_for.camera {
            let i = &camera.intrinsics;
            let hfov = (2.0 * (i.width as f32 / 2.0 / i.fx).atan()).to_degrees();
            if c.width != i.width || c.height != i.height {
                return mismatch(
                    "heads.camera",
                    format!(
                        "trained on {}×{} images, the camera gives {}×{}",
                        c.width, c.height, i.width, i.height
                    ),
                );
            }
            if !near(c.hfov_deg, hfov, 0.05) {
                return mismatch(
                    "heads.camera.hfov_deg",
                    format!("trained at {}°, the camera has {hfov:.2}°", c.hfov_deg),
                );
            }
            let e = &camera.extrinsics;
            if !near(c.height_m, e.height, 0.01) || !near(c.pitch, e.pitch, 0.01) {
                return mismatch(
                    "heads.camera",
                    format!(
                        "trained with the camera {} m high at pitch {} rad, it is {} m at {} rad",
                        c.height_m, c.pitch, e.height, e.pitch
                    ),
                );
            }
        }
        if let Some(g) = &self.trained_for.grid
            && (g.rows != grid.rows
                || g.cols != grid.cols
                || !near(g.resolution, grid.resolution, 1e-4)
                || !near(g.x_min, grid.x_min, 1e-4)
                || !near(g.y_min, grid.y_min, 1e-4))
        {
            return mismatch(
                "heads.grid",
                format!(
                    "trained on a {}×{} grid of {} m from ({}, {}), the navigator's is {}×{} of {} m \
                     from ({}, {})",
                    g.rows,
                    g.cols,
                    g.resolution,
                    g.x_min,
                    g.y_min,
                    grid.rows,
                    grid.cols,
                    grid.resolution,
                    grid.x_min,
                    grid.y_min
                ),
            );
        }
        if let Some(d) = &self.trained_for.diffusion {
            if d.beta_schedule != "squaredcos_cap_v2" || d.prediction_type != "sample" {
                return mismatch(
                    "heads.diffusion",
                    format!(
                        "trained with beta_schedule {:?} and prediction_type {:?}; the runtime \
                         samples squaredcos_cap_v2 / sample",
                        d.beta_schedule, d.prediction_type
                    ),
                );
            }
            if d.train_steps != ddpm.train_steps || !near(d.clip_sample, ddpm.clip, 1e-6) {
                return mismatch(
                    "heads.diffusion",
                    format!(
                        "trained with {} steps and clip {}, the sampler has {} and {}",
                        d.train_steps, d.clip_sample, ddpm.train_steps, ddpm.clip
                    ),
                );
            }
        }
        Ok(())
    }

    /// Parses safetensors bytes for `config`.
    pub fn from_bytes(bytes: &[u8], config: HeadsConfig) -> Result<Self> {
        config.validate()?;
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| Error::Weights {
            what: "heads safetensors".into(),
            reason: e.to_string(),
        })?;
        let mut tensors = BTreeMap::new();
        for (name, shape) in config.expected_tensors() {
            let t = st
                .tensor(&name)
                .map_err(|_| Error::MissingTensor { name: name.clone() })?;
            if t.shape() != shape.as_slice() {
                return Err(Error::TensorShape {
                    name,
                    expected: shape,
                    got: t.shape().to_vec(),
                });
            }
            let v = crate::encoder::weights::to_f32(&name, &t)?;
            crate::encoder::weights::check_finite(name.clone(), &v)?;
            tensors.insert(name, (shape, v));
        }
        // The generator reads the posterior at the scale `P · cells` (mean 1, not ~1/4096, which
        // its biases would drown): folded into its first convolution once, exactly (a convolution
        // with zero padding is linear in its input), so both backends feed it raw P.
        let cells = (config.bev_size * config.bev_size) as f32;
        if let Some((_, w)) = tensors.get_mut("generator.post.0.weight") {
            w.iter_mut().for_each(|v| *v *= cells);
        }
        let mut h = Self {
            config,
            tensors,
            linears: BTreeMap::new(),
            hwc: BTreeMap::new(),
            encoder_identity: None,
            trained: false,
            inputs: HeadsInputs::default(),
            trained_for: TrainedFor::default(),
        };
        // Pixel-major twins of the navigation predictor's and posterior encoder's convolutions.
        for (k, (s, w)) in h.tensors.iter().filter(|(k, (s, _))| {
            s.len() == 4
                && k.ends_with(".weight")
                && (k.starts_with("navpred.") || k.starts_with("generator.post."))
        }) {
            let name = k.trim_end_matches(".weight");
            let shape = [s[0], s[1], s[2], s[3]];
            let bias = &h.tensors[&format!("{name}.bias")].1;
            if name == "navpred.ref_a" {
                let wch = h.config.np_width;
                h.hwc
                    .insert(REF_A_F.into(), ConvHwc::new(w, shape, 0..wch, Some(bias))?);
                h.hwc
                    .insert(REF_A_HP.into(), ConvHwc::new(w, shape, wch..s[1], None)?);
            } else {
                h.hwc
                    .insert(name.into(), ConvHwc::new(w, shape, 0..s[1], Some(bias))?);
            }
        }
        // Linear layers, transposed once for the GEMM.
        let names: Vec<String> = h
            .tensors
            .iter()
            .filter(|(k, (s, _))| s.len() == 2 && k.ends_with(".weight"))
            .map(|(k, _)| k.trim_end_matches(".weight").to_string())
            .collect();
        for n in names {
            let (shape, w) = &h.tensors[&format!("{n}.weight")];
            let l = Linear {
                wt: transpose(w, shape[0], shape[1]),
                b: h.tensors[&format!("{n}.bias")].1.clone(),
                inp: shape[1],
                out: shape[0],
            };
            h.linears.insert(n, l);
        }
        Ok(h)
    }

    /// Whether the JSON says the heads were trained against the seeded stand-in encoder (the
    /// public checkpoint could not be fetched where they were trained): callers must say so.
    pub fn trained_on_standin(&self) -> bool {
        self.encoder_identity
            .as_deref()
            .is_some_and(|i| i.starts_with("standin"))
    }

    /// A tensor by name (PyTorch layout); panics on a name outside [`HeadsConfig::expected_tensors`].
    pub fn tensor(&self, name: &str) -> &[f32] {
        &self.tensors[name].1
    }

    pub(super) fn t(&self, name: &str) -> &[f32] {
        // Presence was checked at load time against the same list.
        &self.tensors[name].1
    }

    /// A Linear layer as (weight transposed to `in × out`, bias, in, out), e.g. to upload it.
    pub fn linear_t(&self, name: &str) -> (&[f32], &[f32], usize, usize) {
        let l = &self.linears[name];
        (&l.wt, &l.b, l.inp, l.out)
    }

    /// The generator's projected step embedding `step(embed(t))` (`gen_cond` values).
    pub fn step_vector(&self, t: u32) -> Vec<f32> {
        self.linear("generator.step")
            .forward(&step_embedding(t, self.config.step_embed), 1)
    }

    pub(super) fn linear(&self, name: &str) -> &Linear {
        // Every 2-D weight got its transposed Linear at load time.
        &self.linears[name]
    }

    pub(super) fn hwc(&self, name: &str) -> &ConvHwc {
        // Built at load for every navpred / generator.post convolution.
        &self.hwc[name]
    }

    /// Runs the navigation predictor's and the posterior encoder's convolutions in bf16 on the
    /// CPU's matrix units (weights packed once here) when [`crate::nn::bf16::tier`] has them;
    /// returns whether it does. The CPU navigator calls it for
    /// [`crate::encoder::Precision::Bf16Weights`].
    pub fn use_bf16(&mut self) -> bool {
        let mut on = !self.hwc.is_empty();
        for c in self.hwc.values_mut() {
            on &= c.use_bf16();
        }
        on
    }
}
