//! Files made to exhaust memory or to break a reader, shared by the hostile-input tests of the
//! binary, the library and the C ABI (included by path; it needs only `weights_format`).

#![allow(dead_code)] // each test binary uses the part it needs

use std::path::{Path, PathBuf};

use anchordist_weights::WeightFile;

/// The committed 416x128 detector, relative to the repository root.
pub const COMMITTED_MODEL: &str = "models/synth-car-k5-mult0.25-416x128.adw";

/// A PNG that is only a signature and a header announcing `width` x `height`: decoding it would
/// fail (or allocate for the announced size), so an error about the size proves that the
/// header alone was read.
pub fn png_header_only(width: u32, height: u32) -> Vec<u8> {
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= b as u32;
            for _ in 0..8 {
                crc = if crc & 1 != 0 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }
    let mut chunk = b"IHDR".to_vec();
    chunk.extend_from_slice(&width.to_be_bytes());
    chunk.extend_from_slice(&height.to_be_bytes());
    chunk.extend_from_slice(&[8, 2, 0, 0, 0]); // 8-bit RGB, no interlace
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend_from_slice(&13u32.to_be_bytes());
    png.extend_from_slice(&chunk);
    png.extend_from_slice(&crc32(&chunk).to_be_bytes());
    // An empty IDAT and IEND: a well-formed file whose pixel data is missing.
    for name in [b"IDAT", b"IEND"] {
        png.extend_from_slice(&0u32.to_be_bytes());
        png.extend_from_slice(name);
        png.extend_from_slice(&crc32(name).to_be_bytes());
    }
    png
}

/// The model file `model` with `edit` applied to its configuration text, written to `out`
/// with its checksums by the crate's own writer.
pub fn edited_model(model: &Path, out: &Path, edit: impl FnOnce(&str) -> String) -> PathBuf {
    let mut file = WeightFile::load(model).unwrap();
    file.config_text = edit(&file.config_text);
    file.save(out).unwrap();
    out.to_path_buf()
}

/// The committed 416x128 detector's configuration text with its input size changed.
pub fn with_input_size(cfg: &str, width: usize, height: usize) -> String {
    assert!(cfg.contains("width=416\nheight=128\n"), "{cfg}");
    cfg.replacen(
        "width=416\nheight=128\n",
        &format!("width={width}\nheight={height}\n"),
        1,
    )
}

/// The shipped mult0.125 416x128 configuration `cfg` with its first two head layers widened
/// (28000 3x3 filters, then 6000 1x1): about 2.1e8 weights, within the limits on parameters
/// and on one inference, but a training state (gradients, Adam's moments, a checkpoint's
/// copies) beyond a 6 GiB address space.
pub fn heavy_head_cfg(cfg: &str) -> String {
    let (head0, head1) = (
        "# layer 23: head.0\n[convolutional]\nfilters=128\nsize=3\n",
        "# layer 24: head.1\n[convolutional]\nfilters=128\nsize=3\n",
    );
    assert!(cfg.contains(head0) && cfg.contains(head1), "{cfg}");
    cfg.replacen(head0, &head0.replace("filters=128", "filters=28000"), 1)
        .replacen(
            head1,
            &head1.replace("filters=128\nsize=3", "filters=6000\nsize=1"),
            1,
        )
}

/// A configuration of two convolutions whose second has `filters` filters over 32768
/// channels: `filters * 32768 + 884736` weights, tiny activations at 32x32.
pub fn wide_cfg(filters: usize) -> String {
    format!(
        "[net]\nwidth=32\nheight=32\nchannels=3\n\n\
         [convolutional]\nfilters=32768\nsize=3\npad=1\nactivation=leaky\n\n\
         [convolutional]\nfilters={filters}\nsize=1\nactivation=linear\n"
    )
}

/// A model file at `path` holding `cfg` and no tensors.
pub fn bare_model(path: &Path, cfg: &str) -> PathBuf {
    WeightFile::new(cfg).save(path).unwrap();
    path.to_path_buf()
}

/// A safetensors file whose header declares one f32 tensor of `shape` and holds no data.
pub fn safetensors_declaring(shape: &[u64]) -> Vec<u8> {
    let values = shape.iter().fold(1u64, |n, &d| n.saturating_mul(d));
    let dims: Vec<String> = shape.iter().map(u64::to_string).collect();
    let header = format!(
        r#"{{"backbone.0.conv.weight":{{"dtype":"F32","shape":[{}],"data_offsets":[0,{}]}}}}"#,
        dims.join(","),
        values.saturating_mul(4)
    );
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    bytes
}

/// `bytes` with every byte from `from` on (a quarter of them, spread out) inverted, so that
/// the checksums no longer match.
pub fn corrupted(bytes: &[u8], from: usize) -> Vec<u8> {
    let mut out = bytes.to_vec();
    for b in out.iter_mut().skip(from).step_by(4) {
        *b = !*b;
    }
    out
}

/// The bad models every hostile-input sweep feeds its readers, made in `dir` from the
/// `committed` model: one declaring an 8192x8192 input, one whose cfg declares more
/// parameters than its tensors hold (`undersized`), one whose cfg alone is too large, one cut
/// in half, one corrupted, and a 3 GiB sparse file (the model, then holes).
pub fn bad_models(committed: &Path, dir: &Path) -> Vec<PathBuf> {
    let bytes = std::fs::read(committed).unwrap();
    let truncated = dir.join("truncated.adw");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let corrupt = dir.join("corrupt.adw");
    std::fs::write(&corrupt, corrupted(&bytes, 4096)).unwrap();
    let sparse = dir.join("sparse.adw");
    std::fs::write(&sparse, &bytes).unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&sparse)
        .unwrap()
        .set_len(3 << 30)
        .unwrap();
    vec![
        edited_model(committed, &dir.join("huge-input.adw"), |cfg| {
            with_input_size(cfg, 8192, 8192)
        }),
        bare_model(&dir.join("undersized.adw"), &wide_cfg(3636)),
        bare_model(&dir.join("huge-cfg.adw"), &wide_cfg(8112)),
        truncated,
        corrupt,
        sparse,
    ]
}
