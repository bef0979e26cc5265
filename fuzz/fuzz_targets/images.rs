//! Any bytes as an RGB image and as a 16-bit depth PNG.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = tinynav::frames::decode_rgb(data);
    let _ = tinynav::frames::decode_depth(data, 0.001);
});
