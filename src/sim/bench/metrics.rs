//! What a run is judged by: SR with its Wilson interval, SPL, candidate diversity, and the
//! per-family tables.

use super::*;

/// How far (m) a candidate's midpoint must lie off the straight line to count as one side in
/// [`candidates_on_both_sides`] (issue #21's diagnostic).
pub const SIDE_OFFSET: f32 = 0.3;

/// Whether some candidate passes more than [`SIDE_OFFSET`] left of the line `from → to` and
/// another more than that right of it, each measured at half its samples.
pub fn candidates_on_both_sides(candidates: &[Vec<Vec2>], from: Vec2, to: Vec2) -> bool {
    let d = to - from;
    let len = d.length();
    if len.is_nan() || len <= 1e-6 {
        return false;
    }
    let dir = d / len;
    let (mut left, mut right) = (false, false);
    for c in candidates {
        if let Some(m) = c.get(c.len() / 2) {
            let off = dir.perp_dot(*m - from);
            left |= off > SIDE_OFFSET;
            right |= off < -SIDE_OFFSET;
        }
    }
    left && right
}

/// The largest distance between two candidates at half their samples (m).
pub fn candidate_spread(candidates: &[Vec<Vec2>]) -> f32 {
    let mids: Vec<Vec2> = candidates
        .iter()
        .filter_map(|c| c.get(c.len() / 2).copied())
        .collect();
    let mut best = 0.0f32;
    for (i, a) in mids.iter().enumerate() {
        for b in &mids[i + 1..] {
            best = best.max((*a - *b).length());
        }
    }
    best
}

/// Wilson score interval (95 %, z = 1.96) of `k` successes in `n` trials, in %.
pub fn wilson95(k: usize, n: usize) -> (f32, f32) {
    if n == 0 {
        return (0.0, 100.0);
    }
    let (k, n, z) = (k as f64, n as f64, 1.96f64);
    let p = k / n;
    let den = 1.0 + z * z / n;
    let mid = (p + z * z / (2.0 * n)) / den;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / den;
    (
        (100.0 * (mid - half)).max(0.0) as f32,
        (100.0 * (mid + half)).min(100.0) as f32,
    )
}

/// 95 % interval of a contact rate per 10 m from each episode's (contacts, metres driven): the
/// Poisson interval of the total count (Garwood's, by the Wilson–Hilferty approximation: within
/// 1 % of the exact bounds from k = 5, the upper one from k = 0), widened by the episodes' overdispersion (quasi-Poisson: contacts cluster in
/// the episodes that wedge, so they are not independent events). Rates inside one another's
/// interval are noise.
pub fn rate95(per_episode: &[(usize, f32)]) -> (f32, f32) {
    let len: f64 = per_episode.iter().map(|e| e.1 as f64).sum();
    if len <= 0.0 {
        return (0.0, 0.0);
    }
    let k: f64 = per_episode.iter().map(|e| e.0 as f64).sum();
    let rate = k / len;
    // Pearson dispersion over the episodes that drove; at least 1 (no narrower than Poisson).
    let driven: Vec<&(usize, f32)> = per_episode.iter().filter(|e| e.1 > 0.0).collect();
    let phi = if rate > 0.0 && driven.len() > 1 {
        let chi2: f64 = driven
            .iter()
            .map(|&&(c, l)| {
                let mu = rate * l as f64;
                (c as f64 - mu).powi(2) / mu
            })
            .sum();
        (chi2 / (driven.len() - 1) as f64).max(1.0)
    } else {
        1.0
    };
    let z = 1.96f64;
    let ke = k / phi;
    let lo = if ke > 0.0 {
        ke * (1.0 - 1.0 / (9.0 * ke) - z / (3.0 * ke.sqrt()))
            .max(0.0)
            .powi(3)
    } else {
        0.0
    };
    let k1 = ke + 1.0;
    let hi = k1 * (1.0 - 1.0 / (9.0 * k1) + z / (3.0 * k1.sqrt())).powi(3);
    let scale = 10.0 * phi / len;
    ((lo * scale) as f32, (hi * scale) as f32)
}

/// SPL of one episode: `S · ℓ / max(p, ℓ)`.
pub fn spl(success: bool, shortest: f32, path: f32) -> f32 {
    if !success || shortest <= 0.0 {
        return 0.0;
    }
    shortest / path.max(shortest)
}

