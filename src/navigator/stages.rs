//! The navigator's frame as **one list of stages** ([`STAGES`]), walked by both backends.
//!
//! Each [`Stage`] records its ops on the frame's kernel graph (the GPU backend records the list
//! in order: one pool, one submission) and runs its CPU reference on the frame's values (the CPU
//! backend). Each says which frame [`Value`]s it reads and which one it writes, so the CPU backend
//! derives from the list where stages may run side by side ([`cpu_schedule`]: the geometry beside
//! encoder → egress, which fills the cores the encoder leaves idle in its serial stretches) and the
//! list's order is checked once: a stage reads only inputs and what an earlier stage wrote.
//!
//! Adding a stage: a unit struct implementing [`Stage`], its [`Value`], a slot in [`CpuFrame`] and
//! [`GpuFrame`], and its place in [`STAGES`].

use std::sync::{LazyLock, OnceLock};
use std::time::Instant;

use glam::Vec2;

use super::cpu::CpuSetup;
use super::gpu::{DecodeStage, GlueTensors, PipelineSpec, grid_softmax};
use super::{StageTimings, memory, ms, sides};
use crate::encoder::gpu::GpuEncoder;
use crate::encoder::weights::EncoderWeights;
use crate::error::{Error, Result};
use crate::geometry::Grid;
use crate::geometry::critic::CriticResult;
use crate::geometry::stage::{GeometryDecl, GeometryOutput, GeometryStage, geometry_cpu_marked};
use crate::gpu::{GpuContext, Graph, OpId, TensorId};
use crate::heads::HeadsWeights;
use crate::heads::gpu::{
    EgressGpu, EgressIo, GeneratorGpu, GeneratorIo, NavPredIo, NavPredictorGpu, SidePosteriors,
};
use crate::navigator::sides::SideTensors;

/// A value of the frame: an input from the host or one stage's output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Value {
    /// The RGB image (input).
    Rgb,
    /// The depth image, the contacts and the obstacle memory (inputs).
    Depth,
    /// The encoder's patch tokens.
    Tokens,
    /// The egress head's logits over the patches.
    Logits,
    /// The geometry stage's grids (occupancy with the memories marked, EDT, costmap) and the
    /// filtered depth.
    Geometry,
    /// `g_t` and the egress head's best patch.
    LocalGoal,
    /// The navigation predictor's posterior `P_K` over the grid.
    Posterior,
    /// The generator's sampled residuals.
    Residuals,
    /// Control points, B-spline samples and the critic's scores and pick.
    Candidates,
}

impl Value {
    /// Written by the host, not by a stage.
    fn is_input(self) -> bool {
        matches!(self, Value::Rgb | Value::Depth)
    }
}

/// Which of [`StageTimings`]' stage times a stage counts in (its index: `FrameOut::stage_ms`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Timing {
    Encoder,
    Egress,
    Geometry,
    Navpred,
    Generator,
    Critic,
}

/// How many [`Timing`] slots there are.
pub(crate) const TIMINGS: usize = 6;

impl Timing {
    /// Adds `ms` to this slot of `t`.
    pub(crate) fn add(self, t: &mut StageTimings, ms: f64) {
        let slot = match self {
            Timing::Encoder => &mut t.encoder,
            Timing::Egress => &mut t.egress,
            Timing::Geometry => &mut t.geometry,
            Timing::Navpred => &mut t.navpred,
            Timing::Generator => &mut t.generator,
            Timing::Critic => &mut t.critic,
        };
        *slot += ms;
    }
}

/// What the GPU stages are declared from.
pub(crate) struct GpuSetup<'a> {
    pub ctx: &'a GpuContext,
    pub encoder: &'a EncoderWeights,
    pub heads: &'a HeadsWeights,
    pub spec: &'a PipelineSpec<'a>,
}

/// What a stage is: its name, the frame values it reads and the one it writes, and the stage
/// time it counts in.
#[derive(Debug)]
pub(crate) struct StageMeta {
    /// Errors, tests.
    pub name: &'static str,
    pub reads: &'static [Value],
    pub writes: Value,
    pub timing: Timing,
}

