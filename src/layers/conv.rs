//! 2D convolution by im2col + GEMM.
//! Shapes: `[n, channels, h, w]` -> `[n, filters, (h + 2 pad - size) / stride + 1, ...]`,
//! weights `[filters, channels, size, size]`, bias `[filters]`.

use std::collections::TryReserveError;

use super::{expect_same, shape_error};
use crate::rng::Rng;
use crate::tensor::{Shape, ShapeError, Tensor};
use anchordist_kernels::aligned::AlignedVec;
use anchordist_kernels::conv;
use anchordist_kernels::direct;
use anchordist_kernels::im2col::ConvGeometry;
use anchordist_kernels::packed::{Epilogue, PackedMatrix};
use anchordist_kernels::winograd::{self, TransformedWeights};
use anchordist_kernels::Par;

/// A convolution's parameters and their gradients.
#[derive(Debug, Clone)]
pub struct Conv {
    /// Input channels.
    pub channels: usize,
    /// Output channels.
    pub filters: usize,
    /// Kernel size (square).
    pub size: usize,
    /// Step between windows.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
    /// `[filters][channels][size][size]`.
    pub weights: Vec<f32>,
    /// One per filter, or none (when batch norm follows, its shift plays the part).
    pub bias: Option<Vec<f32>>,
    /// Gradient of `weights`, accumulated by [`Conv::backward`]; empty until the first
    /// backward or [`Conv::allocate_grads`], so that a network used only for inference does
    /// not hold a second copy of its weights.
    pub grad_weights: Vec<f32>,
    /// Gradient of `bias`.
    pub grad_bias: Option<Vec<f32>>,
}

