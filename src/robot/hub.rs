//! Weights by Hugging Face repo id: `hf:owner/name[@revision][/path/in/repo]`, resolved in the
//! Hugging Face cache (`$HF_HUB_CACHE`, else `$HF_HOME/hub`, else `~/.cache/huggingface/hub`) in
//! the `hf-hub` crate's layout, the one `huggingface-cli download` fills:
//! `models--owner--name/refs/<revision>` holds a commit, `snapshots/<commit>/<file>` the file.
//!
//! A local file always wins: a spec that names an existing path is that path, `hf:` or not. With
//! feature `hf-download` a file missing from the cache is downloaded into it, unless
//! `HF_HUB_OFFLINE=1`; without it (or offline) the error says where to put the file.

use std::path::PathBuf;

use crate::error::{Error, Result};

/// A parsed `hf:` spec.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HubSpec {
    /// `owner/name`.
    pub repo: String,
    /// Branch, tag or commit (`main` by default).
    pub revision: String,
    /// File in the repo, when the spec names one.
    pub file: Option<String>,
}

impl HubSpec {
    /// Parses `hf:owner/name[@revision][/file]`; `None` for a spec without the `hf:` prefix.
    pub fn parse(spec: &str) -> Option<Result<Self>> {
        let rest = spec.strip_prefix("hf:")?;
        let bad = |why: &str| {
            Error::config(
                "weights",
                format!("{spec:?}: {why} (expected hf:owner/name[@revision][/file])"),
            )
        };
        let mut parts = rest.splitn(3, '/');
        let (owner, name, file) = (parts.next(), parts.next(), parts.next());
        let (Some(owner), Some(name)) = (owner, name) else {
            return Some(Err(bad("no repo name")));
        };
        let (name, revision) = match name.split_once('@') {
            Some((n, r)) => (n, r.to_string()),
            None => (name, "main".to_string()),
        };
        let ok = |s: &str| {
            !s.is_empty()
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
                && !s.starts_with('.')
        };
        if !ok(owner) || !ok(name) || revision.is_empty() || revision.contains("..") {
            return Some(Err(bad("not a repo id")));
        }
        if file.is_some_and(|f| f.is_empty() || f.split('/').any(|p| p == ".." || p.is_empty())) {
            return Some(Err(bad("not a file path in the repo")));
        }
        Some(Ok(Self {
            repo: format!("{owner}/{name}"),
            revision,
            file: file.map(str::to_string),
        }))
    }
}

/// The hub cache folder: `$HF_HUB_CACHE`, else `$HF_HOME/hub`, else `~/.cache/huggingface/hub`.
pub fn cache_dir() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("HF_HUB_CACHE").filter(|v| !v.is_empty()) {
        return Ok(PathBuf::from(p));
    }
    if let Some(p) = std::env::var_os("HF_HOME").filter(|v| !v.is_empty()) {
        return Ok(PathBuf::from(p).join("hub"));
    }
    match std::env::var_os("HOME").filter(|v| !v.is_empty()) {
        Some(h) => Ok(PathBuf::from(h).join(".cache/huggingface/hub")),
        None => Err(Error::config(
            "weights",
            "no Hugging Face cache: set HF_HOME or HF_HUB_CACHE (HOME is not set either)",
        )),
    }
}

/// True when `HF_HUB_OFFLINE` is set to a true value (`1`, `true`, `yes`, `on`).
pub fn offline() -> bool {
    std::env::var("HF_HUB_OFFLINE").is_ok_and(|v| {
        matches!(
            v.trim().to_ascii_lowercase().as_str(),
            "1" | "true" | "yes" | "on"
        )
    })
}

/// Resolves a weights argument to a local file: an existing path as is, else an `hf:` spec
/// (`default_file` when it names none) in the cache, else the path (whose loader then reports it
/// missing).
pub fn resolve(spec: &str, default_file: &str) -> Result<PathBuf> {
    let local = PathBuf::from(spec);
    if local.exists() {
        return Ok(local);
    }
    match HubSpec::parse(spec) {
        None => Ok(local),
        Some(parsed) => {
            let h = parsed?;
            let file = h.file.clone().unwrap_or_else(|| default_file.to_string());
            fetch(&h, &file)
        }
    }
}

