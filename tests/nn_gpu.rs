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
