//! The anchordist weight container, Darknet and safetensors readers. Knows no numerics.

mod crc32c;
pub mod floats;

pub use crc32c::crc32c;
