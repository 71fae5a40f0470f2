//! A network assembled from a list of layers, run forward in order and backward in reverse,
//! by hand (no tape).
//!
//! The network owns every layer's output and output gradient and one convolution workspace,
//! all sized on the first pass of an input shape and reused after, so steady-state inference
//! allocates nothing. All work runs inside the [`Threads`] pool: convolutions parallelise
//! inside the GEMM over one image at a time, never over the batch as well.

pub mod memory;
pub mod spec;

pub use memory::{
    probe_memory, AllocationError, DeclaredTensor, InferenceMemory, MAX_INFERENCE_BYTES,
    TRAINING_BYTES_PER_OUTPUT, TRAINING_STATE_COPIES,
};
pub use spec::{DetectorShape, LayerSpec, NamedLayer, NetworkSpec, MAX_ROUTE_SOURCES};

pub use crate::layers::Layer;

use crate::layers::{
    Backward, BuildContext, ConvBlock, Earlier, Forward, Mode, NamedTensor, NamedTensorMut,
    Parameter,
};
use crate::rng::Rng;
use crate::tensor::{shape_string, Shape, ShapeError, Tensor};
use crate::Threads;
use anchordist_kernels::aligned::AlignedVec;
use anchordist_kernels::im2col::ConvGeometry;

/// A network specification that cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("layer {index} ({name}): {problem}")]
pub struct SpecError {
    /// Position of the layer in the specification.
    pub index: usize,
    /// The layer's name.
    pub name: String,
    /// What is wrong with it.
    pub problem: String,
}

/// Why a forward pass failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ForwardError {
    /// The input does not fit the network (the layer is named).
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// The buffers of a pass at a new input shape could not be allocated.
    #[error(transparent)]
    Memory(#[from] AllocationError),
}

/// An input shape whose layer shapes were checked, with what its passes need beyond them.
#[derive(Debug, Clone)]
struct CheckedInput {
    input: Shape,
    /// Every layer's output shape.
    shapes: Vec<Shape>,
    /// Values of the convolutions' shared workspace in an inference forward.
    inference_workspace: usize,
}

/// A built network with its parameters and buffers.
#[derive(Debug, Clone)]
pub struct Network {
    spec: NetworkSpec,
    layers: Vec<Layer>,
    /// Each layer's output of the last forward.
    outputs: Vec<Tensor>,
    /// Each layer's output gradient of the last backward.
    output_grads: Vec<Tensor>,
    /// The input of the last training forward, which the first layer's backward needs.
    train_input: Tensor,
    /// im2col buffer shared by every convolution.
    workspace: AlignedVec,
    /// Mode and input shape of the last forward.
    last_forward: Option<(Mode, Shape)>,
    /// The input shape whose layer shapes were last checked.
    checked: Option<CheckedInput>,
    /// The largest training memory estimate found available ([`Network::probe_training`]).
    training_probed: u64,
}

impl Network {
    /// Builds the layers of `spec` with weights drawn from `seed` (He-normal convolutions,
    /// identity batch norms; the last layer with parameters starts small so that early
    /// outputs stay near zero).
    pub fn new(spec: NetworkSpec, seed: u64) -> Result<Self, SpecError> {
        let features = spec.features()?;
        let input_channels = |i: usize| match i {
            0 => spec.input_channels,
            _ => features[i - 1].channels,
        };
        let starts_small = (0..spec.layers.len()).rposition(|i| {
            !spec.layers[i]
                .spec
                .declared_tensors(input_channels(i))
                .is_empty()
        });
        let mut rng = Rng::new(seed);
        let mut layers = Vec::with_capacity(spec.layers.len());
        for (index, named) in spec.layers.iter().enumerate() {
            let context = BuildContext {
                index,
                input_channels: input_channels(index),
                rng: &mut rng,
                starts_small: Some(index) == starts_small,
            };
            let layer = named.spec.build(context).map_err(|problem| SpecError {
                index,
                name: named.name.clone(),
                problem,
            })?;
            layers.push(layer);
        }
        let n = layers.len();
        Ok(Self {
            spec,
            layers,
            outputs: vec![Tensor::default(); n],
            output_grads: vec![Tensor::default(); n],
            train_input: Tensor::default(),
            workspace: AlignedVec::new(),
            last_forward: None,
            checked: None,
            training_probed: 0,
        })
    }

