//! Darknet's `[convolutional]` section: convolution, optional batch norm, activation.
//! Shapes: `[n, channels, h, w]` -> `[n, filters, h', w']` (see [`Conv`]).
//!
//! At inference the batch norm is folded into the convolution's weights and bias once (and
//! again only after the parameters change), and the activation runs in place on the output,
//! so one inference forward is one convolution and one pass over its output.

use super::{expect_same, Activation, BatchNorm, Conv, Mode};
use crate::tensor::{ShapeError, Tensor};
use kernels::batch_norm::fold_into_conv;
use kernels::Par;

/// A convolution with its normalisation and activation.
#[derive(Debug, Clone)]
pub struct ConvBlock {
    /// The convolution (without bias when batch norm follows).
    pub conv: Conv,
    /// Batch normalisation of the convolution's output, if any.
    pub batch_norm: Option<BatchNorm>,
    /// The activation applied last.
    pub activation: Activation,
    /// Cached by a training forward with batch norm: the convolution's output.
    conv_out: Tensor,
    /// Scratch of backward: the gradient before the activation.
    grad_pre_activation: Tensor,
    /// Scratch of backward with batch norm: the gradient of the convolution's output.
    grad_conv_out: Tensor,
    /// Batch norm folded into the weights, for inference.
    folded_weights: Vec<f32>,
    /// Batch norm folded into the bias, for inference.
    folded_bias: Vec<f32>,
    /// Whether the folded copies match the current parameters.
    folded_fresh: bool,
}

impl ConvBlock {
    /// Assembles a block.
    pub fn new(conv: Conv, batch_norm: Option<BatchNorm>, activation: Activation) -> Self {
        Self {
            conv,
            batch_norm,
            activation,
            conv_out: Tensor::default(),
            grad_pre_activation: Tensor::default(),
            grad_conv_out: Tensor::default(),
            folded_weights: Vec::new(),
            folded_bias: Vec::new(),
            folded_fresh: false,
        }
    }

    /// Darknet-style description, e.g. `conv3x3/1-64 bn leaky`.
    pub fn describe(&self) -> String {
        format!(
            "{}{} {}",
            self.conv.describe(),
            if self.batch_norm.is_some() { " bn" } else { "" },
            self.activation.darknet_name()
        )
    }

    /// Declares the parameters changed, so that the next inference forward folds them anew.
    pub fn parameters_changed(&mut self) {
        self.folded_fresh = false;
    }

    fn refold(&mut self) {
        let Some(bn) = &self.batch_norm else { return };
        self.folded_weights.clear();
        self.folded_weights.extend_from_slice(&self.conv.weights);
        self.folded_bias.clear();
        match &self.conv.bias {
            Some(bias) => self.folded_bias.extend_from_slice(bias),
            None => self.folded_bias.resize(self.conv.filters, 0.0),
        }
        fold_into_conv(
            &mut self.folded_weights,
            &mut self.folded_bias,
            &bn.params(),
            &bn.running_mean,
            &bn.running_var,
        );
        self.folded_fresh = true;
    }

    /// One forward. Training caches what [`ConvBlock::backward`] needs and updates batch
    /// norm's running statistics; inference uses the folded weights.
    pub fn forward(
        &mut self,
        par: Par,
        mode: Mode,
        x: &Tensor,
        y: &mut Tensor,
        workspace: &mut Vec<f32>,
    ) -> Result<(), ShapeError> {
        match (&mut self.batch_norm, mode) {
            (None, _) => self.conv.forward(par, x, y, workspace)?,
            (Some(bn), Mode::Train) => {
                self.conv.forward(par, x, &mut self.conv_out, workspace)?;
                bn.forward(par, Mode::Train, &self.conv_out, y)?;
                self.folded_fresh = false;
            }
            (Some(_), Mode::Inference) => {
                if !self.folded_fresh {
                    self.refold();
                }
                let (w, b) = (&self.folded_weights, &self.folded_bias);
                self.conv.forward_with(par, w, Some(b), x, y, workspace)?;
            }
        }
        self.activation.forward_in_place(par, y);
        Ok(())
    }

    /// Adds the parameter gradients, and the input gradient into `dx` when given, for the
    /// last training forward, whose input was `x` and output `y`.
    pub fn backward(
        &mut self,
        par: Par,
        x: &Tensor,
        y: &Tensor,
        dy: &Tensor,
        dx: Option<&mut Tensor>,
        workspace: &mut Vec<f32>,
    ) -> Result<(), ShapeError> {
        expect_same(
            &format!("{} output gradient", self.describe()),
            y.shape(),
            dy.shape(),
        )?;
        let grad_pre = match self.activation {
            Activation::Linear => dy,
            Activation::Leaky => {
                self.grad_pre_activation.resize(y.shape());
                self.grad_pre_activation.fill_zero();
                self.activation
                    .backward(par, y, dy, &mut self.grad_pre_activation);
                &self.grad_pre_activation
            }
        };
        match &mut self.batch_norm {
            None => self.conv.backward(par, x, grad_pre, dx, workspace),
            Some(bn) => {
                self.grad_conv_out.resize(y.shape());
                self.grad_conv_out.fill_zero();
                bn.backward(par, grad_pre, &mut self.grad_conv_out)?;
                self.conv
                    .backward(par, x, &self.grad_conv_out, dx, workspace)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn random(shape: [usize; 4], rng: &mut Rng) -> Tensor {
        let n = shape.iter().product();
        Tensor::from_vec(shape, (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect()).unwrap()
    }

    #[test]
    fn folded_inference_equals_conv_then_batch_norm_then_leaky() {
        let mut rng = Rng::new(4);
        let mut bn = BatchNorm::new(6);
        for c in 0..6 {
            bn.gamma[c] = rng.range(0.5, 2.0) as f32;
            bn.beta[c] = rng.range(-1.0, 1.0) as f32;
            bn.running_mean[c] = rng.range(-1.0, 1.0) as f32;
            bn.running_var[c] = rng.range(0.1, 3.0) as f32;
        }
        let conv = Conv::new(5, 6, 3, 2, 1, false, 1.0, &mut rng);
        let mut block = ConvBlock::new(conv.clone(), Some(bn.clone()), Activation::Leaky);
        let x = random([2, 5, 9, 7], &mut rng);
        let mut ws = Vec::new();
        let (mut z, mut want, mut got) = (Tensor::default(), Tensor::default(), Tensor::default());
        conv.forward(Par::Seq, &x, &mut z, &mut ws).unwrap();
        bn.forward(Par::Seq, Mode::Inference, &z, &mut want)
            .unwrap();
        Activation::Leaky.forward_in_place(Par::Seq, &mut want);
        block
            .forward(Par::Seq, Mode::Inference, &x, &mut got, &mut ws)
            .unwrap();
        let err = got
            .data()
            .iter()
            .zip(want.data())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(err < 1e-5, "folded differs by {err}");

        // Changed parameters are folded again; unchanged ones are not stale.
        block.batch_norm.as_mut().unwrap().beta[0] += 1.0;
        block.parameters_changed();
        block
            .forward(Par::Seq, Mode::Inference, &x, &mut got, &mut ws)
            .unwrap();
        let plane = got.h() * got.w();
        assert!(got.data()[..plane]
            .iter()
            .zip(&want.data()[..plane])
            .all(|(a, b)| a > b));
    }
}
