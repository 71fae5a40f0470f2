//! Trains and evaluates a detector with the library alone: a tiny synthetic dataset, the
//! run's loaders, one epoch of the smallest committed configuration, and the evaluation of
//! the trained model on the validation frames.
//!
//! `cargo run --release --example train_and_eval` (a few seconds; writes under the system's
//! temporary directory).

use anchordist::boxes::ObjectClass;
use anchordist::config::ModelConfig;
use anchordist::data::synth::{write_dataset, DatasetSpec};
use anchordist::eval::report::metrics_table;
use anchordist::eval::run::{evaluate, EvalOptions};
use anchordist::model::Model;
use anchordist::train::setup::{loaders, split_under, LoaderSetup};
use anchordist::train::trainer::{train, TrainOptions};
use anchordist::Threads;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let threads = Threads::new(None)?;
    let dir = std::env::temp_dir().join(format!("anchordist-example-{}", std::process::id()));
    let (data, run) = (dir.join("data"), dir.join("run"));
    let spec = DatasetSpec {
        seed: 1,
        ..DatasetSpec::clean(8, 416, 128)
    };
    write_dataset(&data, &spec, &threads, &|| {})?;

    let cfg = include_str!("../configs/anchordist-mult0.125-416x128.cfg");
    let config = ModelConfig::from_cfg(cfg)?;
    let mut model = Model::new(config.clone(), 0)?;
    let (train_loader, val_loader) = loaders(&LoaderSetup {
        train_split: split_under(&data, &None, "ImageSets/train.txt"),
        val_split: split_under(&data, &None, "ImageSets/val.txt"),
        val_frames: usize::MAX,
        batch: 4,
        cache_mb: 0,
        max_bad_frames: 0.0,
        ..LoaderSetup::new(&data, &run, &config, vec![ObjectClass::Car])
    })?;
    let options = TrainOptions {
        epochs: 1,
        ..TrainOptions::default()
    };
    train(
        &mut model,
        &threads,
        &train_loader,
        None,
        &run,
        &options,
        false,
        |_| {},
    )?;

    let val_loader = val_loader.ok_or("the synthetic dataset has validation frames")?;
    let evaluation = evaluate(
        &mut model,
        &threads,
        &val_loader,
        EvalOptions::default(),
        &mut |_| {},
    )?;
    println!(
        "{}",
        metrics_table(&evaluation.report, Some(evaluation.fps))
    );
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}
