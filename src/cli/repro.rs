//! `anchordist repro`: the ablation of docs/method.md §6 ([`anchordist::eval::ablation`]) with a
//! progress bar per trained model and a line per variant.

use std::path::PathBuf;

use anchordist::anchors::DistanceFormat;
use anchordist::eval::ablation::{self, AblationEvent, AblationOptions, BaseNetwork};
use anchordist::train::trainer::Event;
use anchordist::Threads;
use anyhow::Context;

use super::values;

/// Arguments of `anchordist repro`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset root in KITTI layout, with ImageSets/train.txt and ImageSets/val.txt.
    #[arg(long, required_unless_present = "redraw")]
    data: Option<PathBuf>,
    /// Output folder: anchors, one run folder per variant, tables and figures.
    #[arg(long)]
    out: PathBuf,
    /// Predictors per cell to train each variant with (3D proj: the middle one only).
    #[arg(long, value_delimiter = ',', default_value = "3,5,9")]
    ks: Vec<usize>,
    /// Distance formats of the anchor-distance variants.
    #[arg(long, value_delimiter = ',', default_value = "normal,log,squared")]
    formats: Vec<String>,
    /// Epochs of training per model: the budget every variant gets.
    #[arg(long, default_value_t = 1, value_parser = values::epochs)]
    epochs_per_model: u64,
    /// Also stop a model's training after this many minutes (a wall-clock cap: a model it
    /// stops has seen fewer images than the others, which the table then says).
    #[arg(long, value_parser = values::minutes)]
    minutes_per_model: Option<f64>,
    /// A detector cfg whose network shape (width multiplier, passthrough, input size) every
    /// variant takes; its head is replaced. Default: width 1/4 with passthrough at 416x128.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of initialisation, shuffling, augmentation and k-means.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Images per batch.
    #[arg(long, default_value_t = 8, value_parser = values::batch)]
    batch: usize,
    /// Adam's peak learning rate (half-cosine decay over the budget).
    #[arg(long, default_value_t = 1e-3, value_parser = values::learning_rate)]
    lr: f32,
    /// MiB of resized training frames kept in memory, shared by every model's training.
    #[arg(long, default_value_t = 2048)]
    cache_mb: usize,
    #[command(flatten)]
    bad_frames: values::BadFramesArg,
    /// Only draw the error and speed figures of --out again from its results.json (after the
    /// figure code changed): nothing is trained, evaluated or read from a dataset.
    #[arg(long, conflicts_with = "data")]
    redraw: bool,
}

/// The library's options from the arguments, the paths checked not to overwrite an input.
fn options(args: Args) -> anyhow::Result<AblationOptions> {
    let data = args.data.context("--data is required")?;
    let config: Vec<_> = args
        .config
        .iter()
        .map(|p| ("--config", p.as_path()))
        .collect();
    anchordist::paths::check_output(("--out", &args.out), &config, &[("--data", &data)])?;
    let formats = args
        .formats
        .iter()
        .map(|f| {
            DistanceFormat::parse(f).with_context(|| {
                format!("--formats: {f:?} is not a distance format (normal, log, squared)")
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let network = match &args.config {
        Some(path) => BaseNetwork::from_cfg(path)?,
        None => BaseNetwork::default(),
    };
    Ok(AblationOptions {
        data,
        out: args.out,
        ks: args.ks,
        formats,
        network,
        epochs_per_model: args.epochs_per_model,
        time_per_model: args.minutes_per_model.map(values::minutes_duration),
        seed: args.seed,
        batch: args.batch,
        learning_rate: args.lr,
        cache_mb: args.cache_mb,
        max_bad_frames: args.bad_frames.max_bad_frames,
    })
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    if args.redraw {
        for path in ablation::figures::redraw(&args.out)? {
            outln!("wrote {}", path.display());
        }
        return Ok(());
    }
    let options = options(args)?;
    let mut bar: Option<indicatif::ProgressBar> = None;
    let style =
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} eta {eta}")
            .context("progress bar template")?;
    let result = ablation::run(&options, threads, &mut |event| match event {
        AblationEvent::BadLabels(bad) => {
            for line in bad.warnings(10) {
                eprintln!("{line}");
            }
        }
        AblationEvent::Objects { objects, frames } => {
            outln!("anchors from {objects} objects of {frames} training frames");
        }
        AblationEvent::SvrFitted(model) => outln!(
            "SVR baseline: {} support vectors from {} training boxes (C {}, gamma {}, epsilon {})",
            model.support_vectors.len(),
            model.selection.fit_samples,
            model.params.c,
            model.params.gamma,
            model.params.epsilon
        ),
        AblationEvent::Variant {
            index,
            count,
            variant,
            run,
        } => outln!(
            "[{}/{count}] {} k={} in {}",
            index + 1,
            variant.method(),
            variant.k,
            run.display()
        ),
        AblationEvent::Training(Event::Start { step, total }) => {
            let b = bar.get_or_insert_with(|| {
                indicatif::ProgressBar::new(total).with_style(style.clone())
            });
            b.set_length(total);
            b.set_position(step);
        }
        AblationEvent::Training(Event::Step(s)) => {
            if let Some(b) = &bar {
                b.set_message(format!("loss {:.3}", s.terms.total()));
                b.set_position(s.step);
            }
        }
        AblationEvent::Training(_) => {}
        AblationEvent::Evaluated(o) => {
            if let Some(b) = bar.take() {
                b.finish();
            }
            let a = &o.report.association;
            outln!(
                "    delta1 {:.3} AbsRel {:.3} RMSE {:.2} m over {} objects ({} steps, {:.0} frames/s)",
                a.delta1, a.abs_rel, a.rmse, a.count, o.steps, o.fps
            );
        }
        AblationEvent::BadFrames { what, loader } => super::report_bad_frames(what, loader),
    });
    if let Some(b) = bar.take() {
        b.abandon();
    }
    let t = result?.tables;
    outln!(
        "\n{}\n{}\n{}\n{}",
        t.ablation,
        t.detection,
        t.anchors,
        t.findings
    );
    outln!("wrote {}", options.out.display());
    Ok(())
}
