//! The DDPM schedule and sampler step (diffusers `DDPMScheduler` semantics, see the module docs of
//! [`crate::diffusion`]), on the CPU and as `ddpm.wgsl`.
//!
//! Per step `t → t'` with `ᾱ = alphas_cumprod`: `x̂₀ = clip(model, ±clip)`,
//! `x_{t'} = c₀·x̂₀ + c_t·x_t + σ·ε` where `c₀ = √ᾱ_{t'}·β_t/(1−ᾱ_t)`, `c_t = √α_t·(1−ᾱ_{t'})/(1−ᾱ_t)`,
//! `σ² = max((1−ᾱ_{t'})/(1−ᾱ_t)·β_t, 1e-20)` for `t > 0` and `σ = 0` at the last step
//! (`α_t = ᾱ_t/ᾱ_{t'}`, `β_t = 1 − α_t`, `ᾱ_{−1} = 1`). The coefficients are computed on the host
//! in f32 in the scheduler's order, so CPU and GPU use identical numbers.

use crate::diffusion::rng;
use crate::error::{Error, Result};
use crate::gpu::GpuStruct;

/// Noise `step` id used for the initial sample `x_T` (step ids of the sampler are the timesteps).
pub const INIT_STEP: u32 = 0xFFFF;

/// Sampler settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DdpmConfig {
    /// Training timesteps (10 in the design).
    pub train_steps: usize,
    /// Sampling steps (≤ train_steps; "leading" spacing).
    pub inference_steps: usize,
    /// `clip_sample_range`.
    pub clip: f32,
}

impl Default for DdpmConfig {
    fn default() -> Self {
        Self {
            train_steps: 10,
            inference_steps: 10,
            clip: 1.0,
        }
    }
}

/// Coefficients of one sampling step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepCoeffs {
    /// Timestep `t`.
    pub t: u32,
    /// Weight of the clipped x0 prediction.
    pub c_x0: f32,
    /// Weight of the current sample.
    pub c_xt: f32,
    /// Noise standard deviation (0 at the last step).
    pub sigma: f32,
}

/// The schedule tables and per-step coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct DdpmSchedule {
    /// Settings.
    pub config: DdpmConfig,
    /// β per training step (squaredcos_cap_v2, computed in f64, stored f32 as diffusers does).
    pub betas: Vec<f32>,
    /// ᾱ (cumulative product in f64, stored f32, as torch's `cumprod` gives it).
    pub alphas_cumprod: Vec<f32>,
    /// Sampling steps, from the first (`t = T−1`) to the last (`t = 0`).
    pub steps: Vec<StepCoeffs>,
}

crate::gpu_struct! {
    /// One sampler step for `ddpm.wgsl` (also used by `ddpm_init` with `c_x0 = c_xt = 0`, σ = 1).
    pub struct DdpmStepParams {
        pub n: u32,
        pub dim: u32,
        pub seed_lo: u32,
        pub seed_hi: u32,
        pub step_id: u32,
        pub c_x0: f32,
        pub c_xt: f32,
        pub sigma: f32,
        pub clip: f32,
    }
}

/// `ddpm.wgsl`.
pub const SHADER: crate::gpu::Shader = crate::gpu::Shader {
    name: "ddpm",
    source: include_str!("../../shaders/ddpm.wgsl"),
    prelude: &[DdpmStepParams::WGSL, crate::gpu::FINITE_WGSL],
    specialise: &[],
    f16: false,
};

impl DdpmConfig {
    /// Checks the step counts (0 < inference ≤ train ≤ 10 000) and the clip range.
    pub fn validate(&self) -> Result<()> {
        let (n, k) = (self.train_steps, self.inference_steps);
        if n == 0 || k == 0 || k > n || n > 10_000 {
            return Err(Error::config(
                "ddpm",
                format!("need 0 < inference_steps ≤ train_steps ≤ 10000, got {k} / {n}"),
            ));
        }
        if !(self.clip.is_finite() && self.clip > 0.0) {
            return Err(Error::config("ddpm.clip", "must be finite and > 0"));
        }
        Ok(())
    }
}

