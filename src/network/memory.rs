//! What a network will cost before it is built: the tensors a specification declares (names
//! and shapes, as [`super::Network::named_tensors`] gives them) and the memory of an inference
//! at an input shape, computed from the specification alone, so that a model file or a
//! configuration can be checked against its tensor table and the documented limits before
//! anything in proportion to them is allocated.

use super::{resolve_route, LayerSpec, NetworkSpec, SpecError};
use crate::layers::{GlobalAvgPool, MaxPool, Reorg, Route, Softmax};
use crate::tensor::{shape_string, Shape};
use kernels::im2col::ConvGeometry;
use kernels::{conv, direct, packed, winograd};

/// Bytes of one f32.
const F32_BYTES: u64 = 4;

/// The most bytes one inference may need (parameters, the weight copies inference makes,
/// every layer's output and the shared workspace), so that a model whose embedded
/// configuration asks for an input of 8192x8192 is refused with a message instead of dying in
/// an allocation. Set above the published network's estimate at 1280x384, whose largest part
/// is the Winograd-transformed weights (BENCHMARKS.md, "Memory limits", has the figures).
pub const MAX_INFERENCE_BYTES: u64 = 3 << 30;

/// Memory that could not be allocated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot allocate {} for {what}: not enough memory", format_bytes(*bytes))]
pub struct AllocationError {
    /// What it was for, e.g. `layer 3 (backbone.2)'s output`.
    pub what: String,
    /// How many bytes.
    pub bytes: u64,
}

/// A tensor a specification declares: its name and shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeclaredTensor {
    /// Its name, e.g. `backbone.0.conv.weight`.
    pub name: String,
    /// Its shape, e.g. `[32, 3, 3, 3]`.
    pub shape: Vec<usize>,
}

impl DeclaredTensor {
    /// Values it holds.
    pub fn len(&self) -> u64 {
        self.shape
            .iter()
            .fold(1u64, |n, &d| n.saturating_mul(d as u64))
    }

    /// Whether it holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The memory one inference of a network needs, by kind, in bytes. Every figure is an upper
/// bound of what the engine allocates for it; [`InferenceMemory::total`] is what is compared
/// with [`MAX_INFERENCE_BYTES`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InferenceMemory {
    /// Values of every tensor of the model (weights, biases, batch norm's parameters and
    /// statistics).
    pub parameters: u64,
    /// Bytes of those values as f32.
    pub parameter_bytes: u64,
    /// The copy of each convolution's weights that inference folds batch norm into (the
    /// largest form of its paths: plain, packed or Winograd-transformed), and the transient
    /// copies the largest layer is made through (its folded weights and the transform before
    /// it is packed).
    pub weight_copy_bytes: u64,
    /// The input and every layer's output.
    pub activation_bytes: u64,
    /// The workspace shared by every convolution (its largest need).
    pub workspace_bytes: u64,
}

impl InferenceMemory {
    /// Everything together.
    pub fn total(&self) -> u64 {
        self.parameter_bytes
            .saturating_add(self.weight_copy_bytes)
            .saturating_add(self.activation_bytes)
            .saturating_add(self.workspace_bytes)
    }
}

impl InferenceMemory {
    /// What exceeds [`MAX_INFERENCE_BYTES`], for a message (`one inference needs 9.6 GiB (...),
    /// more than the 3.0 GiB a model may use`), or `None` within it.
    pub fn excess(&self) -> Option<String> {
        (self.total() > MAX_INFERENCE_BYTES).then(|| {
            format!(
                "one inference needs {} ({} of parameters, {} of weight copies, {} of layer \
                 outputs, {} of workspace), more than the {} a model may use",
                format_bytes(self.total()),
                format_bytes(self.parameter_bytes),
                format_bytes(self.weight_copy_bytes),
                format_bytes(self.activation_bytes),
                format_bytes(self.workspace_bytes),
                format_bytes(MAX_INFERENCE_BYTES),
            )
        })
    }
}

/// Bytes of `values` f32 values.
fn f32_bytes(values: u64) -> u64 {
    values.saturating_mul(F32_BYTES)
}

