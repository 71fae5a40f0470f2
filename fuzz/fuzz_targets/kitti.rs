//! The KITTI label and calib parsers on arbitrary text: `Ok` or `Err`, never a panic; what
//! parses writes to text that parses again (a calib to the same calibration, mount included).

#![no_main]

use std::path::Path;

use anchordist::data::kitti::{format_label_line, parse_labels, Calib};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let path = Path::new("fuzz.txt");
    if let Ok(objects) = parse_labels(&text, path) {
        let written: String = objects
            .iter()
            .map(|o| format_label_line(o) + "\n")
            .collect();
        let back = parse_labels(&written, path).expect("written labels parse");
        assert_eq!(back.len(), objects.len());
    }
    if let Ok(calib) = Calib::parse(&text, path) {
        let back = Calib::parse(&calib.to_text(), path).expect("a written calib parses");
        assert_eq!(
            back, calib,
            "a written calib reads back the same, its mount included"
        );
    }
});
