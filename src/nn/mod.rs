//! Tensor ops shared by the learned stages (encoder now, heads later): each op a module with its
//! CPU reference and its WGSL kernel (`shaders/<op>.wgsl`).

/// Calls `$f($args)` — an `#[inline(always)]` body written to vectorise — compiled for
/// AVX-512F or AVX2+FMA where the CPU has them (runtime detection), else for the baseline
/// target. Rust never contracts `a·b + c` into an FMA, so every copy gives the same values.
macro_rules! dispatch_wide {
    ($f:ident($($a:ident: $t:ty),* $(,)?)) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f")]
            fn avx512($($a: $t),*) {
                $f($($a),*)
            }
            #[target_feature(enable = "avx2,fma")]
            fn avx2($($a: $t),*) {
                $f($($a),*)
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the feature was detected at run time.
                return unsafe { avx512($($a),*) };
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: the features were detected at run time.
                return unsafe { avx2($($a),*) };
            }
        }
        $f($($a),*)
    }};
}

pub mod aligned;
pub mod bf16;
pub mod conv2d;
pub mod layernorm;
pub mod matmul;
pub mod softmax;
pub mod team;

/// Runs `f` on a thread of rayon's pool (right here if this thread is one). The CPU stages are
/// chains of short parallel regions: entered from outside the pool, each region hands its work
/// to the workers and puts the caller to sleep until they finish (wake-ups both ways, ~10 % of a
/// bf16 encoder frame measured); on a worker, the caller takes part in each region itself.
pub fn in_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        f()
    } else {
        rayon::join(f, || ()).0
    }
}

/// Exact GELU, `x·Φ(x) = x/2·(1 + erf(x/√2))` (what DINOv2 uses), with libm's `erff`.
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + libm::erff(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// `e^x` in plain arithmetic that the compiler vectorises (libm's `expf` is a scalar call):
/// Cody–Waite reduction `x = n·ln2 + r`, |r| ≤ ln2/2, degree-6 Taylor polynomial (relative error
/// < 4e-7), scaled by `2^n` through the exponent bits. Inputs are clamped to [−87, 88].
#[inline(always)]
pub fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const MAGIC: f32 = 12_582_912.0; // 1.5·2²³: adding it rounds to an integer
    let x = x.clamp(-87.0, 88.0);
    let big = x * LOG2E + MAGIC;
    let n = big - MAGIC;
    // The integer n sits in the low mantissa bits of `big`: integer ops only (they vectorise; a
    // float→int cast does not, as Rust's casts saturate).
    let k = big.to_bits().wrapping_sub(MAGIC.to_bits()) as i32;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits((k.wrapping_add(127) as u32) << 23)
}

/// GELU with the Abramowitz–Stegun 7.1.26 erf (|error| < 1.5e-7, the same formula as the
/// WGSL kernels) and [`fast_exp`]: vectorisable, ≈10× faster than [`gelu`] on the CPU backend.
#[inline(always)]
pub fn gelu_fast(x: f32) -> f32 {
    let z = x * std::f32::consts::FRAC_1_SQRT_2;
    let a = z.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = ((((1.061_405_4 * t - 1.453_152) * t + 1.421_413_8) * t - 0.284_496_74) * t
        + 0.254_829_6)
        * t;
    let e = 1.0 - poly * fast_exp(-a * a);
    let erf = if z < 0.0 { -e } else { e };
    0.5 * x * (1.0 + erf)
}

/// [`gelu_fast`] over a slice: in AVX-512 registers (bit-exact, `bf16::gelu_slice_avx512`) or
/// compiled for AVX2+FMA when the CPU has them (runtime detection; the portable baseline target
/// has no 8-wide vectors, and this loop is what the MLP spends its non-GEMM time on).
pub fn gelu_slice(v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the feature was detected at run time.
        unsafe { bf16::gelu_slice_avx512(v) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the features were detected at run time.
        unsafe { gelu_avx2(v) };
        return;
    }
    v.iter_mut().for_each(|x| *x = gelu_fast(*x));
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gelu_avx2(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = gelu_fast(*x));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_and_gelu_are_accurate() {
        let mut x = -30.0f32;
        while x < 30.0 {
            let e = fast_exp(x);
            assert!(
                (e - x.exp()).abs() <= 5e-7 * x.exp(),
                "exp({x}) = {e}, want {}",
                x.exp()
            );
            let g = gelu_fast(x);
            assert!(
                (g - gelu(x)).abs() <= 2e-7 * (1.0 + x.abs()),
                "gelu({x}) = {g}, want {}",
                gelu(x)
            );
            x += 0.0137;
        }
        let mut v: Vec<f32> = (0..1000).map(|i| i as f32 * 0.01 - 5.0).collect();
        let want: Vec<f32> = v.iter().map(|&x| gelu_fast(x)).collect();
        gelu_slice(&mut v);
        for (a, b) in v.iter().zip(&want) {
            assert!((a - b).abs() <= 1e-6 * (1.0 + b.abs()));
        }
        // The AVX-512 path (odd length: a masked tail) is the scalar formula bit for bit.
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            let mut v: Vec<f32> = (0..1003).map(|i| i as f32 * 0.0173 - 8.7).collect();
            let want: Vec<f32> = v.iter().map(|&x| gelu_fast(x)).collect();
            // SAFETY: detected above.
            unsafe { bf16::gelu_slice_avx512(&mut v) };
            assert_eq!(v, want);
        } else {
            eprintln!("no AVX-512F: the AVX-512 GELU is not tested on this CPU");
        }
    }
}
