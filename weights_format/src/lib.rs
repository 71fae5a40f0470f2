//! Weight files for anchordist: our own `.adw` container, Darknet `.weights` and safetensors.
//! Knows no numerics and nothing of the engine: it reads and writes named tensors of bytes,
//! checking every input as untrusted.
//!
//! - [`WeightFile`] is a whole `.adw` file in memory (configuration text, anchors, typed
//!   metadata, tensors); [`AdwReader`] is a checked, zero-copy view of one. The byte layout is
//!   specified in `FORMAT.md` beside this crate's `Cargo.toml`.
//! - [`DarknetWeights`] reads Darknet's header and hands out its float stream.
//! - [`safetensors`] reads and writes the safetensors format.
//! - [`check_finite`] finds the first NaN or infinity, by tensor name and index.
//! - [`write_atomic`] replaces a file so that readers never see it half-written.
//! - [`checkpoint`] names the training state that a checkpoint keeps in an `.adw` file.
//! - [`fuzz`] holds the fuzzing entry points, which ordinary tests also run.
//!
//! No input makes a reader panic, loop or allocate more than a small multiple of the input's
//! size: every count, length, offset and shape is checked against the bytes that are there
//! before anything is reserved or sliced.

mod adw;
pub mod checkpoint;
mod crc32c;
mod cursor;
pub mod darknet;
mod file;
pub mod floats;
pub mod fuzz;
pub mod safetensors;
mod tensor;

pub use adw::{
    AdwError, AdwReader, Anchor, MetaRef, MetaValue, WeightFile, ALIGNMENT, FORMAT_VERSION, MAGIC,
};
pub use crc32c::crc32c;
pub use darknet::{DarknetError, DarknetHeader, DarknetWeights};
pub use file::{write_atomic, AlignedBytes};
pub use safetensors::{SafetensorsError, SafetensorsReader};
pub use tensor::{check_finite, DType, NonFinite, Tensor, TensorError, TensorView};
