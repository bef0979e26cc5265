//! Shared test helpers: one GPU context per test binary (fails loudly without an adapter),
//! a seeded RNG whose seed is printed (override with TINYNAV_TEST_SEED), and an analytic scene
//! renderer for depth images.
#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use tinynav::geometry::Camera;
use tinynav::gpu::GpuContext;

/// The shared context. GPU tests must never skip: no adapter is a failure.
pub fn ctx() -> Arc<GpuContext> {
    static CTX: OnceLock<Arc<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| {
        let c = GpuContext::new().unwrap_or_else(|e| {
            panic!("GPU tests need an adapter (install mesa-vulkan-drivers for lavapipe): {e}")
        });
        eprintln!("GPU adapter: {}", c.describe());
        Arc::new(c)
    })
    .clone()
}

/// Serialises GPU tests inside one binary (lavapipe has two cores; overlapping submissions only
/// slow each other down).
pub fn gpu_lock() -> std::sync::MutexGuard<'static, ()> {
    static L: OnceLock<std::sync::Mutex<()>> = OnceLock::new();
    L.get_or_init(|| std::sync::Mutex::new(()))
        .lock()
        .unwrap_or_else(|p| p.into_inner())
}

/// SplitMix64: tiny, good enough for test inputs.
pub struct Rng(u64);

impl Rng {
    /// Fresh seed per run (printed), or TINYNAV_TEST_SEED.
    pub fn fresh(tag: &str) -> Self {
        let seed = std::env::var("TINYNAV_TEST_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| {
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_nanos() as u64)
                    .unwrap_or(1)
            });
        eprintln!("{tag}: TINYNAV_TEST_SEED={seed}");
        Rng(seed)
    }
    pub fn seeded(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }
    pub fn below(&mut self, n: u32) -> u32 {
        (self.next_u64() % n as u64) as u32
    }
}

#[allow(unused_imports)]
pub use tinynav::geometry::synthetic::{Box3, render_depth};

/// A random cluttered scene: `n` boxes, some low, some tall, some overhead, plus one tall box
/// straight ahead so every scene has an obstacle in view.
pub fn random_boxes(rng: &mut Rng, n: usize) -> Vec<Box3> {
    let x = rng.range(1.0, 3.5);
    let y = rng.range(-0.6, 0.3);
    let ahead = Box3 {
        lo: [x, y, 0.0],
        hi: [x + 0.3, y + 0.3, 0.9],
    };
    std::iter::once(ahead)
        .chain((0..n).map(|_| {
            let x = rng.range(0.6, 6.0);
            let y = rng.range(-3.0, 3.0);
            let sx = rng.range(0.1, 0.8);
            let sy = rng.range(0.1, 0.8);
            let h = if rng.f32() < 0.2 {
                rng.range(0.02, 0.04)
            } else {
                rng.range(0.2, 1.5)
            };
            let z0 = if rng.f32() < 0.1 { 1.2 } else { 0.0 }; // some overhead boxes
            Box3 {
                lo: [x, y, z0],
                hi: [x + sx, y + sy, z0 + h],
            }
        }))
        .collect()
}

/// Sprinkles invalid and out-of-range values into a depth image.
pub fn corrupt(rng: &mut Rng, depth: &mut [f32], frac: f32) {
    let bad = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        -1.0,
        0.05,
        7.5,
    ];
    for d in depth.iter_mut() {
        if rng.f32() < frac {
            *d = bad[rng.below(bad.len() as u32) as usize];
        }
    }
}

/// Camera with a scaled-down image (odd sizes) and the default field of view.
pub fn small_camera(w: u32, h: u32, pitch: f32) -> Camera {
    let d = Camera::default();
    Camera {
        intrinsics: tinynav::geometry::Intrinsics::from_hfov(w, h, 67.8),
        extrinsics: tinynav::geometry::Extrinsics {
            pitch,
            ..d.extrinsics
        },
    }
}

/// The reduced encoder config of tests/fixtures/encoder_small*.safetensors.
pub fn small_encoder_config() -> tinynav::encoder::EncoderConfig {
    tinynav::encoder::EncoderConfig {
        dim: 64,
        depth: 2,
        heads: 2,
        mlp_hidden: 256,
        patch: 14,
        pos_grid: 7,
        eps: 1e-6,
        taps: vec![0, 1],
        pos_recipe: tinynav::encoder::PosEmbedRecipe::Dinov2Offset,
    }
}

/// An f32 tensor of a fixture.
pub fn f32s(st: &safetensors::SafeTensors<'_>, name: &str) -> Vec<f32> {
    bytemuck::pod_collect_to_vec(st.tensor(name).unwrap().data())
}

/// Max |a−b| / max(1, max|b|): relative error with an absolute floor for values near zero.
pub fn rel_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
        / scale
}

/// The random-init heads fixture (tools/make_heads_fixtures.py) and its input/output tensors.
pub fn fixture_heads() -> (tinynav::heads::HeadsWeights, Vec<u8>) {
    let fix = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");
    let h = tinynav::heads::HeadsWeights::load(
        format!("{fix}heads_random.safetensors"),
        format!("{fix}heads_random.json"),
    )
    .unwrap();
    (
        h,
        std::fs::read(format!("{fix}heads_io.safetensors")).unwrap(),
    )
}

/// A file path inside its own temporary directory, removed with the directory when the value is
/// dropped (tests that fail unwind and drop it too, so no run leaves files in /tmp).
pub struct TempPath {
    _dir: tempfile::TempDir,
    path: std::path::PathBuf,
}

impl TempPath {
    /// `name` inside a fresh directory whose name starts with `prefix`.
    pub fn new(prefix: &str, name: &str) -> Self {
        let dir = tempfile::Builder::new().prefix(prefix).tempdir().unwrap();
        let path = dir.path().join(name);
        Self { _dir: dir, path }
    }
}

impl std::ops::Deref for TempPath {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.path
    }
}

impl AsRef<std::ffi::OsStr> for TempPath {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.path.as_os_str()
    }
}

impl AsRef<std::path::Path> for TempPath {
    fn as_ref(&self) -> &std::path::Path {
        &self.path
    }
}

/// The random-init heads with one tensor's values replaced by `value`, written to a temp file.
pub fn heads_with(tensor: &str, value: f32, tag: &str) -> TempPath {
    use safetensors::tensor::TensorView;
    let bytes = std::fs::read(format!(
        "{}heads_random.safetensors",
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/")
    ))
    .unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n.to_string(), t.shape().to_vec(), t.data().to_vec()))
        .collect();
    for (n, _, d) in owned.iter_mut() {
        if n == tensor {
            for c in d.chunks_exact_mut(4) {
                c.copy_from_slice(&value.to_le_bytes());
            }
        }
    }
    let views: Vec<(String, TensorView<'_>)> = owned
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                TensorView::new(safetensors::Dtype::F32, s.clone(), d).unwrap(),
            )
        })
        .collect();
    let out = safetensors::serialize(views, None).unwrap();
    let p = TempPath::new(&format!("tinynav_heads_{tag}_"), "heads.safetensors");
    std::fs::write(&p, out).unwrap();
    p
}
