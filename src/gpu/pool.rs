//! The buffer pool: every tensor of every stage is a slice of one large storage buffer.
//!
//! Stages *declare* what they need on a [`PoolBuilder`] at construction: persistent tensors (weights,
//! tables, outputs kept across frames) and activations with a lifetime in *steps* (the order of the
//! dispatches that touch them). [`PoolBuilder::build`] places persistent tensors first, then plans
//! the activation region greedily by size (largest first, lowest offset that does not overlap a
//! tensor whose lifetime overlaps), and creates the device buffers once. Nothing is allocated per frame.
//!
//! Device buffers created: the storage chunk(s) (one unless `max_buffer_size` forces more), one
//! uniform buffer (WebGPU forbids binding a buffer as uniform and as writable storage in the same
//! dispatch, so parameters cannot live in the storage chunk), and one mappable read-back buffer
//! (`MAP_READ` cannot be combined with `STORAGE`).

use std::fmt;

use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// Handle to a tensor (a byte range) in the pool.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TensorId(u32);

/// Handle to a uniform slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct UniformId(u32);

/// Lifetime used for tensors that must survive the whole frame (outputs read back, or kept).
pub const FOREVER: u32 = u32::MAX;

/// Which part of the pool a tensor lives in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Region {
    /// Written once at construction (weights, look-up tables).
    Persistent,
    /// Planned by lifetime; may share bytes with tensors whose lifetimes do not overlap.
    Activation,
}

#[derive(Clone, Debug)]
struct Request {
    name: String,
    bytes: u64,
    region: Region,
    first: u32,
    last: u32,
}

/// Collects tensor requests; see the module docs.
#[derive(Debug, Default)]
pub struct PoolBuilder {
    reqs: Vec<Request>,
    uniforms: Vec<(String, u64)>,
    readback: u64,
    step: u32,
    no_reuse: bool,
}

/// Where a tensor ended up.
#[derive(Clone, Debug)]
pub struct Slot {
    /// Tensor name (for reports and errors).
    pub name: String,
    /// Index of the storage chunk.
    pub chunk: usize,
    /// Byte offset in the chunk (aligned to the adapter's storage offset alignment).
    pub offset: u64,
    /// Requested size in bytes.
    pub bytes: u64,
    /// Region.
    pub region: Region,
}

/// Bytes per region, as planned.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct MemoryReport {
    /// Persistent tensors (weights, tables).
    pub persistent_bytes: u64,
    /// Planned activation region (its peak; the bytes actually reserved).
    pub activation_bytes: u64,
    /// What activations would take without reuse.
    pub activation_unshared_bytes: u64,
    /// Uniform buffer.
    pub uniform_bytes: u64,
    /// Read-back buffer.
    pub readback_bytes: u64,
    /// Number of storage chunks.
    pub chunks: usize,
    /// Number of tensors.
    pub tensors: usize,
}

impl MemoryReport {
    /// Everything the pool holds on the device.
    pub fn total_bytes(&self) -> u64 {
        self.persistent_bytes + self.activation_bytes + self.uniform_bytes + self.readback_bytes
    }
}

impl fmt::Display for MemoryReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kib = |b: u64| b as f64 / 1024.0;
        write!(
            f,
            "pool: {} tensors in {} chunk(s); persistent {:.1} KiB, activations {:.1} KiB \
             (unshared {:.1} KiB), uniforms {:.1} KiB, read-back {:.1} KiB, total {:.1} KiB",
            self.tensors,
            self.chunks,
            kib(self.persistent_bytes),
            kib(self.activation_bytes),
            kib(self.activation_unshared_bytes),
            kib(self.uniform_bytes),
            kib(self.readback_bytes),
            kib(self.total_bytes())
        )
    }
}

fn align_up(x: u64, a: u64) -> u64 {
    x.div_ceil(a) * a
}

