//! `hf:owner/name` weights: parsing, a local path always winning, resolution in a Hugging Face
//! cache the test lays out itself (hf-hub's layout, `HF_HUB_CACHE`/`HF_HOME`), commit revisions,
//! offline errors that say where to put the file, and `tinynav encode --weights hf:…` end to end.
//! The machine cannot reach the hub, so downloading (feature `hf-download`) is not exercised.

use std::path::Path;

use tinynav::robot::hub::{self, HubSpec};

#[test]
fn specs_parse_and_bad_ones_are_typed_errors() {
    let s = HubSpec::parse("hf:depth-anything/Depth-Anything-V2-Small-hf")
        .unwrap()
        .unwrap();
    assert_eq!(s.repo, "depth-anything/Depth-Anything-V2-Small-hf");
    assert_eq!((s.revision.as_str(), s.file.as_deref()), ("main", None));
    let s = HubSpec::parse("hf:me/heads@v2/sub/h.safetensors")
        .unwrap()
        .unwrap();
    assert_eq!(s.repo, "me/heads");
    assert_eq!(s.revision, "v2");
    assert_eq!(s.file.as_deref(), Some("sub/h.safetensors"));
    assert!(HubSpec::parse("weights/heads.safetensors").is_none());
    for bad in [
        "hf:",
        "hf:onlyowner",
        "hf:a/b/../x",
        "hf:a b/c",
        "hf:a/.x",
        "hf:a/b@",
    ] {
        assert!(
            matches!(
                HubSpec::parse(bad),
                Some(Err(tinynav::Error::InvalidConfig { .. }))
            ),
            "{bad}"
        );
    }
}