/// One stage of the navigator's frame, on either backend.
pub(crate) trait Stage: Sync {
    /// What it reads, writes and counts in.
    fn meta(&self) -> &'static StageMeta;
    /// Records its ops (and tensors) on the frame's graph, reading earlier stages' tensors from
    /// `f` and putting its own there.
    fn declare(&self, s: &GpuSetup<'_>, g: &mut Graph, f: &mut GpuFrame) -> Result<()>;
    /// Runs its CPU reference on the frame's values (earlier stages' outputs are in `f`; it sets
    /// its own, once — stages on parallel chains share `f`).
    fn run_cpu<'a>(&self, s: &CpuSetup<'a>, f: &CpuFrame<'a>) -> Result<()>;
}

/// The frame, in the GPU's recording order.
pub(crate) static STAGES: [&dyn Stage; 7] = [
    &GeometryS,
    &EncoderS,
    &EgressS,
    &LocalGoalS,
    &NavPredS,
    &GeneratorS,
    &DecodeS,
];

/// The CPU's schedule of [`STAGES`] ([`cpu_schedule`]), derived once.
pub(crate) static CPU_SCHEDULE: LazyLock<Schedule> = LazyLock::new(|| {
    let io: Vec<_> = STAGES
        .iter()
        .map(|s| (s.meta().name, s.meta().reads, s.meta().writes))
        .collect();
    // The list is fixed: an order error is a bug that every CPU test would hit first.
    cpu_schedule(&io).expect("navigator::stages::STAGES is in dependency order")
});

/// Groups of chains of stage indices: the groups run in order; the chains of a group run side by
/// side, each stage of a chain after the one before it.
pub(crate) type Schedule = Vec<Vec<Vec<usize>>>;

/// The CPU schedule of a stage list given as (name, reads, writes) per stage. A stage that reads
/// values written in the current group by exactly one chain joins that chain; one that reads
/// none of them starts a chain of its own; one that reads from two chains closes the group and
/// starts the next. Within a group the longest chain comes first (it stays on the calling
/// thread). An error where a stage reads a value no earlier stage writes (or two write one).
pub(crate) fn cpu_schedule(io: &[(&str, &[Value], Value)]) -> Result<Schedule> {
    let mut written: Vec<Value> = Vec::new();
    let mut groups: Schedule = Vec::new();
    let mut chains: Vec<Vec<usize>> = Vec::new();
    for (i, (name, reads, writes)) in io.iter().enumerate() {
        if let Some(v) = reads.iter().find(|v| !v.is_input() && !written.contains(v)) {
            return Err(Error::config(
                "navigator stages",
                format!("stage `{name}` reads {v:?} before any stage writes it"),
            ));
        }
        if writes.is_input() || written.contains(writes) {
            return Err(Error::config(
                "navigator stages",
                format!("stage `{name}` writes {writes:?}, an input or another stage's value"),
            ));
        }
        let deps: Vec<usize> = (0..chains.len())
            .filter(|&c| chains[c].iter().any(|&j| reads.contains(&io[j].2)))
            .collect();
        match deps[..] {
            [] => chains.push(vec![i]),
            [c] => chains[c].push(i),
            _ => {
                groups.push(std::mem::take(&mut chains));
                chains.push(vec![i]);
            }
        }
        written.push(*writes);
    }
    groups.push(chains);
    for g in &mut groups {
        g.sort_by_key(|c| std::cmp::Reverse(c.len()));
    }
    Ok(groups)
}

/// Runs the chains of one group side by side (the first on this thread), each stage timed;
/// returns the (slot, ms) of every stage run.
pub(crate) fn run_chains<'a>(
    chains: &[Vec<usize>],
    s: &CpuSetup<'a>,
    f: &CpuFrame<'a>,
) -> Result<Vec<(Timing, f64)>> {
    match chains {
        [] => Ok(Vec::new()),
        [one] => run_chain(one, s, f),
        [first, rest @ ..] => {
            let (a, b) = rayon::join(|| run_chain(first, s, f), || run_chains(rest, s, f));
            let mut a = a?;
            a.extend(b?);
            Ok(a)
        }
    }
}

fn run_chain<'a>(
    chain: &[usize],
    s: &CpuSetup<'a>,
    f: &CpuFrame<'a>,
) -> Result<Vec<(Timing, f64)>> {
    chain
        .iter()
        .map(|&i| {
            let stage = STAGES[i];
            let t = Instant::now();
            stage.run_cpu(s, f)?;
            Ok((stage.meta().timing, ms(t)))
        })
        .collect()
}

