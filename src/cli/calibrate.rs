//! `anchordist calibrate`: makes a model's distance sigmas (and with `--scores` its detection
//! scores) honest on frames it was not trained on (`eval::calibration::calibrate`), and writes
//! the calibrated model.

use std::path::PathBuf;

use anchordist::eval::calibration::{calibrate, CalibrationReport};
use anchordist::model::Model;
use anchordist::Threads;
use anyhow::Context;

use super::data_args::ModelFrames;

/// Arguments of `anchordist calibrate`.
#[derive(clap::Args)]
#[command(
    mut_args(super::help_of(
        "weights",
        "The model (its head must predict distance sigmas: `distance_uncertainty=1`)"
    )),
    mut_args(super::help_of(
        "split",
        "Frames to calibrate on, which the model was not trained on (default: \
         ImageSets/val.txt under --data if present, else all)"
    ))
)]
pub struct Args {
    #[command(flatten)]
    inputs: ModelFrames,
    /// Detections scoring at least this are the ones calibrated, as `eval` counts them.
    #[arg(long, default_value_t = 0.5, value_parser = super::values::fraction_0_1)]
    score_threshold: f64,
    /// Also fit a scale and shift to the objectness logits (Platt scaling), so that a
    /// detection of score s is a true one about s of the time (the ranking, and so AP, stays;
    /// precision and recall at a fixed threshold move).
    #[arg(long)]
    scores: bool,
    /// The calibrated model to write (not --weights itself).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    bad_frames: super::values::BadFramesArg,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let split = args.inputs.split_file(Some("ImageSets/val.txt"));
    args.inputs.check_output(&args.out, split.as_deref(), &[])?;
    let mut model = Model::load(&args.inputs.weights)?;
    let max_bad_frames = args.bad_frames.max_bad_frames;
    let loader = args
        .inputs
        .eval_loader(&model, split.as_deref(), max_bad_frames)?;
    let bar = indicatif::ProgressBar::new(2 * loader.frames_per_epoch() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames (two passes), {per_sec}, eta {eta}",
        )
        .context("progress bar template")?,
    );
    let result = calibrate(
        &mut model,
        threads,
        &loader,
        args.score_threshold,
        args.scores,
        &mut |n| bar.inc(n as u64),
    )
    .with_context(|| args.inputs.weights.display().to_string())?;
    bar.finish_and_clear();
    super::report_bad_frames("calibration", &loader);
    model.save(&args.out)?;
    outln!(
        "{} frames of {}",
        loader.frames_per_epoch(),
        args.inputs.data.display()
    );
    if let Some(sigmas) = &result.sigmas {
        let line = |name: &str, c: &CalibrationReport| {
            format!(
                "{name}: {:.1}% within 1 sigma, {:.1}% within 2 sigma, ENCE {:.3}",
                100.0 * c.within_1_sigma,
                100.0 * c.within_2_sigma,
                c.ence
            )
        };
        outln!(
            "distance sigmas of {} detections scoring at least {}:",
            sigmas.before.objects,
            args.score_threshold
        );
        outln!("{}", line("before", &sigmas.before));
        outln!("{}", line("after", &sigmas.after));
        let scales: Vec<String> = sigmas
            .offsets
            .iter()
            .map(|o| format!("{:.2}", (0.5 * o).exp()))
            .collect();
        outln!("sigma scale per predictor: {}", scales.join(", "));
    }
    if let Some(scores) = &result.scores {
        outln!(
            "scores of {} detections: expected calibration error {:.3} before, {:.3} after \
             (objectness logits times {:.3} plus {:.3})",
            scores.before.detections,
            scores.before.ece,
            scores.after.ece,
            scores.recalibration[0],
            scores.recalibration[1]
        );
    }
    outln!("wrote {}", args.out.display());
    Ok(())
}
