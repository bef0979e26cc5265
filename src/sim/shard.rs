//! A suite split over machines: shard `K/N` runs every `N`-th scene from the `K`-th (all of a
//! scene's episodes together — an episode depends only on its scene and index, so a shard's
//! episodes are the unsharded run's), and [`merge`] puts the shards' reports back into the one
//! the whole suite would have given. Batch engines supply `K`: a Slurm array's task id, a
//! Kubernetes Indexed Job's completion index.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::sim::bench::{EpisodeResult, Suite, SuiteReport};
use crate::sim::scene::Family;

/// Shard `index` of `count` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// Which part, `0..count`.
    pub index: u32,
    /// How many parts.
    pub count: u32,
}

/// The most shards a suite may be split into.
pub const MAX_SHARDS: u32 = 100_000;

impl Shard {
    /// `"K/N"` with `0 ≤ K < N ≤` [`MAX_SHARDS`].
    pub fn parse(s: &str) -> Result<Shard> {
        let bad =
            |why: &str| Error::config("--shard", format!("{s:?}: {why} (expected K/N, 0 ≤ K < N)"));
        let (k, n) = s.split_once('/').ok_or_else(|| bad("no '/'"))?;
        let (k, n): (u32, u32) = (
            k.trim().parse().map_err(|_| bad("K is not a number"))?,
            n.trim().parse().map_err(|_| bad("N is not a number"))?,
        );
        if n == 0 || n > MAX_SHARDS || k >= n {
            return Err(bad("out of range"));
        }
        Ok(Shard { index: k, count: n })
    }

    /// The scenes of `suite` this shard runs (every `count`-th from `index`), same name and
    /// episodes per scene. Refuses a shard with no scene.
    pub fn of(&self, suite: &Suite) -> Result<Suite> {
        let scenes: Vec<_> = suite
            .scenes
            .iter()
            .enumerate()
            .filter(|(i, _)| *i as u32 % self.count == self.index)
            .map(|(_, s)| *s)
            .collect();
        if scenes.is_empty() {
            return Err(Error::config(
                "--shard",
                format!(
                    "shard {}/{} of suite {:?} has no scene ({} scenes): use fewer shards",
                    self.index,
                    self.count,
                    suite.name,
                    suite.scenes.len()
                ),
            ));
        }
        Ok(Suite {
            scenes,
            ..suite.clone()
        })
    }
}

/// The parts of one `K/N` split that a merge has been given (eval shards, dataset parts): refuses
/// a part of another split, out of range or given twice, and names the missing ones.
pub(crate) struct PartSet {
    count: u32,
    seen: Vec<bool>,
    /// What a part is called in the messages ("shard", "dataset part").
    noun: &'static str,
}

impl PartSet {
    /// An empty set of the `count` parts of a split.
    pub(crate) fn new(count: u32, noun: &'static str) -> Self {
        Self {
            count,
            seen: vec![false; count.min(MAX_SHARDS) as usize],
            noun,
        }
    }

    /// Takes part `sh`.
    pub(crate) fn add(&mut self, sh: Shard) -> Result<()> {
        let (count, noun) = (self.count, self.noun);
        let refuse = |why: String| Error::config("merge", why);
        if sh.count != count {
            return Err(refuse(format!(
                "{noun}s of different splits: {}/{} beside .../{count}",
                sh.index, sh.count
            )));
        }
        let Some(seen) = self.seen.get_mut(sh.index as usize) else {
            return Err(refuse(format!(
                "{noun} {}/{count} is out of range",
                sh.index
            )));
        };
        if std::mem::replace(seen, true) {
            return Err(refuse(format!("{noun} {}/{count} given twice", sh.index)));
        }
        Ok(())
    }

    /// Refuses an incomplete set, naming what is missing.
    pub(crate) fn finish(&self) -> Result<()> {
        let missing: Vec<usize> = (0..self.seen.len()).filter(|&k| !self.seen[k]).collect();
        if missing.is_empty() {
            return Ok(());
        }
        Err(Error::config(
            "merge",
            format!(
                "missing {}s {missing:?} of {}: merge needs them all",
                self.noun, self.count
            ),
        ))
    }
}

