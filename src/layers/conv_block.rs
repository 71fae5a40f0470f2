//! Darknet's `[convolutional]` section: convolution, optional batch norm, activation.
//! Shapes: `[n, channels, h, w]` -> `[n, filters, h', w']` (see [`Conv`]).
//!
//! Its cfg keys are in [the table of kinds](super#kinds). Its tensors: `{layer}.conv.weight`
//! `[filters, channels, size, size]`, then `{layer}.conv.bias` without batch norm or
//! `{layer}.bn.weight`, `.bn.bias`, `.bn.running_mean`, `.bn.running_var` with it.
//!
//! At inference the batch norm is folded into the convolution's weights and bias once (and
//! again only after the parameters change), a 3x3 stride-1 convolution takes the fastest of
//! its paths ([`InferencePath`]), and the activation runs in place on the output, so one
//! inference forward is one convolution and one pass over its output.

use super::{
    expect_same, Activation, Backward, BatchNorm, BuildContext, CfgContext, Conv, Earlier,
    Features, Forward, LayerKind, LayerMemory, LayerOps, Mode, NamedTensor, NamedTensorMut,
    OnnxContext, Parameter,
};
use crate::config::cfg::Section;
use crate::config::values::{
    bad, check_keys, choice, flag, integer, ungrouped, MAX_FILTERS, MAX_KERNEL, MAX_PARAMETERS,
    MAX_STRIDE,
};
use crate::config::ConfigError;
use crate::network::memory::format_bytes;
use crate::tensor::{shape_string, Shape, ShapeError, Tensor};
use anchordist_kernels::aligned::AlignedVec;
use anchordist_kernels::batch_norm::fold_into_conv;
use anchordist_kernels::direct;
use anchordist_kernels::gemm::MatView;
use anchordist_kernels::im2col::ConvGeometry;
use anchordist_kernels::packed::{self, PackedMatrix};
use anchordist_kernels::winograd::{self, TransformedWeights};
use anchordist_kernels::Par;
use anchordist_weights::onnx::{Attribute, Node, Tensor as OnnxTensor};
use anchordist_weights::{DarknetError, DarknetWeights};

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
    /// Scratch of backward without batch norm: the gradient before the activation.
    grad_pre_activation: Tensor,
    /// Scratch of backward with batch norm: the gradient of the convolution's output.
    grad_conv_out: Tensor,
    /// Batch norm folded into the bias, for inference.
    folded_bias: Vec<f32>,
    /// Batch norm folded into the weights, for the im2col path on a CPU without our kernel.
    plain_weights: Vec<f32>,
    /// The folded weights packed for [`anchordist_kernels::packed`], for the im2col path on a CPU that
    /// has it.
    packed_weights: PackedMatrix,
    /// The folded weights transformed for [`anchordist_kernels::winograd`], for that path; in training,
    /// the weights as they are, transformed each forward (and never fresh).
    winograd_weights: TransformedWeights,
    /// Scratch of training's Winograd forward: its weights' transform before they are
    /// packed, kept between steps.
    transform_scratch: Vec<f32>,
    /// Which of the copies above (and the folded bias with them) match the current
    /// parameters, by [`WeightCopy`]. Each is made when its path is taken, straight from the
    /// parameters, and the others are dropped then, so that inference holds one copy.
    fresh: [bool; 3],
    /// Whether inference may take a path other than im2col (on by default).
    fast_paths_allowed: bool,
    /// Whether inference stores the Winograd weights it streams in half precision (off by
    /// default).
    half_weights: bool,
}

/// How an inference forward computes a block's convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InferencePath {
    /// im2col and GEMM (a GEMM alone for 1x1): every geometry, and training's path.
    Im2col,
    /// The direct convolution ([`anchordist_kernels::direct`]): 3x3 stride 1 over few channels (at most
    /// [`anchordist_kernels::direct::Pass::max_depth`] taps per output), where a column matrix costs more
    /// than its product, on a CPU that has it; the activation fused into its store.
    Direct,
    /// Winograd F(4x4, 3x3), F(2x2, 3x3) or F(1x2, 3x3) as [`anchordist_kernels::winograd::Variant`]
    /// chooses ([`anchordist_kernels::winograd`]): 3x3 stride 1 over at least [`WINOGRAD_MIN_CHANNELS`]
    /// channels and [`WINOGRAD_MIN_TILES`] 2x2 tiles.
    Winograd,
}

/// The copies of the weights that inference makes, one per way of computing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum WeightCopy {
    Plain,
    Packed,
    Winograd,
}

/// Fewest input channels for which the Winograd path pays (`bench kernels` compares it with
/// im2col per layer): at 416x128, with transforms that run along rows of tiles in the vector
/// lanes, F(4x4) takes 0.74x im2col's time over 32 channels, 0.53-0.58x over 64 and 0.55x
/// over 128; over the first layer's 3 its transforms dominate (3.5x).
pub const WINOGRAD_MIN_CHANNELS: usize = 32;

/// Fewest 2x2 output tiles for which the Winograd path has been measured to pay: the
/// deepest layers at 416x128 have 14, where it takes 0.88-0.95x im2col's time now that its
/// 16 products run as parallel tasks (it took 1.0-1.5x when each product was split over the
/// threads); fewer tiles make its products narrower still.
pub const WINOGRAD_MIN_TILES: usize = 14;

