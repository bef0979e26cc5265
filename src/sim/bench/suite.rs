//! The suites (scenes × episodes, the `val` split) and the runner that plays one on a pool of
//! planners.

use super::*;

/// First training-scene index of the `val` suite: a dataset uses training scenes `0..frames/256`
/// per family (64 frames a scene, families in turn), so below 23 million frames none of the
/// validation scenes was trained on.
pub const VAL_SEED_OFFSET: u32 = 90_000;

/// A benchmark suite: scenes × episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Suite {
    /// Name.
    pub name: String,
    /// (family, scene seed) pairs.
    pub scenes: Vec<(Family, u64)>,
    /// Episodes per scene.
    pub episodes: u32,
    /// Start–goal distance override (else each family's range).
    pub range: Option<(f32, f32)>,
}

impl Suite {
    /// `smoke` (one short episode per family, for CI), `standard` (60 scenes × 10), `full`
    /// (60 scenes × 101 = the paper's 6060 episodes) or `val` (60 scenes × 10 with the standard
    /// suite's family mix, drawn from the *training* seeds at [`VAL_SEED_OFFSET`] on, which no
    /// dataset reaches: the suite to tune on, so the standard suite stays for reporting).
    pub fn named(name: &str) -> Result<Suite> {
        let scenes_by =
            |counts: [(Family, u32); 4], seed: fn(Family, u32) -> u64| -> Vec<(Family, u64)> {
                counts
                    .iter()
                    .flat_map(|&(f, n)| (0..n).map(move |i| (f, seed(f, i))))
                    .collect()
            };
        let scenes_of = |counts| scenes_by(counts, Family::eval_seed);
        let standard = [
            (Family::ClutteredEasy, 10),
            (Family::ClutteredHard, 10),
            (Family::Home, 20),
            (Family::Commercial, 20),
        ];
        Ok(match name {
            "smoke" => Suite {
                name: name.into(),
                scenes: scenes_of(Family::ALL.map(|f| (f, 1))),
                episodes: 1,
                range: Some((3.0, 6.0)),
            },
            "standard" => Suite {
                name: name.into(),
                scenes: scenes_of(standard),
                episodes: 10,
                range: None,
            },
            "full" => Suite {
                name: name.into(),
                scenes: scenes_of(standard),
                episodes: 101,
                range: None,
            },
            "val" => Suite {
                name: name.into(),
                scenes: scenes_by(standard, |f, i| f.train_seed(VAL_SEED_OFFSET + i)),
                episodes: 10,
                range: None,
            },
            _ => {
                return Err(Error::config(
                    "suite",
                    format!("{name:?}: one of smoke, standard, full, val"),
                ));
            }
        })
    }

    /// Generates every scene and samples its episodes (in parallel; deterministic).
    pub fn episodes(&self, spec: &RobotSpec) -> Result<Vec<(Scene, Vec<Episode>)>> {
        self.scenes
            .par_iter()
            .map(|&(family, seed)| {
                let scene = Scene::generate(family, seed);
                let map = TrueMap::new(&scene, MAP_RES);
                let range = self.range.unwrap_or(family.goal_range());
                let eps = (0..self.episodes)
                    .map(|i| {
                        Episode::sample(&scene, &map, i, range, spec).ok_or_else(|| {
                            Error::config(
                                "suite",
                                format!("scene {} {seed}: no episode {i} found", family.name()),
                            )
                        })
                    })
                    .collect::<Result<Vec<_>>>()?;
                Ok((scene, eps))
            })
            .collect()
    }
}

/// Makes a fresh planner (one per worker thread).
pub type PlannerFactory = dyn Fn() -> Result<Box<dyn Planner + Send>> + Sync;

/// One episode's run inside [`run_jobs`]: scene, episode, the worker's planner, the renderer.
pub(crate) type EpisodeJob<'a, R> =
    dyn Fn(&Scene, &Episode, &mut dyn Planner, &Renderer) -> Result<R> + Sync + 'a;

/// Runs `one` on every episode of `suite` with planners from `make` (one per worker; in parallel
/// when `parallel`), calling `progress(done, total)` after each; results in suite order.
/// Returns the planner's name and the results. Shared by [`run_suite`] and the exploration
/// runner.
pub(crate) fn run_jobs<R: Send>(
    suite: &Suite,
    cfg: &RunConfig,
    make: &PlannerFactory,
    parallel: bool,
    progress: &(dyn Fn(usize, usize) + Sync),
    one: &EpisodeJob<'_, R>,
) -> Result<(String, Vec<R>)> {
    cfg.validate()?;
    let scenes = suite.episodes(&cfg.robot)?;
    let renderer = Renderer::new(cfg.camera);
    let jobs: Vec<(usize, &Episode)> = scenes
        .iter()
        .enumerate()
        .flat_map(|(k, (_, eps))| eps.iter().map(move |e| (k, e)))
        .collect();
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    // The first planner names the run (and runs the serial case).
    let mut first = make()?;
    let name = first.name();
    let run_one = |planner: &mut Box<dyn Planner + Send>, (k, ep): &(usize, &Episode)| {
        let r = one(&scenes[*k].0, ep, planner.as_mut(), &renderer);
        let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        progress(d, total);
        r
    };
    let results: Vec<R> = if parallel {
        // Every pool thread runs an episode: no spinning encoder team beside one of them.
        crate::nn::team::without_team(|| {
            jobs.par_iter()
                .map_init(make, |p, job| match p {
                    Ok(p) => run_one(p, job),
                    Err(e) => Err(Error::config("planner", e.to_string())),
                })
                .collect::<Result<_>>()
        })?
    } else {
        jobs.iter()
            .map(|j| run_one(&mut first, j))
            .collect::<Result<_>>()?
    };
    Ok((name, results))
}

/// Runs every episode of `suite` with planners from `make` (one per worker; episodes run in
/// parallel when `parallel`). `progress(done, total)` is called after each episode. Results
/// are in suite order and do not depend on scheduling.
pub fn run_suite(
    suite: &Suite,
    cfg: &RunConfig,
    make: &PlannerFactory,
    parallel: bool,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SuiteReport> {
    let t0 = Instant::now();
    let (name, results) = run_jobs(suite, cfg, make, parallel, progress, &|scene, ep, p, r| {
        run_episode(scene, ep, p, r, cfg)
    })?;
    Ok(SuiteReport::new(
        suite,
        name,
        cfg.clone(),
        results,
        t0.elapsed().as_secs_f64(),
    ))
}
