//! The one evaluation routine: a model over one epoch of a loader, used by `eval`, by
//! training's validation and by `repro`.

use std::time::Instant;

use super::evaluate::{EvalReport, Evaluator};
use super::svr::SvrModel;
use crate::data::kitti::DataError;
use crate::data::loader::{Loader, LoaderError};
use crate::head::loss::{loss, LossWeights};
use crate::head::HeadConfig;
use crate::layers::Mode;
use crate::model::Model;
use crate::tensor::{ShapeError, Tensor};
use crate::train::step::ground_truth;
use crate::train::trainer::head_classes;
use crate::Threads;

/// What an evaluation counts beside the metrics.
#[derive(Clone, Debug)]
pub struct EvalOptions<'a> {
    /// Detections scoring at least this count for precision and recall (AP uses every score).
    pub score_threshold: f64,
    /// An SVR baseline evaluated on the true 2D boxes beside the geometric baselines.
    pub svr: Option<SvrModel>,
    /// With these weights, the mean training loss per image is computed too (validation).
    pub loss: Option<&'a LossWeights>,
    /// A trained 3D-projection network (a head with 3D boxes, the model's input size)
    /// evaluated on the same frames beside the model, as the `3d_proj` baseline.
    pub projection: Option<Model>,
}

impl Default for EvalOptions<'_> {
    fn default() -> Self {
        EvalOptions {
            score_threshold: Evaluator::default().operating_threshold,
            svr: None,
            loss: None,
            projection: None,
        }
    }
}

/// The outcome of [`evaluate`].
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// The metrics of every protocol and baseline.
    pub report: EvalReport,
    /// The network's frames per second (forward passes only, at the loader's batch size).
    pub fps: f64,
    /// The mean loss per image, when [`EvalOptions::loss`] was given.
    pub loss: Option<f64>,
}

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The model has no detection head.
    #[error("the model is not a detector")]
    NotADetector,
    /// Bad data (in strict mode).
    #[error(transparent)]
    Data(#[from] DataError),
    /// The loader could not start.
    #[error(transparent)]
    Loader(#[from] LoaderError),
    /// The model and the data do not fit.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// A forward pass failed: the batch does not fit, or its buffers cannot be had.
    #[error(transparent)]
    Forward(#[from] crate::network::ForwardError),
    /// The 3D-projection baseline's network cannot be evaluated beside the model.
    #[error("the 3D-projection baseline: {0}")]
    Projection(String),
}

/// Evaluates `model` on one epoch of `loader` (epoch 0: an unshuffled loader gives its frames
/// in split order). `progress` is told the number of frames of each batch once it is
/// evaluated.
pub fn evaluate(
    model: &mut Model,
    threads: &Threads,
    loader: &Loader,
    options: EvalOptions,
    progress: &mut dyn FnMut(usize),
) -> Result<Evaluation, EvalError> {
    let head = model.config.head.clone().ok_or(EvalError::NotADetector)?;
    let classes = head_classes(model);
    let mut evaluator = Evaluator::default();
    evaluator.operating_threshold = options.score_threshold;
    evaluator.svr = options.svr;
    let mut projection = options.projection;
    let projection_head = match &projection {
        None => None,
        Some(p) => Some(projection_head(p, model)?),
    };
    let (mut loss_sum, mut loss_images, mut grad) = (0.0, 0usize, Tensor::default());
    let mut network_seconds = 0.0;
    for batch in loader.epoch(0)? {
        let batch = batch?;
        let start = Instant::now();
        let y = model
            .network
            .forward(threads, &batch.images, Mode::Inference)?;
        network_seconds += start.elapsed().as_secs_f64();
        if let Some(weights) = options.loss {
            let truth = ground_truth(&batch, &classes, &head);
            loss_sum += loss(y, &truth, &head, weights, &mut grad)?.total() * truth.len() as f64;
            loss_images += truth.len();
        }
        let input = (batch.size.width() as usize, batch.size.height() as usize);
        let projected = match (projection.as_mut(), &projection_head) {
            (Some(p), Some(p_head)) => Some((
                p.network.forward(threads, &batch.images, Mode::Inference)?,
                p_head,
            )),
            _ => None,
        };
        for (b, t) in batch.targets.iter().enumerate() {
            evaluator.add_image(y, b, &head, t, input);
            if let Some((y, p_head)) = projected {
                evaluator.add_projection_image(y, b, p_head, t, input);
            }
        }
        progress(batch.targets.len());
    }
    let report = evaluator.report();
    Ok(Evaluation {
        fps: report.images as f64 / network_seconds.max(1e-9),
        loss: options.loss.map(|_| loss_sum / loss_images.max(1) as f64),
        report,
    })
}

/// The head of the 3D-projection network `projection`, checked to have 3D boxes and the input
/// size of `model`, whose frames it is given.
fn projection_head(projection: &Model, model: &Model) -> Result<HeadConfig, EvalError> {
    let head = projection
        .config
        .head
        .clone()
        .ok_or_else(|| EvalError::Projection("the network is not a detector".into()))?;
    if head.box_3d.is_none() {
        return Err(EvalError::Projection(
            "the network's head predicts no 3D boxes (box_3d=1)".into(),
        ));
    }
    let (theirs, ours) = (
        (projection.config.width, projection.config.height),
        (model.config.width, model.config.height),
    );
    if theirs != ours {
        return Err(EvalError::Projection(format!(
            "its input is {}x{}, the model's {}x{}: both must see the same frames",
            theirs.0, theirs.1, ours.0, ours.1
        )));
    }
    Ok(head)
}