/// Values of a shape, saturating.
fn volume(shape: Shape) -> u64 {
    shape.iter().fold(1u64, |n, &d| n.saturating_mul(d as u64))
}

/// A byte count for messages: `1.5 GiB`, `12.0 MiB`, `900 bytes`.
pub fn format_bytes(bytes: u64) -> String {
    const KIB: f64 = 1024.0;
    let b = bytes as f64;
    if b >= KIB * KIB * KIB {
        format!("{:.1} GiB", b / (KIB * KIB * KIB))
    } else if b >= KIB * KIB {
        format!("{:.1} MiB", b / (KIB * KIB))
    } else {
        format!("{bytes} bytes")
    }
}

impl NetworkSpec {
    /// Every layer's input and output channels and, for a route, its sources as absolute
    /// indices, checking what [`super::Network::new`] checks, without allocating parameters.
    pub(super) fn channels(&self) -> Result<Vec<(usize, usize)>, SpecError> {
        let mut channels: Vec<(usize, usize)> = Vec::with_capacity(self.layers.len());
        for (index, named) in self.layers.iter().enumerate() {
            let fail = |problem: String| SpecError {
                index,
                name: named.name.clone(),
                problem,
            };
            let input = channels.last().map_or(self.input_channels, |&(_, out)| out);
            let output = match &named.spec {
                &LayerSpec::Conv {
                    filters,
                    size,
                    stride,
                    ..
                } => {
                    if filters == 0 || size == 0 || stride == 0 {
                        return Err(fail("filters, size and stride must be at least 1".into()));
                    }
                    filters
                }
                &LayerSpec::MaxPool { size, stride } => {
                    if size == 0 || stride == 0 {
                        return Err(fail("size and stride must be at least 1".into()));
                    }
                    input
                }
                &LayerSpec::Reorg { stride, .. } => {
                    if stride == 0 {
                        return Err(fail("stride must be at least 1".into()));
                    }
                    input.saturating_mul(stride.saturating_mul(stride))
                }
                LayerSpec::Route { layers } => resolve_route(index, layers)
                    .map_err(fail)?
                    .iter()
                    .fold(0usize, |sum, &s| sum.saturating_add(channels[s].1)),
                LayerSpec::GlobalAvgPool | LayerSpec::Softmax => input,
            };
            channels.push((input, output));
        }
        if channels.is_empty() {
            return Err(SpecError {
                index: 0,
                name: "network".into(),
                problem: "a network needs at least one layer".into(),
            });
        }
        Ok(channels)
    }

    /// Every tensor the built network holds, named and shaped as
    /// [`super::Network::named_tensors`] gives them, in that order.
    pub fn declared_tensors(&self) -> Result<Vec<DeclaredTensor>, SpecError> {
        let channels = self.channels()?;
        let mut out = Vec::new();
        for (named, &(input, _)) in self.layers.iter().zip(&channels) {
            let LayerSpec::Conv {
                filters,
                size,
                batch_norm,
                ..
            } = named.spec
            else {
                continue;
            };
            let tensor = |suffix: &str, shape: Vec<usize>| DeclaredTensor {
                name: format!("{}.{suffix}", named.name),
                shape,
            };
            out.push(tensor("conv.weight", vec![filters, input, size, size]));
            if batch_norm {
                for suffix in ["bn.weight", "bn.bias", "bn.running_mean", "bn.running_var"] {
                    out.push(tensor(suffix, vec![filters]));
                }
            } else {
                out.push(tensor("conv.bias", vec![filters]));
            }
        }
        Ok(out)
    }

