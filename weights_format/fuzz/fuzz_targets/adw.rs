//! Arbitrary bytes into the adw reader: see `weights_format::fuzz::adw` for what is checked.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| weights_format::fuzz::adw(data));
