//! The AMX tier: tile configuration and the tile products (`tdpbf16ps`) through `asm!`.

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
        unsafe { asm!("ldtilecfg [{0}]", in(reg) CONFIG.0.as_ptr(), options(nostack, readonly)) };
        CONFIGURED.set(true);
    }
}

/// `c[32×32] = A[32 × kp] · (panels p0, p1)`: tiles 0–3 accumulate the four 16×16 quarters,
/// 4–5 hold A's two row halves, 6–7 the two B panels, 32 values of k per step; every load
/// is 1 KB in one run (64-byte stride).
///
/// # Safety
/// Tiles configured ([`configure`]); `a` has two tiled groups of 16 rows of `kp` bf16
/// ([`super::Bf16Rows`]), `p0`/`p1` `kp/2` rows of 32 bf16, `c` room for 32 rows of 32 f32
/// `ldc` apart; `kp` a multiple of 32.
pub unsafe fn block_32x32(
    a: *const u16,
    kp: usize,
    p0: *const u16,
    p1: *const u16,
    c: *mut f32,
    ldc: usize,
) {
    // SAFETY: per the function's contract.
    unsafe {
        product_32x32(a, kp, p0, p1);
        store_32x32(c, ldc);
    }
}

/// [`block_32x32`]'s products, left in tiles 0–3 for [`store_32x32`]: work placed between
/// the two overlaps the tiles' compute (loads issued after a tile store wait for it).
///
/// # Safety
/// As [`block_32x32`].
pub unsafe fn product_32x32(a: *const u16, kp: usize, p0: *const u16, p1: *const u16) {
    // SAFETY: per the function's contract.
    unsafe { product_32x32_with(a, kp, p0, p1, |_| {}) }
}

/// [`product_32x32`] with `between(step)` run after each 32-wide k step: vector work
/// interleaved with the tile instructions executes while the tiles compute (placed after
/// them all, it waited behind them in the reorder buffer).
///
/// # Safety
/// As [`block_32x32`]; `between` touches no tile.
#[inline(always)]
pub unsafe fn product_32x32_with(
    a: *const u16,
    kp: usize,
    p0: *const u16,
    p1: *const u16,
    mut between: impl FnMut(usize),
) {
    // SAFETY: per the function's contract: every tile load stays in its operand.
    unsafe {
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            options(nostack, nomem)
        );
        let (sa, sb) = (64usize, 64usize);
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
                a0 = in(reg) a.add(kk * 16),
                a1 = in(reg) a1.add(kk * 16),
                sa = in(reg) sa,
                b0 = in(reg) p0.add(kk * 16),
                b1 = in(reg) p1.add(kk * 16),
                sb = in(reg) sb,
                options(nostack, readonly)
            );
            between(kk / 32);
            kk += 32;
        }
    }
}

/// Stores tiles 0–3 ([`product_32x32`]'s 32×32 result) to `c` (32 rows `ldc` apart).
///
/// # Safety
/// Tiles configured and holding a product; `c` room for 32 rows of 32 f32 `ldc` apart.
pub unsafe fn store_32x32(c: *mut f32, ldc: usize) {
    let sc = ldc * 4;
    // SAFETY: per the function's contract.
    unsafe {
        asm!(
            "tilestored [{c0} + {sc}*1], tmm0",
            "tilestored [{c1} + {sc}*1], tmm1",
            "tilestored [{c2} + {sc}*1], tmm2",
            "tilestored [{c3} + {sc}*1], tmm3",
            c0 = in(reg) c,
            c1 = in(reg) c.add(16),
            c2 = in(reg) c.add(16 * ldc),
            c3 = in(reg) c.add(16 * ldc + 16),
            sc = in(reg) sc,
            options(nostack)
        );
    }
}