impl DdpmSchedule {
    /// Builds the schedule (after [`DdpmConfig::validate`]).
    ///
    /// ```
    /// use tinynav::diffusion::ddpm::{DdpmConfig, DdpmSchedule};
    ///
    /// let s = DdpmSchedule::new(DdpmConfig::default())?; // 10 steps, squaredcos_cap_v2
    /// assert_eq!(s.betas.len(), 10);
    /// assert_eq!((s.steps[0].t, s.steps[9].t), (9, 0));
    /// assert_eq!(s.steps[9].sigma, 0.0); // the last step adds no noise
    /// assert!(DdpmSchedule::new(DdpmConfig { inference_steps: 20, ..Default::default() }).is_err());
    /// # Ok::<(), tinynav::Error>(())
    /// ```
    pub fn new(config: DdpmConfig) -> Result<Self> {
        config.validate()?;
        let (n, k) = (config.train_steps, config.inference_steps);
        let alpha_bar = |t: f64| {
            ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        let betas: Vec<f32> = (0..n)
            .map(|i| {
                let (t1, t2) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999) as f32
            })
            .collect();
        // torch.cumprod over f32 alphas (1 − β rounded to f32) runs its product in f64 and
        // rounds each output once (diffusers' `alphas_cumprod`); an f32 running product drifts
        // by up to 19 ulp at 1000 steps.
        let mut alphas_cumprod = Vec::with_capacity(n);
        let mut acc = 1.0f64;
        for b in &betas {
            acc *= (1.0f32 - b) as f64;
            alphas_cumprod.push(acc as f32);
        }
        let ratio = n / k;
        let steps = (0..k)
            .rev()
            .map(|i| {
                let t = i * ratio;
                let prev = t as i64 - ratio as i64;
                let a_t = alphas_cumprod[t];
                let a_prev = if prev >= 0 {
                    alphas_cumprod[prev as usize]
                } else {
                    1.0
                };
                let (b_t, b_prev) = (1.0 - a_t, 1.0 - a_prev);
                let cur_alpha = a_t / a_prev;
                let cur_beta = 1.0 - cur_alpha;
                let c_x0 = (a_prev.sqrt() * cur_beta) / b_t;
                let c_xt = cur_alpha.sqrt() * b_prev / b_t;
                let sigma = if t > 0 {
                    (b_prev / b_t * cur_beta).max(1e-20).sqrt()
                } else {
                    0.0
                };
                StepCoeffs {
                    t: t as u32,
                    c_x0,
                    c_xt,
                    sigma,
                }
            })
            .collect();
        Ok(Self {
            config,
            betas,
            alphas_cumprod,
            steps,
        })
    }

    /// Uniform values for step `i` (or the initial noise for `None`) over `n` values of `dim` per
    /// stream.
    pub fn params(&self, step: Option<usize>, n: u32, dim: u32, seed: u64) -> DdpmStepParams {
        let (step_id, c_x0, c_xt, sigma) = match step {
            Some(i) => {
                let s = self.steps[i];
                (s.t, s.c_x0, s.c_xt, s.sigma)
            }
            None => (INIT_STEP, 0.0, 0.0, 1.0),
        };
        DdpmStepParams {
            n,
            dim,
            seed_lo: seed as u32,
            seed_hi: (seed >> 32) as u32,
            step_id,
            c_x0,
            c_xt,
            sigma,
            clip: self.config.clip,
            ..Default::default()
        }
    }
}

/// The initial sample: `streams × dim` standard normals (stream = candidate index).
pub fn initial_noise(seed: u64, streams: u32, dim: u32) -> Vec<f32> {
    (0..streams * dim)
        .map(|i| rng::normal(seed, i / dim, INIT_STEP, i % dim))
        .collect()
}

/// One sampler step on the CPU, in place on `x` (`streams × dim`), with the PRNG's noise.
pub fn step_cpu(s: &StepCoeffs, clip: f32, model_x0: &[f32], x: &mut [f32], dim: u32, seed: u64) {
    step_with_noise(s, clip, model_x0, x, |i| {
        rng::normal(seed, i as u32 / dim, s.t, i as u32 % dim)
    });
}

