//! The matmul kernel vs its reference on random inputs: odd shapes, strides, batches, every
//! epilogue, the scalar and vec4 paths and the f16-weight variant; outputs poisoned first.

mod common;

use common::*;
use tinynav::nn::matmul::{Epilogue, MatmulGpu, MatmulParams, matmul_reference};

#[test]
fn matmul_matches_reference() {
    let _g = gpu_lock();
    let ctx = ctx();
    let mut rng = Rng::fresh("matmul_gpu");
    let cases = [
        (1u32, 1u32, 1u32, 1u32, 0u32),
        (7, 5, 3, 1, 1),
        (9, 33, 17, 3, 2),
        (145, 64, 64, 2, 0), // vec4 path
        (16, 260, 384, 1, 1),
        (13, 12, 8, 2, 2),
    ];
    for (m, n, k, batches, epi) in cases {
        for f16 in [false, true] {
            if f16 && !ctx.has_f16() {
                continue;
            }
            let pad = if k % 4 == 0 { 4 } else { 3 }; // strided rows (vec4 stays legal when aligned)
            let mut p = MatmulParams::dense(m, n, k);
            p.lda = k + pad;
            p.ldb = n + pad;
            p.ldc = n + 1;
            p.batch_a = m * (k + pad);
            p.batch_b = k * (n + pad);
            p.batch_c = m * (n + 1);
            p.alpha = 0.75;
            p.epilogue = epi;
            p.has_bias = (epi != 0) as u32;
            let kern = MatmulGpu::new(&ctx, p, batches, f16).unwrap();
            let [la, lb, lc] = kern.lens();
            let a: Vec<f32> = (0..la).map(|_| rng.range(-1.0, 1.0)).collect();
            let mut b: Vec<f32> = (0..lb).map(|_| rng.range(-1.0, 1.0)).collect();
            if f16 {
                b.iter_mut()
                    .for_each(|v| *v = half::f16::from_f32(*v).to_f32());
            }
            let bias: Vec<f32> = (0..n).map(|_| rng.range(-0.5, 0.5)).collect();
            let gamma: Vec<f32> = (0..n).map(|_| rng.range(0.0, 2.0)).collect();
            let c0: Vec<f32> = (0..lc)
                .map(|i| {
                    if epi == Epilogue::ScaledResidual as u32 {
                        (i % 7) as f32
                    } else {
                        f32::from_bits(0xDEAD_BEEF)
                    }
                })
                .collect();
            let got = kern.run(&ctx, &a, &b, &bias, &gamma, &c0).unwrap();
            let mut want = c0.clone();
            matmul_reference(&p, batches, &a, &b, &bias, &gamma, &mut want);
            for z in 0..batches as usize {
                for i in 0..m as usize {
                    for j in 0..n as usize {
                        let ci = z * p.batch_c as usize + i * p.ldc as usize + j;
                        let (g, w) = (got[ci], want[ci]);
                        assert!(
                            (g - w).abs() <= 1e-4 * (1.0 + w.abs()),
                            "{m}x{n}x{k} b{batches} e{epi} f16={f16} at {z},{i},{j}: {g} vs {w}"
                        );
                    }
                }
            }
            // Padding columns between rows must be untouched.
            if (n as usize) < got.len() && epi != Epilogue::ScaledResidual as u32 {
                assert_eq!(got[n as usize].to_bits(), 0xDEAD_BEEF, "wrote outside C");
            }
        }
    }
}

/// Kernels bind by the WGSL's names (naga reflection): a wrong name, a uniform bound as storage,
/// a buffer smaller than the WGSL type, a binding given twice or one left out is a typed error
/// naming the kernel and the binding, and a correctly bound dispatch builds.
#[test]
fn kernel_bindings_are_checked_by_name() {
    use tinynav::geometry::edt::SHADER;
    use tinynav::geometry::grid::GridParams;
    use tinynav::gpu::{BindingKind, FOREVER, PoolBuilder};
    use tinynav::nn::softmax::SoftmaxParams;
    let _g = gpu_lock();
    let ctx = ctx();
    let mut pb = PoolBuilder::new();
    let big = pb.activation("t.big", 4096, 0, FOREVER);
    let other = pb.activation("t.other", 4096, 0, FOREVER);
    let u = pb.uniform::<GridParams>("grid");
    let small = pb.uniform::<SoftmaxParams>("16 bytes");
    let pool = pb.build(&ctx).unwrap();
    let k = ctx.kernel(&SHADER, "edt_columns").unwrap();
    let names: Vec<(&str, BindingKind)> = k
        .bindings
        .iter()
        .map(|b| (b.name.as_str(), b.kind))
        .collect();
    assert_eq!(
        names,
        [
            ("grid", BindingKind::Uniform),
            ("state", BindingKind::StorageReadWrite),
            ("g", BindingKind::StorageReadWrite),
        ],
        "edt_columns uses grid, state and g only"
    );
    let ok = || {
        k.dispatch(&ctx)
            .uniform("grid", pool.uniform_binding(u))
            .storage("state", pool.binding(big))
    };
    ok().storage("g", pool.binding(other))
        .build([1, 1, 1])
        .unwrap();
    let err = |r: tinynav::Result<tinynav::gpu::Dispatch>| r.expect_err("refused").to_string();
    let e = err(ok().storage("sq", pool.binding(other)).build([1, 1, 1]));
    assert!(e.contains("edt::edt_columns") && e.contains("`sq`"), "{e}");
    let e = err(ok().uniform("g", pool.uniform_binding(u)).build([1, 1, 1]));
    assert!(e.contains("`g`") && e.contains("uniform"), "{e}");
    let e = err(ok().storage("state", pool.binding(other)).build([1, 1, 1]));
    assert!(e.contains("twice"), "{e}");
    let e = err(ok().build([1, 1, 1]));
    assert!(e.contains("\"g\"") && e.contains("not bound"), "{e}");
    // GridParams is 32 bytes in the WGSL: a 16-byte uniform does not hold it.
    let e = err(k
        .dispatch(&ctx)
        .uniform("grid", pool.uniform_binding(small))
        .storage("state", pool.binding(big))
        .storage("g", pool.binding(other))
        .build([1, 1, 1]));
    assert!(e.contains("32 bytes") && e.contains("16"), "{e}");
    let e = err(k
        .dispatch(&ctx)
        .storage("grid", pool.binding(big))
        .build([1, 1, 1]));
    assert!(e.contains("`grid`"), "{e}");
}
