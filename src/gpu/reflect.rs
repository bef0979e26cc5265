//! Kernels with their bindings read from the WGSL: a [`Kernel`] is a compute entry point's
//! pipeline plus the names, binding numbers, kinds (uniform, read-only or read-write storage) and
//! minimum sizes of the resources that entry point uses, found by naga reflection (naga is
//! wgpu's own shader compiler). Dispatches bind by name —
//! `kernel.dispatch(ctx).storage("sq", pool.binding(t.sq))` — and [`KernelDispatch::build`]
//! refuses an unknown name, a kind mismatch, a buffer smaller than the WGSL type, a binding given
//! twice, and a used binding left out, naming the kernel and the binding. No binding number is
//! written in Rust.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use wgpu::naga;

use crate::error::{Error, Result};
use crate::gpu::{Dispatch, GpuContext, Shader};

/// What a binding is in the WGSL.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BindingKind {
    /// `var<uniform>`.
    Uniform,
    /// `var<storage, read>`.
    StorageRead,
    /// `var<storage, read_write>`.
    StorageReadWrite,
}

/// One resource an entry point uses, as its WGSL declares it (group 0).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BindingInfo {
    /// The variable's name.
    pub name: String,
    /// `@binding(n)`.
    pub binding: u32,
    /// Uniform or storage, and the storage access.
    pub kind: BindingKind,
    /// The smallest buffer the type fits in (bytes; one element for a runtime-sized array).
    pub min_size: u64,
    /// Whether the entry point's code stores to it (plain or atomic). The pool's bindings are all
    /// `read_write` (one buffer bound many times per dispatch), so this, not the declared access,
    /// says whether a kernel only reads a tensor.
    pub writes: bool,
}

/// Every compute entry point's bindings, by entry name.
type EntryBindings = HashMap<String, Arc<[BindingInfo]>>;

/// The bindings of `entry` in `shader` (group 0, by binding number): the resources the entry
/// point's call graph reads or writes. A shader is parsed and reflected once, for all its entry
/// points, and cached by name (as its pipelines are).
pub fn entry_bindings(shader: &Shader, entry: &str) -> Result<Arc<[BindingInfo]>> {
    static CACHE: OnceLock<Mutex<HashMap<&'static str, Arc<EntryBindings>>>> = OnceLock::new();
    let cache = CACHE.get_or_init(Default::default);
    let cached = cache.lock().ok().and_then(|m| m.get(shader.name).cloned());
    let all = match cached {
        Some(all) => all,
        None => {
            let all = Arc::new(reflect(shader)?);
            if let Ok(mut m) = cache.lock() {
                m.insert(shader.name, all.clone());
            }
            all
        }
    };
    all.get(entry).cloned().ok_or_else(|| Error::Validation {
        context: format!("reflecting {}::{entry}", shader.name),
        message: "no compute entry point of this name".into(),
    })
}

fn reflect(shader: &Shader) -> Result<EntryBindings> {
    let err = |reason: String| Error::Validation {
        context: format!("reflecting {}", shader.name),
        message: reason,
    };
    let module = naga::front::wgsl::parse_str(&shader.full_source())
        .map_err(|e| err(format!("WGSL does not parse: {e}")))?;
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| err(format!("WGSL does not validate: {e:?}")))?;
    let gctx = module.to_ctx();
    let mut all = EntryBindings::new();
    for (index, ep) in module.entry_points.iter().enumerate() {
        if ep.stage != naga::ShaderStage::Compute {
            continue;
        }
        let err = |reason: String| err(format!("{}: {reason}", ep.name));
        let uses = info.get_entry_point(index);
        let mut out = Vec::new();
        for (h, var) in module.global_variables.iter() {
            let Some(rb) = &var.binding else { continue };
            if uses[h].is_empty() {
                continue;
            }
            let name = var.name.clone().unwrap_or_default();
            if rb.group != 0 {
                return Err(err(format!(
                    "binding {name} is in group {}: kernels bind group 0 only",
                    rb.group
                )));
            }
            let kind = match var.space {
                naga::AddressSpace::Uniform => BindingKind::Uniform,
                naga::AddressSpace::Storage { access } => {
                    if access.contains(naga::StorageAccess::STORE) {
                        BindingKind::StorageReadWrite
                    } else {
                        BindingKind::StorageRead
                    }
                }
                other => {
                    return Err(err(format!(
                        "binding {name} is in address space {other:?}: kernels take buffers only"
                    )));
                }
            };
            let min_size = module.types[var.ty].inner.size(gctx) as u64;
            let writes =
                uses[h].intersects(naga::valid::GlobalUse::WRITE | naga::valid::GlobalUse::ATOMIC);
            out.push(BindingInfo {
                name,
                binding: rb.binding,
                kind,
                min_size,
                writes,
            });
        }
        out.sort_by_key(|b| b.binding);
        all.insert(ep.name.clone(), out.into());
    }
    Ok(all)
}

