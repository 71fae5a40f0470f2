//! One training step on a fixed batch, taken apart: the inputs, the raw head output, every
//! loss term and the gradient of every parameter, for comparing this engine with another
//! implementation of the same method (the PyTorch twin in `python/` checks its parity against
//! [`dump_step`], which `anchordist debug dump` writes).
//!
//! Deterministic: the first `frames` frames of the split (or of the sorted dataset) in order,
//! at the model's own input size, without augmentation unless one is given with a seed (then
//! its changes, drawn from that seed, each image's recorded in [`StepDump::augmentations`]); a frame that cannot be read is an error rather than skipped,
//! so that both sides see the same batch. Nothing is updated but
//! the batch norms' running statistics, which the training forward moves as in training.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anchordist_weights::{safetensors, DType, SafetensorsError, Tensor as FileTensor, TensorError};

use crate::data::augment::{AugmentConfig, Augmentation, InputSize, InputSizeError};
use crate::data::dataset::{Dataset, DatasetConfig};
use crate::data::kitti::DataError;
use crate::data::loader::{Loader, LoaderConfig, LoaderError};
use crate::head::ciou::CentreBox;
use crate::head::loss::{loss, ImageTruth, LossTerms, LossWeights};
use crate::layers::Mode;
use crate::model::Model;
use crate::tensor::{ShapeError, Tensor};
use crate::train::step::ground_truth;
use crate::train::trainer::head_classes;
use crate::Threads;

/// A parameter's name, shape and values (or gradient).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedValues {
    /// `{layer}.conv.weight`, `{layer}.bn.running_mean`, ...
    pub name: String,
    /// Outermost dimension first.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub values: Vec<f32>,
}

/// What one training step on a fixed batch computes.
#[derive(Debug, Clone)]
pub struct StepDump {
    /// The frame ids of the batch, in order.
    pub frames: Vec<String>,
    /// The network input `[n, 3, h, w]`, RGB in [0, 1].
    pub images: Tensor,
    /// The head's ground truth of each image.
    pub truth: Vec<ImageTruth>,
    /// The changes applied to each image (none without an augmentation).
    pub augmentations: Vec<Augmentation>,
    /// The raw head output of the inference forward (running statistics), before training.
    pub inference_output: Tensor,
    /// The raw head output of the training forward (batch statistics).
    pub output: Tensor,
    /// Every layer's output of the training forward, in order (the last is [`Self::output`]):
    /// what decided each leaky ReLU's slope and each max pool's position.
    pub layer_outputs: Vec<Tensor>,
    /// The loss terms of the training forward's output.
    pub terms: LossTerms,
    /// The loss gradient with respect to [`StepDump::output`].
    pub output_grad: Tensor,
    /// The gradient of every trainable parameter, named as the parameter.
    pub gradients: Vec<NamedValues>,
    /// Every batch norm's running statistics after the training forward.
    pub running_statistics: Vec<NamedValues>,
}