    /// The specification the network was built from.
    pub fn spec(&self) -> &NetworkSpec {
        &self.spec
    }

    /// The layers, in order.
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// Allows or forbids the inference paths other than im2col in every convolution block
    /// (allowed by default; see [`ConvBlock::inference_path`]).
    pub fn allow_fast_paths(&mut self, allowed: bool) {
        self.conv_blocks_mut()
            .for_each(|b| b.allow_fast_paths(allowed));
    }

    /// Stores inference's streamed Winograd weights in half precision in the convolution
    /// blocks over at least `min_channels` input channels, and in f32 in the others (all of
    /// them with `None`, the default; see [`ConvBlock::use_half_weights`]). Each halved layer
    /// adds its rounding to the output's: in darknet19 at 416x128 (`bench infer`), the output
    /// moved by 5.2e-4 of its largest value over 1024+ channels (3 layers) and 8.0e-4 over
    /// 512+ (6, all the 13x4 layers: the 26x8 ones take F(2x2) on the packed product, in f32).
    pub fn use_half_weights(&mut self, min_channels: Option<usize>) {
        for b in self.conv_blocks_mut() {
            b.use_half_weights(min_channels.is_some_and(|m| b.conv.channels >= m));
        }
    }

    /// The convolution blocks, in order.
    fn conv_blocks_mut(&mut self) -> impl Iterator<Item = &mut ConvBlock> {
        self.layers.iter_mut().filter_map(|layer| match layer {
            Layer::Conv(b) => Some(&mut **b),
            _ => None,
        })
    }

    /// The layers, mutably (for loading weights; a convolution block whose parameters are
    /// changed this way must be told, see [`ConvBlock::parameters_changed`]).
    pub fn layers_mut(&mut self) -> &mut [Layer] {
        &mut self.layers
    }

    /// Every layer's output shape for an input shape, checked before any work is done.
    pub fn output_shapes(&self, input: Shape) -> Result<Vec<Shape>, ShapeError> {
        let m = self.spec.input_multiple.max(1);
        if input[0] == 0
            || input[1] != self.spec.input_channels
            || !input[2].is_multiple_of(m)
            || !input[3].is_multiple_of(m)
            || input[2] == 0
            || input[3] == 0
        {
            return Err(ShapeError {
                what: "network input".into(),
                expected: format!(
                    "[n >= 1, {}, h, w] with h and w positive multiples of {m}",
                    self.spec.input_channels
                ),
                got: shape_string(input),
            });
        }
        let mut shapes: Vec<Shape> = Vec::with_capacity(self.layers.len());
        for (i, layer) in self.layers.iter().enumerate() {
            let out = layer
                .output_shape(Earlier::new(&input, &shapes))
                .map_err(|e| self.locate(i, e))?;
            shapes.push(out);
        }
        Ok(shapes)
    }

    /// Allocates, fallibly, the buffers an inference forward of `input` grows: every layer's
    /// output, the shared workspace and each convolution's copy of its weights for the path
    /// it takes there, so that a first forward whose memory cannot be had is an error here
    /// instead of an abort there ([`Network::forward`] does the same at each new input shape;
    /// reserving beforehand keeps the first detection's latency down). An input that does not
    /// fit the network is left to [`Network::forward`], which names the layer.
    pub fn reserve_inference(&mut self, input: Shape) -> Result<(), AllocationError> {
        if self.check_input(input).is_err() {
            return Ok(());
        }
        self.reserve_checked_inference()
    }

