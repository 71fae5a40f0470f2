//! Arbitrary bytes into the safetensors reader: see `weights_format::fuzz::safetensors` for what is checked.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| weights_format::fuzz::safetensors(data));
