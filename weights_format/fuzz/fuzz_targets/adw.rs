//! Arbitrary bytes into the adw reader: see `anchordist_weights::fuzz::adw` for what is checked.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| anchordist_weights::fuzz::adw(data));
