//! bf16 matrix products on the CPU's matrix units: weights rounded to bf16 once at load and packed
//! in the tile layout, activations rounded to bf16 per product, accumulation in f32.
//!
//! Tiers, chosen at run time ([`tier`], detected once per process):
//! - [`CpuTier::AmxBf16`]: Intel AMX tiles (`tdpbf16ps`, 16×16×32 per instruction), where CPUID
//!   has AMX-TILE + AMX-BF16 and Linux grants the tile state (`arch_prctl(ARCH_REQ_XCOMP_PERM,
//!   XFEATURE_XTILEDATA)`, requested once). Reached through `asm!` (the AMX intrinsics are not
//!   stable Rust).
//! - [`CpuTier::Avx512Bf16`]: AVX-512 BF16 (`vdpbf16ps`, 16 lanes × a pair of k per instruction):
//!   the same packed operands and epilogues, each 32×32 block computed in zmm registers instead
//!   of tiles. **Opt-in** (`TINYNAV_CPU_TIER=avx512-bf16`): on the AMX Xeon it was measured on,
//!   `vdpbf16ps` gave no more multiply-adds per second than f32 FMA and the f32 GEMM (better
//!   cache blocking) was faster (BENCHMARKS.md); it is there for CPUs where the bf16 dot product
//!   outruns f32 FMA, and to test this path on any AVX-512 BF16 CPU.
//! - [`CpuTier::F32`]: everywhere else (aarch64 / Jetson included) — callers keep the f32 GEMM.
//!
//! `TINYNAV_CPU_TIER=f32|avx512-bf16|amx-bf16` overrides the choice (a tier the CPU lacks is never
//! chosen: the request falls back to the detected one).
//!
//! Layout ("VNNI" pairs): B (`K × N`) is packed per 16-column panel, each panel `K/2` rows of
//! 16 columns × 2 consecutive k values (64 bytes, one tile row); K is padded to 32 and N to 32
//! with zeros, so every tile load is whole. A (`M × K`, [`Bf16Rows`]) is *tiled*: groups of 16
//! rows, each group `K/32` chunks of 16 rows × 32 values stored contiguously (1 KB, one tile).
//! Both operands' tile loads then read 1 KB in one run with a 64-byte stride; with A's rows `K`
//! apart the tile loads — not the multiply-adds — bounded the products (measured: twice the
//! multiply-adds per second with the tiled A at the encoder's shapes). Every tile operand also
//! starts on a cache line ([`crate::nn::aligned`]): a row straddling two lines made each tile
//! load ~3× slower.

use crate::nn::aligned::{AlignedVec, Block32};
use rayon::prelude::*;

/// Which bf16 hardware the CPU backend uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CpuTier {
    /// Intel AMX tiles (AMX-BF16).
    AmxBf16,
    /// AVX-512 BF16 dot products in zmm registers.
    Avx512Bf16,
    /// No bf16 matrix unit usable: f32 GEMM.
    F32,
}

impl CpuTier {
    /// Name for reports ("amx-bf16", "avx512-bf16", "f32").
    pub fn name(self) -> &'static str {
        match self {
            CpuTier::AmxBf16 => "amx-bf16",
            CpuTier::Avx512Bf16 => "avx512-bf16",
            CpuTier::F32 => "f32",
        }
    }

    /// Whether the bf16 products ([`linear_bf16_rows`], [`attention_bf16`]) run on this tier.
    pub fn has_bf16(self) -> bool {
        self != CpuTier::F32
    }
}

/// The tier this process uses, decided once: AMX-BF16 where CPUID, XCR0 and the Linux permission
/// grant it, else f32 — or what `TINYNAV_CPU_TIER` asks for, where the CPU has it.
pub fn tier() -> CpuTier {
    static T: std::sync::OnceLock<CpuTier> = std::sync::OnceLock::new();
    *T.get_or_init(|| {
        let detected = detect();
        match std::env::var("TINYNAV_CPU_TIER").as_deref() {
            Ok("f32") => CpuTier::F32,
            Ok("avx512-bf16") if avx512_bf16() => CpuTier::Avx512Bf16,
            _ => detected,
        }
    })
}