/// The geometry branch's output on the CPU: the filtered depth, the grids and the depth's own
/// occupied cells (for the obstacle memory; empty when it is off).
pub(crate) struct GeometryBranch<'a> {
    pub depth: std::borrow::Cow<'a, [f32]>,
    pub geo: GeometryOutput,
    pub seen_occupied: Vec<u32>,
}

/// The CPU frame's values, each set once by its stage ([`Value`] order).
#[derive(Default)]
pub(crate) struct CpuFrame<'a> {
    pub tokens: OnceLock<(Vec<f32>, (usize, usize))>,
    pub logits: OnceLock<Vec<f32>>,
    pub geometry: OnceLock<GeometryBranch<'a>>,
    pub local_goal: OnceLock<(Vec2, Option<usize>)>,
    pub posterior: OnceLock<Grid<f32>>,
    pub residuals: OnceLock<Vec<f32>>,
    /// Control points, samples, the critic's result.
    pub candidates: OnceLock<(Vec<f32>, Vec<f32>, CriticResult)>,
}

/// A value an earlier stage set (an error names it if none did: a stage list out of order).
pub(crate) fn got<'f, T>(cell: &'f OnceLock<T>, what: &'static str) -> Result<&'f T> {
    cell.get().ok_or_else(|| {
        Error::config(
            "navigator stages",
            format!("{what} read before its stage ran"),
        )
    })
}

/// Sets a stage's value (an error if a stage set it already).
pub(crate) fn put<T>(cell: &OnceLock<T>, what: &'static str, v: T) -> Result<()> {
    cell.set(v)
        .map_err(|_| Error::config("navigator stages", format!("{what} written twice")))
}

/// A value taken out of the finished frame.
pub(crate) fn take<T>(cell: OnceLock<T>, what: &'static str) -> Result<T> {
    cell.into_inner()
        .ok_or_else(|| Error::config("navigator stages", format!("no stage wrote {what}")))
}

/// The GPU frame's tensors as the stages declare them (`glue`: `navigator.wgsl`'s own, declared
/// before the first stage).
pub(crate) struct GpuFrame {
    pub glue: GlueTensors,
    pub geometry: Option<GeometryDecl>,
    pub rgb: Option<TensorId>,
    pub tokens: Option<TensorId>,
    pub egress: Option<EgressIo>,
    pub navpred: Option<NavPredIo>,
    /// `P_K` (the predictor's last output after the grid softmax).
    pub post: Option<TensorId>,
    pub generator: Option<GeneratorIo>,
    pub decode: Option<DecodeStage>,
    /// Each stage's slot and ops, in recording order.
    pub stage_ops: Vec<(Timing, std::ops::Range<OpId>)>,
}

impl GpuFrame {
    /// Records every stage of [`STAGES`] after the glue tensors.
    pub(crate) fn declare(s: &GpuSetup<'_>, g: &mut Graph, glue: GlueTensors) -> Result<Self> {
        let mut f = GpuFrame {
            glue,
            geometry: None,
            rgb: None,
            tokens: None,
            egress: None,
            navpred: None,
            post: None,
            generator: None,
            decode: None,
            stage_ops: Vec::with_capacity(STAGES.len()),
        };
        for stage in STAGES {
            let first = OpId(g.op_count());
            stage.declare(s, g, &mut f)?;
            f.stage_ops
                .push((stage.meta().timing, first..OpId(g.op_count())));
        }
        Ok(f)
    }
}

/// A tensor (set) an earlier GPU stage declared.
pub(crate) fn need<'f, T>(v: &'f Option<T>, what: &'static str) -> Result<&'f T> {
    v.as_ref().ok_or_else(|| {
        Error::config(
            "navigator stages",
            format!("{what} used before its stage was declared"),
        )
    })
}

/// Depth → (filter) → occupancy → remembered cells and contacts marked → EDT → costmap.
struct GeometryS;

