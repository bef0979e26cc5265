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
    // The JSON's tensor list contradicts its config: caught before the weights are read.
    assert!(matches!(
        HeadsWeights::load(&w, dir.join("bad.json")),
        Err(Error::Weights { reason, .. }) if reason.contains("navpred.conv2")
    ));
    // Without the list, the weights themselves contradict the config.
    let mut j: serde_json::Value = serde_json::from_str(&bad).unwrap();
    j.as_object_mut().unwrap().remove("tensors");
    std::fs::write(dir.join("bad2.json"), j.to_string()).unwrap();
    assert!(matches!(
        HeadsWeights::load(&w, dir.join("bad2.json")),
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

/// Every size in the heads JSON is bounded before it sizes anything, and the JSON's camera, grid,
/// diffusion and encoder width are checked (the grid and camera against the navigator's).
#[test]
fn heads_json_sizes_and_setup_are_checked() {
    use tinynav::geometry::{Camera, GridSpec};
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{FIX}heads_random.json")).unwrap())
            .unwrap();
    let dir = std::env::temp_dir().join(format!("tinynav-heads-json-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = format!("{FIX}heads_random.safetensors");
    let load_with = |path: &[&str], v: serde_json::Value| {
        let mut j = json.clone();
        let mut o = &mut j;
        for k in &path[..path.len() - 1] {
            o = o.get_mut(*k).unwrap();
        }
        o[path[path.len() - 1]] = v;
        let p = dir.join(format!("{}.json", path.join("_")));
        std::fs::write(&p, j.to_string()).unwrap();
        HeadsWeights::load(&w, &p)
    };
    for (path, v, field) in [
        (
            &["heads", "np_steps"][..],
            serde_json::json!(10_000_000u64),
            "np_steps",
        ),
        (
            &["heads", "np_steps"][..],
            serde_json::json!(u64::MAX),
            "np_steps",
        ),
        (
            &["heads", "gen_hidden"][..],
            serde_json::json!(1u64 << 40),
            "gen_hidden",
        ),
        (&["heads", "gen_ctrl"][..], serde_json::json!(1), "gen_ctrl"),
        (
            &["heads", "bev_size"][..],
            serde_json::json!(70),
            "bev_size",
        ),
        (
            &["heads", "step_embed"][..],
            serde_json::json!(31),
            "step_embed",
        ),
        (
            &["heads", "residual_scale"][..],
            serde_json::json!(1e30),
            "residual_scale",
        ),
        (
            &["heads", "residual_scale"][..],
            serde_json::json!(-1.0),
            "residual_scale",
        ),
        (
            &["encoder", "dim"][..],
            serde_json::json!(768),
            "encoder.dim",
        ),
    ] {
        match load_with(path, v.clone()) {
            Err(Error::Weights { reason, .. }) => {
                assert!(reason.contains(field), "{path:?} = {v}: {reason}")
            }
            other => panic!(
                "{path:?} = {v}: expected a weights error, got {:?}",
                other.err()
            ),
        }
    }
    // Setup: the fixture's own matches the defaults; another camera, grid or sampler does not.
    let h = HeadsWeights::load(&w, format!("{FIX}heads_random.json")).unwrap();
    let (cam, grid, ddpm) = (
        Camera::default(),
        GridSpec::default(),
        tinynav::diffusion::ddpm::DdpmConfig::default(),
    );
    h.check_setup(&cam, &grid, &ddpm).unwrap();
    let mut wide = cam;
    wide.intrinsics = tinynav::geometry::camera::Intrinsics::from_hfov(640, 360, 90.0);
    let mut tall = cam;
    tall.extrinsics.height = 0.8;
    let fine = GridSpec {
        resolution: 0.05,
        ..grid
    };
    let long = tinynav::diffusion::ddpm::DdpmConfig {
        train_steps: 100,
        inference_steps: 10,
        ..ddpm
    };
    for (what, r) in [
        ("hfov", h.check_setup(&wide, &grid, &ddpm)),
        ("height", h.check_setup(&tall, &grid, &ddpm)),
        ("grid", h.check_setup(&cam, &fine, &ddpm)),
        ("diffusion", h.check_setup(&cam, &grid, &long)),
    ] {
        assert!(
            matches!(r, Err(Error::InvalidConfig { field, .. }) if field.starts_with("heads.")),
            "{what}: {r:?}"
        );
    }
    // Cleared on purpose, the heads run anywhere.
    let mut free = h.clone();
    free.trained_for = Default::default();
    free.check_setup(&wide, &fine, &long).unwrap();
    // A JSON with another schedule is refused for any sampler.
    let h2 = load_with(
        &["diffusion", "prediction_type"],
        serde_json::json!("epsilon"),
    )
    .unwrap();
    assert!(h2.check_setup(&cam, &grid, &ddpm).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The navigation predictor with its convolutions on the bf16 matrix units (the CPU navigator's
/// `Precision::Bf16Weights`) against PyTorch's f32 outputs on the shipped heads: within bf16's
/// rounding (2e-2 relative written), and the posterior's arg-max cell the same. Says which tier
/// ran; without AMX `use_bf16` declines and the f32 path is checked at its own tolerance.
#[test]
fn bf16_navpred_and_posterior_code_match_pytorch_within_bf16_rounding() {
    let root = env!("CARGO_MANIFEST_DIR");
    let mut h = HeadsWeights::load(
        format!("{root}/weights/heads.safetensors"),
        format!("{root}/weights/heads.json"),
    )
    .unwrap();
    let on = h.use_bf16();
    let tier = tinynav::nn::bf16::tier().name();
    eprintln!(
        "tier {tier}: navpred convolutions in {}",
        if on { "bf16" } else { "f32" }
    );
    let tol = if on { 2e-2 } else { 1e-5 };
    let bytes = std::fs::read(format!("{FIX}heads_trained_io.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let outs = h.navpred(&f32s(&st, "bev")).unwrap();
    for (k, (lg, hd)) in outs.iter().enumerate() {
        let e1 = rel_err(lg, &f32s(&st, &format!("navpred.{k}.logits")));
        let e2 = rel_err(hd, &f32s(&st, &format!("navpred.{k}.heading")));
        eprintln!("navpred step {k} ({tier}): logits {e1:.2e} heading {e2:.2e}");
        assert!(e1 <= tol && e2 <= tol, "navpred step {k}: {e1} {e2}");
    }
    let argmax = |v: &[f32]| {
        v.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
    };
    let post = HeadsWeights::posterior(&outs[3].0);
    assert_eq!(argmax(&post), argmax(&f32s(&st, "posterior")));
    // The posterior encoder's convolutions run on the same tiles.
    let code = h.encode_posterior(&f32s(&st, "posterior")).unwrap();
    let e = rel_err(&code, &f32s(&st, "generator.code"));
    eprintln!("posterior code ({tier}): rel err {e:.2e}");
    assert!(e <= tol, "posterior code: {e}");
}

/// The centred-box probe (issue #21) on the shipped heads: a 1 m box centred between the robot
/// and g_t = (4, 0), the floor in view observed free. The posterior must go round it and the
/// generator's 64 samples must too — none through the box, some on each side of it (a
/// collapsed generator averages the two ways into one curve through the box).
#[test]
#[ignore = "issue #21's acceptance probe, not met yet: the shipped heads put 64 of 64 samples \
            through the box (BENCHMARKS.md, 2026-12-19); run with --ignored"]
fn centred_box_probe_shipped_heads_go_round_on_both_sides() {
    let (through, left, right) = centred_box_probe(0.0, false);
    assert_eq!(through, 0, "no sample through the box");
    assert!(
        left > 0 && right > 0,
        "both ways round: {left} left, {right} right"
    );
}

/// The centred-box probe's counts (through, left, right) of 64 samples, their control points
/// refined towards `clearance` (m; 0 = not refined, [`tinynav::geometry::refine`]); with
/// `sides`, 32 samples are conditioned on each half of the posterior
/// ([`tinynav::navigator::sides`]) instead of all 64 on the whole.
fn centred_box_probe(clearance: f32, sides: bool) -> (u32, u32, u32) {
    use tinynav::diffusion::ddpm::{DdpmConfig, DdpmSchedule, initial_noise, step_cpu};
    use tinynav::geometry::GridSpec;
    use tinynav::geometry::bspline::{GREVILLE_8, basis_matrix, de_boor};
    use tinynav::geometry::refine::{self, RefineParams};
    // The shipped heads, or (measuring a retrained set) the folder in TINYNAV_PROBE_HEADS.
    let dir = std::env::var("TINYNAV_PROBE_HEADS")
        .unwrap_or_else(|_| format!("{}/weights", env!("CARGO_MANIFEST_DIR")));
    let h = HeadsWeights::load(
        format!("{dir}/heads.safetensors"),
        format!("{dir}/heads.json"),
    )
    .unwrap();
    let grid = GridSpec::default();
    let n = grid.cells();
    let g_t = glam::Vec2::new(4.0, 0.0);
    let in_box = |p: glam::Vec2| (p.x - 2.0).abs() < 0.5 && p.y.abs() < 0.5;
    let mut bev = vec![0.0f32; 3 * n];
    for i in 0..n {
        let p = grid.cell_centre(i as u32 / grid.cols, i as u32 % grid.cols);
        let seen = p.x > 1.0 && p.y.atan2(p.x).abs() < 0.59;
        // What the camera sees: the box's front, free floor beside it, not behind it.
        let behind = p.x > 2.5 && (p.y / p.x).abs() < 0.5 / 1.5;
        bev[i] = in_box(p) as u32 as f32;
        bev[n + i] = (seen && !in_box(p) && !behind) as u32 as f32;
        bev[2 * n + i] = (-(p - g_t).length_squared() / (2.0 * 0.3 * 0.3)).exp();
    }
    let occ: Vec<u32> = (0..n)
        .map(|i| {
            if bev[i] > 0.5 {
                tinynav::geometry::occupancy::OCCUPIED
            } else {
                0
            }
        })
        .collect();
    let dist = tinynav::geometry::edt::edt_cpu(&grid, &occ).unwrap().dist;
    let outs = h.navpred(&bev).unwrap();
    let post =
        tinynav::geometry::Grid::new("P", grid, HeadsWeights::posterior(&outs.last().unwrap().0))
            .unwrap();
    use tinynav::navigator::sides::{Side, groups, side_posterior};
    // Where P puts its mass beside the box (x in 1.5..2.5 m): left and right of it with room for
    // the robot (|y| > 0.75 m), and in the band a path through the box would take (|y| < 0.5 m).
    let band = |lo: f32, hi: f32, sign: f32| -> f32 {
        (0..n)
            .filter(|&i| {
                let p = grid.cell_centre(i as u32 / grid.cols, i as u32 % grid.cols);
                (1.5..2.5).contains(&p.x) && (lo..hi).contains(&(sign * p.y))
            })
            .map(|i| post[i])
            .sum()
    };
    eprintln!(
        "posterior at x 1.5–2.5 m: left of the box (y > 0.75) {:.3}, right (y < −0.75) {:.3}, \
         in the box's band (|y| < 0.5) {:.3}",
        band(0.75, 9.0, 1.0),
        band(0.75, 9.0, -1.0),
        band(-0.5, 0.5, 1.0)
    );
    let sched = DdpmSchedule::new(DdpmConfig::default()).unwrap();
    let (nc, seed) = (64u32, 7u64);
    let codes: Vec<(std::ops::Range<u32>, Vec<f32>)> = groups(nc, if sides { 32 } else { 0 })
        .into_iter()
        .filter(|(r, _)| !r.is_empty())
        .map(|(r, side): (_, Option<Side>)| {
            let p = side
                .and_then(|s| side_posterior(&post, g_t, s))
                .unwrap_or_else(|| post.clone());
            (r, h.encode_posterior(&p).unwrap())
        })
        .collect();
    let mut x = initial_noise(seed, nc, 12);
    let mut x0 = vec![0.0f32; x.len()];
    for st in &sched.steps {
        for (r, code) in &codes {
            let rows = r.start as usize * 12..r.end as usize * 12;
            let out = h
                .generator(&x[rows.clone()], st.t, code, [g_t.x, g_t.y], [0.3, 0.0])
                .unwrap();
            x0[rows].copy_from_slice(&out);
        }
        step_cpu(st, sched.config.clip, &x0, &mut x, 12, seed);
    }
    let scale = h.config.residual_scale;
    let (mut through, mut left, mut right) = (0, 0, 0);
    for cand in x.chunks_exact(12) {
        let mut ctrl: Vec<[f32; 2]> = GREVILLE_8
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let d = if (1..7).contains(&i) {
                    glam::Vec2::new(cand[2 * (i - 1)], cand[2 * (i - 1) + 1])
                } else {
                    glam::Vec2::ZERO
                };
                (g_t * *g + scale * d).to_array()
            })
            .collect();
        if clearance > 0.0 {
            let p = RefineParams::new(1, 8, 32, 8, clearance);
            let flat: &mut [f32] = bytemuck::cast_slice_mut(&mut ctrl);
            refine::refine_cpu(&p, &grid.params(), &basis_matrix(8, 32), &dist, flat).unwrap();
        }
        // u over [0, n − 3] = [0, 5] for 8 control points.
        let pts: Vec<glam::Vec2> = (0..=64)
            .map(|k| glam::Vec2::from(de_boor(&ctrl, 5.0 * k as f32 / 64.0)))
            .collect();
        through += pts.iter().any(|&p| in_box(p)) as u32;
        let mid = pts
            .iter()
            .min_by(|a, b| (a.x - 2.0).abs().total_cmp(&(b.x - 2.0).abs()))
            .unwrap();
        left += (mid.y > 0.3) as u32;
        right += (mid.y < -0.3) as u32;
    }
    eprintln!(
        "centred box (sides {sides}), refined to {clearance} m: {through}/64 through, {left} left, \
         {right} right"
    );
    (through, left, right)
}

#[test]
#[ignore = "measurement"]
fn centred_box_probe_refinement_sweep() {
    for sides in [false, true] {
        for c in [0.0, 0.3, 0.35, 0.45] {
            centred_box_probe(c, sides);
        }
    }
}
