//! safetensors: round trips, a file written by hand as PyTorch writes one, and every check of
//! the reader with its message.

use std::borrow::Cow;
use std::collections::BTreeMap;

use anchordist_weights::safetensors::{save, to_bytes, SafetensorsReader};
use anchordist_weights::{AlignedBytes, DType, Tensor};

/// A file from a header JSON text and the data bytes, as a writer other than ours would make.
fn file(json: &str, data: &[u8]) -> Vec<u8> {
    let mut b = (json.len() as u64).to_le_bytes().to_vec();
    b.extend_from_slice(json.as_bytes());
    b.extend_from_slice(data);
    b
}

fn err(bytes: &[u8]) -> String {
    match SafetensorsReader::parse(bytes) {
        Ok(_) => panic!("a corrupt file was accepted"),
        Err(e) => e.to_string(),
    }
}

fn tensors() -> Vec<Tensor> {
    vec![
        Tensor::from_f32(
            "backbone.0.conv.weight",
            vec![2, 1, 1, 2],
            &[1.0, -2.0, 0.5, 8.0],
        )
        .unwrap(),
        Tensor::from_f32_as("backbone.0.bn.weight", vec![2], &[1.0, 0.5], DType::F16).unwrap(),
        Tensor::from_f32_as("backbone.0.bn.bias", vec![2], &[0.0, -1.0], DType::BF16).unwrap(),
        Tensor::new(
            "backbone.0.bn.num_batches_tracked",
            DType::I64,
            vec![],
            9i64.to_le_bytes().to_vec(),
        )
        .unwrap(),
        Tensor::from_u8("rng", vec![3], vec![1, 2, 3]).unwrap(),
        Tensor::from_u64("steps", vec![1], &[77]).unwrap(),
        Tensor::from_f32("empty", vec![0, 4], &[]).unwrap(),
    ]
}

#[test]
fn round_trip_every_dtype_with_metadata_and_alignment() {
    let ts = tensors();
    let views: Vec<_> = ts.iter().map(|t| t.view()).collect();
    let meta = BTreeMap::from([("format".to_string(), "pt".to_string())]);
    let bytes = to_bytes(&views, &meta).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    assert_eq!(n % 8, 0, "the header is padded to 8 bytes");
    let aligned = AlignedBytes::copy_from(&bytes);
    let r = SafetensorsReader::parse(aligned.as_bytes()).unwrap();
    assert_eq!(r.metadata(), &meta);
    for t in &ts {
        let v = r.tensor(t.name()).unwrap();
        assert_eq!(v, t.view(), "{}", t.name());
        let at = v.bytes().as_ptr() as usize - aligned.as_bytes().as_ptr() as usize;
        assert_eq!(
            at % t.dtype().size(),
            0,
            "{} is aligned to its element",
            t.name()
        );
    }
    let w = r
        .tensor("backbone.0.conv.weight")
        .unwrap()
        .to_f32()
        .unwrap();
    assert!(
        matches!(w, Cow::Borrowed(_)),
        "aligned F32 is viewed in place"
    );
    // Written in data order: largest element first, then by name.
    let order: Vec<&str> = r.tensors().map(|t| t.name()).collect();
    assert_eq!(
        order,
        [
            "backbone.0.bn.num_batches_tracked",
            "steps",
            "backbone.0.conv.weight",
            "empty",
            "backbone.0.bn.bias",
            "backbone.0.bn.weight",
            "rng"
        ]
    );
    // Deterministic, and re-writing what was read gives the same bytes.
    let again: Vec<_> = r.tensors().collect();
    assert_eq!(to_bytes(&again, r.metadata()).unwrap(), bytes);
}

