//! The engine side of weight files: a network's tensors to and from named tensors (our
//! `.adw` container and safetensors share the PyTorch-style names of
//! [`Network::named_tensors`]), Darknet's `.weights` float stream in its layer order, and
//! copying darknet19's backbone from the ImageNet classifier into a detector.

use crate::network::Network;
use anchordist_weights::{DType, DarknetError, DarknetHeader, DarknetWeights, Tensor, TensorView};

/// Why weights could not be loaded into a network.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WeightsError {
    /// The file's Darknet stream is malformed or does not fit the network.
    #[error("Darknet weights: {0}")]
    Darknet(DarknetError),
    /// A tensor the network needs is not in the file.
    #[error("tensor `{name}` (shape {shape:?}) is missing from the file: it was saved from a different network")]
    Missing {
        /// The tensor's name.
        name: String,
        /// Its shape in the network.
        shape: Vec<usize>,
    },
    /// A tensor has another shape than the network's.
    #[error("tensor `{name}` has shape {found:?} in the file but {expected:?} in the network")]
    Shape {
        /// The tensor's name.
        name: String,
        /// In the network.
        expected: Vec<usize>,
        /// In the file.
        found: Vec<usize>,
    },
    /// A tensor's values could not be read as floats.
    #[error("tensor `{name}`: {message}")]
    Values {
        /// The tensor's name.
        name: String,
        /// What went wrong.
        message: String,
    },
    /// A value is NaN or infinite.
    #[error("tensor `{name}`: value {index} is {value}: weights must be finite")]
    NonFinite {
        /// The tensor's name.
        name: String,
        /// The value's index in row-major order.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A batch norm's running variance is negative (its square root would be NaN).
    #[error("tensor `{name}`: variance {index} is {value}: a batch norm's running variance cannot be negative")]
    NegativeVariance {
        /// The tensor's name.
        name: String,
        /// The channel.
        index: usize,
        /// The variance.
        value: f32,
    },
    /// A value is beyond the range of the type it is to be stored as.
    #[error("tensor `{name}`: value {index} is {value}, beyond the largest {dtype:?} ({max}): store the model as f32 or bf16")]
    Overflow {
        /// The tensor's name.
        name: String,
        /// The value's index in row-major order.
        index: usize,
        /// The value.
        value: f32,
        /// The type asked for.
        dtype: DType,
        /// The largest finite value of that type.
        max: f32,
    },
    /// The file has tensors the network does not.
    #[error("the file has {count} tensors the network does not, e.g. `{example}`: it was saved from a different network")]
    Unexpected {
        /// How many.
        count: usize,
        /// One of them.
        example: String,
    },
}

// By hand rather than `#[from]`: the message already holds the Darknet error, so it is not
// also this error's source (an error chain would print it twice).
impl From<DarknetError> for WeightsError {
    fn from(error: DarknetError) -> Self {
        Self::Darknet(error)
    }
}

/// Every tensor of the network as an f32 container tensor.
pub fn to_tensors(net: &Network) -> Vec<Tensor> {
    net.named_tensors()
        .into_iter()
        .map(|t| {
            Tensor::from_f32_as(t.name, t.shape, t.values, DType::F32)
                .expect("f32 and a matching shape")
        })
        .collect()
}

/// Every tensor of the network stored as `dtype` (F32, F16 or BF16; rounded to nearest).
/// Refuses a network whose values [`check_values`] refuses, or one with a value that `dtype`
/// cannot hold (beyond f16's 65504), naming the tensor: the file would not load.
pub fn to_tensors_as(net: &Network, dtype: DType) -> Result<Vec<Tensor>, WeightsError> {
    check_values(net)?;
    net.named_tensors()
        .into_iter()
        .map(|t| {
            let tensor =
                Tensor::from_f32_as(t.name.clone(), t.shape, t.values, dtype).map_err(|e| {
                    WeightsError::Values {
                        name: t.name.clone(),
                        message: e.to_string(),
                    }
                })?;
            match tensor.view().first_non_finite() {
                None => Ok(tensor),
                Some(found) => Err(WeightsError::Overflow {
                    name: t.name,
                    index: found.index,
                    value: t.values[found.index],
                    dtype,
                    max: largest_finite(dtype),
                }),
            }
        })
        .collect()
}

/// The largest finite value of a float storage type.
fn largest_finite(dtype: DType) -> f32 {
    match dtype {
        DType::F16 => 65504.0,
        DType::BF16 => f32::from_bits(0x7f7f_0000),
        _ => f32::MAX,
    }
}