/// AVX-512 F, BW and BF16, with the OS saving the zmm state (what the standard detection checks).
fn avx512_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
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
pub(crate) fn to_bf16_slice(src: &[f32], dst: &mut [u16]) {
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
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
fn to_bf16_avx512(src: &[f32], dst: &mut [u16]) {
    let n = src.len().min(dst.len());
    for i in (0..n).step_by(32) {
        // SAFETY: i + min(32, n − i) ≤ n values of both slices.
        unsafe {
            cvt_run(
                src.as_ptr().add(i),
                dst.as_mut_ptr().add(i),
                (n - i).min(32),
            )
        };
    }
}

/// Rounds `n ≤ 32` values at `src` to bf16 at `dst` (masked loads and stores; `vcvtne2ps2bf16`
/// rounds as [`to_bf16`]). Inlined into its AVX-512 callers, so a 32-value run costs a handful
/// of instructions rather than a call.
///
/// # Safety
/// AVX-512 F/BW/BF16 present; `src` readable and `dst` writable for `n` values.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn cvt_run(src: *const f32, dst: *mut u16, n: usize) {
    use std::arch::x86_64::*;
    let m32 = if n >= 32 { u32::MAX } else { (1u32 << n) - 1 };
    // SAFETY: the masks cover exactly the n values (the caller's contract).
    unsafe {
        let lo = _mm512_maskz_loadu_ps(m32 as u16, src);
        let hi = _mm512_maskz_loadu_ps((m32 >> 16) as u16, src.add(16));
        let h = _mm512_cvtne2ps_pbh(hi, lo);
        _mm512_mask_storeu_epi16(dst.cast(), m32, std::mem::transmute::<__m512bh, __m512i>(h));
    }
}

/// `e^x` on 16 lanes with FMAs: [`crate::nn::fast_exp`]'s Cody–Waite reduction and polynomial,
/// fused, with the integer `n` from `vrndscaleps` and the `2^n` scaling by `vscalefps` (no clamp:
/// it saturates to 0 and ∞ itself; five instructions fewer than building `2^n` in the exponent
/// bits). For the bf16 paths only, whose results are rounded to bf16 (2⁻⁹) anyway.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn exp512_fma(x: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    // SAFETY (whole body): register arithmetic; AVX-512F (hence FMA) enabled by the caller.
    unsafe {
        let s = _mm512_set1_ps;
        let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm512_mul_ps(x, s(std::f32::consts::LOG2_E)),
        );
        let r = _mm512_fnmadd_ps(n, s(0.693_145_75), x);
        let r = _mm512_fnmadd_ps(n, s(1.428_606_8e-6), r);
        let mut q = _mm512_fmadd_ps(r, s(1.0 / 720.0), s(1.0 / 120.0));
        q = _mm512_fmadd_ps(r, q, s(1.0 / 24.0));
        q = _mm512_fmadd_ps(r, q, s(1.0 / 6.0));
        q = _mm512_fmadd_ps(r, q, s(0.5));
        q = _mm512_fmadd_ps(r, q, s(1.0));
        q = _mm512_fmadd_ps(r, q, s(1.0));
        _mm512_scalef_ps(q, n)
    }
}

/// GELU on 16 lanes for the bf16 sink: [`crate::nn::gelu_fast`]'s formula (Abramowitz–Stegun
/// erf) with FMAs and a refined reciprocal instead of the division — within ~1e-6 of it, far
/// below the bf16 rounding that follows (the f32 paths keep the bit-exact [`gelu512`]).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn gelu512_fma(x: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    // SAFETY (whole body): register arithmetic; AVX-512F enabled by the caller.
    unsafe {
        let s = _mm512_set1_ps;
        let z = _mm512_mul_ps(x, s(std::f32::consts::FRAC_1_SQRT_2));
        let a = _mm512_abs_ps(z);
        let den = _mm512_fmadd_ps(s(0.327_591_1), a, s(1.0));
        // rcp14 + one Newton step: ~2⁻²⁸ relative.
        let t0 = _mm512_rcp14_ps(den);
        let t = _mm512_mul_ps(t0, _mm512_fnmadd_ps(den, t0, s(2.0)));
        let mut p = _mm512_fmadd_ps(s(1.061_405_4), t, s(-1.453_152));
        p = _mm512_fmadd_ps(p, t, s(1.421_413_8));
        p = _mm512_fmadd_ps(p, t, s(-0.284_496_74));
        p = _mm512_fmadd_ps(p, t, s(0.254_829_6));
        p = _mm512_mul_ps(p, t);
        let e = _mm512_fnmadd_ps(
            p,
            exp512_fma(_mm512_mul_ps(_mm512_sub_ps(s(0.0), a), a)),
            s(1.0),
        );
        // erf carries z's sign.
        let sign = _mm512_and_si512(_mm512_castps_si512(z), _mm512_set1_epi32(i32::MIN));
        let erf = _mm512_castsi512_ps(_mm512_or_si512(_mm512_castps_si512(e), sign));
        let h = _mm512_mul_ps(s(0.5), x);
        _mm512_fmadd_ps(h, erf, h)
    }
}

