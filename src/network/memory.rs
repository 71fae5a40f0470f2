//! What a network will cost before it is built: the tensors a specification declares (names
//! and shapes, as [`super::Network::named_tensors`] gives them) and the memory of an inference
//! at an input shape, computed from the specification alone, so that a model file or a
//! configuration can be checked against its tensor table and the documented limits before
//! anything in proportion to them is allocated.

use super::{NetworkSpec, SpecError};
use crate::layers::{Earlier, Features};
use crate::tensor::{shape_string, Shape};

/// Bytes of one f32.
const F32_BYTES: u64 = 4;

/// The most bytes one inference may need (parameters, the weight copies inference makes,
/// every layer's output and the shared workspace), so that a model whose embedded
/// configuration asks for an input of 8192x8192 is refused with a message instead of dying in
/// an allocation. Set above the published network's estimate at 1280x384, whose largest part
/// is the Winograd-transformed weights (BENCHMARKS.md, "Memory limits", has the figures).
pub const MAX_INFERENCE_BYTES: u64 = 3 << 30;

/// Bytes a training step holds per value of the layers' outputs: the f32 output and what the
/// backward pass keeps and computes beside it (batch norm's input and normalised values, the
/// activation's input, gradients, im2col panels): eight copies, from the peak memory of
/// training steps (BENCHMARKS.md, "Memory limits").
pub const TRAINING_BYTES_PER_OUTPUT: u64 = F32_BYTES * 8;

/// Bytes training holds per byte of parameters beyond the parameters themselves: their
/// gradients, Adam's two moments, and a checkpoint's copies of the three as it is written.
pub const TRAINING_STATE_COPIES: u64 = 6;

/// The memory a training step whose layers output `shapes` is estimated to need for its
/// activations ([`TRAINING_BYTES_PER_OUTPUT`] per output value).
pub(super) fn training_bytes(shapes: &[Shape]) -> u64 {
    shapes
        .iter()
        .fold(0u64, |n, &s| n.saturating_add(volume(s)))
        .saturating_mul(TRAINING_BYTES_PER_OUTPUT)
}

/// Memory that could not be allocated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot allocate {} for {what}: not enough memory", format_bytes(*bytes))]
pub struct AllocationError {
    /// What it was for, e.g. `layer 3 (backbone.2)'s output`.
    pub what: String,
    /// How many bytes.
    pub bytes: u64,
}

/// Makes sure that `bytes` can be had now, by reserving them and handing them back at once,
/// for buffers that grow infallibly in many places later (a training step's): a process that
/// cannot hold them gets an error naming `what` before any of them grows, not an abort in the
/// middle. An estimate, not a reservation: memory taken by others in between is not
/// accounted for.
pub fn probe_memory(bytes: u64, what: impl FnOnce() -> String) -> Result<(), AllocationError> {
    let mut probe: Vec<u8> = Vec::new();
    probe
        .try_reserve_exact(usize::try_from(bytes).unwrap_or(usize::MAX))
        .map_err(|_| AllocationError {
            what: what(),
            bytes,
        })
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
    /// What training holds beside the parameters and the activations: the parameters' state
    /// ([`TRAINING_STATE_COPIES`]) and the weight copies of validation's inference.
    pub fn training_state_bytes(&self) -> u64 {
        self.parameter_bytes
            .saturating_mul(TRAINING_STATE_COPIES)
            .saturating_add(self.weight_copy_bytes)
    }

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
    /// Every layer's output features (channels and cumulative stride), checking what
    /// [`super::Network::new`] checks, without allocating parameters.
    pub(super) fn features(&self) -> Result<Vec<Features>, SpecError> {
        let input = Features {
            channels: self.input_channels,
            stride: 1,
        };
        let mut features: Vec<Features> = Vec::with_capacity(self.layers.len());
        for (index, named) in self.layers.iter().enumerate() {
            let output = named
                .spec
                .output_features(Earlier::new(&input, &features))
                .map_err(|problem| SpecError {
                    index,
                    name: named.name.clone(),
                    problem,
                })?;
            features.push(output);
        }
        if features.is_empty() {
            return Err(SpecError {
                index: 0,
                name: "network".into(),
                problem: "a network needs at least one layer".into(),
            });
        }
        Ok(features)
    }

    /// Every tensor the built network holds, named and shaped as
    /// [`super::Network::named_tensors`] gives them, in that order.
    pub fn declared_tensors(&self) -> Result<Vec<DeclaredTensor>, SpecError> {
        let features = self.features()?;
        let mut out = Vec::new();
        for (i, named) in self.layers.iter().enumerate() {
            let input = match i {
                0 => self.input_channels,
                _ => features[i - 1].channels,
            };
            for (suffix, shape) in named.spec.declared_tensors(input) {
                out.push(DeclaredTensor {
                    name: format!("{}.{suffix}", named.name),
                    shape,
                });
            }
        }
        Ok(out)
    }

    /// The memory of an inference forward of `input` (`[n, channels, h, w]`), from the
    /// specification alone. Fails, naming the layer, where the input does not fit the network
    /// (a side smaller than a kernel, channels that differ).
    pub fn inference_memory(&self, input: Shape) -> Result<InferenceMemory, SpecError> {
        let features = self.features()?;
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
            let (out, layer) = named
                .spec
                .inference_memory(Earlier::new(&input, &shapes))
                .map_err(|problem| SpecError {
                    index,
                    name: named.name.clone(),
                    problem,
                })?;
            memory.parameters = memory.parameters.saturating_add(layer.parameters);
            memory.weight_copy_bytes = memory
                .weight_copy_bytes
                .saturating_add(f32_bytes(layer.weight_copy));
            transient = transient.max(layer.transient);
            workspace = workspace.max(layer.workspace);
            debug_assert_eq!(out[1], features[index].channels);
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
