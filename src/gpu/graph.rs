//! The kernel graph: a stage records its dispatches as ops, in frame order, with the tensors each
//! binds by its WGSL name; the pool's lifetimes come from those uses (a tensor lives from the
//! first op that binds it to the last), the uniforms and persistent tables it declares with their
//! values are written when the graph is built, and tensors are found again by name.
//!
//! ```text
//! let mut g = Graph::new();
//! let src = g.input("median.src", bytes)?;         // the host writes it before each frame
//! let dst = g.output("median.dst", bytes)?;        // read back: alive to the end of the frame
//! let cam = g.uniform("median.camera", &params);   // written once, at build
//! g.op(&SHADER, "depth_median3")
//!     .uniform("cam", cam).bind("src_bits", src).bind("dst", dst)
//!     .dispatch([groups(w, 16), groups(h, 16), 1])?;
//! let built = g.build(&ctx)?;                      // pool + one `Dispatch` per op, in order
//! ```
//!
//! Each op is checked when it is recorded, before any device exists: every name is one the
//! entry point uses (naga reflection, [`super::entry_bindings`]), uniforms bind uniforms and
//! tensors storage, none is left out, and no op reads a tensor that no earlier op wrote and the
//! host does not write (an input or a persistent table) — "reads" as the kernel's code does,
//! since every pool binding is declared `read_write`. Every GPU stage records on the graph;
//! [`Graph::pool_builder`] is for what is not an op (timestamp queries, extra read-back room).
//! The graph sees only its ops' uses: a tensor the host reads back must be an `output` (or kept
//! with [`Graph::keep`]). [`Runner`] is the standalone runner over a built graph.

use std::collections::HashMap;

use crate::error::{Error, Result};
use crate::gpu::pool::{FOREVER, Pool, PoolBuilder, TensorId, UniformId};
use crate::gpu::reflect::{BindingKind, entry_bindings};
use crate::gpu::{Dispatch, GpuContext, Readout, Shader, submit_and_read};

/// An op's index in its graph (the index of its dispatch in [`Built::dispatches`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct OpId(pub usize);

/// What the host does with a graph tensor, which fixes the ends of its lifetime that uses do not.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    /// Written by ops only: from its first use to its last.
    Scratch,
    /// Written by the host before the frame: from step 0 to its last use.
    Input,
    /// Read back (or read by a stage outside the graph): from its first use to the frame's end.
    Output,
    /// Written once at build (weights, tables).
    Persistent,
}

/// What an op binds: a whole tensor, or a byte range of one ([`TensorId::view`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct View {
    /// The tensor.
    pub tensor: TensorId,
    /// `(offset, bytes)` inside it; `None` for all of it.
    pub range: Option<(u64, u64)>,
}

impl From<TensorId> for View {
    fn from(tensor: TensorId) -> Self {
        Self {
            tensor,
            range: None,
        }
    }
}

impl TensorId {
    /// `bytes` bytes at `offset` inside this tensor, to bind on the graph (`offset` a multiple
    /// of 256, checked when the graph is built). Lifetimes and read-before-write checks are kept
    /// per tensor, not per range.
    pub fn view(self, offset: u64, bytes: u64) -> View {
        View {
            tensor: self,
            range: Some((offset, bytes)),
        }
    }
}

#[derive(Clone, Copy, Debug)]
enum Arg {
    Tensor(View),
    Uniform(UniformId),
}

#[derive(Clone, Debug)]
struct OpDecl {
    shader: Shader,
    entry: &'static str,
    label: &'static str,
    binds: Vec<(&'static str, Arg)>,
    workgroups: [u32; 3],
}

/// A graph being recorded; see the module docs.
#[derive(Default)]
pub struct Graph {
    pb: PoolBuilder,
    ops: Vec<OpDecl>,
    /// The graph's own tensors: role, and whether an op has bound it yet.
    tensors: HashMap<TensorId, (Role, bool)>,
    /// Tensors some op (or the host) has written so far, in recording order.
    written: std::collections::HashSet<TensorId>,
    names: HashMap<String, TensorId>,
    uniforms: Vec<(UniformId, Vec<u8>)>,
    tables: Vec<(TensorId, Vec<u8>)>,
    readback: u64,
}

impl Graph {
    /// An empty graph over a fresh pool builder.
    pub fn new() -> Self {
        Self {
            pb: PoolBuilder::new(),
            ..Default::default()
        }
    }

