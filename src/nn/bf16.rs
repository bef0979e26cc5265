//! bf16 matrix products on the CPU's matrix units: weights rounded to bf16 once at load and packed
//! in the tile layout, activations rounded to bf16 per product, accumulation in f32.
//!
//! Tiers, chosen at run time ([`tier`], detected once per process):
//! - [`CpuTier::AmxBf16`]: Intel AMX tiles (`tdpbf16ps`, 16×16×32 per instruction), where CPUID
//!   has AMX-TILE + AMX-BF16 and Linux grants the tile state (`arch_prctl(ARCH_REQ_XCOMP_PERM,
//!   XFEATURE_XTILEDATA)`, requested once). Reached through `asm!` (the AMX intrinsics are not
//!   stable Rust).
//! - [`CpuTier::F32`]: everywhere else (aarch64 / Jetson included) — callers keep the f32 GEMM.
//!
//! Layout ("VNNI" pairs): B (`K × N`) is packed per 16-column panel, each panel `K/2` rows of
//! 16 columns × 2 consecutive k values (64 bytes, one tile row); K is padded to 32 and N to 32
//! with zeros, so every tile load is whole.

use rayon::prelude::*;

/// Which bf16 hardware the CPU backend uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CpuTier {
    /// Intel AMX tiles (AMX-BF16).
    AmxBf16,
    /// No bf16 matrix unit usable: f32 GEMM.
    F32,
}

impl CpuTier {
    /// Name for reports ("amx-bf16", "f32").
    pub fn name(self) -> &'static str {
        match self {
            CpuTier::AmxBf16 => "amx-bf16",
            CpuTier::F32 => "f32",
        }
    }
}