/// The unnormalised softmax of one score row, in AVX-512 registers: `e_j = exp(scale·(x_j −
/// max x))` rounded to bf16 straight into row `r` of a tiled operand of `kp` columns (`out`,
/// whole 32-column chunks: columns `n ..` up to the chunk's end get 0), and `1 / Σ e_j` returned
/// — the attention scales its output rows by it, so the probabilities take one pass to write
/// instead of three (exp, normalise, round).
///
/// # Safety
/// AVX-512 F/BW/BF16 present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
fn softmax_bf16_avx512(row: &[f32], scale: f32, out: &mut [u16], kp: usize, r: usize) -> f32 {
    use std::arch::x86_64::*;
    let n = row.len();
    let p = row.as_ptr();
    let mask = |i: usize| -> u16 {
        let left = n.saturating_sub(i);
        if left >= 16 {
            0xffff
        } else {
            ((1u32 << left) - 1) as u16
        }
    };
    assert!(n == 0 || tiled(kp, r, n.div_ceil(32) * 32 - 1) < out.len());
    // SAFETY (whole body): every load is masked to the row's `n` values; the stores are row r's
    // chunks of `out` up to the last one the row touches (asserted in range above).
    unsafe {
        let ninf = _mm512_set1_ps(f32::NEG_INFINITY);
        let mut vm = ninf;
        for i in (0..n).step_by(16) {
            vm = _mm512_max_ps(vm, _mm512_mask_loadu_ps(ninf, mask(i), p.add(i)));
        }
        // scale > 0: max(scale·x) = scale·max(x).
        let vs = _mm512_set1_ps(scale);
        let ms = _mm512_set1_ps(-scale * _mm512_reduce_max_ps(vm));
        let mut acc = _mm512_setzero_ps();
        for c in (0..n).step_by(32) {
            let e = [c, c + 16].map(|i| {
                let k = mask(i);
                let x = _mm512_maskz_loadu_ps(k, p.add(i.min(n)));
                _mm512_maskz_mov_ps(k, exp512_fma(_mm512_fmadd_ps(x, vs, ms)))
            });
            acc = _mm512_add_ps(acc, _mm512_add_ps(e[0], e[1]));
            let h = _mm512_cvtne2ps_pbh(e[1], e[0]);
            _mm512_storeu_si512(
                out.as_mut_ptr().add(tiled(kp, r, c)).cast(),
                std::mem::transmute::<__m512bh, __m512i>(h),
            );
        }
        1.0 / _mm512_reduce_add_ps(acc)
    }
}

/// The unnormalised softmax of `row` rounded to bf16 into row `r` of the tiled `out` (`kp`
/// columns; the row's last chunk past `row.len()` gets 0), returning `1 / Σ e`
/// ([`softmax_bf16_avx512`]; `row` is left as scratch).
fn softmax_to_bf16(row: &mut [f32], scale: f32, out: &mut [u16], kp: usize, r: usize) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if avx512_bf16() {
        // SAFETY: the features were detected at run time.
        return unsafe { softmax_bf16_avx512(row, scale, out, kp, r) };
    }
    let m = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for x in row.iter_mut() {
        *x = crate::nn::fast_exp(scale * (*x - m));
        sum += *x;
    }
    put_row(out, kp, r, row);
    // The rest of the last chunk: padding keys get probability 0 (as on AVX-512).
    for c in row.len()..row.len().div_ceil(32) * 32 {
        out[tiled(kp, r, c)] = 0;
    }
    1.0 / sum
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
    /// `[N/16 panels][Kp/2][16][2]` bf16 bits, on cache lines (the tiles load them).
    data: AlignedVec<u16>,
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
        let mut data = AlignedVec::zeroed(kp * np);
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

/// Where a 32×32 block of products goes after the tiles.
#[derive(Clone, Copy)]
enum BlockOut<'e> {
    /// f32 rows (`stride` apart) through an epilogue; the residual's γ is this block's slice.
    F32(*mut f32, usize, Epilogue<'e>),
    /// `gelu(y)` as bf16 into a tiled operand of `kp` columns (the pointer at the block's first
    /// row and column; row `r` at [`tiled_row`]`(kp, r)` from it).
    GeluBf16(*mut u16, usize),
    /// `y` as bf16 into one head's pack ([`HeadPacks`]): `part` 0 Q, 1 Kᵀ, 2 V; `base` that
    /// head's buffer; the block's first token `i0`, first feature `c` (a multiple of 32), the
    /// padded token count `tp` and head width `hd`. Rows are the block's; V writes token pairs,
    /// so a range's odd rows are written with the even row before them.
    Heads {
        part: usize,
        base: *mut u16,
        i0: usize,
        c: usize,
        tp: usize,
        hd: usize,
        /// Real rows in the block.
        rows: usize,
    },
}

/// Where value `(token i, feature c)` of one head's pack goes, in u16 units from its base: Q
/// tiled, Kᵀ panel `i/16` row `c/2` column `i%16` pair `c%2`, V panel `c/16` row `i/2` column
/// `c%16` pair `i%2` ([`HeadPacks`]).
#[inline(always)]
fn head_offset(part: usize, i: usize, c: usize, tp: usize, hd: usize) -> usize {
    match part {
        0 => tiled(hd, i, c),
        1 => (i / 16) * hd * 16 + (c / 2) * 32 + (i % 16) * 2 + c % 2,
        _ => (c / 16) * tp * 16 + (i / 2) * 32 + (c % 16) * 2 + i % 2,
    }
}

