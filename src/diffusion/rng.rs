//! Counter-based Gaussian noise: Philox4x32-10 (Salmon et al. 2011) keyed by the seed, with the
//! counter `(element, step, stream, 0)`, then Box–Muller on two of its outputs. Every noise value
//! is a pure function of `(seed, stream, step, element)`, so the CPU and the GPU (`ddpm.wgsl` has
//! the same code) draw the same stream without sharing state; the integer part is bit-identical,
//! the float part agrees to a few ulp (`log`, `cos`).

const M0: u32 = 0xD251_1F53;
const M1: u32 = 0xCD9E_8D57;
const W0: u32 = 0x9E37_79B9;
const W1: u32 = 0xBB67_AE85;

fn mulhilo(a: u32, b: u32) -> (u32, u32) {
    let p = a as u64 * b as u64;
    ((p >> 32) as u32, p as u32)
}

/// Philox4x32 with 10 rounds.
pub fn philox4x32(counter: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let (mut c, mut k) = (counter, key);
    for _ in 0..10 {
        let (hi0, lo0) = mulhilo(M0, c[0]);
        let (hi1, lo1) = mulhilo(M1, c[2]);
        c = [hi1 ^ c[1] ^ k[0], lo1, hi0 ^ c[3] ^ k[1], lo0];
        k = [k[0].wrapping_add(W0), k[1].wrapping_add(W1)];
    }
    c
}

/// A standard normal sample for `(seed, stream, step, element)`.
pub fn normal(seed: u64, stream: u32, step: u32, element: u32) -> f32 {
    let r = philox4x32(
        [element, step, stream, 0],
        [seed as u32, (seed >> 32) as u32],
    );
    // u1 ∈ (0, 1] (log is finite), u2 ∈ [0, 1).
    let u1 = ((r[0] >> 8) + 1) as f32 * (1.0 / 16_777_216.0);
    let u2 = (r[1] >> 8) as f32 * (1.0 / 16_777_216.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn philox_known_answer() {
        // Random123's published known-answer vectors for philox4x32-10.
        assert_eq!(
            philox4x32([0, 0, 0, 0], [0, 0]),
            [0x6627_e8d5, 0xe169_c58d, 0xbc57_ac4c, 0x9b00_dbd8]
        );
        assert_eq!(
            philox4x32([0xffff_ffff; 4], [0xffff_ffff; 2]),
            [0x408f_276d, 0x41c8_3b0e, 0xa20b_c7c6, 0x6d54_51fd]
        );
        assert_eq!(
            philox4x32(
                [0x243f_6a88, 0x85a3_08d3, 0x1319_8a2e, 0x0370_7344],
                [0xa409_3822, 0x299f_31d0]
            ),
            [0xd16c_fe09, 0x94fd_cceb, 0x5001_e420, 0x2412_6ea1]
        );
    }

    #[test]
    fn normal_statistics() {
        let n = 200_000u32;
        let v: Vec<f32> = (0..n).map(|e| normal(42, 3, 7, e)).collect();
        let mean = v.iter().sum::<f32>() / n as f32;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n as f32;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.02,
            "mean {mean} var {var}"
        );
        assert!(v.iter().all(|x| x.is_finite()));
        assert_ne!(normal(42, 3, 7, 0), normal(42, 4, 7, 0), "streams differ");
        assert_ne!(normal(42, 3, 7, 0), normal(43, 3, 7, 0), "seeds differ");
    }
}