impl Stage for GeometryS {
    fn meta(&self) -> &'static StageMeta {
        &StageMeta {
            name: "geometry",
            reads: &[Value::Depth],
            writes: Value::Geometry,
            timing: Timing::Geometry,
        }
    }
    fn declare(&self, s: &GpuSetup<'_>, g: &mut Graph, f: &mut GpuFrame) -> Result<()> {
        let cells = s.spec.cfg.geometry.grid.cells();
        let glue = &f.glue;
        let decl = GeometryStage::declare_with(&s.spec.cfg.geometry, g, |g, gt| {
            glue.mark_contacts(g, gt, cells).map(|_| ())
        })?;
        f.geometry = Some(decl);
        Ok(())
    }
    fn run_cpu<'a>(&self, s: &CpuSetup<'a>, f: &CpuFrame<'a>) -> Result<()> {
        let (nav, inputs) = (s.nav, s.inputs);
        let cfg = &nav.cfg.geometry;
        // The configured depth filter runs once: the depth clamp of g_t and the geometry stage
        // read the same (filtered) depth, as on the GPU.
        let depth = crate::geometry::depth_filter::apply_cpu(
            cfg.depth_filter,
            inputs.depth,
            &cfg.camera.params(),
        )?;
        // Memory first (on the depth's own cells), then the contacts.
        let mut seen = Vec::new();
        let geo = geometry_cpu_marked(cfg, &depth, |occ| {
            if !inputs.memory.is_empty() {
                seen = memory::mark_remembered_cpu(occ, inputs.memory);
            }
            nav.mark_contacts(inputs.contacts, occ);
        })?;
        put(
            &f.geometry,
            "the geometry",
            GeometryBranch {
                depth,
                geo,
                seen_occupied: seen,
            },
        )
    }
}

/// RGB → preprocessing → ViT-S → patch tokens.
struct EncoderS;

impl Stage for EncoderS {
    fn meta(&self) -> &'static StageMeta {
        &StageMeta {
            name: "encoder",
            reads: &[Value::Rgb],
            writes: Value::Tokens,
            timing: Timing::Encoder,
        }
    }
    fn declare(&self, s: &GpuSetup<'_>, g: &mut Graph, f: &mut GpuFrame) -> Result<()> {
        let cam = s.spec.cfg.geometry.camera.intrinsics;
        let src = Some((cam.width as usize, cam.height as usize));
        let enc = GpuEncoder::declare(s.ctx, g, s.encoder, s.spec.size, src, s.spec.precision)?;
        let rgb = enc
            .rgb
            .ok_or_else(|| Error::config("navigator", "encoder without RGB"))?;
        f.rgb = Some(rgb);
        f.tokens = Some(enc.tokens);
        Ok(())
    }
    fn run_cpu<'a>(&self, s: &CpuSetup<'a>, f: &CpuFrame<'a>) -> Result<()> {
        let cam = s.nav.cfg.geometry.camera.intrinsics;
        let (iw, ih) = (cam.width as usize, cam.height as usize);
        let enc = s.encoder.encode_rgb(s.inputs.rgb, iw, ih, s.nav.size)?;
        put(&f.tokens, "the tokens", (enc.tokens, enc.grid))
    }
}

/// Tokens + goal and patch features → egress logits.
struct EgressS;

impl Stage for EgressS {
    fn meta(&self) -> &'static StageMeta {
        &StageMeta {
            name: "egress",
            reads: &[Value::Tokens],
            writes: Value::Logits,
            timing: Timing::Egress,
        }
    }
    fn declare(&self, s: &GpuSetup<'_>, g: &mut Graph, f: &mut GpuFrame) -> Result<()> {
        let (gh, gw) = s.spec.size.grid(s.encoder.config.patch);
        let tokens = *need(&f.tokens, "the tokens")?;
        f.egress = Some(EgressGpu::declare(g, s.heads, gh, gw, Some(tokens))?);
        Ok(())
    }
    fn run_cpu<'a>(&self, s: &CpuSetup<'a>, f: &CpuFrame<'a>) -> Result<()> {
        let (tokens, (gh, gw)) = got(&f.tokens, "the tokens")?;
        let i = s.inputs;
        let logits = s
            .nav
            .heads
            .egress(tokens, i.goal_feat, i.patch_feat, *gh, *gw)?;
        put(&f.logits, "the logits", logits)
    }
}

/// Logits + filtered depth → `g_t` (soft arg-max pixel, ray ∩ ground, depth clamp, fallback goal).
struct LocalGoalS;

