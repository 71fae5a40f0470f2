//! The training loop: epochs of batches through [`train_step_timed`], a metrics log, validation,
//! and checkpoints written atomically that a later run resumes from exactly.
//!
//! A run's folder holds `last.adw` (the latest checkpoint: model, Adam's moments, step,
//! position in the epoch), `best.adw` (the checkpoint of the best validation so far, by
//! AbsRel under the association protocol), `model.adw` (the final model),
//! `metrics.jsonl` (one JSON object per step and per validation) and `curves.png` (its
//! picture, redrawn at each validation and at the end). Every checkpoint records the best
//! validation so far and its step, so that a resumed run replaces `best.adw` only with a
//! better model.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::optim::{Adam, AdamConfig};
use super::step::{ground_truth, train_step_timed, StepError, StepTimes};
use crate::boxes::ObjectClass;
use crate::data::augment::InputSize;
use crate::data::kitti::DataError;
use crate::data::loader::{Loader, LoaderError};
use crate::eval::evaluate::EvalReport;
use crate::eval::run::{evaluate, EvalError, EvalOptions};
use crate::head::loss::{LossTerms, LossWeights};
use crate::model::{Model, ModelError};
use crate::network::Network;
use crate::tensor::Tensor;
use crate::Threads;
use anchordist_weights::checkpoint::{optim_name, TrainState};
use anchordist_weights::{AdwReader, AlignedBytes, MetaRef, MetaValue, Tensor as FileTensor};

/// Metadata key: the index of the next batch of the current epoch.
pub const BATCH_IN_EPOCH: &str = "train.batch_in_epoch";
/// Metadata key: the best validation AbsRel of the run so far (`F64`; absent before the first
/// validation that counted objects, and in checkpoints of older versions).
pub const BEST_ABS_REL: &str = "train.best_abs_rel";
/// Metadata key: the step of the validation that gave [`BEST_ABS_REL`] (`U64`).
pub const BEST_STEP: &str = "train.best_step";
/// The files in a run folder that a fresh run would replace.
pub const RUN_FILES: [&str; 3] = ["last.adw", "best.adw", "model.adw"];

/// The most memory a training run may be estimated to need for a batch's activations
/// ([`training_memory`]): above what the published network needs at 1280x384 with 8 images
/// per batch (BENCHMARKS.md, "Memory limits"), so that an input size or batch typed wrong is
/// refused before the first step instead of failing to allocate in it.
pub const MAX_TRAINING_MEMORY: u64 = 16 << 30;

/// The memory a training step of `network` on batches of `batch` images of `size` needs for
/// its activations ([`Network::training_memory`]; the weights come on top).
pub fn training_memory(
    network: &Network,
    size: InputSize,
    batch: usize,
) -> Result<u64, crate::tensor::ShapeError> {
    network.training_memory([
        batch,
        network.spec().input_channels,
        size.height() as usize,
        size.width() as usize,
    ])
}

/// Refuses to train `network` on batches of `batch` images of `size` when
/// [`training_memory`] is beyond [`MAX_TRAINING_MEMORY`], or when it cannot be had now with
/// the parameters' training state ([`crate::network::InferenceMemory::training_state_bytes`];
/// [`crate::network::probe_memory`]), before anything in proportion to them is allocated.
pub fn check_training_memory(
    network: &Network,
    size: InputSize,
    batch: usize,
) -> Result<(), TrainError> {
    let bytes = training_memory(network, size, batch)?;
    if bytes > MAX_TRAINING_MEMORY {
        return Err(TrainError::TooLarge {
            width: size.width(),
            height: size.height(),
            batch,
            bytes,
        });
    }
    let input = [
        1,
        network.spec().input_channels,
        size.height() as usize,
        size.width() as usize,
    ];
    let state = network
        .spec()
        .inference_memory(input)
        .map_or(0, |m| m.training_state_bytes());
    crate::network::probe_memory(bytes.saturating_add(state), || {
        format!(
            "training at {}x{} with {batch} images per batch (its activations, the \
             parameters' gradients, Adam's moments, a checkpoint's copies and inference's \
             weight copies)",
            size.width(),
            size.height()
        )
    })?;
    Ok(())
}