/// The best tier this process can use (detected once: CPUID, XCR0 and the Linux permission).
pub fn tier() -> CpuTier {
    static T: std::sync::OnceLock<CpuTier> = std::sync::OnceLock::new();
    *T.get_or_init(detect)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> CpuTier {
    use std::arch::x86_64::__cpuid_count;
    let (max, l7) = (__cpuid_count(0, 0).eax, __cpuid_count(7, 0));
    let amx = max >= 7 && (l7.edx >> 24) & 1 == 1 && (l7.edx >> 22) & 1 == 1;
    // OSXSAVE (CPUID.1:ECX bit 27) before XGETBV.
    let osxsave = (__cpuid_count(1, 0).ecx >> 27) & 1 == 1;
    if !(amx && osxsave) {
        return CpuTier::F32;
    }
    let xcr0: u64;
    // SAFETY: XGETBV with ECX = 0 is valid when OSXSAVE is set (checked above).
    unsafe {
        let (lo, hi): (u32, u32);
        std::arch::asm!("xgetbv", in("ecx") 0u32, out("eax") lo, out("edx") hi,
                        options(nomem, nostack, preserves_flags));
        xcr0 = (hi as u64) << 32 | lo as u64;
    }
    // XTILECFG (bit 17) and XTILEDATA (bit 18) enabled by the OS.
    if (xcr0 >> 17) & 3 != 3 {
        return CpuTier::F32;
    }
    // arch_prctl(ARCH_REQ_XCOMP_PERM = 0x1023, XFEATURE_XTILEDATA = 18): once per process.
    let ret: i64;
    // SAFETY: a plain syscall with integer arguments; it only changes this process's permitted
    // xsave features.
    unsafe {
        std::arch::asm!("syscall", inlateout("rax") 158i64 => ret, in("rdi") 0x1023i64,
                        in("rsi") 18i64, lateout("rcx") _, lateout("r11") _, options(nostack));
    }
    if ret == 0 {
        CpuTier::AmxBf16
    } else {
        CpuTier::F32
    }
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> CpuTier {
    CpuTier::F32
}

/// f32 → bf16 bits, round to nearest even (NaN stays NaN). Written as a select so slice loops
/// over it vectorise.
#[inline(always)]
pub fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    let rounded = b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16;
    let nan = (b >> 16) | 0x40;
    (if b & 0x7fff_ffff > 0x7f80_0000 {
        nan
    } else {
        rounded
    }) as u16
}

/// [`to_bf16`] over a slice (`min(src, dst)` values); AVX-512 BF16 (`vcvtne2ps2bf16`, the same
/// rounding) where the CPU has it — every AMX CPU does.
#[inline]
fn to_bf16_slice(src: &[f32], dst: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512bf16") {
        // SAFETY: the feature was detected at run time.
        unsafe { to_bf16_avx512(src, dst) };
        return;
    }
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = to_bf16(s);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
fn to_bf16_avx512(src: &[f32], dst: &mut [u16]) {
    use std::arch::x86_64::*;
    let n = src.len().min(dst.len());
    let mut i = 0;
    while i + 32 <= n {
        // SAFETY: i + 32 ≤ n elements of both slices (unaligned loads and stores).
        unsafe {
            let lo = _mm512_loadu_ps(src.as_ptr().add(i));
            let hi = _mm512_loadu_ps(src.as_ptr().add(i + 16));
            let h = _mm512_cvtne2ps_pbh(hi, lo);
            _mm512_storeu_si512(
                dst.as_mut_ptr().add(i).cast(),
                std::mem::transmute::<__m512bh, __m512i>(h),
            );
        }
        i += 32;
    }
    for k in i..n {
        dst[k] = to_bf16(src[k]);
    }
}

/// `x · scale`, then [`crate::nn::softmax::softmax_row`], compiled for AVX-512 (the AMX tier's
/// CPUs have it; the portable build has no wide vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn scaled_softmax_avx512(row: &mut [f32], scale: f32) {
    use std::arch::x86_64::*;
    // The max and the sum are reductions, which the compiler keeps in order (one scalar chain,
    // ~4 cycles a value): 16-wide accumulators instead.
    let n = row.len();
    let p = row.as_mut_ptr();
    let full = n / 16 * 16;
    let vs = _mm512_set1_ps(scale);
    let mut vm = _mm512_set1_ps(f32::NEG_INFINITY);
    let mut i = 0;
    while i < full {
        // SAFETY: i + 16 ≤ n.
        unsafe {
            let x = _mm512_mul_ps(_mm512_loadu_ps(p.add(i)), vs);
            _mm512_storeu_ps(p.add(i), x);
            vm = _mm512_max_ps(vm, x);
        }
        i += 16;
    }
    let mut m = _mm512_reduce_max_ps(vm);
    for x in &mut row[full..] {
        *x *= scale;
        m = m.max(*x);
    }
    row.iter_mut()
        .for_each(|v| *v = crate::nn::fast_exp(*v - m));
    let p = row.as_ptr();
    let mut acc = _mm512_setzero_ps();
    let mut i = 0;
    while i < full {
        // SAFETY: i + 16 ≤ n.
        acc = _mm512_add_ps(acc, unsafe { _mm512_loadu_ps(p.add(i)) });
        i += 16;
    }
    let s = _mm512_reduce_add_ps(acc) + row[full..].iter().sum::<f32>();
    let inv = 1.0 / s;
    row.iter_mut().for_each(|v| *v *= inv);
}

fn scaled_softmax(row: &mut [f32], scale: f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the feature was detected at run time.
        unsafe { scaled_softmax_avx512(row, scale) };
        return;
    }
    row.iter_mut().for_each(|x| *x *= scale);
    crate::nn::softmax::softmax_row(row);
}

/// bf16 bits → f32.
#[inline(always)]
pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// A `K × N` weight (`in × out`, as [`crate::nn::matmul::linear_cpu`] takes it) rounded to bf16
/// and packed for the tiles.
#[derive(Clone, Debug)]
pub struct PackedBf16 {
    /// `[N/16 panels][Kp/2][16][2]` bf16 bits.
    data: Vec<u16>,
    k: usize,
    n: usize,
    kp: usize,
    np: usize,
}