/// The mean time per call over runs given as (calls, mean ms per call) (0 without calls).
pub(crate) fn mean_per_call(runs: impl Iterator<Item = (u32, f64)>) -> f64 {
    let (calls, ms) = runs.fold((0u32, 0.0f64), |(c, m), (k, x)| (c + k, m + x * k as f64));
    if calls > 0 { ms / calls as f64 } else { 0.0 }
}

/// Aggregate metrics of a set of episodes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Episodes.
    pub episodes: usize,
    /// Success rate (%).
    pub sr: f32,
    /// Wilson 95 % interval of `sr` (%): differences inside it are noise.
    #[serde(default)]
    pub sr_ci95: (f32, f32),
    /// Replanning steps answered by a fallback (rotate, turn, stop), % of planner calls.
    #[serde(default)]
    pub fallback_share: f32,
    /// Replanning steps answered by the route search (every candidate rejected), % of planner
    /// calls (not in `fallback_share`: the robot follows a way).
    #[serde(default)]
    pub route_share: f32,
    /// Mean candidate spread over the steps that showed candidates (m).
    #[serde(default)]
    pub candidate_spread: f32,
    /// Steps where the critic kept some candidates and rejected others, % of those steps.
    #[serde(default)]
    pub mixed_plans: f32,
    /// Steps with candidates on both sides of the line to the local goal, % of those steps.
    #[serde(default)]
    pub both_sides: f32,
    /// Steps where the critic chose another candidate than the first, % of those steps.
    #[serde(default)]
    pub picked_other: f32,
    /// Mean SPL, straight-line (NavDP), %.
    pub spl_straight: f32,
    /// Mean SPL, geodesic (Anderson et al.), %.
    pub spl_geodesic: f32,
    /// Contact onsets per 10 m driven.
    pub collisions_per_10m: f32,
    /// 95 % interval of `collisions_per_10m` ([`rate95`]).
    #[serde(default)]
    pub collisions_ci95: (f32, f32),
    /// Hard contact onsets per 10 m driven.
    pub hard_per_10m: f32,
    /// Episodes with at least one contact (%).
    pub with_contact: f32,
    /// The NavDP split of `with_contact`: episodes with contact that failed (%, of all episodes;
    /// the rest of `with_contact` succeeded despite the contact).
    #[serde(default)]
    pub with_contact_failed: f32,
    /// Mean path length (m).
    pub path_length: f32,
    /// Mean planner time per call (ms).
    pub planner_ms: f64,
}

impl Metrics {
    /// Aggregates `results`.
    pub fn of<'a>(results: impl IntoIterator<Item = &'a EpisodeResult>) -> Metrics {
        let r: Vec<&EpisodeResult> = results.into_iter().collect();
        let n = r.len();
        if n == 0 {
            return Metrics::default();
        }
        let nf = n as f32;
        let len: f32 = r.iter().map(|e| e.path_length).sum();
        let contacts: usize = r.iter().map(|e| e.contacts.len()).sum();
        let hard: usize = r
            .iter()
            .map(|e| e.contacts.iter().filter(|c| c.hard).count())
            .sum();
        let per10 = |k: usize| {
            if len > 0.0 {
                10.0 * k as f32 / len
            } else {
                0.0
            }
        };
        let ok = r.iter().filter(|e| e.success).count();
        let calls: u32 = r.iter().map(|e| e.planner_calls).sum();
        let cplans: u32 = r.iter().map(|e| e.candidate_plans).sum();
        let share = |k: f32, of: u32| if of > 0 { 100.0 * k / of as f32 } else { 0.0 };
        Metrics {
            episodes: n,
            sr: 100.0 * ok as f32 / nf,
            sr_ci95: wilson95(ok, n),
            fallback_share: share(r.iter().map(|e| e.fallbacks).sum::<u32>() as f32, calls),
            route_share: share(r.iter().map(|e| e.route_plans).sum::<u32>() as f32, calls),
            candidate_spread: if cplans > 0 {
                r.iter().map(|e| e.candidate_spread_sum).sum::<f32>() / cplans as f32
            } else {
                0.0
            },
            mixed_plans: share(r.iter().map(|e| e.mixed_plans).sum::<u32>() as f32, cplans),
            both_sides: share(
                r.iter().map(|e| e.both_sides_plans).sum::<u32>() as f32,
                cplans,
            ),
            picked_other: share(
                r.iter().map(|e| e.picked_other_plans).sum::<u32>() as f32,
                cplans,
            ),
            spl_straight: 100.0 * r.iter().map(|e| e.spl_straight).sum::<f32>() / nf,
            spl_geodesic: 100.0 * r.iter().map(|e| e.spl_geodesic).sum::<f32>() / nf,
            collisions_per_10m: per10(contacts),
            collisions_ci95: rate95(
                &r.iter()
                    .map(|e| (e.contacts.len(), e.path_length))
                    .collect::<Vec<_>>(),
            ),
            hard_per_10m: per10(hard),
            with_contact: 100.0 * r.iter().filter(|e| !e.contacts.is_empty()).count() as f32 / nf,
            with_contact_failed: 100.0
                * r.iter()
                    .filter(|e| !e.contacts.is_empty() && !e.success)
                    .count() as f32
                / nf,
            path_length: len / nf,
            planner_ms: mean_per_call(r.iter().map(|e| (e.planner_calls, e.planner_ms))),
        }
    }
}

