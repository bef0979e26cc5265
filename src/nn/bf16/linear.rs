//! `x · W + b` on the bf16 tiers: 32×32 blocks of the tiled A and the packed B, parallel over
//! blocks, each block's epilogue (bias, GELU, residual, head split) fused at its store.

use super::*;

/// `out[M×N] = x[M×K] · W + b` with W in bf16 on the AMX tiles (x rounded to bf16, f32
/// accumulation). Only call when [`tier`] has bf16 ([`CpuTier::has_bf16`]).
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
    assert!(
        x.len() >= m * w.k,
        "linear_bf16: input shorter than {m}×{}",
        w.k
    );
    let mut xa = Bf16Rows::new();
    xa.fill(x, m, w.k);
    linear_bf16_rows(&xa, w, b, Sink::F32(out, epilogue));
}

/// Tasks per thread in a product: the last task to finish leaves the other threads idle for
/// about half a task, so more, smaller tasks idle less.
const TASKS_PER_THREAD: usize = 8;

/// Output pointers of a product (its tasks write disjoint blocks).
enum Dst<'e> {
    F32(*mut f32, Epilogue<'e>),
    Bf16(*mut u16, usize),
    /// The packs' (Q, Kᵀ, V) bases, tokens padded, heads, head width.
    Heads([*mut u16; 3], usize, usize, usize),
}

impl<'e> Dst<'e> {
    /// Checks `sink` against the `m × n` product and takes its pointers.
    fn of(sink: Sink<'e>, m: usize, n: usize) -> Self {
        match sink {
            Sink::F32(out, e) => {
                assert!(
                    out.len() >= m * n
                        && match e {
                            Epilogue::Residual(g) => g.len() >= n,
                            _ => true,
                        },
                    "linear_bf16: output shorter than {m}×{n}"
                );
                Dst::F32(out.as_mut_ptr(), e)
            }
            Sink::GeluBf16(rows) => {
                rows.reset(m, n);
                Dst::Bf16(rows.data.as_mut_ptr(), rows.kp)
            }
            Sink::Heads(packs) => {
                let (nh, hd) = (packs.nh, packs.hd);
                assert!(
                    packs.t == m && n == 3 * nh * hd && HeadPacks::fits(nh, hd),
                    "linear_bf16: a {m}×{n} product into packs of {} tokens, {nh}×{hd}",
                    packs.t
                );
                Dst::Heads(
                    [
                        packs.q.as_mut_ptr(),
                        packs.kt.as_mut_ptr(),
                        packs.v.as_mut_ptr(),
                    ],
                    padded(m),
                    nh,
                    hd,
                )
            }
        }
    }

    /// Where block `(i0, j0)` (its first row and column; `cols` real columns) goes.
    ///
    /// # Safety
    /// `i0 < m`, `j0 < n` of the product the destination was made for.
    unsafe fn block(
        &self,
        i0: usize,
        j0: usize,
        n: usize,
        cols: usize,
        rows: usize,
    ) -> BlockOut<'e> {
        // SAFETY (pointer offsets): rows i0 .. i0 + rows < m and columns j0 .. j0 + cols ≤ n of
        // the output (f32 M × N, or bf16 rows of okp ≥ n).
        match self {
            Dst::F32(p, e) => BlockOut::F32(
                unsafe { p.add(i0 * n + j0) },
                n,
                match *e {
                    Epilogue::Residual(g) => Epilogue::Residual(&g[j0..j0 + cols]),
                    e => e,
                },
            ),
            Dst::Bf16(p, okp) => BlockOut::GeluBf16(unsafe { p.add(tiled(*okp, i0, j0)) }, *okp),
            &Dst::Heads(bases, tp, nh, hd) => {
                // The block's 32 columns lie in one head of one of q | k | v (hd a multiple of
                // 32); each head's buffer holds tp × hd values.
                let (part, rem) = (j0 / (nh * hd), j0 % (nh * hd));
                BlockOut::Heads(HeadsOut {
                    part,
                    base: unsafe { bases[part].add((rem / hd) * tp * hd) },
                    i0,
                    c: rem % hd,
                    tp,
                    hd,
                    rows,
                })
            }
        }
    }
}

/// How a product's `mb × nb` output blocks are shared among tasks: [`TASKS_PER_THREAD`] a
/// thread; whole column blocks where there are enough of them, so no two tasks stream the same
/// weight panels from memory. Tasks share the blocks evenly (sizes differ by at most one column
/// block or one block): rounding every task up to the same size left the last one short and a
/// thread idle.
struct Tasks {
    count: usize,
    by_columns: bool,
    mb: usize,
    nb: usize,
}

impl Tasks {
    fn new(mb: usize, nb: usize) -> Self {
        let want = rayon::current_num_threads() * TASKS_PER_THREAD;
        let by_columns = nb >= want / 2;
        let count = want.min(if by_columns { nb } else { mb * nb });
        Self {
            count,
            by_columns,
            mb,
            nb,
        }
    }

