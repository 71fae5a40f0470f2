//! `read_split` on an arbitrary split file: `Ok` or `Err`, never a panic; every id read is a
//! frame id that a second read of the ids gives back.

#![no_main]

use anchordist::data::dataset::read_split;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("fuzz-split-{}.txt", std::process::id()));
    std::fs::write(&path, data).unwrap();
    let ids = read_split(&path);
    if let Ok(ids) = &ids {
        std::fs::write(&path, ids.join("\n")).unwrap();
        assert_eq!(&read_split(&path).expect("ids read back"), ids);
    }
    std::fs::remove_file(&path).unwrap();
});
