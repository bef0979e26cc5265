//! Kernel harness: WGSL sources compiled into the binary, uniform structs defined once in Rust
//! (their WGSL twins generated from the same definition), a pipeline cache, bind-group and dispatch
//! helpers, and optional per-pass GPU timing with timestamp queries.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::gpu::pool::{Pool, TensorId};

/// A Rust struct with a WGSL twin generated from the same field list (see [`crate::gpu_struct!`]).
pub trait GpuStruct: bytemuck::Pod {
    /// The WGSL declaration of this struct.
    const WGSL: &'static str;
}

#[doc(hidden)]
#[macro_export]
macro_rules! wgsl_scalar {
    (f32) => {
        "f32"
    };
    (u32) => {
        "u32"
    };
    (i32) => {
        "i32"
    };
}

/// Padding words a struct of `n` 32-bit fields needs to reach a multiple of 16 bytes, as
/// `(rust_count, wgsl_text)` pieces for [`crate::gpu_struct!`] (counted by token munching so the
/// WGSL declaration can stay a `concat!` literal).
#[doc(hidden)]
#[macro_export]
macro_rules! gpu_struct_pad {
    (words) => { 0 };
    (words $a:ident) => { 3 };
    (words $a:ident $b:ident) => { 2 };
    (words $a:ident $b:ident $c:ident) => { 1 };
    (words $a:ident $b:ident $c:ident $d:ident $($r:ident)*) => { $crate::gpu_struct_pad!(words $($r)*) };
    (wgsl) => { "" };
    (wgsl $a:ident) => { "  _pad0: u32,\n  _pad1: u32,\n  _pad2: u32,\n" };
    (wgsl $a:ident $b:ident) => { "  _pad0: u32,\n  _pad1: u32,\n" };
    (wgsl $a:ident $b:ident $c:ident) => { "  _pad0: u32,\n" };
    (wgsl $a:ident $b:ident $c:ident $d:ident $($r:ident)*) => { $crate::gpu_struct_pad!(wgsl $($r)*) };
}

