//! The `.adw` container: round trips, the FORMAT.md example, and every kind of corrupt file,
//! each with the message it must give.

mod common;

use std::borrow::Cow;

use anchordist_weights::checkpoint::{optim_name, CheckpointError, TrainState};
use anchordist_weights::{
    crc32c, AdwError, AdwReader, AlignedBytes, Anchor, DType, MetaRef, MetaValue, Tensor,
    WeightFile,
};
use common::*;

fn err(bytes: &[u8]) -> String {
    match AdwReader::parse(bytes) {
        Ok(_) => panic!("a corrupt file was accepted"),
        Err(e) => e.to_string(),
    }
}

fn assert_err(bytes: &[u8], expected: &str) {
    let msg = err(bytes);
    assert!(msg.contains(expected), "message {msg:?} lacks {expected:?}");
}

#[test]
fn round_trip_is_bit_exact_for_every_dtype() {
    let mut f = small_file();
    f.config_text = "[net]\n# ünïcode ✓\n".into();
    let specials = [
        0x7fc0_0001u32,
        0xffc1_2345,
        0x8000_0000,
        0x0000_0001,
        0x7f80_0000,
    ];
    let raw_f32: Vec<u8> = specials.iter().flat_map(|b| b.to_le_bytes()).collect();
    f.tensors
        .push(Tensor::new("nan_payloads", DType::F32, vec![5], raw_f32).unwrap());
    let halves: Vec<u8> = [0x7e01u16, 0xfc00, 0x0001, 0x8000, 0x7bff]
        .iter()
        .flat_map(|b| b.to_le_bytes())
        .collect();
    f.tensors
        .push(Tensor::new("f16_raw", DType::F16, vec![5], halves.clone()).unwrap());
    f.tensors
        .push(Tensor::new("bf16_raw", DType::BF16, vec![1, 5], halves).unwrap());
    f.tensors
        .push(Tensor::from_u8("rng", vec![3], vec![0, 255, 7]).unwrap());
    f.tensors
        .push(Tensor::new("count", DType::I64, vec![], (-2i64).to_le_bytes().to_vec()).unwrap());
    f.tensors
        .push(Tensor::from_f32("empty", vec![3, 0, 2], &[]).unwrap());
    f.tensors
        .push(Tensor::from_f32("rank6", vec![1, 1, 1, 1, 1, 2], &[1.0, 2.0]).unwrap());
    f.anchors.push(Anchor {
        distance: f64::NAN,
        prior_width: -0.0,
        prior_height: f64::MIN_POSITIVE / 2.0,
    });
    f.metadata.insert(
        "nan".into(),
        MetaValue::F64(f64::from_bits(0x7ff8_dead_beef_0001)),
    );
    f.metadata
        .insert(String::new(), MetaValue::Str(String::new()));

    let bytes = f.to_bytes().unwrap();
    let back = WeightFile::from_bytes(&bytes).unwrap();
    assert_eq!(back, f);
    for (a, b) in back.tensors.iter().zip(&f.tensors) {
        assert_eq!(a.data(), b.data(), "{}", a.name());
    }
    assert_eq!(back.to_bytes().unwrap(), bytes, "writing is deterministic");
    let mut streamed = Vec::new();
    f.write_to(&mut streamed).unwrap();
    assert_eq!(streamed, bytes);

    let r = AdwReader::parse(&bytes).unwrap();
    assert_eq!(r.version(), (1, 0));
    assert_eq!(r.config_text(), f.config_text);
    assert_eq!(r.anchors(), &f.anchors[..]);
    assert_eq!(r.meta("train.step"), Some(MetaRef::U64(5)));
    assert_eq!(r.meta("delta"), Some(MetaRef::I64(-3)));
    assert_eq!(r.meta("missing"), None);
    let names: Vec<&str> = r.tensors().map(|t| t.name()).collect();
    let expected: Vec<&str> = f.tensors.iter().map(|t| t.name()).collect();
    assert_eq!(names, expected, "table order is kept");
    let u = r.tensor("optim.t").unwrap().to_u64().unwrap();
    assert_eq!(&*u, &[42]);
}

