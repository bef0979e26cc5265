use std::time::Instant;
fn g(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: isize,
    lhs: *const f32,
    rhs: *const f32,
    rhs_rs: isize,
    par: gemm::Parallelism,
) {
    unsafe {
        gemm::gemm(
            m, n, k, dst, 1, dst_rs, false, lhs, 1, k as isize, rhs, 1, rhs_rs, 0.0, 1.0, false,
            false, false, par,
        );
    }
}
struct P(*mut f32);
unsafe impl Send for P {}
unsafe impl Sync for P {}
struct C(*const f32);
unsafe impl Send for C {}
unsafe impl Sync for C {}
fn main() {
    for (m, n, k) in [
        (145usize, 1152usize, 384usize),
        (145, 384, 384),
        (145, 1536, 384),
        (145, 384, 1536),
    ] {
        let x = vec![0.5f32; m * k];
        let w = vec![0.25f32; n * k];
        let mut o = vec![0.0f32; m * n];
        let reps = 100;
        let run = |mode: u32, o: &mut Vec<f32>| {
            match mode {
                0 => g(
                    m,
                    n,
                    k,
                    o.as_mut_ptr(),
                    n as isize,
                    x.as_ptr(),
                    w.as_ptr(),
                    n as isize,
                    gemm::Parallelism::Rayon(2),
                ),
                1 => {
                    // split columns
                    let h = (n / 2 + 15) / 16 * 16;
                    let (op, xp, wp) = (P(o.as_mut_ptr()), C(x.as_ptr()), C(w.as_ptr()));
                    rayon::join(
                        || {
                            let (op, xp, wp) = (&op, &xp, &wp);
                            g(
                                m,
                                h,
                                k,
                                op.0,
                                n as isize,
                                xp.0,
                                wp.0,
                                n as isize,
                                gemm::Parallelism::None,
                            )
                        },
                        || {
                            let (op, xp, wp) = (&op, &xp, &wp);
                            unsafe {
                                g(
                                    m,
                                    n - h,
                                    k,
                                    op.0.add(h),
                                    n as isize,
                                    xp.0,
                                    wp.0.add(h),
                                    n as isize,
                                    gemm::Parallelism::None,
                                )
                            }
                        },
                    );
                }
                _ => {
                    // split rows
                    let h = m / 2;
                    let (op, xp, wp) = (P(o.as_mut_ptr()), C(x.as_ptr()), C(w.as_ptr()));
                    rayon::join(
                        || {
                            let (op, xp, wp) = (&op, &xp, &wp);
                            g(
                                h,
                                n,
                                k,
                                op.0,
                                n as isize,
                                xp.0,
                                wp.0,
                                n as isize,
                                gemm::Parallelism::None,
                            )
                        },
                        || {
                            let (op, xp, wp) = (&op, &xp, &wp);
                            unsafe {
                                g(
                                    m - h,
                                    n,
                                    k,
                                    op.0.add(h * n),
                                    n as isize,
                                    xp.0.add(h * k),
                                    wp.0,
                                    n as isize,
                                    gemm::Parallelism::None,
                                )
                            }
                        },
                    );
                }
            }
        };
        let mut res = vec![];
        for mode in 0..3 {
            run(mode, &mut o);
            let t = Instant::now();
            for _ in 0..reps {
                run(mode, &mut o);
            }
            res.push(2.0 * (m * n * k) as f64 / (t.elapsed().as_secs_f64() / reps as f64) / 1e9);
        }
        println!(
            "{m}x{n}x{k}: gemm-rayon {:.0}, split-cols {:.0}, split-rows {:.0} GFLOP/s",
            res[0], res[1], res[2]
        );
    }
}
