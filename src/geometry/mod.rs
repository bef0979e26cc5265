//! The closed-form geometry of the navigation system, each stage a module holding its CPU
//! reference and its GPU kernel (a `.wgsl` file of the same name in `shaders/`).

pub mod bspline;
pub mod camera;
pub mod costmap;
pub mod critic;
pub mod depth_filter;
pub mod edt;
pub mod grid;
pub mod occupancy;
pub mod refine;
pub mod stage;
pub mod synthetic;

pub use camera::{Camera, Extrinsics, Intrinsics};
pub use costmap::{CostmapConfig, CostmapGpu};
pub use depth_filter::DepthFilter;
pub use edt::{EdtGpu, EdtOutput};
pub use grid::{Grid, GridSpec};
pub use occupancy::OccupancyConfig;
pub use stage::{GeometryConfig, GeometryOutput, GeometryRunner, GeometryStage};
