//! Rust CPU heads vs their PyTorch twins (tools/make_heads_fixtures.py), and bad heads files.

mod common;

use common::*;
use safetensors::SafeTensors;
use tinynav::Error;
use tinynav::heads::HeadsWeights;

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");

#[test]
fn heads_match_pytorch() {
    let (h, bytes) = fixture_heads();
    check_against_pytorch(&h, &bytes, 1e-4);
}

/// The shipped trained heads (weights/heads.*) against PyTorch on the same weights
/// (tests/fixtures/heads_trained_io.safetensors, tools/make_heads_fixtures.py).
#[test]
fn trained_heads_match_pytorch() {
    let root = env!("CARGO_MANIFEST_DIR");
    let h = HeadsWeights::load(
        format!("{root}/weights/heads.safetensors"),
        format!("{root}/weights/heads.json"),
    )
    .unwrap();
    assert!(h.trained, "weights/heads.json records training");
    assert!(
        h.encoder_identity
            .as_deref()
            .is_some_and(|i| i.starts_with("standin")),
        "labelled as trained against the stand-in encoder"
    );
    h.check_encoder(&tinynav::encoder::weights::standin_identity(0))
        .unwrap();
    assert!(h.check_encoder("fnv64-0123456789abcdef").is_err());
    let bytes = std::fs::read(format!("{FIX}heads_trained_io.safetensors")).unwrap();
    check_against_pytorch(&h, &bytes, 1e-5);
}

fn check_against_pytorch(h: &HeadsWeights, bytes: &[u8], tol: f32) {
    let st = SafeTensors::deserialize(bytes).unwrap();
    let logits = h
        .egress(
            &f32s(&st, "tokens"),
            &f32s(&st, "goal_feat"),
            &f32s(&st, "patch_feat"),
            9,
            16,
        )
        .unwrap();
    let e = rel_err(&logits, &f32s(&st, "egress.logits"));
    eprintln!("egress rel err {e:.2e}");
    assert!(e <= tol, "egress: {e}");
    let outs = h.navpred(&f32s(&st, "bev")).unwrap();
    assert_eq!(outs.len(), 4);
    for (k, (lg, hd)) in outs.iter().enumerate() {
        let e1 = rel_err(lg, &f32s(&st, &format!("navpred.{k}.logits")));
        let e2 = rel_err(hd, &f32s(&st, &format!("navpred.{k}.heading")));
        eprintln!("navpred step {k}: logits {e1:.2e} heading {e2:.2e}");
        assert!(e1 <= tol && e2 <= tol, "navpred step {k}: {e1} {e2}");
    }
    let post = HeadsWeights::posterior(&outs[3].0);
    assert!(rel_err(&post, &f32s(&st, "posterior")) <= tol);
    let code = h.encode_posterior(&f32s(&st, "posterior")).unwrap();
    assert!(
        rel_err(&code, &f32s(&st, "generator.code")) <= tol,
        "posterior code"
    );
    let (g, v) = (f32s(&st, "goal"), f32s(&st, "vel"));
    for t in [9u32, 0] {
        let x0 = h
            .generator(&f32s(&st, "delta"), t, &code, [g[0], g[1]], [v[0], v[1]])
            .unwrap();
        let e = rel_err(&x0, &f32s(&st, &format!("generator.x0.t{t}")));
        eprintln!("generator t={t}: rel err {e:.2e}");
        assert!(e <= tol, "generator t={t}: {e}");
    }
}

#[test]
fn mismatched_heads_files_are_errors() {
    let json = std::fs::read_to_string(format!("{FIX}heads_random.json")).unwrap();
    let dir = std::env::temp_dir().join(format!("tinynav-heads-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = format!("{FIX}heads_random.safetensors");
    // Config that does not match the weights.
    let bad = json.replace("\"np_width\": 64", "\"np_width\": 32");
    assert_ne!(bad, json);
    std::fs::write(dir.join("bad.json"), &bad).unwrap();
    assert!(matches!(
        HeadsWeights::load(&w, dir.join("bad.json")),
        Err(Error::TensorShape { .. })
    ));
    // Wrong format tag.
    std::fs::write(
        dir.join("fmt.json"),
        json.replace("tinynav-heads/1", "other/9"),
    )
    .unwrap();
    assert!(matches!(
        HeadsWeights::load(&w, dir.join("fmt.json")),
        Err(Error::Weights { .. })
    ));
    // Not JSON, truncated weights, missing file.
    std::fs::write(dir.join("junk.json"), "{").unwrap();
    assert!(matches!(
        HeadsWeights::load(&w, dir.join("junk.json")),
        Err(Error::Weights { .. })
    ));
    let bytes = std::fs::read(&w).unwrap();
    std::fs::write(dir.join("trunc.safetensors"), &bytes[..bytes.len() / 3]).unwrap();
    assert!(matches!(
        HeadsWeights::load(
            dir.join("trunc.safetensors"),
            format!("{FIX}heads_random.json")
        ),
        Err(Error::Weights { .. })
    ));
    assert!(matches!(
        HeadsWeights::load(
            "/nonexistent.safetensors",
            format!("{FIX}heads_random.json")
        ),
        Err(Error::Io { .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}