impl Conv {
    /// A convolution with He-normal weights (`std = sqrt(2 / fan_in)`, right for leaky ReLU)
    /// scaled by `gain`, and zero bias when it has one. Fails, instead of aborting, when the
    /// weights cannot be allocated (their count comes from a configuration).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        channels: usize,
        filters: usize,
        size: usize,
        stride: usize,
        pad: usize,
        with_bias: bool,
        gain: f32,
        rng: &mut Rng,
    ) -> Result<Self, TryReserveError> {
        let fan_in = channels * size * size;
        let std = gain * (2.0 / fan_in.max(1) as f64).sqrt() as f32;
        let mut weights: Vec<f32> = Vec::new();
        weights.try_reserve_exact(filters * fan_in)?;
        weights.extend((0..filters * fan_in).map(|_| rng.normal() as f32 * std));
        Ok(Self {
            channels,
            filters,
            size,
            stride,
            pad,
            grad_weights: Vec::new(),
            weights,
            bias: with_bias.then(|| vec![0.0; filters]),
            grad_bias: with_bias.then(|| vec![0.0; filters]),
        })
    }

    /// Makes `grad_weights` as long as `weights` (zero) if it is not.
    pub fn allocate_grads(&mut self) {
        if self.grad_weights.len() != self.weights.len() {
            self.grad_weights.clear();
            self.grad_weights.resize(self.weights.len(), 0.0);
        }
    }

    /// Darknet-style name, e.g. `conv3x3/1-64`.
    pub fn describe(&self) -> String {
        format!("conv{0}x{0}/{1}-{2}", self.size, self.stride, self.filters)
    }

    /// The kernel geometry for one input image of `input`'s shape.
    pub fn geometry(&self, input: Shape) -> Result<ConvGeometry, ShapeError> {
        let g = ConvGeometry {
            channels: self.channels,
            height: input[2],
            width: input[3],
            kernel: self.size,
            stride: self.stride,
            pad: self.pad,
        };
        if input[1] != self.channels || !g.is_valid() || input[0] == 0 {
            let what = format!("{} input", self.describe());
            return Err(shape_error(
                &what,
                format!(
                    "[n >= 1, {}, h, w] with h, w + 2*{} >= {}",
                    self.channels, self.pad, self.size
                ),
                input,
            ));
        }
        Ok(g)
    }

    /// The output shape for an input shape.
    pub fn output_shape(&self, input: Shape) -> Result<Shape, ShapeError> {
        let g = self.geometry(input)?;
        Ok([input[0], self.filters, g.out_h(), g.out_w()])
    }

    /// The workspace [`Conv::forward`] and [`Conv::backward`] need, in values.
    pub fn workspace_len(&self, input: Shape) -> Result<usize, ShapeError> {
        let g = self.geometry(input)?;
        let backward = conv::backward_workspace_len(&g, input[0], self.filters);
        Ok(conv::workspace_len(&g, input[0], self.filters).max(backward))
    }

    /// FLOPs of one forward (two per multiply-add).
    pub fn forward_flops(&self, input: Shape) -> Result<f64, ShapeError> {
        Ok(conv::forward_flops(
            &self.geometry(input)?,
            input[0],
            self.filters,
        ))
    }

    /// The geometry of `x`, with `y` shaped for the output.
    fn shape_output(&self, x: &Tensor, y: &mut Tensor) -> Result<ConvGeometry, ShapeError> {
        let g = self.geometry(x.shape())?;
        y.resize(self.output_shape(x.shape())?);
        Ok(g)
    }

    /// [`Conv::shape_output`], with `workspace` grown to `workspace_len` of the geometry
    /// (only on first use of a shape).
    fn prepare(
        &self,
        x: &Tensor,
        y: &mut Tensor,
        workspace: &mut AlignedVec,
        workspace_len: impl Fn(&ConvGeometry) -> usize,
    ) -> Result<ConvGeometry, ShapeError> {
        let g = self.shape_output(x, y)?;
        let need = workspace_len(&g);
        if workspace.len() < need {
            workspace.resize(need, 0.0);
        }
        Ok(g)
    }

    /// `y = w * x + bias`, with `weights` and `bias` given so that the block can pass folded
    /// ones. `workspace` grows to what the shape needs on first use.
    pub(crate) fn forward_with(
        &self,
        par: Par,
        weights: &[f32],
        bias: Option<&[f32]>,
        x: &Tensor,
        y: &mut Tensor,
        workspace: &mut AlignedVec,
    ) -> Result<(), ShapeError> {
        let (n, filters) = (x.n(), self.filters);
        let g = self.prepare(x, y, workspace, |g| conv::workspace_len(g, n, filters))?;
        conv::forward(
            par,
            &g,
            x.n(),
            self.filters,
            x.data(),
            weights,
            bias,
            y.data_mut(),
            workspace,
        );
        Ok(())
    }

    /// `y = leaky(w * x + bias)` (no leaky ReLU without a slope) with the weights packed
    /// once by [`PackedMatrix::pack`]; needs [`anchordist_kernels::packed::available`]. No workspace:
    /// the column matrix is read from `x` as the product packs it.
    pub(crate) fn forward_packed(
        &self,
        par: Par,
        weights: &PackedMatrix,
        bias: Option<&[f32]>,
        leaky_slope: Option<f32>,
        x: &Tensor,
        y: &mut Tensor,
    ) -> Result<(), ShapeError> {
        let g = self.shape_output(x, y)?;
        conv::forward_packed(
            par,
            &g,
            x.n(),
            weights,
            bias,
            leaky_slope,
            x.data(),
            y.data_mut(),
        );
        Ok(())
    }

    /// `y = leaky(w * x + bias)` (no leaky ReLU without a slope) by the direct path, with
    /// `weights` and `bias` given so that the block can pass folded ones; needs a geometry it
    /// [`direct::suits`].
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward_direct(
        &self,
        par: Par,
        weights: &[f32],
        bias: Option<&[f32]>,
        leaky_slope: Option<f32>,
        x: &Tensor,
        y: &mut Tensor,
        workspace: &mut AlignedVec,
    ) -> Result<(), ShapeError> {
        let (n, filters) = (x.n(), self.filters);
        let g = self.prepare(x, y, workspace, |g| direct::workspace_len(g, n, filters))?;
        let epilogue = Epilogue {
            accumulate: false,
            bias,
            leaky_slope,
        };
        let (x, y) = (x.data(), y.data_mut());
        direct::forward(par, &g, n, filters, x, weights, epilogue, y, workspace);
        Ok(())
    }

    /// `y = w * x + bias` by Winograd's algorithm in the variant of `transformed`, the weights
    /// through [`TransformedWeights`]; the geometry must be 3x3, stride 1, padding 1.
    pub(crate) fn forward_winograd(
        &self,
        par: Par,
        transformed: &TransformedWeights,
        bias: Option<&[f32]>,
        x: &Tensor,
        y: &mut Tensor,
        workspace: &mut AlignedVec,
    ) -> Result<(), ShapeError> {
        let filters = self.filters;
        let variant = transformed.variant();
        let g = self.prepare(x, y, workspace, |g| {
            winograd::workspace_len(g, filters, variant)
        })?;
        debug_assert!(winograd::applies(&g), "{g:?}");
        winograd::forward(
            par,
            &g,
            x.n(),
            self.filters,
            x.data(),
            transformed,
            bias,
            y.data_mut(),
            workspace,
        );
        Ok(())
    }

    /// `y = w * x + bias`.
    pub fn forward(
        &self,
        par: Par,
        x: &Tensor,
        y: &mut Tensor,
        workspace: &mut AlignedVec,
    ) -> Result<(), ShapeError> {
        self.forward_with(par, &self.weights, self.bias.as_deref(), x, y, workspace)
    }

    /// Adds the gradients of the weights and bias, and of the input into `dx` when given,
    /// from the output gradient `dy` and the forward's input `x`.
    pub fn backward(
        &mut self,
        par: Par,
        x: &Tensor,
        dy: &Tensor,
        dx: Option<&mut Tensor>,
        workspace: &mut AlignedVec,
    ) -> Result<(), ShapeError> {
        let g = self.geometry(x.shape())?;
        let what = format!("{} output gradient", self.describe());
        expect_same(&what, self.output_shape(x.shape())?, dy.shape())?;
        let dx = match dx {
            Some(dx) => {
                let what = format!("{} input gradient", self.describe());
                expect_same(&what, x.shape(), dx.shape())?;
                Some(dx.data_mut())
            }
            None => None,
        };
        let need = conv::backward_workspace_len(&g, x.n(), self.filters);
        if workspace.len() < need {
            workspace.resize(need, 0.0);
        }
        self.allocate_grads();
        conv::backward(
            par,
            &g,
            x.n(),
            self.filters,
            x.data(),
            &self.weights,
            dy.data(),
            dx,
            &mut self.grad_weights,
            self.grad_bias.as_deref_mut(),
            workspace,
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_channel_count_is_an_error_naming_both_shapes() {
        let conv = Conv::new(3, 8, 3, 1, 1, true, 1.0, &mut Rng::new(1)).unwrap();
        let x = Tensor::zeros([1, 4, 8, 8]);
        let mut y = Tensor::default();
        let e = conv
            .forward(Par::Seq, &x, &mut y, &mut AlignedVec::new())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("conv3x3/1-8") && e.contains("[1, 4, 8, 8]") && e.contains(", 3,"),
            "{e}"
        );
    }

    #[test]
    fn wrong_gradient_shape_is_an_error() {
        let mut conv = Conv::new(2, 4, 1, 1, 0, false, 1.0, &mut Rng::new(1)).unwrap();
        let x = Tensor::zeros([2, 2, 5, 5]);
        let dy = Tensor::zeros([2, 4, 5, 4]);
        let e = conv
            .backward(Par::Seq, &x, &dy, None, &mut AlignedVec::new())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("[2, 4, 5, 5]") && e.contains("[2, 4, 5, 4]"),
            "{e}"
        );
    }
}
