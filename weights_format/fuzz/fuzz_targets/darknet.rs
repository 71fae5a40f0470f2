//! Arbitrary bytes into the darknet reader: see `anchordist_weights::fuzz::darknet` for what is checked.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| anchordist_weights::fuzz::darknet(data));