impl PackedBf16 {
    /// Packs `wt` (`k × n` row-major f32).
    pub fn new(wt: &[f32], k: usize, n: usize) -> Self {
        assert!(wt.len() >= k * n, "PackedBf16: weight shorter than {k}×{n}");
        let (kp, np) = (k.div_ceil(32) * 32, n.div_ceil(32) * 32);
        let mut data = vec![0u16; kp * np];
        data.par_chunks_mut(kp * 16)
            .enumerate()
            .for_each(|(panel, out)| {
                for kk in 0..k {
                    for j in 0..16 {
                        let col = panel * 16 + j;
                        if col < n {
                            out[((kk / 2) * 16 + j) * 2 + kk % 2] = to_bf16(wt[kk * n + col]);
                        }
                    }
                }
            });
        Self { data, k, n, kp, np }
    }

    /// Input width K.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Output width N.
    pub fn n(&self) -> usize {
        self.n
    }
}

/// What [`linear_bf16`] does with each output value `y = x·W + b`.
#[derive(Clone, Copy, Debug)]
pub enum Epilogue<'a> {
    /// `out = y`.
    Store,
    /// `out = gelu(y)` (the MLP's first layer; [`crate::nn::gelu_fast`]).
    Gelu,
    /// `out += γ ⊙ y` (a residual branch with LayerScale γ, `N` values).
    Residual(&'a [f32]),
}

/// One output row segment through the epilogue, compiled for AVX-512 (what AMX CPUs have).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn epilogue_avx512(dst: &mut [f32], c: &[f32], b: Option<&[f32]>, e: Epilogue<'_>) {
    epilogue_row(dst, c, b, e)
}

#[inline(always)]
fn epilogue_row(dst: &mut [f32], c: &[f32], b: Option<&[f32]>, e: Epilogue<'_>) {
    // y = c + b first (a plain zip, so it vectorises), then the epilogue.
    let mut y = [0f32; 32];
    let n = dst.len().min(32);
    y[..n].copy_from_slice(&c[..n]);
    if let Some(b) = b {
        for (v, &bv) in y[..n].iter_mut().zip(b) {
            *v += bv;
        }
    }
    match e {
        Epilogue::Store => dst[..n].copy_from_slice(&y[..n]),
        Epilogue::Gelu => {
            for (d, &v) in dst[..n].iter_mut().zip(&y[..n]) {
                *d = crate::nn::gelu_fast(v);
            }
        }
        Epilogue::Residual(g) => {
            for ((d, &v), &gv) in dst[..n].iter_mut().zip(&y[..n]).zip(g) {
                *d += gv * v;
            }
        }
    }
}

/// `out[M×N] = x[M×K] · W + b` with W in bf16 on the AMX tiles (x rounded to bf16, f32
/// accumulation). Only call when [`tier`] is [`CpuTier::AmxBf16`].
///
/// # Panics
/// When the tier is not AMX or a slice is shorter than its shape (preconditions, as for
/// [`crate::nn::matmul::linear_cpu`]).
pub fn linear_bf16(x: &[f32], w: &PackedBf16, b: Option<&[f32]>, m: usize, out: &mut [f32]) {
    linear_bf16_with(x, w, b, m, out, Epilogue::Store)
}