impl Stage for LocalGoalS {
    fn meta(&self) -> &'static StageMeta {
        &StageMeta {
            name: "local goal",
            reads: &[Value::Logits, Value::Geometry],
            writes: Value::LocalGoal,
            timing: Timing::Egress,
        }
    }
    fn declare(&self, _: &GpuSetup<'_>, g: &mut Graph, f: &mut GpuFrame) -> Result<()> {
        let logits = need(&f.egress, "the egress head")?.logits;
        let depth = need(&f.geometry, "the geometry")?.tensors().depth;
        f.glue.local_goal(g, logits, depth)?;
        Ok(())
    }
    fn run_cpu<'a>(&self, s: &CpuSetup<'a>, f: &CpuFrame<'a>) -> Result<()> {
        let logits = got(&f.logits, "the logits")?;
        let depth = &got(&f.geometry, "the geometry")?.depth;
        let v = s.nav.local_goal_cpu(logits, depth, s.inputs);
        put(&f.local_goal, "g_t", v)
    }
}

/// Occupancy + `g_t` → BEV input → navigation predictor → grid softmax (`P_K`).
struct NavPredS;

impl Stage for NavPredS {
    fn meta(&self) -> &'static StageMeta {
        &StageMeta {
            name: "navigation predictor",
            reads: &[Value::Geometry, Value::LocalGoal],
            writes: Value::Posterior,
            timing: Timing::Navpred,
        }
    }
    fn declare(&self, s: &GpuSetup<'_>, g: &mut Graph, f: &mut GpuFrame) -> Result<()> {
        let cells = s.spec.cfg.geometry.grid.cells();
        let state = need(&f.geometry, "the geometry")?.tensors().edt.state;
        let n = s.heads.config.bev_size as u64;
        let bev = g.tensor("nav.bev", 5 * n * n * 4)?;
        f.glue.bev_input(g, state, bev, cells)?;
        let navpred = NavPredictorGpu::declare(g, s.heads, Some(bev))?;
        let post = *navpred
            .outs
            .last()
            .ok_or_else(|| Error::config("heads", "np_steps is 0"))?;
        grid_softmax(g, post, cells)?;
        f.navpred = Some(navpred);
        f.post = Some(post);
        Ok(())
    }
    fn run_cpu<'a>(&self, s: &CpuSetup<'a>, f: &CpuFrame<'a>) -> Result<()> {
        let geo = &got(&f.geometry, "the geometry")?.geo;
        let (gt, _) = *got(&f.local_goal, "g_t")?;
        put(&f.posterior, "the posterior", s.nav.posterior_cpu(geo, gt)?)
    }
}

/// `P_K` (and its halves, with side candidates) + `g_t` + velocity → DDPM residuals.
struct GeneratorS;

impl Stage for GeneratorS {
    fn meta(&self) -> &'static StageMeta {
        &StageMeta {
            name: "generator",
            reads: &[Value::Posterior, Value::LocalGoal],
            writes: Value::Residuals,
            timing: Timing::Generator,
        }
    }
    fn declare(&self, s: &GpuSetup<'_>, g: &mut Graph, f: &mut GpuFrame) -> Result<()> {
        let cfg = s.spec.cfg;
        let cells = cfg.geometry.grid.cells() as u64;
        let post = *need(&f.post, "the posterior")?;
        let glue = &f.glue;
        let sides = if cfg.side_candidates > 0 {
            let t = SideTensors {
                post,
                goal: glue.goal,
                left: g.tensor("nav.post_left", cells * 4)?,
                right: g.tensor("nav.post_right", cells * 4)?,
            };
            sides::declare(g, glue.grid_u, &t)?;
            Some(SidePosteriors {
                left: t.left,
                right: t.right,
                per_side: cfg.side_candidates,
            })
        } else {
            None
        };
        let io = GeneratorGpu::declare(
            g,
            s.heads,
            s.spec.schedule,
            cfg.candidates,
            Some((post, glue.goal_vel)),
            sides,
        )?;
        f.generator = Some(io);
        Ok(())
    }
    fn run_cpu<'a>(&self, s: &CpuSetup<'a>, f: &CpuFrame<'a>) -> Result<()> {
        let post = got(&f.posterior, "the posterior")?;
        let (gt, _) = *got(&f.local_goal, "g_t")?;
        put(
            &f.residuals,
            "the residuals",
            s.nav.generate_cpu(post, gt, s.inputs)?,
        )
    }
}

/// Residuals → control points about the line to `g_t` → (refinement) → B-spline → critic.
struct DecodeS;

