//! The heads' JSON config: architecture ([`HeadsConfig`]), what they were trained for (camera,
//! grid, diffusion, encoder identity) and how they are fed ([`HeadsInputs`]).

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::error::{Error, Result};

/// The format tag of the JSON config.
pub const FORMAT: &str = "tinynav-heads/1";

/// Architecture of the heads (the JSON `heads` object; field names as in PyTorch's `HeadsConfig`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct HeadsConfig {
    /// Encoder token width.
    pub token_dim: usize,
    /// Goal feature count.
    pub goal_features: usize,
    /// Per-patch geometric feature count.
    pub patch_features: usize,
    /// Egress channel width.
    pub egress_width: usize,
    /// Egress hidden width.
    pub egress_hidden: usize,
    /// BEV side (cells).
    pub bev_size: usize,
    /// Navigation predictor state channels.
    pub np_width: usize,
    /// Recurrent refinement steps K.
    pub np_steps: usize,
    /// B-spline control points.
    pub gen_ctrl: usize,
    /// Generator MLP width.
    pub gen_hidden: usize,
    /// Posterior code width.
    pub gen_post: usize,
    /// Goal/velocity and step embedding widths.
    pub gen_cond: usize,
    /// Sinusoidal step features.
    pub step_embed: usize,
    /// Metres per unit of the residual.
    pub residual_scale: f32,
}

/// The widest layer a heads config may declare (channels, hidden units, token width).
pub const MAX_WIDTH: usize = 4096;
/// The most recurrent refinement steps K of the navigation predictor (the design uses 4).
pub const MAX_NP_STEPS: usize = 64;
/// The largest BEV side the heads may be built for (cells; the design uses 64).
pub const MAX_BEV: usize = 512;

impl HeadsConfig {
    /// Checks every size against its documented limit ([`MAX_WIDTH`], [`MAX_NP_STEPS`],
    /// [`MAX_BEV`]) and the residual scale: a heads JSON is user data, and its numbers size every
    /// allocation and loop of the heads on both backends.
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [
            ("heads.token_dim", self.token_dim),
            ("heads.goal_features", self.goal_features),
            ("heads.patch_features", self.patch_features),
            ("heads.egress_width", self.egress_width),
            ("heads.egress_hidden", self.egress_hidden),
            ("heads.np_width", self.np_width),
            ("heads.gen_hidden", self.gen_hidden),
            ("heads.gen_post", self.gen_post),
            ("heads.gen_cond", self.gen_cond),
            ("heads.step_embed", self.step_embed),
        ] {
            if v == 0 || v > MAX_WIDTH {
                return Err(Error::config(
                    field,
                    format!("must be in 1..={MAX_WIDTH}, got {v}"),
                ));
            }
        }
        if !self.step_embed.is_multiple_of(2) {
            return Err(Error::config(
                "heads.step_embed",
                format!("must be even (sin and cos halves), got {}", self.step_embed),
            ));
        }
        if self.np_steps > MAX_NP_STEPS {
            return Err(Error::config(
                "heads.np_steps",
                format!("must be in 0..={MAX_NP_STEPS}, got {}", self.np_steps),
            ));
        }
        if self.bev_size < 16 || self.bev_size > MAX_BEV || !self.bev_size.is_multiple_of(16) {
            return Err(Error::config(
                "heads.bev_size",
                format!(
                    "must be a multiple of 16 in 16..={MAX_BEV} (four stride-2 convolutions), got {}",
                    self.bev_size
                ),
            ));
        }
        if self.gen_ctrl < 3 || self.gen_ctrl > 64 {
            return Err(Error::config(
                "heads.gen_ctrl",
                format!("must be in 3..=64, got {}", self.gen_ctrl),
            ));
        }
        if !(self.residual_scale.is_finite()
            && self.residual_scale > 0.0
            && self.residual_scale <= 100.0)
        {
            return Err(Error::config(
                "heads.residual_scale",
                format!(
                    "must be in (0, 100] metres per unit, got {}",
                    self.residual_scale
                ),
            ));
        }
        Ok(())
    }

    /// Residual size `(gen_ctrl − 2) · 2`.
    pub fn delta_dim(&self) -> usize {
        (self.gen_ctrl - 2) * 2
    }

    /// Every tensor the heads need, with its shape.
    pub fn expected_tensors(&self) -> Vec<(String, Vec<usize>)> {
        let (w, hd, np) = (self.egress_width, self.egress_hidden, self.np_width);
        let side = self.bev_size / 16;
        let mut t: Vec<(String, Vec<usize>)> = Vec::new();
        let mut lin = |name: &str, o: usize, i: usize| {
            t.push((format!("{name}.weight"), vec![o, i]));
            t.push((format!("{name}.bias"), vec![o]));
        };
        lin("egress.token_proj", w, self.token_dim);
        lin("egress.geo_proj", w, self.patch_features);
        lin("egress.film1", 64, self.goal_features);
        lin("egress.film2", 2 * w, 64);
        lin("egress.pw", w, w);
        lin("egress.head1", hd, w);
        lin("egress.head2", 1, hd);
        lin("generator.post_fc", self.gen_post, 64 * side * side);
        lin("generator.cond", self.gen_cond, 4);
        lin("generator.step", self.gen_cond, self.step_embed);
        lin(
            "generator.fc1",
            self.gen_hidden,
            self.delta_dim() + self.gen_post + 2 * self.gen_cond,
        );
        lin("generator.fc2", self.gen_hidden, self.gen_hidden);
        lin("generator.fc3", self.delta_dim(), self.gen_hidden);
        let mut conv = |name: &str, o: usize, i: usize, k: usize| {
            t.push((format!("{name}.weight"), vec![o, i, k, k]));
            t.push((format!("{name}.bias"), vec![o]));
        };
        conv("egress.dw", w, 1, 3);
        conv("navpred.conv1", 32, 5, 3);
        conv("navpred.conv2", np, 32, 3);
        conv("navpred.ref_a", np, 2 * np + 1, 3);
        conv("navpred.ref_b", np, np, 3);
        conv("navpred.out", 3, np, 1);
        for (i, (o, c)) in [(16, 1), (32, 16), (64, 32), (64, 64)]
            .into_iter()
            .enumerate()
        {
            conv(&format!("generator.post.{i}"), o, c, 3);
        }
        t
    }
}