/// [`crate::nn::gelu_fast`] on 16 lanes with the same operations in the same order (no FMA
/// contraction): bit-exact with the scalar formula.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn gelu512(x: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    // SAFETY (whole body): plain register arithmetic, AVX-512F enabled by the caller.
    unsafe {
        let s = _mm512_set1_ps;
        let z = _mm512_mul_ps(x, s(std::f32::consts::FRAC_1_SQRT_2));
        let a = _mm512_abs_ps(z);
        let t = _mm512_div_ps(
            s(1.0),
            _mm512_add_ps(s(1.0), _mm512_mul_ps(s(0.327_591_1), a)),
        );
        let mut p = _mm512_sub_ps(_mm512_mul_ps(s(1.061_405_4), t), s(1.453_152));
        p = _mm512_add_ps(_mm512_mul_ps(p, t), s(1.421_413_8));
        p = _mm512_sub_ps(_mm512_mul_ps(p, t), s(0.284_496_74));
        p = _mm512_add_ps(_mm512_mul_ps(p, t), s(0.254_829_6));
        p = _mm512_mul_ps(p, t);
        // fast_exp(−a²)
        let xe = _mm512_max_ps(
            _mm512_min_ps(_mm512_sub_ps(s(0.0), _mm512_mul_ps(a, a)), s(88.0)),
            s(-87.0),
        );
        let magic = s(12_582_912.0);
        let big = _mm512_add_ps(_mm512_mul_ps(xe, s(std::f32::consts::LOG2_E)), magic);
        let n = _mm512_sub_ps(big, magic);
        let k = _mm512_sub_epi32(_mm512_castps_si512(big), _mm512_castps_si512(magic));
        let r = _mm512_sub_ps(
            _mm512_sub_ps(xe, _mm512_mul_ps(n, s(0.693_145_75))),
            _mm512_mul_ps(n, s(1.428_606_8e-6)),
        );
        let mut q = _mm512_add_ps(s(1.0 / 120.0), _mm512_mul_ps(r, s(1.0 / 720.0)));
        q = _mm512_add_ps(s(1.0 / 24.0), _mm512_mul_ps(r, q));
        q = _mm512_add_ps(s(1.0 / 6.0), _mm512_mul_ps(r, q));
        q = _mm512_add_ps(s(0.5), _mm512_mul_ps(r, q));
        q = _mm512_add_ps(s(1.0), _mm512_mul_ps(r, q));
        q = _mm512_add_ps(s(1.0), _mm512_mul_ps(r, q));
        let scale = _mm512_castsi512_ps(_mm512_slli_epi32(
            _mm512_add_epi32(k, _mm512_set1_epi32(127)),
            23,
        ));
        let e = _mm512_sub_ps(s(1.0), _mm512_mul_ps(p, _mm512_mul_ps(q, scale)));
        // erf = z < 0 ? −e : e
        let neg = _mm512_cmp_ps_mask(z, s(0.0), _CMP_LT_OQ);
        let erf = _mm512_mask_sub_ps(e, neg, s(0.0), e);
        _mm512_mul_ps(_mm512_mul_ps(s(0.5), x), _mm512_add_ps(s(1.0), erf))
    }
}

/// [`crate::nn::gelu_fast`] over a slice in AVX-512 registers (16 lanes, a masked tail):
/// bit-exact with the scalar formula.
///
/// # Safety
/// AVX-512F present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn gelu_slice_avx512(v: &mut [f32]) {
    use std::arch::x86_64::*;
    for chunk in v.chunks_mut(16) {
        let mask = ((1u32 << chunk.len()) - 1) as u16;
        // SAFETY: the masked load and store touch only the chunk's `len` values.
        unsafe {
            let x = _mm512_maskz_loadu_ps(mask, chunk.as_ptr());
            _mm512_mask_storeu_ps(chunk.as_mut_ptr(), mask, gelu512(x));
        }
    }
}

/// `vpermt2w` indices interleaving the first 16 lanes of two vectors: lane `2f` ← `a[f]`,
/// `2f + 1` ← `b[f]` (`b` is lanes 32 ..).
#[cfg(target_arch = "x86_64")]
const PAIR_INTERLEAVE: [i16; 32] = {
    let mut v = [0i16; 32];
    let mut f = 0;
    while f < 16 {
        v[2 * f] = f as i16;
        v[2 * f + 1] = 32 + f as i16;
        f += 1;
    }
    v
};