/// The heads pair (`.safetensors`, `.json`) of a weights argument: for an `hf:` repo spec
/// `heads.safetensors` and `heads.json` from the repo (a spec naming `x.safetensors` takes
/// `x.json` beside it); a local path takes the JSON beside it.
pub fn resolve_heads(spec: &str) -> Result<(PathBuf, PathBuf)> {
    let local = PathBuf::from(spec);
    if local.exists() || HubSpec::parse(spec).is_none() {
        let json = local.with_extension("json");
        return Ok((local, json));
    }
    let h = HubSpec::parse(spec).unwrap_or_else(|| Err(Error::config("weights", "unreachable")))?;
    let file = h
        .file
        .clone()
        .unwrap_or_else(|| "heads.safetensors".to_string());
    let json = match file.strip_suffix(".safetensors") {
        Some(stem) => format!("{stem}.json"),
        None => format!("{file}.json"),
    };
    Ok((fetch(&h, &file)?, fetch(&h, &json)?))
}

#[cfg_attr(not(feature = "hf"), allow(dead_code))]
fn repo_folder(repo: &str) -> String {
    format!("models--{}", repo.replace('/', "--"))
}

#[cfg_attr(not(feature = "hf"), allow(dead_code))]
fn not_cached(h: &HubSpec, file: &str, cache: &std::path::Path, why: &str) -> Error {
    let folder = cache.join(repo_folder(&h.repo));
    Error::Weights {
        what: format!("hf:{}@{} {file}", h.repo, h.revision),
        reason: format!(
            "not in the Hugging Face cache ({why}). Put it there with `huggingface-cli download \
             {} {file} --revision {}` on a machine with network and copy {} over, or lay it out \
             by hand: {}/refs/{} holding a commit id C and the file at {}/snapshots/C/{file} \
             (or pass a local path instead)",
            h.repo,
            h.revision,
            folder.display(),
            folder.display(),
            h.revision,
            folder.display()
        ),
    }
}

#[cfg(feature = "hf")]
fn fetch(h: &HubSpec, file: &str) -> Result<PathBuf> {
    use hf_hub::{Cache, Repo, RepoType};
    let dir = cache_dir()?;
    let repo = Repo::with_revision(h.repo.clone(), RepoType::Model, h.revision.clone());
    if let Some(p) = Cache::new(dir.clone()).repo(repo.clone()).get(file) {
        return Ok(p);
    }
    // A commit id as the revision names its snapshot directly (there is no ref for it).
    let direct = dir
        .join(repo_folder(&h.repo))
        .join("snapshots")
        .join(&h.revision)
        .join(file);
    if direct.is_file() {
        return Ok(direct);
    }
    if offline() {
        return Err(not_cached(h, file, &dir, "HF_HUB_OFFLINE is set"));
    }
    download(h, file, &dir, repo)
}

#[cfg(all(feature = "hf", feature = "hf-download"))]
fn download(h: &HubSpec, file: &str, dir: &std::path::Path, repo: hf_hub::Repo) -> Result<PathBuf> {
    let api = hf_hub::api::sync::ApiBuilder::from_cache(hf_hub::Cache::new(dir.to_path_buf()))
        .with_progress(false)
        .build()
        .map_err(|e| not_cached(h, file, dir, &format!("the hub client failed: {e}")))?;
    api.repo(repo)
        .get(file)
        .map_err(|e| not_cached(h, file, dir, &format!("download failed: {e}")))
}

#[cfg(all(feature = "hf", not(feature = "hf-download")))]
fn download(
    h: &HubSpec,
    file: &str,
    dir: &std::path::Path,
    _repo: hf_hub::Repo,
) -> Result<PathBuf> {
    Err(not_cached(
        h,
        file,
        dir,
        "this build resolves from the cache only; feature `hf-download` fetches",
    ))
}

#[cfg(not(feature = "hf"))]
fn fetch(h: &HubSpec, _file: &str) -> Result<PathBuf> {
    Err(Error::config(
        "weights",
        format!(
            "hf:{} needs tinynav built with the `hf` feature (cargo build --features hf), or \
             a local path",
            h.repo
        ),
    ))
}