/// Why a step could not be dumped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DumpError {
    /// The model has no detection head.
    #[error("the model has no anchor-distance head")]
    NoHead,
    /// No frames were asked for.
    #[error("at least one frame is needed")]
    NoFrames,
    /// The dataset has fewer frames than asked for.
    #[error("the dataset lists {found} frames, fewer than the {wanted} asked for")]
    TooFewFrames {
        /// Frames asked for.
        wanted: usize,
        /// Frames listed.
        found: usize,
    },
    /// The model's input size cannot be loaded.
    #[error(transparent)]
    InputSize(#[from] InputSizeError),
    /// A frame or the split could not be read.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The loader could not be built.
    #[error(transparent)]
    Loader(#[from] LoaderError),
    /// The batch does not fit the network.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// A forward pass failed: the batch does not fit, or its buffers cannot be had.
    #[error(transparent)]
    Forward(#[from] crate::network::ForwardError),
}

/// Runs the model on the first `frames` frames of `data` (through `split` when given),
/// augmented as `augment` draws from its seed if given: an inference
/// forward, then a training forward, the loss with `weights`, and the backward pass,
/// returning every intermediate result. See the module documentation.
pub fn dump_step(
    model: &mut Model,
    data: &Path,
    split: Option<&Path>,
    frames: usize,
    augment: Option<(AugmentConfig, u64)>,
    weights: &LossWeights,
    threads: &Threads,
) -> Result<StepDump, DumpError> {
    let head = model.config.head.clone().ok_or(DumpError::NoHead)?;
    if frames == 0 {
        return Err(DumpError::NoFrames);
    }
    let classes = head_classes(model);
    let dataset = Dataset::open(
        data,
        split,
        DatasetConfig {
            classes: classes.clone(),
            strict: true,
            ..DatasetConfig::default()
        },
    )?;
    let found = dataset.frames().len();
    if found < frames {
        return Err(DumpError::TooFewFrames {
            wanted: frames,
            found,
        });
    }
    let size = InputSize::new(model.config.width as u32, model.config.height as u32)?;
    let loader = Loader::new(
        dataset,
        LoaderConfig {
            batch_size: frames,
            sizes: vec![size],
            augment: augment.map_or(AugmentConfig::none(), |(config, _)| config),
            seed: augment.map_or(0, |(_, seed)| seed),
            shuffle: false,
            decode_threads: 1,
            prefetch: 1,
            distance_to: head.distance_to,
            ..LoaderConfig::default()
        },
    )?;
    let batch = loader
        .epoch(0)?
        .next()
        .expect("a dataset with frames gives a first batch")?;
    let truth = ground_truth(&batch, &classes, &head);
    let net = &mut model.network;
    let inference_output = net
        .forward(threads, &batch.images, Mode::Inference)?
        .clone();
    let output = net.forward(threads, &batch.images, Mode::Train)?.clone();
    let layer_outputs = net.layer_outputs().to_vec();
    let mut output_grad = Tensor::default();
    let terms = loss(&output, &truth, &head, weights, &mut output_grad)?;
    net.zero_grads();
    net.backward(threads, &output_grad)?;
    let gradients = net
        .parameters()
        .into_iter()
        .map(|p| NamedValues {
            name: p.name,
            shape: vec![p.grad.len()],
            values: p.grad.to_vec(),
        })
        .collect::<Vec<_>>();
    // The parameters' shapes are those of the named tensors of the same names.
    let shapes: Vec<(String, Vec<usize>)> = net
        .named_tensors()
        .into_iter()
        .map(|t| (t.name, t.shape))
        .collect();
    let gradients = gradients
        .into_iter()
        .map(|mut g| {
            if let Some((_, shape)) = shapes.iter().find(|(n, _)| *n == g.name) {
                g.shape = shape.clone();
            }
            g
        })
        .collect();
    let running_statistics = net
        .named_tensors()
        .into_iter()
        .filter(|t| t.name.ends_with(".running_mean") || t.name.ends_with(".running_var"))
        .map(|t| NamedValues {
            name: t.name,
            shape: t.shape,
            values: t.values.to_vec(),
        })
        .collect();
    Ok(StepDump {
        frames: batch.targets.iter().map(|t| t.frame.clone()).collect(),
        augmentations: batch.targets.iter().map(|t| t.augmentation).collect(),
        images: batch.images,
        truth,
        inference_output,
        output,
        layer_outputs,
        terms,
        output_grad,
        gradients,
        running_statistics,
    })
}

/// The `format` of a dump file's metadata.
pub const DUMP_FORMAT: &str = "anchordist-debug-dump/1";

/// Why a dump could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DumpSaveError {
    /// A tensor of the dump does not make a file tensor.
    #[error("tensor {name}")]
    Tensor {
        /// The tensor's name in the file.
        name: String,
        /// What was wrong with it.
        #[source]
        source: TensorError,
    },
    /// The file could not be written.
    #[error("writing {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: SafetensorsError,
    },
}

fn file_tensor(
    name: String,
    shape: Vec<usize>,
    values: &[f32],
) -> Result<FileTensor, DumpSaveError> {
    FileTensor::from_f32_as(name.clone(), shape, values, DType::F32)
        .map_err(|source| DumpSaveError::Tensor { name, source })
}

