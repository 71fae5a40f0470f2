//! The Darknet `.weights` reader: headers of every version, the float stream, and errors.

use anchordist_weights::darknet::to_bytes;
use anchordist_weights::{DarknetError, DarknetHeader, DarknetWeights};

fn header(major: i32, minor: i32, revision: i32, seen: u64) -> DarknetHeader {
    DarknetHeader {
        major,
        minor,
        revision,
        seen,
    }
}

#[test]
fn seen_is_4_or_8_bytes_by_version() {
    for (major, minor, len, wide) in [
        (0, 0, 16, false),
        (0, 1, 16, false),
        (0, 2, 20, true),
        (1, 0, 20, true),
        (2, 5, 20, true),
        (1000, 0, 16, false), // Darknet's rule: a version >= 1000 has a 4-byte `seen`
        (0, 1000, 16, false),
    ] {
        let h = header(major, minor, 3, 4_000_000);
        assert_eq!(
            (h.byte_len(), h.seen_is_u64()),
            (len, wide),
            "{major}.{minor}"
        );
        let bytes = to_bytes(&h, &[1.5]).unwrap();
        assert_eq!(bytes.len(), len + 4);
        let w = DarknetWeights::parse(&bytes).unwrap();
        assert_eq!(w.header(), &h);
        assert_eq!(w.total(), 1);
    }
    // An 8-byte `seen` above 4 GiB survives; a 4-byte one cannot hold it.
    let big = header(0, 2, 0, 1 << 40);
    let bytes = to_bytes(&big, &[]).unwrap();
    assert_eq!(
        DarknetWeights::parse(&bytes).unwrap().header().seen,
        1 << 40
    );
    assert_eq!(
        to_bytes(&header(0, 1, 0, 1 << 40), &[])
            .unwrap_err()
            .to_string(),
        "seen = 1099511627776 does not fit in the 4-byte field of a version 0.1 header: write \
         version 0.2 or later"
    );
    assert!(header(1001, 0, 0, 0).transposed() && header(0, 1001, 0, 0).transposed());
    assert!(!header(1000, 1000, 0, 0).transposed());
}

#[test]
fn raw_header_bytes_as_darknet_writes_them() {
    // Darknet's save_weights: major, minor, revision as int, then `seen` as size_t (8 bytes).
    let mut file = Vec::new();
    for v in [0i32, 2, 0] {
        file.extend(v.to_le_bytes());
    }
    file.extend(32_013_312u64.to_le_bytes());
    file.extend(0.25f32.to_le_bytes());
    let w = DarknetWeights::parse(&file).unwrap();
    assert_eq!(w.header(), &header(0, 2, 0, 32_013_312));
    assert_eq!(to_bytes(w.header(), &[0.25]).unwrap(), file);
}

/// Two convolutions as a `.cfg` would give them: one with batch normalisation (3 filters,
/// 2 input channels, 1x1) and one without (1 filter, 3 channels, 1x1). Every value is
/// distinct, so a value read from the wrong place is noticed.
#[test]
fn conv_layers_read_in_darknet_order() {
    let n = 3;
    let biases: Vec<f32> = (0..n).map(|i| 100.0 + i as f32).collect();
    let scales: Vec<f32> = (0..n).map(|i| 200.0 + i as f32).collect();
    let mean: Vec<f32> = (0..n).map(|i| 300.0 + i as f32).collect();
    let var: Vec<f32> = (0..n).map(|i| 400.0 + i as f32).collect();
    let weights: Vec<f32> = (0..n * 2).map(|i| 500.0 + i as f32).collect();
    let bias2 = vec![600.0f32];
    let weights2: Vec<f32> = (0..3).map(|i| 700.0 + i as f32).collect();
    let stream: Vec<f32> = [
        &biases[..],
        &scales,
        &mean,
        &var,
        &weights,
        &bias2,
        &weights2,
    ]
    .concat();
    let bytes = to_bytes(&header(0, 2, 0, 0), &stream).unwrap();

    let mut w = DarknetWeights::parse(&bytes).unwrap();
    assert_eq!(w.take(n).unwrap(), biases);
    assert_eq!(w.take(n).unwrap(), scales);
    assert_eq!(w.take(n).unwrap(), mean);
    let mut v = [0.0; 3];
    w.read_into(&mut v).unwrap();
    assert_eq!(v, var[..]);
    assert_eq!(w.take(n * 2).unwrap(), weights);
    assert_eq!(w.consumed(), 18);
    assert_eq!(w.take(1).unwrap(), bias2);
    assert_eq!(w.take(3).unwrap(), weights2);
    assert_eq!(w.remaining(), 0);
    w.finish().unwrap();
}

#[test]
fn a_cfg_that_does_not_match_the_file() {
    let bytes = to_bytes(&header(1, 0, 0, 0), &[1.0; 10]).unwrap();
    let mut w = DarknetWeights::parse(&bytes).unwrap();
    w.take(8).unwrap();
    let e = w.take(5).unwrap_err();
    assert_eq!(
        e.to_string(),
        "darknet weights ended after 10 of 13 floats: the file does not match the cfg"
    );
    assert_eq!(w.consumed(), 8, "a failed request consumes nothing");
    // A huge request neither allocates nor overflows.
    assert_eq!(
        w.take(usize::MAX).unwrap_err(),
        DarknetError::RanOut {
            available: 10,
            needed: usize::MAX
        }
    );
    let mut big = vec![0.0; 3];
    assert!(w.read_into(&mut big).is_err());
    w.take(1).unwrap();
    assert_eq!(
        w.finish().unwrap_err().to_string(),
        "1 of the file's 10 floats are left over after the last layer: the file does not match \
         the cfg"
    );
}

#[test]
fn broken_files() {
    let bytes = to_bytes(&header(0, 2, 0, 7), &[1.0, 2.0]).unwrap();
    for n in 0..20 {
        let e = DarknetWeights::parse(&bytes[..n]).unwrap_err();
        let needed = if n < 12 { 16 } else { 20 };
        assert_eq!(
            e.to_string(),
            format!(
                "the file is {n} bytes, too short for a Darknet .weights header ({needed} bytes)"
            )
        );
    }
    for n in [21, 22, 23, 25] {
        assert_eq!(
            DarknetWeights::parse(&bytes[..n]).unwrap_err().to_string(),
            format!(
                "the {} bytes after the header are not a whole number of 4-byte floats: the file \
                 is truncated or not a Darknet .weights file",
                n - 20
            )
        );
    }
    let mut neg = bytes.clone();
    neg[4..8].copy_from_slice(&(-1i32).to_le_bytes());
    assert_eq!(
        DarknetWeights::parse(&neg).unwrap_err().to_string(),
        "the header's version 0.-1.0 is negative: this is not a Darknet .weights file"
    );
    assert!(to_bytes(&header(-1, 0, 0, 0), &[]).is_err());
    // A header alone is a valid file with no floats.
    let empty = DarknetWeights::parse(&bytes[..20]).unwrap();
    assert_eq!(empty.total(), 0);
    empty.finish().unwrap();
}
