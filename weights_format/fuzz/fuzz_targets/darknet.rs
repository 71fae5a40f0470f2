//! Arbitrary bytes into the darknet reader: see `weights_format::fuzz::darknet` for what is checked.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| weights_format::fuzz::darknet(data));