#[test]
fn tensor_data_is_aligned_to_64_and_padding_is_zero() {
    let bytes = small_file().to_bytes().unwrap();
    let h = header_len(&bytes);
    let mut end = h;
    for e in entries(&bytes) {
        let (off, len) = (
            u64_at(&bytes, e.offset) as usize,
            u64_at(&bytes, e.length) as usize,
        );
        assert_eq!(off % 64, 0, "{}", e.name);
        assert_eq!(off, end.div_ceil(64) * 64);
        assert!(bytes[end..off].iter().all(|&b| b == 0));
        assert_eq!(u32_at(&bytes, e.crc), crc32c(&bytes[off..off + len]));
        end = off + len;
    }
    assert_eq!(end, bytes.len());
    assert_eq!(u64_at(&bytes, 16), bytes.len() as u64);
}

#[test]
fn f16_and_bf16_storage_round_trip_within_their_precision() {
    let values: Vec<f32> = (0..2000)
        .map(|i| ((i as f32) * 0.7371).sin() * 10f32.powi(i % 7 - 3))
        .collect();
    for (dtype, rel) in [(DType::F16, 2f32.powi(-11)), (DType::BF16, 2f32.powi(-8))] {
        let mut f = WeightFile::new("");
        f.tensors
            .push(Tensor::from_f32_as("w", vec![values.len()], &values, dtype).unwrap());
        let bytes = f.to_bytes().unwrap();
        let r = AdwReader::parse(&bytes).unwrap();
        let back = r.tensor("w").unwrap().to_f32().unwrap();
        for (&v, &b) in values.iter().zip(back.iter()) {
            // Normal range: half an ulp relative; F16 subnormals (below 2^-14): absolute.
            let tol = (v.abs() * rel).max(if dtype == DType::F16 {
                2f32.powi(-25)
            } else {
                0.0
            });
            assert!((v - b).abs() <= tol, "{dtype}: {v} stored as {b}");
        }
    }
}

/// Reads the `hexdump` block of FORMAT.md's Example section.
fn format_md_example_bytes() -> Vec<u8> {
    let md = include_str!("../FORMAT.md");
    let block = md
        .split("```hexdump\n")
        .nth(1)
        .and_then(|rest| rest.split("```").next())
        .expect("FORMAT.md has a hexdump block");
    let mut bytes = Vec::new();
    for line in block.lines() {
        let data = line.split('#').next().unwrap();
        let mut tokens = data.split_whitespace();
        let offset = usize::from_str_radix(tokens.next().unwrap(), 16).unwrap();
        assert_eq!(
            offset,
            bytes.len(),
            "FORMAT.md offset column at line {line:?}"
        );
        bytes.extend(tokens.map(|t| u8::from_str_radix(t, 16).unwrap()));
    }
    bytes
}

#[test]
fn format_md_example() {
    let doc = format_md_example_bytes();
    let mut f = WeightFile::new("[net]\n");
    f.anchors.push(Anchor {
        distance: 10.0,
        prior_width: 0.5,
        prior_height: 0.25,
    });
    f.metadata.insert("train.step".into(), MetaValue::U64(7));
    f.tensors
        .push(Tensor::from_f32("b", vec![2], &[1.0, -2.0]).unwrap());
    assert_eq!(f.to_bytes().unwrap(), doc);
    assert_eq!(WeightFile::from_bytes(&doc).unwrap(), f);
    assert_eq!(doc.len(), 200);
}

#[test]
fn crc32c_matches_format_md_vectors() {
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c(&[0; 32]), 0x8A91_36AA);
    assert_eq!(crc32c(b""), 0);
}

