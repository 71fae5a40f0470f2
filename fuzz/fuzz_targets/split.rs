//! `read_split` on an arbitrary split file: `Ok` or `Err`, never a panic; every id read is a
//! frame id that a second read of the ids gives back; a file read where repeats are refused
//! reads the same where they are allowed, and has no repeated id.

#![no_main]

use anchordist::data::dataset::{read_split, Repeats};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("fuzz-split-{}.txt", std::process::id()));
    std::fs::write(&path, data).unwrap();
    let ids = read_split(&path, Repeats::Allowed);
    if let Ok(ids) = &ids {
        let distinct = read_split(&path, Repeats::Refused);
        let unique: std::collections::HashSet<&String> = ids.iter().collect();
        assert_eq!(distinct.is_ok(), unique.len() == ids.len());
        if let Ok(distinct) = distinct {
            assert_eq!(&distinct, ids);
        }
        std::fs::write(&path, ids.join("\n")).unwrap();
        assert_eq!(
            &read_split(&path, Repeats::Allowed).expect("ids read back"),
            ids
        );
    }
    std::fs::remove_file(&path).unwrap();
});
