//! `anchordist import` and `anchordist export`: models from Darknet and safetensors files,
//! and models to safetensors, ONNX or plain (optionally half-precision) model files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anchordist::config::ModelConfig;
use anchordist::model::Model;
use anchordist::paths::{check_output, check_replace, Role};
use anchordist::weights::{copy_backbone, load_tensors, to_tensors};
use anyhow::{bail, Context};
use weights_format::{safetensors, AlignedBytes, DType, SafetensorsReader};

/// Arguments of `anchordist import`.
#[derive(clap::Args)]
pub struct ImportArgs {
    #[command(subcommand)]
    from: From,
}

#[derive(clap::Subcommand)]
enum From {
    /// A Darknet `.cfg` and `.weights` pair (darknet19, darknet19_448, yolov2-voc, ...).
    Darknet {
        /// The Darknet configuration (`--cfg`, its old spelling, still works).
        #[arg(long = "config", alias = "cfg")]
        cfg: PathBuf,
        /// The Darknet weights.
        #[arg(long)]
        weights: PathBuf,
        /// Copy only darknet19's 18 backbone convolutions into the detector of this
        /// configuration (the published method's start from ImageNet weights); its head keeps
        /// its fresh initialisation.
        #[arg(long, value_name = "DETECTOR.cfg")]
        backbone_into: Option<PathBuf>,
        /// Seed of the detector's fresh head (with --backbone-into).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The model file to write.
        #[arg(long)]
        out: PathBuf,
        /// Overwrite --out if it exists.
        #[arg(long)]
        force: bool,
    },
    /// A safetensors file with our tensor names (see weights_format/FORMAT.md), for a model
    /// trained elsewhere; its configuration is the `config` of the file's metadata (what
    /// `export safetensors` and the PyTorch twin write) unless --config is given.
    Safetensors {
        /// The model's configuration, overriding the file's own.
        #[arg(long)]
        config: Option<PathBuf>,
        /// The safetensors file.
        #[arg(long)]
        weights: PathBuf,
        /// The model file to write.
        #[arg(long)]
        out: PathBuf,
        /// Overwrite --out if it exists.
        #[arg(long)]
        force: bool,
    },
}

/// Arguments of `anchordist export`.
#[derive(clap::Args)]
pub struct ExportArgs {
    #[command(subcommand)]
    to: To,
}

#[derive(clap::Subcommand)]
enum To {
    /// A safetensors file with PyTorch-style names and the configuration in its metadata.
    Safetensors {
        /// The model (or checkpoint) to export.
        #[arg(long)]
        weights: PathBuf,
        /// The safetensors file to write.
        #[arg(long)]
        out: PathBuf,
        /// Overwrite --out if it exists.
        #[arg(long)]
        force: bool,
    },
    /// An ONNX graph (opset 17) at the model's input size: input `input` [1, 3, H, W], planar
    /// RGB in [0, 1]; output `pred`, the head's raw output before decoding; batch norm folded
    /// (README, "Deploying elsewhere").
    Onnx {
        /// The model (or checkpoint) to export.
        #[arg(long)]
        weights: PathBuf,
        /// The ONNX file to write.
        #[arg(long)]
        out: PathBuf,
        /// Overwrite --out if it exists.
        #[arg(long)]
        force: bool,
    },
    /// A plain model file: configuration, anchors and weights, without a checkpoint's optimiser
    /// state, in f32 or halved to f16 or bf16 (widened back to f32 on loading).
    Adw {
        /// The model (or checkpoint) to export.
        #[arg(long)]
        weights: PathBuf,
        /// f32, f16 or bf16.
        #[arg(long, default_value = "f32")]
        dtype: String,
        /// Declare the canonical camera of the model's distances (`kitti`, `none` or fy /
        /// height): for a model trained on one camera, the camera it was trained on, so that
        /// detection with another camera scales its distances. Default: the model's own.
        #[arg(long, value_parser = super::values::reference_focal)]
        reference_focal: Option<super::values::ReferenceFocal>,
        /// The model file to write.
        #[arg(long)]
        out: PathBuf,
        /// Overwrite --out if it exists.
        #[arg(long)]
        force: bool,
    },
}

