//! The demo: the whole method on embedded defaults, needing nothing but the repository.
//! Synthesise a KITTI-like dataset, cluster anchor distances, train a small detector at
//! 416x128, evaluate it on the validation frames and draw what it sees; then the same for the
//! committed model of the synthetic benchmark, when the repository has it.
//!
//! A second run in the same folder reuses the dataset and resumes the training run.

use std::path::{Path, PathBuf};

use crate::anchors::objects::labelled_objects;
use crate::anchors::{compute_anchors, AnchorError, Anchors, DistanceFormat};
use crate::camera::DistanceTo;
use crate::config::{detector_cfg, ConfigError, ModelConfig};
use crate::data::dataset::{BadFrames, Dataset, DatasetConfig};
use crate::data::kitti::DataError;
use crate::data::loader::Loader;
use crate::data::synth::{write_dataset, DatasetSpec, DatasetSummary, SynthError};
use crate::detector::{DetectError, Detector};
use crate::eval::evaluate::EvalReport;
use crate::eval::report::{write_report, ReportError};
use crate::eval::run::{evaluate, EvalError, EvalOptions};
use crate::files::{create_dir, write_atomic, FileError};
use crate::head::method::{HeadError, Method};
use crate::model::{Model, ModelError};
use crate::network::DetectorShape;
use crate::paths::{check_output, PathError};
use crate::picture::visualize::{write_frame_views, ViewsError};
use crate::train::optim::AdamConfig;
use crate::train::setup::{loaders, LoaderSetup, SetupError};
use crate::train::trainer::{head_classes, train, Event, TrainError, TrainOptions};
use crate::Threads;

/// The synthetic frames' size: KITTI's.
pub const FRAME_SIZE: (u32, u32) = (1242, 375);

/// The committed model of the synthetic benchmark, relative to the repository.
pub const COMMITTED_MODEL: &str = "models/synth-car-k5-mult0.25-640x192.adw";

/// What the demo does.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoOptions {
    /// Where everything goes.
    pub out: PathBuf,
    /// Synthetic frames, a quarter of them for validation.
    pub frames: usize,
    /// Minutes of training.
    pub minutes: f64,
    /// Width multiplier of the detector.
    pub width_multiplier: f32,
    /// Seed of everything.
    pub seed: u64,
    /// A trained model to evaluate and draw on the same frames afterwards (skipped, with an
    /// event, where the file is absent).
    pub committed_model: Option<PathBuf>,
}

impl DemoOptions {
    /// The defaults into `out`: 600 frames, 5 minutes, width 1/4, seed 0, and this
    /// repository's [`COMMITTED_MODEL`] afterwards.
    pub fn new(out: PathBuf) -> Self {
        DemoOptions {
            out,
            frames: 600,
            minutes: 5.0,
            width_multiplier: 0.25,
            seed: 0,
            committed_model: Some(Path::new(env!("CARGO_MANIFEST_DIR")).join(COMMITTED_MODEL)),
        }
    }
}

/// The demo's stages, in order; [`DemoEvent::Stage`] gives the index.
pub const STAGES: usize = 5;

