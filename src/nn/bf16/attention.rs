//! Multi-head attention on the bf16 tiers: q, k, v and the probabilities in bf16, scores and
//! softmax in f32, one task per (head, 64 query rows).

use super::*;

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
    assert!(
        out.len() >= t * d,
        "attention_bf16: output shorter than {t}×{d}"
    );
    attention_impl(
        AttnSrc::Qkv(qkv),
        AttnDst::F32(out.as_mut_ptr()),
        t,
        d,
        nh,
        hd,
        scale,
    );
}

/// [`attention_bf16`] with the output rounded to bf16 as the next product's A operand.
pub fn attention_bf16_rows(
    qkv: &[f32],
    out: &mut Bf16Rows,
    t: usize,
    d: usize,
    nh: usize,
    hd: usize,
    scale: f32,
) {
    out.reset(t, d);
    attention_impl(
        AttnSrc::Qkv(qkv),
        AttnDst::Bf16(out.data.as_mut_ptr(), out.kp),
        t,
        d,
        nh,
        hd,
        scale,
    );
}

/// [`attention_bf16_rows`] over operands a qkv product's [`Sink::Heads`] wrote (`t` tokens,
/// `d = heads × head_dim`), the output rounded to bf16 as the next product's A operand.
///
/// # Panics
/// When the tier has no bf16 unit.
pub fn attention_bf16_packed(packs: &HeadPacks, out: &mut Bf16Rows, scale: f32) {
    let (t, nh, hd) = packs.shape();
    out.reset(t, nh * hd);
    attention_impl(
        AttnSrc::Packed(packs),
        AttnDst::Bf16(out.data.as_mut_ptr(), out.kp),
        t,
        nh * hd,
        nh,
        hd,
        scale,
    );
}