impl StepDump {
    /// The dump's tensors as stored in its file, in order: `images`, `inference_output`,
    /// `output`, `output_grad`, `layer.{i}`, `grad.{parameter}`, `running.{name}`.
    pub fn tensors(&self) -> Result<Vec<FileTensor>, DumpSaveError> {
        let whole = |name: &str, t: &Tensor| file_tensor(name.into(), t.shape().to_vec(), t.data());
        let mut tensors = vec![
            whole("images", &self.images)?,
            whole("inference_output", &self.inference_output)?,
            whole("output", &self.output)?,
            whole("output_grad", &self.output_grad)?,
        ];
        for (i, y) in self.layer_outputs.iter().enumerate() {
            tensors.push(file_tensor(
                format!("layer.{i}"),
                y.shape().to_vec(),
                y.data(),
            )?);
        }
        for (prefix, values) in [
            ("grad", &self.gradients),
            ("running", &self.running_statistics),
        ] {
            for v in values {
                tensors.push(file_tensor(
                    format!("{prefix}.{}", v.name),
                    v.shape.clone(),
                    &v.values,
                )?);
            }
        }
        Ok(tensors)
    }

    /// The metadata of the dump's file: `format` ([`DUMP_FORMAT`]), `config` (`config_cfg`,
    /// the model's cfg text), and as JSON the loss `terms`, the ground `truth` of each image,
    /// the `frames` and each image's `augmentations`.
    pub fn metadata(&self, config_cfg: String) -> BTreeMap<String, String> {
        let t = &self.terms;
        let terms = serde_json::json!({
            "bbox": t.bbox,
            "distance": t.distance,
            "objectness": t.objectness,
            "no_objectness": t.no_objectness,
            "class": t.class,
            "uncertainty": t.uncertainty,
            "total": t.total(),
            "assigned": t.assigned,
            "conflicts": t.conflicts,
            "mean_iou": t.mean_iou,
        });
        let b = |b: &CentreBox| [b.x, b.y, b.w, b.h];
        let truth: Vec<serde_json::Value> = self
            .truth
            .iter()
            .map(|image| {
                serde_json::json!({
                    "objects": image.objects.iter().map(|o| serde_json::json!({
                        "bbox": b(&o.bbox),
                        "distance": o.distance,
                        "class": o.class,
                    })).collect::<Vec<_>>(),
                    "ignore": image.ignore.iter().map(b).collect::<Vec<_>>(),
                })
            })
            .collect();
        let augmentations: Vec<serde_json::Value> = self
            .augmentations
            .iter()
            .map(|a| {
                serde_json::json!({
                    "blur_sigma": a.blur_sigma,
                    "saturation": a.saturation,
                    "brightness": a.brightness,
                    "invert": a.invert,
                    "flip": a.flip,
                    "sensor": a.sensor.is_some(),
                    "zoom": a.zoom.map(|z| [z.scale, z.along_x, z.along_y]),
                })
            })
            .collect();
        BTreeMap::from([
            (
                "augmentations".to_string(),
                serde_json::Value::from(augmentations).to_string(),
            ),
            ("format".to_string(), DUMP_FORMAT.to_string()),
            ("config".to_string(), config_cfg),
            ("terms".to_string(), terms.to_string()),
            (
                "truth".to_string(),
                serde_json::Value::from(truth).to_string(),
            ),
            (
                "frames".to_string(),
                serde_json::Value::from(self.frames.clone()).to_string(),
            ),
        ])
    }

