//! `import darknet`: an arbitrary `.cfg` and `.weights` pair through
//! `ModelConfig::from_cfg_bytes` and `Model::from_darknet` must give `Ok` or `Err`, never a
//! panic, abort or an allocation for what the pair declares before it is checked (run with
//! `-malloc_limit_mb=2048`).
//!
//! The input is a flag byte, the configuration's length (two bytes, little-endian), the
//! configuration and the weights. With flag bit 0 the harness pads or cuts the weights to the
//! length the configuration declares (when that is small), repeating the given bytes, so that
//! the fuzzer reaches the weight loading past the size check.

#![no_main]

use anchordist::config::ModelConfig;
use anchordist::model::Model;
use libfuzzer_sys::fuzz_target;

/// The most floats the harness pads the weights to.
const MAX_PADDED_FLOATS: u64 = 1 << 20;

fuzz_target!(|data: &[u8]| {
    let [flags, lo, hi, rest @ ..] = data else {
        return;
    };
    let cfg_len = usize::from(u16::from_le_bytes([*lo, *hi])).min(rest.len());
    let (cfg, weights) = rest.split_at(cfg_len);
    let Ok(config) = ModelConfig::from_cfg_bytes(cfg) else {
        return;
    };
    let mut weights = weights.to_vec();
    if flags & 1 != 0 {
        let floats = config
            .network
            .declared_tensors()
            .map(|d| d.iter().fold(0u64, |n, t| n.saturating_add(t.len())))
            .unwrap_or(u64::MAX);
        if floats <= MAX_PADDED_FLOATS && !weights.is_empty() {
            let header = if weights.len() >= 4 && weights[..4] == [0, 0, 0, 0] {
                16
            } else {
                20
            };
            let len = header + 4 * floats as usize;
            weights = weights.iter().copied().cycle().take(len).collect();
        }
    }
    let path = std::env::temp_dir().join(format!("fuzz-darknet-{}.weights", std::process::id()));
    std::fs::write(&path, &weights).unwrap();
    let _ = Model::from_darknet(config, &path);
    std::fs::remove_file(&path).unwrap();
});