impl PoolBuilder {
    /// An empty builder. `TINYNAV_POOL_NO_REUSE=1` disables activation sharing (a debug switch for
    /// suspected aliasing bugs).
    pub fn new() -> Self {
        Self {
            no_reuse: std::env::var("TINYNAV_POOL_NO_REUSE").is_ok_and(|v| v == "1"),
            ..Default::default()
        }
    }

    /// Disables (or enables) activation sharing.
    pub fn set_no_reuse(&mut self, no_reuse: bool) {
        self.no_reuse = no_reuse;
    }

    /// Returns a fresh step index. Stages call it once per dispatch, in recording order, and use
    /// the indices as activation lifetimes.
    pub fn step(&mut self) -> u32 {
        let s = self.step;
        self.step += 1;
        s
    }

    /// Declares a persistent tensor of `bytes` bytes.
    pub fn persistent(&mut self, name: impl Into<String>, bytes: u64) -> TensorId {
        self.push(name.into(), bytes, Region::Persistent, 0, FOREVER)
    }

    /// Declares an activation alive from step `first` to step `last` inclusive ([`FOREVER`] for
    /// frame outputs).
    pub fn activation(
        &mut self,
        name: impl Into<String>,
        bytes: u64,
        first: u32,
        last: u32,
    ) -> TensorId {
        self.push(
            name.into(),
            bytes,
            Region::Activation,
            first,
            last.max(first),
        )
    }

    /// Declares a tensor the host writes before each frame's submission and that stays alive until
    /// step `last` — alive from step 0, so nothing recorded earlier in the frame may share it.
    pub fn input(&mut self, name: impl Into<String>, bytes: u64, last: u32) -> TensorId {
        self.activation(name, bytes, 0, last)
    }

    /// An activation whose lifetime its uses will give ([`PoolBuilder::touch`]): the kernel
    /// graph's tensors. Until touched it spans no step.
    pub(crate) fn activation_from_uses(&mut self, name: String, bytes: u64, last: u32) -> TensorId {
        self.push(name, bytes, Region::Activation, u32::MAX, last)
    }

    /// Widens a tensor's lifetime to include `step` (a dispatch at `step` uses it).
    pub(crate) fn touch(&mut self, id: TensorId, step: u32) {
        if let Some(r) = self.reqs.get_mut(id.0 as usize)
            && r.region == Region::Activation
        {
            r.first = r.first.min(step);
            r.last = r.last.max(step);
        }
    }

    /// The tensor's lifetime (first, last step) as declared or widened so far.
    #[cfg(test)]
    pub(crate) fn lifetime(&self, id: TensorId) -> (u32, u32) {
        let r = &self.reqs[id.0 as usize];
        (r.first, r.last)
    }

    /// The tensor's size in bytes as declared.
    pub(crate) fn bytes(&self, id: TensorId) -> Option<u64> {
        self.reqs.get(id.0 as usize).map(|r| r.bytes)
    }

    /// The tensor's name as declared.
    pub(crate) fn name(&self, id: TensorId) -> Option<&str> {
        self.reqs.get(id.0 as usize).map(|r| r.name.as_str())
    }

    /// Extends a declared activation's lifetime to at least step `last` (a later stage reads it).
    pub fn extend_to(&mut self, id: TensorId, last: u32) {
        if let Some(r) = self.reqs.get_mut(id.0 as usize) {
            r.last = r.last.max(last);
        }
    }

    fn push(
        &mut self,
        name: String,
        bytes: u64,
        region: Region,
        first: u32,
        last: u32,
    ) -> TensorId {
        let id = TensorId(self.reqs.len() as u32);
        self.reqs.push(Request {
            name,
            bytes: bytes.max(4),
            region,
            first,
            last,
        });
        id
    }

    /// Declares a uniform slot for a `T`.
    pub fn uniform<T: bytemuck::Pod>(&mut self, name: impl Into<String>) -> UniformId {
        let id = UniformId(self.uniforms.len() as u32);
        self.uniforms
            .push((name.into(), std::mem::size_of::<T>() as u64));
        id
    }