    /// Writes [`Self::tensors`] and [`Self::metadata`] to `path` as a safetensors file,
    /// atomically.
    pub fn save(&self, path: &Path, config_cfg: String) -> Result<(), DumpSaveError> {
        let tensors = self.tensors()?;
        let views: Vec<_> = tensors.iter().map(|t| t.view()).collect();
        safetensors::save(path, &views, &self.metadata(config_cfg)).map_err(|source| {
            DumpSaveError::Write {
                path: path.to_path_buf(),
                source,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::{write_dataset, DatasetSpec};

    #[test]
    fn a_dump_is_deterministic_and_its_gradients_are_the_steps() {
        let dir = std::env::temp_dir().join(format!("anchordist-dump-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let spec = DatasetSpec::clean(3, 128, 64);
        write_dataset(&dir, &spec, &Threads::single(), &|| {}).unwrap();
        let text = crate::config::detector_cfg(
            &crate::network::DetectorShape {
                width_multiplier: 0.125,
                predictors: 2,
                classes: 0,
                passthrough: true,
                distance_uncertainty: false,
                box_3d: false,
            },
            64,
            32,
            &crate::head::HeadConfig {
                format: crate::anchors::DistanceFormat::Log,
                anchor_distances: vec![10.0, 30.0],
                prior_boxes: vec![[0.3, 0.4], [0.1, 0.12]],
                classes: vec!["Car".into()],
                assignment: crate::head::Assignment::AnchorDistance,
                distance_prior: crate::head::DistancePrior::Anchor,
                distance_to: crate::camera::DistanceTo::BottomCentre,
                reference_focal: Some(707.0493 / 375.0),
                distance_uncertainty: false,
                box_3d: None,
            },
        )
        .unwrap();
        let config = crate::config::ModelConfig::from_cfg(&text).unwrap();
        let threads = Threads::single();
        let dump = |frames| {
            let mut model = Model::new(config.clone(), 3).unwrap();
            dump_step(
                &mut model,
                &dir,
                None,
                frames,
                None,
                &LossWeights::default(),
                &threads,
            )
        };
        let a = dump(2).unwrap();
        let b = dump(2).unwrap();
        assert_eq!(a.frames, b.frames);
        assert_eq!(a.output.data(), b.output.data());
        assert_eq!(a.terms, b.terms);
        assert_eq!(a.output.shape(), [2, 12, 1, 2]);
        assert_eq!(a.layer_outputs.len(), config.network.layers.len());
        assert_eq!(a.layer_outputs.last(), Some(&a.output));
        assert_eq!(a.gradients.len(), b.gradients.len());
        assert!(a
            .gradients
            .iter()
            .all(|g| g.values.len() == g.shape.iter().product::<usize>()));
        assert!(a
            .gradients
            .iter()
            .any(|g| g.values.iter().any(|&v| v != 0.0)));
        assert!(a.terms.total().is_finite() && a.terms.total() > 0.0);
        // The file holds every tensor under its name and the metadata as JSON.
        let file = dir.join("dump.safetensors");
        a.save(&file, config.to_cfg()).unwrap();
        let bytes = anchordist_weights::AlignedBytes::read(&file).unwrap();
        let reader = anchordist_weights::SafetensorsReader::parse(bytes.as_bytes()).unwrap();
        let names: Vec<&str> = reader.tensors().map(|t| t.name()).collect();
        let expected = a.tensors().unwrap();
        assert_eq!(names.len(), expected.len());
        for name in [
            "images",
            "inference_output",
            "output",
            "output_grad",
            "layer.0",
        ] {
            assert!(names.contains(&name), "{name} missing from {names:?}");
        }
        assert!(names.iter().any(|n| n.starts_with("grad.")));
        assert!(names.iter().any(|n| n.starts_with("running.")));
        let meta = reader.metadata();
        assert_eq!(meta["format"], DUMP_FORMAT);
        assert_eq!(meta["config"], config.to_cfg());
        let frames: Vec<String> = serde_json::from_str(&meta["frames"]).unwrap();
        assert_eq!(frames, a.frames);
        let terms: serde_json::Value = serde_json::from_str(&meta["terms"]).unwrap();
        assert_eq!(terms["total"].as_f64(), Some(a.terms.total()));
        let truth: serde_json::Value = serde_json::from_str(&meta["truth"]).unwrap();
        assert_eq!(truth.as_array().map(Vec::len), Some(2));
        // A file that cannot be written names itself.
        let nowhere = dir.join("no-such-dir/dump.safetensors");
        let e = a.save(&nowhere, String::new()).unwrap_err();
        assert!(matches!(&e, DumpSaveError::Write { path, .. } if *path == nowhere));
        assert!(e.to_string().contains("no-such-dir"), "{e}");
        assert!(matches!(dump(4), Err(DumpError::TooFewFrames { .. })));
        assert!(matches!(dump(0), Err(DumpError::NoFrames)));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
