//! The bf16 tiers against the f32 path.

use super::attention::pack_head;
use super::*;

/// Whether this CPU has a bf16 tier; says which tier runs, or what serves instead (so a
/// test that finds none says so rather than passing silently).
fn bf16_tier(instead: &str) -> bool {
    if tier().has_bf16() {
        eprintln!("tier {}", tier().name());
        true
    } else {
        eprintln!(
            "tier {}: no bf16 unit on this CPU, {instead} (nothing to check)",
            tier().name()
        );
        false
    }
}

/// A seeded LCG drawing uniformly from [−half, half).
fn uniform(seed: u32, half: f32) -> impl FnMut() -> f32 {
    let mut s = seed;
    move || {
        s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        ((s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0) * half
    }
}

#[test]
fn bf16_rounding_matches_half() {
    for x in [
        0.0f32,
        -0.0,
        1.0,
        1.003_906_2,
        1.007_812_5,
        std::f32::consts::PI,
        -2.7e-20,
        6.5e37,
        1e-40,
    ] {
        assert_eq!(to_bf16(x), half::bf16::from_f32(x).to_bits(), "{x}");
    }
    let mut s = 7u32;
    for _ in 0..10_000 {
        s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        let x = f32::from_bits(s & 0xbfff_ffff); // finite
        assert_eq!(to_bf16(x), half::bf16::from_f32(x).to_bits(), "{x}");
    }
    assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
}

/// The AMX product equals an f64 product of the bf16-rounded operands (f32 accumulation
/// error only), on odd sizes with every padding path; says which tier ran.
#[test]
fn amx_linear_matches_a_bf16_reference_on_odd_sizes() {
    if !bf16_tier("the f32 GEMM serves") {
        return;
    }
    let mut r = uniform(0x9e37_79b9, 1.0);
    for (m, k, n) in [
        (1usize, 1usize, 1usize),
        (145, 384, 1152),
        (33, 588, 40),
        (7, 45, 97),
        (64, 1536, 384),
        // Last row blocks of 3 (AVX-512 rows only), 4 (half tile), 18 and 19 rows (half
        // tile + AVX-512 rows).
        (3, 40, 64),
        (36, 33, 31),
        (50, 70, 40),
        (19, 97, 33),
    ] {
        let x: Vec<f32> = (0..m * k).map(|_| r()).collect();
        let wt: Vec<f32> = (0..k * n).map(|_| r()).collect();
        let b: Vec<f32> = (0..n).map(|_| r()).collect();
        let p = PackedBf16::new(&wt, k, n);
        let mut out = vec![f32::NAN; m * n + 3];
        linear_bf16(&x, &p, Some(&b), m, &mut out);
        assert!(
            out[m * n..].iter().all(|v| v.is_nan()),
            "{m}×{k}×{n}: wrote past the output"
        );
        let mut worst = 0.0f64;
        for i in 0..m {
            for j in 0..n {
                let want: f64 = (0..k)
                    .map(|q| {
                        from_bf16(to_bf16(x[i * k + q])) as f64
                            * from_bf16(to_bf16(wt[q * n + j])) as f64
                    })
                    .sum::<f64>()
                    + b[j] as f64;
                worst = worst.max((out[i * n + j] as f64 - want).abs() / (1.0 + want.abs()));
            }
        }
        assert!(worst < 1e-5, "{m}×{k}×{n}: {worst}");
    }
}

/// The bf16 paths' FMA exponential and GELU against f64 / libm references (dense grid).
#[test]
#[cfg(target_arch = "x86_64")]
fn fma_exp_and_gelu_are_accurate() {
    if !avx512_bf16() {
        eprintln!("no AVX-512 on this CPU: the FMA forms are not used, nothing to check");
        return;
    }
    use std::arch::x86_64::*;
    let xs: Vec<f32> = (0..=40_000).map(|i| -10.0 + i as f32 * 5e-4).collect();
    let (mut we, mut wg) = (0f64, 0f64);
    for c in xs.chunks(16) {
        let mut v = [0f32; 16];
        v[..c.len()].copy_from_slice(c);
        let (mut e, mut g) = ([0f32; 16], [0f32; 16]);
        // SAFETY: AVX-512 detected above; 16-value arrays.
        unsafe {
            let x = _mm512_loadu_ps(v.as_ptr());
            _mm512_storeu_ps(
                e.as_mut_ptr(),
                exp512_fma(_mm512_mul_ps(x, _mm512_set1_ps(8.0))),
            );
            _mm512_storeu_ps(g.as_mut_ptr(), gelu512_fma(x));
        }
        for i in 0..c.len() {
            let want = (8.0 * v[i] as f64).exp();
            we = we.max((e[i] as f64 - want).abs() / want);
            let wg_ref = crate::nn::gelu(v[i]) as f64;
            wg = wg.max((g[i] as f64 - wg_ref).abs() / (1.0 + v[i].abs() as f64));
        }
    }
    assert!(we < 1e-6, "exp relative error {we}");
    assert!(wg < 1e-6, "gelu error {wg}");
}

/// The AVX-512 BF16 block product equals an f64 product of the same bf16 operands (and the
/// AMX block's result, where the CPU has both), whatever tier this process runs.
#[test]
#[cfg(target_arch = "x86_64")]
fn avx512_block_matches_the_reference_and_the_tiles() {
    if !avx512_bf16() {
        eprintln!("no AVX-512 BF16 on this CPU: the avx512-bf16 block is not run");
        return;
    }
    let mut r = uniform(0x1357_9bdf, 1.0);
    for k in [7usize, 32, 75, 384] {
        let kp = k.div_ceil(32) * 32;
        let (a32, w32): (Vec<f32>, Vec<f32>) = (
            (0..32 * k).map(|_| r()).collect(),
            (0..k * 32).map(|_| r()).collect(),
        );
        let mut xa = Bf16Rows::new();
        xa.fill(&a32, 32, k);
        let w = PackedBf16::new(&w32, k, 32);
        // C rows LDC apart (as the attention scores are); the gaps must stay poisoned.
        const LDC: usize = 41;
        let mut c = [f32::NAN; 32 * LDC];
        // SAFETY: detected above; A is 32 rows of kp, the panels kp/2 rows of 32, C 32 rows
        // of LDC ≥ 32.
        unsafe {
            avx512::block_32x32(
                xa.data.as_ptr(),
                kp,
                w.data.as_ptr(),
                w.data[kp * 16..].as_ptr(),
                c.as_mut_ptr(),
                LDC,
            )
        };
        assert!(
            (0..32).all(|i| c[i * LDC + 32..i * LDC + LDC].iter().all(|v| v.is_nan())),
            "k {k}: the AVX-512 block wrote between C's rows"
        );
        let rb = |v: f32| from_bf16(to_bf16(v)) as f64;
        for i in 0..32 {
            for j in 0..32 {
                let want: f64 = (0..k)
                    .map(|q| rb(a32[i * k + q]) * rb(w32[q * 32 + j]))
                    .sum();
                let got = c[i * LDC + j] as f64;
                assert!(
                    (got - want).abs() <= 1e-5 * (1.0 + want.abs()) * (k as f64).sqrt(),
                    "k {k} ({i}, {j}): {got} vs {want}"
                );
            }
        }
        if detect() == CpuTier::AmxBf16 {
            let mut t = [f32::NAN; 32 * LDC];
            // SAFETY: AMX granted (detected); same operands.
            unsafe {
                amx::configure();
                amx::block_32x32(
                    xa.data.as_ptr(),
                    kp,
                    w.data.as_ptr(),
                    w.data[kp * 16..].as_ptr(),
                    t.as_mut_ptr(),
                    LDC,
                )
            };
            assert!(
                (0..32).all(|i| t[i * LDC + 32..i * LDC + LDC].iter().all(|v| v.is_nan())),
                "k {k}: the AMX block wrote between C's rows"
            );
            let e = t
                .iter()
                .zip(&c)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(e <= 1e-4, "k {k}: AMX vs AVX-512 blocks differ by {e}");
        }
    }
    eprintln!(
        "avx512-bf16 block checked (this process's tier: {})",
        tier().name()
    );
}

/// The producers that write bf16 directly (LayerNorm, attention, a GELU product) give exactly
/// their f32 results rounded, padding zero; a product from [`Bf16Rows`] equals the one that
/// converts its f32 input — on odd sizes, with a reused (dirty) buffer.
#[test]
fn bf16_producers_equal_the_f32_path_rounded() {
    if !bf16_tier("the f32 paths serve") {
        return;
    }
    let mut r = uniform(0x2468_ace1, 1.5);
    let mut rows = Bf16Rows::new();
    let check = |rows: &Bf16Rows, want: &[f32], m: usize, k: usize| {
        let kp = k.div_ceil(32) * 32;
        for i in 0..m.div_ceil(32) * 32 {
            for j in 0..kp {
                let got = rows.get(i, j);
                let w = if i < m && j < k {
                    to_bf16(want[i * k + j])
                } else {
                    0
                };
                assert_eq!(got, w, "({i}, {j}) of {m}×{k}");
            }
        }
    };
    for (m, k, n) in [(145usize, 384usize, 1536usize), (37, 45, 70), (1, 33, 5)] {
        rows.data.iter_mut().for_each(|v| *v = 0xBEEF); // a reused, dirty buffer
        let x: Vec<f32> = (0..m * k).map(|_| r()).collect();
        let (g, bb): (Vec<f32>, Vec<f32>) = (0..k).map(|_| (r(), r())).unzip();
        // LayerNorm: the f32 rows rounded exactly (the f32 reference's rows; `layernorm_cpu`
        // is checked against PyTorch and f64 elsewhere).
        let mut reference = vec![0f32; m * k];
        crate::nn::layernorm::layernorm_cpu(&x, &g, &bb, k, 1e-6, &mut reference);
        let mut ln = vec![0f32; m * k];
        for (o, xr) in ln.chunks_exact_mut(k).zip(x.chunks_exact(k)) {
            crate::nn::layernorm::layernorm_row(xr, &g, &bb, 1e-6, o);
        }
        layernorm_bf16(&x, &g, &bb, k, 1e-6, &mut rows);
        check(&rows, &ln, m, k);
        for (a, b) in ln.iter().zip(&reference) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "layernorm {a} vs {b}"
            );
        }
        let wt: Vec<f32> = (0..k * n).map(|_| r()).collect();
        let bias: Vec<f32> = (0..n).map(|_| r()).collect();
        let p = PackedBf16::new(&wt, k, n);
        let mut via_f32 = vec![0f32; m * n];
        linear_bf16_with(&ln, &p, Some(&bias), m, &mut via_f32, Epilogue::Gelu);
        let mut out = Bf16Rows::new();
        out.data = AlignedVec::zeroed(8);
        out.data.fill(0xBEEF);
        linear_bf16_rows(&rows, &p, Some(&bias), Sink::GeluBf16(&mut out));
        // The bf16 sink's GELU (FMA form on AVX-512) may round the other way where the f32
        // value sits on a bf16 rounding boundary: at most one bf16 step, and rarely (and
        // its zeros may carry the other sign).
        let mut off = 0usize;
        for i in 0..m.div_ceil(32) * 32 {
            for j in 0..n.div_ceil(32) * 32 {
                let (got, want) = (
                    out.get(i, j),
                    if i < m && j < n {
                        to_bf16(via_f32[i * n + j])
                    } else {
                        0
                    },
                );
                if from_bf16(got) != from_bf16(want) {
                    off += 1;
                    assert!(
                        i < m && j < n && got.abs_diff(want) == 1,
                        "GELU sink ({i}, {j}) of {m}×{n}: {got:#x} vs {want:#x}"
                    );
                }
            }
        }
        assert!(
            off * 100 <= m * n,
            "{m}×{n}: {off} GELU values a bf16 step off"
        );
        let mut direct = vec![0f32; m * n];
        linear_bf16_rows(
            &rows,
            &p,
            Some(&bias),
            Sink::F32(&mut direct, Epilogue::Store),
        );
        let mut converted = vec![0f32; m * n];
        linear_bf16(&ln, &p, Some(&bias), m, &mut converted);
        assert_eq!(direct, converted);
        // The fused epilogues (vector code on AVX-512) equal the scalar formulas bit for bit.
        let gelu: Vec<f32> = direct.iter().map(|&v| crate::nn::gelu_fast(v)).collect();
        assert_eq!(via_f32, gelu, "{m}×{k}×{n}: fused GELU");
        let gamma: Vec<f32> = (0..n).map(|_| r()).collect();
        let base: Vec<f32> = (0..m * n).map(|_| r()).collect();
        let mut res = base.clone();
        linear_bf16_with(
            &ln,
            &p,
            Some(&bias),
            m,
            &mut res,
            Epilogue::Residual(&gamma),
        );
        for (i, (&got, (&b0, &y))) in res.iter().zip(base.iter().zip(&direct)).enumerate() {
            assert_eq!(got, b0 + gamma[i % n] * y, "{m}×{k}×{n}: residual at {i}");
        }
    }
    let (t, nh, hd) = (77usize, 3usize, 24usize);
    let d = nh * hd;
    let qkv: Vec<f32> = (0..t * 3 * d).map(|_| r()).collect();
    let mut f = vec![0f32; t * d];
    attention_bf16(&qkv, &mut f, t, d, nh, hd, 0.2);
    attention_bf16_rows(&qkv, &mut rows, t, d, nh, hd, 0.2);
    check(&rows, &f, t, d);
}