    /// The pool builder under the graph, for what is not an op: timestamp queries, extra
    /// read-back room.
    pub fn pool_builder(&mut self) -> &mut PoolBuilder {
        &mut self.pb
    }

    fn declare(&mut self, name: &str, bytes: u64, role: Role) -> Result<TensorId> {
        if self.names.contains_key(name) {
            return Err(Error::Pool(format!("graph tensor {name} declared twice")));
        }
        let id = match role {
            Role::Scratch => self.pb.activation_from_uses(name.into(), bytes, 0),
            Role::Output => self.pb.activation_from_uses(name.into(), bytes, FOREVER),
            Role::Input => self.pb.input(name, bytes, 0),
            Role::Persistent => self.pb.persistent(name, bytes),
        };
        if matches!(role, Role::Input | Role::Persistent) {
            self.written.insert(id);
        }
        self.tensors.insert(id, (role, false));
        self.names.insert(name.into(), id);
        Ok(id)
    }

    /// A tensor the ops write and read within the frame (alive from its first use to its last).
    pub fn tensor(&mut self, name: &str, bytes: u64) -> Result<TensorId> {
        self.declare(name, bytes, Role::Scratch)
    }

    /// A tensor the host writes before each frame (alive from the frame's start to its last use).
    pub fn input(&mut self, name: &str, bytes: u64) -> Result<TensorId> {
        self.declare(name, bytes, Role::Input)
    }

    /// A tensor read after its ops (read back, or read by a stage outside the graph): alive from
    /// its first use to the end of the frame.
    pub fn output(&mut self, name: &str, bytes: u64) -> Result<TensorId> {
        self.declare(name, bytes, Role::Output)
    }

    /// Keeps `t` alive to the end of the frame (a tensor the host writes and reads back, or that a
    /// stage outside the graph reads).
    pub fn keep(&mut self, t: TensorId) {
        self.pb.extend_to(t, FOREVER);
    }

    /// Reserves read-back room for `tensors` (what a standalone runner reads back at once).
    pub fn read_back(&mut self, tensors: &[TensorId]) {
        self.readback += tensors
            .iter()
            .filter_map(|t| self.pb.bytes(*t))
            .map(|b| b.div_ceil(256) * 256)
            .sum::<u64>();
    }

    /// A table written once when the graph is built.
    pub fn persistent<T: bytemuck::Pod>(&mut self, name: &str, data: &[T]) -> Result<TensorId> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let id = self.declare(name, bytes.len() as u64, Role::Persistent)?;
        self.tables.push((id, bytes.to_vec()));
        Ok(id)
    }

    /// A uniform slot holding `value` (written when the graph is built).
    pub fn uniform<T: bytemuck::Pod>(&mut self, name: &str, value: &T) -> UniformId {
        let id = self.pb.uniform::<T>(name);
        self.uniforms.push((id, bytemuck::bytes_of(value).to_vec()));
        id
    }

    /// The tensor declared on the graph as `name`.
    pub fn id(&self, name: &str) -> Result<TensorId> {
        self.names
            .get(name)
            .copied()
            .ok_or_else(|| Error::Pool(format!("the graph has no tensor {name}")))
    }

    /// Starts recording a dispatch of `shader`'s entry point `entry`.
    pub fn op<'g>(&'g mut self, shader: &Shader, entry: &'static str) -> OpBuilder<'g> {
        OpBuilder {
            graph: self,
            decl: OpDecl {
                shader: *shader,
                entry,
                label: entry,
                binds: Vec::new(),
                workgroups: [1, 1, 1],
            },
        }
    }

    /// Ops recorded so far.
    pub fn op_count(&self) -> usize {
        self.ops.len()
    }

