//! A model: its configuration (the `.cfg` text with the anchor-distance head) and its network
//! with weights, saved to and loaded from our `.adw` container (`weights_format/FORMAT.md`).
//!
//! The file holds the configuration text, the anchors (distance and prior box per predictor)
//! and every tensor by its PyTorch-style name; a training checkpoint is the same file with the
//! optimiser's moments (`optim.adam_m.*`, `optim.adam_v.*`) and the training state in its
//! metadata, so any checkpoint is also a model.

use std::path::{Path, PathBuf};

use crate::config::{ConfigError, ModelConfig};
use crate::network::{Network, SpecError};
use crate::weights::{load_tensors, to_tensors, to_tensors_as, WeightsError};
use weights_format::checkpoint::split_optim_name;
use weights_format::{AdwError, AdwReader, AlignedBytes, Anchor, DType, NonFinite, WeightFile};

/// Why a model could not be built, loaded or saved.
#[derive(Debug, thiserror::Error)]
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
    /// The file could not be read.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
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
    /// A model with freshly initialised weights.
    pub fn new(config: ModelConfig, seed: u64) -> Result<Self, ModelError> {
        let network =
            Network::new(config.network.clone(), seed).map_err(|source| ModelError::Spec {
                origin: "configuration".into(),
                error: source,
            })?;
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

    /// Reads a model (or the model of a checkpoint) from an `.adw` file's bytes; `origin`
    /// names it in errors. Every tensor of the network must be present with its shape and
    /// finite; optimiser state is passed over.
    pub fn from_adw(reader: &AdwReader<'_>, origin: &str) -> Result<Self, ModelError> {
        let config =
            ModelConfig::from_cfg(reader.config_text()).map_err(|source| ModelError::Config {
                origin: origin.into(),
                error: Box::new(source),
            })?;
        reader
            .check_finite()
            .map_err(|source| ModelError::NonFinite {
                origin: origin.into(),
                error: source,
            })?;
        let mut model = Self::new(config, 0).map_err(|e| match e {
            ModelError::Spec { error, .. } => ModelError::Spec {
                origin: origin.into(),
                error,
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

    /// Reads a model from a file.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let bytes = AlignedBytes::read(path).map_err(|source| ModelError::Io {
            path: path.to_path_buf(),
            error: source,
        })?;
        let origin = path.display().to_string();
        let reader = AdwReader::parse(bytes.as_bytes()).map_err(|source| ModelError::File {
            origin: origin.clone(),
            error: Box::new(source),
        })?;
        Self::from_adw(&reader, &origin)
    }
}
