//! The GPU runtime: context, the single buffer pool and the kernel harness.

mod context;
mod kernel;
pub mod pool;

pub use context::{ContextOptions, GpuContext};
pub use kernel::{
    groups, record, submit_and_read, Dispatch, GpuStruct, GpuTimer, GpuTimerDecl, Readout, Shader,
    COMMON_WGSL,
};
pub use pool::{MemoryReport, Pool, PoolBuilder, Region, TensorId, UniformId, FOREVER};