/// A suite's results for one planner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SuiteReport {
    /// Suite name.
    pub suite: String,
    /// Planner name.
    pub planner: String,
    /// Run settings.
    pub config: RunConfig,
    /// Per family, in table order.
    pub families: Vec<(Family, Metrics)>,
    /// All episodes.
    pub overall: Metrics,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// Every episode.
    pub episodes: Vec<EpisodeResult>,
    /// The part of the suite this run was (`None`: all of it; [`crate::sim::shard::merge`]
    /// joins the parts).
    #[serde(default)]
    pub shard: Option<crate::sim::shard::Shard>,
}

impl SuiteReport {
    /// Builds the report from episode results.
    pub fn new(
        suite: &Suite,
        planner: String,
        config: RunConfig,
        episodes: Vec<EpisodeResult>,
        wall_s: f64,
    ) -> Self {
        let families = Family::ALL
            .iter()
            .filter_map(|&f| {
                let m = Metrics::of(episodes.iter().filter(|e| e.episode.family == f));
                (m.episodes > 0).then_some((f, m))
            })
            .collect();
        Self {
            suite: suite.name.clone(),
            planner,
            config,
            families,
            overall: Metrics::of(&episodes),
            wall_s,
            episodes,
            shard: None,
        }
    }

    /// The Markdown table (one row per family and overall).
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "Suite `{}`, planner `{}` ({} episodes, {:.0} s wall)\n\n\
             | family | episodes | SR % | SR 95 % CI | SPL % (straight) | SPL % (geodesic) | coll./10 m | coll. 95 % CI | hard/10 m | episodes w/ contact % | path m | planner ms/call | w/ contact: failed / succeeded % | fallback % of plans | candidate spread m | mixed accept/reject % | both sides % | pick ≠ candidate 0 % |\n\
             |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
            match self.shard {
                Some(sh) => format!("{} (shard {}/{})", self.suite, sh.index, sh.count),
                None => self.suite.clone(),
            },
            self.planner,
            self.overall.episodes,
            self.wall_s
        );
        let row = |name: &str, m: &Metrics| {
            format!(
                "| {name} | {} | {:.1} | {:.1}–{:.1} | {:.1} | {:.1} | {:.3} | {:.3}–{:.3} | {:.3} | {:.1} | {:.1} | {:.2} | {:.1} / {:.1} | {:.1} | {:.3} | {:.1} | {:.1} | {:.1} |\n",
                m.episodes,
                m.sr,
                m.sr_ci95.0,
                m.sr_ci95.1,
                m.spl_straight,
                m.spl_geodesic,
                m.collisions_per_10m,
                m.collisions_ci95.0,
                m.collisions_ci95.1,
                m.hard_per_10m,
                m.with_contact,
                m.path_length,
                m.planner_ms,
                m.with_contact_failed,
                m.with_contact - m.with_contact_failed,
                m.fallback_share,
                m.candidate_spread,
                m.mixed_plans,
                m.both_sides,
                m.picked_other
            )
        };
        for (f, m) in &self.families {
            s += &row(f.name(), m);
        }
        s += &row("**overall**", &self.overall);
        s
    }
}
