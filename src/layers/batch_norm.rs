//! Batch normalisation over the channels of a convolution's output.
//! Shapes: `[n, c, h, w]` -> `[n, c, h, w]`; gamma, beta and the running statistics `[c]`.

use super::{expect_same, shape_error, Mode};
use crate::tensor::{Shape, ShapeError, Tensor};
use anchordist_kernels::batch_norm::{self as bn, BnParams, BnShape};
use anchordist_kernels::Par;

/// PyTorch's default: `running = (1 - momentum) running + momentum batch`.
pub const DEFAULT_MOMENTUM: f32 = 0.1;
/// Added to the variance before its square root.
pub const DEFAULT_EPS: f32 = 1e-5;

/// Batch norm's parameters, running statistics, gradients and training caches.
#[derive(Debug, Clone)]
pub struct BatchNorm {
    /// Scale per channel.
    pub gamma: Vec<f32>,
    /// Shift per channel.
    pub beta: Vec<f32>,
    /// Running mean, used at inference.
    pub running_mean: Vec<f32>,
    /// Running (unbiased) variance, used at inference.
    pub running_var: Vec<f32>,
    /// Weight of the new batch in the running statistics.
    pub momentum: f32,
    /// Added to the variance.
    pub eps: f32,
    /// Gradient of `gamma`.
    pub grad_gamma: Vec<f32>,
    /// Gradient of `beta`.
    pub grad_beta: Vec<f32>,
    /// Cached by a training forward: its input's shape.
    train_shape: Option<Shape>,
    /// Cached by a training forward: `1 / sqrt(var + eps)` per channel.
    inv_std: Vec<f32>,
    /// Cached by a training forward: `-mean / sqrt(var + eps)` per channel, so that backward
    /// recomputes the normalised input `x inv_std + shift` from the input.
    shift: Vec<f32>,
}

impl BatchNorm {
    /// The identity at initialisation: gamma 1, beta 0, running mean 0 and variance 1.
    pub fn new(channels: usize) -> Self {
        Self {
            gamma: vec![1.0; channels],
            beta: vec![0.0; channels],
            running_mean: vec![0.0; channels],
            running_var: vec![1.0; channels],
            momentum: DEFAULT_MOMENTUM,
            eps: DEFAULT_EPS,
            grad_gamma: vec![0.0; channels],
            grad_beta: vec![0.0; channels],
            train_shape: None,
            inv_std: vec![0.0; channels],
            shift: vec![0.0; channels],
        }
    }

    /// Channels normalised.
    pub fn channels(&self) -> usize {
        self.gamma.len()
    }

    /// The kernel-side parameters.
    pub fn params(&self) -> BnParams<'_> {
        BnParams {
            gamma: &self.gamma,
            beta: &self.beta,
            eps: self.eps,
        }
    }

    fn shape(&self, x: Shape) -> Result<BnShape, ShapeError> {
        if x[1] != self.channels() {
            let expected = format!("[n, {}, h, w]", self.channels());
            return Err(shape_error("batch norm input", expected, x));
        }
        Ok(BnShape {
            batch: x[0],
            channels: x[1],
            plane: x[2] * x[3],
        })
    }

    /// Normalises `x` into `y`: with the batch's statistics (caching what backward needs and
    /// updating the running statistics) in training, with the running ones at inference; with
    /// a `leaky_slope`, the leaky ReLU of that (in training, in the same pass).
    pub fn forward(
        &mut self,
        par: Par,
        mode: Mode,
        x: &Tensor,
        y: &mut Tensor,
        leaky_slope: Option<f32>,
    ) -> Result<(), ShapeError> {
        let s = self.shape(x.shape())?;
        y.resize(x.shape());
        match mode {
            Mode::Train => {
                self.train_shape = Some(x.shape());
                let p = BnParams {
                    gamma: &self.gamma,
                    beta: &self.beta,
                    eps: self.eps,
                };
                bn::train_forward(
                    par,
                    &s,
                    x.data(),
                    &p,
                    self.momentum,
                    &mut self.running_mean,
                    &mut self.running_var,
                    &mut self.inv_std,
                    &mut self.shift,
                    leaky_slope,
                    y.data_mut(),
                );
            }
            Mode::Inference => {
                bn::inference_forward(
                    par,
                    &s,
                    x.data(),
                    &self.params(),
                    &self.running_mean,
                    &self.running_var,
                    y.data_mut(),
                );
                if let Some(slope) = leaky_slope {
                    anchordist_kernels::activation::leaky_in_place(par, y.data_mut(), slope);
                }
            }
        }
        Ok(())
    }

    /// The mean and the (biased) variance per channel of the batch that the last training
    /// forward normalised, or `None` before any.
    pub fn batch_statistics(&self) -> Option<(Vec<f32>, Vec<f32>)> {
        self.train_shape?;
        let mean = self.shift.iter().zip(&self.inv_std).map(|(s, i)| -s / i);
        let var = self
            .inv_std
            .iter()
            .map(|i| (1.0 / (i * i) - self.eps).max(0.0));
        Some((mean.collect(), var.collect()))
    }

    /// Adds the gradients of gamma and beta, and writes the input's into `dx` (resized to
    /// the input's shape: no clearing needed), for the last training forward, whose input was
    /// `x`. With a `leaky_slope`, that forward fused the leaky ReLU in, and `dy` is the
    /// gradient of the activation's output.
    pub fn backward(
        &mut self,
        par: Par,
        x: &Tensor,
        dy: &Tensor,
        leaky_slope: Option<f32>,
        dx: &mut Tensor,
    ) -> Result<(), ShapeError> {
        let s = self.shape(dy.shape())?;
        let Some(train_shape) = self.train_shape else {
            return Err(ShapeError {
                what: "batch norm backward".into(),
                expected: "a training forward first".into(),
                got: "none".into(),
            });
        };
        let what = "batch norm output gradient (against the cached forward)";
        expect_same(what, train_shape, dy.shape())?;
        expect_same(
            "batch norm input (against the cached forward)",
            train_shape,
            x.shape(),
        )?;
        dx.resize(dy.shape());
        let p = BnParams {
            gamma: &self.gamma,
            beta: &self.beta,
            eps: self.eps,
        };
        bn::backward(
            par,
            &s,
            dy.data(),
            leaky_slope,
            x.data(),
            (&self.inv_std, &self.shift),
            &p,
            (dx.data_mut(), false),
            &mut self.grad_gamma,
            &mut self.grad_beta,
        );
        Ok(())
    }
}
