//! `anchordist eval`: a detector's depth and detection metrics on a dataset (docs/method.md §7).

use std::path::{Path, PathBuf};

use anchordist::eval::report::{bins_table, calibration_table, metrics_table, write_report};
use anchordist::eval::run::{evaluate, EvalOptions};
use anchordist::eval::svr::SvrModel;
use anchordist::model::Model;
use anchordist::train::trainer::head_classes;
use anchordist::Threads;
use anyhow::Context;

use super::data_args::ModelFrames;

/// Arguments of `anchordist eval`.
#[derive(clap::Args)]
#[command(mut_args(super::help_of(
    "split",
    "Frames to evaluate (default: ImageSets/val.txt under --data if present, else all)"
)))]
pub struct Args {
    #[command(flatten)]
    inputs: ModelFrames,
    /// Which protocol's rows the table shows: association, detection or both.
    #[arg(long, default_value = "both", value_parser = ["association", "detection", "both"])]
    protocol: String,
    /// Print one JSON object instead of the tables (`anchordist.metrics/2`, docs/schemas.md).
    #[arg(long)]
    json: bool,
    /// Folder for metrics.md, metrics.csv, bins.csv, metrics.json and the error figures
    /// (default: `runs/eval/<weights file name without extension>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Detections scoring at least this count for precision and recall (AP uses every score).
    #[arg(long, default_value_t = 0.5, value_parser = super::values::fraction_0_1)]
    score_threshold: f64,
    /// An SVR baseline fitted by `anchordist baseline svr`, evaluated on the true 2D boxes
    /// beside the geometric baselines.
    #[arg(long, value_name = "svr.json")]
    svr: Option<PathBuf>,
    /// A trained "3D projection" network (`config --method 3d-proj`, the model's input size),
    /// evaluated beside the model on the same frames as the `3d_proj` baseline.
    #[arg(long, value_name = "model.adw")]
    projection: Option<PathBuf>,
    #[command(flatten)]
    bad_frames: super::values::BadFramesArg,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    let out = args.out.clone().unwrap_or_else(|| {
        Path::new("runs/eval").join(args.inputs.weights.file_stem().unwrap_or_default())
    });
    let split = match &args.inputs.split {
        Some(s) if s.is_relative() && !s.exists() => Some(args.inputs.data.join(s)),
        Some(s) => Some(s.clone()),
        None => Some(args.inputs.data.join("ImageSets/val.txt")).filter(|p| p.exists()),
    };
    let mut inputs = Vec::new();
    inputs.extend(args.svr.as_deref().map(|p| ("--svr", p)));
    inputs.extend(args.projection.as_deref().map(|p| ("--projection", p)));
    args.inputs.check_output(&out, split.as_deref(), &inputs)?;
    let mut model = Model::load(&args.inputs.weights)?;
    if model.config.head.is_none() {
        anyhow::bail!("{} is not a detector", args.inputs.weights.display());
    }
    let svr = match &args.svr {
        Some(path) => {
            let svr = SvrModel::read(path)?;
            if !head_classes(&model).into_iter().any(|c| svr.estimates(c)) {
                anyhow::bail!(
                    "{}: the SVR estimates {} and the model detects none of them",
                    path.display(),
                    svr.classes.join(", ")
                );
            }
            Some(svr)
        }
        None => None,
    };
    let max_bad_frames = args.bad_frames.max_bad_frames;
    let loader = args
        .inputs
        .eval_loader(&model, split.as_deref(), max_bad_frames)?;
    // On stderr (indicatif's default, hidden when it is not a terminal): `--json` keeps stdout.
    let bar = indicatif::ProgressBar::new(loader.frames_per_epoch() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames, {per_sec}, eta {eta}",
        )
        .context("progress bar template")?,
    );
    let options = EvalOptions {
        score_threshold: args.score_threshold,
        svr,
        loss: None,
        projection: match &args.projection {
            Some(path) => Some(Model::load(path)?),
            None => None,
        },
    };
    let evaluation = evaluate(&mut model, threads, &loader, options, &mut |n| {
        bar.inc(n as u64)
    })
    .with_context(|| format!("evaluating {}", args.inputs.weights.display()))?;
    let (report, fps) = (evaluation.report, evaluation.fps);
    bar.finish_and_clear();
    super::report_bad_frames("evaluation", &loader);
    write_report(&out, &report, Some(fps))?;
    if args.json {
        outln!("{}", report.to_json(Some(fps)));
        return Ok(());
    }
    let table = metrics_table(&report, Some(fps));
    let lines: Vec<&str> = table
        .lines()
        .enumerate()
        .filter(|(i, l)| {
            *i < 2
                || match args.protocol.as_str() {
                    "association" => !l.starts_with("| detection"),
                    "detection" => l.starts_with("| detection"),
                    _ => true,
                }
        })
        .map(|(_, l)| l)
        .collect();
    outln!(
        "{} on {} frames of {} ({:.1} frames/s, network at batch 8, {} threads)",
        args.inputs.weights.display(),
        report.images,
        args.inputs.data.display(),
        fps,
        threads.count()
    );
    outln!();
    outln!("{}", lines.join("\n"));
    outln!();
    out!("{}", bins_table(&report));
    if let Some(c) = &report.calibration {
        outln!();
        out!("{}", calibration_table(c));
    }
    if let Some(c) = &report.score_calibration {
        outln!(
            "\nScore calibration: expected calibration error {:.3} over {} detections \
             (score_calibration.png)",
            c.ece,
            c.detections
        );
    }
    outln!("\nwrote {}", out.display());
    Ok(())
}
