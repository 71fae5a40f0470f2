//! `anchordist train`: trains a detector on a dataset in KITTI layout.

use std::path::{Path, PathBuf};

use anchordist::data::augment::InputSize;
use anchordist::data::loader::Loader;
use anchordist::model::Model;
use anchordist::paths::check_output;
use anchordist::train::optim::AdamConfig;
use anchordist::train::setup::{initial_model, loaders, run_steps, split_under, LoaderSetup};
use anchordist::train::trainer::{
    check_fresh_start, check_training_memory, head_classes, train, TrainOptions,
};
use anchordist::Threads;
use anyhow::Context;

use super::values;

mod augment_args;
mod loss_weights;
mod progress;

pub use progress::TrainBar;

/// Arguments of `anchordist train`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in KITTI layout.
    #[arg(long)]
    data: PathBuf,
    /// The model configuration (a detector .cfg; see configs/).
    #[arg(long)]
    config: PathBuf,
    /// Start from this model's weights instead of a fresh initialisation (e.g. one made by
    /// `import darknet --backbone-into`); a model without distance log-variances can start a
    /// configuration that adds them (`config` writes them by default).
    #[arg(long)]
    init: Option<PathBuf>,
    /// The run folder: checkpoints, metrics log, final model.
    #[arg(long)]
    out: PathBuf,
    /// Training split (default: ImageSets/train.txt under --data if present, else every frame).
    #[arg(long)]
    split: Option<PathBuf>,
    /// Validation split (default: ImageSets/val.txt under --data if present).
    #[arg(long)]
    val_split: Option<PathBuf>,
    /// Validate on at most this many frames of the validation split (0: no validation).
    #[arg(long, default_value_t = 500)]
    val_frames: usize,
    /// Epochs in all.
    #[arg(long, default_value_t = 10, value_parser = values::epochs)]
    epochs: u64,
    /// Images per batch.
    #[arg(long, default_value_t = 8, value_parser = values::batch)]
    batch: usize,
    /// Adam's learning rate (the published 1e-4).
    #[arg(long, default_value_t = 1e-4, value_parser = values::learning_rate)]
    lr: f32,
    /// Decoupled weight decay.
    #[arg(long, default_value_t = 5e-4, value_parser = values::finite_non_negative_f32)]
    weight_decay: f32,
    /// Warm-up steps.
    #[arg(long, default_value_t = 100)]
    warmup: u64,
    /// Decay the learning rate along a half cosine to 1% of it by the last step of --epochs.
    #[arg(long)]
    cosine: bool,
    /// Seed of initialisation, shuffling and augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Start afresh even if --out holds a run (its models are replaced).
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// Steps between validations (0: each epoch's end).
    #[arg(long, default_value_t = 0)]
    val_every: u64,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 200)]
    checkpoint_every: u64,
    /// Input sizes to draw from per batch (multi-resolution), e.g. 416x128,480x160; default:
    /// the configuration's.
    #[arg(long, value_delimiter = ',', value_parser = values::input_size)]
    sizes: Vec<InputSize>,
    #[command(flatten)]
    augment: augment_args::AugmentArgs,
    /// MiB of resized frames the training loader (and the validation loader) keeps in memory
    /// after first reading them (0: read every frame every epoch).
    #[arg(long, default_value_t = 4096)]
    cache_mb: usize,
    /// Stop after this many minutes of training (checkpoint, validate and save first).
    #[arg(long, value_parser = values::minutes)]
    minutes: Option<f64>,
    #[command(flatten)]
    loss: loss_weights::LossWeightArgs,
    #[command(flatten)]
    bad_frames: values::BadFramesArg,
    /// Fault injection for the recovery tests: make this step's loss NaN.
    #[arg(long, hide = true)]
    inject_nan_at: Option<u64>,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let train_split = split_under(&args.data, &args.split, "ImageSets/train.txt");
    let val_split = split_under(&args.data, &args.val_split, "ImageSets/val.txt");
    let mut inputs = vec![("--config", args.config.as_path())];
    inputs.extend(args.init.as_deref().map(|p| ("--init", p)));
    inputs.extend(train_split.as_deref().map(|p| ("--split", p)));
    inputs.extend(val_split.as_deref().map(|p| ("--val-split", p)));
    check_output(("--out", &args.out), &inputs, &[("--data", &args.data)])?;
    check_fresh_start(&args.out, args.resume, args.force)?;
    let mut model = initial_model(&args.config, args.init.as_deref(), args.seed)?;
    check_memory(&model, &args)?;
    let config = model.config.clone();
    let (loader, val) = loaders(&LoaderSetup {
        data: &args.data,
        train_split,
        val_split,
        val_frames: args.val_frames,
        run: &args.out,
        config: &config,
        classes: head_classes(&model),
        batch: args.batch,
        sizes: &args.sizes,
        augment: !args.augment.no_augment,
        sensor: (args.augment.sensor_augment, args.augment.sensor_augment_p),
        flip: args.augment.flip,
        zoom: args.augment.zoom(),
        seed: args.seed,
        cache_mb: args.cache_mb,
        max_bad_frames: args.bad_frames.max_bad_frames,
    })?;
    let options = TrainOptions {
        epochs: args.epochs,
        adam: AdamConfig {
            learning_rate: args.lr,
            weight_decay: args.weight_decay,
            warmup_steps: args.warmup,
            cosine_steps: if args.cosine {
                run_steps(args.epochs, &loader)
            } else {
                0
            },
            ..AdamConfig::default()
        },
        checkpoint_every: args.checkpoint_every,
        val_every: args.val_every,
        inject_nan_at: args.inject_nan_at,
        weights: args.loss.weights(),
        time_budget: args.minutes.map(values::minutes_duration),
        overwrite: args.force,
    };
    let report = train_with_progress(
        &mut model,
        threads,
        &loader,
        val.as_ref(),
        &args.out,
        &options,
        args.resume,
    )?;
    super::report_bad_frames("training", &loader);
    if let Some(val) = &val {
        super::report_bad_frames("validation", val);
    }
    outln!("wrote {}", args.out.join("model.adw").display());
    if let Some(r) = report {
        outln!("{}", r.to_json(None));
    }
    Ok(())
}

/// Refuses, before any frame is read, sizes and a batch whose training steps need more memory
/// than the limit or than the process can have ([`check_training_memory`]), naming where the
/// size came from: `--sizes` or the configuration's `width` and `height`.
fn check_memory(model: &Model, args: &Args) -> anyhow::Result<()> {
    let (width, height) = (model.config.width, model.config.height);
    let sizes = match args.sizes.as_slice() {
        [] => vec![InputSize::new(width as u32, height as u32)?],
        sizes => sizes.to_vec(),
    };
    for size in sizes {
        check_training_memory(&model.network, size, args.batch).with_context(|| {
            let source = if args.sizes.is_empty() {
                format!("{}: width={width}, height={height}", args.config.display())
            } else {
                format!("--sizes {}x{}", size.width(), size.height())
            };
            format!("{source} with --batch {}", args.batch)
        })?;
    }
    Ok(())
}

/// [`train`] with a progress bar (loss terms, images/s, ETA) and validation lines.
pub fn train_with_progress(
    model: &mut Model,
    threads: &Threads,
    loader: &Loader,
    val: Option<&Loader>,
    out: &Path,
    options: &TrainOptions,
    resume: bool,
) -> anyhow::Result<Option<anchordist::eval::evaluate::EvalReport>> {
    let mut bar = progress::TrainBar::new()?;
    let report = train(model, threads, loader, val, out, options, resume, |event| {
        bar.show(event)
    });
    bar.finish();
    Ok(report?)
}
