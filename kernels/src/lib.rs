//! Numeric kernels on slices with explicit dimensions and strides: im2col, GEMM, convolution,
//! batch normalisation, activations, pooling, reorg. Each fast kernel sits beside a plain
//! reference (`reference` modules) that it is tested against. Knows nothing of layers or models.

pub mod peak;