    /// Makes sure the read-back buffer holds at least `bytes`.
    pub fn readback(&mut self, bytes: u64) {
        self.readback = self.readback.max(bytes);
    }

    /// The layout: persistent tensors bump-allocated into chunks of at most `max_chunk` bytes,
    /// then the activations packed greedily by size into one region (two share bytes when their
    /// step ranges do not overlap), every offset `align`ed.
    fn plan(&self, align: u64, max_chunk: u64) -> Result<Layout> {
        // 1. Persistent tensors: bump allocation, new chunk when one is full.
        let mut slots: Vec<Option<Slot>> = vec![None; self.reqs.len()];
        let mut chunk_sizes: Vec<u64> = vec![0];
        let mut persistent = 0u64;
        for (i, r) in self.reqs.iter().enumerate() {
            if r.region != Region::Persistent {
                continue;
            }
            let mut off = align_up(*chunk_sizes.last().unwrap_or(&0), align);
            if off + r.bytes > max_chunk {
                chunk_sizes.push(0);
                off = 0;
            }
            let c = chunk_sizes.len() - 1;
            chunk_sizes[c] = off + r.bytes;
            persistent += align_up(r.bytes, align);
            slots[i] = Some(Slot {
                name: r.name.clone(),
                chunk: c,
                offset: off,
                bytes: r.bytes,
                region: r.region,
            });
        }
        // 2. Activations: greedy by size within one region.
        let mut order: Vec<usize> = (0..self.reqs.len())
            .filter(|&i| self.reqs[i].region == Region::Activation)
            .collect();
        order.sort_by(|&a, &b| self.reqs[b].bytes.cmp(&self.reqs[a].bytes).then(a.cmp(&b)));
        let mut placed: Vec<(u64, u64, u32, u32)> = Vec::new(); // (offset, end, first, last)
        let mut act_end = 0u64;
        let mut unshared = 0u64;
        let mut act_offsets = vec![0u64; self.reqs.len()];
        for &i in &order {
            let r = &self.reqs[i];
            let size = align_up(r.bytes, align);
            unshared += size;
            let mut conflicts: Vec<(u64, u64)> = placed
                .iter()
                .filter(|p| self.no_reuse || (p.2 <= r.last && r.first <= p.3))
                .map(|p| (p.0, p.1))
                .collect();
            conflicts.sort();
            let mut off = 0u64;
            for (s, e) in conflicts {
                if off + size <= s {
                    break;
                }
                off = off.max(e);
            }
            placed.push((off, off + size, r.first, r.last));
            act_end = act_end.max(off + size);
            act_offsets[i] = off;
        }
        if act_end > 0 {
            let base = align_up(*chunk_sizes.last().unwrap_or(&0), align);
            let (c, base) = if base + act_end > max_chunk {
                chunk_sizes.push(0);
                (chunk_sizes.len() - 1, 0)
            } else {
                (chunk_sizes.len() - 1, base)
            };
            if act_end > max_chunk {
                return Err(Error::Limit {
                    limit: "max_buffer_size",
                    have: max_chunk,
                    need: act_end,
                });
            }
            chunk_sizes[c] = base + act_end;
            for &i in &order {
                let r = &self.reqs[i];
                slots[i] = Some(Slot {
                    name: r.name.clone(),
                    chunk: c,
                    offset: base + act_offsets[i],
                    bytes: r.bytes,
                    region: r.region,
                });
            }
        }
        Ok(Layout {
            slots: slots.into_iter().flatten().collect(),
            chunk_sizes,
            persistent,
            act_end,
            unshared,
        })
    }

