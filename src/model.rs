//! A model: its configuration (the `.cfg` text with the anchor-distance head) and its network
//! with weights, saved to and loaded from our `.adw` container (`weights_format/FORMAT.md`).
//!
//! The file holds the configuration text, the anchors (distance and prior box per predictor)
//! and every tensor by its PyTorch-style name; a training checkpoint is the same file with the
//! optimiser's moments (`optim.adam_m.*`, `optim.adam_v.*`) and the training state in its
//! metadata, so any checkpoint is also a model.

use std::path::{Path, PathBuf};

use std::collections::HashMap;
use std::io::Read;

use crate::config::{ConfigError, ModelConfig};
use crate::files::FileError;
use crate::head::INITIAL_LOG_VARIANCE;
use crate::layers::ConvSpec;
use crate::network::memory::format_bytes;
use crate::network::LayerSpec;
use crate::network::{Network, SpecError};
use crate::weights::{load_darknet, load_tensors, to_tensors, to_tensors_as, WeightsError};
use anchordist_weights::checkpoint::split_optim_name;
use anchordist_weights::{
    AdwError, AdwFile, AdwHeader, AdwReader, AlignedBytes, Anchor, DType, DarknetError,
    DarknetHeader, NonFinite, TensorView, WeightFile,
};

pub mod interchange;

/// Bytes of the narrowest float a model file may store its tensors as (F16 or BF16): a file
/// holding fewer than this many bytes per declared parameter cannot be that model.
const SMALLEST_FLOAT_BYTES: u64 = 2;

/// The longest Darknet `.weights` header, in bytes.
const DARKNET_HEADER_MAX: u64 = 20;

/// Why a model could not be built, loaded or saved.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The configuration text is invalid.
    #[error("{origin}: model configuration: {error}")]
    Config {
        /// The file (or `configuration` when built in memory).
        origin: String,
        /// What is wrong.
        error: Box<ConfigError>,
    },
    /// The configuration describes no buildable network.
    #[error("{origin}: {error}")]
    Spec {
        /// The file.
        origin: String,
        /// What is wrong.
        error: SpecError,
    },
    /// The container is malformed.
    #[error("{origin}: {error}")]
    File {
        /// The file.
        origin: String,
        /// What is wrong.
        error: Box<AdwError>,
    },
    /// The tensors do not fit the network.
    #[error("{origin}: {error}")]
    Weights {
        /// The file.
        origin: String,
        /// What is wrong.
        error: Box<WeightsError>,
    },
    /// A weight is NaN or infinite.
    #[error("{origin}: {error}")]
    NonFinite {
        /// The file.
        origin: String,
        /// Which value.
        error: NonFinite,
    },
    /// The configuration declares more parameters than the file has bytes for (so some
    /// tensors are missing).
    #[error(
        "{origin}: the configuration declares {parameters} parameters ({} even as 16-bit \
         floats), but the file holds {data_bytes} bytes of tensor data (no tensor `{missing}`, \
         for one): the file does not hold this configuration's model",
        format_bytes(parameters.saturating_mul(SMALLEST_FLOAT_BYTES))
    )]
    Undersized {
        /// The file.
        origin: String,
        /// Values of every tensor the configuration declares.
        parameters: u64,
        /// Bytes after the file's header.
        data_bytes: u64,
        /// The first declared tensor the file lacks.
        missing: String,
    },
    /// The file could not be read.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
}

/// Why a model's configuration file could not be read, naming the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigFileError {
    /// The file could not be read.
    #[error(transparent)]
    Read(#[from] FileError),
    /// The file is not a valid configuration.
    #[error("{}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the line.
        #[source]
        source: Box<ConfigError>,
    },
}

/// The model configuration (`.cfg` text: a detector of ours or a Darknet network) in the
/// file at `path`.
pub fn read_config(path: &Path) -> Result<ModelConfig, ConfigFileError> {
    let text = std::fs::read(path).map_err(FileError::at("reading", path))?;
    ModelConfig::from_cfg_bytes(&text).map_err(|source| ConfigFileError::Parse {
        path: path.to_path_buf(),
        source: Box::new(source),
    })
}

