//! Bounded fuzzing on stable Rust: mutated inputs for the three loaders (encoder weights, heads
//! safetensors + JSON, images) and for `Navigator::plan`. Every call must return (an `Ok` or a
//! typed error) — a panic fails the test and prints the seed and the case to replay it with.
//!
//! CI runs the default budget (seconds). A longer run (see docs/ARCHITECTURE.md, "Hardening"):
//! `TINYNAV_FUZZ_ITERS=200 cargo test --release --test fuzz -- --nocapture` multiplies every
//! target's iterations by 200; `TINYNAV_TEST_SEED=S` replays one seed. `fuzz/` holds cargo-fuzz
//! targets over the same entry points for machines with a nightly toolchain.

mod common;

use std::panic::{AssertUnwindSafe, catch_unwind};

use common::*;
use glam::Vec2;
use tinynav::encoder::cpu::CpuEncoder;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, InputSize, Precision};
use tinynav::heads::HeadsWeights;
use tinynav::navigator::{ContactReport, Pose2};
use tinynav::{Navigator, NavigatorConfig};

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");

/// Iterations of a target: `base` × TINYNAV_FUZZ_ITERS (default 1).
fn iters(base: usize) -> usize {
    let k: usize = std::env::var("TINYNAV_FUZZ_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    base * k.max(1)
}

/// Runs `f`, failing with the target, iteration and seed when it panics.
fn no_panic<T>(target: &str, i: usize, seed_note: &str, f: impl FnOnce() -> T) -> T {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(v) => v,
        Err(e) => {
            let msg = e
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            panic!("{target}: iteration {i} panicked ({seed_note}): {msg}")
        }
    }
}

const INTERESTING_F32: [f32; 9] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::MAX,
    -f32::MAX,
    1e30,
    0.0,
    -0.0,
    f32::MIN_POSITIVE,
];

/// 1–8 byte-level mutations: bit flips, interesting bytes and f32s, truncation, duplication,
/// insertion, and edits of the leading length field (the safetensors header size).
fn mutate(rng: &mut Rng, base: &[u8]) -> Vec<u8> {
    let mut b = base.to_vec();
    for _ in 0..1 + rng.below(8) {
        if b.is_empty() {
            b.push(rng.below(256) as u8);
            continue;
        }
        let at = rng.below(b.len() as u32) as usize;
        match rng.below(8) {
            0 => b[at] ^= 1 << rng.below(8),
            1 => b[at] = [0u8, 0xff, 0x7f, 0x80, b'{', b'"'][rng.below(6) as usize],
            2 => {
                let v = INTERESTING_F32[rng.below(INTERESTING_F32.len() as u32) as usize];
                let at = at.min(b.len().saturating_sub(4));
                let n = 4.min(b.len() - at);
                b[at..at + n].copy_from_slice(&v.to_le_bytes()[..n]);
            }
            3 => b.truncate(at),
            4 => {
                let end = (at + 1 + rng.below(64) as usize).min(b.len());
                let chunk = b[at..end].to_vec();
                b.splice(at..at, chunk);
            }
            5 => {
                let n = 1 + rng.below(16) as usize;
                let junk: Vec<u8> = (0..n).map(|_| rng.below(256) as u8).collect();
                b.splice(at..at, junk);
            }
            6 if b.len() >= 8 => {
                let v = [0u64, 1, 7, u64::MAX, 1 << 40, b.len() as u64 * 2][rng.below(6) as usize];
                b[..8].copy_from_slice(&v.to_le_bytes());
            }
            _ => {
                let end = (at + 1 + rng.below(32) as usize).min(b.len());
                b.drain(at..end);
            }
        }
    }
    b
}

