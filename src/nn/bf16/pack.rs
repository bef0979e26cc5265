//! The operands' layouts: the weights packed as VNNI panels ([`PackedBf16`]), the activations
//! tiled in bf16 ([`Bf16Rows`]), each head's attention operands ([`HeadPacks`]), and the row
//! writers the producers store through.

use super::*;

/// A `K × N` weight (`in × out`, as [`crate::nn::matmul::linear_cpu`] takes it) rounded to bf16
/// and packed for the tiles.
#[derive(Clone, Debug)]
pub struct PackedBf16 {
    /// `[N/16 panels][Kp/2][16][2]` bf16 bits, on cache lines (the tiles load them).
    pub(super) data: AlignedVec<u16>,
    pub(super) k: usize,
    pub(super) n: usize,
    pub(super) kp: usize,
    pub(super) np: usize,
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

/// Activations rounded to bf16 for the tiles: `M × K` real values in a buffer of `Mp × Kp`
/// (rows padded to 32, columns to a multiple of 32, padding zero), tiled (module docs: value
/// `(r, c)` at [`tiled`]`(Kp, r, c)`) — the A operand of [`linear_bf16_rows`]. Producers write it directly ([`layernorm_bf16`], a GELU product's
/// [`Sink::GeluBf16`], [`attention_bf16_rows`]), so the next product neither converts nor
/// allocates; [`Bf16Rows::reset`] keeps the allocation between uses.
#[derive(Clone, Debug, Default)]
pub struct Bf16Rows {
    /// On cache lines: the tiles load 64-byte rows.
    pub(super) data: AlignedVec<u16>,
    pub(super) m: usize,
    pub(super) k: usize,
    pub(super) kp: usize,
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
    pub(super) fn write_blocks(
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
pub(super) fn tiled_row(kp: usize, r: usize) -> usize {
    (r / 16) * 16 * kp + (r % 16) * 32
}

/// The contiguous runs of row `r`, columns `c0 .. c0 + n` of a tiled operand: `(offset, the
/// columns − c0 it holds)`, one per 32-column chunk touched.
#[inline]
pub(super) fn row_runs(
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
pub(super) fn put_row(data: &mut [u16], kp: usize, r: usize, src: &[f32]) {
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
pub(super) unsafe fn put_row_avx512(data: *mut u16, kp: usize, r: usize, c0: usize, src: &[f32]) {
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
pub(super) unsafe fn put_row_raw(data: *mut u16, kp: usize, r: usize, c0: usize, src: &[f32]) {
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
pub(super) fn padded(k: usize) -> usize {
    k.div_ceil(32) * 32
}
/// Each head's attention operands in bf16, as [`attention_bf16_packed`] reads them: Q tiled
/// (`tp × hp`, like [`Bf16Rows`]), Kᵀ as VNNI panels (K-dim `hp`, N `tp`: `[tp/16][hp/2][16][2]`)
/// and V as VNNI panels (K-dim `tp`, N `hp`: `[hp/16][tp/2][16][2]`); `tp`, `hp` the token
/// count and head width rounded up to 32, padding zero. Written by a qkv product's
/// [`Sink::Heads`]; head widths and model widths must be multiples of 32
/// ([`HeadPacks::fits`]).
#[derive(Clone, Debug, Default)]
pub struct HeadPacks {
    pub(super) q: AlignedVec<u16>,
    pub(super) kt: AlignedVec<u16>,
    pub(super) v: AlignedVec<u16>,
    pub(super) t: usize,
    pub(super) nh: usize,
    pub(super) hd: usize,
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
    pub(super) fn head(&self, h: usize) -> (&[u16], &[u16], &[u16]) {
        let n = padded(self.t) * self.hd;
        (
            &self.q[h * n..(h + 1) * n],
            &self.kt[h * n..(h + 1) * n],
            &self.v[h * n..(h + 1) * n],
        )
    }
}
