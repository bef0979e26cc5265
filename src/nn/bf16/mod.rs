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

mod epilogue;
mod pack;
mod tier;
pub use epilogue::*;
pub use pack::*;
pub use tier::*;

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
mod tests;