/// How to train.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    /// Epochs to train in all (a resumed run counts those already done).
    pub epochs: u64,
    /// The optimiser.
    pub adam: AdamConfig,
    /// Loss weights.
    pub weights: LossWeights,
    /// Steps between checkpoints (and at the end of every epoch).
    pub checkpoint_every: u64,
    /// Steps between validations (0: at the end of every epoch only).
    pub val_every: u64,
    /// Fault injection for tests of the recovery path: the loss of this step is made NaN.
    pub inject_nan_at: Option<u64>,
    /// Stop after the step during which this much wall time has passed since the start
    /// (then checkpoint, validate and save as at a normal end).
    pub time_budget: Option<std::time::Duration>,
    /// Start afresh even when the folder holds a run's models (they are replaced); without
    /// it, a fresh start in such a folder is refused.
    pub overwrite: bool,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            epochs: 10,
            adam: AdamConfig::default(),
            weights: LossWeights::default(),
            checkpoint_every: 200,
            val_every: 0,
            inject_nan_at: None,
            time_budget: None,
            overwrite: false,
        }
    }
}

/// One step, as reported to the caller and the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Steps taken so far, this one included.
    pub step: u64,
    /// The epoch.
    pub epoch: u64,
    /// The loss terms.
    pub terms: LossTerms,
    /// The learning rate used.
    pub learning_rate: f32,
    /// Images in the batch.
    pub images: usize,
    /// Wall time of the step (data wait included), seconds.
    pub seconds: f64,
}