/// One sampler step with caller-supplied noise (tests feed diffusers' noise through this).
pub fn step_with_noise(
    s: &StepCoeffs,
    clip: f32,
    model_x0: &[f32],
    x: &mut [f32],
    noise: impl Fn(usize) -> f32,
) {
    for (i, (xv, &m)) in x.iter_mut().zip(model_x0).enumerate() {
        // An overflowed model (or state) poisons the value: the critic rejects its candidate.
        if !(m.is_finite() && xv.is_finite()) {
            *xv = f32::NAN;
            continue;
        }
        let x0 = m.clamp(-clip, clip);
        let mut v = s.c_x0 * x0 + s.c_xt * *xv;
        if s.sigma > 0.0 {
            v += s.sigma * noise(i);
        }
        *xv = v;
    }
}

/// Where a GPU sampler's noise comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseSource {
    /// The counter-based Philox stream of [`crate::diffusion::rng`] with this seed (the same
    /// numbers as [`initial_noise`] and [`step_cpu`]).
    Philox {
        /// Key of the stream.
        seed: u64,
    },
    /// The caller uploads `x_T` and each step's ε ([`DdpmGpu::run_with_noise`]): to replay another
    /// sampler's noise (diffusers' in the tests) or a robot's own generator.
    Injected,
}

/// Standalone GPU sampler over a pool of its own (tests, benches, apps that bring their own
/// model): initial noise, then each step with a given x0 prediction, in one submission. (In the
/// navigator the generator network writes the x0 prediction between the steps.)
pub struct DdpmGpu {
    built: crate::gpu::Built,
    x: crate::gpu::TensorId,
    x0: Vec<crate::gpu::TensorId>,
    /// Per-step ε tensors ([`NoiseSource::Injected`] only).
    eps: Vec<crate::gpu::TensorId>,
    noise: NoiseSource,
    n: u32,
}

impl DdpmGpu {
    /// A sampler for `streams × dim` values with Philox noise from `seed`.
    pub fn new(
        ctx: &crate::gpu::GpuContext,
        schedule: &DdpmSchedule,
        streams: u32,
        dim: u32,
        seed: u64,
    ) -> Result<Self> {
        Self::with_noise(ctx, schedule, streams, dim, NoiseSource::Philox { seed })
    }

    /// A sampler for `streams × dim` values whose noise comes from `noise`.
    pub fn with_noise(
        ctx: &crate::gpu::GpuContext,
        schedule: &DdpmSchedule,
        streams: u32,
        dim: u32,
        noise: NoiseSource,
    ) -> Result<Self> {
        let n = streams
            .checked_mul(dim)
            .filter(|&n| n > 0 && n <= 1 << 28)
            .ok_or_else(|| {
                Error::config(
                    "ddpm",
                    format!("streams × dim must be in 1..=2^28, got {streams} × {dim}"),
                )
            })?;
        let k = schedule.steps.len();
        let bytes = n as u64 * 4;
        let injected = noise == NoiseSource::Injected;
        let seed = match noise {
            NoiseSource::Philox { seed } => seed,
            NoiseSource::Injected => 0,
        };
        let mut g = crate::gpu::Graph::new();
        // `x` is host-written (x_T, or the poison the initial noise overwrites) and read back.
        let x = g.input("ddpm.x", bytes)?;
        g.keep(x);
        let x0 = (0..k)
            .map(|i| g.input(&format!("ddpm.x0.{i}"), bytes))
            .collect::<Result<Vec<_>>>()?;
        let eps = (0..if injected { k } else { 0 })
            .map(|i| g.input(&format!("ddpm.eps.{i}"), bytes))
            .collect::<Result<Vec<_>>>()?;
        if !injected {
            let u = g.uniform("ddpm.init", &schedule.params(None, n, dim, seed));
            g.op(&SHADER, "ddpm_init")
                .uniform("p", u)
                .bind("x", x)
                .dispatch(crate::gpu::flat_groups(n))?;
        }
        let entry = if injected {
            "ddpm_step_injected"
        } else {
            "ddpm_step"
        };
        for i in 0..k {
            let u = g.uniform("ddpm.step", &schedule.params(Some(i), n, dim, seed));
            let mut op = g
                .op(&SHADER, entry)
                .uniform("p", u)
                .bind("x", x)
                .bind("x0", x0[i]);
            if injected {
                op = op.bind("eps", eps[i]);
            }
            op.dispatch(crate::gpu::flat_groups(n))?;
        }
        g.read_back(&[x]);
        Ok(Self {
            built: g.build(ctx)?,
            x,
            x0,
            eps,
            noise,
            n,
        })
    }