/// A compute entry point: its cached pipeline and reflected bindings.
#[derive(Clone, Debug)]
pub struct Kernel {
    /// `shader::entry`, for errors.
    name: String,
    /// The entry point's name (shown in timings).
    pub entry: &'static str,
    /// The pipeline (from the context's cache).
    pub pipeline: Arc<wgpu::ComputePipeline>,
    /// The resources the entry point uses.
    pub bindings: Arc<[BindingInfo]>,
}

impl GpuContext {
    /// The kernel for `shader`'s entry point `entry`: pipeline (compiled once) and bindings
    /// (reflected once).
    pub fn kernel(&self, shader: &Shader, entry: &'static str) -> Result<Kernel> {
        Ok(Kernel {
            name: format!("{}::{entry}", shader.name),
            entry,
            pipeline: self.pipeline(shader, entry)?,
            bindings: entry_bindings(shader, entry)?,
        })
    }
}

impl Kernel {
    /// True when the entry point uses the binding `name` (kernels whose entry points share one
    /// WGSL file bind what each uses).
    pub fn uses(&self, name: &str) -> bool {
        self.bindings.iter().any(|b| b.name == name)
    }

    /// Starts a dispatch of this kernel: bind its resources by name, then
    /// [`KernelDispatch::build`].
    pub fn dispatch<'a>(&self, ctx: &'a GpuContext) -> KernelDispatch<'a> {
        KernelDispatch {
            ctx,
            kernel: self.clone(),
            label: self.entry,
            entries: Vec::with_capacity(self.bindings.len()),
            error: None,
        }
    }
}

/// A dispatch being bound (see [`Kernel::dispatch`]); the first wrong binding is kept and
/// returned by [`KernelDispatch::build`].
pub struct KernelDispatch<'a> {
    ctx: &'a GpuContext,
    kernel: Kernel,
    label: &'static str,
    entries: Vec<wgpu::BindGroupEntry<'a>>,
    error: Option<Error>,
}

impl<'a> KernelDispatch<'a> {
    /// The name shown in timings (default: the entry point's).
    pub fn label(mut self, label: &'static str) -> Self {
        self.label = label;
        self
    }

    /// Binds a storage buffer (`var<storage, …>`) by its WGSL name.
    pub fn storage(self, name: &str, resource: wgpu::BindingResource<'a>) -> Self {
        self.bind(name, resource, false)
    }

    /// Binds a uniform buffer (`var<uniform>`) by its WGSL name.
    pub fn uniform(self, name: &str, resource: wgpu::BindingResource<'a>) -> Self {
        self.bind(name, resource, true)
    }

    fn bind(mut self, name: &str, resource: wgpu::BindingResource<'a>, uniform: bool) -> Self {
        if self.error.is_some() {
            return self;
        }
        match self.check(name, &resource, uniform) {
            Ok(binding) => self
                .entries
                .push(wgpu::BindGroupEntry { binding, resource }),
            Err(e) => self.error = Some(e),
        }
        self
    }