/// Text mutations for JSON: numbers replaced by extreme ones, characters dropped or doubled,
/// values swapped for other types.
fn mutate_json(rng: &mut Rng, base: &str) -> String {
    let mut s = base.to_string();
    for _ in 0..1 + rng.below(4) {
        let chars: Vec<char> = s.chars().collect();
        if chars.is_empty() {
            break;
        }
        let at = rng.below(chars.len() as u32) as usize;
        match rng.below(5) {
            0 | 1 => {
                // The number at or after `at`.
                let Some(start) = (at..chars.len()).find(|&i| chars[i].is_ascii_digit()) else {
                    continue;
                };
                let end = (start..chars.len())
                    .find(|&i| !(chars[i].is_ascii_digit() || chars[i] == '.' || chars[i] == 'e'))
                    .unwrap_or(chars.len());
                let v = [
                    "0",
                    "-1",
                    "1e30",
                    "1e400",
                    "18446744073709551615",
                    "4294967296",
                    "10000000",
                    "0.0001",
                    "3",
                ][rng.below(9) as usize];
                s = chars[..start]
                    .iter()
                    .chain(v.chars().collect::<Vec<_>>().iter())
                    .chain(chars[end..].iter())
                    .collect();
            }
            2 => {
                s = chars
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != at)
                    .map(|(_, c)| c)
                    .collect()
            }
            3 => {
                let v = ["null", "true", "\"x\"", "[]", "{}"][rng.below(5) as usize];
                let Some(start) = (at..chars.len()).find(|&i| chars[i].is_ascii_digit()) else {
                    continue;
                };
                let end = (start..chars.len())
                    .find(|&i| !(chars[i].is_ascii_digit() || chars[i] == '.'))
                    .unwrap_or(chars.len());
                s = chars[..start]
                    .iter()
                    .chain(v.chars().collect::<Vec<_>>().iter())
                    .chain(chars[end..].iter())
                    .collect();
            }
            _ => {
                let c = chars[at];
                s = chars[..=at]
                    .iter()
                    .chain(std::iter::once(&c))
                    .chain(chars[at + 1..].iter())
                    .collect();
            }
        }
    }
    s
}

#[test]
fn fuzz_encoder_weights_loader() {
    let mut rng = Rng::fresh("fuzz_encoder_weights");
    let cfg = small_encoder_config();
    let base = std::fs::read(format!("{FIX}encoder_small_weights.safetensors")).unwrap();
    let size = InputSize {
        height: 28,
        width: 42,
    };
    let pixels = vec![0.25f32; 3 * 28 * 42];
    let (mut ok, n) = (0, iters(300));
    for i in 0..n {
        let bytes = mutate(&mut rng, &base);
        no_panic("encoder weights", i, "TINYNAV_TEST_SEED above", || {
            if let Ok(w) = EncoderWeights::from_bytes(&bytes, &cfg) {
                ok += 1;
                let enc = CpuEncoder::new(std::sync::Arc::new(w)).expect("validated weights");
                let _ = enc.encode_pixels(&pixels, size);
            }
        });
    }
    eprintln!("encoder weights: {n} mutated files, {ok} still loaded (and encoded)");
}

