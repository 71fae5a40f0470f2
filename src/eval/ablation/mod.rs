//! The ablation of docs/method.md §6: every learned variant (2D anchors without a distance prior,
//! 2D anchors with their cluster's mean distance, anchor distance in each format) trained for
//! each k, and the "3D projection" network (Mousavian et al., 2017) at the middle k, on the
//! same data, seed and budget; all evaluated on the validation split beside the baselines (the
//! geometric ones and the SVR, fitted on the training split's true boxes), with the tables,
//! the published findings checked against them, and the figures.
//!
//! [`run`] does it all in one output folder and resumes there when interrupted: a variant
//! whose `model.adw` exists is not trained again, one with only a checkpoint continues from
//! it, and an existing `svr.json` is used as it is. The variants are planned in [`plan`], the
//! tables and findings made from the outcomes in [`tables`].

pub mod figures;
pub mod plan;
pub mod tables;
mod workflow;

use std::path::{Path, PathBuf};

pub use plan::{variants, BaseNetwork, Variant};
pub use workflow::run;

use super::evaluate::EvalReport;
use super::run::EvalError;
use super::svr::{SvrError, SvrModel};
use crate::anchors::{AnchorError, DistanceFormat};
use crate::config::ConfigError;
use crate::data::dataset::BadFrames;
use crate::data::kitti::DataError;
use crate::data::loader::Loader;
use crate::head::method::HeadError;
use crate::head::projection::NoObjectsOf;
use crate::model::ModelError;
use crate::train::setup::SetupError;
use crate::train::trainer::{Event, TrainError};

/// What the ablation trains, on what, and for how long.
#[derive(Debug, Clone, PartialEq)]
pub struct AblationOptions {
    /// Dataset root in KITTI layout, with `ImageSets/train.txt` and `ImageSets/val.txt`.
    pub data: PathBuf,
    /// Output folder: anchors, one run folder per variant, tables and figures.
    pub out: PathBuf,
    /// Predictors per cell to train each variant with (3D proj: the middle one only).
    pub ks: Vec<usize>,
    /// Distance formats of the anchor-distance variants.
    pub formats: Vec<DistanceFormat>,
    /// The network every variant takes, its head replaced by the variant's.
    pub network: BaseNetwork,
    /// Epochs of training per model: the budget every variant gets.
    pub epochs_per_model: u64,
    /// Also stop a model's training after this much wall time (a model it stops has seen
    /// fewer images than the others, which the table's steps then say).
    pub time_per_model: Option<std::time::Duration>,
    /// Seed of initialisation, shuffling, augmentation, k-means and the SVR's selection.
    pub seed: u64,
    /// Images per batch.
    pub batch: usize,
    /// Adam's peak learning rate (half-cosine decay over the budget).
    pub learning_rate: f32,
    /// MiB of resized training frames kept in memory, shared by every model's training.
    pub cache_mb: usize,
    /// The fraction of each split's frames that may be bad.
    pub max_bad_frames: f64,
}

/// A trained and evaluated variant.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The variant.
    pub variant: Variant,
    /// Its evaluation on the validation split.
    pub report: EvalReport,
    /// Frames per second of a batch-1 inference forward (median of 15 after 3 warm-up).
    pub fps: f64,
    /// Training steps it took.
    pub steps: u64,
}

/// The markdown documents the ablation writes, as [`run`] wrote them.
#[derive(Debug, Clone, PartialEq)]
pub struct Tables {
    /// `ablation.md`: [`tables::ablation_table`].
    pub ablation: String,
    /// `detection.md`: [`tables::detection_table`].
    pub detection: String,
    /// `anchors.md`: [`tables::anchors_table`].
    pub anchors: String,
    /// `bins.md`: [`tables::bins_tables`].
    pub bins: String,
    /// `findings.md`: [`tables::findings`].
    pub findings: String,
}

/// What [`run`] found.
#[derive(Debug, Clone)]
pub struct Ablation {
    /// Every variant's outcome, in the order of [`variants`].
    pub outcomes: Vec<Outcome>,
    /// The tables and findings written into the output folder.
    pub tables: Tables,
}