    /// Sampling steps the schedule has.
    pub fn steps(&self) -> usize {
        self.x0.len()
    }

    /// Values per sample (`streams × dim`).
    pub fn len(&self) -> usize {
        self.n as usize
    }

    /// Always false (a sampler has at least one value); here for [`Self::len`]'s sake.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    fn check_steps(&self, what: &'static str, v: &[Vec<f32>], max: usize) -> Result<()> {
        if v.len() > max || v.iter().any(|s| s.len() != self.n as usize) {
            return Err(Error::Shape {
                what,
                expected: format!("at most {max} steps × {} values", self.n),
                got: format!(
                    "{} steps of {:?} values",
                    v.len(),
                    v.iter().map(Vec::len).collect::<Vec<_>>()
                ),
            });
        }
        Ok(())
    }

    /// Philox noise: the initial sample, then the first `x0_per_step.len()` steps (0 ..=
    /// [`Self::steps`]) with `x0_per_step[i]` as step `i`'s model output; returns the sample.
    pub fn run(&self, ctx: &crate::gpu::GpuContext, x0_per_step: &[Vec<f32>]) -> Result<Vec<f32>> {
        if self.noise == NoiseSource::Injected {
            return Err(Error::config(
                "ddpm",
                "this sampler takes injected noise: call run_with_noise",
            ));
        }
        self.check_steps("ddpm x0 predictions", x0_per_step, self.steps())?;
        self.submit(ctx, x0_per_step, 1 + x0_per_step.len())
    }

    /// Injected noise: `x_init` is `x_T`, `eps[i]` the noise of step `i` (ignored where the
    /// schedule's σ is 0, the last step); runs `x0_per_step.len()` steps and returns the sample.
    pub fn run_with_noise(
        &self,
        ctx: &crate::gpu::GpuContext,
        x_init: &[f32],
        x0_per_step: &[Vec<f32>],
        eps: &[Vec<f32>],
    ) -> Result<Vec<f32>> {
        if self.noise != NoiseSource::Injected {
            return Err(Error::config(
                "ddpm",
                "this sampler draws Philox noise: build it with NoiseSource::Injected",
            ));
        }
        self.check_steps("ddpm x0 predictions", x0_per_step, self.steps())?;
        if x_init.len() != self.n as usize || eps.len() != x0_per_step.len() {
            return Err(Error::Shape {
                what: "ddpm injected noise",
                expected: format!("x_T of {} and one ε per step run", self.n),
                got: format!("x_T of {}, {} ε", x_init.len(), eps.len()),
            });
        }
        self.check_steps("ddpm injected noise", eps, x0_per_step.len())?;
        if let Some(bad) = std::iter::once(x_init)
            .chain(eps.iter().map(Vec::as_slice))
            .position(|v| v.iter().any(|x| !x.is_finite()))
        {
            return Err(Error::config(
                "ddpm",
                if bad == 0 {
                    "x_T has a non-finite value".to_string()
                } else {
                    format!("ε of step {} has a non-finite value", bad - 1)
                },
            ));
        }
        let pool = &self.built.pool;
        for (t, v) in self.eps.iter().zip(eps) {
            pool.write(ctx, *t, v)?;
        }
        pool.write(ctx, self.x, x_init)?;
        self.submit(ctx, x0_per_step, x0_per_step.len())
    }

    fn submit(
        &self,
        ctx: &crate::gpu::GpuContext,
        x0_per_step: &[Vec<f32>],
        dispatches: usize,
    ) -> Result<Vec<f32>> {
        let pool = &self.built.pool;
        for (t, v) in self.x0.iter().zip(x0_per_step) {
            pool.write(ctx, *t, v)?;
        }
        if self.noise != NoiseSource::Injected {
            pool.fill_u32(ctx, self.x, 0xDEAD_BEEF)?;
        }
        let out = crate::gpu::submit_and_read(
            ctx,
            pool,
            |_| {},
            &self.built.dispatches[..dispatches],
            None,
            &[self.x],
        )?;
        Ok(bytemuck::cast_slice(&out.outputs[0]).to_vec())
    }
}
