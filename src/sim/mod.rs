//! Procedural indoor simulator and closed-loop PointNav benchmark (feature `sim`).
//!
//! No Isaac Sim, Habitat or Matterport data is available here, so tinynav ships its own
//! simulator, modelled on the NavDP wheeled PointNav protocol (`../shared/DESIGN.md` §6):
//! - [`scene`]: seeded 2.5D worlds (oriented boxes and cylinders with heights) in four families;
//! - [`render`]: multi-threaded ray-cast RGB + metric depth for the runtime's [`Camera`], textured
//!   and shaded, with optional sensor corruption;
//! - [`robot`]: the disk robot, unicycle motion with contact handling that never tunnels, and a
//!   pure-pursuit tracker;
//! - [`gridplan`]: the exact grid planner on the true map (geodesic distances, reference paths);
//! - [`mod@bench`]: the `Planner` trait, episodes, the runner, suites and metrics;
//! - [`baselines`]: oracle, straight line, A* and DWA on the runtime's costmap, frontier
//!   exploration, and the navigator;
//! - [`explore`]: no-goal exploration (explored area, time to first contact);
//! - [`draw`]: top-down PNGs; [`dataset`]: training-frame export (sharded safetensors);
//! - [`shard`]: a suite split over machines (`--shard K/N`) and the shards merged back.
//!
//! [`Camera`]: crate::geometry::Camera

pub mod baselines;
pub mod bench;
pub mod dataset;
pub mod draw;
pub mod explore;
pub mod gridplan;
pub mod render;
pub mod robot;
pub mod scene;
pub mod shard;

pub use bench::{Episode, EpisodeResult, Observation, Planner, PlannerOutput, Suite, SuiteReport};
pub use scene::{Family, Scene};

/// SplitMix64: a tiny, seedable, portable generator (the simulator's only randomness).
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in [0, n) (n > 0).
    pub fn below(&mut self, n: u32) -> u32 {
        (((self.next_u64() >> 32) * n as u64) >> 32) as u32
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = self.unit().max(1e-7);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}