    /// Plans the layout and creates the device buffers.
    pub fn build(self, ctx: &GpuContext) -> Result<Pool> {
        let limits = ctx.limits();
        let align = (limits.min_storage_buffer_offset_alignment as u64).max(256);
        let max_binding = limits.max_storage_buffer_binding_size;
        let max_chunk = limits.max_buffer_size.min(1 << 31);
        for r in &self.reqs {
            if r.bytes > max_binding {
                return Err(Error::Limit {
                    limit: "max_storage_buffer_binding_size",
                    have: max_binding,
                    need: r.bytes,
                });
            }
        }
        let Layout {
            slots,
            chunk_sizes,
            persistent,
            act_end,
            unshared,
        } = self.plan(align, max_chunk)?;
        let usage = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_DST
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::QUERY_RESOLVE;
        let chunks = ctx.scoped("pool allocation", || {
            chunk_sizes
                .iter()
                .enumerate()
                .map(|(i, &s)| {
                    ctx.create_buffer(&wgpu::BufferDescriptor {
                        label: Some(&format!("tinynav pool chunk {i}")),
                        size: align_up(s.max(align), align),
                        usage,
                        mapped_at_creation: false,
                    })
                })
                .collect::<Vec<_>>()
        })?;
        let ualign = (limits.min_uniform_buffer_offset_alignment as u64).max(256);
        let mut uniform_slots = Vec::new();
        let mut uoff = 0u64;
        for (name, bytes) in &self.uniforms {
            uniform_slots.push((name.clone(), uoff, *bytes));
            uoff = align_up(uoff + bytes, ualign);
        }
        let uniform_bytes = uoff.max(ualign);
        let readback_bytes = align_up(self.readback.max(256), 256);
        let (uniform, readback) = ctx.scoped("pool allocation", || {
            (
                ctx.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("tinynav uniforms"),
                    size: uniform_bytes,
                    usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                ctx.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("tinynav read-back"),
                    size: readback_bytes,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
            )
        })?;
        let report = MemoryReport {
            persistent_bytes: persistent,
            activation_bytes: act_end,
            activation_unshared_bytes: unshared,
            uniform_bytes,
            readback_bytes,
            chunks: chunks.len(),
            tensors: slots.len(),
        };
        Ok(Pool {
            chunks,
            slots,
            uniform,
            uniform_slots,
            readback,
            readback_bytes,
            report,
        })
    }
}

/// A planned pool: every tensor's slot, the chunks' sizes and the totals of the memory report.
struct Layout {
    slots: Vec<Slot>,
    chunk_sizes: Vec<u64>,
    persistent: u64,
    act_end: u64,
    unshared: u64,
}

/// The built pool. Hands out bindings for tensors and writes/reads their bytes.
pub struct Pool {
    chunks: Vec<wgpu::Buffer>,
    slots: Vec<Slot>,
    uniform: wgpu::Buffer,
    uniform_slots: Vec<(String, u64, u64)>,
    readback: wgpu::Buffer,
    readback_bytes: u64,
    report: MemoryReport,
}

impl Pool {
    /// Where a tensor lives.
    pub fn slot(&self, id: TensorId) -> &Slot {
        &self.slots[id.0 as usize]
    }

    /// All tensors, in declaration order.
    pub fn slots(&self) -> &[Slot] {
        &self.slots
    }

    /// The memory report.
    pub fn report(&self) -> &MemoryReport {
        &self.report
    }