fn layout(cache: &Path, repo: &str, commit: &str, files: &[(&str, &[u8])]) {
    let folder = cache.join(format!("models--{}", repo.replace('/', "--")));
    std::fs::create_dir_all(folder.join("refs")).unwrap();
    std::fs::write(folder.join("refs/main"), commit).unwrap();
    for (name, bytes) in files {
        let p = folder.join("snapshots").join(commit).join(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
}

/// Everything that reads the environment runs in this one test (tests share the process).
#[test]
fn resolution_in_a_laid_out_cache() {
    let scratch = tempfile::Builder::new()
        .prefix("tinynav-hub-")
        .tempdir()
        .unwrap();
    let root = scratch.path();
    let cache = root.join("hub");
    let commit = "0123456789abcdef0123456789abcdef01234567";
    layout(
        &cache,
        "owner/encoder",
        commit,
        &[
            ("model.safetensors", b"enc"),
            ("sub/other.safetensors", b"o"),
        ],
    );
    layout(
        &cache,
        "owner/heads",
        commit,
        &[("heads.safetensors", b"h"), ("heads.json", b"{}")],
    );
    // SAFETY: this is the only test in this binary that touches the environment.
    unsafe {
        std::env::remove_var("HF_HUB_CACHE");
        std::env::set_var("HF_HOME", root);
        std::env::set_var("HF_HUB_OFFLINE", "1");
    }
    assert_eq!(hub::cache_dir().unwrap(), cache);
    assert!(hub::offline());
    // A local file wins, even one whose name looks like a spec.
    let local = root.join("hf:owner");
    std::fs::create_dir_all(&local).unwrap();
    let lf = local.join("encoder");
    std::fs::write(&lf, b"local").unwrap();
    assert_eq!(
        hub::resolve(&lf.to_string_lossy(), "model.safetensors").unwrap(),
        lf
    );
    let r = hub::resolve("hf:owner/encoder", "model.safetensors");
    let r2 = hub::resolve(
        "hf:owner/encoder/sub/other.safetensors",
        "model.safetensors",
    );
    let r3 = hub::resolve(&format!("hf:owner/encoder@{commit}"), "model.safetensors");
    let heads = hub::resolve_heads("hf:owner/heads");
    let missing = hub::resolve("hf:owner/encoder/nothere.safetensors", "x");
    if cfg!(feature = "hf") {
        let snap = |repo: &str, f: &str| {
            cache
                .join(format!("models--{}", repo.replace('/', "--")))
                .join("snapshots")
                .join(commit)
                .join(f)
        };
        assert_eq!(r.unwrap(), snap("owner/encoder", "model.safetensors"));
        assert_eq!(r2.unwrap(), snap("owner/encoder", "sub/other.safetensors"));
        assert_eq!(r3.unwrap(), snap("owner/encoder", "model.safetensors"));
        let (hw, hj) = heads.unwrap();
        assert_eq!(hw, snap("owner/heads", "heads.safetensors"));
        assert_eq!(hj, snap("owner/heads", "heads.json"));
        let e = missing.unwrap_err().to_string();
        for want in [
            "HF_HUB_OFFLINE",
            "huggingface-cli download owner/encoder",
            "models--owner--encoder",
            "snapshots",
        ] {
            assert!(e.contains(want), "{want:?} not in {e}");
        }
        // HF_HUB_CACHE takes precedence over HF_HOME.
        let other = root.join("elsewhere");
        layout(
            &other,
            "owner/encoder",
            commit,
            &[("model.safetensors", b"2")],
        );
        unsafe { std::env::set_var("HF_HUB_CACHE", &other) };
        assert!(
            hub::resolve("hf:owner/encoder", "model.safetensors")
                .unwrap()
                .starts_with(&other)
        );
        unsafe { std::env::remove_var("HF_HUB_CACHE") };
    } else {
        for res in [r, r2, r3, missing] {
            let e = res.unwrap_err().to_string();
            assert!(e.contains("`hf` feature"), "{e}");
        }
        assert!(heads.is_err());
    }
}

/// `tinynav encode --weights hf:…` loads a stand-in checkpoint from a laid-out cache.
#[cfg(feature = "hf")]
#[test]
fn the_cli_loads_encoder_weights_by_repo_id() {
    use std::process::Command;
    let bin = env!("CARGO_BIN_EXE_tinynav");
    let scratch = tempfile::Builder::new()
        .prefix("tinynav-hub-cli-")
        .tempdir()
        .unwrap();
    let root = scratch.path();
    let cache = root.join("cache");
    std::fs::create_dir_all(root).unwrap();
    let w = root.join("w.safetensors");
    assert!(
        Command::new(bin)
            .args(["standin", "--out"])
            .arg(&w)
            .status()
            .unwrap()
            .success()
    );
    let commit = "fedcba9876543210fedcba9876543210fedcba98";
    layout(
        &cache,
        "me/standin",
        commit,
        &[("model.safetensors", &std::fs::read(&w).unwrap())],
    );
    let img = root.join("i.png");
    image::RgbImage::from_fn(56, 28, |x, y| image::Rgb([x as u8, y as u8, 9]))
        .save(&img)
        .unwrap();
    let run = |spec: &str, out: &std::path::PathBuf| {
        Command::new(bin)
            .env("HF_HUB_CACHE", &cache)
            .env("HF_HUB_OFFLINE", "1")
            .args([
                "encode",
                "--backend",
                "cpu",
                "--size",
                "56x28",
                "--weights",
                spec,
                "--image",
            ])
            .arg(&img)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };
    let out = root.join("f.safetensors");
    let o = run("hf:me/standin", &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let direct = root.join("g.safetensors");
    let o = run(&w.to_string_lossy(), &direct);
    assert!(o.status.success());
    // The same tokens (the files' metadata name their weights paths, which differ).
    let (a, b) = (
        std::fs::read(&out).unwrap(),
        std::fs::read(&direct).unwrap(),
    );
    let tok = |bytes: &[u8]| {
        safetensors::SafeTensors::deserialize(bytes)
            .unwrap()
            .tensor("tokens")
            .unwrap()
            .data()
            .to_vec()
    };
    assert_eq!(tok(&a), tok(&b));
    let o = run("hf:me/absent", &root.join("x.safetensors"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("huggingface-cli download me/absent"));
}