#[derive(Deserialize)]
pub(super) struct ConfigFile {
    pub(super) format: String,
    pub(super) heads: HeadsConfig,
    #[serde(default)]
    pub(super) encoder: EncoderInfo,
    #[serde(default)]
    pub(super) training: Option<TrainingInfo>,
    #[serde(default)]
    pub(super) camera: Option<TrainedCamera>,
    #[serde(default)]
    pub(super) grid: Option<TrainedGrid>,
    #[serde(default)]
    pub(super) diffusion: Option<TrainedDiffusion>,
    #[serde(default)]
    pub(super) tensors: Option<BTreeMap<String, Vec<usize>>>,
}

#[derive(Deserialize, Default)]
pub(super) struct EncoderInfo {
    #[serde(default)]
    pub(super) identity: Option<String>,
    #[serde(default)]
    pub(super) dim: Option<usize>,
}

/// The camera the heads were trained with (the JSON's `camera`).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct TrainedCamera {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Horizontal field of view (degrees).
    pub hfov_deg: f32,
    /// Height of the optical centre above the ground (m).
    pub height_m: f32,
    /// Downward pitch (rad).
    pub pitch: f32,
}

/// The BEV grid the heads were trained on (the JSON's `grid`).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct TrainedGrid {
    /// Rows.
    pub rows: u32,
    /// Columns.
    pub cols: u32,
    /// Cell size (m).
    pub resolution: f32,
    /// Rear edge (m).
    pub x_min: f32,
    /// Right edge (m).
    pub y_min: f32,
}

/// The generator's diffusion settings at training (the JSON's `diffusion`; the sampler's step
/// count and the candidate count are runtime choices and not checked).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct TrainedDiffusion {
    /// Training timesteps.
    pub train_steps: usize,
    /// β schedule (the runtime implements `squaredcos_cap_v2`).
    pub beta_schedule: String,
    /// What the model predicts (the runtime implements `sample`).
    pub prediction_type: String,
    /// `clip_sample_range`.
    pub clip_sample: f32,
}

/// What the heads were trained for, from their JSON: a navigator whose camera, grid or sampler
/// differ feeds them inputs they never saw, so [`super::HeadsWeights::check_setup`] refuses it. `None`
/// parts (hand-built heads, or cleared by the user to override the check) are not checked.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainedFor {
    /// See [`TrainedCamera`].
    pub camera: Option<TrainedCamera>,
    /// See [`TrainedGrid`].
    pub grid: Option<TrainedGrid>,
    /// See [`TrainedDiffusion`].
    pub diffusion: Option<TrainedDiffusion>,
}

#[derive(Deserialize)]
pub(super) struct TrainingInfo {
    #[serde(default)]
    pub(super) trained: bool,
    #[serde(default)]
    pub(super) inputs: HeadsInputs,
}

/// What the generator reads besides the noisy residual, goal and velocity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeneratorInput {
    /// The navigation predictor's posterior P_K (the system).
    #[default]
    Posterior,
    /// The occupancy map instead (occupied 1, unknown 0.5, free 0), the navigation predictor
    /// skipped: the paper's "no navigation predictor" ablation, retrained so (CPU backend).
    Occupancy,
}

/// How the heads were trained to be fed (the JSON's `training.inputs`; absent = the system).
/// The navigator feeds them the same way, so an ablation's heads run without further flags.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsInputs {
    /// See [`GeneratorInput`].
    #[serde(default)]
    pub generator: GeneratorInput,
    /// The generator sees the last command (v, ω); false: zeros (the "no velocity" ablation).
    #[serde(default = "yes")]
    pub velocity: bool,
    /// The egress head sees the goal; false: goal features and bearings zeroed (no-goal
    /// exploration).
    #[serde(default = "yes")]
    pub goal: bool,
}

fn yes() -> bool {
    true
}

impl Default for HeadsInputs {
    fn default() -> Self {
        Self {
            generator: GeneratorInput::Posterior,
            velocity: true,
            goal: true,
        }
    }
}