/// Refuses an `--out` that is one of `inputs` or an existing file (unless `force`).
fn check_out(out: &Path, inputs: &[Role<'_>], force: bool) -> anyhow::Result<()> {
    check_output(("--out", out), inputs, &[])?;
    check_replace(out, "a model file", force)?;
    Ok(())
}

fn read_config(path: &Path) -> anyhow::Result<ModelConfig> {
    let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    ModelConfig::from_cfg_bytes(&text).with_context(|| format!("{}", path.display()))
}

/// The head's anchors as the safetensors metadata's `anchors`: a JSON list of
/// `{"distance": metres, "prior_box": [w, h]}` (the same values as the configuration's
/// `[anchor_distance]` section, for readers that do not parse cfg text).
fn anchors_json(head: &anchordist::head::HeadConfig) -> String {
    let anchors: Vec<serde_json::Value> = head
        .anchor_distances
        .iter()
        .zip(&head.prior_boxes)
        .map(|(d, b)| serde_json::json!({"distance": d, "prior_box": b}))
        .collect();
    serde_json::Value::from(anchors).to_string()
}

pub fn import(args: ImportArgs) -> anyhow::Result<()> {
    match args.from {
        From::Darknet {
            cfg,
            weights,
            backbone_into,
            seed,
            out,
            force,
        } => {
            let mut inputs = vec![("--config", cfg.as_path()), ("--weights", &weights)];
            inputs.extend(backbone_into.as_deref().map(|p| ("--backbone-into", p)));
            check_out(&out, &inputs, force)?;
            let (model, header) = Model::from_darknet(read_config(&cfg)?, &weights)
                .with_context(|| format!("{} does not fit {}", weights.display(), cfg.display()))?;
            outln!(
                "read {} (Darknet {}.{}.{}, {} images seen): {} parameters",
                weights.display(),
                header.major,
                header.minor,
                header.revision,
                header.seen,
                model.network.parameter_count()
            );
            let model = match backbone_into {
                None => model,
                Some(detector_cfg) => {
                    let mut detector = Model::new(read_config(&detector_cfg)?, seed)?;
                    let copied = copy_backbone(&model.network, &mut detector.network)
                        .with_context(|| {
                            format!("copying the backbone into {}", detector_cfg.display())
                        })?;
                    if copied == 0 {
                        bail!("{} has no backbone.* tensors to copy", cfg.display());
                    }
                    outln!(
                        "copied {copied} backbone tensors into {}",
                        detector_cfg.display()
                    );
                    detector
                }
            };
            model.save(&out)?;
            outln!("wrote {}", out.display());
        }
        From::Safetensors {
            config,
            weights,
            out,
            force,
        } => {
            let mut inputs = vec![("--weights", weights.as_path())];
            inputs.extend(config.as_deref().map(|p| ("--config", p)));
            check_out(&out, &inputs, force)?;
            let bytes = AlignedBytes::read(&weights)
                .with_context(|| format!("reading {}", weights.display()))?;
            let reader = SafetensorsReader::parse(bytes.as_bytes())
                .with_context(|| format!("{}", weights.display()))?;
            let (model_config, config_origin) = match &config {
                Some(path) => (read_config(path)?, path.display().to_string()),
                None => {
                    let Some(text) = reader.metadata().get("config") else {
                        bail!(
                            "{} has no `config` in its metadata; give the model's \
                             configuration with --config",
                            weights.display()
                        );
                    };
                    let config = ModelConfig::from_cfg(text).with_context(|| {
                        format!("the `config` in the metadata of {}", weights.display())
                    })?;
                    (config, "its own metadata's configuration".to_string())
                }
            };
            Model::check_tensors(
                &model_config,
                reader.tensors(),
                &weights.display().to_string(),
            )
            .with_context(|| format!("{} does not fit {config_origin}", weights.display()))?;
            let mut model = Model::new(model_config, 0)?;
            load_tensors(&mut model.network, reader.tensors(), true, |_| false)
                .with_context(|| format!("{} does not fit {config_origin}", weights.display()))?;
            model.save(&out)?;
            outln!(
                "wrote {} ({} parameters)",
                out.display(),
                model.network.parameter_count()
            );
        }
    }
    Ok(())
}

pub fn export(args: ExportArgs) -> anyhow::Result<()> {
    match args.to {
        To::Safetensors {
            weights,
            out,
            force,
        } => {
            check_out(&out, &[("--weights", weights.as_path())], force)?;
            let model = Model::load(&weights)?;
            let tensors = to_tensors(&model.network);
            let views: Vec<_> = tensors.iter().map(|t| t.view()).collect();
            let mut metadata = BTreeMap::from([
                ("format".to_string(), "anchordist".to_string()),
                ("config".to_string(), model.config.to_cfg()),
            ]);
            if let Some(head) = &model.config.head {
                metadata.insert("anchors".to_string(), anchors_json(head));
            }
            safetensors::save(&out, &views, &metadata)
                .with_context(|| format!("writing {}", out.display()))?;
            outln!("wrote {} ({} tensors)", out.display(), views.len());
        }
        To::Onnx {
            weights,
            out,
            force,
        } => {
            check_out(&out, &[("--weights", weights.as_path())], force)?;
            let model = Model::load(&weights)?;
            anchordist::onnx::export(&model, &out)
                .with_context(|| format!("exporting {}", weights.display()))?;
            let c = &model.config;
            outln!(
                "wrote {} (input `{}` [1, {}, {}, {}], output `{}` {:?})",
                out.display(),
                anchordist::onnx::INPUT,
                c.channels,
                c.height,
                c.width,
                anchordist::onnx::OUTPUT,
                model
                    .network
                    .output_shapes([1, c.channels, c.height, c.width])?
                    .last()
                    .expect("a network has layers")
            );
        }
        To::Adw {
            weights,
            dtype,
            reference_focal,
            out,
            force,
        } => {
            let dtype = match dtype.as_str() {
                "f32" => DType::F32,
                "f16" => DType::F16,
                "bf16" => DType::BF16,
                other => bail!("--dtype {other}: expected f32, f16 or bf16"),
            };
            check_out(&out, &[("--weights", weights.as_path())], force)?;
            let mut model = Model::load(&weights)?;
            if let (Some(focal), Some(head)) = (reference_focal, model.config.head.as_mut()) {
                head.reference_focal = focal.0;
            }
            model
                .to_weight_file_as(dtype)
                .with_context(|| format!("{}: cannot be stored as {dtype:?}", weights.display()))?
                .save(&out)
                .with_context(|| format!("writing {}", out.display()))?;
            outln!(
                "wrote {} ({} parameters as {dtype:?})",
                out.display(),
                model.network.parameter_count()
            );
        }
    }
    Ok(())
}
