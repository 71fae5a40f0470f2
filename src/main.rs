//! The `anchordist` command line: one subcommand per file under `src/cli/`.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "anchordist",
    version,
    about = "Monocular multi-object distance estimation with anchor distances"
)]
struct Cli {
    /// Worker threads for the whole run, 1 to 256 (default: all cores, at most 256). 1 is truly
    /// single-threaded.
    #[arg(long, global = true, value_parser = cli::values::threads)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Anchor distances and prior boxes by k-means over a dataset's objects.
    Anchors(cli::anchors::Args),
    /// Fits a learned baseline of the published comparison (the SVR on the 2D box).
    Baseline(cli::baseline::Args),
    /// Writes a detector's .cfg from anchors (a method variant, width, input size).
    Config(cli::config::Args),
    /// Models from Darknet (.cfg + .weights) or safetensors files.
    Import(cli::import::ImportArgs),
    /// Models to safetensors.
    Export(cli::export::ExportArgs),
    /// Trains a detector: Adam, checkpoints, validation, resume.
    Train(cli::train::Args),
    /// A model's batch-norm statistics measured on unlabelled frames of a new domain.
    Adapt(cli::adapt::Args),
    /// Runs a detector on images: detections, annotated and bird's-eye PNGs, KITTI results.
    Detect(cli::detect::Args),
    /// The whole method on embedded defaults: synthesise, cluster, train, evaluate, draw.
    Demo(cli::demo::Args),
    /// Depth metrics (both protocols) and detection precision, recall and AP of a model.
    Eval(cli::eval::Args),
    /// Makes a model's distance sigmas honest on held-out frames; writes the calibrated model.
    Calibrate(cli::calibrate::Args),
    /// Internals for checking other implementations: `debug dump` writes one training step.
    Debug(cli::debug::Args),
    /// Microbenchmarks of the engine's kernels and of whole networks.
    Bench(cli::bench::Args),
    /// Statistics and contact sheets of a dataset in KITTI layout.
    Dataset(cli::dataset::Args),
    /// Writes a synthetic KITTI-layout dataset of road scenes with exact labels.
    Synth(cli::synth::Args),
    /// Draws a training run's loss and validation curves as a PNG.
    Curves(cli::curves::Args),
    /// The ablation of docs/method.md §6: trains and evaluates every variant for each k; resumes.
    Repro(cli::repro::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = anchordist::Threads::new(cli.threads)
        .map_err(anyhow::Error::from)
        .and_then(|threads| run(cli.command, &threads));
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(command: Command, threads: &anchordist::Threads) -> anyhow::Result<()> {
    match command {
        Command::Anchors(args) => cli::anchors::run(args),
        Command::Baseline(args) => cli::baseline::run(args, threads),
        Command::Config(args) => cli::config::run(args),
        Command::Import(args) => cli::import::import(args),
        Command::Export(args) => cli::export::export(args),
        Command::Train(args) => cli::train::run(args, threads),
        Command::Adapt(args) => cli::adapt::run(args, threads),
        Command::Detect(args) => cli::detect::run(args, threads),
        Command::Demo(args) => cli::demo::run(args, threads),
        Command::Eval(args) => cli::eval::run(args, threads),
        Command::Calibrate(args) => cli::calibrate::run(args, threads),
        Command::Debug(args) => cli::debug::run(args, threads),
        Command::Bench(args) => cli::bench::run(args, threads),
        Command::Dataset(args) => cli::dataset::run(args),
        Command::Synth(args) => cli::synth::run(args, threads),
        Command::Curves(args) => cli::curves::run(args),
        Command::Repro(args) => cli::repro::run(args, threads),
    }
}
