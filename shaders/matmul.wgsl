// Tiled matmul with fused epilogues: C = A·B (·alpha) (+ bias) then none | gelu | C + gamma*(.)
// BTYPE is f32, or f16 for the f16-weight variant (weights in f16, accumulation in f32).
// A: M×K (row stride lda), B: K×N (row stride ldb), C: M×N (row stride ldc); batched over
// workgroup z with per-batch element offsets. CPU twin: nn::matmul::matmul_reference (semantics)
// and linear_cpu (the CPU backend's GEMM).
//
// Tile: a workgroup of 64 invocations covers 8 rows × 256 columns; each invocation owns 4
// adjacent columns × 8 rows in registers. The rows are the same for the whole workgroup, so A
// loads are uniform (broadcast); neighbouring invocations read neighbouring B columns (coalesced).
// With `vec_ok` (K, lda, ldb, N and all offsets multiples of 4) A and B are read as vec4 and the K
// loop steps by 4. Indices are clamped instead of branched on; out-of-range results are not stored.
// TM = 8 is written out by hand (explicit registers: llvmpipe spills indexed private arrays).

@group(0) @binding(0) var<uniform> p: MatmulParams;
@group(0) @binding(1) var<storage, read_write> A: array<f32>;
@group(0) @binding(2) var<storage, read_write> B: array<BTYPE>;
@group(0) @binding(3) var<storage, read_write> C: array<f32>;
@group(0) @binding(4) var<storage, read_write> bias: array<f32>;
@group(0) @binding(5) var<storage, read_write> gamma: array<f32>;
@group(0) @binding(6) var<storage, read_write> A4: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> B4: array<vec4<BTYPE>>;

var<private> c_base: u32;


fn finish(i: u32, j: u32, v: f32, ci: u32) -> f32 {
    var x = v * p.alpha;
    if (p.has_bias == 1u) {
        x += bias[j];
    }
    if (p.has_bias == 2u) {
        x += bias[i]; // per-row bias (convolutions as W · im2col)
    }
    if (p.epilogue == 1u) {
        return gelu(x);
    }
    if (p.epilogue == 2u) {
        return C[ci] + gamma[j] * x;
    }
    return x;
}

fn store_row(i: u32, col: u32, acc: vec4<f32>) {
    if (i >= p.m) {
        return;
    }
    let base = c_base + i * p.ldc;
    for (var q = 0u; q < 4u; q++) {
        let j = col + q;
        if (j < p.n) {
            let ci = base + j;
            C[ci] = finish(i, j, acc[q], ci);
        }
    }
}

@compute @workgroup_size(64, 1, 1)
fn matmul(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col = (wg.x * 64u + lid.x) * 4u;
    if (col >= p.n) {
        return;
    }
    let z = wg.z;
    let row0 = wg.y * 8u;
    let a0 = p.off_a + z * p.batch_a;
    let bb = p.off_b + z * p.batch_b;
    c_base = p.off_c + z * p.batch_c;
    let c1 = min(col + 1u, p.n - 1u);
    let c2 = min(col + 2u, p.n - 1u);
    let c3 = min(col + 3u, p.n - 1u);
    let ra0 = a0 + min(row0 + 0u, p.m - 1u) * p.lda;
    let ra1 = a0 + min(row0 + 1u, p.m - 1u) * p.lda;
    let ra2 = a0 + min(row0 + 2u, p.m - 1u) * p.lda;
    let ra3 = a0 + min(row0 + 3u, p.m - 1u) * p.lda;
    let ra4 = a0 + min(row0 + 4u, p.m - 1u) * p.lda;
    let ra5 = a0 + min(row0 + 5u, p.m - 1u) * p.lda;
    let ra6 = a0 + min(row0 + 6u, p.m - 1u) * p.lda;
    let ra7 = a0 + min(row0 + 7u, p.m - 1u) * p.lda;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    var acc4 = vec4<f32>(0.0);
    var acc5 = vec4<f32>(0.0);
    var acc6 = vec4<f32>(0.0);
    var acc7 = vec4<f32>(0.0);
    let vec_ok = (p.lda % 4u) == 0u && (p.ldb % 4u) == 0u && (p.k % 4u) == 0u && (p.n % 4u) == 0u
        && (a0 % 4u) == 0u && (bb % 4u) == 0u;
    if (vec_ok) {
        for (var k = 0u; k < p.k; k += 4u) {
            let bk = (bb + k * p.ldb + col) / 4u;
            let s = p.ldb / 4u;
            let b0v = vec4<f32>(B4[bk]);
            let b1v = vec4<f32>(B4[bk + s]);
            let b2v = vec4<f32>(B4[bk + 2u * s]);
            let b3v = vec4<f32>(B4[bk + 3u * s]);
            let av0 = A4[(ra0 + k) / 4u];
            acc0 += av0.x * b0v + av0.y * b1v + av0.z * b2v + av0.w * b3v;
            let av1 = A4[(ra1 + k) / 4u];
            acc1 += av1.x * b0v + av1.y * b1v + av1.z * b2v + av1.w * b3v;
            let av2 = A4[(ra2 + k) / 4u];
            acc2 += av2.x * b0v + av2.y * b1v + av2.z * b2v + av2.w * b3v;
            let av3 = A4[(ra3 + k) / 4u];
            acc3 += av3.x * b0v + av3.y * b1v + av3.z * b2v + av3.w * b3v;
            let av4 = A4[(ra4 + k) / 4u];
            acc4 += av4.x * b0v + av4.y * b1v + av4.z * b2v + av4.w * b3v;
            let av5 = A4[(ra5 + k) / 4u];
            acc5 += av5.x * b0v + av5.y * b1v + av5.z * b2v + av5.w * b3v;
            let av6 = A4[(ra6 + k) / 4u];
            acc6 += av6.x * b0v + av6.y * b1v + av6.z * b2v + av6.w * b3v;
            let av7 = A4[(ra7 + k) / 4u];
            acc7 += av7.x * b0v + av7.y * b1v + av7.z * b2v + av7.w * b3v;
        }
    } else {
        for (var k = 0u; k < p.k; k++) {
            let bk = bb + k * p.ldb;
            let bv = vec4<f32>(f32(B[bk + col]), f32(B[bk + c1]), f32(B[bk + c2]), f32(B[bk + c3]));
            acc0 += A[ra0 + k] * bv;
            acc1 += A[ra1 + k] * bv;
            acc2 += A[ra2 + k] * bv;
            acc3 += A[ra3 + k] * bv;
            acc4 += A[ra4 + k] * bv;
            acc5 += A[ra5 + k] * bv;
            acc6 += A[ra6 + k] * bv;
            acc7 += A[ra7 + k] * bv;
        }
    }
    store_row(row0 + 0u, col, acc0);
    store_row(row0 + 1u, col, acc1);
    store_row(row0 + 2u, col, acc2);
    store_row(row0 + 3u, col, acc3);
    store_row(row0 + 4u, col, acc4);
    store_row(row0 + 5u, col, acc5);
    store_row(row0 + 6u, col, acc6);
    store_row(row0 + 7u, col, acc7);
}