/// Defines a `#[repr(C)]` Pod struct of 32-bit scalars and implements [`GpuStruct`] with its
/// WGSL declaration, so the layout is written once. The macro pads the struct to a multiple of 16
/// bytes (uniform layout rules) with a crate-private field, so public structs show only their
/// meaning: build them with the generated `from_fields` (fields in declaration order), a constructor of their own, or, inside the
/// crate, a literal ending in `..Default::default()`.
#[macro_export]
macro_rules! gpu_struct {
    ($(#[$m:meta])* pub struct $name:ident { $( $(#[$fm:meta])* pub $field:ident : $ty:ident ),* $(,)? }) => {
        $(#[$m])*
        #[allow(missing_docs)] // fields mirror the WGSL struct; the struct documents their meaning
        #[repr(C)]
        #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
        pub struct $name {
            $( $(#[$fm])* pub $field: $ty, )*
            pub(crate) _pad: [u32; $crate::gpu_struct_pad!(words $($field)*)],
        }
        impl $name {
            /// All fields in declaration order (the padding is zero).
            #[allow(clippy::too_many_arguments, dead_code)]
            pub const fn from_fields($($field: $ty),*) -> Self {
                Self { $($field,)* _pad: [0; $crate::gpu_struct_pad!(words $($field)*)] }
            }
        }
        impl $crate::gpu::GpuStruct for $name {
            const WGSL: &'static str = concat!(
                "struct ", stringify!($name), " {\n",
                $( "  ", stringify!($field), ": ", $crate::wgsl_scalar!($ty), ",\n", )*
                $crate::gpu_struct_pad!(wgsl $($field)*),
                "}\n"
            );
        }
        const _: () = assert!(
            ::std::mem::size_of::<$name>() % 16 == 0,
            "gpu_struct sizes must be a multiple of 16 bytes"
        );
    };
}

/// A WGSL source file from `shaders/` and the generated struct declarations it uses.
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    /// Name (the file stem); also the cache key.
    pub name: &'static str,
    /// The file's text (`include_str!`).
    pub source: &'static str,
    /// WGSL text prepended to the source: struct declarations from [`GpuStruct::WGSL`] and shared
    /// helpers such as [`COMMON_WGSL`].
    pub prelude: &'static [&'static str],
    /// Textual specialisations applied to `source` (placeholder, replacement), e.g. the scalar
    /// type of an operand. Variants need distinct names (the pipeline cache key).
    pub specialise: &'static [(&'static str, &'static str)],
    /// Prepend `enable f16;` (the device must have `SHADER_F16`).
    pub f16: bool,
}

impl Shader {
    /// The complete WGSL text handed to the compiler.
    pub fn full_source(&self) -> String {
        let mut s = String::new();
        if self.f16 {
            s.push_str("enable f16;\n");
        }
        for d in self.prelude {
            s.push_str(d);
        }
        let mut body = self.source.to_string();
        for (from, to) in self.specialise {
            body = body.replace(from, to);
        }
        s.push_str(&body);
        s
    }
}

impl GpuContext {
    /// The compute pipeline for `shader`'s entry point `entry`, compiled once and cached.
    pub fn pipeline(&self, shader: &Shader, entry: &str) -> Result<Arc<wgpu::ComputePipeline>> {
        let key = (shader.name.to_string(), entry.to_string());
        if let Some(p) = self
            .pipelines
            .lock()
            .ok()
            .and_then(|m| m.get(&key).cloned())
        {
            return Ok(p);
        }
        let label = format!("{}::{}", shader.name, entry);
        let pipeline = self.scoped(&label, || {
            let module = self
                .device
                .create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(shader.name),
                    source: wgpu::ShaderSource::Wgsl(shader.full_source().into()),
                });
            self.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(&label),
                    layout: None,
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    cache: None,
                })
        })?;
        let p = Arc::new(pipeline);
        if let Ok(mut m) = self.pipelines.lock() {
            m.insert(key, p.clone());
        }
        Ok(p)
    }
}

/// Number of workgroups to cover `n` items with groups of `size`.
pub fn groups(n: u32, size: u32) -> u32 {
    n.div_ceil(size).max(1)
}

/// One recorded compute dispatch: built at construction, replayed every frame.
#[derive(Clone, Debug)]
pub struct Dispatch {
    /// Name shown in timings.
    pub label: &'static str,
    /// Pipeline (from the cache).
    pub pipeline: Arc<wgpu::ComputePipeline>,
    /// Bind group over pool slices.
    pub bind_group: wgpu::BindGroup,
    /// Workgroup counts.
    pub workgroups: [u32; 3],
}

/// Per-pass GPU timing with timestamp queries; declared on the pool builder so its resolve target
/// is a pool tensor.
pub struct GpuTimer {
    set: wgpu::QuerySet,
    capacity: u32,
    tensor: TensorId,
    period_ns: f32,
}

/// Declaration of a [`GpuTimer`] before the pool exists.
pub struct GpuTimerDecl {
    capacity: u32,
    tensor: TensorId,
}

impl GpuTimerDecl {
    /// Reserves room for `passes` timed passes on `g` (the resolved ticks and their read-back
    /// room), or returns `None` if the adapter has no timestamp queries.
    pub fn declare(ctx: &GpuContext, g: &mut crate::gpu::Graph, passes: u32) -> Option<Self> {
        if !ctx.has_timestamps() || passes == 0 {
            return None;
        }
        let bytes = passes as u64 * 16;
        let tensor = g
            .pool_builder()
            .activation("timestamps", bytes, 0, crate::gpu::pool::FOREVER);
        g.read_back(&[tensor]);
        Some(Self {
            capacity: passes,
            tensor,
        })
    }