#[test]
fn a_file_written_as_pytorch_does() {
    // Unpadded header in file order (not ours), `__metadata__` last, an 0-d I64 tensor.
    let json = r#"{"backbone.0.bn.running_mean":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"backbone.0.bn.num_batches_tracked":{"dtype":"I64","shape":[],"data_offsets":[8,16]},"__metadata__":{"format":"pt"}}"#;
    let mut data = Vec::new();
    data.extend(0.5f32.to_le_bytes());
    data.extend((-1.5f32).to_le_bytes());
    data.extend(12i64.to_le_bytes());
    let bytes = file(json, &data);
    let r = SafetensorsReader::parse(&bytes).unwrap();
    assert_eq!(r.metadata()["format"], "pt");
    let m = r.tensor("backbone.0.bn.running_mean").unwrap();
    assert_eq!(&*m.to_f32().unwrap(), &[0.5, -1.5]);
    let t = r.tensor("backbone.0.bn.num_batches_tracked").unwrap();
    assert_eq!((t.dtype(), t.shape()), (DType::I64, &[][..]));
    assert_eq!(t.bytes(), 12i64.to_le_bytes());
    // Trailing spaces after the JSON are allowed.
    let padded = file(&format!("{json}    "), &data);
    assert!(SafetensorsReader::parse(&padded).is_ok());
}

#[test]
fn save_writes_atomically() {
    let dir = std::env::temp_dir().join(format!("st-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let ts = tensors();
    let views: Vec<_> = ts.iter().map(|t| t.view()).collect();
    save(&path, &views, &BTreeMap::new()).unwrap();
    let bytes = AlignedBytes::read(&path).unwrap();
    let r = SafetensorsReader::parse(bytes.as_bytes()).unwrap();
    assert_eq!(r.tensors().count(), ts.len());
    let e = save(dir.join("no/such/dir/x"), &views, &BTreeMap::new()).unwrap_err();
    assert!(e.to_string().starts_with("cannot access `"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn writer_refuses_duplicate_and_reserved_names() {
    let a = Tensor::from_f32("a", vec![1], &[1.0]).unwrap();
    let m = Tensor::from_f32("__metadata__", vec![1], &[1.0]).unwrap();
    assert_eq!(
        to_bytes(&[a.view(), a.view()], &BTreeMap::new())
            .unwrap_err()
            .to_string(),
        "the name `a` appears twice in the header: names must be unique"
    );
    assert!(to_bytes(&[m.view()], &BTreeMap::new())
        .unwrap_err()
        .to_string()
        .contains("a tensor cannot be named `__metadata__`"));
}

#[test]
fn truncated_at_every_byte() {
    let ts = tensors();
    let views: Vec<_> = ts.iter().map(|t| t.view()).collect();
    let bytes = to_bytes(&views, &BTreeMap::new()).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    for cut in 0..bytes.len() {
        let msg = err(&bytes[..cut]);
        let expected = if cut < 8 {
            "too short for a safetensors header length"
        } else if cut < 8 + n {
            "the file is truncated"
        } else {
            "is past the end of the data"
        };
        assert!(msg.contains(expected), "cut at {cut}: {msg}");
    }
}

#[test]
fn broken_headers() {
    let f32x2 = [0u8; 8];
    let ok = r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}"#;
    assert!(SafetensorsReader::parse(&file(ok, &f32x2)).is_ok());

    let mut huge = u64::MAX.to_le_bytes().to_vec();
    huge.extend_from_slice(b"{}");
    assert_eq!(
        err(&huge),
        "the header length field says 18446744073709551615 bytes, more than the 100 MB limit: \
         this is not a safetensors file or it is corrupt"
    );
    let mut past = 1000u64.to_le_bytes().to_vec();
    past.extend_from_slice(b"{}");
    assert_eq!(
        err(&past),
        "the header length field says 1000 bytes but only 2 follow it: the file is truncated"
    );
    assert_eq!(
        err(&file("[1,2]", &[])),
        "the header starts with byte 0x5b, not `{`: this is not a safetensors file"
    );
    let cases: &[(&str, &[u8], &str)] = &[
        (r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}"#, &f32x2,
            "the header is not valid safetensors JSON: EOF while parsing"),
        (r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8],"extra":1}}"#, &f32x2,
            "unknown field `extra`"),
        (r#"{"a":{"dtype":"F32","shape":[2]}}"#, &f32x2, "missing field `data_offsets`"),
        (r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"a":{"dtype":"F32","shape":[0],"data_offsets":[8,8]}}"#,
            &f32x2, "the name `a` appears twice in the header: names must be unique"),
        (r#"{"__metadata__":{"k":"v","k":"w"}}"#, &[], "the name `k` appears twice"),
        (r#"{"__metadata__":{"k":1}}"#, &[], "invalid type: integer `1`, expected a string"),
        (r#"{"a":{"dtype":"F64","shape":[1],"data_offsets":[0,8]}}"#, &f32x2,
            "tensor `a` has dtype F64, which anchordist does not read (it reads F32, F16, BF16, \
             U8, U64 and I64): convert the tensor before exporting it"),
        (r#"{"a":{"dtype":"F33","shape":[1],"data_offsets":[0,8]}}"#, &f32x2,
            "tensor `a` has dtype \"F33\", which is not a safetensors dtype"),
        (r#"{"a":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}}"#, &f32x2,
            "tensor `a`: shape [3] of F32 needs 12 bytes, but data_offsets give 8"),
        (r#"{"a":{"dtype":"F32","shape":[18446744073709551615,2],"data_offsets":[0,8]}}"#, &f32x2,
            "needs more bytes, but data_offsets give 8"),
        (r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[8,0]}}"#, &f32x2,
            "tensor `a`: data_offsets [8, 0] end before they begin"),
        (r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}}"#, &f32x2,
            "tensor `a`: data range 4..12 is past the end of the data (8 bytes): the file is truncated"),
        (r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[18446744073709551615,18446744073709551615]}}"#, &f32x2,
            "is past the end of the data"),
        (r#"{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}}"#,
            &f32x2, "tensors `a` and `b` overlap at data bytes 4..8"),
        (r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}}"#, &f32x2,
            "data bytes 0..4 belong to no tensor: the file is corrupt or was appended to"),
        (r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#, &f32x2,
            "data bytes 4..8 belong to no tensor"),
        (r#"{"a":{"dtype":"F32","shape":[-1],"data_offsets":[0,4]}}"#, &f32x2,
            "the header is not valid safetensors JSON: invalid value"),
    ];
    for (json, data, expected) in cases {
        let msg = err(&file(json, data));
        assert!(msg.contains(expected), "{json}: {msg:?} lacks {expected:?}");
    }
}

