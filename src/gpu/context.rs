//! GPU context: adapter choice, device with the limits tinynav needs, and error capture.
//!
//! wgpu reports validation errors asynchronously and, by default, panics on uncaptured ones. A robot
//! app cannot afford that, so every fallible GPU operation runs inside [`GpuContext::scoped`] (error
//! scopes for validation and out-of-memory) and an uncaptured-error handler and a device-lost callback
//! store what they see; [`GpuContext::check`] turns it into an [`Error`].

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};

type PipelineMap = Mutex<HashMap<(String, String), Arc<wgpu::ComputePipeline>>>;

/// How to pick the adapter. [`ContextOptions::from_env`] reads `WGPU_BACKEND`, `WGPU_ADAPTER_NAME`
/// and `WGPU_POWER_PREF` the way wgpu's own tools do.
#[derive(Debug, Clone, Default)]
pub struct ContextOptions {
    /// Backends to search; `None` = all compiled in.
    pub backends: Option<wgpu::Backends>,
    /// Case-insensitive substring the adapter name must contain.
    pub adapter_name: Option<String>,
    /// Request `SHADER_F16` when the adapter has it.
    pub want_f16: bool,
}

impl ContextOptions {
    /// Options from the standard wgpu environment variables; f16 requested when available.
    pub fn from_env() -> Self {
        Self {
            backends: wgpu::Backends::from_env(),
            adapter_name: std::env::var("WGPU_ADAPTER_NAME")
                .ok()
                .filter(|s| !s.is_empty()),
            want_f16: true,
        }
    }
}

/// The device, its queue and what the adapter can do. Shared by every stage (wrap in `Arc`).
pub struct GpuContext {
    /// The wgpu device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    features: wgpu::Features,
    limits: wgpu::Limits,
    errors: Arc<Mutex<Vec<String>>>,
    lost: Arc<Mutex<Option<String>>>,
    buffers_created: AtomicU64,
    pub(crate) pipelines: PipelineMap,
}

/// Rank used to prefer real GPUs over software ones.
fn device_rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

impl GpuContext {
    /// A context from the environment (see [`ContextOptions::from_env`]).
    pub fn new() -> Result<Self> {
        Self::with_options(&ContextOptions::from_env())
    }