/// [`linear_bf16`] with an [`Epilogue`] applied as each output block leaves the tiles (GELU and
/// residual fused: no separate pass over the activations).
pub fn linear_bf16_with(
    x: &[f32],
    w: &PackedBf16,
    b: Option<&[f32]>,
    m: usize,
    out: &mut [f32],
    epilogue: Epilogue<'_>,
) {
    assert_eq!(tier(), CpuTier::AmxBf16, "linear_bf16 needs AMX-BF16");
    let (k, n, kp, np) = (w.k, w.n, w.kp, w.np);
    assert!(
        x.len() >= m * k
            && out.len() >= m * n
            && b.is_none_or(|b| b.len() >= n)
            && match epilogue {
                Epilogue::Residual(g) => g.len() >= n,
                _ => true,
            },
        "linear_bf16: operands shorter than {m}×{k} · {k}×{n}"
    );
    #[cfg(target_arch = "x86_64")]
    let wide = std::arch::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    let wide = false;
    if m == 0 || n == 0 {
        return;
    }
    let mp = m.div_ceil(32) * 32;
    // Activations in bf16, rows padded to 32 and K to Kp with zeros.
    let mut xa = vec![0u16; mp * kp];
    xa.par_chunks_mut(kp * 16)
        .zip(x.par_chunks(k * 16))
        .for_each(|(dst, src)| {
            for (d, s) in dst.chunks_exact_mut(kp).zip(src.chunks_exact(k)) {
                to_bf16_slice(s, &mut d[..k]);
            }
        });
    // Tasks: 32-row × 32-column output blocks; columns outer so a task's B panels stay hot.
    let (mb, nb) = (mp / 32, np / 32);
    struct Out(*mut f32);
    // SAFETY: tasks write disjoint (row block, column block) parts of `out`.
    unsafe impl Sync for Out {}
    let o = Out(out.as_mut_ptr());
    let blocks_per_task = (mb * nb).div_ceil(rayon::current_num_threads() * 4).max(1);
    let tasks = (mb * nb).div_ceil(blocks_per_task);
    (0..tasks)
        .into_par_iter()
        .map(|t| t * blocks_per_task..((t + 1) * blocks_per_task).min(mb * nb))
        .for_each(|task| {
            let o = &o;
            let mut c = [0f32; 32 * 32];
            // SAFETY: AMX is granted (tier asserted above); the tile config is per thread.
            unsafe { amx::configure() };
            for blk in task {
                let (bi, bj) = (blk % mb, blk / mb);
                let a = &xa[bi * 32 * kp..];
                let p0 = &w.data[(2 * bj) * kp * 16..];
                let p1 = &w.data[(2 * bj + 1) * kp * 16..];
                // SAFETY: A has 32 rows of kp from bi·32; each panel has kp/2 rows of 32 u16; C is
                // 32×32.
                unsafe {
                    amx::block_32x32(a.as_ptr(), kp, p0.as_ptr(), p1.as_ptr(), c.as_mut_ptr())
                };
                let rows = 32.min(m - bi * 32);
                let cols = 32.min(n - bj * 32);
                for r in 0..rows {
                    let i = bi * 32 + r;
                    // SAFETY: row i < m and columns bj·32 .. bj·32 + cols ≤ n of `out` (m × n);
                    // no other task writes this block.
                    let dst =
                        unsafe { std::slice::from_raw_parts_mut(o.0.add(i * n + bj * 32), cols) };
                    let src = &c[r * 32..r * 32 + cols];
                    let bias = b.map(|b| &b[bj * 32..bj * 32 + cols]);
                    let e = match epilogue {
                        Epilogue::Residual(g) => Epilogue::Residual(&g[bj * 32..bj * 32 + cols]),
                        e => e,
                    };
                    if wide {
                        // SAFETY: AVX-512F detected above.
                        #[cfg(target_arch = "x86_64")]
                        unsafe {
                            epilogue_avx512(dst, src, bias, e)
                        };
                    } else {
                        epilogue_row(dst, src, bias, e);
                    }
                }
            }
        });
}