/// Where attention reads q, k, v: `t × 3d` f32 (packed per head in its task), or packs.
#[derive(Clone, Copy)]
enum AttnSrc<'a> {
    Qkv(&'a [f32]),
    Packed(&'a HeadPacks),
}

/// Where attention writes row `i`, columns `c0 .. c0 + n`.
#[derive(Clone, Copy)]
enum AttnDst {
    /// `t × d` f32.
    F32(*mut f32),
    /// `Tp × kp` bf16, tiled.
    Bf16(*mut u16, usize),
}

/// Head `h`'s operands from `qkv` (`t × 3d` f32) in bf16, `tp × hp` padded (padding left as
/// the caller zeroed it): Q tiled (the A operand of the scores), Kᵀ as VNNI panels (K-dim `hp`,
/// N `tp`: per 16 keys, each pair of features one 64-byte row), V as VNNI panels (K-dim `tp`,
/// N `hp`: per 16 features, each pair of keys one row) — the layout of [`HeadPacks`]. Any head
/// width; the encoder's heads (multiples of 32) come packed by the qkv product ([`Sink::Heads`]),
/// so this serves the f32-qkv entry points.
pub(super) fn pack_head(
    qkv: &[f32],
    h: usize,
    t: usize,
    d: usize,
    hd: usize,
    (tp, hp): (usize, usize),
    (q, kt, v): (&mut [u16], &mut [u16], &mut [u16]),
) {
    let cvt = to_bf16_slice;
    let pairs = hd.div_ceil(2);
    // Rows rounded with the vector conversion; the odd tails stay zero.
    let (mut kr, mut v0, mut v1) = (vec![0u16; hp], vec![0u16; hp], vec![0u16; hp]);
    let col = |j: usize, part: usize| &qkv[j * 3 * d + part * d + h * hd..][..hd];
    assert!(q.len() >= tp * hp && kt.len() >= hp * tp && v.len() >= tp * hp);
    for j in 0..t {
        put_row(q, hp, j, col(j, 0));
        cvt(col(j, 1), &mut kr);
        // Kᵀ[c][j] = K[j][c]: key j's feature pairs go down its panel's column (u32 units).
        let base = (j / 16) * hp * 16 + (j % 16) * 2;
        for (p, pair) in kr[..2 * pairs].chunks_exact(2).enumerate() {
            kt[base + p * 32..base + p * 32 + 2].copy_from_slice(pair);
        }
    }
    for jp in 0..t.div_ceil(2) {
        cvt(col(2 * jp, 2), &mut v0);
        if 2 * jp + 1 < t {
            cvt(col(2 * jp + 1, 2), &mut v1);
        } else {
            v1.fill(0);
        }
        // V[j][c]: keys 2jp, 2jp + 1 interleaved, 16 features per panel row.
        for (cp, (a, b)) in v0.chunks_exact(16).zip(v1.chunks_exact(16)).enumerate() {
            let row = &mut v[cp * tp * 16 + jp * 32..][..32];
            for ((o, &x), &y) in row.chunks_exact_mut(2).zip(a).zip(b) {
                o[0] = x;
                o[1] = y;
            }
        }
    }
}

fn attention_impl(
    src: AttnSrc<'_>,
    dst: AttnDst,
    t: usize,
    d: usize,
    nh: usize,
    hd: usize,
    scale: f32,
) {
    let tier = tier();
    assert!(tier.has_bf16(), "attention_bf16 needs a bf16 tier");
    assert!(nh * hd <= d);
    match src {
        AttnSrc::Qkv(qkv) => assert!(qkv.len() >= t * 3 * d),
        AttnSrc::Packed(p) => assert!(p.shape() == (t, nh, hd) && hd.is_multiple_of(32)),
    }
    let (tp, hp) = (t.div_ceil(32) * 32, hd.div_ceil(32) * 32);
    // Per head: Q (bf16, tp × hp, tiled), Kᵀ as VNNI panels (K-dim hp, N tp), V as VNNI panels
    // (K-dim tp, N hp); padding zero.
    let pack = |qkv: &[f32], h: usize| {
        let mut q = AlignedVec::zeroed(tp * hp);
        let mut kt = AlignedVec::zeroed(hp * tp);
        let mut v = AlignedVec::zeroed(tp * hp);
        pack_head(qkv, h, t, d, hd, (tp, hp), (&mut q, &mut kt, &mut v));
        (q, kt, v)
    };
    struct Out(AttnDst);
    // SAFETY: each task writes its own rows of one head's columns.
    unsafe impl Sync for Out {}
    let o = Out(dst);
    let blocks = tp / 32;
    // One task per head: its q, kᵀ, v (packed here from the f32 qkv, or the packs the qkv
    // product wrote), then all its query blocks (one parallel region).
    crate::nn::team::par_tasks(nh, |h| {
        let o = &o;
        let packed;
        let (q, kt, v): (&[u16], &[u16], &[u16]) = match src {
            AttnSrc::Qkv(qkv) => {
                packed = pack(qkv, h);
                (&packed.0, &packed.1, &packed.2)
            }
            AttnSrc::Packed(p) => p.head(h),
        };
        // Scores and probabilities of one query block: this thread's, kept between calls (two
        // allocations per head and layer otherwise). Every value read is written first: the
        // scores fill all tp columns of the 32 rows, the softmax every chunk of its row.
        let (mut sc, mut p) = ATTN_SCRATCH.take();
        sc.resize_zeroed(32 * tp);
        p.resize_zeroed(32 * tp);
        if tier == CpuTier::AmxBf16 {
            // SAFETY: AMX granted (the tier says so); the configuration is per thread.
            unsafe { amx::configure() };
        }
        let shape = HeadShape { t, tp, hp, hd, d };
        for bi in 0..blocks {
            block_scores(tier, &q[bi * 32 * hp..], kt, &shape, &mut sc);
            // Softmax over the t real keys (padding keys get probability 0), in f32, left
            // unnormalised: the rows of P·V are scaled by `inv` instead.
            let mut inv = [0f32; 32];
            for (r, inv) in inv.iter_mut().enumerate() {
                *inv = softmax_to_bf16(&mut sc[r * tp..r * tp + t], scale, &mut p, tp, r);
            }
            // SAFETY: this task is the only one writing head h's columns.
            unsafe { block_values(tier, &p, v, &inv, &shape, bi, h, o.0) };
        }
        ATTN_SCRATCH.set((sc, p));
    });
}

/// One head's sizes: `t` tokens (`tp` padded), head width `hd` (`hp` padded), model width `d`.
struct HeadShape {
    t: usize,
    tp: usize,
    hp: usize,
    hd: usize,
    d: usize,
}

/// Scores of one 32-row query block `q` against every key, into `sc` (32 rows of `tp`): with
/// 64-wide heads on AMX, the query block stays in four tiles for every key (two loads per 16
/// keys instead of four).
fn block_scores(tier: CpuTier, q: &[u16], kt: &[u16], s: &HeadShape, sc: &mut [f32]) {
    let (tp, hp) = (s.tp, s.hp);
    assert!(q.len() >= 32 * hp && kt.len() >= hp * tp && sc.len() >= 32 * tp);
    if tier == CpuTier::AmxBf16 && hp == 64 {
        // SAFETY: AMX configured by the caller; q has 32 rows of 64, kt tp/16 panels of 32 pair
        // rows, sc 32 rows of tp (checked above).
        unsafe { amx::scores_q64(q.as_ptr(), kt.as_ptr(), tp / 16, sc.as_mut_ptr(), tp) };
        return;
    }
    for bj in 0..tp / 32 {
        // SAFETY: q has 32 rows of hp; the Kᵀ panels 2bj, 2bj+1 have hp/2 rows of 32 u16; sc is
        // 32 rows of tp, this block its columns bj·32 ..
        unsafe {
            block_product(
                tier,
                q.as_ptr(),
                hp,
                kt[2 * bj * hp * 16..].as_ptr(),
                kt[(2 * bj + 1) * hp * 16..].as_ptr(),
                sc[bj * 32..].as_mut_ptr(),
                tp,
            )
        };
    }
}

/// `P · V` of query block `bi` of head `h` (`p` 32 rows of `tp` bf16 probabilities, rows
/// scaled by `inv`) into the head's columns of `dst`.
///
/// # Safety
/// `dst` holds `t × d` values (or a tiled operand of `kp ≥ d`) and no other thread writes head
/// `h`'s columns of rows `bi·32 ..`; AMX configured by the caller on that tier.
#[allow(clippy::too_many_arguments)]
unsafe fn block_values(
    tier: CpuTier,
    p: &[u16],
    v: &[u16],
    inv: &[f32; 32],
    s: &HeadShape,
    bi: usize,
    h: usize,
    dst: AttnDst,
) {
    let (tp, hp, hd, d) = (s.tp, s.hp, s.hd, s.d);
    assert!(p.len() >= 32 * tp && v.len() >= tp * hp);
    let mut cb = Block32::new();
    let c = &mut cb.0;
    let rows = 32.min(s.t.saturating_sub(bi * 32));
    for bc in 0..hp / 32 {
        // SAFETY: p is 32 rows of tp; the V panels 2bc, 2bc+1 have tp/2 rows of 32 u16.
        unsafe {
            block_product(
                tier,
                p.as_ptr(),
                tp,
                v[2 * bc * tp * 16..].as_ptr(),
                v[(2 * bc + 1) * tp * 16..].as_ptr(),
                c.as_mut_ptr(),
                32,
            )
        };
        let cols = 32.min(hd.saturating_sub(bc * 32));
        for r in 0..rows {
            let i = bi * 32 + r;
            let col = h * hd + bc * 32;
            let mut y = [0f32; 32];
            for (y, &v) in y.iter_mut().zip(&c[r * 32..r * 32 + cols]) {
                *y = v * inv[r];
            }
            let src = &y[..cols];
            // SAFETY: row i < t, columns col .. col + cols < (h+1)·hd ≤ d of the output (the
            // function's contract).
            match dst {
                AttnDst::F32(p) => {
                    unsafe { std::slice::from_raw_parts_mut(p.add(i * d + col), cols) }
                        .copy_from_slice(src)
                }
                AttnDst::Bf16(p, kp) => unsafe { put_row_raw(p, kp, i, col, src) },
            }
        }
    }
}

std::thread_local! {
    /// [`attention_impl`]'s per-thread scores and probabilities (taken, not borrowed: a thread
    /// waiting in a parallel region may run another attention task).
    static ATTN_SCRATCH: std::cell::Cell<(AlignedVec<f32>, AlignedVec<u16>)> =
        std::cell::Cell::new(Default::default());
}