    fn check(
        &self,
        name: &str,
        resource: &wgpu::BindingResource<'_>,
        uniform: bool,
    ) -> Result<u32> {
        let k = &self.kernel;
        let fail = |reason: String| Err(Error::Pool(format!("kernel {}: {reason}", k.name)));
        let Some(b) = k.bindings.iter().find(|b| b.name == name) else {
            let known: Vec<&str> = k.bindings.iter().map(|b| b.name.as_str()).collect();
            return fail(format!(
                "no binding `{name}` is used by this entry point (it uses {known:?})"
            ));
        };
        if (b.kind == BindingKind::Uniform) != uniform {
            return fail(format!(
                "`{name}` is {:?} in the WGSL but was bound as {}",
                b.kind,
                if uniform { "a uniform" } else { "storage" }
            ));
        }
        if self.entries.iter().any(|e| e.binding == b.binding) {
            return fail(format!("`{name}` is bound twice"));
        }
        if let wgpu::BindingResource::Buffer(buf) = resource
            && let Some(size) = buf.size
            && size.get() < b.min_size
        {
            return fail(format!(
                "`{name}` needs at least {} bytes, the buffer has {}",
                b.min_size, size
            ));
        }
        Ok(b.binding)
    }

    /// The dispatch over `workgroups`, once every binding the entry point uses is bound.
    pub fn build(self, workgroups: [u32; 3]) -> Result<Dispatch> {
        if let Some(e) = self.error {
            return Err(e);
        }
        let k = &self.kernel;
        let missing: Vec<&str> = k
            .bindings
            .iter()
            .filter(|b| !self.entries.iter().any(|e| e.binding == b.binding))
            .map(|b| b.name.as_str())
            .collect();
        if !missing.is_empty() {
            return Err(Error::Pool(format!(
                "kernel {}: bindings {missing:?} are not bound",
                k.name
            )));
        }
        let bind_group = self.ctx.scoped(&k.name, || {
            self.ctx
                .device
                .create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some(&k.name),
                    layout: &k.pipeline.get_bind_group_layout(0),
                    entries: &self.entries,
                })
        })?;
        Ok(Dispatch {
            label: self.label,
            pipeline: k.pipeline.clone(),
            bind_group,
            workgroups,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOY: Shader = Shader {
        name: "reflect_toy",
        source: "struct P { n: u32, _a: u32, _b: u32, _c: u32 }\n\
                 @group(0) @binding(0) var<uniform> p: P;\n\
                 @group(0) @binding(3) var<storage, read> src: array<f32>;\n\
                 @group(0) @binding(1) var<storage, read_write> dst: array<vec2<f32>>;\n\
                 @group(0) @binding(2) var<storage, read_write> unused: array<u32>;\n\
                 fn load(i: u32) -> f32 { return src[i]; }\n\
                 @compute @workgroup_size(64) fn copy(@builtin(global_invocation_id) g: vec3<u32>) {\n\
                   if g.x < p.n { dst[g.x] = vec2<f32>(load(g.x), 0.0); }\n\
                 }\n",
        prelude: &[],
        specialise: &[],
        f16: false,
    };

    #[test]
    fn reflection_finds_the_bindings_an_entry_point_uses() {
        let b = entry_bindings(&TOY, "copy").unwrap();
        let got: Vec<(&str, u32, BindingKind, u64, bool)> = b
            .iter()
            .map(|b| (b.name.as_str(), b.binding, b.kind, b.min_size, b.writes))
            .collect();
        // `unused` is declared but not used by `copy`; `src` is used through a helper.
        assert_eq!(
            got,
            [
                ("p", 0, BindingKind::Uniform, 16, false),
                ("dst", 1, BindingKind::StorageReadWrite, 8, true),
                ("src", 3, BindingKind::StorageRead, 4, false),
            ]
        );
        assert!(entry_bindings(&TOY, "nope").is_err());
    }
}
