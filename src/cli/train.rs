//! `anchordist train`: trains a detector on a dataset in KITTI layout.

use std::path::{Path, PathBuf};

use anchordist::config::ModelConfig;
use anchordist::data::augment::{AugmentConfig, InputSize};
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::loader::{Loader, LoaderConfig};
use anchordist::model::Model;
use anchordist::train::optim::AdamConfig;
use anchordist::train::trainer::{head_classes, train, Event, TrainOptions};
use anchordist::Threads;
use anyhow::{bail, Context};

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
    /// `import darknet --backbone-into`).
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
    /// Validate on at most this many frames of the validation split.
    #[arg(long, default_value_t = 500)]
    val_frames: usize,
    /// Epochs in all.
    #[arg(long, default_value_t = 10)]
    epochs: u64,
    /// Images per batch.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Adam's learning rate (the published 1e-4).
    #[arg(long, default_value_t = 1e-4)]
    lr: f32,
    /// Decoupled weight decay.
    #[arg(long, default_value_t = 5e-4)]
    weight_decay: f32,
    /// Warm-up steps.
    #[arg(long, default_value_t = 100)]
    warmup: u64,
    /// Seed of initialisation, shuffling and augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Steps between validations (0: each epoch's end).
    #[arg(long, default_value_t = 0)]
    val_every: u64,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 200)]
    checkpoint_every: u64,
    /// Input sizes to draw from per batch (multi-resolution), e.g. 416x128,480x160; default:
    /// the configuration's.
    #[arg(long, value_delimiter = ',')]
    sizes: Vec<String>,
    /// Turn off photometric augmentation.
    #[arg(long)]
    no_augment: bool,
    /// Fault injection for the recovery tests: make this step's loss NaN.
    #[arg(long, hide = true)]
    inject_nan_at: Option<u64>,
}

fn split_under(data: &Path, given: &Option<PathBuf>, default: &str) -> Option<PathBuf> {
    match given {
        Some(p) if p.is_relative() && !p.exists() && data.join(p).exists() => Some(data.join(p)),
        Some(p) => Some(p.clone()),
        None => Some(data.join(default)).filter(|p| p.exists()),
    }
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let text = std::fs::read(&args.config)
        .with_context(|| format!("reading {}", args.config.display()))?;
    let config =
        ModelConfig::from_cfg_bytes(&text).with_context(|| args.config.display().to_string())?;
    let Some(head) = config.head.clone() else {
        bail!(
            "{} has no [anchor_distance] head: only detectors can be trained",
            args.config.display()
        );
    };
    let mut model = match &args.init {
        Some(init) => {
            let m = Model::load(init)?;
            if m.config.network != config.network {
                bail!(
                    "{} is not a model of {}",
                    init.display(),
                    args.config.display()
                );
            }
            Model {
                config: config.clone(),
                network: m.network,
            }
        }
        None => Model::new(config.clone(), args.seed)?,
    };
    let classes = head_classes(&model);
    if classes.len() != head.classes.len() {
        bail!(
            "{}: every class of the head must be a KITTI class",
            args.config.display()
        );
    }
    let dataset_config = DatasetConfig {
        classes: classes.clone(),
        ..DatasetConfig::default()
    };
    let train_split = split_under(&args.data, &args.split, "ImageSets/train.txt");
    let dataset = Dataset::open(&args.data, train_split.as_deref(), dataset_config.clone())?;
    let sizes = if args.sizes.is_empty() {
        vec![InputSize::new(config.width as u32, config.height as u32)?]
    } else {
        args.sizes
            .iter()
            .map(|s| s.parse::<InputSize>().map_err(anyhow::Error::msg))
            .collect::<anyhow::Result<_>>()?
    };
    let loader_config = LoaderConfig {
        batch_size: args.batch,
        sizes,
        augment: if args.no_augment {
            AugmentConfig::none()
        } else {
            AugmentConfig::default()
        },
        shuffle: true,
        seed: args.seed,
        decode_threads: 1,
        prefetch: 2,
        distance_to: head.distance_to,
    };
    let loader = Loader::new(dataset, loader_config.clone())?;
    let val = match split_under(&args.data, &args.val_split, "ImageSets/val.txt") {
        Some(split) => {
            let mut ids = anchordist::data::dataset::read_split(&split)?;
            ids.truncate(args.val_frames);
            let tmp = args.out.join("val-split.txt");
            std::fs::create_dir_all(&args.out)?;
            anchordist::files::write_atomic(&tmp, (ids.join("\n") + "\n").as_bytes())?;
            let dataset = Dataset::open(&args.data, Some(&tmp), dataset_config)?;
            let config = LoaderConfig {
                sizes: vec![InputSize::new(config.width as u32, config.height as u32)?],
                augment: AugmentConfig::none(),
                shuffle: false,
                ..loader_config
            };
            Some(Loader::new(dataset, config)?)
        }
        None => None,
    };
    let options = TrainOptions {
        epochs: args.epochs,
        adam: AdamConfig {
            learning_rate: args.lr,
            weight_decay: args.weight_decay,
            warmup_steps: args.warmup,
            ..AdamConfig::default()
        },
        checkpoint_every: args.checkpoint_every,
        val_every: args.val_every,
        inject_nan_at: args.inject_nan_at,
        ..TrainOptions::default()
    };
    let bar = indicatif::ProgressBar::new(0).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} eta {eta}")
            .context("progress bar template")?,
    );
    let mut rate = 0.0f64;
    let report = train(
        &mut model,
        threads,
        &loader,
        val.as_ref(),
        &args.out,
        &options,
        args.resume,
        |event| match event {
            Event::Start { step, total } => {
                bar.set_length(total);
                bar.set_position(step);
            }
            Event::Step(s) => {
                let r = s.images as f64 / s.seconds.max(1e-9);
                rate = if rate == 0.0 { r } else { 0.9 * rate + 0.1 * r };
                let t = &s.terms;
                bar.set_message(format!(
                    "loss {:.3} (box {:.3} dist {:.3} obj {:.3} noobj {:.3}) {rate:.1} img/s",
                    t.total(),
                    t.bbox,
                    t.distance,
                    t.objectness,
                    t.no_objectness
                ));
                bar.set_position(s.step);
            }
            Event::Validation { step, loss, report } => {
                let a = &report.association;
                bar.println(format!(
                "step {step}: val loss {loss:.3}; association delta1 {:.3} AbsRel {:.3} RMSE {:.2} m ({} objects)",
                a.delta1, a.abs_rel, a.rmse, a.count
            ));
            }
            Event::Checkpoint(_) => {}
        },
    );
    bar.finish();
    let report = report?;
    println!("wrote {}", args.out.join("model.adw").display());
    if let Some(r) = report {
        println!("{}", serde_json::to_string(&r)?);
    }
    Ok(())
}
