//! `anchordist export`: models to safetensors, ONNX or plain (optionally half-precision)
//! model files.

use std::path::PathBuf;

use anchordist::model::interchange;
use anchordist::model::Model;
use anchordist_weights::DType;
use anyhow::{bail, Context};

use super::import::OutFile;

/// Arguments of `anchordist export`: one of its subcommands.
pub type ExportArgs = super::Subcommands<To>;

#[derive(clap::Subcommand)]
pub enum To {
    /// A safetensors file with PyTorch-style names and the configuration in its metadata.
    #[command(mut_args(super::help_of("out", "The safetensors file to write")))]
    Safetensors {
        /// The model (or checkpoint) to export.
        #[arg(long)]
        weights: PathBuf,
        #[command(flatten)]
        out: OutFile,
    },
    /// An ONNX graph (opset 17) at the model's input size: input `input` [1, 3, H, W], planar
    /// RGB in [0, 1]; output `pred`, the head's raw output before decoding; batch norm folded
    /// (README, "Deploying elsewhere").
    #[command(mut_args(super::help_of("out", "The ONNX file to write")))]
    Onnx {
        /// The model (or checkpoint) to export.
        #[arg(long)]
        weights: PathBuf,
        #[command(flatten)]
        out: OutFile,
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
        #[command(flatten)]
        out: OutFile,
    },
}

pub fn export(args: ExportArgs) -> anyhow::Result<()> {
    match args.command {
        To::Safetensors { weights, out } => {
            out.check(&[("--weights", weights.as_path())])?;
            let tensors = interchange::to_safetensors(&Model::load(&weights)?, out.path())?;
            outln!("wrote {} ({tensors} tensors)", out.path().display());
        }
        To::Onnx { weights, out } => {
            out.check(&[("--weights", weights.as_path())])?;
            let model = Model::load(&weights)?;
            anchordist::onnx::export(&model, out.path())
                .with_context(|| format!("exporting {}", weights.display()))?;
            let c = &model.config;
            outln!(
                "wrote {} (input `{}` [1, {}, {}, {}], output `{}` {:?})",
                out.path().display(),
                anchordist::onnx::INPUT,
                c.channels,
                c.height,
                c.width,
                anchordist::onnx::OUTPUT,
                model
                    .network
                    .output_shapes(c.input_shape())?
                    .last()
                    .expect("a network has layers")
            );
        }
        To::Adw {
            weights,
            dtype,
            reference_focal,
            out,
        } => {
            let dtype = match dtype.as_str() {
                "f32" => DType::F32,
                "f16" => DType::F16,
                "bf16" => DType::BF16,
                other => bail!("--dtype {other}: expected f32, f16 or bf16"),
            };
            out.check(&[("--weights", weights.as_path())])?;
            let mut model = Model::load(&weights)?;
            if let (Some(focal), Some(head)) = (reference_focal, model.config.head.as_mut()) {
                head.reference_focal = focal.0;
            }
            interchange::to_adw_as(&model, dtype, &weights, out.path())?;
            outln!(
                "wrote {} ({} parameters as {dtype:?})",
                out.path().display(),
                model.network.parameter_count()
            );
        }
    }
    Ok(())
}
