//! Fuzzing entry points: each takes arbitrary bytes and must return normally whatever they
//! are. Besides "no panic", each checks what must hold of whatever a reader accepts (it reads
//! the same from aligned and unaligned memory, every tensor decodes, writing it and reading it
//! back gives the same content) and panics if that fails: a panic here is a finding.
//!
//! The `cargo fuzz` targets in `weights_format/fuzz` call these, and so do ordinary tests over
//! the committed seed corpora and proptest mutations of them, so that CI checks the same
//! properties without a nightly toolchain.

use crate::adw::{AdwError, AdwReader, WeightFile};
use crate::crc32c::crc32c;
use crate::darknet::DarknetWeights;
use crate::file::AlignedBytes;
use crate::safetensors::{self, SafetensorsReader};
use crate::tensor::{DType, TensorView};

/// The `.adw` reader, on `data` as given and on a copy whose checksums were recomputed
/// ([`reseal_adw`]), so that random mutations also reach the checks behind the checksums.
pub fn adw(data: &[u8]) {
    check_adw(data);
    let mut sealed = data.to_vec();
    if reseal_adw(&mut sealed) {
        check_adw(&sealed);
    }
}

/// Rewrites the header CRC of an `.adw` file (where the header length field allows) and then,
/// while the reader reports a tensor data checksum mismatch, that tensor's CRC. Returns
/// whether the header CRC could be placed. Used by fuzzing and mutation tests so that a
/// mutated field is reported as what it is rather than as a checksum mismatch.
pub fn reseal_adw(bytes: &mut [u8]) -> bool {
    let Some(h) = bytes
        .get(12..16)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
        .filter(|&h| (20..=bytes.len()).contains(&h))
    else {
        return false;
    };
    let seal = |b: &mut [u8]| {
        let crc = crc32c(&b[..h - 4]);
        b[h - 4..h].copy_from_slice(&crc.to_le_bytes());
    };
    seal(bytes);
    // Each round fixes one tensor; a file has at most (header / 26) of them, and a bound keeps
    // a crafted header from making this slow.
    for _ in 0..16 {
        let (stored, computed) = match AdwReader::parse(bytes) {
            Err(AdwError::DataChecksum {
                stored, computed, ..
            }) => (stored.to_le_bytes(), computed.to_le_bytes()),
            _ => break,
        };
        let Some(at) = bytes[24..h - 4]
            .windows(4)
            .position(|w| w == stored)
            .map(|i| i + 24)
        else {
            break;
        };
        bytes[at..at + 4].copy_from_slice(&computed);
        seal(bytes);
    }
    true
}

fn check_adw(data: &[u8]) {
    let aligned = AlignedBytes::copy_from(data);
    match (AdwReader::parse(data), AdwReader::parse(aligned.as_bytes())) {
        (Ok(r), Ok(a)) => {
            r.tensors().for_each(decode);
            let file = r.to_weight_file();
            assert_eq!(file, a.to_weight_file(), "alignment changed the content");
            let _ = r.check_finite();
            let bytes = file
                .to_bytes()
                .expect("a file that was read can be written");
            let again = WeightFile::from_bytes(&bytes).expect("a written file can be read");
            assert_eq!(again, file, "write then read changed the content");
        }
        (Err(e), Err(a)) => assert_eq!(e.to_string(), a.to_string(), "alignment changed the error"),
        (r, a) => panic!(
            "alignment changed the verdict: {:?} vs {:?}",
            r.err(),
            a.err()
        ),
    }
}

/// Every accessor of a view, checking that each gives exactly `len()` elements.
fn decode(t: TensorView<'_>) {
    let n = t.len();
    match t.dtype() {
        DType::F32 | DType::F16 | DType::BF16 => {
            assert_eq!(t.to_f32().expect("a float tensor decodes").len(), n)
        }
        DType::U64 => assert_eq!(t.to_u64().expect("a U64 tensor decodes").len(), n),
        DType::U8 => assert_eq!(t.as_u8().expect("a U8 tensor decodes").len(), n),
        DType::I64 => assert_eq!(t.bytes().len(), 8 * n),
    }
    let _ = t.first_non_finite();
}

/// The Darknet reader, asked for float counts taken from the input itself (so that the
/// fuzzer steers them), including counts far larger than the file.
pub fn darknet(data: &[u8]) {
    let Ok(mut w) = DarknetWeights::parse(data) else {
        return;
    };
    assert_eq!(w.header().byte_len() + 4 * w.total(), data.len());
    assert!(w.take(usize::MAX).is_err());
    assert_eq!(w.consumed(), 0, "a failed request consumed floats");
    for &b in data.iter().rev().take(32) {
        let n = usize::from(b) * 3;
        let before = w.consumed();
        match w.take(n) {
            Ok(v) => assert_eq!((v.len(), w.consumed()), (n, before + n)),
            Err(_) => assert_eq!(w.consumed(), before, "a failed request consumed floats"),
        }
    }
    let mut rest = vec![0.0; w.remaining()];
    w.read_into(&mut rest)
        .expect("exactly the remaining floats");
    w.finish().expect("nothing is left");
}

/// The safetensors reader; whatever it accepts is written back and must read the same.
pub fn safetensors(data: &[u8]) {
    let aligned = AlignedBytes::copy_from(data);
    let (r, a) = match (
        SafetensorsReader::parse(data),
        SafetensorsReader::parse(aligned.as_bytes()),
    ) {
        (Ok(r), Ok(a)) => (r, a),
        (Err(e), Err(a)) => {
            assert_eq!(e.to_string(), a.to_string(), "alignment changed the error");
            return;
        }
        (r, a) => panic!(
            "alignment changed the verdict: {:?} vs {:?}",
            r.err(),
            a.err()
        ),
    };
    r.tensors().for_each(decode);
    assert!(r.tensors().eq(a.tensors()), "alignment changed the content");
    let views: Vec<TensorView<'_>> = r.tensors().collect();
    let bytes = safetensors::to_bytes(&views, r.metadata()).expect("what was read can be written");
    let again = SafetensorsReader::parse(&bytes).expect("a written file can be read");
    assert_eq!(
        again.metadata(),
        r.metadata(),
        "write then read changed the metadata"
    );
    for t in &views {
        assert_eq!(
            again.tensor(t.name()).as_ref(),
            Some(t),
            "write then read changed `{}`",
            t.name()
        );
    }
    assert_eq!(again.tensors().count(), views.len());
}