/// What [`run`] tells its caller as it goes.
pub enum AblationEvent<'a> {
    /// The training split's labels, image sizes and calibrations were read and these frames
    /// among them skipped as bad.
    BadLabels(&'a BadFrames),
    /// The anchors are clustered from this many objects of this many training frames.
    Objects {
        /// Objects.
        objects: usize,
        /// Frames.
        frames: usize,
    },
    /// The SVR baseline was fitted (not sent when `svr.json` was read).
    SvrFitted(&'a SvrModel),
    /// A variant starts: trained unless its `model.adw` exists, then evaluated.
    Variant {
        /// Its place, from 0.
        index: usize,
        /// Variants in all.
        count: usize,
        /// The variant.
        variant: &'a Variant,
        /// Its run folder.
        run: &'a Path,
    },
    /// The variant of the last [`AblationEvent::Variant`] is training.
    Training(Event<'a>),
    /// The variant of the last [`AblationEvent::Variant`] was evaluated.
    Evaluated(&'a Outcome),
    /// Every variant is done; the frames this loader (`what`: `training`, `validation`) left
    /// out as bad are [`Loader::bad_frames`].
    BadFrames {
        /// Which split the loader reads.
        what: &'static str,
        /// The loader.
        loader: &'a Loader,
    },
}

/// Why the ablation stopped; each names the file, folder or variant at fault.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AblationError {
    /// No predictor count was given, or one of 0.
    #[error("the ablation needs positive predictor counts k, e.g. 3,5,9 (got {0:?})")]
    Ks(Vec<usize>),
    /// A split the ablation needs does not exist.
    #[error("{} is missing: the ablation needs a train and a val split", .0.display())]
    MissingSplit(PathBuf),
    /// A file or folder could not be read, created or written.
    #[error("{action} {}: {error}", path.display())]
    Io {
        /// What was being done (`reading`, `creating`, `writing`).
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
    /// The base network's configuration file is not a valid configuration.
    #[error("{}: {error}", path.display())]
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong (boxed: a large error).
        error: Box<ConfigError>,
    },
    /// The base network's configuration file is not a detector the variants can share.
    #[error("{}: not a darknet19 detector of `anchordist config`", .0.display())]
    NotADetector(PathBuf),
    /// The dataset or a split could not be read.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A JSON file (anchors, results) could not be read or written.
    #[error("{}: {error}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        error: serde_json::Error,
    },
    /// The training split's objects could not be clustered.
    #[error("clustering the training split's objects into {k} anchors ({format}): {error}")]
    Anchors {
        /// Clusters.
        k: usize,
        /// Distance format.
        format: DistanceFormat,
        /// Why not.
        error: AnchorError,
    },
    /// The 3D-projection network's mean dimensions could not be taken.
    #[error("the mean dimensions of the training split's cars, for 3D proj: {0}")]
    MeanDimensions(#[from] NoObjectsOf),
    /// `svr.json` could not be read or written.
    #[error(transparent)]
    Svr(SvrError),
    /// The SVR baseline could not be fitted.
    #[error("fitting the SVR baseline on the training split: {0}")]
    SvrFit(SvrError),
    /// `svr.json` was fitted with another seed than the ablation's.
    #[error(
        "{} was fitted with seed {fitted}, not with the seed {seed} asked for: move it away \
         to fit it again", path.display()
    )]
    SvrSeed {
        /// The file.
        path: PathBuf,
        /// Its seed.
        fitted: u64,
        /// The ablation's.
        seed: u64,
    },
    /// A variant's head could not be made from its anchors.
    #[error("{folder}: {error}")]
    Head {
        /// The variant's run folder name.
        folder: String,
        /// Why not.
        error: HeadError,
    },
    /// A variant's configuration is not a valid one.
    #[error("{folder}: {error}")]
    VariantConfig {
        /// The variant's run folder name.
        folder: String,
        /// What is wrong (boxed: a large error).
        error: Box<ConfigError>,
    },
    /// The loaders could not be built.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// A variant's training stopped.
    #[error("training {}: {error}", run.display())]
    Train {
        /// Its run folder.
        run: PathBuf,
        /// Why (boxed: the largest of these errors).
        error: Box<TrainError>,
    },
    /// A model could not be built or read.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A run folder's model is of another configuration than its variant's.
    #[error(
        "{} is not the model of this variant (another base network, anchors or data?): move it \
         away to retrain", .0.display()
    )]
    WrongModel(PathBuf),
    /// A variant's evaluation failed.
    #[error("evaluating {}: {error}", model.display())]
    Eval {
        /// The model file.
        model: PathBuf,
        /// Why.
        error: EvalError,
    },
    /// A variant's inference could not be timed.
    #[error("timing {}: {error}", model.display())]
    Timing {
        /// The model file.
        model: PathBuf,
        /// Why.
        error: crate::network::ForwardError,
    },
}
