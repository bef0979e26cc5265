use std::arch::x86_64::*;

/// `c[32×32] = A[32 × kp] · (panels p0, p1)`.
///
/// # Safety
/// AVX-512 F/BW/BF16 present; `a` has two tiled groups of 16 rows of `kp` bf16
/// ([`super::Bf16Rows`]), `p0`/`p1` `kp/2` rows of 32 bf16, `c` room for 32 rows of 32 f32
/// `ldc` apart; `kp` a multiple of 32.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
pub unsafe fn block_32x32(
    a: *const u16,
    kp: usize,
    p0: *const u16,
    p1: *const u16,
    c: *mut f32,
    ldc: usize,
) {
    // SAFETY: every row group lies in A's 32 rows and C's (the contract).
    for r0 in (0..32).step_by(8) {
        unsafe { rows_n::<8>(a, kp, p0, p1, c, ldc, r0) };
    }
}

/// Rows `r0 .. r0 + R` of [`block_32x32`]'s product in `2R` zmm accumulators (`vdpbf16ps`:
/// 16 columns × one pair of k per instruction, A's pair broadcast); each panel load serves
/// the R rows.
///
/// # Safety
/// As [`block_32x32`]; `r0 + R ≤ 32`; AVX-512 F/BW/BF16 enabled in the caller.
#[inline(always)]
unsafe fn rows_n<const R: usize>(
    a: *const u16,
    kp: usize,
    p0: *const u16,
    p1: *const u16,
    c: *mut f32,
    ldc: usize,
    r0: usize,
) {
    // SAFETY (whole body): loads inside A's rows r0 .. r0 + R and the panels' kp/2 rows,
    // stores inside C's rows (the contract).
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        for k2 in 0..kp / 2 {
            let b0: __m512bh =
                std::mem::transmute(_mm512_loadu_si512(p0.add(k2 * 32) as *const __m512i));
            let b1: __m512bh =
                std::mem::transmute(_mm512_loadu_si512(p1.add(k2 * 32) as *const __m512i));
            for (r, acc) in acc.iter_mut().enumerate() {
                let at = super::tiled(kp, r0 + r, 2 * k2);
                let pair = (a.add(at) as *const u32).read_unaligned();
                let av: __m512bh = std::mem::transmute(_mm512_set1_epi32(pair as i32));
                acc[0] = _mm512_dpbf16_ps(acc[0], av, b0);
                acc[1] = _mm512_dpbf16_ps(acc[1], av, b1);
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            _mm512_storeu_ps(c.add((r0 + r) * ldc), acc[0]);
            _mm512_storeu_ps(c.add((r0 + r) * ldc + 16), acc[1]);
        }
    }
}

/// Rows `r0 .. r0 + rows` of [`block_32x32`]'s product, one row at a time (two accumulators
/// per row): the few rows a product's last row block has past a multiple of 16, cheaper
/// here than a mostly empty tile.
///
/// # Safety
/// As [`block_32x32`]; `r0 + rows ≤ 32`.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn rows_32(
    a: *const u16,
    kp: usize,
    p0: *const u16,
    p1: *const u16,
    c: *mut f32,
    ldc: usize,
    r0: usize,
    rows: usize,
) {
    // SAFETY: each row lies in A's and C's rows r0 .. r0 + rows ≤ 32 (the contract).
    for r in r0..r0 + rows {
        unsafe { rows_n::<1>(a, kp, p0, p1, c, ldc, r) };
    }
}