    /// Task `t`'s blocks (block `blk` is row block `blk % mb` of column block `blk / mb`).
    fn blocks(&self, t: usize) -> std::ops::Range<usize> {
        let (mb, nb, n) = (self.mb, self.nb, self.count);
        if self.by_columns {
            (t * nb / n) * mb..((t + 1) * nb / n) * mb
        } else {
            t * mb * nb / n..(t + 1) * mb * nb / n
        }
    }
}

/// Rows of a block the tiles compute: the last row block of a product that ends in (or just
/// past) its first half takes the tiles for 16 rows and AVX-512 for the 1–3 past them, instead
/// of a mostly empty second tile row. 0 off the AMX tier.
fn tile_rows(tier: CpuTier, wide: bool, rows: usize) -> usize {
    match rows {
        _ if tier != CpuTier::AmxBf16 => 0,
        20.. => 32,
        _ if !wide => 32,
        4.. => 16,
        _ => 0,
    }
}

/// A block's epilogue on the portable path (rows `part` of `c`, `cols` columns).
fn block_epilogue_scalar(
    c: &[f32; 1024],
    part: std::ops::Range<usize>,
    cols: usize,
    bias: Option<&[f32]>,
    out: BlockOut<'_>,
) {
    let mut y = [0f32; 32];
    for r in part {
        let src = &c[r * 32..r * 32 + cols];
        match out {
            BlockOut::F32(p, stride, e) => {
                // SAFETY: the block's rows and columns are in the output ([`Dst::block`]).
                let dst = unsafe { std::slice::from_raw_parts_mut(p.add(r * stride), cols) };
                epilogue_row(dst, src, bias, e);
            }
            BlockOut::GeluBf16(p, kp) => {
                epilogue_row(&mut y[..cols], src, bias, Epilogue::Gelu);
                // SAFETY: as above (the block's columns lie in one chunk).
                let dst = unsafe { std::slice::from_raw_parts_mut(p.add(tiled_row(kp, r)), cols) };
                to_bf16_slice(&y[..cols], dst);
            }
            BlockOut::Heads(HeadsOut {
                part,
                base,
                i0,
                c: c0,
                tp,
                hd,
                rows: real,
            }) => {
                // Element by element: V's token pairs need no pairing here.
                debug_assert!(r < real);
                epilogue_row(&mut y[..cols], src, bias, Epilogue::Store);
                for (f, &v) in y[..cols].iter().enumerate() {
                    // SAFETY: token i0 + r < m and feature c0 + f < hd of this head's pack (tp ×
                    // hd values); only this task writes it.
                    unsafe { *base.add(head_offset(part, i0 + r, c0 + f, tp, hd)) = to_bf16(v) };
                }
            }
        }
    }
}

/// The product on activations already in bf16 ([`Bf16Rows`], `M × K`), into a [`Sink`].
pub fn linear_bf16_rows(xa: &Bf16Rows, w: &PackedBf16, b: Option<&[f32]>, sink: Sink<'_>) {
    let tier = tier();
    assert!(tier.has_bf16(), "linear_bf16 needs a bf16 tier");
    let (k, n, kp, np) = (w.k, w.n, w.kp, w.np);
    let m = xa.m;
    assert!(
        xa.k == k && xa.kp == kp,
        "linear_bf16: activations are {}×{}, the weight takes {k} inputs",
        xa.m,
        xa.k
    );
    assert!(
        b.is_none_or(|b| b.len() >= n),
        "linear_bf16: bias shorter than {n}"
    );
    let dst = Dst::of(sink, m, n);
    if m == 0 || n == 0 {
        return;
    }
    // Tasks: 32-row × 32-column output blocks; columns outer so a task's B panels stay hot.
    let (mb, nb) = (m.div_ceil(32), np / 32);
    let product = Product {
        xa,
        w,
        b,
        dst,
        m,
        n,
        mb,
        nb,
        tier,
        wide: avx512_bf16(),
    };
    // Small products (the heads' convolutions) on the calling thread: a parallel region costs
    // more than they take.
    if mb * nb * (kp / 32) < SERIAL_STEPS_BELOW {
        product.run(0..mb * nb);
    } else {
        let tasks = Tasks::new(mb, nb);
        crate::nn::team::par_tasks(tasks.count, |t| product.run(tasks.blocks(t)));
    }
}

/// One product's operands, destination and shape, shared by its tasks. Block `blk` is row
/// block `blk % mb` of column block `blk / mb`.
struct Product<'a, 'e> {
    xa: &'a Bf16Rows,
    w: &'a PackedBf16,
    b: Option<&'a [f32]>,
    dst: Dst<'e>,
    m: usize,
    n: usize,
    mb: usize,
    nb: usize,
    tier: CpuTier,
    /// AVX-512 BF16 present (the vector epilogue and the rows past the tiles).
    wide: bool,
}

// SAFETY: tasks write disjoint (row block, column block) parts of the output.
unsafe impl Sync for Product<'_, '_> {}