    /// Creates the query set.
    pub fn build(self, ctx: &GpuContext) -> Result<GpuTimer> {
        let set = ctx.scoped("timestamp query set", || {
            ctx.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("tinynav timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: self.capacity * 2,
            })
        })?;
        Ok(GpuTimer {
            set,
            capacity: self.capacity,
            tensor: self.tensor,
            period_ns: ctx.queue.get_timestamp_period(),
        })
    }
}

impl GpuTimer {
    /// The pool tensor holding resolved ticks (copy it to the read-back buffer).
    pub fn tensor(&self) -> TensorId {
        self.tensor
    }

    /// Converts resolved ticks (read back from [`GpuTimer::tensor`]) into milliseconds per pass.
    pub fn millis(&self, bytes: &[u8], passes: usize) -> Vec<f64> {
        let ticks: &[u64] = bytemuck::cast_slice(&bytes[..passes.min(self.capacity as usize) * 16]);
        ticks
            .chunks_exact(2)
            .map(|t| t[1].saturating_sub(t[0]) as f64 * self.period_ns as f64 * 1e-6)
            .collect()
    }
}

/// Records `dispatches` in order. Without a timer they share one compute pass; with one, each gets
/// its own pass with begin/end timestamps, and the resolve into the pool is recorded at the end.
pub fn record(
    enc: &mut wgpu::CommandEncoder,
    pool: &Pool,
    dispatches: &[Dispatch],
    timer: Option<&GpuTimer>,
) -> Result<()> {
    match timer {
        None => {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("tinynav"),
                timestamp_writes: None,
            });
            for d in dispatches {
                pass.set_pipeline(&d.pipeline);
                pass.set_bind_group(0, &d.bind_group, &[]);
                pass.dispatch_workgroups(d.workgroups[0], d.workgroups[1], d.workgroups[2]);
            }
        }
        Some(t) => {
            if dispatches.len() as u32 > t.capacity {
                return Err(Error::Pool(format!(
                    "{} timed passes but the timer holds {}",
                    dispatches.len(),
                    t.capacity
                )));
            }
            for (i, d) in dispatches.iter().enumerate() {
                let i = i as u32;
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(d.label),
                    timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                        query_set: &t.set,
                        beginning_of_pass_write_index: Some(2 * i),
                        end_of_pass_write_index: Some(2 * i + 1),
                    }),
                });
                pass.set_pipeline(&d.pipeline);
                pass.set_bind_group(0, &d.bind_group, &[]);
                pass.dispatch_workgroups(d.workgroups[0], d.workgroups[1], d.workgroups[2]);
            }
            pool.resolve_queries(enc, &t.set, 2 * dispatches.len() as u32, t.tensor);
        }
    }
    Ok(())
}

/// Exact-GELU helpers (`erf_approx`, `gelu`) shared by the matmul, conv and heads shaders.
pub const GELU_WGSL: &str = include_str!("../../shaders/gelu.wgsl");

/// Number of 64-wide workgroups for `n` one-per-item invocations, folded into y past the 65535
/// x limit (kernels index `gid.x + gid.y * 65535 * 64`).
pub fn flat_groups(n: u32) -> [u32; 3] {
    let g = n.div_ceil(64).max(1);
    if g <= 65535 {
        [g, 1, 1]
    } else {
        [65535, g.div_ceil(65535), 1]
    }
}

/// Finiteness by bit pattern (`is_finite_bits`, `F32_INF_BITS`, `F32_NAN_BITS`), for shaders
/// without a grid.
pub const FINITE_WGSL: &str = include_str!("../../shaders/finite.wgsl");

/// Helpers shared by several shaders: [`FINITE_WGSL`] and the grid cell lookup. Requires
/// `GridParams` in the prelude before it.
pub const COMMON_WGSL: &str = concat!(
    include_str!("../../shaders/finite.wgsl"),
    include_str!("../../shaders/common.wgsl")
);

