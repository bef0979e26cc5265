//! Any bytes as a heads JSON (first part, up to a 0 byte) + safetensors (the rest).
#![no_main]

use libfuzzer_sys::fuzz_target;
use tinynav::heads::HeadsWeights;

fuzz_target!(|data: &[u8]| {
    let split = data.iter().position(|&b| b == 0).unwrap_or(data.len());
    let Ok(json) = std::str::from_utf8(&data[..split]) else {
        return;
    };
    let bytes = data.get(split + 1..).unwrap_or(&[]);
    if let Ok(h) = HeadsWeights::from_json_and_bytes(json, bytes, "fuzz.json") {
        let c = &h.config;
        let _ = h.egress(
            &vec![0.1; 6 * c.token_dim],
            &vec![0.0; c.goal_features],
            &vec![0.0; 6 * c.patch_features],
            2,
            3,
        );
    }
});
