//! Arbitrary bytes into the safetensors reader: see `anchordist_weights::fuzz::safetensors` for what is checked.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| anchordist_weights::fuzz::safetensors(data));