/// What [`submit_and_read`] brings back.
pub struct Readout {
    /// Bytes of each requested tensor, in request order.
    pub outputs: Vec<Vec<u8>>,
    /// Milliseconds per dispatch when a timer was given.
    pub pass_ms: Vec<f64>,
    /// The requested tensors, in request order (for [`Readout::get`]).
    ids: Vec<TensorId>,
}

impl Readout {
    /// The bytes read back for tensor `id` (the whole region, which may be longer than asked).
    pub fn bytes(&self, id: TensorId) -> Result<&[u8]> {
        self.ids
            .iter()
            .position(|&i| i == id)
            .map(|k| self.outputs[k].as_slice())
            .ok_or_else(|| Error::Pool(format!("tensor {id:?} was not read back")))
    }

    /// Tensor `id` read back as `T`s (by the tensor, not by its place in the request).
    pub fn get<T: bytemuck::Pod>(&self, id: TensorId) -> Result<Vec<T>> {
        let b = self.bytes(id)?;
        if !b.len().is_multiple_of(std::mem::size_of::<T>()) {
            return Err(Error::Pool(format!(
                "tensor {id:?}: {} bytes is not a whole number of {}-byte values",
                b.len(),
                std::mem::size_of::<T>()
            )));
        }
        Ok(bytemuck::pod_collect_to_vec(b))
    }
}

/// A standalone kernel's run: `dispatch` alone (the inputs already written), one submission, the
/// `output` tensor read back as `T`s.
pub fn dispatch_and_read<T: bytemuck::Pod>(
    ctx: &GpuContext,
    pool: &Pool,
    dispatch: &Dispatch,
    output: TensorId,
) -> Result<Vec<T>> {
    let out = submit_and_read(
        ctx,
        pool,
        |_| {},
        std::slice::from_ref(dispatch),
        None,
        &[output],
    )?;
    Ok(bytemuck::cast_slice(&out.outputs[0]).to_vec())
}

/// Records `pre` (clears, copies), then `dispatches`, then copies `outputs` (and the timer's
/// ticks) to the read-back buffer; submits **once** and maps **once**.
pub fn submit_and_read(
    ctx: &GpuContext,
    pool: &Pool,
    pre: impl FnOnce(&mut wgpu::CommandEncoder),
    dispatches: &[Dispatch],
    timer: Option<&GpuTimer>,
    outputs: &[TensorId],
) -> Result<Readout> {
    let mut ids = outputs.to_vec();
    if let Some(t) = timer {
        ids.push(t.tensor());
    }
    let (ranges, len) = ctx.scoped("record and submit", || -> Result<_> {
        let mut enc = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("tinynav frame"),
            });
        pre(&mut enc);
        record(&mut enc, pool, dispatches, timer)?;
        let ranges = pool.copy_to_readback(&mut enc, &ids)?;
        ctx.queue.submit(Some(enc.finish()));
        let len = ranges.last().map_or(0, |r| r.end);
        Ok((ranges, len))
    })??;
    let bytes = pool.read_back(ctx, len)?;
    let mut outs: Vec<Vec<u8>> = ranges.iter().map(|r| bytes[r.clone()].to_vec()).collect();
    let pass_ms = match timer {
        Some(t) => {
            let tb = outs.pop().unwrap_or_default();
            t.millis(&tb, dispatches.len())
        }
        None => Vec::new(),
    };
    Ok(Readout {
        outputs: outs,
        pass_ms,
        ids: outputs.to_vec(),
    })
}

/// Wall time of `iters` frames of `dispatches`, each submitted on its own and waited for (what
/// benches report for GPU kernels: includes submission and synchronisation, not read-back).
pub fn time_dispatches(
    ctx: &GpuContext,
    dispatches: &[Dispatch],
    pool: &Pool,
    iters: u64,
) -> Result<std::time::Duration> {
    let start = std::time::Instant::now();
    for _ in 0..iters {
        let mut enc = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("bench"),
            });
        record(&mut enc, pool, dispatches, None)?;
        ctx.queue.submit(Some(enc.finish()));
        ctx.wait()?;
    }
    Ok(start.elapsed())
}