#[test]
fn fuzz_heads_loader() {
    let mut rng = Rng::fresh("fuzz_heads");
    let base_w = std::fs::read(format!("{FIX}heads_random.safetensors")).unwrap();
    let base_j = std::fs::read_to_string(format!("{FIX}heads_random.json")).unwrap();
    let dir = std::env::temp_dir().join(format!("tinynav-fuzz-heads-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (wp, jp) = (dir.join("h.safetensors"), dir.join("h.json"));
    let (mut ok, n) = (0, iters(200));
    for i in 0..n {
        // Mutate the weights, the JSON, or both.
        let which = rng.below(3);
        let w = if which != 1 {
            mutate(&mut rng, &base_w)
        } else {
            base_w.clone()
        };
        let j = if which != 0 {
            mutate_json(&mut rng, &base_j)
        } else {
            base_j.clone()
        };
        std::fs::write(&wp, &w).unwrap();
        std::fs::write(&jp, &j).unwrap();
        no_panic("heads", i, "TINYNAV_TEST_SEED above", || {
            if let Ok(h) = HeadsWeights::load(&wp, &jp) {
                ok += 1;
                // What loaded runs: the egress head on zeros of the shapes it declares.
                let c = &h.config;
                let (gh, gw) = (3, 5);
                let _ = h.egress(
                    &vec![0.1; gh * gw * c.token_dim],
                    &vec![0.0; c.goal_features],
                    &vec![0.0; gh * gw * c.patch_features],
                    gh,
                    gw,
                );
            }
        });
    }
    eprintln!("heads: {n} mutated file pairs, {ok} still loaded");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn fuzz_image_decoders() {
    use image::ImageEncoder;
    let mut rng = Rng::fresh("fuzz_images");
    let (w, h) = (37u32, 23u32);
    let rgb: Vec<u8> = (0..w * h * 3).map(|_| rng.below(256) as u8).collect();
    let depth: Vec<u16> = (0..w * h).map(|_| rng.below(8000) as u16).collect();
    let mut png_rgb = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png_rgb)
        .write_image(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .unwrap();
    let mut png_depth = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png_depth)
        .write_image(
            bytemuck::cast_slice(&depth), // native-endian u16, as image expects
            w,
            h,
            image::ExtendedColorType::L16,
        )
        .unwrap();
    let mut jpg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new(&mut jpg)
        .write_image(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .unwrap();
    // The clean files decode as written.
    let (d, dw, dh) = tinynav::frames::decode_depth(&png_depth, 0.001).unwrap();
    assert_eq!((dw, dh), (w, h));
    for (a, b) in d.iter().zip(&depth) {
        assert!((a - *b as f32 * 0.001).abs() < 1e-6, "{a} vs {b} mm");
    }
    assert!(
        tinynav::frames::decode_depth(&png_rgb, 0.001).is_err(),
        "RGB is not depth"
    );
    assert_eq!(tinynav::frames::decode_rgb(&png_rgb).unwrap().0, rgb);
    let (mut ok, n) = (0, iters(300));
    for i in 0..n {
        let base = [&png_rgb, &png_depth, &jpg][i % 3];
        let bytes = mutate(&mut rng, base);
        no_panic("images", i, "TINYNAV_TEST_SEED above", || {
            ok += usize::from(tinynav::frames::decode_rgb(&bytes).is_ok());
            let _ = tinynav::frames::decode_depth(&bytes, 0.001);
        });
    }
    eprintln!("images: {n} mutated files, {ok} still decoded");
}

/// A random frame: mostly the right sizes, values drawn from the interesting ones.
struct FuzzFrame {
    rgb: Vec<u8>,
    depth: Vec<f32>,
    goal: Vec2,
    velocity: [f32; 2],
    odom: Option<Pose2>,
    contact: ContactReport,
}

/// `normal`, or one of the interesting values one time in five.
fn pick(rng: &mut Rng, normal: f32) -> f32 {
    if rng.f32() < 0.2 {
        INTERESTING_F32[rng.below(INTERESTING_F32.len() as u32) as usize]
    } else {
        normal
    }
}

fn fuzz_frame(rng: &mut Rng, rgb: &[u8], depth: &[f32]) -> FuzzFrame {
    let mut rgb = rgb.to_vec();
    let mut depth = depth.to_vec();
    match rng.below(10) {
        0 => rgb.truncate(rng.below(rgb.len() as u32) as usize),
        1 => depth.truncate(rng.below(depth.len() as u32) as usize),
        2 => {
            let frac = rng.f32();
            corrupt(rng, &mut depth, frac)
        }
        3 => depth.iter_mut().for_each(|d| *d = f32::NAN),
        _ => corrupt(rng, &mut depth, 0.02),
    }
    let r = |rng: &mut Rng, lo: f32, hi: f32| {
        let v = rng.range(lo, hi);
        pick(rng, v)
    };
    let goal = Vec2::new(r(rng, -10.0, 10.0), r(rng, -10.0, 10.0));
    let velocity = [r(rng, -1.0, 1.0), r(rng, -2.0, 2.0)];
    let odom = if rng.f32() < 0.7 {
        Some(Pose2 {
            x: r(rng, -50.0, 50.0),
            y: r(rng, -50.0, 50.0),
            yaw: r(rng, -7.0, 7.0),
        })
    } else {
        None
    };
    let contact = match rng.below(4) {
        0 => ContactReport::Ahead,
        1 => ContactReport::Towards(Vec2::new(r(rng, 0.0, 1.0), r(rng, -1.0, 1.0))),
        _ => ContactReport::None,
    };
    FuzzFrame {
        rgb,
        depth,
        goal,
        velocity,
        odom,
        contact,
    }
}

fn verdict(r: &tinynav::Result<tinynav::Plan>) -> String {
    match r {
        Ok(p) => {
            // An accepted frame's plan is finite where it says it is usable.
            assert!(p.trajectory.iter().all(|q| q.is_finite()));
            assert!(p.local_goal.is_finite());
            format!(
                "plan fallback={} recovery={:?} chosen={}",
                p.fallback,
                p.recovery,
                p.best.is_some()
            )
        }
        Err(e) => format!("error {}", variant(e)),
    }
}

/// The error variant's name.
fn variant(e: &tinynav::Error) -> String {
    let d = format!("{e:?}");
    d.split([' ', '{', '(']).next().unwrap_or("").to_string()
}

/// Random frames through `plan_with_odometry` on the CPU; a few also on the GPU, which must come
/// to the same verdict.
#[test]
fn fuzz_navigator_plan_inputs() {
    let _g = gpu_lock();
    let mut rng = Rng::fresh("fuzz_plan");
    let cfg = NavigatorConfig {
        collision_frames: 3,
        ..Default::default()
    };
    let cam = cfg.geometry.camera;
    let scene = random_boxes(&mut rng, 5);
    let rgb = tinynav::geometry::synthetic::render_rgb(&cam, &scene);
    let depth = render_depth(&cam, &scene);
    let enc = EncoderWeights::standin(&EncoderConfig::vits(), 0).unwrap();
    let (heads, _) = fixture_heads();
    let mut cpu = Navigator::new_cpu(enc.clone(), heads.clone(), cfg.clone()).unwrap();
    let n = iters(24);
    let mut outcomes = std::collections::BTreeMap::<String, usize>::new();
    for i in 0..n {
        let f = fuzz_frame(&mut rng, &rgb, &depth);
        let r = no_panic("plan (cpu)", i, "TINYNAV_TEST_SEED above", || {
            cpu.plan_with_odometry(&f.rgb, &f.depth, f.goal, f.velocity, f.odom, f.contact)
        });
        *outcomes.entry(verdict(&r)).or_default() += 1;
        // The memory never outgrows one contact per frame of its length.
        assert!(cpu.remembered_contacts().len() <= 3);
    }
    eprintln!("plan (cpu): {n} frames: {outcomes:?}");
    // Both backends, fresh navigators in lockstep (same frame counter, same memory).
    let mut cpu = Navigator::new_cpu(enc.clone(), heads.clone(), cfg.clone()).unwrap();
    let mut gpu = Navigator::new_gpu(ctx(), enc, heads, cfg, Precision::F32).unwrap();
    for i in 0..iters(6) {
        let f = fuzz_frame(&mut rng, &rgb, &depth);
        let c = cpu.plan_with_odometry(&f.rgb, &f.depth, f.goal, f.velocity, f.odom, f.contact);
        let g = no_panic("plan (gpu)", i, "TINYNAV_TEST_SEED above", || {
            gpu.plan_with_odometry(&f.rgb, &f.depth, f.goal, f.velocity, f.odom, f.contact)
        });
        let (vc, vg) = (verdict(&c), verdict(&g));
        // Which candidate survives may differ where an occupancy cell edge differs (the
        // geometry's written tolerance); whether the frame is refused (and why), planned blind
        // or planned may not.
        let kind = |r: &tinynav::Result<tinynav::Plan>| match r {
            Ok(p) if p.recovery == tinynav::Recovery::Stop => "blind stop".to_string(),
            Ok(_) => "plan".to_string(),
            Err(e) => format!("error {}", variant(e)),
        };
        assert_eq!(kind(&g), kind(&c), "frame {i}: GPU {vg} vs CPU {vc}");
        assert_eq!(
            gpu.remembered_contacts().len(),
            cpu.remembered_contacts().len()
        );
    }
}