    /// Plans and creates the pool, writes the uniforms and tables, and binds every op: one
    /// [`Dispatch`] per op, in recording order. Fails on a graph tensor no op uses.
    pub fn build(mut self, ctx: &GpuContext) -> Result<Built> {
        self.check_used()?;
        if self.readback > 0 {
            self.pb.readback(self.readback);
        }
        let pool = self.pb.build(ctx)?;
        for (u, bytes) in &self.uniforms {
            pool.write_uniform_bytes(ctx, *u, bytes);
        }
        for (t, bytes) in &self.tables {
            pool.write(ctx, *t, bytes)?;
        }
        let dispatches = self
            .ops
            .iter()
            .map(|op| {
                let mut d = ctx
                    .kernel(&op.shader, op.entry)?
                    .dispatch(ctx)
                    .label(op.label);
                for &(name, arg) in &op.binds {
                    d = match arg {
                        Arg::Tensor(View {
                            tensor,
                            range: None,
                        }) => d.storage(name, pool.binding(tensor)),
                        Arg::Tensor(View {
                            tensor,
                            range: Some((offset, bytes)),
                        }) => d.storage(name, pool.binding_range(tensor, offset, bytes)?),
                        Arg::Uniform(u) => d.uniform(name, pool.uniform_binding(u)),
                    };
                }
                d.build(op.workgroups)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Built {
            pool,
            dispatches,
            names: self.names,
        })
    }

    /// Every graph tensor (tables aside) is bound by some op.
    fn check_used(&self) -> Result<()> {
        let mut unused: Vec<&str> = self
            .tensors
            .iter()
            .filter(|(_, (role, used))| !used && *role != Role::Persistent)
            .filter_map(|(id, _)| self.pb.name(*id))
            .collect();
        if !unused.is_empty() {
            unused.sort();
            return Err(Error::Pool(format!(
                "graph tensors {unused:?} are declared but no op binds them"
            )));
        }
        Ok(())
    }
}

/// One op being recorded ([`Graph::op`]).
pub struct OpBuilder<'g> {
    graph: &'g mut Graph,
    decl: OpDecl,
}

impl OpBuilder<'_> {
    /// The name shown in timings (default: the entry point's).
    pub fn label(mut self, label: &'static str) -> Self {
        self.decl.label = label;
        self
    }

    /// Binds a storage tensor, or a view of one, to the WGSL variable `name`.
    pub fn bind(mut self, name: &'static str, t: impl Into<View>) -> Self {
        self.decl.binds.push((name, Arg::Tensor(t.into())));
        self
    }

    /// Binds a uniform slot to the WGSL variable `name`.
    pub fn uniform(mut self, name: &'static str, u: UniformId) -> Self {
        self.decl.binds.push((name, Arg::Uniform(u)));
        self
    }

    /// Records the op over `workgroups`: checks its bindings against the WGSL, takes the next
    /// step, and widens the lifetime of every tensor it binds to that step.
    pub fn dispatch(self, workgroups: [u32; 3]) -> Result<OpId> {
        let Self { graph, mut decl } = self;
        let kname = format!("{}::{}", decl.shader.name, decl.entry);
        let fail = |reason: String| Err(Error::Pool(format!("kernel {kname}: {reason}")));
        let reflected = entry_bindings(&decl.shader, decl.entry)?;
        for (name, arg) in &decl.binds {
            let Some(b) = reflected.iter().find(|b| b.name == *name) else {
                let known: Vec<&str> = reflected.iter().map(|b| b.name.as_str()).collect();
                return fail(format!("no binding `{name}` is used (it uses {known:?})"));
            };
            match (arg, b.kind) {
                (Arg::Uniform(_), BindingKind::Uniform) => {}
                (Arg::Tensor(_), BindingKind::StorageRead | BindingKind::StorageReadWrite) => {}
                _ => return fail(format!("`{name}` is {:?} in the WGSL", b.kind)),
            }
            if decl.binds.iter().filter(|(n, _)| n == name).count() > 1 {
                return fail(format!("`{name}` is bound twice"));
            }
        }
        let missing: Vec<&str> = reflected
            .iter()
            .filter(|b| !decl.binds.iter().any(|(n, _)| *n == b.name))
            .map(|b| b.name.as_str())
            .collect();
        if !missing.is_empty() {
            return fail(format!("bindings {missing:?} are not bound"));
        }
        // Reads before writes: a graph tensor the kernel only reads must have been written
        // already (by an earlier op, or by the host: an input or a table).
        let writes = |name: &str| reflected.iter().any(|b| b.name == name && b.writes);
        for (name, arg) in &decl.binds {
            let Arg::Tensor(View { tensor: t, .. }) = arg else {
                continue;
            };
            let ours = graph.tensors.contains_key(t);
            if ours && !writes(name) && !graph.written.contains(t) {
                let tn = graph.pb.name(*t).unwrap_or("?").to_string();
                return fail(format!("reads {tn} (`{name}`) before any op writes it"));
            }
        }
        let step = graph.pb.step();
        for (name, arg) in &decl.binds {
            let Arg::Tensor(View { tensor: t, .. }) = *arg else {
                continue;
            };
            graph.pb.touch(t, step);
            if let Some((_, used)) = graph.tensors.get_mut(&t) {
                *used = true;
            }
            if writes(name) {
                graph.written.insert(t);
            }
        }
        decl.workgroups = workgroups;
        graph.ops.push(decl);
        Ok(OpId(graph.ops.len() - 1))
    }
}