    /// Checks `input`'s layer shapes unless they are those last checked.
    fn check_input(&mut self, input: Shape) -> Result<(), ShapeError> {
        if self.checked.as_ref().is_some_and(|c| c.input == input) {
            return Ok(());
        }
        let shapes = self.output_shapes(input)?;
        let workspace = self
            .spec
            .inference_memory(input)
            .map_or(0, |m| m.workspace_bytes / 4);
        self.checked = Some(CheckedInput {
            input,
            shapes,
            inference_workspace: usize::try_from(workspace).unwrap_or(usize::MAX),
        });
        Ok(())
    }

    /// [`Network::reserve_inference`] of the input last checked. Allocates nothing where it
    /// was reserved before and the weights have not changed since.
    fn reserve_checked_inference(&mut self) -> Result<(), AllocationError> {
        let Self {
            spec,
            layers,
            outputs,
            workspace,
            checked,
            ..
        } = self;
        let checked = checked.as_ref().expect("an input checked before");
        let (input, shapes) = (checked.input, &checked.shapes);
        // Names built only on failure: a reserved forward allocates nothing here.
        let at = || shape_string(input);
        for (i, (output, &shape)) in outputs.iter_mut().zip(shapes).enumerate() {
            output.try_reserve(shape).map_err(|_| AllocationError {
                what: format!(
                    "layer {i} ({})'s output at input {}",
                    spec.layers[i].name,
                    at()
                ),
                bytes: 4 * shape.iter().product::<usize>() as u64,
            })?;
        }
        let values = checked.inference_workspace;
        workspace.try_reserve(values).map_err(|_| AllocationError {
            what: format!("the convolutions' workspace at input {}", at()),
            bytes: (values as u64).saturating_mul(4),
        })?;
        for (i, layer) in layers.iter_mut().enumerate() {
            if let Layer::Conv(b) = layer {
                let x = if i == 0 { input } else { shapes[i - 1] };
                b.reserve_inference(x).map_err(|e| AllocationError {
                    what: format!(
                        "layer {i} ({})'s weights for inference",
                        spec.layers[i].name
                    ),
                    bytes: e.bytes as u64,
                })?;
            }
        }
        Ok(())
    }

    /// The memory a training step at `input` is estimated to need for its activations: every
    /// layer's output times [`TRAINING_BYTES_PER_OUTPUT`] (the weights come on top).
    pub fn training_memory(&self, input: Shape) -> Result<u64, ShapeError> {
        Ok(memory::training_bytes(&self.output_shapes(input)?))
    }

    /// Makes sure ([`probe_memory`]) that the memory a training step of the input last
    /// checked is estimated to need ([`Network::training_memory`]) can be had, where it is
    /// more than an earlier step's: its buffers grow infallibly in the layers' passes, and
    /// keep what they grew to, so only the growth beyond the largest step is probed.
    fn probe_training(&mut self) -> Result<(), AllocationError> {
        let checked = self.checked.as_ref().expect("an input checked before");
        let bytes = memory::training_bytes(&checked.shapes);
        if bytes <= self.training_probed {
            return Ok(());
        }
        probe_memory(bytes - self.training_probed, || {
            format!(
                "the activations of a training step at {}",
                shape_string(checked.input)
            )
        })?;
        self.training_probed = bytes;
        Ok(())
    }

    fn locate(&self, i: usize, mut e: ShapeError) -> ShapeError {
        e.what = format!("layer {i} ({}): {}", self.spec.layers[i].name, e.what);
        e
    }

    /// FLOPs of one forward at an input shape (convolutions only, two per multiply-add).
    pub fn forward_flops(&self, input: Shape) -> Result<f64, ShapeError> {
        let shapes = self.output_shapes(input)?;
        let mut total = 0.0;
        for (i, layer) in self.layers.iter().enumerate() {
            if let Layer::Conv(b) = layer {
                let x = if i == 0 { input } else { shapes[i - 1] };
                total += b.conv.forward_flops(x)?;
            }
        }
        Ok(total)
    }

