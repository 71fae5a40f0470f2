//! `anchordist demo`: the whole method on embedded defaults ([`anchordist::demo`]), with its
//! stages, progress and results printed.

use std::path::PathBuf;

use anchordist::demo::{DemoEvent, DemoOptions, FRAME_SIZE, STAGES};
use anchordist::eval::report::metrics_table;
use anchordist::Threads;

use super::train::TrainBar;
use super::values;

/// Arguments of `anchordist demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Where everything goes.
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Synthetic frames (a quarter of them for validation).
    #[arg(long, default_value_t = 600, value_parser = values::synth_frames)]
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
    let options = DemoOptions {
        frames: args.frames,
        minutes: args.minutes,
        width_multiplier: args.mult,
        seed: args.seed,
        ..DemoOptions::new(args.out)
    };
    let frames = indicatif::ProgressBar::new(options.frames as u64);
    let mut train_bar = TrainBar::new()?;
    let result =
        anchordist::demo::run(
            &options,
            threads,
            &|| frames.inc(1),
            &mut |event| match event {
                DemoEvent::Stage { index, text } => outln!("{index}/{STAGES} {text}"),
                DemoEvent::Synthesised(summary) => {
                    frames.finish_and_clear();
                    outln!(
                        "   {} train and {} val frames, {} cars",
                        summary.train,
                        summary.val,
                        summary.cars
                    );
                }
                DemoEvent::Anchors(anchors) => {
                    out!(
                        "{}",
                        anchors.table(FRAME_SIZE.0.into(), FRAME_SIZE.1.into())
                    )
                }
                DemoEvent::Training(event) => train_bar.show(event),
                DemoEvent::BadFrames { what, bad, frames } => {
                    train_bar.finish();
                    super::warn_bad_frames(what, bad, frames);
                }
                DemoEvent::Evaluated { report, out, .. } => {
                    outln!("   {} validation frames", report.images);
                    out!("{}", metrics_table(report, None));
                    outln!("   report and frames in {}", out.display());
                }
                DemoEvent::Committed { model, out } => outln!(
                "and {} (the synthetic benchmark's model, models/README.md) on the same frames, \
                 into {}",
                model.display(),
                out.display()
            ),
                DemoEvent::CommittedMissing(model) => {
                    outln!(
                        "({} is not here: skipping the committed model)",
                        model.display()
                    )
                }
                _ => {}
            },
        );
    train_bar.finish();
    result?;
    outln!("done: {}", options.out.display());
    Ok(())
}
