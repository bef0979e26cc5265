//! tinynav: point-goal visual navigation for small robots as WGSL compute kernels on wgpu.
//!
//! [`Navigator`] is what a robot app uses: per frame `plan(rgb, depth, goal, velocity)` → a
//! trajectory in the robot frame, on the CPU or — every stage as WGSL kernels, one submission over
//! one buffer pool — on the GPU. Inside: the GPU runtime ([`gpu`]), the closed-form geometry stage
//! ([`geometry`]: camera model, depth → BEV occupancy, exact EDT, costmap, B-splines, the critic),
//! the tensor ops of the learned parts ([`nn`]), the frozen ViT-S encoder ([`encoder`]), the three
//! learned heads ([`heads`]) and the DDPM sampler ([`diffusion`]); every kernel has a plain-Rust CPU
//! reference beside it. Feature `sim` adds the procedural simulator and closed-loop benchmark
//! ([`sim`]). See `docs/ARCHITECTURE.md`.
#![warn(missing_docs)]

pub mod control;
pub mod diffusion;
pub mod encoder;
pub mod error;
pub mod frames;
pub mod geometry;
pub mod gpu;
pub mod heads;
pub mod navigator;
pub mod nn;
pub mod robot;
#[cfg(feature = "sim")]
pub mod sim;

pub use error::{Error, Result};
pub use navigator::{
    ContactReport, DepthImage, Navigator, NavigatorConfig, Plan, PlanDetail, Pose2, Recovery,
    RecoveryConfig,
};
