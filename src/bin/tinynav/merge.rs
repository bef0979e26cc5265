//! `tinynav merge`: the `eval --shard K/N` folders of one run into the folder the unsharded run
//! would have written (summary.md, results.json, png/), or the `dataset --shard K/N` folders of
//! one export into the whole export (its files linked, or copied across file systems, and one
//! manifest.json).

use std::path::{Path, PathBuf};

use tinynav::sim::bench::SuiteReport;
use tinynav::{Error, Result};

use crate::io_err;

/// Arguments of `tinynav merge`.
#[derive(clap::Args)]
pub struct MergeArgs {
    /// `eval --shard K/N --out DIR` (or `dataset --shard K/N --out DIR`) folders, one per shard
    /// (any order).
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

fn read_report(dir: &Path) -> Result<SuiteReport> {
    let path = dir.join("results.json");
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    serde_json::from_str(&text).map_err(|e| Error::InvalidInput {
        what: "eval results.json",
        reason: format!("{}: {e}", path.display()),
    })
}

/// Reads every shard, merges (refusing mismatched, overlapping or incomplete sets), writes.
pub fn merge(a: MergeArgs) -> Result<()> {
    let dataset =
        |d: &PathBuf| d.join("manifest.json").is_file() && !d.join("results.json").exists();
    if a.shards.iter().all(dataset) {
        return merge_dataset(&a);
    }
    let parts = a
        .shards
        .iter()
        .map(|d| read_report(d))
        .collect::<Result<Vec<_>>>()?;
    let report = tinynav::sim::shard::merge(parts)?;
    crate::check_out_dir(&a.out)?;
    let png = a.out.join("png");
    std::fs::create_dir_all(&png).map_err(io_err(&png))?;
    for d in &a.shards {
        let Ok(entries) = std::fs::read_dir(d.join("png")) else {
            continue;
        };
        for e in entries.flatten().filter(|e| e.path().is_file()) {
            let to = png.join(e.file_name());
            std::fs::copy(e.path(), &to).map_err(io_err(&to))?;
        }
    }
    let md = report.markdown();
    crate::write_report(&a.out, &md, &report)?;
    out!("{md}");
    out!(
        "merged {} shards into {}/summary.md, results.json, png/",
        a.shards.len(),
        a.out.display()
    );
    Ok(())
}

/// `dataset --shard K/N` folders into one export: the parts' files in `out` (hard links where
/// the file system allows, else copies) and the merged manifest.
fn merge_dataset(a: &MergeArgs) -> Result<()> {
    let parts = a
        .shards
        .iter()
        .map(|d| {
            let path = d.join("manifest.json");
            let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
            serde_json::from_str(&text).map_err(|e| Error::InvalidInput {
                what: "dataset manifest.json",
                reason: format!("{}: {e}", path.display()),
            })
        })
        .collect::<Result<Vec<serde_json::Value>>>()?;
    let merged = tinynav::sim::dataset::merge_manifests(&parts)?;
    crate::check_out_dir(&a.out)?;
    let canon = |p: &Path| std::fs::canonicalize(p).ok();
    if a.shards.iter().any(|d| canon(d) == canon(&a.out)) {
        return Err(Error::config(
            "--out",
            "is one of the dataset parts: merge into a folder of its own",
        ));
    }
    std::fs::create_dir_all(&a.out).map_err(io_err(&a.out))?;
    let mut files = 0;
    for (d, m) in a.shards.iter().zip(&parts) {
        let names = m["shards"].as_array().into_iter().flatten();
        for name in names.filter_map(|e| e[0].as_str()) {
            let features = name.replacen("shard_", "features_", 1);
            for f in [name.to_string(), features] {
                let from = d.join(&f);
                if !from.is_file() {
                    continue;
                }
                let to = a.out.join(&f);
                if to.exists() {
                    std::fs::remove_file(&to).map_err(io_err(&to))?;
                }
                if std::fs::hard_link(&from, &to).is_err() {
                    std::fs::copy(&from, &to).map_err(io_err(&to))?;
                }
                files += 1;
            }
        }
    }
    let path = a.out.join("manifest.json");
    let json = serde_json::to_string_pretty(&merged).map_err(|e| Error::InvalidInput {
        what: "manifest",
        reason: e.to_string(),
    })?;
    std::fs::write(&path, json).map_err(io_err(&path))?;
    out!(
        "merged {} dataset parts ({} frames, {files} files) into {}",
        a.shards.len(),
        merged["frames"],
        a.out.display()
    );
    Ok(())
}