#[test]
fn deeply_nested_json_is_an_error_not_a_stack_overflow() {
    let json = format!("{{\"a\":{}{}}}", "[".repeat(100_000), "]".repeat(100_000));
    assert!(err(&file(&json, &[])).contains("not valid safetensors JSON"));
    let json = format!(
        "{{\"__metadata__\":{}{}}}",
        "{\"a\":".repeat(50_000),
        "}".repeat(50_000)
    );
    assert!(err(&file(&json, &[])).contains("not valid safetensors JSON"));
}

/// `tests/data/reference.safetensors` was written by Hugging Face's `safetensors` 0.8.0
/// (`safetensors.numpy.save_file`); that library also read this crate's seed file
/// `fuzz/corpus/safetensors/seed-model` back with the same values.
#[test]
fn reads_a_file_written_by_the_reference_library() {
    let bytes = include_bytes!("data/reference.safetensors");
    let r = SafetensorsReader::parse(bytes).unwrap();
    assert_eq!(r.metadata()["format"], "np");
    let w = r.tensor("backbone.0.conv.weight").unwrap();
    assert_eq!(w.shape(), &[3, 2, 1, 2]);
    let expected: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 1.0).collect();
    assert_eq!(&*w.to_f32().unwrap(), &expected[..]);
    let v = r.tensor("backbone.0.bn.running_var").unwrap();
    assert_eq!(
        (v.dtype(), &*v.to_f32().unwrap()),
        (DType::F16, &[1.0, 0.5, 0.25][..])
    );
    let n = r.tensor("backbone.0.bn.num_batches_tracked").unwrap();
    assert_eq!(
        (n.shape(), n.bytes()),
        (&[][..], &1234i64.to_le_bytes()[..])
    );
    assert_eq!(r.tensor("counts").unwrap().as_u8().unwrap(), [1, 2, 3]);
    assert_eq!(
        &*r.tensor("head.0.conv.bias").unwrap().to_f32().unwrap(),
        &[7.0]
    );
    // Our writer lays the file out as the reference writer does.
    let views: Vec<_> = r.tensors().collect();
    let ours = to_bytes(&views, r.metadata()).unwrap();
    assert_eq!(
        String::from_utf8_lossy(&ours[8..]),
        String::from_utf8_lossy(&bytes[8..])
    );
    assert_eq!(&ours[..], &bytes[..]);
}