/// What the loop tells its caller as it goes.
#[derive(Debug)]
pub enum Event<'a> {
    /// Training (re)starts at this step of this many in all.
    Start {
        /// First step.
        step: u64,
        /// Steps of the whole run.
        total: u64,
    },
    /// A step finished.
    Step(&'a StepReport),
    /// A validation finished.
    Validation {
        /// At step.
        step: u64,
        /// Validation loss per image.
        loss: f64,
        /// Metrics.
        report: &'a EvalReport,
    },
    /// A checkpoint was written.
    Checkpoint(&'a Path),
}

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// The loss became NaN or infinite; the last checkpoint is intact.
    #[error("step {step}: the loss is not finite ({terms:?}); training stopped, the last good checkpoint is {checkpoint}")]
    NonFinite {
        /// The step that failed.
        step: u64,
        /// Its loss terms.
        terms: LossTerms,
        /// The last good checkpoint.
        checkpoint: String,
    },
    /// Bad data (in strict mode).
    #[error(transparent)]
    Data(#[from] DataError),
    /// The loader could not start.
    #[error(transparent)]
    Loader(#[from] LoaderError),
    /// A model or checkpoint file.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A checkpoint that is not one, or of another model.
    #[error("{path}: {message}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The run folder or its log.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
    /// An evaluation (validation) failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// Shapes disagree (a model and data that do not fit).
    #[error(transparent)]
    Shape(#[from] crate::tensor::ShapeError),
    /// A training step's forward pass failed: the batch does not fit, or its buffers cannot
    /// be had.
    #[error(transparent)]
    Forward(#[from] crate::network::ForwardError),
    /// A training step's memory cannot be had.
    #[error(transparent)]
    Memory(#[from] crate::network::AllocationError),
    /// A batch's activations would need more memory than [`MAX_TRAINING_MEMORY`].
    #[error(
        "training at {width}x{height} with {batch} images per batch needs about {} MiB for \
         its activations, more than the limit of {} MiB: use a smaller input size or batch",
        bytes >> 20, MAX_TRAINING_MEMORY >> 20
    )]
    TooLarge {
        /// The input width.
        width: u32,
        /// The input height.
        height: u32,
        /// Images per batch.
        batch: usize,
        /// The estimated bytes.
        bytes: u64,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        error: source,
    }
}

/// The classes of a model's head, as KITTI classes.
pub fn head_classes(model: &Model) -> Vec<ObjectClass> {
    model
        .config
        .head
        .as_ref()
        .map(|h| {
            h.classes
                .iter()
                .filter_map(|c| ObjectClass::parse(c))
                .collect()
        })
        .unwrap_or_default()
}

/// The best validation of a run: its AbsRel under the association protocol and its step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BestValidation {
    /// AbsRel (lower is better).
    pub abs_rel: f64,
    /// The step it was measured at.
    pub step: u64,
}

impl BestValidation {
    /// The best validation a checkpoint records, if it records one.
    pub fn from_reader(reader: &AdwReader<'_>) -> Option<Self> {
        match (reader.meta(BEST_ABS_REL), reader.meta(BEST_STEP)) {
            (Some(MetaRef::F64(abs_rel)), Some(MetaRef::U64(step))) if abs_rel.is_finite() => {
                Some(Self { abs_rel, step })
            }
            _ => None,
        }
    }

    /// The better of two, either possibly absent.
    fn better(a: Option<Self>, b: Option<Self>) -> Option<Self> {
        match (a, b) {
            (Some(a), Some(b)) => Some(if b.abs_rel < a.abs_rel { b } else { a }),
            (a, b) => a.or(b),
        }
    }
}

/// What a checkpoint holds besides the model: where the run stands.
pub struct Checkpoint {
    /// The model.
    pub model: Model,
    /// The optimiser, its step included.
    pub adam: Adam,
    /// Epochs completed.
    pub epoch: u64,
    /// The next batch of the current epoch.
    pub batch_in_epoch: u64,
    /// The best validation up to the checkpoint (`None` in checkpoints of older versions).
    pub best: Option<BestValidation>,
}

fn write_checkpoint(
    model: &Model,
    adam: &Adam,
    (epoch, batch_in_epoch): (u64, u64),
    best: Option<BestValidation>,
    path: &Path,
) -> Result<(), TrainError> {
    let mut file = model.to_weight_file();
    for ((p, m), v) in model
        .network
        .trainable_tensors()
        .iter()
        .zip(&adam.first_moments)
        .zip(&adam.second_moments)
    {
        let shape = vec![m.len()];
        for (slot, values) in [("adam_m", m), ("adam_v", v)] {
            file.tensors.push(
                FileTensor::from_f32(optim_name(slot, &p.name), shape.clone(), values)
                    .expect("shape fits"),
            );
        }
    }
    let state = TrainState {
        step: adam.step,
        epoch,
        // Nothing to keep: every random draw of training (shuffle, augmentation) is drawn from
        // a stream of the seed and the epoch (`data::loader`), so a resumed run draws the same.
        rng_state: Vec::new(),
        learning_rate: adam.learning_rate() as f64,
    };
    state.store(&mut file);
    file.metadata
        .insert(BATCH_IN_EPOCH.into(), MetaValue::U64(batch_in_epoch));
    if let Some(best) = best {
        file.metadata
            .insert(BEST_ABS_REL.into(), MetaValue::F64(best.abs_rel));
        file.metadata
            .insert(BEST_STEP.into(), MetaValue::U64(best.step));
    }
    file.save(path).map_err(|e| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Loads a checkpoint: the model, the optimiser's state, the position and the best validation.
pub fn read_checkpoint(path: &Path, adam_config: AdamConfig) -> Result<Checkpoint, TrainError> {
    let bytes = Model::read_file(path)?;
    let fail = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let reader = AdwReader::parse(bytes.as_bytes()).map_err(|e| fail(e.to_string()))?;
    let model = Model::from_adw(&reader, &path.display().to_string())?;
    let state = TrainState::from_reader(&reader).map_err(|e| fail(e.to_string()))?;
    let batch = match reader.meta(BATCH_IN_EPOCH) {
        Some(MetaRef::U64(b)) => b,
        _ => {
            return Err(fail(format!(
                "no `{BATCH_IN_EPOCH}`: not a checkpoint of `anchordist train`"
            )))
        }
    };
    let mut adam = Adam::new(adam_config);
    adam.step = state.step;
    for p in model.network.trainable_tensors() {
        for (slot, moments) in [
            ("adam_m", &mut adam.first_moments),
            ("adam_v", &mut adam.second_moments),
        ] {
            let name = optim_name(slot, &p.name);
            let view = reader
                .tensor(&name)
                .ok_or_else(|| fail(format!("optimiser tensor `{name}` is missing")))?;
            let values = view.to_f32().map_err(|e| fail(format!("`{name}`: {e}")))?;
            if values.len() != p.values.len() {
                return Err(fail(format!(
                    "`{name}` has {} values for {} parameters",
                    values.len(),
                    p.values.len()
                )));
            }
            moments.push(values.into_owned());
        }
    }
    Ok(Checkpoint {
        model,
        adam,
        epoch: state.epoch,
        batch_in_epoch: batch,
        best: BestValidation::from_reader(&reader),
    })
}

/// The best validation that `best.adw` in `out` records, if it is readable and records one.
fn best_in_folder(out: &Path) -> Option<BestValidation> {
    let bytes = AlignedBytes::read(out.join("best.adw")).ok()?;
    BestValidation::from_reader(&AdwReader::parse(bytes.as_bytes()).ok()?)
}

/// Refuses a fresh start (not `resume`, not `overwrite`) in a folder that holds a run's
/// models, naming them, and a resume where the folder has no checkpoint; nothing is written.
pub fn check_fresh_start(out: &Path, resume: bool, overwrite: bool) -> Result<(), TrainError> {
    if resume {
        let last = out.join("last.adw");
        if last.is_file() {
            return Ok(());
        }
        return Err(TrainError::Checkpoint {
            path: last,
            message: "no checkpoint to resume from: --resume continues a run whose folder \
                      holds its last.adw"
                .into(),
        });
    }
    if overwrite {
        return Ok(());
    }
    let found: Vec<&str> = RUN_FILES
        .into_iter()
        .filter(|f| out.join(f).exists())
        .collect();
    if found.is_empty() {
        return Ok(());
    }
    let continue_it = if found.contains(&"last.adw") {
        "pass --resume to continue it, "
    } else {
        ""
    };
    Err(TrainError::Checkpoint {
        path: out.to_path_buf(),
        message: format!(
            "a run is already in this folder ({}): {continue_it}pass --force to replace it, \
             or choose another --out",
            found.join(", ")
        ),
    })
}

/// Validation loss per image and metrics over one pass of `val`.
pub fn validate(
    model: &mut Model,
    threads: &Threads,
    val: &Loader,
    weights: &LossWeights,
) -> Result<(f64, EvalReport), TrainError> {
    let options = EvalOptions {
        loss: Some(weights),
        ..EvalOptions::default()
    };
    let evaluation = evaluate(model, threads, val, options, &mut |_| {})?;
    Ok((evaluation.loss.unwrap_or_default(), evaluation.report))
}

fn log_line(
    log: &mut std::fs::File,
    path: &Path,
    value: serde_json::Value,
) -> Result<(), TrainError> {
    writeln!(log, "{value}").map_err(io(path))
}

/// Drops log lines of steps after `step` (written after the checkpoint a run resumes from),
/// and lines that are not a step's record (a log damaged by hand or by a disk: its text need
/// not even be UTF-8), so that the curves drawn from it read.
fn truncate_log(path: &Path, step: u64) -> Result<(), TrainError> {
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(path)(e)),
    };
    let kept: String = String::from_utf8_lossy(&bytes)
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["step"].as_u64())
                .is_some_and(|s| s <= step)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    crate::files::write_atomic(path, kept.as_bytes()).map_err(io(path))
}

/// The run folder's log and checkpoint, the best validation so far, and what a validation
/// runs with.
struct RunLog<'a> {
    out: &'a Path,
    log: std::fs::File,
    log_path: PathBuf,
    /// `last.adw`, the checkpoint a resumed run starts from.
    last: PathBuf,
    best: Option<BestValidation>,
    threads: &'a Threads,
    options: &'a TrainOptions,
}

