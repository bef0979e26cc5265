//! Any bytes as an encoder checkpoint (the small test config): an error or weights that encode.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tinynav::encoder::cpu::CpuEncoder;
use tinynav::encoder::weights::EncoderWeights;
use tinynav::encoder::{EncoderConfig, InputSize};

fuzz_target!(|data: &[u8]| {
    let cfg = EncoderConfig {
        dim: 32,
        depth: 2,
        heads: 2,
        mlp_hidden: 64,
        pos_grid: 4,
        taps: vec![0, 1],
        ..EncoderConfig::vits()
    };
    if let Ok(w) = EncoderWeights::from_bytes(data, &cfg) {
        let enc = CpuEncoder::new(std::sync::Arc::new(w)).expect("loaded weights validate");
        let size = InputSize {
            height: 28,
            width: 42,
        };
        let _ = enc.encode_pixels(&vec![0.25; 3 * 28 * 42], size);
    }
});
