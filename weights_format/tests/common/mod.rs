//! Helpers shared by the integration tests: a second, minimal walker of the `.adw` layout
//! written from FORMAT.md (so that tests can corrupt one field and re-seal the header), and
//! the files the tests start from.

#![allow(dead_code)] // each test binary uses its own subset

use anchordist_weights::{crc32c, Anchor, DType, MetaValue, Tensor, WeightFile};

pub fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

pub fn put_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

pub fn put_u64(b: &mut [u8], at: usize, v: u64) {
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

pub fn header_len(b: &[u8]) -> usize {
    u32_at(b, 12) as usize
}

/// Recomputes the header CRC, so that a corrupted field is reported as what it is rather
/// than as a checksum mismatch.
pub fn reseal(b: &mut [u8]) {
    let h = header_len(b);
    let crc = crc32c(&b[..h - 4]);
    put_u32(b, h - 4, crc);
}

/// `(tag, position of the tag, position of the body, body length)` of each section.
pub fn sections(b: &[u8]) -> Vec<(u32, usize, usize, usize)> {
    let end = header_len(b) - 4;
    let mut at = 24;
    let mut out = Vec::new();
    while at < end {
        let len = u32_at(b, at + 4) as usize;
        out.push((u32_at(b, at), at, at + 8, len));
        at += 8 + len;
    }
    out
}

pub fn section(b: &[u8], tag: u32) -> (usize, usize, usize) {
    let &(_, tag_at, body, len) = sections(b).iter().find(|s| s.0 == tag).unwrap();
    (tag_at, body, len)
}

/// Where the fields of one tensor table entry are.
#[derive(Debug, Clone)]
pub struct EntryPos {
    pub name: String,
    pub dtype: usize,
    pub rank: usize,
    pub shape: usize,
    pub offset: usize,
    pub length: usize,
    pub crc: usize,
}

pub fn entries(b: &[u8]) -> Vec<EntryPos> {
    let (_, body, _) = section(b, 4);
    let count = u32_at(b, body);
    let mut at = body + 4;
    (0..count)
        .map(|_| {
            let n = u32_at(b, at) as usize;
            let name = String::from_utf8(b[at + 4..at + 4 + n].to_vec()).unwrap();
            let dtype = at + 4 + n;
            let rank = dtype + 1;
            let shape = rank + 1;
            let offset = shape + 8 * b[rank] as usize;
            at = offset + 20;
            EntryPos {
                name,
                dtype,
                rank,
                shape,
                offset,
                length: offset + 8,
                crc: offset + 16,
            }
        })
        .collect()
}

pub fn entry(b: &[u8], name: &str) -> EntryPos {
    entries(b).into_iter().find(|e| e.name == name).unwrap()
}

pub fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

/// A small file with every kind of content: three tensors of different dtypes, anchors,
/// metadata of every type.
pub fn small_file() -> WeightFile {
    let mut f = WeightFile::new("[net]\nwidth=32\n");
    f.anchors.push(Anchor {
        distance: 8.0,
        prior_width: 0.25,
        prior_height: 0.5,
    });
    f.metadata.insert("train.step".into(), MetaValue::U64(5));
    f.metadata.insert("note".into(), MetaValue::Str("é".into()));
    f.metadata
        .insert("train.rng_state".into(), MetaValue::Bytes(vec![1, 2, 3]));
    f.metadata.insert("delta".into(), MetaValue::I64(-3));
    f.metadata.insert("lr".into(), MetaValue::F64(0.5));
    f.tensors.push(
        Tensor::from_f32(
            "conv.weight",
            vec![2, 1, 1, 3],
            &[1.0, -2.0, 0.5, 3.0, 4.0, -0.0],
        )
        .unwrap(),
    );
    f.tensors
        .push(Tensor::from_f32_as("conv.bias", vec![2], &[0.25, 8.0], DType::F16).unwrap());
    f.tensors
        .push(Tensor::from_u64("optim.t", vec![], &[42]).unwrap());
    f
}
