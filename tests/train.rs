//! Training end to end on a small synthetic dataset: resuming from a checkpoint gives the
//! same weights as the uninterrupted run, a NaN loss stops the run with its last good
//! checkpoint intact, a corrupt checkpoint is a clear error, a resumed run keeps its best
//! model against a worse one, and a fresh start does not replace a run unless told to.

use std::path::{Path, PathBuf};

use anchordist::config::ModelConfig;
use anchordist::data::augment::{AugmentConfig, InputSize};
use anchordist::data::dataset::{Dataset, DatasetConfig};
use anchordist::data::loader::{Loader, LoaderConfig};
use anchordist::data::sensor::SensorEffects;
use anchordist::data::synth::{write_dataset, DatasetSpec, SceneDetail};
use anchordist::model::Model;
use anchordist::train::optim::AdamConfig;
use anchordist::train::trainer::{
    train, BestValidation, TrainError, TrainOptions, BEST_ABS_REL, BEST_STEP,
};
use anchordist::Threads;
use anchordist_weights::{AdwReader, MetaValue, WeightFile};

fn setup(name: &str) -> (PathBuf, Loader, ModelConfig) {
    let dir = std::env::temp_dir().join(format!("anchordist-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let spec = DatasetSpec {
        frames: 12,
        seed: 3,
        width: 416,
        height: 128,
        focal_scale: 1.0,
        mount: anchordist::data::synth::camera::MountRange::KITTI,
        val_fraction: 0.0,
        sensor: SensorEffects::none(),
        detail: SceneDetail::default(),
    };
    write_dataset(&dir.join("data"), &spec, &Threads::single(), &|| {}).unwrap();
    let dataset = Dataset::open(&dir.join("data"), None, DatasetConfig::default()).unwrap();
    let loader = Loader::new(
        dataset,
        LoaderConfig {
            batch_size: 4,
            sizes: vec![InputSize::new(416, 128).unwrap()],
            augment: AugmentConfig::default(),
            seed: 5,
            decode_threads: 1,
            ..LoaderConfig::default()
        },
    )
    .unwrap();
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/anchordist-mult0.125-416x128.cfg"
    ));
    let config = ModelConfig::from_cfg(&std::fs::read_to_string(path).unwrap()).unwrap();
    (dir, loader, config)
}

fn options(epochs: u64) -> TrainOptions {
    TrainOptions {
        epochs,
        adam: AdamConfig {
            learning_rate: 1e-3,
            warmup_steps: 2,
            ..AdamConfig::default()
        },
        checkpoint_every: 1,
        ..TrainOptions::default()
    }
}

fn values(model: &Model) -> Vec<u32> {
    model
        .network
        .named_tensors()
        .iter()
        .flat_map(|t| t.values.iter().map(|v| v.to_bits()))
        .collect()
}

