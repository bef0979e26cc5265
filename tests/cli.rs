//! The `tinynav` binary: stand-in weights → encode (CPU backend) → a safetensors of patch tokens;
//! bad arguments exit non-zero with a message.

use std::process::Command;

#[test]
fn standin_then_encode_writes_tokens() {
    let dir = std::env::temp_dir().join(format!("tinynav-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = dir.join("w.safetensors");
    let img = dir.join("i.png");
    let out = dir.join("f.safetensors");
    image::RgbImage::from_fn(90, 50, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 5) as u8, 77])
    })
    .save(&img)
    .unwrap();
    let bin = env!("CARGO_BIN_EXE_tinynav");
    let st = Command::new(bin)
        .args(["standin", "--out"])
        .arg(&w)
        .args(["--dtype", "f16"])
        .status()
        .unwrap();
    assert!(st.success());
    let st = Command::new(bin)
        .args(["encode", "--backend", "cpu", "--size", "56x28", "--weights"])
        .arg(&w)
        .arg("--image")
        .arg(&img)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let bytes = std::fs::read(&out).unwrap();
    let t = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(t.tensor("tokens").unwrap().shape(), &[2, 4, 384]);
    let bad = Command::new(bin)
        .args(["encode", "--backend", "cpu", "--size", "50x28", "--weights"])
        .arg(&w)
        .arg("--image")
        .arg(&img)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("multiple of 14"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `tinynav scene`, `eval` (smoke suite, straight line) and `dataset` write their files; bad
/// names are refused.
#[test]
fn scene_eval_and_dataset_commands() {
    let dir = std::env::temp_dir().join(format!("tinynav-cli-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bin = env!("CARGO_BIN_EXE_tinynav");
    let run = |args: &[&str]| Command::new(bin).args(args).output().unwrap();
    let png = dir.join("scene.png");
    let o = run(&[
        "scene",
        "--family",
        "commercial",
        "--seed",
        "4",
        "--png",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(image::open(&png).unwrap().width() > 100);
    let out = dir.join("eval");
    let o = run(&[
        "eval",
        "--suite",
        "smoke",
        "--planner",
        "straight",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(md.contains("| **overall** | 4 |"), "{md}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["episodes"].as_array().unwrap().len(), 4);
    // One PNG per family, each with its replanning steps as JSON beside it.
    let files: Vec<std::path::PathBuf> = std::fs::read_dir(out.join("png"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    let ext = |p: &std::path::PathBuf, e: &str| p.to_string_lossy().ends_with(e);
    assert_eq!(files.iter().filter(|p| ext(p, ".png")).count(), 4);
    let traces: Vec<_> = files.iter().filter(|p| ext(p, ".plans.json")).collect();
    assert_eq!(traces.len(), 4);
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(traces[0]).unwrap()).unwrap();
    let steps = t["steps"].as_array().unwrap();
    assert!(!steps.is_empty() && steps[0]["output"].is_string() && steps[0]["pose"].is_array());
    let ds = dir.join("ds");
    let o = run(&[
        "dataset",
        "--frames",
        "3",
        "--shard-size",
        "2",
        "--out",
        ds.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(ds.join("shard_00001.safetensors").exists() && ds.join("manifest.json").exists());
    for bad in [
        &["scene", "--family", "castle", "--png", "x.png"][..],
        &["eval", "--suite", "tiny", "--out", "x"][..],
        &["eval", "--suite", "smoke", "--replan-hz", "0", "--out", "x"][..],
        &["dataset", "--frames", "0", "--out", "x"][..],
        &["eval", "--suite", "smoke", "--episodes", "0", "--out", "x"][..],
        &[
            "eval",
            "--suite",
            "smoke",
            "--episodes",
            "4294967295",
            "--out",
            "x",
        ][..],
    ] {
        let o = run(bad);
        assert!(!o.status.success(), "{bad:?} should fail");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("tinynav:"),
            "{bad:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A closed or full stdout is an error exit, never a panic (`| head`, `> /dev/full`).
#[test]
fn full_or_closed_stdout_is_an_error_not_a_panic() {
    let bin = env!("CARGO_BIN_EXE_tinynav");
    let dir = std::env::temp_dir().join(format!("tinynav-cli-full-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let out = Command::new(bin)
        .args(["scene", "--family", "home", "--seed", "1", "--png"])
        .arg(dir.join("s.png"))
        .stdout(full)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains("stdout"), "{err}");
    // Closed pipe: the reader is gone before the writer prints.
    let mut child = Command::new(bin)
        .args(["scene", "--family", "home", "--seed", "1", "--png"])
        .arg(dir.join("s2.png"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(1), "a closed stdout exits 1: {err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Output checks happen before the work: an unwritable `eval --out`, `encode --out` equal to an
/// input, `--f16` on the CPU backend, an oversized `--size` (the token cap) and an unknown
/// `WGPU_BACKEND` all exit non-zero at once with a message naming the cause.
#[test]
fn bad_outputs_and_options_are_refused_up_front() {
    let dir = std::env::temp_dir().join(format!("tinynav-cli-out-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bin = env!("CARGO_BIN_EXE_tinynav");
    let w = dir.join("w.safetensors");
    let img = dir.join("i.png");
    image::RgbImage::from_fn(30, 20, |x, y| image::Rgb([x as u8, y as u8, 9]))
        .save(&img)
        .unwrap();
    assert!(
        Command::new(bin)
            .args(["standin", "--out"])
            .arg(&w)
            .status()
            .unwrap()
            .success()
    );
    let before = std::fs::read(&w).unwrap();
    let fails_with = |args: Vec<std::ffi::OsString>, env: Option<(&str, &str)>, text: &str| {
        let mut c = Command::new(bin);
        c.args(&args);
        if let Some((k, v)) = env {
            c.env(k, v);
        }
        let t = std::time::Instant::now();
        let o = c.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(err.contains(text), "{args:?}: {err}");
        assert!(t.elapsed().as_secs() < 20, "{args:?} ran before failing");
    };
    let os = |v: &[&str]| v.iter().map(std::ffi::OsString::from).collect::<Vec<_>>();
    // `encode` with `flags`, weights `wt` and output `out`.
    let encode = |flags: &[&str], wt: &std::path::Path, out: &std::path::Path| {
        let mut a = os(&["encode"]);
        a.extend(os(flags));
        a.extend([
            "--weights".into(),
            wt.into(),
            "--image".into(),
            img.clone().into(),
        ]);
        a.extend(["--out".into(), out.into()]);
        a
    };
    let tmp = dir.join("t.safetensors");
    fails_with(
        encode(&["--backend", "cpu"], &w, &w),
        None,
        "would be overwritten",
    );
    assert_eq!(
        std::fs::read(&w).unwrap(),
        before,
        "the weights were not touched"
    );
    fails_with(
        encode(&["--backend", "cpu", "--f16"], &w, &tmp),
        None,
        "--f16",
    );
    let big = ["--backend", "cpu", "--size", "4200x4200"];
    fails_with(encode(&big, &w, &tmp), None, "16384");
    fails_with(
        encode(&["--backend", "cpu"], &dir, &tmp),
        None,
        "not a regular file",
    );
    let bogus = Some(("WGPU_BACKEND", "bogus"));
    fails_with(
        encode(&["--backend", "gpu"], &w, &tmp),
        bogus,
        "names no backend",
    );
    // A file where the eval folder should be: refused before any episode runs.
    let blocker = dir.join("blocker");
    std::fs::write(&blocker, b"x").unwrap();
    let mut a = os(&[
        "eval",
        "--suite",
        "standard",
        "--planner",
        "straight",
        "--out",
    ]);
    a.push(blocker.join("sub").into());
    fails_with(a, None, "blocker");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `tinynav soak` reports memory and buffers and finishes clean on a short run.
#[test]
fn soak_command_reports_flat_memory() {
    let o = Command::new(env!("CARGO_BIN_EXE_tinynav"))
        .args(["soak", "--frames", "60", "--every", "20"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(text.contains("| 60 |"), "{text}");
    assert!(text.contains("soak done: RSS"), "{text}");
    assert!(text.contains("1 refused frames (expected 1)"), "{text}");
}

/// Heads whose JSON records another grid are refused by `eval` with the field named, and run
/// with `--allow-heads-mismatch`.
#[test]
fn heads_for_another_setup_need_the_override() {
    let dir = std::env::temp_dir().join(format!("tinynav-cli-heads-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/");
    std::fs::copy(
        format!("{root}heads.safetensors"),
        dir.join("h.safetensors"),
    )
    .unwrap();
    let json = std::fs::read_to_string(format!("{root}heads.json")).unwrap();
    let other = json.replacen("\"resolution\": 0.1", "\"resolution\": 0.05", 1);
    assert_ne!(other, json);
    std::fs::write(dir.join("h.json"), other).unwrap();
    let run = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_tinynav"))
            .args([
                "eval",
                "--suite",
                "smoke",
                "--family",
                "home",
                "--planner",
                "tinynav",
            ])
            .arg("--heads")
            .arg(dir.join("h.safetensors"))
            .arg("--out")
            .arg(dir.join("out"))
            .args(extra)
            .output()
            .unwrap()
    };
    let o = run(&[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("heads.grid"), "{err}");
    let o = run(&["--allow-heads-mismatch"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}