/// The epilogue of one block in AVX-512 registers: per row two vectors of 16, masked to `cols`;
/// `y = c + b` and [`crate::nn::gelu_fast`] with the same operations in the same order (no FMA
/// contraction), so the values equal the scalar path's bit for bit.
///
/// # Safety
/// AVX-512 F/BW/BF16 present; `out` points at a block whose rows `rows` (< 32) have at least
/// `cols` writable values; `bias` and a residual's γ hold `cols` values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn block_epilogue_avx512(
    c: &[f32; 1024],
    rows: std::ops::Range<usize>,
    cols: usize,
    bias: Option<&[f32]>,
    out: BlockOut<'_>,
) {
    use std::arch::x86_64::*;
    let masks = [
        (if cols >= 16 {
            0xffff
        } else {
            (1u32 << cols) - 1
        }) as u16,
        (if cols >= 32 {
            0xffff
        } else if cols > 16 {
            (1u32 << (cols - 16)) - 1
        } else {
            0
        }) as u16,
    ];
    // SAFETY (whole body): loads from c (1024 values) and, masked to `cols`, from bias / γ and
    // the output rows, per the function's contract.
    unsafe {
        let zero = _mm512_setzero_ps();
        let bv = [0usize, 16].map(|h| match bias {
            Some(b) => _mm512_maskz_loadu_ps(masks[h / 16], b.as_ptr().add(h.min(b.len()))),
            None => zero,
        });
        for r in rows {
            let mut y = [zero; 2];
            for (h, v) in y.iter_mut().enumerate() {
                *v = _mm512_add_ps(_mm512_loadu_ps(c.as_ptr().add(r * 32 + 16 * h)), bv[h]);
            }
            match out {
                BlockOut::F32(p, stride, e) => {
                    for (h, v) in y.iter().enumerate() {
                        let m = masks[h];
                        if m == 0 {
                            continue;
                        }
                        let d = p.add(r * stride + 16 * h);
                        let val = match e {
                            Epilogue::Store => *v,
                            Epilogue::Gelu => gelu512(*v),
                            Epilogue::Residual(g) => {
                                let gv = _mm512_maskz_loadu_ps(m, g.as_ptr().add(16 * h));
                                _mm512_add_ps(_mm512_maskz_loadu_ps(m, d), _mm512_mul_ps(gv, *v))
                            }
                        };
                        _mm512_mask_storeu_ps(d, m, val);
                    }
                }
                BlockOut::Heads {
                    part,
                    base,
                    i0,
                    c: c0,
                    tp,
                    hd,
                    rows: real,
                } => {
                    let i = i0 + r;
                    let h = _mm512_cvtne2ps_pbh(y[1], y[0]);
                    let h = std::mem::transmute::<__m512bh, __m512i>(h);
                    match part {
                        0 => _mm512_storeu_si512(base.add(tiled(hd, i, c0)).cast(), h),
                        // 16 feature pairs of token i, one u32 each, 64 bytes apart.
                        1 => _mm512_i32scatter_epi32::<4>(
                            base.add(head_offset(1, i, c0, tp, hd)).cast(),
                            _mm512_mullo_epi32(
                                _mm512_setr_epi32(
                                    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15,
                                ),
                                _mm512_set1_epi32(16),
                            ),
                            h,
                        ),
                        // Tokens i, i + 1 interleaved (the pair's odd row comes with it).
                        _ if r % 2 == 0 => {
                            let next = if r + 1 < real {
                                let z = [0usize, 16].map(|o| {
                                    _mm512_add_ps(
                                        _mm512_loadu_ps(c.as_ptr().add((r + 1) * 32 + o)),
                                        bv[o / 16],
                                    )
                                });
                                std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(
                                    z[1], z[0],
                                ))
                            } else {
                                _mm512_setzero_si512()
                            };
                            for half in 0..2 {
                                // Lane 2f ← token i's feature 16·half + f, 2f + 1 ← token i+1's.
                                let idx = _mm512_add_epi16(
                                    _mm512_set1_epi16(16 * half as i16),
                                    _mm512_loadu_si512(PAIR_INTERLEAVE.as_ptr().cast()),
                                );
                                _mm512_storeu_si512(
                                    base.add(head_offset(2, i, c0 + 16 * half, tp, hd)).cast(),
                                    _mm512_permutex2var_epi16(h, idx, next),
                                );
                            }
                        }
                        _ => {}
                    }
                }
                BlockOut::GeluBf16(p, kp) => {
                    let h = _mm512_cvtne2ps_pbh(gelu512_fma(y[1]), gelu512_fma(y[0]));
                    let m = (masks[0] as u32) | ((masks[1] as u32) << 16);
                    _mm512_mask_storeu_epi16(
                        p.add(tiled_row(kp, r)).cast(),
                        m,
                        std::mem::transmute::<__m512bh, __m512i>(h),
                    );
                }
            }
        }
    }
}

/// One output row segment through the epilogue (the portable path; AMX CPUs take
/// [`block_epilogue_avx512`]).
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

