//! The anchordist weight container, Darknet and safetensors readers. Knows no numerics.