    /// For every convolution: its layer index, kernel geometry for one image, and filters, at
    /// an input shape (what the kernel benchmarks time).
    pub fn conv_geometries(
        &self,
        input: Shape,
    ) -> Result<Vec<(usize, ConvGeometry, usize)>, ShapeError> {
        let shapes = self.output_shapes(input)?;
        let mut out = Vec::new();
        for (i, layer) in self.layers.iter().enumerate() {
            if let Layer::Conv(b) = layer {
                let x = if i == 0 { input } else { shapes[i - 1] };
                out.push((i, b.conv.geometry(x)?, b.conv.filters));
            }
        }
        Ok(out)
    }

    /// Runs the network on `x` (`[n, input channels, h, w]`) and returns its output. The
    /// first pass of an input shape (and the first inference after the weights changed)
    /// allocates its buffers, fallibly: memory that cannot be had is
    /// [`ForwardError::Memory`], never an abort.
    pub fn forward(
        &mut self,
        threads: &Threads,
        x: &Tensor,
        mode: Mode,
    ) -> Result<&Tensor, ForwardError> {
        self.forward_observed(threads, x, mode, |_, _| {})
    }

    /// [`Network::forward`], calling `after_layer(i, output)` as each layer finishes (for
    /// per-layer timings).
    pub fn forward_observed(
        &mut self,
        threads: &Threads,
        x: &Tensor,
        mode: Mode,
        mut after_layer: impl FnMut(usize, &Tensor) + Send,
    ) -> Result<&Tensor, ForwardError> {
        self.check_input(x.shape())?;
        match mode {
            Mode::Inference => self.reserve_checked_inference()?,
            Mode::Train => self.probe_training()?,
        }
        self.last_forward = None;
        if mode == Mode::Train {
            self.train_input.copy_from(x);
        }
        let par = threads.par();
        let Self {
            layers,
            outputs,
            workspace,
            ..
        } = self;
        let result = threads.install(|| {
            for (i, layer) in layers.iter_mut().enumerate() {
                let (before, rest) = outputs.split_at_mut(i);
                let y = &mut rest[0];
                let pass = Forward {
                    par,
                    mode,
                    inputs: Earlier::new(x, before),
                    output: y,
                    workspace,
                };
                layer.forward(pass).map_err(|e| (i, e))?;
                after_layer(i, y);
            }
            Ok(())
        });
        result.map_err(|(i, e)| self.locate(i, e))?;
        self.last_forward = Some((mode, x.shape()));
        Ok(self.outputs.last().expect("a network has layers"))
    }

    /// The output of the last forward.
    pub fn output(&self) -> &Tensor {
        self.outputs.last().expect("a network has layers")
    }

    /// Every layer's output of the last forward, in order.
    pub fn layer_outputs(&self) -> &[Tensor] {
        &self.outputs
    }

    /// Adds to every parameter's gradient the gradient of a loss whose gradient with respect
    /// to the output is `d_output`, for the last forward, which must have been in training
    /// mode.
    pub fn backward(&mut self, threads: &Threads, d_output: &Tensor) -> Result<(), ShapeError> {
        self.backward_observed(threads, d_output, |_| {})
    }