impl Stage for DecodeS {
    fn meta(&self) -> &'static StageMeta {
        &StageMeta {
            name: "decode and critic",
            reads: &[Value::Residuals, Value::LocalGoal, Value::Geometry],
            writes: Value::Candidates,
            timing: Timing::Critic,
        }
    }
    fn declare(&self, s: &GpuSetup<'_>, g: &mut Graph, f: &mut GpuFrame) -> Result<()> {
        let x = need(&f.generator, "the generator")?.x;
        let gt = need(&f.geometry, "the geometry")?.tensors();
        let d = DecodeStage::declare(g, s.spec.cfg, &f.glue, x, gt, s.spec.refine_basis)?;
        f.decode = Some(d);
        Ok(())
    }
    fn run_cpu<'a>(&self, s: &CpuSetup<'a>, f: &CpuFrame<'a>) -> Result<()> {
        let x = got(&f.residuals, "the residuals")?;
        let (gt, _) = *got(&f.local_goal, "g_t")?;
        let geo = &got(&f.geometry, "the geometry")?.geo;
        put(
            &f.candidates,
            "the candidates",
            s.nav.decode_and_score_cpu(x, gt, geo)?,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CPU runs the geometry beside encoder → egress, then the rest in order; the GPU records
    /// the list as it stands (`STAGES` is in dependency order).
    #[test]
    fn the_frame_schedule_runs_geometry_beside_the_encoder() {
        let names: Vec<Vec<Vec<&str>>> = CPU_SCHEDULE
            .iter()
            .map(|g| {
                g.iter()
                    .map(|c| c.iter().map(|&i| STAGES[i].meta().name).collect())
                    .collect()
            })
            .collect();
        assert_eq!(
            names,
            vec![
                vec![vec!["encoder", "egress"], vec!["geometry"]],
                vec![vec![
                    "local goal",
                    "navigation predictor",
                    "generator",
                    "decode and critic"
                ]],
            ]
        );
        // Every stage writes a value of its own and all but the inputs are written.
        let w: Vec<Value> = STAGES.iter().map(|s| s.meta().writes).collect();
        for (i, v) in w.iter().enumerate() {
            assert!(!v.is_input() && !w[..i].contains(v), "{v:?}");
        }
    }

    #[test]
    fn schedules_of_other_lists() {
        use Value::*;
        // Three independent chains, then a stage joining two of them.
        let io: [(&str, &[Value], Value); 5] = [
            ("a", &[Rgb], Tokens),
            ("b", &[Depth], Geometry),
            ("c", &[Tokens], Logits),
            ("d", &[Rgb], Posterior),
            ("e", &[Logits, Geometry], LocalGoal),
        ];
        assert_eq!(
            cpu_schedule(&io).unwrap(),
            vec![vec![vec![0, 2], vec![1], vec![3]], vec![vec![4]]]
        );
        // A plain chain stays one chain.
        let io: [(&str, &[Value], Value); 3] = [
            ("a", &[Rgb], Tokens),
            ("b", &[Tokens], Logits),
            ("c", &[Logits], LocalGoal),
        ];
        assert_eq!(cpu_schedule(&io).unwrap(), vec![vec![vec![0, 1, 2]]]);
        // Out of order: refused, naming the stage.
        let io: [(&str, &[Value], Value); 2] =
            [("egress", &[Tokens], Logits), ("a", &[Rgb], Tokens)];
        let e = cpu_schedule(&io).unwrap_err().to_string();
        assert!(e.contains("stage `egress` reads Tokens"), "{e}");
        // Two stages writing one value, or a stage writing an input: refused.
        let io: [(&str, &[Value], Value); 2] = [("a", &[Rgb], Tokens), ("b", &[Rgb], Tokens)];
        assert!(cpu_schedule(&io).is_err());
        let io: [(&str, &[Value], Value); 1] = [("a", &[Depth], Rgb)];
        assert!(cpu_schedule(&io).is_err());
    }

    #[test]
    fn a_value_is_set_once_and_read_after() {
        let f = CpuFrame::default();
        assert!(got(&f.logits, "the logits").is_err());
        put(&f.logits, "the logits", vec![1.0]).unwrap();
        assert_eq!(got(&f.logits, "the logits").unwrap(), &vec![1.0]);
        assert!(put(&f.logits, "the logits", vec![2.0]).is_err());
        assert!(take(f.posterior, "the posterior").is_err());
    }
}
