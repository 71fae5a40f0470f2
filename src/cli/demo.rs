//! `anchordist demo`: the whole method on embedded defaults, needing nothing but the
//! repository: synthesise a KITTI-like dataset, cluster anchor distances, train a small
//! detector, evaluate it, and draw what it sees.

use std::path::PathBuf;

use anchordist::anchors::{compute_anchors, DistanceFormat};
use anchordist::camera::DistanceTo;
use anchordist::config::{detector_cfg, ModelConfig};
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::synth::{write_dataset, DatasetSpec};
use anchordist::detector::Detector;
use anchordist::eval::report::{metrics_table, write_report};
use anchordist::eval::run::{evaluate, EvalOptions};
use anchordist::files::{create_dir, write_atomic};
use anchordist::head::method::Method;
use anchordist::model::Model;
use anchordist::network::DetectorShape;
use anchordist::picture::visualize::write_frame_views;
use anchordist::train::optim::AdamConfig;
use anchordist::train::setup::{loaders, LoaderSetup};
use anchordist::train::trainer::{head_classes, TrainOptions};
use anchordist::Threads;
use anyhow::Context;

use super::train::train_with_progress;
use super::values;

/// Arguments of `anchordist demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Where everything goes.
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Synthetic frames (a quarter of them for validation).
    #[arg(long, default_value_t = 600)]
    frames: usize,
    /// Minutes of training.
    #[arg(long, default_value_t = 5.0, value_parser = values::minutes)]
    minutes: f64,
    /// Width multiplier of the detector.
    #[arg(long, default_value_t = 0.25, value_parser = values::width_multiplier)]
    mult: f32,
    /// Seed of everything.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let out = &args.out;
    anchordist::paths::check_output(("--out", out), &[], &[])?;
    create_dir(out)?;
    let data = out.join("data");
    outln!(
        "1/5 synthesising {} KITTI-like frames into {}",
        args.frames,
        data.display()
    );
    if !data.join("ImageSets/val.txt").exists() {
        let spec = DatasetSpec {
            seed: args.seed,
            val_fraction: 0.25,
            ..DatasetSpec::clean(args.frames, 1242, 375)
        };
        let bar = indicatif::ProgressBar::new(args.frames as u64);
        let summary = write_dataset(&data, &spec, threads, &|| bar.inc(1))?;
        bar.finish_and_clear();
        outln!(
            "   {} train and {} val frames, {} cars",
            summary.train,
            summary.val,
            summary.cars
        );
    }

    outln!("2/5 anchor distances (k = 5, squared) from the training labels");
    let dataset = Dataset::open(
        &data,
        Some(&data.join("ImageSets/train.txt")),
        DatasetConfig::default(),
    )?;
    let (objects, _, _) =
        super::anchors::anchor_objects(&dataset, DistanceTo::BottomCentre, (1242, 375), None)?;
    let anchors = compute_anchors(&objects, 5, DistanceFormat::Squared, args.seed)?;
    out!("{}", anchors.table(1242.0, 375.0));
    let head = Method::AnchorDistance.head(
        &anchors,
        vec!["Car".into()],
        DistanceTo::BottomCentre,
        None,
    )?;
    let shape = DetectorShape {
        width_multiplier: args.mult,
        predictors: 5,
        classes: 0,
        passthrough: true,
        distance_uncertainty: false,
        box_3d: false,
    };
    let cfg = detector_cfg(&shape, 416, 128, &head)?;
    write_atomic(&out.join("model.cfg"), cfg.as_bytes())?;
    let config = ModelConfig::from_cfg(&cfg)?;

    outln!(
        "3/5 training a width-{} detector at 416x128 for {} minutes on {} threads",
        args.mult,
        args.minutes,
        threads.count()
    );
    let run = out.join("run");
    let resume = run.join("last.adw").exists();
    let mut model = Model::new(config.clone(), args.seed)?;
    let setup = LoaderSetup {
        train_split: Some(data.join("ImageSets/train.txt")),
        val_split: Some(data.join("ImageSets/val.txt")),
        val_frames: 150,
        seed: args.seed,
        cache_mb: 1024,
        ..LoaderSetup::new(&data, &run, &config, head_classes(&model))
    };
    let (loader, val) = loaders(&setup)?;
    let options = TrainOptions {
        epochs: 1000,
        adam: AdamConfig {
            learning_rate: 1e-3,
            warmup_steps: 50,
            ..AdamConfig::default()
        },
        checkpoint_every: 100,
        time_budget: Some(values::minutes_duration(args.minutes)),
        ..TrainOptions::default()
    };
    train_with_progress(
        &mut model,
        threads,
        &loader,
        val.as_ref(),
        &run,
        &options,
        resume,
    )?;
    super::report_bad_frames("training", &loader);
    // Evaluate and draw with the checkpoint of the best validation, as a user would deploy.
    let best = run.join("best.adw");
    if best.exists() {
        model = Model::load(&best)?;
    }
    let val = val.context("the demo always has validation frames")?;
    outln!(
        "4/5 evaluation of {} on the validation frames",
        best.display()
    );
    let frames_dir = out.join("frames");
    outln!(
        "5/5 annotated frames and bird's-eye views in {}",
        frames_dir.display()
    );
    evaluate_and_draw(model, threads, &val, &data, out, &frames_dir)?;

    // The model trained longer on the synthetic benchmark (models/README.md), on the same frames.
    let committed = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(COMMITTED_MODEL);
    if committed.exists() {
        let dir = out.join("committed");
        outln!(
            "and {} (44 minutes of training on the synthetic benchmark) on the same frames, into {}",
            COMMITTED_MODEL,
            dir.display()
        );
        create_dir(&dir)?;
        let model = Model::load(&committed)?;
        // Its own input size: the validation frames resized for it, not for the demo's model.
        let (_, own_val) = loaders(&LoaderSetup {
            run: &dir,
            config: &model.config,
            classes: head_classes(&model),
            augment: false,
            cache_mb: 0,
            ..setup.clone()
        })?;
        let own_val = own_val.context("the demo always has validation frames")?;
        evaluate_and_draw(model, threads, &own_val, &data, &dir, &dir.join("frames"))?;
    } else {
        outln!(
            "({} is not here: skipping the committed model)",
            committed.display()
        );
    }
    outln!("done: {}", out.display());
    Ok(())
}

/// The committed model of the synthetic benchmark, relative to the repository.
const COMMITTED_MODEL: &str = "models/synth-car-k5-mult0.25-640x192.adw";

/// Evaluates `model` on `val`, writes `metrics.md` and `metrics.json` into `out` and the
/// first validation frames, annotated and seen from above, into `frames_dir`.
fn evaluate_and_draw(
    mut model: Model,
    threads: &Threads,
    val: &anchordist::data::loader::Loader,
    data: &std::path::Path,
    out: &std::path::Path,
    frames_dir: &std::path::Path,
) -> anyhow::Result<()> {
    let report = evaluate(
        &mut model,
        threads,
        val,
        EvalOptions::default(),
        &mut |_| {},
    )?
    .report;
    outln!("   {} validation frames", report.images);
    out!("{}", metrics_table(&report, None));
    write_report(out, &report, None)?;
    std::fs::create_dir_all(frames_dir)?;
    let mut detector = Detector::new(model, threads.count())?;
    let config = DatasetConfig {
        strict: true,
        ..DatasetConfig::default()
    };
    let val_split = data.join("ImageSets/val.txt");
    let (frames, _) = Dataset::open(data, Some(&val_split), config)?.first_frames(4)?;
    write_frame_views(&mut detector, &frames, frames_dir)?;
    Ok(())
}