/// What the demo reports as it goes.
#[derive(Debug)]
#[non_exhaustive]
pub enum DemoEvent<'a> {
    /// Stage `index` (1..=[`STAGES`]) begins: what it does.
    Stage {
        /// 1-based.
        index: usize,
        /// What it does, e.g. `synthesising 600 KITTI-like frames into runs/demo/data`.
        text: String,
    },
    /// The dataset was written (not sent when a previous run's dataset is reused).
    Synthesised(&'a DatasetSummary),
    /// The anchor distances and prior boxes clustered from the training labels.
    Anchors(&'a Anchors),
    /// A training event.
    Training(Event<'a>),
    /// Frames of `frames` that were bad and left out, by the stage `what`.
    BadFrames {
        /// `training`, `anchors`.
        what: &'static str,
        /// The frames and why.
        bad: &'a BadFrames,
        /// Frames the stage read.
        frames: usize,
    },
    /// A model was evaluated on the validation frames; its report, frames and bird's-eye
    /// views are in `out`.
    Evaluated {
        /// The model file.
        model: &'a Path,
        /// Its metrics.
        report: &'a EvalReport,
        /// Where its report and frames went.
        out: &'a Path,
    },
    /// [`DemoOptions::committed_model`] is evaluated next, into `out`.
    Committed {
        /// The model file.
        model: &'a Path,
        /// Where its report and frames go.
        out: &'a Path,
    },
    /// The committed model is not here, so it is skipped.
    CommittedMissing(&'a Path),
}

/// Why the demo stopped; each names its file or stage.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DemoError {
    /// The output folder is not one the demo may write.
    #[error(transparent)]
    Path(#[from] PathError),
    /// A folder could not be made or a file written.
    #[error(transparent)]
    File(#[from] FileError),
    /// The synthetic dataset could not be written.
    #[error(transparent)]
    Synth(#[from] SynthError),
    /// The dataset could not be read.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The anchors could not be clustered.
    #[error("clustering the anchor distances: {0}")]
    Anchors(#[from] AnchorError),
    /// The head of the anchors could not be made.
    #[error(transparent)]
    Head(#[from] HeadError),
    /// The detector's configuration could not be made.
    #[error("the demo's detector configuration: {0}")]
    Config(#[from] ConfigError),
    /// A model could not be built or loaded.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The loaders could not be set up.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// Training stopped.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// Evaluation stopped.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// The report could not be written.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// The detector could not be made.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// The annotated frames could not be drawn.
    #[error(transparent)]
    Views(#[from] ViewsError),
    /// The dataset has no validation frames to evaluate on.
    #[error("{}: no validation frames", .0.display())]
    NoValidationFrames(PathBuf),
    /// The time budget is not a duration.
    #[error("{0} minutes of training: not a duration")]
    Minutes(f64),
}

/// Runs the demo as `options` say on `threads`; `on_frame` is called once per synthetic frame
/// written (from any thread), `on_event` as the stages go.
pub fn run(
    options: &DemoOptions,
    threads: &Threads,
    on_frame: &(dyn Fn() + Sync),
    on_event: &mut dyn FnMut(DemoEvent<'_>),
) -> Result<(), DemoError> {
    let o = options;
    let out = &o.out;
    check_output(("--out", out), &[], &[])?;
    create_dir(out)?;
    let data = out.join("data");
    on_event(DemoEvent::Stage {
        index: 1,
        text: format!(
            "synthesising {} KITTI-like frames into {}",
            o.frames,
            data.display()
        ),
    });
    if !data.join("ImageSets/val.txt").exists() {
        let spec = DatasetSpec {
            seed: o.seed,
            val_fraction: 0.25,
            ..DatasetSpec::clean(o.frames, FRAME_SIZE.0, FRAME_SIZE.1)
        };
        let summary = write_dataset(&data, &spec, threads, on_frame)?;
        on_event(DemoEvent::Synthesised(&summary));
    }

    on_event(DemoEvent::Stage {
        index: 2,
        text: "anchor distances (k = 5, squared) from the training labels".into(),
    });
    let train_split = data.join("ImageSets/train.txt");
    let dataset = Dataset::open(&data, Some(&train_split), DatasetConfig::default())?;
    let (frames, mut bad) = dataset.all_labels()?;
    let objects = labelled_objects(
        &dataset,
        &frames,
        DistanceTo::BottomCentre,
        FRAME_SIZE,
        None,
        &mut bad,
    )?;
    if !bad.is_empty() {
        on_event(DemoEvent::BadFrames {
            what: "anchors",
            bad: &bad,
            frames: dataset.frames().len(),
        });
    }
    let anchors = compute_anchors(&objects, 5, DistanceFormat::Squared, o.seed)?;
    on_event(DemoEvent::Anchors(&anchors));
    let head = Method::AnchorDistance.head(
        &anchors,
        vec!["Car".into()],
        DistanceTo::BottomCentre,
        None,
    )?;
    let shape = DetectorShape {
        width_multiplier: o.width_multiplier,
        predictors: 5,
        classes: 0,
        passthrough: true,
        distance_uncertainty: false,
        box_3d: false,
    };
    let cfg = detector_cfg(&shape, 416, 128, &head)?;
    let cfg_path = out.join("model.cfg");
    write_atomic(&cfg_path, cfg.as_bytes()).map_err(FileError::at("writing", &cfg_path))?;
    let config = ModelConfig::from_cfg(&cfg)?;

    on_event(DemoEvent::Stage {
        index: 3,
        text: format!(
            "training a width-{} detector at 416x128 for {} minutes on {} threads",
            o.width_multiplier,
            o.minutes,
            threads.count()
        ),
    });
    let run = out.join("run");
    let resume = run.join("last.adw").exists();
    let mut model = Model::new(config.clone(), o.seed)?;
    let setup = LoaderSetup {
        train_split: Some(train_split),
        val_split: Some(data.join("ImageSets/val.txt")),
        val_frames: 150,
        seed: o.seed,
        cache_mb: 1024,
        ..LoaderSetup::new(&data, &run, &config, head_classes(&model))
    };
    let (loader, val) = loaders(&setup)?;
    let val = val.ok_or_else(|| DemoError::NoValidationFrames(data.clone()))?;
    let time_budget = std::time::Duration::try_from_secs_f64(o.minutes * 60.0)
        .map_err(|_| DemoError::Minutes(o.minutes))?;
    let options = TrainOptions {
        epochs: 1000,
        adam: AdamConfig {
            learning_rate: 1e-3,
            warmup_steps: 50,
            ..AdamConfig::default()
        },
        checkpoint_every: 100,
        time_budget: Some(time_budget),
        ..TrainOptions::default()
    };
    train(
        &mut model,
        threads,
        &loader,
        Some(&val),
        &run,
        &options,
        resume,
        |event| on_event(DemoEvent::Training(event)),
    )?;
    report_bad_frames("training", &loader, on_event);
    // Evaluate and draw with the checkpoint of the best validation, as a user would deploy.
    let best = run.join("best.adw");
    let trained = if best.exists() {
        model = Model::load(&best)?;
        best
    } else {
        run.join("model.adw")
    };
    on_event(DemoEvent::Stage {
        index: 4,
        text: format!(
            "evaluation of {} on the validation frames",
            trained.display()
        ),
    });
    on_event(DemoEvent::Stage {
        index: 5,
        text: format!(
            "annotated frames and bird's-eye views in {}",
            out.join("frames").display()
        ),
    });
    evaluate_and_draw(model, threads, &val, &data, out, &trained, on_event)?;

    let Some(committed) = &o.committed_model else {
        return Ok(());
    };
    if !committed.exists() {
        on_event(DemoEvent::CommittedMissing(committed));
        return Ok(());
    }
    let dir = out.join("committed");
    on_event(DemoEvent::Committed {
        model: committed,
        out: &dir,
    });
    create_dir(&dir)?;
    let model = Model::load(committed)?;
    // Its own input size: the validation frames resized for it, not for the demo's model.
    let (_, own_val) = loaders(&LoaderSetup {
        run: &dir,
        config: &model.config,
        classes: head_classes(&model),
        augment: false,
        cache_mb: 0,
        ..setup.clone()
    })?;
    let own_val = own_val.ok_or_else(|| DemoError::NoValidationFrames(data.clone()))?;
    evaluate_and_draw(model, threads, &own_val, &data, &dir, committed, on_event)
}

/// Sends the bad frames of `loader`, if any.
fn report_bad_frames(what: &'static str, loader: &Loader, on_event: &mut dyn FnMut(DemoEvent<'_>)) {
    let bad = loader.bad_frames();
    if !bad.is_empty() {
        on_event(DemoEvent::BadFrames {
            what,
            bad: &bad,
            frames: loader.frames_per_epoch(),
        });
    }
}

/// Evaluates `model` (from `path`) on `val`, writes `metrics.md` and `metrics.json` into `out`
/// and the first validation frames, annotated and seen from above, into `out/frames`.
fn evaluate_and_draw(
    mut model: Model,
    threads: &Threads,
    val: &Loader,
    data: &Path,
    out: &Path,
    path: &Path,
    on_event: &mut dyn FnMut(DemoEvent<'_>),
) -> Result<(), DemoError> {
    let report = evaluate(
        &mut model,
        threads,
        val,
        EvalOptions::default(),
        &mut |_| {},
    )?
    .report;
    write_report(out, &report, None)?;
    let frames_dir = out.join("frames");
    create_dir(&frames_dir)?;
    let mut detector = Detector::new(model, threads.count())?;
    let config = DatasetConfig {
        strict: true,
        ..DatasetConfig::default()
    };
    let val_split = data.join("ImageSets/val.txt");
    let (frames, _) = Dataset::open(data, Some(&val_split), config)?.first_frames(4)?;
    write_frame_views(&mut detector, &frames, &frames_dir)?;
    on_event(DemoEvent::Evaluated {
        model: path,
        report: &report,
        out,
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The kinds of events of a run, in order, with runs of training events as one.
    fn run_kinds(options: &DemoOptions) -> Vec<String> {
        let mut kinds: Vec<String> = Vec::new();
        run(options, &Threads::new(Some(2)).unwrap(), &|| {}, &mut |e| {
            let kind = match e {
                DemoEvent::Stage { index, .. } => format!("stage {index}"),
                DemoEvent::Synthesised(s) => format!("synthesised {}", s.frames),
                DemoEvent::Anchors(a) => format!("anchors {}", a.distance_clusters.len()),
                DemoEvent::Training(_) => "training".into(),
                DemoEvent::BadFrames { what, .. } => format!("bad {what}"),
                DemoEvent::Evaluated { out, .. } => format!("evaluated into {}", out.display()),
                DemoEvent::Committed { .. } => "committed".into(),
                DemoEvent::CommittedMissing(_) => "committed missing".into(),
            };
            if kinds.last() != Some(&kind) {
                kinds.push(kind);
            }
        })
        .unwrap();
        kinds
    }

    #[test]
    fn the_demo_goes_through_its_stages_and_a_second_run_reuses_its_dataset() {
        let out = std::env::temp_dir().join(format!("anchordist-demo-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let options = DemoOptions {
            frames: 12,
            minutes: 0.01,
            width_multiplier: 0.125,
            committed_model: Some(out.join("no-such-model.adw")),
            ..DemoOptions::new(out.clone())
        };
        let evaluated = format!("evaluated into {}", out.display());
        let expected = |synthesised: bool| {
            let mut kinds = vec!["stage 1".to_string()];
            if synthesised {
                kinds.push("synthesised 12".into());
            }
            kinds.extend(
                [
                    "stage 2",
                    "anchors 5",
                    "stage 3",
                    "training",
                    "stage 4",
                    "stage 5",
                    &evaluated,
                    "committed missing",
                ]
                .map(String::from),
            );
            kinds
        };
        assert_eq!(run_kinds(&options), expected(true));
        for f in ["model.cfg", "metrics.json", "run/model.adw", "run/last.adw"] {
            assert!(out.join(f).exists(), "{f}");
        }
        assert!(std::fs::read_dir(out.join("frames")).unwrap().count() >= 2);
        assert_eq!(run_kinds(&options), expected(false));
        let refused = run(
            &DemoOptions {
                minutes: f64::NAN,
                ..options
            },
            &Threads::single(),
            &|| {},
            &mut |_| {},
        );
        assert!(matches!(refused, Err(DemoError::Minutes(_))), "{refused:?}");
        std::fs::remove_dir_all(&out).unwrap();
    }
}