/// Activations rounded to bf16 for the tiles: `M × K` real values in a buffer of `Mp × Kp`
/// (rows padded to 32, columns to a multiple of 32, padding zero), tiled (module docs: value
/// `(r, c)` at [`tiled`]`(Kp, r, c)`) — the A operand of [`linear_bf16_rows`]. Producers write it directly ([`layernorm_bf16`], a GELU product's
/// [`Sink::GeluBf16`], [`attention_bf16_rows`]), so the next product neither converts nor
/// allocates; [`Bf16Rows::reset`] keeps the allocation between uses.
#[derive(Clone, Debug, Default)]
pub struct Bf16Rows {
    /// On cache lines: the tiles load 64-byte rows.
    data: AlignedVec<u16>,
    m: usize,
    k: usize,
    kp: usize,
}

impl Bf16Rows {
    /// An empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Shapes the buffer for `m × k`, zeroing the padding (the real part is the producer's to
    /// write in full).
    pub fn reset(&mut self, m: usize, k: usize) {
        let (mp, kp) = (padded(m), padded(k));
        if self.data.len() < mp * kp {
            self.data.resize_zeroed(mp * kp);
        }
        (self.m, self.k, self.kp) = (m, k, kp);
        if kp > k {
            for r in 0..m {
                let o = tiled(kp, r, k);
                self.data[o..o + (kp - k)].fill(0);
            }
        }
        for r in m..mp {
            for c in (0..kp).step_by(32) {
                let o = tiled(kp, r, c);
                self.data[o..o + 32].fill(0);
            }
        }
    }

    /// Rounds `x` (`m × k` row-major) into the buffer.
    pub fn fill(&mut self, x: &[f32], m: usize, k: usize) {
        assert!(
            x.len() >= m * k,
            "Bf16Rows::fill: input shorter than {m}×{k}"
        );
        let kp = padded(k);
        self.write_blocks(m, k, SERIAL_BELOW, |r0, group| {
            for i in 0..16.min(m - r0) {
                put_row(group, kp, i, &x[(r0 + i) * k..(r0 + i + 1) * k]);
            }
        });
    }

    /// Shapes the buffer for `m × k` and has `row(r, dst)` write row `r` (`k` values) — a
    /// producer that rounds as it gathers (the convolutions' im2col), in parallel when large.
    pub fn write_rows(&mut self, m: usize, k: usize, row: impl Fn(usize, &mut [u16]) + Sync) {
        let kp = padded(k);
        // A gather is mostly copies: below ~1 MB of it, waking the pool costs more.
        self.write_blocks(m, k, SERIAL_BELOW * 4, |r0, group| {
            // The row is gathered contiguously, then copied into its chunks.
            let mut scratch = vec![0u16; k];
            for i in 0..16.min(m - r0) {
                row(r0 + i, &mut scratch);
                for (o, cols) in row_runs(kp, i, 0, k) {
                    group[o..o + cols.len()].copy_from_slice(&scratch[cols]);
                }
            }
        });
    }

    /// Shapes the buffer for `m × k` and hands `block(first_row, group)` each group of 16 rows
    /// (`16 · padded(k)` values, tiled: local row `i`, column `c` at `tiled(padded(k), i, c)`;
    /// the producer writes the group's real rows, columns `0 .. k`): on the calling thread when
    /// `m·k` is below `serial_below` (and no [`crate::nn::team`] is active), else in parallel.
    fn write_blocks(
        &mut self,
        m: usize,
        k: usize,
        serial_below: usize,
        block: impl Fn(usize, &mut [u16]) + Sync,
    ) {
        self.reset(m, k);
        let kp = self.kp;
        let f = |(b, rows): (usize, &mut [u16])| block(b * 16, rows);
        // Whole groups: a partial group's chunks still span 16 rows.
        let len = m.div_ceil(16) * 16 * kp;
        if m <= 16 || (m * k < serial_below && !crate::nn::team::active()) {
            self.data[..len].chunks_mut(kp * 16).enumerate().for_each(f);
        } else {
            crate::nn::team::par_chunks(&mut self.data[..len], kp * 16, |b, rows| f((b, rows)));
        }
    }

    /// Rows `M`.
    pub fn rows(&self) -> usize {
        self.m
    }

    /// Columns `K`.
    pub fn cols(&self) -> usize {
        self.k
    }

    /// The value at row `r`, column `c` (bf16 bits; padding reads 0).
    ///
    /// # Panics
    /// Outside the padded `Mp × Kp`.
    pub fn get(&self, r: usize, c: usize) -> u16 {
        assert!(
            r < padded(self.m) && c < self.kp,
            "Bf16Rows::get: ({r}, {c}) outside {}×{}",
            self.m,
            self.k
        );
        self.data[tiled(self.kp, r, c)]
    }
}

/// Where value `(r, c)` of a tiled A operand with `kp` columns lives (module docs): group
/// `r / 16` (`16 · kp` values), chunk `c / 32` (16 rows × 32), row `r % 16`, column `c % 32`.
#[inline(always)]
pub fn tiled(kp: usize, r: usize, c: usize) -> usize {
    tiled_row(kp, r) + (c / 32) * 512 + c % 32
}