/// The shards' reports as the unsharded run's: the same episodes in the same order (scene `i`
/// of the suite was scene `i / N` of shard `i % N`), metrics recomputed, the wall time the
/// longest shard's. Refuses reports of different suites, planners or run settings, unsharded
/// ones, shards of different splits, a shard given twice or an episode in two shards, and names
/// the missing shards.
pub fn merge(mut parts: Vec<SuiteReport>) -> Result<SuiteReport> {
    let refuse = |why: String| Error::config("merge", why);
    let first = parts
        .first()
        .ok_or_else(|| refuse("no shard given".into()))?;
    let (suite, planner) = (first.suite.clone(), first.planner.clone());
    let config = serde_json::to_value(&first.config).map_err(|e| refuse(e.to_string()))?;
    let count = first
        .shard
        .ok_or_else(|| {
            refuse(format!(
                "{:?} is not a shard (run with --shard K/N)",
                first.suite
            ))
        })?
        .count;
    let mut seen = PartSet::new(count, "shard");
    for p in &parts {
        let Some(sh) = p.shard else {
            return Err(refuse(format!("a report of {:?} is not a shard", p.suite)));
        };
        if (p.suite.as_str(), p.planner.as_str()) != (suite.as_str(), planner.as_str()) {
            return Err(refuse(format!(
                "shards of different runs: suite {:?} / planner {:?} vs {:?} / {:?}",
                p.suite, p.planner, suite, planner
            )));
        }
        if serde_json::to_value(&p.config).map_err(|e| refuse(e.to_string()))? != config {
            return Err(refuse(format!(
                "shard {}/{} ran with other run settings (robot, tracker, noise, rates)",
                sh.index, sh.count
            )));
        }
        seen.add(sh)?;
    }
    seen.finish()?;
    let mut ids = std::collections::HashSet::new();
    for e in parts.iter().flat_map(|p| &p.episodes) {
        let id = (e.episode.family, e.episode.scene_seed, e.episode.index);
        if !ids.insert(id) {
            return Err(refuse(format!(
                "episode {} of scene {} ({}) is in two shards",
                id.2,
                id.1,
                id.0.name()
            )));
        }
    }
    parts.sort_by_key(|p| p.shard.map(|s| s.index));
    let wall_s = parts.iter().map(|p| p.wall_s).fold(0.0, f64::max);
    let config = parts[0].config.clone();
    // Each shard's episodes, grouped by scene in its order; then scene i from shard i % N.
    let mut by_shard: Vec<std::collections::VecDeque<Vec<EpisodeResult>>> = parts
        .into_iter()
        .map(|p| group_by_scene(p.episodes).into())
        .collect();
    let mut episodes = Vec::new();
    'scenes: loop {
        for q in by_shard.iter_mut() {
            match q.pop_front() {
                Some(scene) => episodes.extend(scene),
                None => break 'scenes,
            }
        }
    }
    if let Some(left) = by_shard.iter().find(|q| !q.is_empty()) {
        return Err(refuse(format!(
            "the shards' scene counts do not interleave ({} scenes left over): not one split of one suite",
            left.len()
        )));
    }
    let whole = Suite {
        name: suite,
        scenes: Vec::new(),
        episodes: 0,
        range: None,
    };
    Ok(SuiteReport::new(&whole, planner, config, episodes, wall_s))
}

/// Consecutive episodes of one scene together.
fn group_by_scene(episodes: Vec<EpisodeResult>) -> Vec<Vec<EpisodeResult>> {
    let mut out: Vec<Vec<EpisodeResult>> = Vec::new();
    let key = |e: &EpisodeResult| -> (Family, u64) { (e.episode.family, e.episode.scene_seed) };
    for e in episodes {
        match out.last_mut() {
            Some(g) if key(&g[0]) == key(&e) => g.push(e),
            _ => out.push(vec![e]),
        }
    }
    out
}