#[test]
fn zero_copy_view_is_taken_when_aligned_and_copy_when_not() {
    let bytes = small_file().to_bytes().unwrap();
    let aligned = AlignedBytes::copy_from(&bytes);
    let buf = aligned.as_bytes();
    assert_eq!(buf.as_ptr() as usize % 8, 0);
    let r = AdwReader::parse(buf).unwrap();
    let w = r.tensor("conv.weight").unwrap().to_f32().unwrap();
    let Cow::Borrowed(s) = w else {
        panic!("aligned F32 data was copied")
    };
    let range = buf.as_ptr_range();
    assert!(
        range.contains(&(s.as_ptr() as *const u8)),
        "the view points into the file"
    );
    assert_eq!(s, &[1.0, -2.0, 0.5, 3.0, 4.0, -0.0]);
    assert!(matches!(
        r.tensor("optim.t").unwrap().to_u64().unwrap(),
        Cow::Borrowed(&[42])
    ));

    // The same file one byte off an aligned address: same values, copied.
    let shifted = AlignedBytes::copy_from(&[&[0u8][..], &bytes].concat());
    let off = &shifted.as_bytes()[1..];
    let r = AdwReader::parse(off).unwrap();
    let w = r.tensor("conv.weight").unwrap().to_f32().unwrap();
    assert!(matches!(w, Cow::Owned(_)));
    assert_eq!(&*w, &[1.0, -2.0, 0.5, 3.0, 4.0, -0.0]);
}