    /// A context with explicit options. Prefers discrete > integrated > virtual > CPU (lavapipe)
    /// adapters; fails with [`Error::NoAdapter`] when none matches.
    pub fn with_options(opts: &ContextOptions) -> Result<Self> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        if let Some(b) = opts.backends {
            desc.backends = b;
        }
        let backends = desc.backends;
        if backends.is_empty() {
            // wgpu parses an unknown WGPU_BACKEND to the empty set ("Backends(0x0)").
            return Err(Error::config(
                "WGPU_BACKEND",
                format!(
                    "{:?} names no backend: use vulkan, metal, dx12 or gl (comma-separated), or \
                     unset it",
                    std::env::var("WGPU_BACKEND").unwrap_or_default()
                ),
            ));
        }
        let instance = wgpu::Instance::new(desc);
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        let filter = opts.adapter_name.as_ref().map(|s| s.to_lowercase());
        let tried: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?}, {:?})", i.name, i.device_type, i.backend)
            })
            .collect();
        let adapter = adapters
            .into_iter()
            .filter(|a| {
                filter
                    .as_ref()
                    .is_none_or(|f| a.get_info().name.to_lowercase().contains(f))
            })
            .min_by_key(|a| device_rank(a.get_info().device_type))
            .ok_or_else(|| Error::NoAdapter {
                backends: format!("{backends:?}"),
                filter: opts.adapter_name.clone(),
                tried: tried.join(", "),
            })?;

        let info = adapter.get_info();
        let have = adapter.limits();
        let mut features = wgpu::Features::empty();
        let af = adapter.features();
        if af.contains(wgpu::Features::TIMESTAMP_QUERY) {
            features |= wgpu::Features::TIMESTAMP_QUERY;
        }
        if opts.want_f16 && af.contains(wgpu::Features::SHADER_F16) {
            features |= wgpu::Features::SHADER_F16;
        }
        // Ask for what the adapter has on the limits that matter for big compute buffers; keep the
        // rest at the portable defaults so behaviour does not drift between adapters.
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: have.max_storage_buffer_binding_size,
            max_buffer_size: have.max_buffer_size,
            max_storage_buffers_per_shader_stage: have.max_storage_buffers_per_shader_stage,
            max_compute_workgroup_storage_size: have.max_compute_workgroup_storage_size,
            max_compute_invocations_per_workgroup: have.max_compute_invocations_per_workgroup,
            max_compute_workgroup_size_x: have.max_compute_workgroup_size_x,
            max_compute_workgroup_size_y: have.max_compute_workgroup_size_y,
            max_compute_workgroup_size_z: have.max_compute_workgroup_size_z,
            max_compute_workgroups_per_dimension: have.max_compute_workgroups_per_dimension,
            ..wgpu::Limits::default()
        };
        let min_storage = 8u64;
        if (limits.max_storage_buffers_per_shader_stage as u64) < min_storage {
            return Err(Error::Limit {
                limit: "max_storage_buffers_per_shader_stage",
                have: limits.max_storage_buffers_per_shader_stage as u64,
                need: min_storage,
            });
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("tinynav"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| Error::RequestDevice(e.to_string()))?;

        let errors = Arc::new(Mutex::new(Vec::new()));
        let lost = Arc::new(Mutex::new(None));
        {
            let errors = errors.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut v) = errors.lock() {
                    v.push(e.to_string());
                }
            }));
            let lost = lost.clone();
            device.set_device_lost_callback(move |reason, msg| {
                if let Ok(mut l) = lost.lock() {
                    *l = Some(format!("{reason:?}: {msg}"));
                }
            });
        }
        Ok(Self {
            device,
            queue,
            info,
            features,
            limits,
            errors,
            lost,
            buffers_created: AtomicU64::new(0),
            pipelines: Mutex::new(HashMap::new()),
        })
    }

    /// The chosen adapter.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// One line naming the adapter, its type, backend and driver.
    pub fn describe(&self) -> String {
        let i = &self.info;
        format!(
            "{} ({:?}, {:?}, driver {} {})",
            i.name, i.device_type, i.backend, i.driver, i.driver_info
        )
    }

    /// True for software adapters such as lavapipe.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Limits the device was created with.
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// Whether per-pass GPU timing is available.
    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Whether f16 shaders are enabled on this device.
    pub fn has_f16(&self) -> bool {
        self.features.contains(wgpu::Features::SHADER_F16)
    }

    /// Creates a buffer and counts it, so tests can show that nothing is allocated per frame.
    pub fn create_buffer(&self, desc: &wgpu::BufferDescriptor<'_>) -> wgpu::Buffer {
        self.buffers_created.fetch_add(1, Ordering::Relaxed);
        self.device.create_buffer(desc)
    }

    /// How many buffers were created through this context so far.
    pub fn buffers_created(&self) -> u64 {
        self.buffers_created.load(Ordering::Relaxed)
    }

    /// Runs `f` inside validation and out-of-memory error scopes and reports what they caught.
    pub fn scoped<T>(&self, context: &str, f: impl FnOnce() -> T) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(val.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = v {
            return Err(Error::Validation {
                context: context.to_string(),
                message: e.to_string(),
            });
        }
        if o.is_some() {
            return Err(Error::OutOfMemory(context.to_string()));
        }
        self.check()?;
        Ok(out)
    }

    /// Reports device loss or any uncaptured error seen so far.
    pub fn check(&self) -> Result<()> {
        if let Some(l) = self.lost.lock().ok().and_then(|l| l.clone()) {
            return Err(Error::DeviceLost(l));
        }
        if let Ok(mut v) = self.errors.lock()
            && !v.is_empty()
        {
            let msg = v.join("; ");
            v.clear();
            return Err(Error::Validation {
                context: "uncaptured".into(),
                message: msg,
            });
        }
        Ok(())
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Readback(e.to_string()))?;
        self.check()
    }
}
