//! Models from and to other formats: a Darknet `.cfg` and `.weights` pair (whole, or only its
//! backbone copied into a detector), safetensors files with our tensor names, and plain
//! model files in a narrower float type. What `anchordist import` and `export` do.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anchordist_weights::{
    safetensors, AdwError, AlignedBytes, DType, DarknetHeader, SafetensorsError, SafetensorsReader,
};

use super::{read_config, ConfigFileError, Model, ModelError};
use crate::config::{ConfigError, ModelConfig};
use crate::files::FileError;
use crate::head::HeadConfig;
use crate::weights::{copy_backbone, load_tensors, to_tensors, WeightsError};

/// Why a model could not be imported; each names the files involved.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImportError {
    /// A configuration file could not be read.
    #[error(transparent)]
    ConfigFile(#[from] ConfigFileError),
    /// A model of the configuration could not be built.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The weights file is not a model of the configuration.
    #[error("{} does not fit {target}", file.display())]
    DoesNotFit {
        /// The weights file.
        file: PathBuf,
        /// The configuration: its file, or where it came from.
        target: String,
        /// What does not fit.
        #[source]
        source: Box<ModelError>,
    },
    /// The weights file's tensors could not be loaded into the configuration's network.
    #[error("{} does not fit {target}", file.display())]
    TensorsDoNotFit {
        /// The weights file.
        file: PathBuf,
        /// The configuration: its file, or where it came from.
        target: String,
        /// What does not fit.
        #[source]
        source: Box<WeightsError>,
    },
    /// The backbone could not be copied into the detector.
    #[error("copying the backbone into {}", detector.display())]
    Backbone {
        /// The detector's configuration file.
        detector: PathBuf,
        /// What did not fit.
        #[source]
        source: Box<WeightsError>,
    },
    /// The Darknet network has no backbone tensors.
    #[error("{} has no backbone.* tensors to copy", config.display())]
    NoBackbone {
        /// The Darknet configuration file.
        config: PathBuf,
    },
    /// The weights file could not be read.
    #[error(transparent)]
    Read(#[from] FileError),
    /// The weights file is not a safetensors file.
    #[error("{}", path.display())]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        #[source]
        source: SafetensorsError,
    },
    /// No configuration was given and the safetensors file carries none.
    #[error("{} has no `config` in its metadata", path.display())]
    NoConfig {
        /// The file.
        path: PathBuf,
    },
    /// The configuration in the safetensors file's metadata is invalid.
    #[error("the `config` in the metadata of {}", path.display())]
    MetadataConfig {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        #[source]
        source: Box<ConfigError>,
    },
}

/// Why a model could not be exported; each names the file involved.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// The safetensors file could not be written.
    #[error("writing {}", path.display())]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: SafetensorsError,
    },
    /// A weight does not fit the float type.
    #[error("{origin}: cannot be stored as {dtype:?}")]
    DType {
        /// The model's file.
        origin: String,
        /// The float type asked for.
        dtype: DType,
        /// The weight that does not fit.
        #[source]
        source: Box<WeightsError>,
    },
    /// The model file could not be written.
    #[error("writing {}", path.display())]
    Adw {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: Box<AdwError>,
    },
}

/// The model of the Darknet configuration `config` with the weights of the Darknet file
/// `weights`, and that file's header.
pub fn from_darknet_files(
    config: &Path,
    weights: &Path,
) -> Result<(Model, DarknetHeader), ImportError> {
    Model::from_darknet(read_config(config)?, weights).map_err(|source| ImportError::DoesNotFit {
        file: weights.to_path_buf(),
        target: config.display().to_string(),
        source: Box::new(source),
    })
}

/// A fresh detector of the configuration file `detector` (initialised from `seed`) with the
/// `backbone.*` tensors of `darknet` (the network of the Darknet configuration file
/// `darknet_config`) copied in, and how many tensors were copied (at least one).
pub fn backbone_into(
    darknet: &Model,
    darknet_config: &Path,
    detector: &Path,
    seed: u64,
) -> Result<(Model, usize), ImportError> {
    let mut model = Model::new(read_config(detector)?, seed)?;
    let copied = copy_backbone(&darknet.network, &mut model.network).map_err(|source| {
        ImportError::Backbone {
            detector: detector.to_path_buf(),
            source: Box::new(source),
        }
    })?;
    if copied == 0 {
        return Err(ImportError::NoBackbone {
            config: darknet_config.to_path_buf(),
        });
    }
    Ok((model, copied))
}

