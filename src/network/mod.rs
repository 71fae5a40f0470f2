//! A network assembled from a list of layers, run forward in order and backward in reverse,
//! by hand (no tape).
//!
//! The network owns every layer's output and output gradient and one convolution workspace,
//! all sized on the first pass of an input shape and reused after, so steady-state inference
//! allocates nothing. All work runs inside the [`Threads`] pool: convolutions parallelise
//! inside the GEMM over one image at a time, never over the batch as well.

pub mod memory;
pub mod spec;

pub use memory::{AllocationError, DeclaredTensor, InferenceMemory, MAX_INFERENCE_BYTES};
pub use spec::{DetectorShape, LayerSpec, NamedLayer, NetworkSpec, MAX_ROUTE_SOURCES};

use crate::layers::{
    BatchNorm, Conv, ConvBlock, GlobalAvgPool, MaxPool, Mode, NamedTensor, NamedTensorMut,
    Parameter, Reorg, Route, Softmax,
};
use crate::rng::Rng;
use crate::tensor::{shape_string, Shape, ShapeError, Tensor};
use crate::Threads;
use kernels::aligned::AlignedVec;
use kernels::im2col::ConvGeometry;

/// A layer of a built network.
#[derive(Debug, Clone)]
pub enum Layer {
    /// Convolution, batch norm, activation.
    Conv(Box<ConvBlock>),
    /// Max pool.
    MaxPool(MaxPool),
    /// Reorg.
    Reorg(Reorg),
    /// Concatenation of earlier outputs.
    Route(Route),
    /// Global average pool.
    GlobalAvgPool(GlobalAvgPool),
    /// Softmax over channels.
    Softmax(Softmax),
}

impl Layer {
    /// A short description, e.g. `conv3x3/1-64 bn leaky` or `maxpool 2x2/2`.
    pub fn describe(&self) -> String {
        match self {
            Layer::Conv(block) => block.describe(),
            Layer::MaxPool(p) => format!("maxpool {0}x{0}/{1}", p.size, p.stride),
            Layer::Reorg(r) => format!("reorg /{} {:?}", r.stride, r.kind),
            Layer::Route(r) => format!("route {:?}", r.sources),
            Layer::GlobalAvgPool(_) => "avgpool".into(),
            Layer::Softmax(_) => "softmax".into(),
        }
    }
}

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
    checked_input: Option<Shape>,
}

fn resolve_route(index: usize, sources: &[isize]) -> Result<Vec<usize>, String> {
    if sources.is_empty() || sources.len() > MAX_ROUTE_SOURCES {
        return Err(format!(
            "a route takes 1 to {MAX_ROUTE_SOURCES} layers, got {}",
            sources.len()
        ));
    }
    let mut resolved = Vec::with_capacity(sources.len());
    for &s in sources {
        let abs = if s < 0 { index as isize + s } else { s };
        if abs < 0 || abs as usize >= index {
            return Err(format!("route source {s} is not an earlier layer"));
        }
        if resolved.contains(&(abs as usize)) {
            return Err(format!("route source {s} is given twice"));
        }
        resolved.push(abs as usize);
    }
    Ok(resolved)
}

impl Network {
    /// Builds the layers of `spec` with weights drawn from `seed` (He-normal convolutions,
    /// identity batch norms; the last convolution starts small so that early outputs stay
    /// near zero).
    pub fn new(spec: NetworkSpec, seed: u64) -> Result<Self, SpecError> {
        let channels = spec.channels()?;
        let mut rng = Rng::new(seed);
        let mut layers = Vec::with_capacity(spec.layers.len());
        let last_conv = spec
            .layers
            .iter()
            .rposition(|l| matches!(l.spec, LayerSpec::Conv { .. }));
        for (index, (named, &(in_channels, _))) in spec.layers.iter().zip(&channels).enumerate() {
            let layer = match &named.spec {
                &LayerSpec::Conv {
                    filters,
                    size,
                    stride,
                    pad,
                    batch_norm,
                    activation,
                } => {
                    let gain = if Some(index) == last_conv { 0.1 } else { 1.0 };
                    let mut layer_rng = rng.fork();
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
                    .map_err(|e| SpecError {
                        index,
                        name: named.name.clone(),
                        problem: format!(
                            "cannot allocate the {} weights of a {filters}-filter \
                             {size}x{size} convolution over {in_channels} channels: {e}",
                            memory::format_bytes(4 * (filters * in_channels * size * size) as u64)
                        ),
                    })?;
                    let bn = batch_norm.then(|| BatchNorm::new(filters));
                    Layer::Conv(Box::new(ConvBlock::new(conv, bn, activation)))
                }
                &LayerSpec::MaxPool { size, stride } => Layer::MaxPool(MaxPool::new(size, stride)),
                &LayerSpec::Reorg { stride, kind } => Layer::Reorg(Reorg::new(stride, kind)),
                LayerSpec::Route { layers: sources } => {
                    let sources = resolve_route(index, sources).map_err(|problem| SpecError {
                        index,
                        name: named.name.clone(),
                        problem,
                    })?;
                    Layer::Route(Route::new(sources))
                }
                LayerSpec::GlobalAvgPool => Layer::GlobalAvgPool(GlobalAvgPool),
                LayerSpec::Softmax => Layer::Softmax(Softmax),
            };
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
            checked_input: None,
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
            let x = shapes.last().copied().unwrap_or(input);
            let out = match layer {
                Layer::Conv(b) => b.conv.output_shape(x),
                Layer::MaxPool(p) => p.output_shape(x),
                Layer::Reorg(r) => r.output_shape(x),
                Layer::Route(r) => {
                    let sources: Vec<Shape> = r.sources.iter().map(|&s| shapes[s]).collect();
                    r.output_shape(&sources)
                }
                Layer::GlobalAvgPool(g) => Ok(g.output_shape(x)),
                Layer::Softmax(s) => s.output_shape(x),
            }
            .map_err(|e| self.locate(i, e))?;
            shapes.push(out);
        }
        Ok(shapes)
    }