/// Fewest pixels over the batch for which training's forward takes the Winograd path: the
/// weights' transform, made each step, costs as much whatever the batch, and the products
/// it saves grow with the pixels. Batch 8 at 416x128 (1664 pixels at 26x8, 416 at 13x4):
/// with the transform made in a kept scratch, 64 -> 128 channels at 26x8 took 2.2 ms against
/// im2col's 3.3, 256 -> 512 the same as im2col, 256 -> 256 at 13x4 6.7 against 5.0, and
/// 1024 -> 1024 at 13x4 2.3x im2col's time (the network's largest weights); `compare.py`
/// against the bound of 16384 (104x32 and larger only): 0.943 at width 1/4 and 0.975 at width 1.
pub const TRAINING_WINOGRAD_MIN_PIXELS: usize = 1024;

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
            folded_bias: Vec::new(),
            plain_weights: Vec::new(),
            packed_weights: PackedMatrix::default(),
            winograd_weights: TransformedWeights::default(),
            transform_scratch: Vec::new(),
            fresh: [false; 3],
            fast_paths_allowed: true,
            half_weights: false,
        }
    }

    /// Stores the weights of inference's Winograd path in half precision (IEEE f16, widened
    /// to f32 as they are read, sums in f32) where its products stream them from memory: the
    /// small deep images' ([`TransformedWeights::update_halved`]). Half their bytes, and each
    /// weight rounded by up to 2^-11 relative; off by default.
    pub fn use_half_weights(&mut self, on: bool) {
        self.half_weights = on;
        self.parameters_changed();
    }

    /// Allows or forbids the paths other than im2col, e.g. to compare them with it.
    pub fn allow_fast_paths(&mut self, allowed: bool) {
        self.fast_paths_allowed = allowed;
        self.parameters_changed();
    }

    /// The path inference takes for this block's convolution on an input of `input`'s shape.
    pub fn inference_path(&self, input: Shape) -> InferencePath {
        let c = &self.conv;
        let winograd = c.size == 3 && c.stride == 1 && c.pad == 1;
        let tiles = input[2].div_ceil(2) * input[3].div_ceil(2);
        let direct = c
            .geometry(input)
            .is_ok_and(|g| direct::pays(direct::Pass::Forward, &g, c.filters));
        if self.fast_paths_allowed && direct {
            InferencePath::Direct
        } else if self.fast_paths_allowed
            && winograd
            && c.channels >= WINOGRAD_MIN_CHANNELS
            && tiles >= WINOGRAD_MIN_TILES
        {
            InferencePath::Winograd
        } else {
            InferencePath::Im2col
        }
    }

    /// Declares the parameters changed, so that the next inference forward folds them anew.
    pub fn parameters_changed(&mut self) {
        self.fresh = [false; 3];
    }

    /// The copy of the weights inference takes `path` with.
    fn inference_copy(path: InferencePath) -> WeightCopy {
        match path {
            InferencePath::Direct => WeightCopy::Plain,
            InferencePath::Winograd => WeightCopy::Winograd,
            InferencePath::Im2col if packed::available() => WeightCopy::Packed,
            InferencePath::Im2col => WeightCopy::Plain,
        }
    }

    /// Makes, fallibly, the copy of the weights that an inference forward of `input` takes,
    /// so that the forward finds it made: a model whose weight copies cannot be had is then
    /// an error here instead of an abort there.
    pub fn reserve_inference(
        &mut self,
        input: Shape,
    ) -> Result<(), anchordist_kernels::AllocError> {
        self.prepare(Self::inference_copy(self.inference_path(input)), input)
    }

    /// Makes `copy` of the weights (and the folded bias) from the current parameters, with
    /// batch norm folded in, unless it is fresh; fails where its memory cannot be had (every
    /// copy dropped then). `input` is the shape of the input it is for: Winograd's layout
    /// follows its tile count.
    fn prepare(
        &mut self,
        copy: WeightCopy,
        input: Shape,
    ) -> Result<(), anchordist_kernels::AllocError> {
        let (h, w) = (input[2], input[3]);
        let layout_stale = copy == WeightCopy::Winograd && !self.winograd_weights.suits(h, w);
        if self.fresh[copy as usize] && !layout_stale {
            return Ok(());
        }
        self.fresh = [false; 3];
        let len = self.conv.weights.len();
        let mut weights = Vec::new();
        weights
            .try_reserve_exact(len)
            .map_err(|_| anchordist_kernels::AllocError { bytes: 4 * len })?;
        weights.extend_from_slice(&self.conv.weights);
        self.folded_bias.clear();
        match &self.conv.bias {
            Some(bias) => self.folded_bias.extend_from_slice(bias),
            None => self.folded_bias.resize(self.conv.filters, 0.0),
        }
        if let Some(bn) = &self.batch_norm {
            let (mean, var) = (&bn.running_mean, &bn.running_var);
            fold_into_conv(&mut weights, &mut self.folded_bias, &bn.params(), mean, var);
        }
        let (f, c) = (self.conv.filters, self.conv.channels);
        match copy {
            WeightCopy::Plain => self.plain_weights = weights,
            WeightCopy::Packed => {
                let k = weights.len() / f.max(1);
                self.packed_weights
                    .try_repack(MatView::dense(&weights, f, k))?;
            }
            WeightCopy::Winograd => {
                if self.half_weights {
                    self.winograd_weights.update_halved(&weights, f, c, h, w)?;
                } else {
                    self.winograd_weights.update(&weights, f, c, h, w)?;
                }
            }
        }
        // One copy at a time: a network runs at one input size, where each block takes one
        // path. The refreshed copy keeps its allocation (re-preparing after training steps).
        if copy != WeightCopy::Plain {
            self.plain_weights = Vec::new();
        }
        if copy != WeightCopy::Packed {
            self.packed_weights = PackedMatrix::default();
        }
        if copy != WeightCopy::Winograd {
            self.winograd_weights = TransformedWeights::default();
        }
        self.fresh[copy as usize] = true;
        Ok(())
    }

    /// One forward. Training caches what [`ConvBlock::backward`] needs and updates batch
    /// norm's running statistics; inference uses the folded weights.
    pub fn forward(
        &mut self,
        par: Par,
        mode: Mode,
        x: &Tensor,
        y: &mut Tensor,
        workspace: &mut AlignedVec,
    ) -> Result<(), ShapeError> {
        let path = self.inference_path(x.shape());
        match (&mut self.batch_norm, mode) {
            (None, Mode::Train) => {
                let u = (&mut self.winograd_weights, &mut self.transform_scratch);
                train_convolution(&self.conv, u, path, par, x, y, workspace)?;
                self.parameters_changed();
            }
            (Some(bn), Mode::Train) => {
                let u = (&mut self.winograd_weights, &mut self.transform_scratch);
                train_convolution(&self.conv, u, path, par, x, &mut self.conv_out, workspace)?;
                // The activation in batch norm's pass.
                let slope = self.activation.leaky_slope();
                bn.forward(par, Mode::Train, &self.conv_out, y, slope)?;
                self.parameters_changed();
                return Ok(());
            }
            (_, Mode::Inference) => {
                // Made fallibly beforehand by Network::forward (Network::reserve_inference);
                // a block run on its own has no error for it, and its failure is fatal, as a
                // tensor's.
                if let Err(e) = self.prepare(Self::inference_copy(path), x.shape()) {
                    panic!("{}: the weights' copy for inference: {e}", self.describe());
                }
                match path {
                    InferencePath::Direct => {
                        let (w, b) = (&self.plain_weights, Some(self.folded_bias.as_slice()));
                        let slope = self.activation.leaky_slope();
                        return self.conv.forward_direct(par, w, b, slope, x, y, workspace);
                    }
                    InferencePath::Winograd => {
                        let (u, b) = (&self.winograd_weights, Some(self.folded_bias.as_slice()));
                        self.conv.forward_winograd(par, u, b, x, y, workspace)?
                    }
                    InferencePath::Im2col if packed::available() => {
                        let (w, b) = (&self.packed_weights, Some(self.folded_bias.as_slice()));
                        // The activation is fused into the product's store.
                        let slope = self.activation.leaky_slope();
                        return self.conv.forward_packed(par, w, b, slope, x, y);
                    }
                    InferencePath::Im2col => {
                        let (w, b) = (&self.plain_weights, Some(self.folded_bias.as_slice()));
                        self.conv.forward_with(par, w, b, x, y, workspace)?
                    }
                }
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
        workspace: &mut AlignedVec,
    ) -> Result<(), ShapeError> {
        expect_same(
            &format!("{} output gradient", self.describe()),
            y.shape(),
            dy.shape(),
        )?;
        if let Some(bn) = &mut self.batch_norm {
            // The activation was fused into batch norm's forward; its backward is fused likewise.
            let slope = self.activation.leaky_slope();
            bn.backward(par, &self.conv_out, dy, slope, &mut self.grad_conv_out)?;
            return self
                .conv
                .backward(par, x, &self.grad_conv_out, dx, workspace);
        }
        let grad_pre = match self.activation {
            Activation::Linear => dy,
            Activation::Leaky => {
                self.grad_pre_activation.resize(y.shape());
                self.grad_pre_activation.fill_zero(par);
                self.activation
                    .backward(par, y, dy, &mut self.grad_pre_activation);
                &self.grad_pre_activation
            }
        };
        self.conv.backward(par, x, grad_pre, dx, workspace)
    }
}

/// Training's convolution (`y = w * x + bias`, batch norm following as its own step):
/// Winograd where inference takes it over at least [`TRAINING_WINOGRAD_MIN_PIXELS`] pixels,
/// with the weights as they are, transformed anew into `transformed` since they change every
/// step (through `scratch`); im2col otherwise. Its backward is the same whichever path the
/// forward took.
fn train_convolution(
    conv: &Conv,
    (transformed, scratch): (&mut TransformedWeights, &mut Vec<f32>),
    path: InferencePath,
    par: Par,
    x: &Tensor,
    y: &mut Tensor,
    workspace: &mut AlignedVec,
) -> Result<(), ShapeError> {
    let [n, _, h, w] = x.shape();
    match path {
        InferencePath::Winograd if n * h * w >= TRAINING_WINOGRAD_MIN_PIXELS => {
            let (f, c) = (conv.filters, conv.channels);
            transformed.update_in(&conv.weights, f, c, h, w, scratch);
            conv.forward_winograd(par, transformed, conv.bias.as_deref(), x, y, workspace)
        }
        _ => conv.forward(par, x, y, workspace),
    }
}

/// A `[convolutional]` section's specification.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Output channels.
    pub filters: usize,
    /// Kernel size.
    pub size: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on each side (`size / 2` for Darknet's `pad=1`).
    pub pad: usize,
    /// Whether batch norm follows.
    pub batch_norm: bool,
    /// The activation.
    pub activation: Activation,
}

impl ConvSpec {
    /// A stride-1 convolution with Darknet's "same" padding (`pad=1`: `size / 2` on each
    /// side), as every convolution of darknet19 and the detector head is.
    pub fn same(filters: usize, size: usize, batch_norm: bool, activation: Activation) -> Self {
        Self {
            filters,
            size,
            stride: 1,
            pad: size / 2,
            batch_norm,
            activation,
        }
    }
}

const CONV_KEYS: &[&str] = &[
    "filters",
    "size",
    "stride",
    "pad",
    "padding",
    "batch_normalize",
    "activation",
    "groups",
];

impl LayerKind for ConvSpec {
    type Layer = ConvBlock;

    const NAMES: &'static [&'static str] = &["convolutional", "conv"];

    fn read_cfg(s: &Section, context: &mut CfgContext<'_>) -> Result<Self, ConfigError> {
        check_keys(s, CONV_KEYS)?;
        let filters = integer(s, "filters", 1, MAX_FILTERS, None)?;
        let size = integer(s, "size", 1, MAX_KERNEL, Some(1))?;
        let stride = integer(s, "stride", 1, MAX_STRIDE, Some(1))?;
        ungrouped(s)?;
        let pad = match (s.get("pad"), s.get("padding")) {
            (Some(_), Some(e)) => {
                return Err(bad(
                    s,
                    e,
                    "either pad=1 (Darknet's size/2) or padding=N, not both",
                ))
            }
            // Darknet's pad is a flag: 1 means size / 2, whatever the size.
            (Some(_), None) => {
                if flag(s, "pad")? {
                    size / 2
                } else {
                    0
                }
            }
            (None, _) => integer(s, "padding", 0, size, Some(0))?,
        };
        let batch_norm = flag(s, "batch_normalize")?;
        let activations = [("leaky", Activation::Leaky), ("linear", Activation::Linear)];
        // Darknet's default activation, logistic, is not one this engine has: so no default.
        let activation = choice(s, "activation", &activations, None)?;
        let in_channels = context.earlier.previous().channels;
        let weights = (filters as u64) * (in_channels as u64) * (size * size) as u64;
        *context.weights += weights;
        if *context.weights > MAX_PARAMETERS {
            let e = s.get("filters").expect("filters was read above");
            return Err(bad(
                s,
                e,
                format!(
                    "a network of at most {MAX_PARAMETERS} weights; this layer brings it to {}",
                    context.weights
                ),
            ));
        }
        Ok(Self {
            filters,
            size,
            stride,
            pad,
            batch_norm,
            activation,
        })
    }

    fn write_cfg(&self, s: &mut Section) {
        s.push("filters", self.filters);
        s.push("size", self.size);
        s.push("stride", self.stride);
        if self.pad == self.size / 2 {
            s.push("pad", 1);
        } else {
            s.push("padding", self.pad);
        }
        s.push("batch_normalize", u8::from(self.batch_norm));
        s.push("activation", self.activation.darknet_name());
    }

    fn output_features(&self, earlier: Earlier<'_, Features>) -> Result<Features, String> {
        if self.filters == 0 || self.size == 0 || self.stride == 0 {
            return Err("filters, size and stride must be at least 1".into());
        }
        Ok(Features {
            channels: self.filters,
            stride: earlier.previous().stride.saturating_mul(self.stride),
        })
    }

    /// Kernel sizes, strides, paddings, batch norms and activations; filters only with
    /// `widths`.
    fn same_topology(&self, other: &Self, _: usize, widths: bool) -> bool {
        let shape = |c: &Self| (c.size, c.stride, c.pad, c.batch_norm, c.activation);
        (!widths || self.filters == other.filters) && shape(self) == shape(other)
    }

    fn declared_tensors(&self, input_channels: usize) -> Vec<(&'static str, Vec<usize>)> {
        let f = self.filters;
        let mut out = vec![("conv.weight", vec![f, input_channels, self.size, self.size])];
        if self.batch_norm {
            for suffix in ["bn.weight", "bn.bias", "bn.running_mean", "bn.running_var"] {
                out.push((suffix, vec![f]));
            }
        } else {
            out.push(("conv.bias", vec![f]));
        }
        out
    }

    /// He-normal weights (the network's last layer with parameters scaled by 0.1), identity
    /// batch norm.
    fn build(&self, context: BuildContext<'_>) -> Result<ConvBlock, String> {
        let &Self {
            filters,
            size,
            stride,
            pad,
            batch_norm,
            activation,
        } = self;
        let in_channels = context.input_channels;
        let gain = if context.starts_small { 0.1 } else { 1.0 };
        let mut layer_rng = context.rng.fork();
        let conv = Conv::new(
            in_channels,
            filters,
            size,
            stride,
            pad,
            !batch_norm,
            gain,
            &mut layer_rng,
        )
        .map_err(|e| {
            format!(
                "cannot allocate the {} weights of a {filters}-filter {size}x{size} convolution \
                 over {in_channels} channels: {e}",
                format_bytes(4 * (filters * in_channels * size * size) as u64)
            )
        })?;
        let bn = batch_norm.then(|| BatchNorm::new(filters));
        Ok(ConvBlock::new(conv, bn, activation))
    }

    /// The parameters, the largest copy of the weights among inference's paths (plain,
    /// packed, Winograd-transformed) with the folded bias, and the largest workspace among
    /// them.
    fn inference_memory(&self, shapes: Earlier<'_, Shape>) -> Result<(Shape, LayerMemory), String> {
        let &Self {
            filters,
            size,
            stride,
            pad,
            batch_norm,
            ..
        } = self;
        let x = *shapes.previous();
        let g = ConvGeometry {
            channels: x[1],
            height: x[2],
            width: x[3],
            kernel: size,
            stride,
            pad,
        };
        if !g.is_valid() {
            return Err(format!(
                "a {size}x{size} kernel with padding {pad} does not fit its input {}",
                shape_string(x)
            ));
        }
        let weights = (filters as u64)
            .saturating_mul(x[1] as u64)
            .saturating_mul((size * size) as u64);
        let per_filter = if batch_norm { 4 } else { 1 };
        let parameters = weights.saturating_add(per_filter * filters as u64);
        let packed =
            (filters.next_multiple_of(packed::MR) as u64).saturating_mul(weights / filters as u64);
        let mut copy = weights.max(packed);
        let mut need = anchordist_kernels::conv::workspace_len(&g, x[0], filters) as u64;
        if direct::pays(direct::Pass::Forward, &g, filters) {
            need = need.max(direct::workspace_len(&g, x[0], filters) as u64);
        }
        if winograd::applies(&g) {
            let variant = winograd::Variant::for_image(g.height, g.width);
            let transformed = winograd::weights_len(variant, filters, x[1]);
            copy = copy.max(transformed as u64);
            need = need.max(winograd::workspace_len(&g, filters, variant) as u64);
        }
        let memory = LayerMemory {
            parameters,
            // The folded bias beside the copy.
            weight_copy: copy.saturating_add(filters as u64),
            transient: weights.saturating_add(copy),
            workspace: need,
        };
        Ok(([x[0], filters, g.out_h(), g.out_w()], memory))
    }
}