    /// [`Network::backward`], calling `after_layer(i)` as each layer's backward finishes (for
    /// per-layer timings).
    pub fn backward_observed(
        &mut self,
        threads: &Threads,
        d_output: &Tensor,
        mut after_layer: impl FnMut(usize) + Send,
    ) -> Result<(), ShapeError> {
        let Some((Mode::Train, input_shape)) = self.last_forward else {
            return Err(ShapeError {
                what: "network backward".into(),
                expected: "a training forward first".into(),
                got: match self.last_forward {
                    Some((_, s)) => format!("an inference forward of {}", shape_string(s)),
                    None => "no forward".into(),
                },
            });
        };
        let out_shape = self.output().shape();
        if d_output.shape() != out_shape {
            return Err(ShapeError {
                what: format!("output gradient (for input {})", shape_string(input_shape)),
                expected: shape_string(out_shape),
                got: shape_string(d_output.shape()),
            });
        }
        let par = threads.par();
        let Self {
            layers,
            outputs,
            output_grads,
            train_input,
            workspace,
            ..
        } = self;
        // Each output's gradient is cleared just before the first layer (in backward's order)
        // that adds into it: the next layer, or a later route that takes it. Still in cache
        // when that layer writes, where clearing them all first would pass through memory.
        // A layer that may overwrite its input's gradient (a max pool) and alone writes it
        // overwrites it instead.
        let mut clear_before = vec![Vec::new(); layers.len()];
        let mut overwrites = vec![false; layers.len()];
        for j in 0..layers.len().saturating_sub(1) {
            let routes = layers
                .iter()
                .enumerate()
                .filter_map(|(r, layer)| layer.sources().contains(&j).then_some(r));
            let first_writer = routes.fold(j + 1, usize::max);
            if first_writer == j + 1 && layers[j + 1].may_overwrite_input_gradient() {
                overwrites[j + 1] = true;
                output_grads[j].resize(outputs[j].shape());
            } else {
                clear_before[first_writer].push(j);
            }
        }
        output_grads
            .last_mut()
            .expect("a network has layers")
            .copy_from(d_output);
        let result = threads.install(|| {
            for i in (0..layers.len()).rev() {
                for &j in &clear_before[i] {
                    output_grads[j].resize(outputs[j].shape());
                    output_grads[j].fill_zero(par);
                }
                let (grads_before, grads_rest) = output_grads.split_at_mut(i);
                let input = if i == 0 {
                    &*train_input
                } else {
                    &outputs[i - 1]
                };
                let pass = Backward {
                    par,
                    input,
                    output: &outputs[i],
                    output_grad: &grads_rest[0],
                    earlier_grads: grads_before,
                    accumulate: !overwrites[i],
                    workspace,
                };
                layers[i].backward(pass).map_err(|e| (i, e))?;
                after_layer(i);
            }
            Ok(())
        });
        result.map_err(|(i, e)| self.locate(i, e))
    }

    /// Sets every parameter gradient to zero.
    pub fn zero_grads(&mut self) {
        self.layers.iter_mut().for_each(Layer::zero_grads);
    }

    /// Every trainable parameter with its gradient, named PyTorch-style. Taking them declares
    /// the parameters changed (inference folds batch norm again).
    pub fn parameters(&mut self) -> Vec<Parameter<'_>> {
        let mut out = Vec::new();
        for (layer, named) in self.layers.iter_mut().zip(&self.spec.layers) {
            layer.parameters(&named.name, &mut out);
        }
        out
    }

    /// Every tensor that defines the model (parameters and batch norm's running statistics),
    /// named PyTorch-style `{layer}.{suffix}`, each kind's in its order (a convolution's:
    /// `conv.weight` `[out, in, k, k]`, `conv.bias`, `bn.weight`, `.bn.bias`,
    /// `.bn.running_mean`, `.bn.running_var`).
    pub fn named_tensors(&self) -> Vec<NamedTensor<'_>> {
        let mut out = Vec::new();
        for (layer, named) in self.layers.iter().zip(&self.spec.layers) {
            layer.tensors(&named.name, &mut out);
        }
        out
    }

    /// Mutable [`Network::named_tensors`], for loading a model; declares the parameters
    /// changed.
    pub fn named_tensors_mut(&mut self) -> Vec<NamedTensorMut<'_>> {
        let mut out = Vec::new();
        for (layer, named) in self.layers.iter_mut().zip(&self.spec.layers) {
            layer.tensors_mut(&named.name, &mut out);
        }
        out
    }

    /// The trainable tensors (no running statistics), in the order of
    /// [`Network::parameters`], without declaring anything changed.
    pub fn trainable_tensors(&self) -> Vec<NamedTensor<'_>> {
        self.named_tensors()
            .into_iter()
            .filter(|t| !t.name.ends_with("running_mean") && !t.name.ends_with("running_var"))
            .collect()
    }

    /// Number of trainable values.
    pub fn parameter_count(&self) -> usize {
        self.trainable_tensors()
            .iter()
            .map(|t| t.values.len())
            .sum()
    }
}
