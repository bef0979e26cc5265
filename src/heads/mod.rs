//! The three learned heads — egress predictor, navigation predictor, DDPM generator — as CPU
//! references, twins of `training/tinynav_training/modules.py` (checked against it through
//! `tests/fixtures/heads_*`). The WGSL versions are in [`gpu`].
//!
//! File layout: one safetensors file with the PyTorch state-dict names (`egress.*`, `navpred.*`,
//! `generator.*`; Linear `out × in`, Conv2d `out × in × kh × kw`) and a JSON config
//! (`format = "tinynav-heads/1"`, the `HeadsConfig`, parameter counts, tensor shapes, camera, grid,
//! diffusion and encoder identity). [`HeadsWeights::load`] derives the expected tensor list from
//! the config and checks every name and shape.

//!
//! Files: `config.rs` (the JSON), `weights.rs` (loading and checking), one per head on the CPU
//! (`egress.rs`, `navpred.rs`, `generator.rs`) and `gpu/` with the WGSL twins.

mod config;
mod egress;
mod generator;
pub mod gpu;
mod navpred;
mod weights;

pub use config::{
    FORMAT, GeneratorInput, HeadsConfig, HeadsInputs, MAX_BEV, MAX_NP_STEPS, MAX_WIDTH,
    TrainedCamera, TrainedDiffusion, TrainedFor, TrainedGrid,
};
pub use generator::step_embedding;
pub use navpred::{bev_coordinates, navpred_input};
pub use weights::HeadsWeights;