impl LayerOps for ConvBlock {
    /// Darknet-style, e.g. `conv3x3/1-64 bn leaky`.
    fn describe(&self) -> String {
        format!(
            "{}{} {}",
            self.conv.describe(),
            if self.batch_norm.is_some() { " bn" } else { "" },
            self.activation.darknet_name()
        )
    }

    fn output_shape_for(&self, inputs: Earlier<'_, Shape>) -> Result<Shape, ShapeError> {
        self.conv.output_shape(*inputs.previous())
    }

    fn run_forward(&mut self, pass: Forward<'_>) -> Result<(), ShapeError> {
        let x = pass.inputs.previous();
        self.forward(pass.par, pass.mode, x, pass.output, pass.workspace)
    }

    fn run_backward(&mut self, pass: Backward<'_>) -> Result<(), ShapeError> {
        let dx = pass.earlier_grads.last_mut();
        let (x, y, dy) = (pass.input, pass.output, pass.output_grad);
        self.backward(pass.par, x, y, dy, dx, pass.workspace)
    }

    fn tensors<'a>(&'a self, name: &str, out: &mut Vec<NamedTensor<'a>>) {
        let c = &self.conv;
        let tensor = |suffix: &str, shape: Vec<usize>, values| NamedTensor {
            name: format!("{name}.{suffix}"),
            shape,
            values,
        };
        out.push(tensor(
            "conv.weight",
            vec![c.filters, c.channels, c.size, c.size],
            &c.weights,
        ));
        if let Some(bias) = &c.bias {
            out.push(tensor("conv.bias", vec![c.filters], bias));
        }
        if let Some(bn) = &self.batch_norm {
            out.push(tensor("bn.weight", vec![c.filters], &bn.gamma));
            out.push(tensor("bn.bias", vec![c.filters], &bn.beta));
            out.push(tensor("bn.running_mean", vec![c.filters], &bn.running_mean));
            out.push(tensor("bn.running_var", vec![c.filters], &bn.running_var));
        }
    }

    fn tensors_mut<'a>(&'a mut self, name: &str, out: &mut Vec<NamedTensorMut<'a>>) {
        self.parameters_changed();
        let c = &mut self.conv;
        let shape = vec![c.filters, c.channels, c.size, c.size];
        let tensor = |suffix: &str, shape: Vec<usize>, values| NamedTensorMut {
            name: format!("{name}.{suffix}"),
            shape,
            values,
        };
        out.push(tensor("conv.weight", shape, &mut c.weights));
        if let Some(bias) = &mut c.bias {
            out.push(tensor("conv.bias", vec![c.filters], bias));
        }
        if let Some(bn) = &mut self.batch_norm {
            let f = bn.channels();
            out.push(tensor("bn.weight", vec![f], &mut bn.gamma));
            out.push(tensor("bn.bias", vec![f], &mut bn.beta));
            out.push(tensor("bn.running_mean", vec![f], &mut bn.running_mean));
            out.push(tensor("bn.running_var", vec![f], &mut bn.running_var));
        }
    }

    fn parameters<'a>(&'a mut self, name: &str, out: &mut Vec<Parameter<'a>>) {
        self.parameters_changed();
        self.conv.allocate_grads();
        out.push(Parameter {
            name: format!("{name}.conv.weight"),
            values: &mut self.conv.weights,
            grad: &self.conv.grad_weights,
        });
        if let (Some(bias), Some(grad)) = (&mut self.conv.bias, &self.conv.grad_bias) {
            out.push(Parameter {
                name: format!("{name}.conv.bias"),
                values: bias,
                grad,
            });
        }
        if let Some(bn) = &mut self.batch_norm {
            out.push(Parameter {
                name: format!("{name}.bn.weight"),
                values: &mut bn.gamma,
                grad: &bn.grad_gamma,
            });
            out.push(Parameter {
                name: format!("{name}.bn.bias"),
                values: &mut bn.beta,
                grad: &bn.grad_beta,
            });
        }
    }

    fn zero_grads(&mut self) {
        self.conv.grad_weights.fill(0.0);
        if let Some(g) = &mut self.conv.grad_bias {
            g.fill(0.0);
        }
        if let Some(bn) = &mut self.batch_norm {
            bn.grad_gamma.fill(0.0);
            bn.grad_beta.fill(0.0);
        }
    }

    /// Darknet's order: the biases (batch norm's beta with batch norm), then with batch norm
    /// its scales, rolling means and rolling variances, then the weights `[out][in][kh][kw]`.
    /// Batch norm's epsilon becomes Darknet's 1e-6.
    fn read_darknet(&mut self, stream: &mut DarknetWeights<'_>) -> Result<(), DarknetError> {
        self.parameters_changed();
        match &mut self.batch_norm {
            Some(bn) => {
                stream.read_into(&mut bn.beta)?;
                stream.read_into(&mut bn.gamma)?;
                stream.read_into(&mut bn.running_mean)?;
                stream.read_into(&mut bn.running_var)?;
                bn.eps = 1e-6;
            }
            None => match &mut self.conv.bias {
                Some(bias) => stream.read_into(bias)?,
                None => {
                    // Darknet always stores biases; a bias-free conv without batch norm
                    // cannot take them.
                    let mut ignored = vec![0.0; self.conv.filters];
                    stream.read_into(&mut ignored)?;
                }
            },
        }
        stream.read_into(&mut self.conv.weights)
    }

    fn write_darknet(&self, floats: &mut Vec<f32>) {
        match &self.batch_norm {
            Some(bn) => {
                for part in [&bn.beta, &bn.gamma, &bn.running_mean, &bn.running_var] {
                    floats.extend_from_slice(part);
                }
            }
            None => match &self.conv.bias {
                Some(bias) => floats.extend_from_slice(bias),
                None => floats.extend(std::iter::repeat_n(0.0, self.conv.filters)),
            },
        }
        floats.extend_from_slice(&self.conv.weights);
    }

    /// `Conv` with batch norm folded into its weights and bias, as inference runs it, and
    /// `LeakyRelu` for the leaky activation.
    fn export_onnx(&self, onnx: OnnxContext<'_>) -> Result<(), String> {
        let (name, x, y) = (onnx.name, onnx.input(), onnx.output);
        let c = &self.conv;
        let mut weights = c.weights.clone();
        let mut bias = c.bias.clone().unwrap_or_else(|| vec![0.0; c.filters]);
        if let Some(bn) = &self.batch_norm {
            fold_into_conv(
                &mut weights,
                &mut bias,
                &bn.params(),
                &bn.running_mean,
                &bn.running_var,
            );
        }
        let (w_name, b_name) = (format!("{name}.weight"), format!("{name}.bias"));
        let w_dims = [c.filters, c.channels, c.size, c.size].map(|d| d as i64);
        let graph = onnx.graph;
        graph
            .initializers
            .push(OnnxTensor::float(&w_name, &w_dims, weights));
        graph
            .initializers
            .push(OnnxTensor::float(&b_name, &[c.filters as i64], bias));
        let slope = self.activation.leaky_slope();
        let conv_y = match slope {
            Some(_) => format!("{name}.conv"),
            None => y.to_string(),
        };
        let pad = c.pad as i64;
        graph.nodes.push(
            Node::new(
                "Conv",
                &format!("{name}.conv"),
                &[x, &w_name, &b_name],
                &[&conv_y],
            )
            .with(Attribute::ints("kernel_shape", &[c.size as i64; 2]))
            .with(Attribute::ints("strides", &[c.stride as i64; 2]))
            .with(Attribute::ints("pads", &[pad; 4])),
        );
        if let Some(alpha) = slope {
            graph.nodes.push(
                Node::new("LeakyRelu", &format!("{name}.leaky"), &[&conv_y], &[y])
                    .with(Attribute::float("alpha", alpha)),
            );
        }
        Ok(())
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

    /// The largest difference of `got` from `want`, relative where `want` exceeds 1.
    fn difference(got: &Tensor, want: &Tensor) -> f32 {
        got.data()
            .iter()
            .zip(want.data())
            .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
            .fold(0.0, f32::max)
    }

    /// Inference (folded, on the path it takes) against the training path's convolution,
    /// batch norm with running statistics and leaky ReLU, one by one.
    fn check_inference(channels: usize, stride: usize, batch_norm: bool, path: InferencePath) {
        let mut rng = Rng::new(4);
        let filters = 6;
        let mut bn = batch_norm.then(|| {
            let mut bn = BatchNorm::new(filters);
            for c in 0..filters {
                bn.gamma[c] = rng.range(0.5, 2.0) as f32;
                bn.beta[c] = rng.range(-1.0, 1.0) as f32;
                bn.running_mean[c] = rng.range(-1.0, 1.0) as f32;
                bn.running_var[c] = rng.range(0.1, 3.0) as f32;
            }
            bn
        });
        let mut conv =
            Conv::new(channels, filters, 3, stride, 1, !batch_norm, 1.0, &mut rng).unwrap();
        if let Some(bias) = &mut conv.bias {
            bias.iter_mut()
                .for_each(|b| *b = rng.range(-1.0, 1.0) as f32);
        }
        let mut block = ConvBlock::new(conv.clone(), bn.clone(), Activation::Leaky);
        // 5 x 6 tiles: enough for the Winograd path.
        let x = random([2, channels, 9, 11], &mut rng);
        assert_eq!(block.inference_path(x.shape()), path);
        let mut ws = AlignedVec::new();
        let (mut z, mut want, mut got) = (Tensor::default(), Tensor::default(), Tensor::default());
        conv.forward(Par::Seq, &x, &mut z, &mut ws).unwrap();
        match &mut bn {
            Some(bn) => bn
                .forward(Par::Seq, Mode::Inference, &z, &mut want, None)
                .unwrap(),
            None => want = z.clone(),
        }
        Activation::Leaky.forward_in_place(Par::Seq, &mut want);
        for par in [Par::Seq, Par::rayon(2)] {
            block
                .forward(par, Mode::Inference, &x, &mut got, &mut ws)
                .unwrap();
            let err = difference(&got, &want);
            assert!(
                err < 1e-5,
                "{channels} channels, stride {stride}: differs by {err}"
            );
        }

        // Changed parameters are prepared again; unchanged ones are not stale.
        match &mut block.batch_norm {
            Some(bn) => bn.beta[0] += 1.0,
            None => block.conv.bias.as_mut().unwrap()[0] += 1.0,
        }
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

    /// Channels enough for Winograd and too many for the direct path.
    const WINOGRAD_CHANNELS: usize = 64;
    const _: () = assert!(WINOGRAD_CHANNELS >= WINOGRAD_MIN_CHANNELS);

    /// The path of a 3x3 stride-1 convolution over `channels` and enough tiles for Winograd.
    fn same_3x3_path(channels: usize) -> InferencePath {
        let level = anchordist_kernels::simd::level();
        assert!(WINOGRAD_CHANNELS * 9 > direct::Pass::Forward.max_depth(level));
        if channels * 9 <= direct::Pass::Forward.max_depth(level) {
            InferencePath::Direct
        } else if channels >= WINOGRAD_MIN_CHANNELS {
            InferencePath::Winograd
        } else {
            InferencePath::Im2col
        }
    }

    #[test]
    fn every_inference_path_equals_conv_then_batch_norm_then_leaky() {
        check_inference(5, 2, true, InferencePath::Im2col);
        check_inference(5, 1, false, same_3x3_path(5));
        check_inference(3, 1, true, same_3x3_path(3));
        check_inference(WINOGRAD_CHANNELS + 1, 1, true, InferencePath::Winograd);
        check_inference(WINOGRAD_CHANNELS, 1, false, InferencePath::Winograd);
        check_inference(32, 1, true, same_3x3_path(32));
        let mut rng = Rng::new(1);
        for channels in [3, WINOGRAD_MIN_CHANNELS, WINOGRAD_CHANNELS] {
            let conv = Conv::new(channels, 4, 3, 1, 1, true, 1.0, &mut rng).unwrap();
            let mut block = ConvBlock::new(conv, None, Activation::Linear);
            let big = [1, channels, 16, 16];
            assert_eq!(block.inference_path(big), same_3x3_path(channels));
            // One tile too few for Winograd.
            let few_tiles = [1, channels, 2, 2 * (WINOGRAD_MIN_TILES - 1)];
            let expected = match same_3x3_path(channels) {
                InferencePath::Winograd => InferencePath::Im2col,
                other => other,
            };
            assert_eq!(block.inference_path(few_tiles), expected);
            block.allow_fast_paths(false);
            assert_eq!(block.inference_path(big), InferencePath::Im2col);
        }
    }

    #[test]
    fn training_forward_takes_winograd_over_enough_pixels_and_keeps_its_backward() {
        let mut rng = Rng::new(5);
        let channels = WINOGRAD_CHANNELS;
        let conv = Conv::new(channels, 4, 3, 1, 1, false, 1.0, &mut rng).unwrap();
        let block = ConvBlock::new(conv, Some(BatchNorm::new(4)), Activation::Leaky);
        // One training step's forward and backward: the output, the gradients, and whether
        // the forward transformed the weights for Winograd.
        let step = |fast: bool, x: &Tensor| {
            let mut block = block.clone();
            block.allow_fast_paths(fast);
            let (mut y, mut ws) = (Tensor::default(), AlignedVec::new());
            block
                .forward(Par::rayon(2), Mode::Train, x, &mut y, &mut ws)
                .unwrap();
            let dy = y.data().iter().map(|v| 0.5 * v - 0.1).collect();
            let dy = Tensor::from_vec(y.shape(), dy).unwrap();
            let mut dx = Tensor::zeros(x.shape());
            block
                .backward(Par::rayon(2), x, &y, &dy, Some(&mut dx), &mut ws)
                .unwrap();
            let [_, _, h, w] = x.shape();
            let transformed = block.winograd_weights.suits(h, w);
            (y, dx, block.conv.grad_weights, transformed)
        };
        // 2 x 96 x 96 pixels: at least TRAINING_WINOGRAD_MIN_PIXELS.
        const { assert!(2 * 96 * 96 >= TRAINING_WINOGRAD_MIN_PIXELS) };
        let x = random([2, channels, 96, 96], &mut rng);
        let (y_w, dx_w, dw_w, winograd) = step(true, &x);
        let (y_i, dx_i, dw_i, im2col_transformed) = step(false, &x);
        assert!(winograd && !im2col_transformed);
        assert!(
            difference(&y_w, &y_i) < 1e-4,
            "forward {}",
            difference(&y_w, &y_i)
        );
        assert!(difference(&dx_w, &dx_i) < 1e-3, "input gradient");
        let dw_difference = dw_w
            .iter()
            .zip(&dw_i)
            .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
            .fold(0.0, f32::max);
        assert!(dw_difference < 1e-3, "weight gradient {dw_difference}");
        // Fewer pixels: im2col, though inference would take Winograd.
        const { assert!(16 * 16 < TRAINING_WINOGRAD_MIN_PIXELS) };
        let x = random([1, channels, 16, 16], &mut rng);
        assert_eq!(block.inference_path(x.shape()), InferencePath::Winograd);
        assert!(!step(true, &x).3);
    }

    #[test]
    fn half_weights_round_the_streamed_winograd_weights_only() {
        // A 13x4 image: F(2x2)'s narrow product, whose weights halve; 32x32: F(4x4)'s packed
        // one, which keeps them f32 (the same output as without half weights).
        let mut rng = Rng::new(3);
        let channels = WINOGRAD_CHANNELS;
        let conv = Conv::new(channels, 40, 3, 1, 1, true, 1.0, &mut rng).unwrap();
        let mut ws = AlignedVec::new();
        for (h, w) in [(4, 13), (32, 32)] {
            let x = random([1, channels, h, w], &mut rng);
            let outputs: Vec<Tensor> = [false, true]
                .into_iter()
                .map(|half| {
                    let mut block = ConvBlock::new(conv.clone(), None, Activation::Leaky);
                    block.use_half_weights(half);
                    let mut y = Tensor::default();
                    block
                        .forward(Par::rayon(2), Mode::Inference, &x, &mut y, &mut ws)
                        .unwrap();
                    y
                })
                .collect();
            let err = difference(&outputs[1], &outputs[0]);
            // F(2x2)'s 14 tiles at 13x4, where the narrow product takes them.
            if (h, w) == (4, 13) && anchordist_kernels::narrow::pays(14) {
                // Each weight rounded by at most 2^-11 relative; sums of 576 products.
                assert!(
                    err > 0.0 && err < 2e-3,
                    "{h}x{w}: half weights differ by {err}"
                );
            } else {
                assert_eq!(err, 0.0, "{h}x{w}");
            }
        }
    }

    #[test]
    fn winograd_weights_follow_the_input_size() {
        // F(1x2)'s 28 tiles, then F(4x4)'s 64, then F(1x2)'s 28 again (the packed product's
        // layout each, where the CPU has it): each forward equals the plain convolution,
        // within F(4x4)'s rounding.
        let mut rng = Rng::new(2);
        let channels = WINOGRAD_CHANNELS;
        let conv = Conv::new(channels, 5, 3, 1, 1, true, 1.0, &mut rng).unwrap();
        let mut block = ConvBlock::new(conv.clone(), None, Activation::Linear);
        let mut ws = AlignedVec::new();
        for (h, w) in [(4, 13), (32, 32), (4, 13)] {
            let x = random([1, channels, h, w], &mut rng);
            assert_eq!(block.inference_path(x.shape()), InferencePath::Winograd);
            let (mut want, mut got) = (Tensor::default(), Tensor::default());
            conv.forward(Par::Seq, &x, &mut want, &mut ws).unwrap();
            block
                .forward(Par::rayon(2), Mode::Inference, &x, &mut got, &mut ws)
                .unwrap();
            let err = difference(&got, &want);
            assert!(err < 1e-4, "{h}x{w}: differs by {err}");
            assert!(block.winograd_weights.suits(h, w), "{h}x{w}");
        }
    }
}