/// AMX attention vs the textbook formula on bf16-rounded q, k, v (probabilities rounded to
/// bf16 too, hence 1e-2), odd token counts and a head width that is not a multiple of 32.
#[test]
fn amx_attention_matches_naive_on_odd_sizes() {
    if !bf16_tier("the f32 attention serves") {
        return;
    }
    let mut r = uniform(0x1357_9bdf, 2.0);
    for (t, nh, hd) in [
        (145usize, 6usize, 64usize),
        (77, 3, 24),
        (1, 2, 8),
        (33, 1, 40),
    ] {
        let d = nh * hd;
        let qkv: Vec<f32> = (0..t * 3 * d).map(|_| r()).collect();
        let scale = 1.0 / (hd as f32).sqrt();
        let mut got = vec![f32::NAN; t * d];
        attention_bf16(&qkv, &mut got, t, d, nh, hd, scale);
        let q = |i: usize| from_bf16(to_bf16(qkv[i])) as f64;
        let mut worst = 0.0f64;
        for h in 0..nh {
            for i in 0..t {
                let sc: Vec<f64> = (0..t)
                    .map(|j| {
                        (0..hd)
                            .map(|c| q(i * 3 * d + h * hd + c) * q(j * 3 * d + d + h * hd + c))
                            .sum::<f64>()
                            * scale as f64
                    })
                    .collect();
                let m = sc.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = sc.iter().map(|v| (v - m).exp()).collect();
                let z: f64 = e.iter().sum();
                for c in 0..hd {
                    let want: f64 = (0..t)
                        .map(|j| e[j] / z * q(j * 3 * d + 2 * d + h * hd + c))
                        .sum();
                    worst = worst.max((got[i * d + h * hd + c] as f64 - want).abs());
                }
            }
        }
        assert!(
            worst < 1e-2,
            "t {t}, heads {nh}×{hd}: max abs error {worst}"
        );
        assert!(got.iter().all(|v| v.is_finite()), "every output written");
    }
}

