//! What happens to a 32×32 block of products as it leaves the tiles: bias, GELU or a residual
//! into f32, GELU into the next product's bf16 operand, or the head packs of attention; one
//! AVX-512 path and one portable path with the same values.

use super::*;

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
pub(super) enum BlockOut<'e> {
    /// f32 rows (`stride` apart) through an epilogue; the residual's γ is this block's slice.
    F32(*mut f32, usize, Epilogue<'e>),
    /// `gelu(y)` as bf16 into a tiled operand of `kp` columns (the pointer at the block's first
    /// row and column; row `r` at [`tiled_row`]`(kp, r)` from it).
    GeluBf16(*mut u16, usize),
    /// `y` as bf16 into one head's pack ([`HeadsOut`]).
    Heads(HeadsOut),
}

/// Where a block goes in one head's pack ([`HeadPacks`]): `part` 0 Q, 1 Kᵀ, 2 V; `base` that
/// head's buffer; the block's first token `i0`, first feature `c` (a multiple of 32), the padded
/// token count `tp` and head width `hd`. Rows are the block's; V writes token pairs, so a range's
/// odd rows are written with the even row before them.
#[derive(Clone, Copy)]
pub(super) struct HeadsOut {
    pub(super) part: usize,
    pub(super) base: *mut u16,
    pub(super) i0: usize,
    pub(super) c: usize,
    pub(super) tp: usize,
    pub(super) hd: usize,
    /// Real rows in the block.
    pub(super) rows: usize,
}

/// Where value `(token i, feature c)` of one head's pack goes, in u16 units from its base: Q
/// tiled, Kᵀ panel `i/16` row `c/2` column `i%16` pair `c%2`, V panel `c/16` row `i/2` column
/// `c%16` pair `i%2` ([`HeadPacks`]).
#[inline(always)]
pub(super) fn head_offset(part: usize, i: usize, c: usize, tp: usize, hd: usize) -> usize {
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
pub(super) fn gelu512(x: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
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
pub(super) const PAIR_INTERLEAVE: [i16; 32] = {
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
pub(super) unsafe fn block_epilogue_avx512(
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
                BlockOut::Heads(h) => head_row_avx512(c, r, y, bv, h),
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

/// Row `r` of a block (`y` = its two vectors after the bias `bv`) into one head's pack, the
/// [`BlockOut::Heads`] arm of [`block_epilogue_avx512`]: Q one store, Kᵀ a scatter of feature
/// pairs, V token pairs interleaved (an odd row goes with the even row before it).
///
/// # Safety
/// As [`block_epilogue_avx512`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
#[inline]
pub(super) unsafe fn head_row_avx512(
    c: &[f32; 1024],
    r: usize,
    y: [std::arch::x86_64::__m512; 2],
    bv: [std::arch::x86_64::__m512; 2],
    out: HeadsOut,
) {
    use std::arch::x86_64::*;
    let HeadsOut {
        part,
        base,
        i0,
        c: c0,
        tp,
        hd,
        rows: real,
    } = out;
    // SAFETY (whole body): the stores stay in this head's pack, per the contract.
    unsafe {
        let i = i0 + r;
        let h = _mm512_cvtne2ps_pbh(y[1], y[0]);
        let h = std::mem::transmute::<__m512bh, __m512i>(h);
        match part {
            0 => _mm512_storeu_si512(base.add(tiled(hd, i, c0)).cast(), h),
            // 16 feature pairs of token i, one u32 each, 64 bytes apart.
            1 => _mm512_i32scatter_epi32::<4>(
                base.add(head_offset(1, i, c0, tp, hd)).cast(),
                _mm512_mullo_epi32(
                    _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
                    _mm512_set1_epi32(16),
                ),
                h,
            ),
            // Tokens i, i + 1 interleaved (the pair's odd row comes with it).
            _ if r.is_multiple_of(2) => {
                let next = if r + 1 < real {
                    let z = [0usize, 16].map(|o| {
                        _mm512_add_ps(
                            _mm512_loadu_ps(c.as_ptr().add((r + 1) * 32 + o)),
                            bv[o / 16],
                        )
                    });
                    std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(z[1], z[0]))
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
}

/// One output row segment through the epilogue (the portable path; AMX CPUs take
/// [`block_epilogue_avx512`]).
#[inline(always)]
pub(super) fn epilogue_row(dst: &mut [f32], c: &[f32], b: Option<&[f32]>, e: Epilogue<'_>) {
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
