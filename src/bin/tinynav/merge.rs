//! `tinynav merge`: the `eval --shard K/N` folders of one run into the folder the unsharded run
//! would have written (summary.md, results.json, png/).

use std::path::{Path, PathBuf};

use tinynav::sim::bench::SuiteReport;
use tinynav::{Error, Result};

use crate::io_err;

/// Arguments of `tinynav merge`.
#[derive(clap::Args)]
pub struct MergeArgs {
    /// `eval --shard K/N --out DIR` folders, one per shard (any order).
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
