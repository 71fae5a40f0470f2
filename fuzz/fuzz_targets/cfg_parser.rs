//! The `.cfg` parser on arbitrary bytes: `Ok` or `Err`, never a panic; and whatever reads as
//! a configuration writes to text that reads back to the same configuration and the same
//! text.

#![no_main]

use anchordist::config::ModelConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(config) = ModelConfig::from_cfg_bytes(data) {
        let text = config.to_cfg();
        let back = ModelConfig::from_cfg(&text).expect("a configuration's own text reads back");
        assert_eq!(
            back, config,
            "the text reads back to the same configuration"
        );
        assert_eq!(back.to_cfg(), text, "writing is a fixed point");
    }
});