/// A configuration and the network it describes.
#[derive(Debug, Clone)]
pub struct Model {
    /// What the model is.
    pub config: ModelConfig,
    /// Its layers and weights.
    pub network: Network,
}

impl Model {
    /// A model with freshly initialised weights; a head's distance log-variances start at
    /// [`INITIAL_LOG_VARIANCE`].
    pub fn new(config: ModelConfig, seed: u64) -> Result<Self, ModelError> {
        let mut network =
            Network::new(config.network.clone(), seed).map_err(|source| ModelError::Spec {
                origin: "configuration".into(),
                error: source,
            })?;
        if let Some(head) = config.head.as_ref().filter(|h| h.distance_uncertainty) {
            let first = head
                .log_variance_channel(0)
                .expect("the head has log-variances");
            if let Some(bias) = head_bias(&mut network) {
                bias.values[first..].fill(INITIAL_LOG_VARIANCE);
            }
        }
        Ok(Self { config, network })
    }

    /// The container holding this model: configuration text, anchors and f32 tensors.
    pub fn to_weight_file(&self) -> WeightFile {
        let mut file = self.weight_file_without_tensors();
        file.tensors = to_tensors(&self.network);
        file
    }

    /// [`Model::to_weight_file`] with the tensors stored as `dtype` (F16 or BF16 halve the
    /// file; loading widens them back to f32); refuses non-finite values, negative batch norm
    /// variances and values `dtype` cannot hold, naming the tensor.
    pub fn to_weight_file_as(&self, dtype: DType) -> Result<WeightFile, WeightsError> {
        let mut file = self.weight_file_without_tensors();
        file.tensors = to_tensors_as(&self.network, dtype)?;
        Ok(file)
    }

    /// The configuration text and the anchors.
    fn weight_file_without_tensors(&self) -> WeightFile {
        let mut file = WeightFile::new(self.config.to_cfg());
        if let Some(head) = &self.config.head {
            file.anchors = head
                .anchor_distances
                .iter()
                .zip(&head.prior_boxes)
                .map(|(&distance, &[w, h])| Anchor {
                    distance,
                    prior_width: w,
                    prior_height: h,
                })
                .collect();
        }
        file
    }

    /// Writes the model atomically.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        self.to_weight_file()
            .save(path)
            .map_err(|source| ModelError::File {
                origin: path.display().to_string(),
                error: Box::new(source),
            })
    }

    /// The configuration of a model file's header, checked against the file before any
    /// network is built: the configuration within the documented limits (see
    /// [`crate::config`]: its parameters and the memory of one inference at its input size),
    /// the file big enough for the parameters it declares, and every tensor of the network in
    /// the tensor table with its shape. So a file whose configuration was changed (a larger
    /// input, wider layers) is refused at once, naming the field or the tensor, without
    /// allocating for what it declares. `origin` names the file in errors.
    pub fn check_header(header: &AdwHeader<'_>, origin: &str) -> Result<ModelConfig, ModelError> {
        let config =
            ModelConfig::from_cfg(header.config_text()).map_err(|source| ModelError::Config {
                origin: origin.into(),
                error: Box::new(source),
            })?;
        let declared = declared_tensors(&config, origin)?;
        let table: HashMap<&str, &[usize]> = header.table().map(|t| (t.name, t.shape)).collect();
        let parameters = declared.iter().fold(0u64, |n, t| n.saturating_add(t.len()));
        let data_bytes = header.file_len().saturating_sub(header.header_len());
        compare_declared(declared, &table, origin, |name, shape| {
            if parameters.saturating_mul(SMALLEST_FLOAT_BYTES) > data_bytes {
                ModelError::Undersized {
                    origin: origin.into(),
                    parameters,
                    data_bytes,
                    missing: name,
                }
            } else {
                ModelError::Weights {
                    origin: origin.into(),
                    error: Box::new(WeightsError::Missing { name, shape }),
                }
            }
        })?;
        Ok(config)
    }

    /// Reads a model (or the model of a checkpoint) from an `.adw` file's bytes; `origin`
    /// names it in errors. The header is checked first ([`Model::check_header`]); every tensor
    /// of the network must be present with its shape and finite; optimiser state is passed
    /// over.
    pub fn from_adw(reader: &AdwReader<'_>, origin: &str) -> Result<Self, ModelError> {
        let config = Self::check_header(reader.header(), origin)?;
        reader
            .check_finite()
            .map_err(|source| ModelError::NonFinite {
                origin: origin.into(),
                error: source,
            })?;
        let mut model = Self::new(config, 0).map_err(|e| match e {
            ModelError::Spec { error: source, .. } => ModelError::Spec {
                origin: origin.into(),
                error: source,
            },
            other => other,
        })?;
        load_tensors(&mut model.network, reader.tensors(), true, |name| {
            split_optim_name(name).is_some()
        })
        .map_err(|source| ModelError::Weights {
            origin: origin.into(),
            error: Box::new(source),
        })?;
        Ok(model)
    }

    /// Reads a model from bytes (for a model baked into a binary with `include_bytes!`).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ModelError> {
        let reader = AdwReader::parse(bytes).map_err(|source| ModelError::File {
            origin: "model bytes".into(),
            error: Box::new(source),
        })?;
        Self::from_adw(&reader, "model bytes")
    }

    /// The bytes of the model file (or checkpoint) at `path`, for [`AdwReader::parse`] and
    /// [`Model::from_adw`]: its header is read and checked ([`Model::check_header`]) before
    /// its body is read, so that a file is refused for what it declares without reading (or
    /// allocating) its size.
    pub fn read_file(path: &Path) -> Result<AlignedBytes, ModelError> {
        let origin = path.display().to_string();
        let file = AdwFile::open(path).map_err(|e| file_error(&origin, e))?;
        Self::check_header(&file.header(), &origin)?;
        file.read_all().map_err(|e| file_error(&origin, e))
    }

    /// Reads a model from a file (see [`Model::read_file`]).
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let bytes = Self::read_file(path)?;
        let origin = path.display().to_string();
        let reader = AdwReader::parse(bytes.as_bytes()).map_err(|e| file_error(&origin, e))?;
        Self::from_adw(&reader, &origin)
    }
}