/// Multi-head attention on the AMX tiles: `qkv` is `t × 3d` (q, k, v of each head side by side,
/// f32), `out` `t × d`; per head `softmax(scale · q kᵀ) v` with q, k, v and the probabilities
/// rounded to bf16, scores and softmax in f32. Only call when [`tier`] is AMX.
///
/// # Panics
/// When the tier is not AMX or a slice is shorter than its shape.
pub fn attention_bf16(
    qkv: &[f32],
    out: &mut [f32],
    t: usize,
    d: usize,
    nh: usize,
    hd: usize,
    scale: f32,
) {
    assert_eq!(tier(), CpuTier::AmxBf16, "attention_bf16 needs AMX-BF16");
    assert!(qkv.len() >= t * 3 * d && out.len() >= t * d && nh * hd <= d);
    let (tp, hp) = (t.div_ceil(32) * 32, hd.div_ceil(32) * 32);
    // Per head: Q rows (bf16, tp × hp), Kᵀ as VNNI panels (K-dim hp, N tp), V as VNNI panels
    // (K-dim tp, N hp); padding zero.
    let packed: Vec<(Vec<u16>, Vec<u16>, Vec<u16>)> = (0..nh)
        .into_par_iter()
        .map(|h| {
            let mut q = vec![0u16; tp * hp];
            let mut kt = vec![0u16; hp * tp];
            let mut v = vec![0u16; tp * hp];
            for j in 0..t {
                let row = &qkv[j * 3 * d..];
                to_bf16_slice(&row[h * hd..(h + 1) * hd], &mut q[j * hp..j * hp + hd]);
                let (panel, jj) = (j / 16, j % 16);
                for c in 0..hd {
                    // Kᵀ[c][j]: panel of j, pair row c/2.
                    kt[panel * hp * 16 + ((c / 2) * 16 + jj) * 2 + c % 2] =
                        to_bf16(row[d + h * hd + c]);
                    // V[j][c]: panel of c, pair row j/2.
                    v[(c / 16) * tp * 16 + ((j / 2) * 16 + c % 16) * 2 + j % 2] =
                        to_bf16(row[2 * d + h * hd + c]);
                }
            }
            (q, kt, v)
        })
        .collect();
    struct Out(*mut f32);
    // SAFETY: each task writes its own rows of one head's columns.
    unsafe impl Sync for Out {}
    let o = Out(out.as_mut_ptr());
    let blocks = tp / 32;
    (0..nh * blocks).into_par_iter().for_each(|task| {
        let o = &o;
        let (h, bi) = (task / blocks, task % blocks);
        let (q, kt, v) = &packed[h];
        let mut sc = vec![0f32; 32 * tp];
        let mut p = vec![0u16; 32 * tp];
        let mut c = [0f32; 32 * 32];
        // SAFETY: AMX granted (asserted above); the configuration is per thread.
        unsafe { amx::configure() };
        // Scores for 32 query rows, 32 keys at a time.
        for bj in 0..tp / 32 {
            // SAFETY: q has 32 rows of hp from bi·32; the Kᵀ panels 2bj, 2bj+1 have hp/2 rows of
            // 32 u16; c is 32×32.
            unsafe {
                amx::block_32x32(
                    q[bi * 32 * hp..].as_ptr(),
                    hp,
                    kt[2 * bj * hp * 16..].as_ptr(),
                    kt[(2 * bj + 1) * hp * 16..].as_ptr(),
                    c.as_mut_ptr(),
                )
            };
            for r in 0..32 {
                sc[r * tp + bj * 32..r * tp + bj * 32 + 32]
                    .copy_from_slice(&c[r * 32..r * 32 + 32]);
            }
        }
        // Softmax over the t real keys (padding keys get probability 0), in f32.
        for r in 0..32 {
            let row = &mut sc[r * tp..r * tp + t];
            scaled_softmax(row, scale);
            to_bf16_slice(row, &mut p[r * tp..r * tp + t]);
        }
        let rows = 32.min(t.saturating_sub(bi * 32));
        for bc in 0..hp / 32 {
            // SAFETY: p is 32 rows of tp; the V panels 2bc, 2bc+1 have tp/2 rows of 32 u16.
            unsafe {
                amx::block_32x32(
                    p.as_ptr(),
                    tp,
                    v[2 * bc * tp * 16..].as_ptr(),
                    v[(2 * bc + 1) * tp * 16..].as_ptr(),
                    c.as_mut_ptr(),
                )
            };
            let cols = 32.min(hd.saturating_sub(bc * 32));
            for r in 0..rows {
                let i = bi * 32 + r;
                // SAFETY: row i < t, columns h·hd + bc·32 .. + cols < (h+1)·hd ≤ d of `out`;
                // only this task writes them.
                let dst = unsafe {
                    std::slice::from_raw_parts_mut(o.0.add(i * d + h * hd + bc * 32), cols)
                };
                dst.copy_from_slice(&c[r * 32..r * 32 + cols]);
            }
        }
    });
}

#[cfg(target_arch = "x86_64")]
mod amx {
    use std::arch::asm;

    /// Palette 1, tiles 0–7 all 16 rows × 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig([u8; 64]);

    const CONFIG: TileConfig = {
        let mut c = [0u8; 64];
        c[0] = 1;
        let mut t = 0;
        while t < 8 {
            c[16 + 2 * t] = 64;
            c[48 + t] = 16;
            t += 1;
        }
        TileConfig(c)
    };

    std::thread_local! {
        static CONFIGURED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }

    /// Loads the tile configuration on this thread, once: every product uses the same one, and
    /// reloading it (or releasing the tiles) per task cost milliseconds per frame.
    ///
    /// # Safety
    /// The process must hold the AMX tile permission ([`super::tier`] = AMX).
    pub unsafe fn configure() {
        if !CONFIGURED.get() {
            // SAFETY: per the function's contract; CONFIG is a valid palette-1 configuration.
            unsafe {
                asm!("ldtilecfg [{0}]", in(reg) CONFIG.0.as_ptr(), options(nostack, readonly))
            };
            CONFIGURED.set(true);
        }
    }

    /// `c[32×32] = A[32 × kp] · (panels p0, p1)`: tiles 0–3 accumulate the four 16×16 quarters,
    /// 4–5 hold A's two row halves, 6–7 the two B panels, 32 values of k per step.
    ///
    /// # Safety
    /// Tiles configured ([`configure`]); `a` has 32 rows of `kp` bf16 (stride `kp`), `p0`/`p1`
    /// `kp/2` rows of 32 bf16, `c` room for 32×32 f32; `kp` a multiple of 32.
    pub unsafe fn block_32x32(
        a: *const u16,
        kp: usize,
        p0: *const u16,
        p1: *const u16,
        c: *mut f32,
    ) {
        // SAFETY: per the function's contract: every tile load and store stays in its operand.
        unsafe {
            asm!(
                "tilezero tmm0",
                "tilezero tmm1",
                "tilezero tmm2",
                "tilezero tmm3",
                options(nostack, nomem)
            );
            let (sa, sb, sc) = (kp * 2, 64usize, 32 * 4usize);
            let a1 = a.add(16 * kp);
            let mut kk = 0;
            while kk < kp {
                asm!(
                    "tileloadd tmm4, [{a0} + {sa}*1]",
                    "tileloadd tmm5, [{a1} + {sa}*1]",
                    "tileloadd tmm6, [{b0} + {sb}*1]",
                    "tileloadd tmm7, [{b1} + {sb}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    a0 = in(reg) a.add(kk),
                    a1 = in(reg) a1.add(kk),
                    sa = in(reg) sa,
                    b0 = in(reg) p0.add(kk * 16),
                    b1 = in(reg) p1.add(kk * 16),
                    sb = in(reg) sb,
                    options(nostack, readonly)
                );
                kk += 32;
            }
            asm!(
                "tilestored [{c0} + {sc}*1], tmm0",
                "tilestored [{c1} + {sc}*1], tmm1",
                "tilestored [{c2} + {sc}*1], tmm2",
                "tilestored [{c3} + {sc}*1], tmm3",
                c0 = in(reg) c,
                c1 = in(reg) c.add(16),
                c2 = in(reg) c.add(16 * 32),
                c3 = in(reg) c.add(16 * 32 + 16),
                sc = in(reg) sc,
                options(nostack)
            );
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod amx {
    pub unsafe fn configure() {}
    pub unsafe fn block_32x32(_: *const u16, _: usize, _: *const u16, _: *const u16, _: *mut f32) {
        unreachable!("AMX is x86_64 only; tier() never selects it elsewhere")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        if tier() != CpuTier::AmxBf16 {
            eprintln!(
                "tier {}: no AMX-BF16 on this CPU, the f32 GEMM serves (nothing to check)",
                tier().name()
            );
            return;
        }
        eprintln!("tier amx-bf16");
        let mut r = uniform(0x9e37_79b9, 1.0);
        for (m, k, n) in [
            (1usize, 1usize, 1usize),
            (145, 384, 1152),
            (33, 588, 40),
            (7, 45, 97),
            (64, 1536, 384),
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

    /// AMX attention vs the textbook formula on bf16-rounded q, k, v (probabilities rounded to
    /// bf16 too, hence 1e-2), odd token counts and a head width that is not a multiple of 32.
    #[test]
    fn amx_attention_matches_naive_on_odd_sizes() {
        if tier() != CpuTier::AmxBf16 {
            eprintln!(
                "tier {}: no AMX-BF16 on this CPU, the f32 attention serves",
                tier().name()
            );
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
}
