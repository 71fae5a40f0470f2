//! `anchordist import`: models from Darknet and safetensors files.

use std::path::{Path, PathBuf};

use anchordist::model::interchange::{self, ImportError};
use anchordist::paths::{check_output, check_replace, Role};
use anyhow::bail;

/// Arguments of `anchordist import`: one of its subcommands.
pub type ImportArgs = super::Subcommands<From>;

#[derive(clap::Subcommand)]
pub enum From {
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
        #[command(flatten)]
        out: OutFile,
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
        #[command(flatten)]
        out: OutFile,
    },
}

/// `--out` and `--force` of every `import` and `export`: the file written, which may not be
/// one of the inputs nor, without --force, an existing file. A command that writes another
/// file than a model says which in its help (`mut_args` with [`super::help_of`]).
#[derive(clap::Args)]
pub struct OutFile {
    /// The model file to write.
    #[arg(long)]
    out: PathBuf,
    /// Overwrite --out if it exists.
    #[arg(long)]
    force: bool,
}

impl OutFile {
    /// The file to write.
    pub fn path(&self) -> &Path {
        &self.out
    }

    /// Refuses an `--out` that is one of `inputs` or an existing file (unless --force).
    pub fn check(&self, inputs: &[Role<'_>]) -> anyhow::Result<()> {
        check_output(("--out", &self.out), inputs, &[])?;
        check_replace(&self.out, "a model file", self.force)?;
        Ok(())
    }
}

pub fn import(args: ImportArgs) -> anyhow::Result<()> {
    match args.command {
        From::Darknet {
            cfg,
            weights,
            backbone_into,
            seed,
            out,
        } => {
            let mut inputs = vec![("--config", cfg.as_path()), ("--weights", &weights)];
            inputs.extend(backbone_into.as_deref().map(|p| ("--backbone-into", p)));
            out.check(&inputs)?;
            let (model, header) = interchange::from_darknet_files(&cfg, &weights)?;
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
                    let (detector, copied) =
                        interchange::backbone_into(&model, &cfg, &detector_cfg, seed)?;
                    outln!(
                        "copied {copied} backbone tensors into {}",
                        detector_cfg.display()
                    );
                    detector
                }
            };
            model.save(out.path())?;
            outln!("wrote {}", out.path().display());
        }
        From::Safetensors {
            config,
            weights,
            out,
        } => {
            let mut inputs = vec![("--weights", weights.as_path())];
            inputs.extend(config.as_deref().map(|p| ("--config", p)));
            out.check(&inputs)?;
            let model = match interchange::from_safetensors(&weights, config.as_deref()) {
                Err(ImportError::NoConfig { path }) => bail!(
                    "{} has no `config` in its metadata; give the model's configuration with \
                     --config",
                    path.display()
                ),
                model => model?,
            };
            model.save(out.path())?;
            outln!(
                "wrote {} ({} parameters)",
                out.path().display(),
                model.network.parameter_count()
            );
        }
    }
    Ok(())
}