impl Model {
    /// Adds `offsets[p]` to predictor p's distance log-variance (the bias of its output
    /// channel), scaling its sigmas by `exp(offsets[p] / 2)`; `false`, changing nothing,
    /// unless the model's head has log-variances and `offsets` one per predictor.
    pub fn shift_log_variances(&mut self, offsets: &[f64]) -> bool {
        let Some(head) = self.config.head.as_ref() else {
            return false;
        };
        if !head.distance_uncertainty || offsets.len() != head.predictors() {
            return false;
        }
        let first = head
            .log_variance_channel(0)
            .expect("the head has log-variances");
        let Some(bias) = head_bias(&mut self.network) else {
            return false;
        };
        for (b, offset) in bias.values[first..].iter_mut().zip(offsets) {
            *b += *offset as f32;
        }
        true
    }

    /// Maps every predictor's objectness logit `to` to `scale * to + shift` (its output
    /// channel's weights and bias: the head is linear); `false`, changing nothing, for a
    /// model without a head or a scale that is not positive and finite or a shift that is not
    /// finite.
    pub fn recalibrate_objectness(&mut self, scale: f64, shift: f64) -> bool {
        let Some(head) = self.config.head.as_ref() else {
            return false;
        };
        if !(scale > 0.0 && scale.is_finite() && shift.is_finite()) {
            return false;
        }
        let (k, per, channels) = (
            head.predictors(),
            head.values_per_predictor(),
            head.output_channels(),
        );
        let Some(last) = self.config.network.layers.last().map(|l| l.name.clone()) else {
            return false;
        };
        let head_tensors = [format!("{last}.conv.weight"), format!("{last}.conv.bias")];
        for t in self.network.named_tensors_mut() {
            if !head_tensors.contains(&t.name) {
                continue;
            }
            let is_bias = t.name == head_tensors[1];
            // One row of weights (or one bias) per output channel.
            let row = t.values.len() / channels;
            for p in 0..k {
                let objectness = p * per + 5;
                for v in &mut t.values[objectness * row..(objectness + 1) * row] {
                    *v = (scale * *v as f64 + if is_bias { shift } else { 0.0 }) as f32;
                }
            }
        }
        true
    }

