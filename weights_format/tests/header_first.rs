//! A file's header is checked from its first bytes and its size alone, with the errors that
//! reading the whole file gives, so that a reader can refuse a file before reading its body.

use anchordist_weights::{
    AdwError, AdwFile, AdwHeader, AdwReader, Anchor, DType, Tensor, WeightFile,
};

fn example() -> Vec<u8> {
    let mut file = WeightFile::new("[net]\nwidth=32\n");
    file.anchors.push(Anchor {
        distance: 10.0,
        prior_width: 0.5,
        prior_height: 0.25,
    });
    file.tensors
        .push(Tensor::from_f32("a", vec![2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap());
    file.tensors
        .push(Tensor::from_f32_as("b", vec![5], &[0.5; 5], DType::F16).unwrap());
    file.to_bytes().unwrap()
}

fn header_len(bytes: &[u8]) -> usize {
    u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize
}

#[test]
fn the_header_alone_gives_the_table() {
    let bytes = example();
    let h = header_len(&bytes);
    let header = AdwHeader::parse(&bytes[..h], bytes.len() as u64).unwrap();
    let reader = AdwReader::parse(&bytes).unwrap();
    assert_eq!(header.config_text(), reader.config_text());
    assert_eq!(header.anchors(), reader.anchors());
    assert_eq!(header.file_len(), bytes.len() as u64);
    assert_eq!(header.header_len(), h as u64);
    let table: Vec<(String, DType, Vec<usize>, u64)> = header
        .table()
        .map(|t| (t.name.to_string(), t.dtype, t.shape.to_vec(), t.byte_len))
        .collect();
    let tensors: Vec<(String, DType, Vec<usize>, u64)> = reader
        .tensors()
        .map(|t| {
            let len = t.bytes().len() as u64;
            (t.name().to_string(), t.dtype(), t.shape().to_vec(), len)
        })
        .collect();
    assert_eq!(table, tensors);
    // A prefix that stops inside the header is refused, not read past.
    let e = AdwHeader::parse(&bytes[..h - 1], bytes.len() as u64).unwrap_err();
    assert!(matches!(e, AdwError::Truncated { .. }), "{e}");
}

#[test]
fn a_corrupt_header_gives_the_error_of_the_whole_file() {
    let bytes = example();
    let h = header_len(&bytes);
    for at in 0..h {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut bad = bytes.clone();
            bad[at] ^= flip;
            let whole = AdwReader::parse(&bad)
                .map(|_| ())
                .map_err(|e| e.to_string());
            // The header length itself may now claim more than the prefix holds.
            let prefix = header_len(&bad).clamp(h, bad.len());
            let header = AdwHeader::parse(&bad[..prefix], bad.len() as u64)
                .map(|_| ())
                .map_err(|e| e.to_string());
            match (&whole, &header) {
                (Err(w), Err(hd)) => assert_eq!(w, hd, "byte {at} ^ {flip:#x}"),
                // Only the data's padding and checksums are left to the whole file's check.
                (Err(w), Ok(())) => assert!(
                    w.contains("checksum") || w.contains("padding"),
                    "byte {at} ^ {flip:#x}: {w}"
                ),
                (Ok(()), r) => assert!(r.is_ok(), "byte {at} ^ {flip:#x}: {r:?}"),
            }
        }
    }
}

#[test]
fn adw_file_reads_the_header_before_the_body() {
    let dir = std::env::temp_dir().join(format!("wf-header-first-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.adw");
    let bytes = example();
    std::fs::write(&path, &bytes).unwrap();
    let file = AdwFile::open(&path).unwrap();
    assert_eq!(file.len(), bytes.len() as u64);
    assert_eq!(file.header().table().count(), 2);
    assert_eq!(file.read_all().unwrap().as_bytes(), &bytes[..]);
    // 3 GiB after a valid file (sparse: no disk used) are refused from the header.
    let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    f.set_len(3 << 30).unwrap();
    drop(f);
    let e = AdwFile::open(&path).unwrap_err().to_string();
    assert!(
        e.starts_with(&path.display().to_string()) && e.contains("appended"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