#[test]
fn save_and_load_by_path_replace_atomically() {
    let dir = std::env::temp_dir().join(format!("adw-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.adw");
    let first = small_file();
    first.save(&path).unwrap();
    assert_eq!(WeightFile::load(&path).unwrap(), first);
    let mut second = WeightFile::new("[net]\n");
    second
        .tensors
        .push(Tensor::from_f32("x", vec![1], &[3.0]).unwrap());
    second.save(&path).unwrap();
    assert_eq!(WeightFile::load(&path).unwrap(), second);
    // An invalid file is refused before anything is written: the old file stays.
    let mut dup = second.clone();
    dup.tensors.push(dup.tensors[0].clone());
    assert_eq!(
        dup.save(&path).unwrap_err().to_string(),
        "two tensors are named `x`: tensor names must be unique"
    );
    assert_eq!(WeightFile::load(&path).unwrap(), second);
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(leftovers, ["model.adw"], "no temporary file is left behind");

    std::fs::write(&path, &b"\x89ADW"[..]).unwrap();
    let msg = WeightFile::load(&path).unwrap_err().to_string();
    assert!(msg.starts_with(&path.display().to_string()), "{msg}");
    assert!(msg.contains("truncated"), "{msg}");
    let missing = WeightFile::load(dir.join("nope.adw"))
        .unwrap_err()
        .to_string();
    assert!(
        missing.contains("cannot access") && missing.contains("nope.adw"),
        "{missing}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn checkpoint_round_trip_and_model_is_not_a_checkpoint() {
    let mut f = small_file();
    f.tensors
        .push(Tensor::from_f32(optim_name("adam_m", "conv.bias"), vec![2], &[0.0, 1.0]).unwrap());
    let state = TrainState {
        step: 123_456,
        epoch: 7,
        rng_state: (0..32).collect(),
        learning_rate: 3e-4,
    };
    state.store(&mut f);
    let bytes = f.to_bytes().unwrap();
    let r = AdwReader::parse(&bytes).unwrap();
    assert_eq!(TrainState::from_reader(&r).unwrap(), state);
    assert_eq!(TrainState::from_file(&r.to_weight_file()).unwrap(), state);
    assert!(r.tensor("optim.adam_m.conv.bias").is_some());

    let model = WeightFile::new("");
    let e = TrainState::from_file(&model).unwrap_err();
    assert_eq!(e, CheckpointError::Missing { key: "train.step" });
    assert!(e
        .to_string()
        .contains("it is a model, not a training checkpoint"));
    let mut wrong = f.clone();
    wrong
        .metadata
        .insert("train.epoch".into(), MetaValue::F64(7.0));
    assert_eq!(
        TrainState::from_file(&wrong).unwrap_err().to_string(),
        "metadata `train.epoch` is F64, but a training checkpoint stores it as U64"
    );
}

#[test]
fn empty_and_wrong_magic() {
    assert_eq!(err(b""), "the file is empty: expected an .adw weight file");
    assert_eq!(
        err(b"GIF89a\0\0\0\0"),
        "not an .adw weight file: it starts with 47 49 46 38 39 61 00 00 instead of 89 41 44 57 \
         0d 0a 1a 0a"
    );
    let mut st = 16u64.to_le_bytes().to_vec();
    st.extend_from_slice(b"{}              ");
    assert_err(&st, "it looks like a safetensors file");
    let dn = anchordist_weights::darknet::to_bytes(
        &anchordist_weights::DarknetHeader {
            major: 0,
            minor: 2,
            revision: 0,
            seen: 0,
        },
        &[0.0; 4],
    )
    .unwrap();
    assert_err(
        &dn,
        "it looks like a Darknet .weights file, read it with `anchordist import darknet`",
    );
    // Line-ending conversion: CR LF became LF.
    let bytes = small_file().to_bytes().unwrap();
    let mut converted = bytes[..4].to_vec();
    converted.extend_from_slice(&bytes[5..]);
    assert_err(
        &converted,
        "line endings were converted, copy the file in binary mode",
    );
}

#[test]
fn future_and_pre_release_versions() {
    let mut b = small_file().to_bytes().unwrap();
    b[8..10].copy_from_slice(&3u16.to_le_bytes());
    // Without re-sealing, a changed version is corruption.
    assert_err(&b, "header checksum mismatch");
    reseal(&mut b);
    assert_eq!(
        err(&b),
        format!(
            "the file was written by .adw format version 3.0; this build (weights_format {}) \
             reads up to 1.x: upgrade anchordist to a release that reads format 3 (FORMAT.md, \
             section Versions, lists them)",
            env!("CARGO_PKG_VERSION")
        )
    );
    b[8..10].copy_from_slice(&0u16.to_le_bytes());
    b[10..12].copy_from_slice(&9u16.to_le_bytes());
    reseal(&mut b);
    assert_eq!(
        err(&b),
        "the file claims .adw format version 0.9, which no release wrote or reads"
    );
}

/// A newer minor version may add sections (skipped) and codes (refused by name).
#[test]
fn newer_minor_version() {
    let f = small_file();
    let b = f.to_bytes().unwrap();
    let h = header_len(&b);
    // Insert an unknown section (tag 99) before the CRC and shift the data by 64.
    let mut n = b[..h - 4].to_vec();
    n.extend_from_slice(&99u32.to_le_bytes());
    n.extend_from_slice(&52u32.to_le_bytes());
    n.extend_from_slice(&[0xab; 52]);
    let shift = 64u64;
    n.extend_from_slice(&[0; 4]);
    let data_start = h.div_ceil(64) * 64;
    n.resize(data_start + shift as usize, 0);
    n.extend_from_slice(&b[data_start..]);
    put_u32(&mut n, 12, (h + 60) as u32);
    let len = n.len() as u64;
    put_u64(&mut n, 16, len);
    n[10..12].copy_from_slice(&1u16.to_le_bytes());
    for e in entries(&n) {
        let off = u64_at(&n, e.offset);
        put_u64(&mut n, e.offset, off + shift);
    }
    reseal(&mut n);
    let r = AdwReader::parse(&n).unwrap();
    assert_eq!(r.version(), (1, 1));
    assert_eq!(r.to_weight_file(), f);

    // An unknown dtype code in 1.1: ask for an upgrade; in 1.0 it is malformed.
    let e = entry(&n, "conv.bias");
    n[e.dtype] = 77;
    reseal(&mut n);
    assert_eq!(
        err(&n),
        "tensor `conv.bias` has dtype code 77, which this build does not know: the file is .adw \
         format version 1.1 and this build reads 1.0 fully; upgrade anchordist to read it"
    );
    n[10..12].copy_from_slice(&0u16.to_le_bytes());
    reseal(&mut n);
    assert_err(
        &n,
        "tensor `conv.bias` has dtype code 77, which format 1.0 does not define",
    );
}

#[test]
fn truncated_at_every_byte() {
    let b = small_file().to_bytes().unwrap();
    for n in 1..b.len() {
        let msg = err(&b[..n]);
        assert!(
            msg.contains("truncated"),
            "cut at {n} of {}: {msg}",
            b.len()
        );
    }
    assert_eq!(
        err(&b[..10]),
        "the file is truncated: 10 bytes is fewer than the 16 that every .adw file starts with"
    );
    let h = header_len(&b);
    assert_eq!(
        err(&b[..h + 1]),
        format!(
            "the file is truncated: its header says {} bytes but only {} are there",
            b.len(),
            h + 1
        )
    );
}

#[test]
fn every_single_bit_flip_is_detected() {
    let b = small_file().to_bytes().unwrap();
    let mut c = b.clone();
    for i in 0..b.len() * 8 {
        c[i / 8] ^= 1 << (i % 8);
        assert!(
            AdwReader::parse(&c).is_err(),
            "flip of bit {i} went unnoticed"
        );
        c[i / 8] ^= 1 << (i % 8);
    }
}

#[test]
fn flipped_byte_in_header_and_in_data() {
    let b = small_file().to_bytes().unwrap();
    let mut c = b.clone();
    c[30] ^= 0x20;
    assert_err(&c, "header checksum mismatch (stored ");
    assert_err(
        &c,
        "the header is corrupt; copy the file again or re-export the model",
    );
    let mut c = b.clone();
    let e = entry(&b, "conv.bias");
    let off = u64_at(&b, e.offset) as usize;
    c[off + 1] ^= 0x01;
    assert_err(&c, "tensor `conv.bias`: data checksum mismatch (stored ");
    assert_err(&c, "the tensor's data is corrupt");
    let mut c = b.clone();
    let pad = header_len(&b) + 1;
    c[pad] = 5;
    assert_eq!(
        err(&c),
        format!("padding byte {pad} is 0x05, not zero: the file is corrupt")
    );
}

#[test]
fn trailing_bytes() {
    let mut b = small_file().to_bytes().unwrap();
    let n = b.len();
    b.extend_from_slice(&[0; 3]);
    assert_eq!(
        err(&b),
        format!(
            "3 bytes follow the end of the file recorded in its header ({n} bytes): something \
             was appended to it; cut it to {n} bytes"
        )
    );
}

#[test]
fn offsets_past_the_end_misaligned_overlapping_and_gaps() {
    let b = small_file().to_bytes().unwrap();
    let e = entry(&b, "optim.t");
    let off = u64_at(&b, e.offset);

    let mut c = b.clone();
    put_u64(&mut c, e.offset, u64::MAX - 3);
    reseal(&mut c);
    assert_eq!(
        err(&c),
        format!(
            "tensor `optim.t`: data range {}..{} is past the end of the file ({} bytes): the \
             file is truncated",
            u64::MAX - 3,
            u64::MAX,
            b.len()
        )
    );

    let mut c = b.clone();
    put_u64(&mut c, e.offset, off - 8);
    reseal(&mut c);
    assert_eq!(
        err(&c),
        format!(
            "tensor `optim.t` starts at byte {}, which is not a multiple of 64",
            off - 8
        )
    );

    // Point `optim.t` at `conv.weight`'s data.
    let w = entry(&b, "conv.weight");
    let w_off = u64_at(&b, w.offset);
    let mut c = b.clone();
    put_u64(&mut c, e.offset, w_off);
    reseal(&mut c);
    assert_eq!(
        err(&c),
        format!(
            "tensor `conv.weight` (bytes {w_off}..{}) overlaps tensor `optim.t` (which ends at \
             byte {})",
            w_off + 24,
            w_off + 8
        )
    );

    // Point the first tensor into the header.
    let mut c = b.clone();
    put_u64(&mut c, w.offset, 0);
    reseal(&mut c);
    assert_err(
        &c,
        "tensor `conv.weight` (bytes 0..24) overlaps the header (which ends at byte",
    );

    // A tensor moved one alignment step later leaves 64 unaccounted bytes.
    let mut c = b.clone();
    c.extend_from_slice(&[0; 64]);
    let len = c.len() as u64;
    put_u64(&mut c, 16, len);
    let data = b[off as usize..].to_vec();
    c[off as usize..off as usize + 64].fill(0);
    c[off as usize + 64..].copy_from_slice(&data);
    put_u64(&mut c, e.offset, off + 64);
    reseal(&mut c);
    assert_eq!(
        err(&c),
        format!(
            "tensor `optim.t` starts at byte {}, but the layout puts it at {off} (the first \
             multiple of 64 after the data before it)",
            off + 64
        )
    );
}

#[test]
fn shape_and_length_mismatch() {
    let b = small_file().to_bytes().unwrap();
    let e = entry(&b, "conv.weight");
    let mut c = b.clone();
    put_u64(&mut c, e.shape, 3); // [3, 1, 1, 3] of F32 is 36 bytes, the table says 24
    reseal(&mut c);
    assert_eq!(
        err(&c),
        "tensor `conv.weight`: shape [3, 1, 1, 3] of F32 needs 36 bytes, but the tensor table \
         gives 24"
    );
    let mut c = b.clone();
    put_u64(&mut c, e.shape, u64::MAX);
    put_u64(&mut c, e.shape + 8, u64::MAX);
    reseal(&mut c);
    assert_err(
        &c,
        "shape [18446744073709551615, 18446744073709551615, 1, 3] of F32 needs more bytes, but \
         the tensor table gives 24",
    );
}

#[test]
fn huge_counts_and_lengths_are_refused_before_allocating() {
    let b = small_file().to_bytes().unwrap();
    let (_, body, len) = section(&b, 4);
    let mut c = b.clone();
    put_u32(&mut c, body, u32::MAX);
    reseal(&mut c);
    assert_err(
        &c,
        &format!(
            "malformed header at byte {body}: 4294967295 tensor table entries cannot fit in the \
             {} bytes that follow (each takes at least 26)",
            len - 4
        ),
    );
    let (_, mbody, _) = section(&b, 3);
    let mut c = b.clone();
    put_u32(&mut c, mbody, u32::MAX);
    reseal(&mut c);
    assert_err(&c, "4294967295 metadata entries cannot fit in the");
    assert!(err(&c).ends_with(
        "; the header's checksum is right, so the program that wrote the file broke the format: \
         export the model again with anchordist"
    ));
    let (_, abody, _) = section(&b, 2);
    let mut c = b.clone();
    put_u32(&mut c, abody, u32::MAX);
    reseal(&mut c);
    assert_err(
        &c,
        "4294967295 anchors need 103079215080 bytes but the section holds 24",
    );
    // A string length past its section.
    let mut c = b.clone();
    put_u32(&mut c, body + 4, u32::MAX);
    reseal(&mut c);
    assert_err(&c, "tensor 0's name runs past the end of its section");
    // A section length past the header.
    let mut c = b.clone();
    put_u32(&mut c, body - 4, u32::MAX);
    reseal(&mut c);
    assert_err(
        &c,
        "section 4 of 4294967295 bytes runs past the end of the header",
    );
    // A header length past the file.
    let mut c = b.clone();
    put_u32(&mut c, 12, u32::MAX);
    assert_eq!(
        err(&c),
        format!(
            "the header length field says 4294967295 bytes but the file has {}: the file is \
             truncated or its header is corrupt",
            b.len()
        )
    );
    // A rank of 255 whose dimensions run past the section.
    let e = entry(&b, "conv.weight");
    let mut c = b.clone();
    c[e.rank] = 255;
    reseal(&mut c);
    assert_err(&c, "tensor `conv.weight`'s table entry is cut off");
}

#[test]
fn duplicate_names_and_keys() {
    // Files whose names differ in one byte; changing it makes two equal.
    let mut t = WeightFile::new("");
    t.tensors
        .push(Tensor::from_f32("x1", vec![1], &[1.0]).unwrap());
    t.tensors
        .push(Tensor::from_f32("x2", vec![1], &[2.0]).unwrap());
    let mut d = t.to_bytes().unwrap();
    let x2 = entry(&d, "x2");
    d[x2.dtype - 1] = b'1';
    reseal(&mut d);
    assert_eq!(
        err(&d),
        "two tensors are named `x1`: tensor names must be unique"
    );

    let mut m = WeightFile::new("");
    m.metadata.insert("aa".into(), MetaValue::U64(1));
    m.metadata.insert("ab".into(), MetaValue::U64(2));
    let mut d = m.to_bytes().unwrap();
    let (_, body, _) = section(&d, 3);
    let second_key = body + 4 + (4 + 2 + 1 + 8) + 4; // count, first entry, key length
    assert_eq!(&d[second_key..second_key + 2], b"ab");
    d[second_key + 1] = b'a';
    reseal(&mut d);
    assert_eq!(
        err(&d),
        "two metadata entries are named `aa`: keys must be unique"
    );
}

#[test]
fn structural_errors_in_sections() {
    let b = small_file().to_bytes().unwrap();
    // A section tag changed into another's: one appears twice; into an unknown one: the
    // section is skipped, so it is missing.
    let (tag_at, _, _) = section(&b, 2);
    let mut c = b.clone();
    put_u32(&mut c, tag_at, 1);
    reseal(&mut c);
    assert_err(
        &c,
        &format!("malformed header at byte {tag_at}: section 1 appears twice"),
    );
    let mut c = b.clone();
    put_u32(&mut c, tag_at, 50);
    reseal(&mut c);
    assert_err(
        &c,
        "malformed header at byte 24: the anchors section (tag 2) is missing",
    );
    // Invalid UTF-8 in the configuration.
    let (_, cbody, _) = section(&b, 1);
    let mut c = b.clone();
    c[cbody + 2] = 0xff;
    reseal(&mut c);
    assert_err(
        &c,
        &format!(
            "malformed header at byte {}: the configuration text is not valid UTF-8",
            cbody + 2
        ),
    );
    // An unknown metadata type in a 1.0 file (the first key is `delta`: keys are sorted).
    let (_, mbody, _) = section(&b, 3);
    assert_eq!(&b[mbody + 8..mbody + 13], b"delta");
    let mut c = b.clone();
    c[mbody + 13] = 9;
    reseal(&mut c);
    assert_err(
        &c,
        "metadata `delta` has type code 9, which format 1.0 does not define",
    );
    // Bytes left over at the end of a section.
    let (_, abody, alen) = section(&b, 2);
    let mut c = b.clone();
    put_u32(&mut c, abody, 0);
    reseal(&mut c);
    assert_err(
        &c,
        &format!(
            "malformed header at byte {abody}: 0 anchors need 0 bytes but the section holds {}",
            alen - 4
        ),
    );
}

#[test]
fn nan_weights_are_found_by_name_and_position() {
    let mut f = WeightFile::new("");
    f.tensors
        .push(Tensor::from_f32("ok", vec![2], &[1.0, 2.0]).unwrap());
    f.tensors.push(
        Tensor::from_f32_as(
            "backbone.3.conv.weight",
            vec![2, 2],
            &[0.0, 1.0, f32::NAN, 0.0],
            DType::BF16,
        )
        .unwrap(),
    );
    let bytes = f.to_bytes().unwrap();
    let r = AdwReader::parse(&bytes).unwrap();
    let e = r.check_finite().unwrap_err();
    assert_eq!(
        e.to_string(),
        "tensor `backbone.3.conv.weight`: element 2 (at [1, 0]) is NaN: the weights diverged \
         during training or the file is corrupt; go back to an earlier checkpoint"
    );
}

#[test]
fn writer_refuses_what_the_format_cannot_hold() {
    let mut f = WeightFile::new("");
    f.tensors
        .push(Tensor::from_f32("deep", vec![1; 256], &[1.0]).unwrap());
    assert_eq!(
        f.to_bytes().unwrap_err().to_string(),
        "tensor `deep`'s rank is 256 bytes, more than the 255 that an .adw rank can hold"
    );
    assert!(matches!(
        f.to_bytes(),
        Err(AdwError::TooLarge { field: "rank", .. })
    ));
}