    /// Checks, before any network is built, that `file` holds every tensor `config` declares
    /// with its shape, so that a configuration that does not match the file is refused
    /// without allocating for what it declares (`origin` names the file in errors).
    pub fn check_tensors<'a>(
        config: &ModelConfig,
        file: impl Iterator<Item = TensorView<'a>>,
        origin: &str,
    ) -> Result<(), ModelError> {
        let declared = declared_tensors(config, origin)?;
        let table: HashMap<&str, &[usize]> = file.map(|t| (t.name(), t.shape())).collect();
        compare_declared(declared, &table, origin, |name, shape| {
            ModelError::Weights {
                origin: origin.into(),
                error: Box::new(WeightsError::Missing { name, shape }),
            }
        })
    }

    /// This model's weights in a model of `config`, which is this model's configuration with
    /// distance log-variances added to its head, to train them from where this model stands:
    /// every tensor is copied, and the head's last convolution gains one output per predictor
    /// with zero weights and the bias [`INITIAL_LOG_VARIANCE`], so that every predictor starts
    /// from one sigma for every object. `None` unless `config` is that (the same layers but
    /// the last convolution's filters, a head of as many predictors and classes with the
    /// log-variances this model lacks); the head's other values are `config`'s, as with any
    /// initialisation from a model.
    pub fn with_distance_uncertainty(&self, config: ModelConfig) -> Option<Model> {
        let (mine, theirs) = (self.config.head.as_ref()?, config.head.as_ref()?);
        let adds_log_variances = !mine.distance_uncertainty
            && theirs.distance_uncertainty
            && mine.predictors() == theirs.predictors()
            && mine.score_channels() == theirs.score_channels();
        let mut network = self.config.network.clone();
        if let Some(LayerSpec::Conv(ConvSpec { filters, .. })) =
            network.layers.last_mut().map(|l| &mut l.spec)
        {
            *filters = theirs.output_channels();
        }
        if !adds_log_variances || network != config.network {
            return None;
        }
        let kept = mine.output_channels();
        let mut widened = Model::new(config, 0).ok()?;
        let last = widened.config.network.layers.last()?.name.clone();
        let sources = self.network.named_tensors();
        for target in widened.network.named_tensors_mut() {
            let source = sources.iter().find(|t| t.name == target.name)?;
            if source.shape == target.shape {
                target.values.copy_from_slice(source.values);
            } else if target.name == format!("{last}.conv.weight") {
                let row = source.values.len() / kept;
                target.values[..source.values.len()].copy_from_slice(source.values);
                target.values[kept * row..].fill(0.0);
            } else if target.name == format!("{last}.conv.bias") {
                target.values[..kept].copy_from_slice(source.values);
                target.values[kept..].fill(INITIAL_LOG_VARIANCE);
            } else {
                return None;
            }
        }
        Some(widened)
    }
}

/// The bias of a detector's last convolution, the head's outputs.
fn head_bias(network: &mut Network) -> Option<crate::layers::NamedTensorMut<'_>> {
    network
        .named_tensors_mut()
        .into_iter()
        .rfind(|t| t.name.ends_with(".conv.bias"))
}

/// Every tensor `config`'s network declares
/// ([`crate::network::NetworkSpec::declared_tensors`]); a network that cannot be built is an
/// error naming `origin`, the file the configuration came from.
fn declared_tensors(
    config: &ModelConfig,
    origin: &str,
) -> Result<Vec<crate::network::DeclaredTensor>, ModelError> {
    config
        .network
        .declared_tensors()
        .map_err(|source| ModelError::Spec {
            origin: origin.into(),
            error: source,
        })
}

/// Checks that `table` (a file's tensor names and shapes) holds every `declared` tensor with
/// its shape; a missing one is the error `missing` makes of its name and shape.
fn compare_declared(
    declared: Vec<crate::network::DeclaredTensor>,
    table: &HashMap<&str, &[usize]>,
    origin: &str,
    missing: impl Fn(String, Vec<usize>) -> ModelError,
) -> Result<(), ModelError> {
    for t in declared {
        match table.get(t.name.as_str()) {
            None => return Err(missing(t.name, t.shape)),
            Some(&found) if found != t.shape.as_slice() => {
                return Err(ModelError::Weights {
                    origin: origin.into(),
                    error: Box::new(WeightsError::Shape {
                        name: t.name,
                        expected: t.shape,
                        found: found.to_vec(),
                    }),
                })
            }
            Some(_) => {}
        }
    }
    Ok(())
}