#[test]
fn resume_after_a_nan_stop_matches_the_uninterrupted_run() {
    let (dir, loader, config) = setup("resume");
    let threads = Threads::new(Some(2)).unwrap();
    // Uninterrupted: 2 epochs of 3 batches.
    let mut straight = Model::new(config.clone(), 1).unwrap();
    train(
        &mut straight,
        &threads,
        &loader,
        None,
        &dir.join("straight"),
        &options(2),
        false,
        |_| {},
    )
    .unwrap();

    // Interrupted by a NaN at step 5 (mid-epoch 1): stops, keeps the step-4 checkpoint.
    let run = dir.join("interrupted");
    let mut model = Model::new(config.clone(), 1).unwrap();
    let nan = TrainOptions {
        inject_nan_at: Some(5),
        ..options(2)
    };
    let err = train(
        &mut model,
        &threads,
        &loader,
        None,
        &run,
        &nan,
        false,
        |_| {},
    )
    .unwrap_err();
    assert!(
        matches!(err, TrainError::NonFinite { step: 5, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("last.adw"), "{err}");
    let kept = Model::load(&run.join("last.adw")).unwrap();
    assert!(values(&kept) != values(&straight));
    assert!(!run.join("model.adw").exists());

    // Resumed: the same weights as the uninterrupted run, bit for bit.
    let mut resumed = Model::new(config.clone(), 99).unwrap();
    train(
        &mut resumed,
        &threads,
        &loader,
        None,
        &run,
        &options(2),
        true,
        |_| {},
    )
    .unwrap();
    assert!(
        values(&resumed) == values(&straight),
        "resumed weights differ from the uninterrupted run"
    );
    let log = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    assert_eq!(
        log.lines()
            .filter(|l| l.contains("\"kind\":\"step\""))
            .count(),
        6,
        "{log}"
    );

    // Starting over in a used folder is refused; a corrupt checkpoint is named.
    let e = train(
        &mut Model::new(config.clone(), 1).unwrap(),
        &threads,
        &loader,
        None,
        &run,
        &options(2),
        false,
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--resume"), "{e}");
    let last = run.join("last.adw");
    let mut bytes = std::fs::read(&last).unwrap();
    bytes.truncate(bytes.len() - 10);
    std::fs::write(&last, bytes).unwrap();
    let e = train(
        &mut Model::new(config, 1).unwrap(),
        &threads,
        &loader,
        None,
        &run,
        &options(3),
        true,
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("last.adw"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Rewrites the best-validation record of a checkpoint: `Some(abs_rel)` records it at step 3,
/// `None` removes it (as in checkpoints of older versions).
fn set_best_record(path: &Path, abs_rel: Option<f64>) {
    let mut file = WeightFile::from_bytes(&std::fs::read(path).unwrap()).unwrap();
    file.metadata.remove(BEST_ABS_REL);
    file.metadata.remove(BEST_STEP);
    if let Some(abs_rel) = abs_rel {
        file.metadata
            .insert(BEST_ABS_REL.into(), MetaValue::F64(abs_rel));
        file.metadata.insert(BEST_STEP.into(), MetaValue::U64(3));
    }
    file.save(path).unwrap();
}

fn best_record(path: &Path) -> Option<BestValidation> {
    let bytes = std::fs::read(path).unwrap();
    BestValidation::from_reader(&AdwReader::parse(&bytes).unwrap())
}

#[test]
fn a_resumed_run_replaces_best_adw_only_with_a_better_model() {
    let (dir, loader, config) = setup("best");
    let val = Loader::new(
        Dataset::open(&dir.join("data"), None, DatasetConfig::default()).unwrap(),
        LoaderConfig {
            batch_size: 4,
            sizes: vec![InputSize::new(416, 128).unwrap()],
            augment: AugmentConfig::none(),
            shuffle: false,
            decode_threads: 1,
            ..LoaderConfig::default()
        },
    )
    .unwrap();
    let threads = Threads::new(Some(2)).unwrap();
    let run = dir.join("run");
    let (last, best) = (run.join("last.adw"), run.join("best.adw"));
    let resume = |epochs: u64| {
        let mut model = Model::new(config.clone(), 1).unwrap();
        train(
            &mut model,
            &threads,
            &loader,
            Some(&val),
            &run,
            &options(epochs),
            epochs > 1,
            |_| {},
        )
        .unwrap();
    };
    resume(1);
    let first = best_record(&best).expect("best.adw records its validation");
    assert_eq!(first.step, 3);

    // A record better than any validation here (as after a longer run): the resumed run's
    // validation is worse and leaves best.adw alone, whether the checkpoint or best.adw
    // holds the record.
    for (epochs, in_last, in_best) in [(2, Some(1e-9), None), (3, None, Some(1e-9))] {
        set_best_record(&last, in_last);
        set_best_record(&best, in_best);
        let before = std::fs::read(&best).unwrap();
        resume(epochs);
        assert!(
            std::fs::read(&best).unwrap() == before,
            "epoch {epochs}: a worse model replaced best.adw"
        );
        let kept = best_record(&last).unwrap();
        assert_eq!((kept.abs_rel, kept.step), (1e-9, 3));
    }

    // A checkpoint of an older version, without the record: the first validation sets it.
    set_best_record(&last, None);
    set_best_record(&best, None);
    resume(4);
    assert_eq!(best_record(&best).map(|b| b.step), Some(12));

    // A fresh start where a run's models lie is refused, naming them, unless overwriting.
    std::fs::remove_file(&last).unwrap();
    let fresh = |overwrite: bool| {
        train(
            &mut Model::new(config.clone(), 1).unwrap(),
            &threads,
            &loader,
            None,
            &run,
            &TrainOptions {
                overwrite,
                ..options(1)
            },
            false,
            |_| {},
        )
    };
    let before = std::fs::read(&best).unwrap();
    let e = fresh(false).unwrap_err().to_string();
    assert!(
        e.contains("best.adw") && e.contains("model.adw") && e.contains("--force"),
        "{e}"
    );
    assert!(std::fs::read(&best).unwrap() == before);
    fresh(true).unwrap();
    assert!(!best.exists(), "the replaced run's best.adw is left");
    let log = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 3, "{log}");
    std::fs::remove_dir_all(&dir).unwrap();
}