/// Offset of row `r`'s first chunk in a tiled operand (add `(c / 32) · 512` for later chunks).
#[inline(always)]
fn tiled_row(kp: usize, r: usize) -> usize {
    (r / 16) * 16 * kp + (r % 16) * 32
}

/// The contiguous runs of row `r`, columns `c0 .. c0 + n` of a tiled operand: `(offset, the
/// columns − c0 it holds)`, one per 32-column chunk touched.
#[inline]
fn row_runs(
    kp: usize,
    r: usize,
    c0: usize,
    n: usize,
) -> impl Iterator<Item = (usize, std::ops::Range<usize>)> {
    let mut c = c0;
    std::iter::from_fn(move || {
        (c < c0 + n).then(|| {
            let len = (32 - c % 32).min(c0 + n - c);
            let run = (tiled(kp, r, c), c - c0..c - c0 + len);
            c += len;
            run
        })
    })
}

/// Rounds `src` into row `r` (columns `0 .. src.len()`) of a tiled operand (or of a group, `r`
/// < 16).
#[inline]
fn put_row(data: &mut [u16], kp: usize, r: usize, src: &[f32]) {
    assert!(
        src.is_empty() || tiled(kp, r, src.len() - 1) < data.len(),
        "put_row: row {r} outside the operand"
    );
    // SAFETY: every run lies in `data` (its last value does, asserted above); `data` is
    // borrowed exclusively.
    unsafe { put_row_raw(data.as_mut_ptr(), kp, r, 0, src) };
}

/// [`put_row_raw`] on AVX-512, the runs converted inline ([`cvt_run`]).
///
/// # Safety
/// AVX-512 F/BW/BF16 present; as [`put_row_raw`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn put_row_avx512(data: *mut u16, kp: usize, r: usize, c0: usize, src: &[f32]) {
    for (o, cols) in row_runs(kp, r, c0, src.len()) {
        // SAFETY: the caller's contract; the run's values are in `src`.
        unsafe { cvt_run(src.as_ptr().add(cols.start), data.add(o), cols.len()) };
    }
}

/// [`put_row`] at columns `c0 ..` behind a raw pointer (tasks writing disjoint parts).
///
/// # Safety
/// `data` is valid for writes at every [`tiled`]`(kp, r, c)`, `c0 ≤ c < c0 + src.len()`, and no
/// one else accesses those values meanwhile.
#[inline]
unsafe fn put_row_raw(data: *mut u16, kp: usize, r: usize, c0: usize, src: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if avx512_bf16() {
        // SAFETY: detected; the caller's contract.
        unsafe { put_row_avx512(data, kp, r, c0, src) };
        return;
    }
    for (o, cols) in row_runs(kp, r, c0, src.len()) {
        let n = cols.len();
        // SAFETY: per the function's contract.
        to_bf16_slice(&src[cols], unsafe {
            std::slice::from_raw_parts_mut(data.add(o), n)
        });
    }
}

/// `k` rounded up to the tiles' 32 (a [`Bf16Rows`] row's stride).
fn padded(k: usize) -> usize {
    k.div_ceil(32) * 32
}

/// Work below which a step runs on the calling thread: waking the pool costs more (values
/// converted; for products, 32×32×32 tile steps).
const SERIAL_BELOW: usize = 1 << 16;
const SERIAL_STEPS_BELOW: usize = 1024;

/// LayerNorm of each row of `x` (`rows × dim`, f32) straight into bf16 for the next product.
pub fn layernorm_bf16(x: &[f32], w: &[f32], b: &[f32], dim: usize, eps: f32, out: &mut Bf16Rows) {
    let m = x.len() / dim;
    let kp = padded(dim);
    out.write_blocks(m, dim, SERIAL_BELOW, |r0, group| {
        let mut row = vec![0f32; dim];
        for i in 0..16.min(m - r0) {
            crate::nn::layernorm::layernorm_row(
                &x[(r0 + i) * dim..(r0 + i + 1) * dim],
                w,
                b,
                eps,
                &mut row,
            );
            put_row(group, kp, i, &row);
        }
    });
}