impl RunLog<'_> {
    /// Redraws `curves.png` from the log so far.
    fn draw_curves(&mut self) -> Result<(), TrainError> {
        self.log.flush().map_err(io(&self.log_path))?;
        let text = std::fs::read_to_string(&self.log_path).map_err(io(&self.log_path))?;
        let path = self.out.join("curves.png");
        crate::files::write_png_atomic(&path, &super::curves::training_curves(&text))
            .map_err(io(&path))
    }

    /// Writes `last.adw` and reports it; `position` is where a run resuming from it continues.
    fn checkpoint(
        &self,
        model: &Model,
        adam: &Adam,
        position: (u64, u64),
        on_event: &mut impl FnMut(Event<'_>),
    ) -> Result<(), TrainError> {
        write_checkpoint(model, adam, position, self.best, &self.last)?;
        on_event(Event::Checkpoint(&self.last));
        Ok(())
    }

    /// Validates, logs, reports the validation, and keeps `best.adw` when AbsRel improves;
    /// `position` is where a run resuming from that checkpoint would continue.
    fn validate(
        &mut self,
        model: &mut Model,
        val: &Loader,
        adam: &Adam,
        position: (u64, u64),
        on_event: &mut impl FnMut(Event<'_>),
    ) -> Result<EvalReport, TrainError> {
        let (loss, report) = validate(model, self.threads, val, &self.options.weights)?;
        let a = &report.association;
        log_line(
            &mut self.log,
            &self.log_path,
            serde_json::json!({"kind": "val", "step": adam.step, "loss": loss, "delta1": a.delta1,
                "abs_rel": a.abs_rel, "rmse": a.rmse, "detection": report.detection}),
        )?;
        self.draw_curves()?;
        if a.count > 0 && self.best.is_none_or(|best| a.abs_rel < best.abs_rel) {
            self.best = Some(BestValidation {
                abs_rel: a.abs_rel,
                step: adam.step,
            });
            write_checkpoint(model, adam, position, self.best, &self.out.join("best.adw"))?;
        }
        on_event(Event::Validation {
            step: adam.step,
            loss,
            report: &report,
        });
        Ok(report)
    }
}

/// Trains `model` on `train`, validating on `val`, writing into `out`; with `resume`,
/// continues from `out/last.adw` exactly as the uninterrupted run would (same thread count).
/// A fresh start in a folder that holds a run is refused unless `options.overwrite`.
/// Returns the final model's validation report, if any.
pub fn train(
    model: &mut Model,
    threads: &Threads,
    train: &Loader,
    val: Option<&Loader>,
    out: &Path,
    options: &TrainOptions,
    resume: bool,
    mut on_event: impl FnMut(Event<'_>),
) -> Result<Option<EvalReport>, TrainError> {
    for &size in &train.config().sizes {
        check_training_memory(&model.network, size, train.config().batch_size)?;
    }
    std::fs::create_dir_all(out).map_err(io(out))?;
    let last = out.join("last.adw");
    let log_path = out.join("metrics.jsonl");
    check_fresh_start(out, resume, options.overwrite)?;
    let (mut adam, mut epoch, mut skip) = (Adam::new(options.adam), 0u64, 0u64);
    let mut best = None;
    if resume {
        let checkpoint = read_checkpoint(&last, options.adam)?;
        if checkpoint.model.config != model.config {
            return Err(TrainError::Checkpoint {
                path: last.clone(),
                message: "the checkpoint is of another model configuration than the one given"
                    .into(),
            });
        }
        // `best.adw` may record a better validation than the checkpoint when it was written
        // after it (a validation right after a checkpoint).
        best = BestValidation::better(checkpoint.best, best_in_folder(out));
        (*model, adam, epoch, skip) = (
            checkpoint.model,
            checkpoint.adam,
            checkpoint.epoch,
            checkpoint.batch_in_epoch,
        );
        truncate_log(&log_path, adam.step)?;
    } else {
        // A fresh start replaces what an earlier run left (refused above unless `overwrite`).
        for file in RUN_FILES {
            let path = out.join(file);
            if path.exists() {
                std::fs::remove_file(&path).map_err(io(&path))?;
            }
        }
    }
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(resume)
        .write(true)
        .truncate(!resume)
        .open(&log_path)
        .map_err(io(&log_path))?;
    let mut run_log = RunLog {
        out,
        log,
        log_path,
        last,
        best,
        threads,
        options,
    };
    let classes = head_classes(model);
    let head = model.config.head.clone().expect("a detector");
    let per_epoch = train.batches_per_epoch() as u64;
    on_event(Event::Start {
        step: adam.step,
        total: options.epochs * per_epoch,
    });
    let mut grad = Tensor::default();
    // The parts' times, which the log does not record.
    let mut step_times = StepTimes::default();
    let mut final_report = None;
    let started = Instant::now();
    let out_of_time = || options.time_budget.is_some_and(|b| started.elapsed() >= b);
    while epoch < options.epochs && !out_of_time() {
        let mut next_in_epoch = 0;
        for batch in train.epoch(epoch)? {
            if out_of_time() {
                break;
            }
            let batch = batch?;
            if (batch.index as u64) < skip {
                continue;
            }
            let start = Instant::now();
            let truth = ground_truth(&batch, &classes, &head);
            let lr = adam.learning_rate();
            let mut images = batch.images;
            if options.inject_nan_at == Some(adam.step + 1) {
                images.data_mut()[0] = f32::NAN;
            }
            let terms = match train_step_timed(
                &mut model.network,
                threads,
                &images,
                &truth,
                &head,
                &options.weights,
                &mut adam,
                &mut grad,
                &mut step_times,
            ) {
                Ok(terms) => terms,
                Err(StepError::NonFinite { terms }) => {
                    return Err(TrainError::NonFinite {
                        step: adam.step + 1,
                        terms,
                        checkpoint: if run_log.last.exists() {
                            run_log.last.display().to_string()
                        } else {
                            "none yet".into()
                        },
                    })
                }
                Err(StepError::Shape(e)) => return Err(e.into()),
                Err(StepError::Forward(e)) => return Err(e.into()),
            };
            let report = StepReport {
                step: adam.step,
                epoch,
                terms,
                learning_rate: lr,
                images: truth.len(),
                seconds: start.elapsed().as_secs_f64(),
            };
            log_line(
                &mut run_log.log,
                &run_log.log_path,
                serde_json::json!({"kind": "step", "step": report.step, "epoch": epoch, "loss": terms.total(),
                    "bbox": terms.bbox, "distance": terms.distance, "objectness": terms.objectness,
                    "no_objectness": terms.no_objectness, "class": terms.class, "uncertainty": terms.uncertainty,
                    "dimensions": terms.dimensions, "orientation": terms.orientation,
                    "mean_iou": terms.mean_iou,
                    "lr": lr, "images_per_s": report.images as f64 / report.seconds}),
            )?;
            on_event(Event::Step(&report));
            let next = batch.index as u64 + 1;
            next_in_epoch = next;
            if options.checkpoint_every > 0 && adam.step % options.checkpoint_every == 0 {
                run_log.checkpoint(model, &adam, (epoch, next), &mut on_event)?;
            }
            if let Some(val) =
                val.filter(|_| options.val_every > 0 && adam.step % options.val_every == 0)
            {
                final_report =
                    Some(run_log.validate(model, val, &adam, (epoch, next), &mut on_event)?);
            }
        }
        if out_of_time() && next_in_epoch < per_epoch {
            // Stopped inside the epoch: the checkpoint resumes from the next batch.
            let position = (epoch, next_in_epoch);
            run_log.checkpoint(model, &adam, position, &mut on_event)?;
            if let Some(val) = val {
                final_report =
                    Some(run_log.validate(model, val, &adam, position, &mut on_event)?);
            }
            break;
        }
        epoch += 1;
        skip = 0;
        run_log.checkpoint(model, &adam, (epoch, 0), &mut on_event)?;
        if let Some(val) = val.filter(|_| options.val_every == 0) {
            final_report = Some(run_log.validate(model, val, &adam, (epoch, 0), &mut on_event)?);
        }
    }
    run_log.draw_curves()?;
    model.save(&out.join("model.adw"))?;
    Ok(final_report)
}