    /// Allocates, fallibly, the buffers an inference forward of `input` grows: every layer's
    /// output, the shared workspace and each convolution's copy of its weights for the path
    /// it takes there, so that a first forward whose memory cannot be had is an error here
    /// instead of an abort there. An input that does not fit the network is left to
    /// [`Network::forward`], which names the layer.
    pub fn reserve_inference(&mut self, input: Shape) -> Result<(), AllocationError> {
        let Ok(shapes) = self.output_shapes(input) else {
            return Ok(());
        };
        let workspace = self
            .spec
            .inference_memory(input)
            .map_or(0, |m| m.workspace_bytes / 4);
        for (i, (output, &shape)) in self.outputs.iter_mut().zip(&shapes).enumerate() {
            output.try_reserve(shape).map_err(|_| AllocationError {
                what: format!("layer {i} ({})'s output", self.spec.layers[i].name),
                bytes: 4 * shape.iter().product::<usize>() as u64,
            })?;
        }
        let values = usize::try_from(workspace).unwrap_or(usize::MAX);
        self.workspace
            .try_reserve(values)
            .map_err(|_| AllocationError {
                what: "the convolutions' workspace".into(),
                bytes: workspace.saturating_mul(4),
            })?;
        for (i, layer) in self.layers.iter_mut().enumerate() {
            if let Layer::Conv(b) = layer {
                let x = if i == 0 { input } else { shapes[i - 1] };
                b.reserve_inference(x).map_err(|e| AllocationError {
                    what: format!(
                        "layer {i} ({})'s weights for inference",
                        self.spec.layers[i].name
                    ),
                    bytes: e.bytes as u64,
                })?;
            }
        }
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

    /// Runs the network on `x` (`[n, input channels, h, w]`) and returns its output.
    pub fn forward(
        &mut self,
        threads: &Threads,
        x: &Tensor,
        mode: Mode,
    ) -> Result<&Tensor, ShapeError> {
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
    ) -> Result<&Tensor, ShapeError> {
        if self.checked_input != Some(x.shape()) {
            self.output_shapes(x.shape())?;
            self.checked_input = Some(x.shape());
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
                let input = if i == 0 { x } else { &before[i - 1] };
                match layer {
                    Layer::Conv(b) => b.forward(par, mode, input, y, workspace),
                    Layer::MaxPool(p) => p.forward(par, mode, input, y),
                    Layer::Reorg(r) => r.forward(input, y),
                    Layer::Route(r) => {
                        let mut sources: [&Tensor; MAX_ROUTE_SOURCES] = [x; MAX_ROUTE_SOURCES];
                        for (slot, &s) in sources.iter_mut().zip(&r.sources) {
                            *slot = &before[s];
                        }
                        r.forward(&sources[..r.sources.len()], y)
                    }
                    Layer::GlobalAvgPool(g) => {
                        g.forward(input, y);
                        Ok(())
                    }
                    Layer::Softmax(s) => s.forward(input, y),
                }
                .map_err(|e| (i, e))?;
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
        // A max pool that alone writes its input's gradient overwrites it instead.
        let mut clear_before = vec![Vec::new(); layers.len()];
        let mut overwrites = vec![false; layers.len()];
        for j in 0..layers.len().saturating_sub(1) {
            let routes = layers
                .iter()
                .enumerate()
                .filter_map(|(r, layer)| match layer {
                    Layer::Route(route) if route.sources.contains(&j) => Some(r),
                    _ => None,
                });
            let first_writer = routes.fold(j + 1, usize::max);
            if first_writer == j + 1 && matches!(layers[j + 1], Layer::MaxPool(_)) {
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
                let dy = &grads_rest[0];
                let x = if i == 0 {
                    &*train_input
                } else {
                    &outputs[i - 1]
                };
                let dx = if i == 0 {
                    None
                } else {
                    grads_before.get_mut(i - 1)
                };
                match &mut layers[i] {
                    Layer::Conv(b) => b.backward(par, x, &outputs[i], dy, dx, workspace),
                    Layer::MaxPool(p) => {
                        let accumulate = !overwrites[i];
                        dx.map_or(Ok(()), |dx| p.backward(par, dy, dx, accumulate))
                    }
                    Layer::Reorg(r) => dx.map_or(Ok(()), |dx| r.backward(dy, dx)),
                    Layer::GlobalAvgPool(g) => dx.map_or(Ok(()), |dx| g.backward(dy, dx)),
                    Layer::Softmax(s) => dx.map_or(Ok(()), |dx| s.backward(&outputs[i], dy, dx)),
                    Layer::Route(r) => {
                        let mut slots: Vec<Option<&mut Tensor>> =
                            (0..r.sources.len()).map(|_| None).collect();
                        for (j, g) in grads_before.iter_mut().enumerate() {
                            if let Some(pos) = r.sources.iter().position(|&s| s == j) {
                                slots[pos] = Some(g);
                            }
                        }
                        let mut dxs: Vec<&mut Tensor> = slots.into_iter().flatten().collect();
                        r.backward(dy, &mut dxs)
                    }
                }
                .map_err(|e| (i, e))?;
                after_layer(i);
            }
            Ok(())
        });
        result.map_err(|(i, e)| self.locate(i, e))
    }

    /// Sets every parameter gradient to zero.
    pub fn zero_grads(&mut self) {
        for b in self.conv_blocks_mut() {
            b.conv.grad_weights.fill(0.0);
            if let Some(g) = &mut b.conv.grad_bias {
                g.fill(0.0);
            }
            if let Some(bn) = &mut b.batch_norm {
                bn.grad_gamma.fill(0.0);
                bn.grad_beta.fill(0.0);
            }
        }
    }

    /// Every trainable parameter with its gradient, named PyTorch-style. Taking them declares
    /// the parameters changed (inference folds batch norm again).
    pub fn parameters(&mut self) -> Vec<Parameter<'_>> {
        let mut out = Vec::new();
        for (layer, named) in self.layers.iter_mut().zip(&self.spec.layers) {
            let Layer::Conv(b) = layer else { continue };
            b.parameters_changed();
            b.conv.allocate_grads();
            let name = &named.name;
            out.push(Parameter {
                name: format!("{name}.conv.weight"),
                values: &mut b.conv.weights,
                grad: &b.conv.grad_weights,
            });
            if let (Some(bias), Some(grad)) = (&mut b.conv.bias, &b.conv.grad_bias) {
                out.push(Parameter {
                    name: format!("{name}.conv.bias"),
                    values: bias,
                    grad,
                });
            }
            if let Some(bn) = &mut b.batch_norm {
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
        out
    }

    /// Every tensor that defines the model (parameters and batch norm's running statistics),
    /// named PyTorch-style: `{layer}.conv.weight` `[out, in, k, k]`, `{layer}.conv.bias`,
    /// `{layer}.bn.weight`, `.bn.bias`, `.bn.running_mean`, `.bn.running_var`.
    pub fn named_tensors(&self) -> Vec<NamedTensor<'_>> {
        let mut out = Vec::new();
        for (layer, named) in self.layers.iter().zip(&self.spec.layers) {
            let Layer::Conv(b) = layer else { continue };
            let (c, name) = (&b.conv, &named.name);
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
            if let Some(bn) = &b.batch_norm {
                out.push(tensor("bn.weight", vec![c.filters], &bn.gamma));
                out.push(tensor("bn.bias", vec![c.filters], &bn.beta));
                out.push(tensor("bn.running_mean", vec![c.filters], &bn.running_mean));
                out.push(tensor("bn.running_var", vec![c.filters], &bn.running_var));
            }
        }
        out
    }

    /// Mutable [`Network::named_tensors`], for loading a model; declares the parameters
    /// changed.
    pub fn named_tensors_mut(&mut self) -> Vec<NamedTensorMut<'_>> {
        let mut out = Vec::new();
        for (layer, named) in self.layers.iter_mut().zip(&self.spec.layers) {
            let Layer::Conv(b) = layer else { continue };
            b.parameters_changed();
            let name = &named.name;
            let c = &mut b.conv;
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
            if let Some(bn) = &mut b.batch_norm {
                let f = bn.channels();
                out.push(tensor("bn.weight", vec![f], &mut bn.gamma));
                out.push(tensor("bn.bias", vec![f], &mut bn.beta));
                out.push(tensor("bn.running_mean", vec![f], &mut bn.running_mean));
                out.push(tensor("bn.running_var", vec![f], &mut bn.running_var));
            }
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
