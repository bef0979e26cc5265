//! The GPU runtime: context, the single buffer pool, the kernel graph and the kernel harness.

mod context;
pub mod graph;
mod kernel;
pub mod pool;
mod reflect;

pub use context::{ContextOptions, GpuContext};
pub use graph::{Built, Graph, OpBuilder, OpId, Runner, View};
pub use kernel::{
    COMMON_WGSL, Dispatch, FINITE_WGSL, GELU_WGSL, GpuStruct, GpuTimer, GpuTimerDecl, Readout,
    Shader, dispatch_and_read, flat_groups, groups, record, submit_and_read, time_dispatches,
};
pub use pool::{FOREVER, MemoryReport, Pool, PoolBuilder, Region, TensorId, UniformId};
pub use reflect::{BindingInfo, BindingKind, Kernel, KernelDispatch, entry_bindings};