/// The model of the safetensors file `weights` (our tensor names): of the configuration file
/// `config` when given, else of the `config` of the file's metadata. Every tensor the
/// configuration declares is checked against the file before the network is built.
pub fn from_safetensors(weights: &Path, config: Option<&Path>) -> Result<Model, ImportError> {
    let bytes = AlignedBytes::read(weights).map_err(FileError::at("reading", weights))?;
    let reader =
        SafetensorsReader::parse(bytes.as_bytes()).map_err(|source| ImportError::Safetensors {
            path: weights.to_path_buf(),
            source,
        })?;
    let (model_config, target) = match config {
        Some(path) => (read_config(path)?, path.display().to_string()),
        None => {
            let Some(text) = reader.metadata().get("config") else {
                return Err(ImportError::NoConfig {
                    path: weights.to_path_buf(),
                });
            };
            let config =
                ModelConfig::from_cfg(text).map_err(|source| ImportError::MetadataConfig {
                    path: weights.to_path_buf(),
                    source: Box::new(source),
                })?;
            (config, "its own metadata's configuration".to_string())
        }
    };
    let origin = weights.display().to_string();
    Model::check_tensors(&model_config, reader.tensors(), &origin).map_err(|source| {
        ImportError::DoesNotFit {
            file: weights.to_path_buf(),
            target: target.clone(),
            source: Box::new(source),
        }
    })?;
    let mut model = Model::new(model_config, 0)?;
    load_tensors(&mut model.network, reader.tensors(), true, |_| false).map_err(|source| {
        ImportError::TensorsDoNotFit {
            file: weights.to_path_buf(),
            target,
            source: Box::new(source),
        }
    })?;
    Ok(model)
}

/// The metadata of a safetensors export: `format` (`anchordist`), `config` (the cfg text)
/// and, for a detector, `anchors` ([`anchors_json`]).
pub fn safetensors_metadata(model: &Model) -> BTreeMap<String, String> {
    let mut metadata = BTreeMap::from([
        ("format".to_string(), "anchordist".to_string()),
        ("config".to_string(), model.config.to_cfg()),
    ]);
    if let Some(head) = &model.config.head {
        metadata.insert("anchors".to_string(), anchors_json(head));
    }
    metadata
}

/// The head's anchors as the safetensors metadata's `anchors`: a JSON list of
/// `{"distance": metres, "prior_box": [w, h]}` (the same values as the configuration's
/// `[anchor_distance]` section, for readers that do not parse cfg text).
pub fn anchors_json(head: &HeadConfig) -> String {
    let anchors: Vec<serde_json::Value> = head
        .anchor_distances
        .iter()
        .zip(&head.prior_boxes)
        .map(|(d, b)| serde_json::json!({"distance": d, "prior_box": b}))
        .collect();
    serde_json::Value::from(anchors).to_string()
}

/// Writes `model` to `out` as a safetensors file with PyTorch-style names and
/// [`safetensors_metadata`], atomically; returns how many tensors it holds.
pub fn to_safetensors(model: &Model, out: &Path) -> Result<usize, ExportError> {
    let tensors = to_tensors(&model.network);
    let views: Vec<_> = tensors.iter().map(|t| t.view()).collect();
    safetensors::save(out, &views, &safetensors_metadata(model)).map_err(|source| {
        ExportError::Safetensors {
            path: out.to_path_buf(),
            source,
        }
    })?;
    Ok(views.len())
}