/// Where [`linear_bf16_rows`] puts `y = x·W + b`.
pub enum Sink<'a> {
    /// f32 `M × N` through an [`Epilogue`].
    F32(&'a mut [f32], Epilogue<'a>),
    /// `gelu(y)` rounded to bf16, ready as the next product's A operand (the MLP's hidden layer).
    GeluBf16(&'a mut Bf16Rows),
    /// The attention's qkv product (`N = 3·heads·head_dim`, q | k | v): `y` rounded to bf16
    /// straight into each head's attention operands ([`HeadPacks`]), so the f32 qkv is never
    /// written and never packed.
    Heads(&'a mut HeadPacks),
}

/// Each head's attention operands in bf16, as [`attention_bf16_packed`] reads them: Q tiled
/// (`tp × hp`, like [`Bf16Rows`]), Kᵀ as VNNI panels (K-dim `hp`, N `tp`: `[tp/16][hp/2][16][2]`)
/// and V as VNNI panels (K-dim `tp`, N `hp`: `[hp/16][tp/2][16][2]`); `tp`, `hp` the token
/// count and head width rounded up to 32, padding zero. Written by a qkv product's
/// [`Sink::Heads`]; head widths and model widths must be multiples of 32
/// ([`HeadPacks::fits`]).
#[derive(Clone, Debug, Default)]
pub struct HeadPacks {
    q: AlignedVec<u16>,
    kt: AlignedVec<u16>,
    v: AlignedVec<u16>,
    t: usize,
    nh: usize,
    hd: usize,
}

impl HeadPacks {
    /// Empty packs.
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether `heads × head_dim` attention can be packed by the sink: the vector paths write
    /// whole 32-feature runs, so a 32-column output block lies in one head.
    pub fn fits(heads: usize, head_dim: usize) -> bool {
        heads > 0 && head_dim > 0 && head_dim.is_multiple_of(32)
    }

    /// Shapes the packs for `t` tokens of `nh × hd`: reallocated (zeroed) when the shape
    /// changes, else kept — the sink writes only real tokens and features, so the padding stays
    /// zero.
    ///
    /// # Panics
    /// When the shape does not [`fit`](Self::fits).
    pub fn reset(&mut self, t: usize, nh: usize, hd: usize) {
        assert!(
            Self::fits(nh, hd),
            "HeadPacks: {nh} heads of {hd} do not fit"
        );
        if (t, nh, hd) != (self.t, self.nh, self.hd) {
            let n = nh * padded(t) * hd;
            (self.q, self.kt, self.v) = (
                AlignedVec::zeroed(n),
                AlignedVec::zeroed(n),
                AlignedVec::zeroed(n),
            );
            (self.t, self.nh, self.hd) = (t, nh, hd);
        }
    }

    /// Tokens, heads, head width.
    pub fn shape(&self) -> (usize, usize, usize) {
        (self.t, self.nh, self.hd)
    }

    /// Head `h`'s (Q, Kᵀ, V).
    fn head(&self, h: usize) -> (&[u16], &[u16], &[u16]) {
        let n = padded(self.t) * self.hd;
        (
            &self.q[h * n..(h + 1) * n],
            &self.kt[h * n..(h + 1) * n],
            &self.v[h * n..(h + 1) * n],
        )
    }
}

mod linear;
pub use linear::{linear_bf16, linear_bf16_rows, linear_bf16_with};

mod attention;
pub use attention::{attention_bf16, attention_bf16_packed, attention_bf16_rows};

#[cfg(target_arch = "x86_64")]
mod amx;

/// The AVX-512 BF16 tier's block product: the same operands and result as
/// [`amx::block_32x32`], computed 8 rows at a time in 16 zmm accumulators (`vdpbf16ps`: 16
/// columns × one pair of k per instruction, A's pair broadcast).
#[cfg(target_arch = "x86_64")]
mod avx512;

/// Asks for share `i` of `n` of `data` in L2 (`prefetcht1`, a hint: no fault, no effect on
/// results).
#[inline(always)]
fn prefetch_share(data: &[u16], i: usize, n: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T1, _mm_prefetch};
        let share = data.len().div_ceil(n);
        let part = &data[(i * share).min(data.len())..((i + 1) * share).min(data.len())];
        for line in part.chunks(32) {
            // SAFETY: a prefetch of an address inside `data`; it never faults or writes.
            unsafe { _mm_prefetch::<_MM_HINT_T1>(line.as_ptr().cast()) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (data, i, n);
}

/// One 32×32 block product on `tier`'s unit (see [`amx::block_32x32`] for the operands).
///
/// # Safety
/// `tier` is [`tier`]'s bf16 tier (AMX tiles configured on this thread for AMX); the operands as
/// in [`amx::block_32x32`].
#[inline(always)]
unsafe fn block_product(
    tier: CpuTier,
    a: *const u16,
    kp: usize,
    p0: *const u16,
    p1: *const u16,
    c: *mut f32,
    ldc: usize,
) {
    // SAFETY: the caller's contract.
    unsafe {
        match tier {
            CpuTier::AmxBf16 => amx::block_32x32(a, kp, p0, p1, c, ldc),
            #[cfg(target_arch = "x86_64")]
            CpuTier::Avx512Bf16 => avx512::block_32x32(a, kp, p0, p1, c, ldc),
            _ => unreachable!("block products run only on a bf16 tier"),
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
#[path = "amx_stub.rs"]
mod amx;

#[cfg(test)]
mod tests {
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
}