impl Product<'_, '_> {
    /// Runs blocks `task` in order, software-pipelined: block i's epilogue runs a few rows
    /// after each of block i+1's k steps, between its tile instructions, so the vector unit
    /// works through it while the tiles compute (placed after them, it waited behind them in
    /// the reorder buffer; after a tile store, loads wait for the store).
    fn run(&self, task: std::ops::Range<usize>) {
        if self.tier == CpuTier::AmxBf16 {
            // SAFETY: AMX is granted (the tier says so); the tile config is per thread.
            unsafe { amx::configure() };
        }
        let end = task.end;
        let per_step = 32usize.div_ceil(self.w.kp / 32);
        let mut bufs = [Block32::new(), Block32::new()];
        let mut prev = None;
        for (i, blk) in task.enumerate() {
            let [even, odd] = &mut bufs;
            let (cur, old) = if i % 2 == 0 { (even, odd) } else { (odd, even) };
            let mut done = 0;
            if let Some((p, _)) = prev {
                let old = &old.0;
                self.start(blk, end, &mut |step| {
                    let r = step * per_step;
                    self.finish(p, old, r..r + per_step);
                    done = r + per_step;
                });
                self.finish(p, old, done..32);
            } else {
                self.start(blk, end, &mut |_| {});
            }
            self.finish_product(blk, &mut cur.0);
            prev = Some((blk, i % 2));
        }
        if let Some((p, at)) = prev {
            self.finish(p, &bufs[at].0, 0..32);
        }
    }

    /// Block `blk`'s A rows and B panels.
    fn operands(&self, blk: usize) -> (*const u16, *const u16, *const u16) {
        let (bi, bj, kp) = (blk % self.mb, blk / self.mb, self.w.kp);
        (
            self.xa.data[bi * 32 * kp..].as_ptr(),
            self.w.data[(2 * bj) * kp * 16..].as_ptr(),
            self.w.data[(2 * bj + 1) * kp * 16..].as_ptr(),
        )
    }

    /// Rows of block `blk` that hold output rows.
    fn rows(&self, blk: usize) -> usize {
        32.min(self.m - (blk % self.mb) * 32)
    }

    /// Block `blk`'s product, first half: the tiles' loads and products (results left in the
    /// tiles), `between` called after each k step. `end` is the task's last block + 1.
    fn start(&self, blk: usize, end: usize, between: &mut dyn FnMut(usize)) {
        let (bi, bj, kp, mb) = (blk % self.mb, blk / self.mb, self.w.kp, self.mb);
        // The weights stream from memory once per frame (~3.5 MB a ViT-S block, more than L2):
        // while this column block's row blocks run, fetch the task's next column block's
        // panels into L2, a 1/mb share per row block.
        if bj + 1 < self.nb && (bj + 1) * mb < end {
            let next = &self.w.data[(2 * bj + 2) * kp * 16..(2 * bj + 4) * kp * 16];
            prefetch_share(next, bi, mb);
        }
        let (a, p0, p1) = self.operands(blk);
        // SAFETY: A has 32 rows of kp from bi·32; each panel has kp/2 rows of 32 u16; AMX is
        // configured (`run`) when these run.
        match tile_rows(self.tier, self.wide, self.rows(blk)) {
            32 => unsafe { amx::product_32x32_with(a, kp, p0, p1, between) },
            16 => unsafe { amx::product_16x32_with(a, kp, p0, p1, between) },
            _ => {}
        }
    }

    /// Second half: the tiles' results into `c`, the rows past them (or the whole block off
    /// the AMX tier) on AVX-512.
    fn finish_product(&self, blk: usize, c: &mut [f32; 1024]) {
        let ((a, p0, p1), cp, kp) = (self.operands(blk), c.as_mut_ptr(), self.w.kp);
        let rows = self.rows(blk);
        // SAFETY: as in `start`; C is 32×32; the AVX-512 paths run only where detected.
        unsafe {
            match (self.tier, tile_rows(self.tier, self.wide, rows)) {
                (CpuTier::AmxBf16, 32) => amx::store_32x32(cp, 32),
                #[cfg(target_arch = "x86_64")]
                (CpuTier::AmxBf16, t) => {
                    if t == 16 {
                        amx::store_16x32(cp, 32);
                    }
                    if rows > t {
                        avx512::rows_32(a, kp, p0, p1, cp, 32, t, rows - t);
                    }
                }
                _ => block_product(self.tier, a, kp, p0, p1, cp, 32),
            }
        }
    }

    /// Block `blk`'s epilogue (rows `part`) from its product `c`.
    fn finish(&self, blk: usize, c: &[f32; 1024], part: std::ops::Range<usize>) {
        let (bi, bj, n) = (blk % self.mb, blk / self.mb, self.n);
        let rows = self.rows(blk);
        let part = part.start.min(rows)..part.end.min(rows);
        let cols = 32.min(n - bj * 32);
        let bias = self.b.map(|b| &b[bj * 32..bj * 32 + cols]);
        // SAFETY: bi·32 < m and bj·32 < n; no other task writes this block.
        let out = unsafe { self.dst.block(bi * 32, bj * 32, n, cols, rows) };
        if self.wide {
            // SAFETY: AVX-512 F/BW/BF16 detected; the block's rows and columns are in the
            // output (above); bias and γ hold `cols` values.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                block_epilogue_avx512(c, part, cols, bias, out)
            };
            return;
        }
        block_epilogue_scalar(c, part, cols, bias, out);
    }
}
