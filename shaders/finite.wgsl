// Finiteness on the bit pattern (prepended to shaders that need it): WGSL lets compilers assume
// no NaN/Inf, so `x != x` and friends may be folded away.

const F32_INF_BITS: u32 = 0x7f800000u;
const F32_NAN_BITS: u32 = 0x7fc00000u;

fn is_finite_bits(b: u32) -> bool {
    return (b & 0x7f800000u) != 0x7f800000u;
}

// Both components finite.
fn is_finite2(v: vec2<f32>) -> bool {
    let b = bitcast<vec2<u32>>(v);
    return is_finite_bits(b.x) && is_finite_bits(b.y);
}
