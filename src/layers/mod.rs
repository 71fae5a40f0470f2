//! The layers a network is assembled from, one file each, forward and backward side by side.
//!
//! A layer owns its parameters, their gradients and the activations its backward needs (in
//! named fields); the network owns each layer's output and output gradient and hands them in.
//! Every entry point checks shapes and answers a [`ShapeError`] rather than panicking.
//! Backward passes *add* into the input gradient, as the kernels do, so that a tensor read by
//! several layers (a route) gathers every contribution.

pub mod activation;
pub mod batch_norm;
pub mod conv;
pub mod conv_block;
pub mod global_avg_pool;
pub mod max_pool;
pub mod reorg;
pub mod route;
pub mod softmax;

pub use activation::Activation;
pub use batch_norm::BatchNorm;
pub use conv::Conv;
pub use conv_block::ConvBlock;
pub use global_avg_pool::GlobalAvgPool;
pub use max_pool::MaxPool;
pub use reorg::Reorg;
pub use route::Route;
pub use softmax::Softmax;

use crate::tensor::{shape_string, Shape, ShapeError};

/// Whether a forward pass trains (batch statistics; caches what backward needs) or infers
/// (running statistics, batch norm folded into the convolutions, nothing cached).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Training: batch-norm batch statistics, activations cached for backward.
    Train,
    /// Inference: running statistics folded into the convolution weights.
    Inference,
}

/// A parameter tensor, or a state tensor such as batch norm's running mean, by name.
#[derive(Debug)]
pub struct NamedTensor<'a> {
    /// PyTorch-style name, e.g. `backbone.3.bn.running_mean`.
    pub name: String,
    /// Shape, outermost dimension first.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub values: &'a [f32],
}

/// A mutable view of a named tensor, for loading weights.
#[derive(Debug)]
pub struct NamedTensorMut<'a> {
    /// PyTorch-style name, e.g. `backbone.3.conv.weight`.
    pub name: String,
    /// Shape, outermost dimension first.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub values: &'a mut [f32],
}

/// A trainable parameter and its accumulated gradient, for an optimiser.
#[derive(Debug)]
pub struct Parameter<'a> {
    /// PyTorch-style name.
    pub name: String,
    /// Values, updated in place.
    pub values: &'a mut [f32],
    /// The gradient accumulated since it was last zeroed.
    pub grad: &'a [f32],
}

/// A [`ShapeError`] for a layer that got a shape it cannot take.
pub(crate) fn shape_error(what: &str, expected: impl Into<String>, got: Shape) -> ShapeError {
    ShapeError {
        what: what.to_string(),
        expected: expected.into(),
        got: shape_string(got),
    }
}

/// Fails unless `got` equals `expected`, naming `what`.
pub(crate) fn expect_same(what: &str, expected: Shape, got: Shape) -> Result<(), ShapeError> {
    if expected == got {
        Ok(())
    } else {
        Err(shape_error(what, shape_string(expected), got))
    }
}
