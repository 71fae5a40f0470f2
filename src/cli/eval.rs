//! `anchordist eval`: a detector's depth and detection metrics on a dataset (METHOD.md §7).

use std::path::PathBuf;
use std::time::Instant;

use anchordist::data::augment::{AugmentConfig, InputSize};
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::loader::{Loader, LoaderConfig};
use anchordist::eval::evaluate::Evaluator;
use anchordist::layers::Mode;
use anchordist::model::Model;
use anchordist::train::trainer::head_classes;
use anchordist::Threads;
use anyhow::Context;

/// Arguments of `anchordist eval`.
#[derive(clap::Args)]
pub struct Args {
    /// The model.
    #[arg(long)]
    weights: PathBuf,
    /// Dataset root in KITTI layout.
    #[arg(long)]
    data: PathBuf,
    /// Frames to evaluate (default: ImageSets/val.txt under --data if present, else all).
    #[arg(long)]
    split: Option<PathBuf>,
    /// Which protocol's table: association, detection or both.
    #[arg(long, default_value = "both")]
    protocol: String,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Detections scoring at least this count for precision and recall (AP uses every score).
    #[arg(long, default_value_t = 0.5)]
    score_threshold: f64,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let mut model = Model::load(&args.weights)?;
    let head = model
        .config
        .head
        .clone()
        .with_context(|| format!("{} is not a detector", args.weights.display()))?;
    let split = match &args.split {
        Some(s) if s.is_relative() && !s.exists() => Some(args.data.join(s)),
        Some(s) => Some(s.clone()),
        None => Some(args.data.join("ImageSets/val.txt")).filter(|p| p.exists()),
    };
    let dataset = Dataset::open(
        &args.data,
        split.as_deref(),
        DatasetConfig {
            classes: head_classes(&model),
            ..DatasetConfig::default()
        },
    )?;
    let size = InputSize::new(model.config.width as u32, model.config.height as u32)?;
    let loader = Loader::new(
        dataset,
        LoaderConfig {
            sizes: vec![size],
            augment: AugmentConfig::none(),
            shuffle: false,
            decode_threads: 1,
            distance_to: head.distance_to,
            ..LoaderConfig::default()
        },
    )?;
    if !(0.0..=1.0).contains(&args.score_threshold) {
        anyhow::bail!(
            "--score-threshold {}: must be in [0, 1]",
            args.score_threshold
        );
    }
    let mut evaluator = Evaluator::default();
    evaluator.operating_threshold = args.score_threshold;
    let (mut network_seconds, mut images) = (0.0, 0usize);
    let input = (size.width() as usize, size.height() as usize);
    for batch in loader.epoch(0)? {
        let batch = batch?;
        let start = Instant::now();
        let y = model
            .network
            .forward(threads, &batch.images, Mode::Inference)?;
        network_seconds += start.elapsed().as_secs_f64();
        images += batch.targets.len();
        for (b, t) in batch.targets.iter().enumerate() {
            evaluator.add_image(y, b, &head, t, input);
        }
    }
    let report = evaluator.report();
    let fps = images as f64 / network_seconds.max(1e-9);
    if args.json {
        let mut value = serde_json::to_value(&report)?;
        value["fps"] = serde_json::json!(fps);
        println!("{value}");
        return Ok(());
    }
    let table = super::demo::metrics_table(&report);
    let lines: Vec<&str> = table
        .lines()
        .enumerate()
        .filter(|(i, l)| {
            *i < 2
                || match args.protocol.as_str() {
                    "association" => l.starts_with("| association"),
                    "detection" => l.starts_with("| detection"),
                    _ => true,
                }
        })
        .map(|(_, l)| l)
        .collect();
    println!(
        "{} on {} frames of {} ({:.1} frames/s, network at batch 8, {} threads)",
        args.weights.display(),
        images,
        args.data.display(),
        fps,
        threads.count()
    );
    println!();
    println!("{}", lines.join("\n"));
    Ok(())
}
