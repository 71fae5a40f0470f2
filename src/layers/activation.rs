//! Activations after a convolution: Darknet's leaky ReLU (slope 0.1), or none.
//! Shapes: any `[n, c, h, w]` in, the same out, in place.

use crate::tensor::Tensor;
use anchordist_kernels::activation::{leaky_backward, leaky_in_place, LEAKY_SLOPE};
use anchordist_kernels::Par;

/// The nonlinearity applied to a convolution's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `max(x, 0.1 x)`.
    Leaky,
    /// The identity (the head's last convolution).
    Linear,
}

impl Activation {
    /// Darknet's name for it in a `.cfg` file.
    pub fn darknet_name(self) -> &'static str {
        match self {
            Activation::Leaky => "leaky",
            Activation::Linear => "linear",
        }
    }

    /// The leaky ReLU's slope, for kernels that fuse it; `None` for the identity.
    pub fn leaky_slope(self) -> Option<f32> {
        (self == Activation::Leaky).then_some(LEAKY_SLOPE)
    }

    /// Applies the activation to `y` in place.
    pub fn forward_in_place(self, par: Par, y: &mut Tensor) {
        if self == Activation::Leaky {
            leaky_in_place(par, y.data_mut(), LEAKY_SLOPE);
        }
    }

    /// Adds the gradient with respect to the activation's input into `dx`, given its output
    /// `y`. Leaky ReLU keeps the sign of its input, so the output alone tells which slope
    /// applied, and the input need not be kept.
    pub fn backward(self, par: Par, y: &Tensor, dy: &Tensor, dx: &mut Tensor) {
        match self {
            Activation::Leaky => {
                leaky_backward(par, y.data(), dy.data(), dx.data_mut(), LEAKY_SLOPE)
            }
            Activation::Linear => dx
                .data_mut()
                .iter_mut()
                .zip(dy.data())
                .for_each(|(d, &g)| *d += g),
        }
    }
}