/// A built graph: the pool, the ops' dispatches in recording order, and the tensors by name.
pub struct Built {
    /// The pool every tensor lives in.
    pub pool: Pool,
    /// One dispatch per op, in recording order ([`OpId`] indexes it).
    pub dispatches: Vec<Dispatch>,
    names: HashMap<String, TensorId>,
}

impl Built {
    /// The tensor declared on the graph as `name`.
    pub fn id(&self, name: &str) -> Result<TensorId> {
        self.names
            .get(name)
            .copied()
            .ok_or_else(|| Error::Pool(format!("the graph has no tensor {name}")))
    }

    /// The dispatches of ops `ops` (a stage's range).
    pub fn ops(&self, ops: std::ops::Range<OpId>) -> &[Dispatch] {
        &self.dispatches[ops.start.0..ops.end.0]
    }

    /// A standalone frame: writes each input's data, records `pre` (clears), submits every
    /// dispatch once and reads `outputs` back.
    pub fn run(
        &self,
        ctx: &GpuContext,
        inputs: &[(TensorId, &[u8])],
        pre: impl FnOnce(&mut wgpu::CommandEncoder),
        outputs: &[TensorId],
    ) -> Result<Readout> {
        for (t, data) in inputs {
            self.pool.write(ctx, *t, data)?;
        }
        submit_and_read(ctx, &self.pool, pre, &self.dispatches, None, outputs)
    }
}

/// A standalone runner: a built graph with the tensors the host writes, in the order
/// [`Runner::run`] takes their data, and those it reads back — what each stage's `XxxGpu`
/// (tests, benches, apps that want one stage) is, around the stage's own `declare`.
pub struct Runner {
    built: Built,
    inputs: Vec<TensorId>,
    outputs: Vec<TensorId>,
}

impl Runner {
    /// Builds `g` with read-back room for `outputs`.
    pub fn new(
        mut g: Graph,
        ctx: &GpuContext,
        inputs: &[TensorId],
        outputs: &[TensorId],
    ) -> Result<Self> {
        g.read_back(outputs);
        Ok(Self {
            built: g.build(ctx)?,
            inputs: inputs.to_vec(),
            outputs: outputs.to_vec(),
        })
    }

    /// Writes `data[i]` into input `i`, submits every op once and reads the outputs back (in
    /// the order given to [`Runner::new`]).
    pub fn run(&self, ctx: &GpuContext, data: &[&[u8]]) -> Result<Readout> {
        if data.len() != self.inputs.len() {
            return Err(Error::Pool(format!(
                "{} inputs given, the runner has {}",
                data.len(),
                self.inputs.len()
            )));
        }
        let inputs: Vec<(TensorId, &[u8])> = self
            .inputs
            .iter()
            .copied()
            .zip(data.iter().copied())
            .collect();
        self.built.run(ctx, &inputs, |_| {}, &self.outputs)
    }

    /// [`Runner::run`] on one typed input, returning the first output typed.
    pub fn run_one<I: bytemuck::Pod, O: bytemuck::Pod>(
        &self,
        ctx: &GpuContext,
        input: &[I],
    ) -> Result<Vec<O>> {
        let first = self
            .outputs
            .first()
            .copied()
            .ok_or_else(|| Error::Pool("the runner reads nothing back".into()))?;
        self.run(ctx, &[bytemuck::cast_slice(input)])?.get(first)
    }

    /// The built graph (its pool, dispatches and tensors).
    pub fn built(&self) -> &Built {
        &self.built
    }

    /// The pool (tests poison outputs in it).
    pub fn pool(&self) -> &Pool {
        &self.built.pool
    }

