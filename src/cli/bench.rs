//! `anchordist bench`: the engine's speed on deterministic data (`anchordist::bench`), printed
//! as text and Markdown tables or as one JSON line.

use anchordist::bench::{infer, kernels, train, BenchError, NetworkOptions, Report};
use anchordist::Threads;

use super::values;

/// Arguments of `anchordist bench`: one of its subcommands.
pub type Args = super::Subcommands<What>;

#[derive(clap::Subcommand)]
pub enum What {
    /// GEMM at darknet19's im2col shapes and every distinct conv layer of darknet19 + head,
    /// forward and backward, against the fp32 FMA peak measured in the same run.
    Kernels(KernelArgs),
    /// A full forward of darknet19 + head at inference (batch norm folded, decode included),
    /// after warm-up: median and min ms, FPS, GFLOP/s.
    Infer(InferArgs),
    /// Training steps of darknet19 + head (forward in training mode, the detection loss,
    /// backward, Adam) on a fixed random batch with a few objects per image, after 2 warm-up
    /// steps: seconds per step and ms per image.
    Train(TrainArgs),
}

/// The size of the network benchmarked: darknet19's at this input size and width multiplier.
#[derive(clap::Args)]
struct SizeArgs {
    /// Input width of the network (a multiple of 32).
    #[arg(long, default_value_t = 416, value_parser = values::input_side)]
    width: usize,
    /// Input height of the network (a multiple of 32).
    #[arg(long, default_value_t = 128, value_parser = values::input_side)]
    height: usize,
    /// Width multiplier of the network.
    #[arg(long, default_value_t = 1.0, value_parser = values::width_multiplier)]
    mult: f32,
}

#[derive(clap::Args)]
struct NetworkArgs {
    #[command(flatten)]
    size: SizeArgs,
    /// Predictors per cell.
    #[arg(long, default_value_t = 5)]
    k: usize,
}

#[derive(clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    net: NetworkArgs,
    /// Images per batch.
    #[arg(long, default_value_t = 8, value_parser = values::batch)]
    batch: usize,
    /// Timed steps after 2 warm-up steps.
    #[arg(long, default_value_t = 5, value_parser = values::repetitions)]
    steps: usize,
    /// Print one JSON line instead of text (`anchordist.bench/1`, docs/schemas.md: the keys
    /// of ../shared/bench/torch_train.py, plus `median_ms` per step for compare.py).
    #[arg(long)]
    json: bool,
    /// Also print each layer's median forward and backward time and share of the step.
    #[arg(long)]
    layers: bool,
}

#[derive(clap::Args)]
pub struct InferArgs {
    #[command(flatten)]
    net: NetworkArgs,
    /// Timed runs after 3 warm-up runs.
    #[arg(long, default_value_t = 20, value_parser = values::repetitions)]
    runs: usize,
    /// Print one JSON line instead of text (`anchordist.bench/1`, docs/schemas.md: the keys
    /// of ../shared/bench/ort_infer.py).
    #[arg(long)]
    json: bool,
    /// Also print each layer's median time, GFLOP/s and share of the total.
    #[arg(long)]
    layers: bool,
    /// Time im2col everywhere instead of Winograd where it pays.
    #[arg(long)]
    im2col: bool,
    /// Store the Winograd weights that the deep layers stream from memory in half precision
    /// (f16, widened to f32 as they are read; sums in f32) in the layers over at least this
    /// many input channels (512 when no number is given: darknet19's six deepest 3x3 layers at
    /// 416x128). The output's difference from im2col's is printed as for the other paths.
    #[arg(long, value_name = "MIN_CHANNELS", num_args = 0..=1, default_missing_value = "512")]
    half_weights: Option<usize>,
}

#[derive(clap::Args)]
pub struct KernelArgs {
    #[command(flatten)]
    size: SizeArgs,
    /// Seconds spent timing each row (at least 3 repetitions).
    #[arg(long, default_value_t = 0.3, value_parser = values::bench_seconds)]
    seconds: f64,
}

impl NetworkArgs {
    fn options(&self) -> NetworkOptions {
        NetworkOptions {
            width: self.size.width,
            height: self.size.height,
            mult: self.size.mult,
            k: self.k,
        }
    }
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    // On standard error, so that `--json` output stays one line a program reads.
    eprintln!("{}", ::anchordist_kernels::peak::machine_line());
    let result = match args.command {
        What::Kernels(a) => kernels_tables(&a, threads),
        What::Infer(a) => infer(&a, threads),
        What::Train(a) => train(&a, threads),
    };
    result.map_err(|e| match e {
        // The library names the input; the command line names its flags.
        BenchError::InferenceMemory {
            width,
            height,
            excess,
        } => anyhow::anyhow!("--width {width} --height {height}: {excess}"),
        BenchError::NotPositive { what } => anyhow::anyhow!("--{what} must be positive"),
        e => e.into(),
    })
}

fn infer(args: &InferArgs, threads: &Threads) -> Result<(), BenchError> {
    let options = infer::InferOptions {
        network: args.net.options(),
        runs: args.runs,
        fast_paths: !args.im2col,
        half_weights_from_channels: args.half_weights,
    };
    print(&infer::run(&options, threads)?, args.json, args.layers);
    Ok(())
}

fn train(args: &TrainArgs, threads: &Threads) -> Result<(), BenchError> {
    let options = train::TrainOptions {
        network: args.net.options(),
        batch: args.batch,
        steps: args.steps,
    };
    print(&train::run(&options, threads)?, args.json, args.layers);
    Ok(())
}

/// A report as its text line or its JSON document, then its table of layers if asked for.
fn print(report: &impl Report, json: bool, layers: bool) {
    if json {
        outln!("{}", report.to_json());
    } else {
        outln!("{report}");
    }
    if layers {
        out!("{}", report.layer_table());
    }
}

fn kernels_tables(args: &KernelArgs, threads: &Threads) -> Result<(), BenchError> {
    let options = kernels::KernelOptions {
        width: args.size.width,
        height: args.size.height,
        mult: args.size.mult,
        seconds: args.seconds,
    };
    let bench = kernels::KernelBench::new(&options, threads)?;
    outln!("{bench}");
    let conv = bench.conv_table()?;
    out!("{conv}");
    outln!();
    outln!("{}", kernels::WIDE_INTRO);
    let wide = bench.wide_table(conv.peak_after)?;
    out!("{wide}");
    if let Some(narrow) = bench.narrow_table() {
        out!("{narrow}");
    }
    Ok(())
}