/// Checks that every value of the network is finite and that every batch norm's running
/// variance is at least 0; a network failing this detects nothing (its outputs are NaN), so
/// importers refuse it, naming the first bad tensor.
pub fn check_values(net: &Network) -> Result<(), WeightsError> {
    for t in net.named_tensors() {
        if let Some((index, &value)) = t.values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(WeightsError::NonFinite {
                name: t.name,
                index,
                value,
            });
        }
        if t.name.ends_with("running_var") {
            if let Some((index, &value)) = t.values.iter().enumerate().find(|(_, v)| **v < 0.0) {
                return Err(WeightsError::NegativeVariance {
                    name: t.name,
                    index,
                    value,
                });
            }
        }
    }
    Ok(())
}

/// Loads every network tensor from `file` by name, checking shapes; with `exact`, a file
/// tensor the network does not have is an error too. Tensors whose names pass `skip` (such as
/// optimiser state in a checkpoint) are passed over.
pub fn load_tensors<'a>(
    net: &mut Network,
    file: impl Iterator<Item = TensorView<'a>>,
    exact: bool,
    skip: impl Fn(&str) -> bool,
) -> Result<(), WeightsError> {
    let file: Vec<TensorView<'a>> = file.filter(|t| !skip(t.name())).collect();
    let mut used = 0;
    for t in net.named_tensors_mut() {
        let Some(view) = file.iter().find(|v| v.name() == t.name) else {
            return Err(WeightsError::Missing {
                name: t.name,
                shape: t.shape,
            });
        };
        if view.shape() != t.shape.as_slice() {
            return Err(WeightsError::Shape {
                name: t.name,
                expected: t.shape,
                found: view.shape().to_vec(),
            });
        }
        let values = view.to_f32().map_err(|e| WeightsError::Values {
            name: t.name.clone(),
            message: e.to_string(),
        })?;
        t.values.copy_from_slice(&values);
        used += 1;
    }
    if exact && used < file.len() {
        let names: Vec<String> = net.named_tensors().into_iter().map(|t| t.name).collect();
        let extra: Vec<&TensorView> = file
            .iter()
            .filter(|v| !names.iter().any(|n| n == v.name()))
            .collect();
        if let Some(first) = extra.first() {
            return Err(WeightsError::Unexpected {
                count: extra.len(),
                example: first.name().to_string(),
            });
        }
    }
    check_values(net)
}

/// Reads a Darknet `.weights` stream into the network's layers, in layer order, each kind's
/// tensors in Darknet's order ([`crate::layers::LayerOps::read_darknet`]; per convolution its
/// biases (batch norm's beta when it has batch norm), then with batch norm its scales, rolling
/// means and rolling variances, then its weights `[out][in][kh][kw]`). The stream must end
/// exactly after the last layer's. Batch norm's epsilon is set to Darknet's 1e-6 (Darknet
/// divides by `sqrt(var) + 1e-6`; the difference is far below f32 resolution for any trained
/// variance).
pub fn load_darknet(net: &mut Network, bytes: &[u8]) -> Result<DarknetHeader, WeightsError> {
    let mut stream = DarknetWeights::parse(bytes)?;
    let header = *stream.header();
    for layer in net.layers_mut() {
        layer.read_darknet(&mut stream)?;
    }
    stream.finish()?;
    check_values(net)?;
    Ok(header)
}

/// The network's layers' tensors as a Darknet `.weights` stream (the inverse of
/// [`load_darknet`]), for exchanging models with Darknet.
pub fn to_darknet(net: &Network, header: &DarknetHeader) -> Result<Vec<u8>, WeightsError> {
    let mut floats = Vec::new();
    for layer in net.layers() {
        layer.write_darknet(&mut floats);
    }
    Ok(anchordist_weights::darknet::to_bytes(header, &floats)?)
}

/// Copies every `backbone.*` tensor of `from` into `to` (darknet19's 18 convolutions from
/// the ImageNet classifier into a detector, as the published method starts). Returns how many
/// tensors were copied.
pub fn copy_backbone(from: &Network, to: &mut Network) -> Result<usize, WeightsError> {
    let source = from.named_tensors();
    let mut copied = 0;
    for t in to.named_tensors_mut() {
        if !t.name.starts_with("backbone.") {
            continue;
        }
        let Some(s) = source.iter().find(|s| s.name == t.name) else {
            return Err(WeightsError::Missing {
                name: t.name,
                shape: t.shape,
            });
        };
        if s.shape != t.shape {
            return Err(WeightsError::Shape {
                name: t.name,
                expected: t.shape,
                found: s.shape.clone(),
            });
        }
        t.values.copy_from_slice(s.values);
        copied += 1;
    }
    Ok(copied)
}