    /// The tensors read back, in order.
    pub fn outputs(&self) -> &[TensorId] {
        &self.outputs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::edt::SHADER as EDT;
    use crate::geometry::grid::GridParams;

    fn graph() -> (Graph, UniformId) {
        let mut g = Graph::new();
        let u = g.uniform("grid", &GridParams::default());
        (g, u)
    }

    /// Lifetimes come from the ops that bind a tensor: scratch from its first use to its last,
    /// inputs from the frame's start, outputs to its end; steps are shared with hand-declared
    /// stages.
    #[test]
    fn lifetimes_come_from_uses() {
        let (mut g, u) = graph();
        let state = g.input("state", 64).unwrap();
        let col = g.tensor("col", 64).unwrap();
        let env_s = g.tensor("env_s", 64).unwrap();
        let env_t = g.tensor("env_t", 64).unwrap();
        let sq = g.output("sq", 64).unwrap();
        let dist = g.output("dist", 64).unwrap();
        assert_eq!(g.pool_builder().step(), 0, "a hand-declared stage's step");
        let cols = g
            .op(&EDT, "edt_columns")
            .uniform("grid", u)
            .bind("state", state)
            .bind("g", col)
            .dispatch([1, 1, 1])
            .unwrap();
        assert!(g.check_used().is_err(), "env_s … dist not bound yet");
        let rows = g
            .op(&EDT, "edt_rows")
            .label("rows")
            .uniform("grid", u)
            .bind("g", col)
            .bind("env_s", env_s)
            .bind("env_t", env_t)
            .bind("sq", sq)
            .bind("dist", dist)
            .dispatch([1, 1, 1])
            .unwrap();
        assert_eq!((cols, rows), (OpId(0), OpId(1)));
        let life = |t| g.pb.lifetime(t);
        assert_eq!(life(state), (0, 1), "input: from 0 to its last use");
        assert_eq!(life(col), (1, 2), "scratch: from its first use to its last");
        assert_eq!(life(env_s), (2, 2));
        assert_eq!(
            life(sq),
            (2, FOREVER),
            "output: from its first use to the end"
        );
        g.check_used().unwrap();
        assert_eq!(g.id("dist").unwrap(), dist);
        assert!(g.id("nope").is_err());
        assert!(g.tensor("sq", 4).is_err(), "names are unique");
    }

    /// A view binds a byte range of a tensor: the op's use widens the whole tensor's lifetime,
    /// and a write through a view counts as a write of the tensor.
    #[test]
    fn views_widen_their_tensor() {
        let (mut g, u) = graph();
        let state = g.input("state", 1024).unwrap();
        let col = g.tensor("col", 1024).unwrap();
        g.op(&EDT, "edt_columns")
            .uniform("grid", u)
            .bind("state", state.view(256, 512))
            .bind("g", col.view(0, 256))
            .dispatch([1, 1, 1])
            .unwrap();
        assert_eq!(g.pb.lifetime(col), (0, 0));
        assert!(g.written.contains(&col), "written through its view");
        let v = col.view(256, 4);
        assert_eq!((v.tensor, v.range), (col, Some((256, 4))));
        assert_eq!(View::from(col).range, None);
    }

    /// Each op is checked against the WGSL when it is recorded.
    #[test]
    fn ops_are_checked_when_recorded() {
        let (mut g, u) = graph();
        let state = g.input("state", 64).unwrap();
        let col = g.tensor("col", 64).unwrap();
        let fresh = g.tensor("fresh", 64).unwrap();
        let err = |r: Result<OpId>| r.expect_err("refused").to_string();
        // Read before any write: `edt_rows` only reads `g`, and nothing wrote `fresh`.
        let e = err(g
            .op(&EDT, "edt_rows")
            .uniform("grid", u)
            .bind("g", fresh)
            .bind("env_s", col)
            .bind("env_t", col)
            .bind("sq", col)
            .bind("dist", col)
            .dispatch([1, 1, 1]));
        assert!(
            e.contains("reads fresh") && e.contains("before any op writes it"),
            "{e}"
        );
        let e = err(g
            .op(&EDT, "edt_columns")
            .uniform("grid", u)
            .bind("state", state)
            .bind("g", col)
            .bind("sq", col)
            .dispatch([1, 1, 1]));
        assert!(e.contains("no binding `sq`"), "{e}");
        let e = err(g
            .op(&EDT, "edt_columns")
            .uniform("grid", u)
            .bind("state", state)
            .dispatch([1, 1, 1]));
        assert!(e.contains("[\"g\"] are not bound"), "{e}");
        let e = err(g
            .op(&EDT, "edt_columns")
            .uniform("state", u)
            .bind("grid", state)
            .bind("g", col)
            .dispatch([1, 1, 1]));
        assert!(e.contains("is StorageReadWrite in the WGSL"), "{e}");
        let e = err(g
            .op(&EDT, "edt_columns")
            .uniform("grid", u)
            .bind("state", state)
            .bind("g", col)
            .bind("g", col)
            .dispatch([1, 1, 1]));
        assert!(e.contains("bound twice"), "{e}");
        assert_eq!(g.op_count(), 0, "refused ops are not recorded");
        assert_eq!(
            g.pb.lifetime(col),
            (u32::MAX, 0),
            "nor do they touch lifetimes"
        );
    }
}