/// The top half of [`product_32x32_with`]: `A[16 × kp] · (p0, p1)` into tiles 0–1 — the
/// last row block of a product whose rows end in its first half (two accumulators, three
/// loads a step); [`store_16x32`] stores it.
///
/// # Safety
/// As [`block_32x32`], with one tiled group of 16 rows in `a`; `between` touches no tile.
#[inline(always)]
pub unsafe fn product_16x32_with(
    a: *const u16,
    kp: usize,
    p0: *const u16,
    p1: *const u16,
    mut between: impl FnMut(usize),
) {
    // SAFETY: per the function's contract: every tile load stays in its operand.
    unsafe {
        asm!("tilezero tmm0", "tilezero tmm1", options(nostack, nomem));
        let mut kk = 0;
        while kk < kp {
            asm!(
                "tileloadd tmm4, [{a0} + {s}*1]",
                "tileloadd tmm6, [{b0} + {s}*1]",
                "tileloadd tmm7, [{b1} + {s}*1]",
                "tdpbf16ps tmm0, tmm4, tmm6",
                "tdpbf16ps tmm1, tmm4, tmm7",
                a0 = in(reg) a.add(kk * 16),
                b0 = in(reg) p0.add(kk * 16),
                b1 = in(reg) p1.add(kk * 16),
                s = in(reg) 64usize,
                options(nostack, readonly)
            );
            between(kk / 32);
            kk += 32;
        }
    }
}

/// Stores tiles 0–1 ([`product_16x32_with`]'s 16×32 result) to `c` (16 rows `ldc` apart).
///
/// # Safety
/// Tiles configured and holding a product; `c` room for 16 rows of 32 f32 `ldc` apart.
pub unsafe fn store_16x32(c: *mut f32, ldc: usize) {
    // SAFETY: per the function's contract.
    unsafe {
        asm!(
            "tilestored [{c0} + {sc}*1], tmm0",
            "tilestored [{c1} + {sc}*1], tmm1",
            c0 = in(reg) c,
            c1 = in(reg) c.add(16),
            sc = in(reg) ldc * 4,
            options(nostack)
        );
    }
}

/// Attention scores of one 32-row query block against every key, for 64-wide heads:
/// `c[32 × 16·panels] = Q[32 × 64] · Kᵀ`. Q's four tiles (two row halves × two k chunks)
/// stay in tmm4–7; per 16-key panel, two loads (its two k chunks), four products, two
/// stores.
///
/// # Safety
/// Tiles configured ([`configure`]); `q` two tiled groups of 16 rows of 64 bf16, `kt`
/// `panels` VNNI panels of 32 pair rows × 16 keys, `c` 32 rows of `ldc ≥ 16·panels` f32.
pub unsafe fn scores_q64(q: *const u16, kt: *const u16, panels: usize, c: *mut f32, ldc: usize) {
    // SAFETY: per the function's contract: every tile load and store stays in its operand.
    unsafe {
        asm!(
            "tileloadd tmm4, [{q0} + {s}*1]",
            "tileloadd tmm5, [{q1} + {s}*1]",
            "tileloadd tmm6, [{q2} + {s}*1]",
            "tileloadd tmm7, [{q3} + {s}*1]",
            q0 = in(reg) q,
            q1 = in(reg) q.add(512),
            q2 = in(reg) q.add(16 * 64),
            q3 = in(reg) q.add(16 * 64 + 512),
            s = in(reg) 64usize,
            options(nostack, readonly)
        );
        for jp in 0..panels {
            let b = kt.add(jp * 64 * 16);
            asm!(
                "tilezero tmm0",
                "tilezero tmm1",
                "tileloadd tmm2, [{b0} + {s}*1]",
                "tileloadd tmm3, [{b1} + {s}*1]",
                "tdpbf16ps tmm0, tmm4, tmm2",
                "tdpbf16ps tmm1, tmm6, tmm2",
                "tdpbf16ps tmm0, tmm5, tmm3",
                "tdpbf16ps tmm1, tmm7, tmm3",
                "tilestored [{c0} + {sc}*1], tmm0",
                "tilestored [{c1} + {sc}*1], tmm1",
                b0 = in(reg) b,
                b1 = in(reg) b.add(512),
                s = in(reg) 64usize,
                c0 = in(reg) c.add(jp * 16),
                c1 = in(reg) c.add(16 * ldc + jp * 16),
                sc = in(reg) ldc * 4,
                options(nostack)
            );
        }
    }
}