/// Writes `model` (read from the file `origin`) to `out` as a plain model file, its tensors
/// stored as `dtype`, atomically.
pub fn to_adw_as(
    model: &Model,
    dtype: DType,
    origin: &Path,
    out: &Path,
) -> Result<(), ExportError> {
    model
        .to_weight_file_as(dtype)
        .map_err(|source| ExportError::DType {
            origin: origin.display().to_string(),
            dtype,
            source: Box::new(source),
        })?
        .save(out)
        .map_err(|source| ExportError::Adw {
            path: out.to_path_buf(),
            source: Box::new(source),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::to_darknet;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "anchordist-interchange-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A shipped detector's configuration.
    fn detector_cfg() -> String {
        include_str!("../../configs/anchordist-mult0.125-416x128.cfg").to_string()
    }

    fn same_weights(a: &Model, b: &Model) -> bool {
        let (a, b) = (a.network.named_tensors(), b.network.named_tensors());
        a.len() == b.len()
            && a.iter()
                .zip(&b)
                .all(|(a, b)| a.name == b.name && a.values == b.values)
    }

    #[test]
    fn safetensors_round_trip_and_refusals() {
        let dir = temp_dir("safetensors");
        let model = Model::new(ModelConfig::from_cfg(&detector_cfg()).unwrap(), 7).unwrap();
        let file = dir.join("m.safetensors");
        let n = to_safetensors(&model, &file).unwrap();
        assert_eq!(n, to_tensors(&model.network).len());
        let back = from_safetensors(&file, None).unwrap();
        assert_eq!(back.config, model.config);
        assert!(same_weights(&back, &model));
        let bytes = AlignedBytes::read(&file).unwrap();
        let reader = SafetensorsReader::parse(bytes.as_bytes()).unwrap();
        let anchors: serde_json::Value =
            serde_json::from_str(&reader.metadata()["anchors"]).unwrap();
        let head = model.config.head.as_ref().unwrap();
        assert_eq!(anchors.as_array().map(Vec::len), Some(5));
        assert_eq!(
            anchors[1]["distance"].as_f64(),
            Some(head.anchor_distances[1])
        );
        assert_eq!(
            anchors[0]["prior_box"][1].as_f64(),
            Some(head.prior_boxes[0][1])
        );

        // With the configuration given as a file.
        let cfg = dir.join("m.cfg");
        std::fs::write(&cfg, detector_cfg()).unwrap();
        assert!(same_weights(
            &from_safetensors(&file, Some(&cfg)).unwrap(),
            &model
        ));

        // A configuration the tensors do not fit names both.
        std::fs::write(&cfg, crate::model::small_classifier_config().to_cfg()).unwrap();
        let e = from_safetensors(&file, Some(&cfg)).unwrap_err();
        assert!(matches!(e, ImportError::DoesNotFit { .. }), "{e}");
        assert_eq!(
            e.to_string(),
            format!("{} does not fit {}", file.display(), cfg.display())
        );

        // No configuration anywhere.
        let bare = dir.join("bare.safetensors");
        let tensors = to_tensors(&model.network);
        let views: Vec<_> = tensors.iter().map(|t| t.view()).collect();
        safetensors::save(&bare, &views, &BTreeMap::new()).unwrap();
        assert!(matches!(
            from_safetensors(&bare, None),
            Err(ImportError::NoConfig { path }) if path == bare
        ));

        // Not a safetensors file, and no file at all.
        std::fs::write(&bare, b"not safetensors").unwrap();
        assert!(matches!(
            from_safetensors(&bare, None),
            Err(ImportError::Safetensors { .. })
        ));
        let missing = dir.join("missing.safetensors");
        let e = from_safetensors(&missing, None).unwrap_err();
        assert!(matches!(&e, ImportError::Read(FileError { path, .. }) if *path == missing));
        assert!(e.to_string().contains("missing.safetensors"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn darknet_weights_and_their_backbone_in_a_detector() {
        let dir = temp_dir("darknet");
        let config = crate::model::small_classifier_config();
        let cfg = dir.join("darknet.cfg");
        std::fs::write(&cfg, config.to_cfg()).unwrap();
        let classifier = Model::new(config, 3).unwrap();
        let header = DarknetHeader {
            major: 0,
            minor: 2,
            revision: 0,
            seen: 64,
        };
        let weights = dir.join("darknet.weights");
        std::fs::write(&weights, to_darknet(&classifier.network, &header).unwrap()).unwrap();
        let (read, read_header) = from_darknet_files(&cfg, &weights).unwrap();
        assert_eq!(read_header, header);
        assert!(same_weights(&read, &classifier));

        let detector = dir.join("detector.cfg");
        std::fs::write(&detector, detector_cfg()).unwrap();
        let (model, copied) = backbone_into(&read, &cfg, &detector, 5).unwrap();
        assert!(copied > 0);
        let source = read.network.named_tensors();
        for t in model.network.named_tensors() {
            if t.name.starts_with("backbone.") {
                let s = source.iter().find(|s| s.name == t.name).unwrap();
                assert_eq!(s.values, t.values, "{}", t.name);
            }
        }

        // The classifier's weights are not a Darknet file of the detector.
        let e = from_darknet_files(&detector, &weights).unwrap_err();
        assert!(matches!(e, ImportError::DoesNotFit { .. }), "{e}");
        assert!(e.to_string().starts_with(&format!(
            "{} does not fit {}",
            weights.display(),
            detector.display()
        )));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn half_precision_export_refuses_weights_out_of_range() {
        let dir = temp_dir("adw");
        let mut model = Model::new(ModelConfig::from_cfg(&detector_cfg()).unwrap(), 1).unwrap();
        let out = dir.join("half.adw");
        to_adw_as(&model, DType::F16, Path::new("m.adw"), &out).unwrap();
        let back = Model::load(&out).unwrap();
        assert_eq!(back.config, model.config);
        model.network.named_tensors_mut()[0].values[0] = 1e6;
        let e = to_adw_as(&model, DType::F16, Path::new("m.adw"), &out).unwrap_err();
        assert!(matches!(e, ExportError::DType { .. }), "{e}");
        assert_eq!(e.to_string(), "m.adw: cannot be stored as F16");
        let e = to_adw_as(
            &model,
            DType::F32,
            Path::new("m.adw"),
            &dir.join("no/m.adw"),
        )
        .unwrap_err();
        assert!(matches!(e, ExportError::Adw { .. }), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