impl Model {
    /// A model of `config` with the weights of the Darknet `.weights` file at `path` (see
    /// [`load_darknet`] for the order). The file's header is read first and the floats the
    /// configuration declares are compared with the file's size before the network is built
    /// or the body read, so that a `.cfg` that does not match the file is refused at once,
    /// without allocating for what either declares.
    pub fn from_darknet(
        config: ModelConfig,
        path: &Path,
    ) -> Result<(Self, DarknetHeader), ModelError> {
        let origin = path.display().to_string();
        let io = |source| ModelError::Io {
            path: path.to_path_buf(),
            error: source,
        };
        let darknet = |e: DarknetError| ModelError::Weights {
            origin: origin.clone(),
            error: Box::new(WeightsError::Darknet(e)),
        };
        let spec_error = |source| ModelError::Spec {
            origin: origin.clone(),
            error: source,
        };
        let mut file = std::fs::File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let mut head = Vec::new();
        (&mut file)
            .take(DARKNET_HEADER_MAX)
            .read_to_end(&mut head)
            .map_err(io)?;
        drop(file);
        let header = DarknetHeader::parse(&head).map_err(darknet)?;
        let available = header.floats_after(len).map_err(darknet)?;
        let needed = config
            .network
            .declared_tensors()
            .map_err(spec_error)?
            .iter()
            .fold(0u64, |n, t| n.saturating_add(t.len()));
        let size = |n: u64| usize::try_from(n).unwrap_or(usize::MAX);
        if needed > available {
            return Err(darknet(DarknetError::RanOut {
                available: size(available),
                needed: size(needed),
            }));
        }
        if needed < available {
            return Err(darknet(DarknetError::Leftover {
                leftover: size(available - needed),
                total: size(available),
            }));
        }
        let mut model = Self::new(config, 0).map_err(|e| match e {
            ModelError::Spec { error, .. } => spec_error(error),
            other => other,
        })?;
        let bytes = AlignedBytes::read(path).map_err(io)?;
        let header = load_darknet(&mut model.network, bytes.as_bytes()).map_err(|source| {
            ModelError::Weights {
                origin: origin.clone(),
                error: Box::new(source),
            }
        })?;
        Ok((model, header))
    }
}

/// A container error of the file `origin`, which names it once.
fn file_error(origin: &str, error: AdwError) -> ModelError {
    match error {
        AdwError::Io { path, error } => ModelError::Io { path, error },
        AdwError::InFile { error, .. } => ModelError::File {
            origin: origin.into(),
            error,
        },
        other => ModelError::File {
            origin: origin.into(),
            error: Box::new(other),
        },
    }
}

/// darknet19's ImageNet classifier at width 1/8 on 64x64 inputs, as Darknet's `.cfg`
/// describes it: a small model without a detection head, for tests.
#[cfg(test)]
pub(crate) fn small_classifier_config() -> ModelConfig {
    ModelConfig {
        width: 64,
        height: 64,
        channels: 3,
        network: crate::network::NetworkSpec::darknet19_classifier(10, 0.125),
        head: None,
        darknet_net_options: Vec::new(),
        darknet_output: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_configuration_file_that_cannot_be_read_or_parsed_is_named() {
        let dir =
            std::env::temp_dir().join(format!("anchordist-read-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.cfg");
        let e = read_config(&missing).unwrap_err();
        assert!(matches!(&e, ConfigFileError::Read(FileError { path, .. }) if *path == missing));
        assert_eq!(e.to_string(), format!("reading {}", missing.display()));
        let bad = dir.join("bad.cfg");
        std::fs::write(&bad, "[net]\nwidth=64\nheight=x\n").unwrap();
        let e = read_config(&bad).unwrap_err();
        assert!(matches!(&e, ConfigFileError::Parse { path, .. } if *path == bad));
        let cause = std::error::Error::source(&e).unwrap().to_string();
        assert!(cause.contains("height"), "{cause}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
