//! DDPM sampling for the trajectory generator, with diffusers' `DDPMScheduler` semantics
//! (`beta_schedule="squaredcos_cap_v2"`, `prediction_type="sample"` (x0), `clip_sample=True`,
//! `variance_type="fixed_small"`, "leading" timestep spacing), and a counter-based PRNG that
//! gives the same Gaussian noise on the CPU and in WGSL.

pub mod ddpm;
pub mod rng;