    /// The memory of an inference forward of `input` (`[n, channels, h, w]`), from the
    /// specification alone. Fails, naming the layer, where the input does not fit the network
    /// (a side smaller than a kernel, channels that differ).
    pub fn inference_memory(&self, input: Shape) -> Result<InferenceMemory, SpecError> {
        let channels = self.channels()?;
        let mut memory = InferenceMemory {
            activation_bytes: f32_bytes(volume(input)),
            ..InferenceMemory::default()
        };
        if input[1] != self.input_channels {
            return Err(SpecError {
                index: 0,
                name: self.layers[0].name.clone(),
                problem: format!(
                    "the input {} has {} channels, the network takes {}",
                    shape_string(input),
                    input[1],
                    self.input_channels
                ),
            });
        }
        let mut shapes: Vec<Shape> = Vec::with_capacity(self.layers.len());
        let (mut workspace, mut transient) = (0u64, 0u64);
        for (index, named) in self.layers.iter().enumerate() {
            let x = shapes.last().copied().unwrap_or(input);
            let fail = |problem: String| SpecError {
                index,
                name: named.name.clone(),
                problem,
            };
            let shape_fail = |e: crate::tensor::ShapeError| fail(e.to_string());
            let out = match &named.spec {
                &LayerSpec::Conv {
                    filters,
                    size,
                    stride,
                    pad,
                    batch_norm,
                    ..
                } => {
                    let g = ConvGeometry {
                        channels: x[1],
                        height: x[2],
                        width: x[3],
                        kernel: size,
                        stride,
                        pad,
                    };
                    if !g.is_valid() {
                        return Err(fail(format!(
                            "a {size}x{size} kernel with padding {pad} does not fit its input {}",
                            shape_string(x)
                        )));
                    }
                    let weights = (filters as u64)
                        .saturating_mul(x[1] as u64)
                        .saturating_mul((size * size) as u64);
                    let per_filter = if batch_norm { 4 } else { 1 };
                    let values = weights.saturating_add(per_filter * filters as u64);
                    memory.parameters = memory.parameters.saturating_add(values);
                    let packed = (filters.next_multiple_of(packed::MR) as u64)
                        .saturating_mul(weights / filters as u64);
                    let mut copy = weights.max(packed);
                    let mut need = conv::workspace_len(&g, x[0], filters) as u64;
                    if direct::pays(direct::Pass::Forward, &g, filters) {
                        need = need.max(direct::workspace_len(&g, x[0], filters) as u64);
                    }
                    if winograd::applies(&g) {
                        let variant = winograd::Variant::for_image(g.height, g.width);
                        let transformed = winograd::weights_len(variant, filters, x[1]);
                        copy = copy.max(transformed as u64);
                        need = need.max(winograd::workspace_len(&g, filters, variant) as u64);
                    }
                    transient = transient.max(weights.saturating_add(copy));
                    // The folded bias beside the copy.
                    copy = copy.saturating_add(filters as u64);
                    memory.weight_copy_bytes =
                        memory.weight_copy_bytes.saturating_add(f32_bytes(copy));
                    workspace = workspace.max(need);
                    [x[0], filters, g.out_h(), g.out_w()]
                }
                &LayerSpec::MaxPool { size, stride } => MaxPool::new(size, stride)
                    .output_shape(x)
                    .map_err(shape_fail)?,
                &LayerSpec::Reorg { stride, kind } => Reorg::new(stride, kind)
                    .output_shape(x)
                    .map_err(shape_fail)?,
                LayerSpec::Route { layers } => {
                    let sources = resolve_route(index, layers).map_err(fail)?;
                    let inputs: Vec<Shape> = sources.iter().map(|&s| shapes[s]).collect();
                    Route::new(sources)
                        .output_shape(&inputs)
                        .map_err(shape_fail)?
                }
                LayerSpec::GlobalAvgPool => GlobalAvgPool.output_shape(x),
                LayerSpec::Softmax => Softmax.output_shape(x).map_err(shape_fail)?,
            };
            debug_assert_eq!(out[1], channels[index].1);
            memory.activation_bytes = memory
                .activation_bytes
                .saturating_add(f32_bytes(volume(out)));
            shapes.push(out);
        }
        memory.parameter_bytes = f32_bytes(memory.parameters);
        memory.weight_copy_bytes = memory
            .weight_copy_bytes
            .saturating_add(f32_bytes(transient));
        memory.workspace_bytes = f32_bytes(workspace);
        Ok(memory)
    }
}
