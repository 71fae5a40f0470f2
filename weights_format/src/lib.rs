//! Weight files for anchordist: our own `.adw` container, Darknet `.weights`, safetensors and
//! ONNX (written only).
//! Knows no numerics and nothing of the engine: it reads and writes named tensors of bytes,
//! checking every input as untrusted.
//!
//! - [`WeightFile`] is a whole `.adw` file in memory (configuration text, anchors, typed
//!   metadata, tensors); [`AdwReader`] is a checked, zero-copy view of one, and [`AdwFile`]
//!   reads one from a path header first, so that what the header declares can be checked
//!   before the body is read. The byte layout is specified in `FORMAT.md` beside this crate's
//!   `Cargo.toml`.
//! - [`DarknetWeights`] reads Darknet's header and hands out its float stream.
//! - [`safetensors`] reads and writes the safetensors format.
//! - [`onnx`] writes ONNX model files (a hand-written protobuf encoder of the few messages
//!   a graph of dense tensors needs).
//! - [`check_finite`] finds the first NaN or infinity, by tensor name and index.
//! - [`write_atomic`] replaces a file so that readers never see it half-written.
//! - [`checkpoint`] names the training state that a checkpoint keeps in an `.adw` file.
//! - [`fuzz`] holds the fuzzing entry points, which ordinary tests also run.
//!
//! Reading a model from a path without copying its tensors, then a Darknet file:
//!
//! ```
//! use anchordist_weights::{AdwReader, AlignedBytes, DarknetWeights, Tensor, WeightFile};
//! # let dir = std::env::temp_dir().join(format!("wf-doc-{}", std::process::id()));
//! # std::fs::create_dir_all(&dir).unwrap();
//! # let path = dir.join("model.adw");
//! let mut model = WeightFile::new("[net]\n");
//! model.tensors.push(Tensor::from_f32("backbone.0.conv.bias", vec![2], &[0.5, 1.5]).unwrap());
//! model.save(&path).unwrap(); // atomic: temporary file, fsync, rename, fsync of the directory
//!
//! let bytes = AlignedBytes::read(&path).unwrap(); // 8-byte aligned, so F32 data is viewed in place
//! let file = AdwReader::parse(bytes.as_bytes()).unwrap(); // every check happens here
//! file.check_finite().unwrap();
//! let bias = file.tensor("backbone.0.conv.bias").unwrap().to_f32().unwrap();
//! assert!(matches!(bias, std::borrow::Cow::Borrowed(&[0.5, 1.5])));
//!
//! let dn = anchordist_weights::darknet::to_bytes(
//!     &anchordist_weights::DarknetHeader { major: 0, minor: 2, revision: 0, seen: 0 },
//!     &[1.0, 2.0, 3.0],
//! ).unwrap();
//! let mut weights = DarknetWeights::parse(&dn).unwrap();
//! assert_eq!(weights.take(1).unwrap(), [1.0]); // sizes come from the .cfg, in its order
//! let mut kernel = [0.0f32; 2];
//! weights.read_into(&mut kernel).unwrap();
//! weights.finish().unwrap(); // errors if floats are left over: the .cfg does not match
//! # std::fs::remove_dir_all(&dir).unwrap();
//! ```
//!
//! No input makes a reader panic, loop or allocate more than a small multiple of the input's
//! size: every count, length, offset and shape is checked against the bytes that are there
//! before anything is reserved or sliced.

// Every public item is documented; CI (clippy with -D warnings) keeps it so.
#![warn(missing_docs)]

mod adw;
pub mod checkpoint;
mod crc32c;
mod cursor;
pub mod darknet;
mod file;
pub mod floats;
pub mod fuzz;
pub mod onnx;
pub mod safetensors;
mod tensor;

pub use adw::{
    AdwError, AdwHeader, AdwReader, Anchor, MetaRef, MetaValue, TableEntry, WeightFile, ALIGNMENT,
    FORMAT_VERSION, MAGIC,
};
pub use crc32c::crc32c;
pub use darknet::{DarknetError, DarknetHeader, DarknetWeights};
pub use file::{write_atomic, AdwFile, AlignedBytes};
pub use safetensors::{SafetensorsError, SafetensorsReader};
pub use tensor::{check_finite, DType, NonFinite, ShapeMismatch, Tensor, TensorError, TensorView};