    /// A binding for the tensor's byte range (rounded up to 4 bytes, and to at least 16 so it can
    /// also be viewed as `array<vec4<f32>>`; slots are 256-byte aligned, so this stays inside it).
    pub fn binding(&self, id: TensorId) -> wgpu::BindingResource<'_> {
        let s = self.slot(id);
        wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: &self.chunks[s.chunk],
            offset: s.offset,
            size: wgpu::BufferSize::new((s.bytes.div_ceil(4) * 4).max(16)),
        })
    }

    /// A binding for `bytes` bytes at `offset` inside a tensor (a view; `offset` must keep the
    /// adapter's storage offset alignment, 256 bytes is always safe).
    pub fn binding_range(
        &self,
        id: TensorId,
        offset: u64,
        bytes: u64,
    ) -> Result<wgpu::BindingResource<'_>> {
        let s = self.slot(id);
        if !offset.is_multiple_of(256) || offset + bytes > s.bytes.div_ceil(4) * 4 || bytes == 0 {
            return Err(Error::Pool(format!(
                "view [{offset}, {}) of tensor {} ({} bytes) is out of range or unaligned",
                offset + bytes,
                s.name,
                s.bytes
            )));
        }
        Ok(wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: &self.chunks[s.chunk],
            offset: s.offset + offset,
            size: wgpu::BufferSize::new((bytes.div_ceil(4) * 4).max(16)),
        }))
    }

    /// Records a clear (zero) of `bytes` bytes at `offset` inside a tensor (4-byte multiples).
    pub fn clear_range(
        &self,
        enc: &mut wgpu::CommandEncoder,
        id: TensorId,
        offset: u64,
        bytes: u64,
    ) {
        let s = self.slot(id);
        enc.clear_buffer(&self.chunks[s.chunk], s.offset + offset, Some(bytes));
    }

    /// A binding for a uniform slot.
    pub fn uniform_binding(&self, id: UniformId) -> wgpu::BindingResource<'_> {
        let (_, off, bytes) = &self.uniform_slots[id.0 as usize];
        wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: &self.uniform,
            offset: *off,
            size: wgpu::BufferSize::new(*bytes),
        })
    }

    /// Writes a uniform value (queued; takes effect for the next submission).
    pub fn write_uniform<T: bytemuck::Pod>(&self, ctx: &GpuContext, id: UniformId, value: &T) {
        self.write_uniform_bytes(ctx, id, bytemuck::bytes_of(value));
    }

    /// Writes a uniform slot's bytes (the kernel graph keeps its uniforms' values as bytes).
    pub(crate) fn write_uniform_bytes(&self, ctx: &GpuContext, id: UniformId, bytes: &[u8]) {
        let (_, off, size) = &self.uniform_slots[id.0 as usize];
        debug_assert_eq!(*size as usize, bytes.len());
        ctx.queue.write_buffer(&self.uniform, *off, bytes);
    }

    /// Writes `data` to the start of a tensor; fails if it does not fit.
    pub fn write<T: bytemuck::Pod>(
        &self,
        ctx: &GpuContext,
        id: TensorId,
        data: &[T],
    ) -> Result<()> {
        let s = self.slot(id);
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.len() as u64 > s.bytes || !bytes.len().is_multiple_of(4) {
            return Err(Error::Pool(format!(
                "write of {} bytes into tensor {} of {} bytes",
                bytes.len(),
                s.name,
                s.bytes
            )));
        }
        ctx.queue
            .write_buffer(&self.chunks[s.chunk], s.offset, bytes);
        Ok(())
    }

    /// Fills a tensor with a repeated 32-bit pattern (tests poison outputs with it).
    pub fn fill_u32(&self, ctx: &GpuContext, id: TensorId, pattern: u32) -> Result<()> {
        let n = self.slot(id).bytes.div_ceil(4) as usize;
        self.write(ctx, id, &vec![pattern; n])
    }

    /// Records a clear (zero) of a tensor.
    pub fn clear(&self, enc: &mut wgpu::CommandEncoder, id: TensorId) {
        let s = self.slot(id);
        enc.clear_buffer(
            &self.chunks[s.chunk],
            s.offset,
            Some(s.bytes.div_ceil(4) * 4),
        );
    }

    /// Records copies of the given tensors into the read-back buffer, back to back; returns the
    /// byte range of each in the read-back buffer.
    pub fn copy_to_readback(
        &self,
        enc: &mut wgpu::CommandEncoder,
        ids: &[TensorId],
    ) -> Result<Vec<std::ops::Range<usize>>> {
        let mut off = 0u64;
        let mut ranges = Vec::with_capacity(ids.len());
        for &id in ids {
            let s = self.slot(id);
            let len = s.bytes.div_ceil(4) * 4;
            if off + len > self.readback_bytes {
                return Err(Error::Pool(format!(
                    "read-back of {} overflows the {}-byte read-back buffer",
                    s.name, self.readback_bytes
                )));
            }
            enc.copy_buffer_to_buffer(&self.chunks[s.chunk], s.offset, &self.readback, off, len);
            ranges.push(off as usize..(off + s.bytes) as usize);
            off = align_up(off + len, 256);
        }
        Ok(ranges)
    }

    /// Records a resolve of timestamp queries into a tensor.
    pub fn resolve_queries(
        &self,
        enc: &mut wgpu::CommandEncoder,
        set: &wgpu::QuerySet,
        count: u32,
        id: TensorId,
    ) {
        let s = self.slot(id);
        enc.resolve_query_set(set, 0..count, &self.chunks[s.chunk], s.offset);
    }

    /// Maps the first `len` bytes of the read-back buffer after the GPU finished, and copies them
    /// out. One map per frame; the caller submits first.
    pub fn read_back(&self, ctx: &GpuContext, len: usize) -> Result<Vec<u8>> {
        let len = (len as u64).div_ceil(4) * 4;
        let len = len.clamp(4, self.readback_bytes);
        let slice = self.readback.slice(0..len);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        ctx.wait()?;
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(Error::Readback(e.to_string())),
            Err(_) => return Err(Error::Readback("map callback never ran".into())),
        }
        let out = slice
            .get_mapped_range()
            .map_err(|e| Error::Readback(format!("{e:?}")))?
            .to_vec();
        self.readback.unmap();
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The planner without a device: activations whose step ranges do not overlap share bytes,
    /// overlapping ones never do, persistent tensors open a new chunk when one is full, and every
    /// offset is aligned.
    #[test]
    fn plan_shares_disjoint_lifetimes_and_splits_full_chunks() {
        let mut pb = PoolBuilder::new();
        pb.set_no_reuse(false);
        let w0 = pb.persistent("w0", 600);
        let w1 = pb.persistent("w1", 600);
        let l = pb.plan(256, 1024).unwrap();
        let slot = |l: &Layout, t: TensorId| l.slots[t.0 as usize].clone();
        assert_ne!(
            slot(&l, w0).chunk,
            slot(&l, w1).chunk,
            "600 + 600 bytes (aligned to 256) do not fit one 1024-byte chunk"
        );
        let mut pb = PoolBuilder::new();
        pb.set_no_reuse(false);
        let a = pb.activation("a", 1000, 0, 1);
        let b = pb.activation("b", 1000, 2, 3);
        let c = pb.activation("c", 300, 1, 2);
        let l = pb.plan(256, 1 << 20).unwrap();
        let (sa, sb, sc) = (slot(&l, a), slot(&l, b), slot(&l, c));
        assert_eq!(
            (sa.chunk, sa.offset),
            (sb.chunk, sb.offset),
            "steps 0–1 and 2–3 share bytes"
        );
        let overlaps =
            |x: &Slot, y: &Slot| x.offset < y.offset + y.bytes && y.offset < x.offset + x.bytes;
        assert!(
            !overlaps(&sa, &sc) && !overlaps(&sb, &sc),
            "live at once: apart"
        );
        assert!(l.slots.iter().all(|s| s.offset % 256 == 0));
        assert_eq!(l.act_end, 1024 + 512);
        assert_eq!(l.unshared, 1024 + 1024 + 512);
        pb.set_no_reuse(true);
        let l = pb.plan(256, 1 << 20).unwrap();
        assert_eq!(
            l.act_end, l.unshared,
            "no reuse: every activation has its own bytes"
        );
        assert!(
            pb.plan(256, 1024).is_err(),
            "activations over one chunk are a limit error"
        );
    }
}
