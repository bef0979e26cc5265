//! tinynav: point-goal visual navigation for small robots as WGSL compute kernels on wgpu.
//!
//! Today the crate holds the GPU runtime ([`gpu`]), the closed-form geometry stage ([`geometry`]:
//! camera model, depth unprojection to a BEV occupancy grid, exact Euclidean distance transform,
//! costmap, clamped cubic B-splines, the trajectory critic), the tensor ops of the learned parts
//! ([`nn`]) and the frozen ViT-S encoder ([`encoder`], GPU and CPU backends). Every kernel has a
//! plain-Rust CPU reference beside it. See `docs/ARCHITECTURE.md`.
#![warn(missing_docs)]

pub mod diffusion;
pub mod encoder;
pub mod error;
pub mod geometry;
pub mod gpu;
pub mod heads;
pub mod navigator;
pub mod nn;
#[cfg(feature = "sim")]
pub mod sim;

pub use error::{Error, Result};
pub use navigator::{Navigator, NavigatorConfig, Plan, Pose2};