/// The qkv product's [`Sink::Heads`] writes exactly the operands the attention packs from
/// the f32 qkv, and attention over them gives the same bits (odd token counts; 64-wide heads
/// take the Q-in-tiles scores, the others the block products).
#[test]
fn heads_sink_equals_packing_the_f32_qkv() {
    if !bf16_tier("the f32 attention serves") {
        return;
    }
    let mut r = uniform(0x0bad_cafe, 1.0);
    let mut packs = HeadPacks::new();
    for (t, nh, hd, k) in [
        (145usize, 6usize, 64usize, 384usize),
        (1, 2, 32, 40),
        (33, 3, 96, 64),
        (77, 1, 64, 33),
        (145, 6, 64, 384), // reused packs, same shape
    ] {
        let d = nh * hd;
        let x: Vec<f32> = (0..t * k).map(|_| r()).collect();
        let wt: Vec<f32> = (0..k * 3 * d).map(|_| r()).collect();
        let b: Vec<f32> = (0..3 * d).map(|_| r()).collect();
        let w = PackedBf16::new(&wt, k, 3 * d);
        let mut xa = Bf16Rows::new();
        xa.fill(&x, t, k);
        let mut qkv = vec![f32::NAN; t * 3 * d];
        linear_bf16_rows(&xa, &w, Some(&b), Sink::F32(&mut qkv, Epilogue::Store));
        packs.reset(t, nh, hd);
        linear_bf16_rows(&xa, &w, Some(&b), Sink::Heads(&mut packs));
        let (tp, hp) = (t.div_ceil(32) * 32, hd);
        for h in 0..nh {
            let (mut q, mut kt, mut v) = (
                vec![0u16; tp * hp],
                vec![0u16; tp * hp],
                vec![0u16; tp * hp],
            );
            pack_head(&qkv, h, t, d, hd, (tp, hp), (&mut q, &mut kt, &mut v));
            let (pq, pk, pv) = packs.head(h);
            assert!(pq == &q[..], "t {t}, {nh}×{hd}: Q of head {h}");
            assert!(pk == &kt[..], "t {t}, {nh}×{hd}: Kᵀ of head {h}");
            assert!(pv == &v[..], "t {t}, {nh}×{hd}: V of head {h}");
        }
        let scale = 1.0 / (hd as f32).sqrt();
        let (mut from_qkv, mut from_packs) = (Bf16Rows::new(), Bf16Rows::new());
        attention_bf16_rows(&qkv, &mut from_qkv, t, d, nh, hd, scale);
        attention_bf16_packed(&packs, &mut from_packs, scale);
        for i in 0..t {
            for c in 0..d {
                assert_eq!(
                    from_packs.get(i, c),
                    from_qkv.get(i, c),
                    "t {t}, {nh}×{hd}: attention ({i}, {c})"
                );
            }
        }
    }
}
