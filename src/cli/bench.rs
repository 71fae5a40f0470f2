//! `anchordist bench`: kernel microbenchmarks against the machine's FMA peak, measured in the
//! same run.

use anchordist::anchors::DistanceFormat;
use anchordist::data::geometry::DistanceTo;
use anchordist::head::ciou::CentreBox;
use anchordist::head::decode::decode_image;
use anchordist::head::loss::{GroundTruth, ImageTruth, LossWeights};
use anchordist::head::{Assignment, DistancePrior, HeadConfig};
use anchordist::layers::Mode;
use anchordist::network::{DetectorShape, Network, NetworkSpec};
use anchordist::tensor::{Shape, Tensor};
use anchordist::train::optim::{Adam, AdamConfig};
use anchordist::train::step::{train_step_timed, StepTimes};
use anchordist::Threads;
use kernels::aligned::AlignedVec;
use kernels::gemm::{self, MatView};
use kernels::im2col::ConvGeometry;
use kernels::narrow::{self, NarrowMatrix};
use kernels::packed::{self, PackedMatrix};
use kernels::winograd;
use kernels::{conv, direct, Par};
use rayon::prelude::*;
use std::time::{Duration, Instant};

use super::values;

/// Arguments of `anchordist bench`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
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

#[derive(clap::Args)]
struct NetworkArgs {
    /// Input width (a multiple of 32).
    #[arg(long, default_value_t = 416, value_parser = values::input_side)]
    width: usize,
    /// Input height (a multiple of 32).
    #[arg(long, default_value_t = 128, value_parser = values::input_side)]
    height: usize,
    /// Width multiplier.
    #[arg(long, default_value_t = 1.0, value_parser = values::width_multiplier)]
    mult: f32,
    /// Predictors per cell.
    #[arg(long, default_value_t = 5)]
    k: usize,
}

#[derive(clap::Args)]
struct TrainArgs {
    #[command(flatten)]
    net: NetworkArgs,
    /// Images per batch.
    #[arg(long, default_value_t = 8, value_parser = values::batch)]
    batch: usize,
    /// Timed steps after 2 warm-up steps.
    #[arg(long, default_value_t = 5)]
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
struct InferArgs {
    #[command(flatten)]
    net: NetworkArgs,
    /// Timed runs after 3 warm-up runs.
    #[arg(long, default_value_t = 20)]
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
struct KernelArgs {
    /// Input width of the network whose layers are timed.
    #[arg(long, default_value_t = 416, value_parser = values::input_side)]
    width: usize,
    /// Input height.
    #[arg(long, default_value_t = 128, value_parser = values::input_side)]
    height: usize,
    /// Width multiplier of the network.
    #[arg(long, default_value_t = 1.0, value_parser = values::width_multiplier)]
    mult: f32,
    /// Seconds spent timing each row (at least 3 repetitions).
    #[arg(long, default_value_t = 0.3, value_parser = values::finite_positive_f64)]
    seconds: f64,
}

pub fn run(args: Args, threads: &Threads) -> anyhow::Result<()> {
    // On standard error, so that `--json` output stays one line a program reads.
    eprintln!("{}", kernels::peak::machine_line());
    match args.what {
        What::Kernels(k) => kernels_table(&k, threads),
        What::Infer(a) => infer(&a, threads),
        What::Train(a) => train(&a, threads),
    }
}

/// The head `bench` decodes and trains with: k anchors 10 m apart; the priors only set scales.
fn bench_head(k: usize) -> HeadConfig {
    HeadConfig {
        format: DistanceFormat::Squared,
        anchor_distances: (1..=k).map(|i| 10.0 * i as f64).collect(),
        prior_boxes: (1..=k).map(|i| [0.3 / i as f64, 0.4 / i as f64]).collect(),
        classes: vec!["Car".into()],
        assignment: Assignment::AnchorDistance,
        distance_prior: DistancePrior::Anchor,
        distance_to: DistanceTo::BottomCentre,
        reference_focal: None,
        distance_uncertainty: false,
        box_3d: None,
    }
}

fn train(args: &TrainArgs, threads: &Threads) -> anyhow::Result<()> {
    if args.batch == 0 || args.steps == 0 {
        anyhow::bail!("--batch and --steps must be positive");
    }
    let shape = DetectorShape {
        width_multiplier: args.net.mult,
        predictors: args.net.k,
        classes: 0,
        passthrough: false,
        distance_uncertainty: false,
        box_3d: false,
    };
    let mut net = Network::new(NetworkSpec::detector(&shape), 0)?;
    let head = bench_head(args.net.k);
    let (w, h, b) = (args.net.width, args.net.height, args.batch);
    anchordist::train::trainer::check_training_memory(
        &net,
        anchordist::data::augment::InputSize::new(w as u32, h as u32)?,
        b,
    )?;
    let mut rng = anchordist::rng::Rng::new(0);
    let x = Tensor::from_vec(
        [b, 3, h, w],
        (0..b * 3 * h * w).map(|_| rng.uniform() as f32).collect(),
    )?;
    // Four cars per image at 8-60 m, boxes shrinking with distance, as in a street scene.
    let truth: Vec<ImageTruth> = (0..b)
        .map(|_| ImageTruth {
            objects: (0..4)
                .map(|_| {
                    let distance = 8.0 + 52.0 * rng.uniform();
                    GroundTruth {
                        bbox: CentreBox {
                            x: 0.1 + 0.8 * rng.uniform(),
                            y: 0.45 + 0.2 * rng.uniform(),
                            w: 6.0 / distance,
                            h: 12.0 / distance,
                        },
                        distance,
                        class: 0,
                        box_3d: None,
                    }
                })
                .collect(),
            ignore: Vec::new(),
        })
        .collect();
    // forward_flops counts the whole batch; backward is twice the forward (dX and dW).
    let gflop = 3.0 * net.forward_flops(x.shape())? / 1e9;
    let mut adam = Adam::new(AdamConfig::default());
    let mut grad = Tensor::default();
    let weights = LossWeights::default();
    let mut times = Vec::with_capacity(args.steps);
    let mut parts = Vec::with_capacity(args.steps);
    let mut step_times = StepTimes::default();
    for step in 0..args.steps + 2 {
        let start = Instant::now();
        train_step_timed(
            &mut net,
            threads,
            &x,
            &truth,
            &head,
            &weights,
            &mut adam,
            &mut grad,
            &mut step_times,
        )
        .map_err(|e| anyhow::anyhow!("training step {step}: {e}"))?;
        if step >= 2 {
            times.push(start.elapsed().as_secs_f64());
            parts.push(step_times.clone());
        }
    }
    let min = times.iter().copied().fold(f64::INFINITY, f64::min);
    let med = median(times.clone());
    if args.json {
        outln!(
            "{}",
            serde_json::json!({
                "schema": anchordist::schemas::BENCH,
                "kind": "train",
                "engine": "anchordist",
                "version": env!("CARGO_PKG_VERSION"),
                "width": w,
                "height": h,
                "mult": args.net.mult,
                "batch": b,
                "cpu": kernels::peak::cpu_model(),
                "simd": kernels::simd::level().name(),
                "threads": threads.count(),
                "steps": times.len(),
                "median_s": med,
                "min_s": min,
                "median_ms": med * 1e3,
                "ms_per_image": med / b as f64 * 1e3,
                "train_gflop": gflop,
                "gflops": gflop / med,
            })
        );
    } else {
        outln!(
            "training darknet19 + head {w}x{h}, mult {}, k {}, batch {b}, {} threads: median {:.3} s/step ({:.1} ms/image, {:.1} images/s), min {:.3} s, {gflop:.1} GFLOP/step, {:.0} GFLOP/s",
            args.net.mult,
            args.net.k,
            threads.count(),
            med,
            med / b as f64 * 1e3,
            b as f64 / med,
            min,
            gflop / med
        );
    }
    if args.layers {
        print_step_layers(&net, x.shape(), &parts)?;
    }
    Ok(())
}

/// The table of `bench train --layers`: each layer's median forward and backward over the
/// timed steps, and their share of the sum of the medians (the loss and Adam's update last).
fn print_step_layers(net: &Network, input: Shape, steps: &[StepTimes]) -> anyhow::Result<()> {
    let shapes = net.output_shapes(input)?;
    let per_layer = |pick: fn(&StepTimes) -> &[f64], i: usize| {
        median(steps.iter().map(|s| pick(s)[i]).collect())
    };
    let forward: Vec<f64> = (0..shapes.len())
        .map(|i| per_layer(|s| &s.forward, i))
        .collect();
    let backward: Vec<f64> = (0..shapes.len())
        .map(|i| per_layer(|s| &s.backward, i))
        .collect();
    let loss = median(steps.iter().map(|s| s.loss).collect());
    let update = median(steps.iter().map(|s| s.update).collect());
    let sum = forward.iter().chain(&backward).sum::<f64>() + loss + update;
    outln!("| layer | what | output | forward ms | backward ms | share |");
    outln!("|---|---|---|---|---|---|");
    for (i, layer) in net.layers().iter().enumerate() {
        let (f, b) = (forward[i], backward[i]);
        outln!(
            "| {i} | {} | {:?} | {:.2} | {:.2} | {:.1}% |",
            layer.describe(),
            shapes[i],
            f * 1e3,
            b * 1e3,
            100.0 * (f + b) / sum
        );
    }
    outln!(
        "| | loss | | {:.2} | | {:.1}% |",
        loss * 1e3,
        100.0 * loss / sum
    );
    outln!(
        "| | Adam's update | | | {:.2} | {:.1}% |",
        update * 1e3,
        100.0 * update / sum
    );
    Ok(())
}

/// Median times of `works`, after one warm-up call each, called in turn (one of each per
/// round) for at least 3 rounds and `seconds` per work: on a shared machine a slow spell then
/// falls on all of them alike, so that their ratios hold even when their times do not.
fn median_times(seconds: f64, works: &mut [&mut dyn FnMut()]) -> Vec<Duration> {
    for work in works.iter_mut() {
        work();
    }
    let mut times = vec![Vec::new(); works.len()];
    let start = Instant::now();
    let budget = seconds * works.len() as f64;
    while times[0].len() < 3 || (start.elapsed().as_secs_f64() < budget && times[0].len() < 1000) {
        for (work, times) in works.iter_mut().zip(&mut times) {
            let t = Instant::now();
            work();
            times.push(t.elapsed());
        }
    }
    times
        .into_iter()
        .map(|mut t| {
            t.sort();
            t[t.len() / 2]
        })
        .collect()
}

/// Deterministic values in [-1, 1], on a cache line as the engine's tensors are.
fn pseudo_random(len: usize, seed: u32) -> AlignedVec {
    let mut values = AlignedVec::zeros(len);
    for (i, v) in (0u32..).zip(values.iter_mut()) {
        *v = ((i.wrapping_mul(2_654_435_761) ^ seed) % 2001) as f32 / 1000.0 - 1.0;
    }
    values
}

fn kernels_table(args: &KernelArgs, threads: &Threads) -> anyhow::Result<()> {
    let (isa, peak) = kernels::peak::fma_peak_gflops(threads.count());
    outln!(
        "fp32 FMA peak ({}, {} thread{}): {peak:.0} GFLOP/s, measured now",
        isa.name(),
        threads.count(),
        if threads.count() == 1 { "" } else { "s" }
    );
    let shape = DetectorShape {
        width_multiplier: args.mult,
        ..DetectorShape::published()
    };
    let net = Network::new(NetworkSpec::detector(&shape), 0)?;
    let input = [1, 3, args.height, args.width];
    check_inference_memory(&net, input)?;
    let mut layers: Vec<(String, ConvGeometry, usize)> = Vec::new();
    for (i, g, filters) in net.conv_geometries(input)? {
        if !layers.iter().any(|(_, lg, lf)| *lg == g && *lf == filters) {
            layers.push((format!("L{i}"), g, filters));
        }
    }
    outln!(
        "darknet19 + head at {}x{}, mult {}, batch 1: {} distinct conv layers",
        args.width,
        args.height,
        args.mult,
        layers.len()
    );
    outln!(
        "GEMM and fwd: im2col's path ({}); direct: the direct convolution (3x3 stride 1; inference takes it at this SIMD level over at most {} channels); Winograd: with its weights packed likewise; bwd: training's (faer's GEMM, im2col, col2im, the direct kernels where they pay); each row's GEMM, fwd, direct and Winograd timed in turn, round after round, so that their ratios hold on a shared machine, and its bwd after them (its gradients' write-backs would slow the products beside it)",
        direct::Pass::Forward.max_depth(kernels::simd::level()) / 9,
        if packed::available() {
            "our kernel with the weights packed once, fwd reading the column matrix from the image"
        } else {
            "faer's GEMM and im2col: our kernels' vector paths are off at the scalar SIMD level"
        }
    );
    let par = threads.par();
    let mut totals = [0.0f64; 3];
    // Each row: its first columns, then GEMM, fwd and bwd GFLOP/s and its last columns, printed
    // once the peak after the table is known.
    let mut rows: Vec<(String, f64, String, f64)> = Vec::new();
    for (name, g, filters) in &layers {
        let (m, k, n) = (*filters, g.col_rows(), g.col_cols());
        let x = pseudo_random(g.input_len(), 1);
        let w = pseudo_random(m * k, 2);
        let col = pseudo_random(k * n, 3);
        let dy = pseudo_random(m * n, 4);
        let (mut y_gemm, mut y_fwd, mut y_winograd) = (
            AlignedVec::zeros(m * n),
            AlignedVec::zeros(m * n),
            AlignedVec::zeros(m * n),
        );
        let (mut dx, mut dw) = (AlignedVec::zeros(x.len()), AlignedVec::zeros(w.len()));
        let mut fwd_workspace = AlignedVec::zeros(conv::workspace_len(g, 1, m));
        let mut bwd_workspace = AlignedVec::zeros(conv::backward_workspace_len(g, 1, m));
        let flops = gemm::flops(m, n, k);
        // Inference's product and forward: weights packed once where our kernel runs.
        let packed_w = packed::available().then(|| PackedMatrix::pack(MatView::dense(&w, m, k)));
        let winograd_u = winograd::applies(g)
            .then(|| winograd::TransformedWeights::new(&w, m, g.channels, g.height, g.width))
            .transpose()?;
        let variant = winograd::Variant::for_image(g.height, g.width);
        let mut winograd_workspace = AlignedVec::zeros(winograd::workspace_len(g, m, variant));
        let mut gemm_alone = || match &packed_w {
            Some(pw) => {
                let b = packed::Rhs::View(MatView::dense(&col, k, n));
                packed::gemm_packed(par, pw, b, &mut y_gemm, n, packed::Epilogue::plain(false))
            }
            None => gemm::gemm(
                par,
                MatView::dense(&w, m, k),
                MatView::dense(&col, k, n),
                &mut y_gemm,
                n,
                false,
            ),
        };
        let mut forward = || match &packed_w {
            Some(pw) => conv::forward_packed(par, g, 1, pw, None, None, &x, &mut y_fwd),
            // At the scalar level, where the direct path never pays: im2col.
            None => conv::forward(par, g, 1, m, &x, &w, None, &mut y_fwd, &mut fwd_workspace),
        };
        let direct_suits = direct::suits(g);
        let mut y_direct = AlignedVec::zeros(if direct_suits { m * n } else { 0 });
        let mut direct_workspace = AlignedVec::zeros(if direct_suits {
            direct::workspace_len(g, 1, m)
        } else {
            0
        });
        let mut direct_forward = || {
            if direct_suits {
                let epilogue = packed::Epilogue::plain(false);
                let ws = &mut direct_workspace;
                direct::forward(par, g, 1, m, &x, &w, epilogue, &mut y_direct, ws)
            }
        };
        let mut winograd_forward = || {
            if let Some(u) = &winograd_u {
                let ws = &mut winograd_workspace;
                winograd::forward(par, g, 1, m, &x, u, None, &mut y_winograd, ws)
            }
        };
        let mut backward = || {
            conv::backward(
                par,
                g,
                1,
                m,
                &x,
                &w,
                &dy,
                Some(&mut dx),
                &mut dw,
                None,
                &mut bwd_workspace,
            )
        };
        // The forward's works in turn, with nothing between their products but their
        // outputs written, as in inference. The backward, which writes an input and a weight
        // gradient, is timed after them: in turn with them, its write-backs took the
        // bandwidth the GEMM streams its weights with (1024 x 9216 x 52 at 57-61% of the
        // peak in six runs, 59.7-65% in eight with the backward apart).
        let times = threads.install(|| {
            median_times(
                args.seconds,
                &mut [
                    &mut gemm_alone,
                    &mut forward,
                    &mut direct_forward,
                    &mut winograd_forward,
                ],
            )
        });
        let [t_gemm, t_fwd, t_direct, t_winograd] = times[..] else {
            unreachable!("four works timed")
        };
        let direct_column = if direct_suits {
            format!("{:.2}", t_direct.as_secs_f64() / t_fwd.as_secs_f64())
        } else {
            "-".to_string()
        };
        let t_bwd = threads.install(|| median_times(args.seconds, &mut [&mut backward]))[0];
        // Winograd where it applies, in the variant inference takes at this size: its time
        // over im2col's, and its largest relative difference from the im2col output.
        let winograd_columns = if winograd_u.is_some() {
            let scale = y_fwd.iter().fold(0.0f32, |a, v| a.max(v.abs())).max(1e-30);
            let err = y_winograd
                .iter()
                .zip(&y_fwd)
                .fold(0.0f32, |a, (p, q)| a.max((p - q).abs()))
                / scale;
            let ratio = t_winograd.as_secs_f64() / t_fwd.as_secs_f64();
            let (rows, cols) = variant.output_tile();
            format!("{ratio:.2} F({rows}x{cols}) | {err:.1e}")
        } else {
            "- | -".to_string()
        };
        totals[0] += t_gemm.as_secs_f64();
        totals[1] += t_fwd.as_secs_f64();
        totals[2] += t_bwd.as_secs_f64();
        let rate = |t: Duration, f: f64| f / t.as_secs_f64() / 1e9;
        let head = format!(
            "| {name} | {0}x{0}/{1} {2}->{m} @{3}x{4} | {m} | {k} | {n}",
            g.kernel, g.stride, g.channels, g.width, g.height,
        );
        let fwd = format!(
            "{:.0} | {:.2} | {direct_column} | {winograd_columns}",
            rate(t_fwd, flops),
            t_fwd.as_secs_f64() / t_gemm.as_secs_f64()
        );
        rows.push((head, rate(t_gemm, flops), fwd, rate(t_bwd, 2.0 * flops)));
    }
    let (_, peak_after) = kernels::peak::fma_peak_gflops(threads.count());
    let reference = peak.max(peak_after);
    outln!("fp32 FMA peak measured again after the table: {peak_after:.0} GFLOP/s; % peak is of the larger of the two, {reference:.0}");
    outln!();
    outln!(
        "| layer | conv | M | K | N | GEMM GFLOP/s | % peak | fwd GFLOP/s | fwd / GEMM | direct / fwd | Winograd fwd / fwd | Winograd error | bwd GFLOP/s | % peak |"
    );
    outln!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (head, gemm_rate, fwd, bwd_rate) in &rows {
        outln!(
            "{head} | {gemm_rate:.0} | {:.0}% | {fwd} | {bwd_rate:.0} | {:.0}% |",
            100.0 * gemm_rate / reference,
            100.0 * bwd_rate / reference,
        );
    }
    outln!();
    outln!(
        "sum over distinct layers: GEMM {:.1} ms, conv forward {:.1} ms ({:.2}x), conv backward {:.1} ms",
        totals[0] * 1e3,
        totals[1] * 1e3,
        totals[1] / totals[0],
        totals[2] * 1e3
    );
    // The same network at 640x192 (the kit's other GEMM table): bigger N at the deep layers.
    let wide = [1, 3, 192, 640];
    outln!();
    outln!("GEMM alone at the 640x192 network's distinct im2col shapes (M >= 256, K >= 1152 are the large ones): faer's (training's) and ours with the weights packed once (inference's):");
    let mut wide_rows: Vec<(String, f64, Option<f64>)> = Vec::new();
    let mut seen: Vec<(usize, usize, usize)> = Vec::new();
    for (i, g, m) in net.conv_geometries(wide)? {
        let (k, n) = (g.col_rows(), g.col_cols());
        if seen.contains(&(m, k, n)) {
            continue;
        }
        seen.push((m, k, n));
        let (w, col, mut y) = (
            pseudo_random(m * k, 2),
            pseudo_random(k * n, 3),
            AlignedVec::zeros(m * n),
        );
        let b = MatView::dense(&col, k, n);
        let rate = |t: Duration| gemm::flops(m, n, k) / t.as_secs_f64() / 1e9;
        let mut y_ours = y.clone();
        let packed_w = packed::available().then(|| PackedMatrix::pack(MatView::dense(&w, m, k)));
        let mut faer_gemm = || gemm::gemm(par, MatView::dense(&w, m, k), b, &mut y, n, false);
        let mut our_gemm = || {
            if let Some(pw) = &packed_w {
                let epilogue = packed::Epilogue::plain(false);
                packed::gemm_packed(par, pw, packed::Rhs::View(b), &mut y_ours, n, epilogue)
            }
        };
        let times =
            threads.install(|| median_times(args.seconds, &mut [&mut faer_gemm, &mut our_gemm]));
        let ours = packed_w.is_some().then(|| rate(times[1]));
        wide_rows.push((format!("| L{i} | {m} | {k} | {n}"), rate(times[0]), ours));
    }
    let (_, wide_after) = kernels::peak::fma_peak_gflops(threads.count());
    let reference = peak_after.max(wide_after);
    outln!("fp32 FMA peak before this table {peak_after:.0} GFLOP/s, after it {wide_after:.0}; % peak is of the larger");
    outln!();
    outln!("| layer | M | K | N | faer GFLOP/s | % peak | ours, packed weights | % peak | ours / faer |");
    outln!("|---|---|---|---|---|---|---|---|---|");
    for (head, faer, ours) in &wide_rows {
        let ours = match ours {
            Some(r) => format!("{r:.0} | {:.0}% | {:.2}", 100.0 * r / reference, r / faer),
            None => "- | - | -".to_string(),
        };
        outln!(
            "{head} | {faer:.0} | {:.0}% | {ours} |",
            100.0 * faer / reference
        );
    }
    if packed::available() {
        narrow_table(args, threads);
    }
    Ok(())
}

/// Winograd's products of a layer over 1024 channels at the few-column widths of small deep
/// images: the narrow product (f32 and half weights) against the packed one, each product a
/// task of one thread as in [`winograd::forward`]. `narrow::max_columns` is set from it.
fn narrow_table(args: &KernelArgs, threads: &Threads) {
    const SIDE: usize = 1024;
    const PRODUCTS: usize = 16;
    outln!();
    outln!(
        "Narrow against packed ({}): {PRODUCTS} products {SIDE} x {SIDE} x N (F(2x2)'s for a layer of {SIDE} channels), one a task; the engine takes the narrow one up to N = {}",
        kernels::simd::level(),
        narrow::max_columns(kernels::simd::level())
    );
    outln!();
    outln!("| N | packed ms | narrow f32 ms | narrow / packed | narrow f16 ms | f16 / packed |");
    outln!("|---|---|---|---|---|---|");
    let weights: Vec<AlignedVec> = (0..PRODUCTS)
        .map(|i| pseudo_random(SIDE * SIDE, 10 + i as u32))
        .collect();
    let packed_w: Vec<PackedMatrix> = weights
        .iter()
        .map(|w| PackedMatrix::pack(MatView::dense(w, SIDE, SIDE)))
        .collect();
    let narrow_w: Vec<NarrowMatrix> = weights
        .iter()
        .map(|w| NarrowMatrix::pack(MatView::dense(w, SIDE, SIDE)))
        .collect();
    let mut half_w = narrow_w.clone();
    let halved = half_w.iter_mut().all(NarrowMatrix::halve);
    drop(weights);
    for n in [8, 14, 16, 20, 24, 28, 32] {
        let b = pseudo_random(SIDE * n, 3);
        let b = MatView::dense(&b, SIDE, n);
        let mut c = vec![AlignedVec::zeros(SIDE * n); PRODUCTS];
        let (mut c_f32, mut c_f16) = (c.clone(), c.clone());
        let mut packed_products = || {
            c.par_iter_mut().zip(&packed_w).for_each(|(c, a)| {
                let epilogue = packed::Epilogue::plain(false);
                packed::gemm_packed(Par::Seq, a, packed::Rhs::View(b), c, n, epilogue)
            })
        };
        let narrow_products = |c: &mut [AlignedVec], matrices: &[NarrowMatrix]| {
            c.par_iter_mut()
                .zip(matrices)
                .for_each(|(c, a)| narrow::gemm(a, b, c, n))
        };
        let times = threads.install(|| {
            median_times(
                args.seconds,
                &mut [
                    &mut packed_products,
                    &mut || narrow_products(&mut c_f32, &narrow_w),
                    &mut || narrow_products(&mut c_f16, &half_w),
                ],
            )
        });
        let ms = |t: Duration| t.as_secs_f64() * 1e3;
        let half = if halved {
            format!("{:.2} | {:.2}", ms(times[2]), ms(times[2]) / ms(times[0]))
        } else {
            "- | -".to_string()
        };
        outln!(
            "| {n} | {:.2} | {:.2} | {:.2} | {half} |",
            ms(times[0]),
            ms(times[1]),
            ms(times[1]) / ms(times[0])
        );
    }
}

/// Refuses an input at which one inference of `net` needs more than a model may use (the
/// limit every model is held to), before anything in proportion to it is allocated.
fn check_inference_memory(net: &Network, input: Shape) -> anyhow::Result<()> {
    let memory = net.spec().inference_memory(input)?;
    if let Some(excess) = memory.excess() {
        anyhow::bail!("--width {} --height {}: {excess}", input[3], input[2]);
    }
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn infer(args: &InferArgs, threads: &Threads) -> anyhow::Result<()> {
    let shape = DetectorShape {
        width_multiplier: args.net.mult,
        predictors: args.net.k,
        classes: 0,
        passthrough: false,
        distance_uncertainty: false,
        box_3d: false,
    };
    let mut net = Network::new(NetworkSpec::detector(&shape), 0)?;
    // Decoding reads the head's output as a trained model's would.
    let head = bench_head(args.net.k);
    let (w, h) = (args.net.width, args.net.height);
    check_inference_memory(&net, [1, 3, h, w])?;
    net.reserve_inference([1, 3, h, w])?;
    let x = Tensor::from_vec(
        [1, 3, h, w],
        (0..3 * h * w).map(|i| (i % 251) as f32 / 251.0).collect(),
    )?;
    let gflop = net.forward_flops(x.shape())? / 1e9;
    // How far the timed paths' output is from im2col's, relative to its largest value.
    net.allow_fast_paths(false);
    let im2col = net.forward(threads, &x, Mode::Inference)?.clone();
    net.allow_fast_paths(!args.im2col);
    net.use_half_weights(args.half_weights);
    let timed = net.forward(threads, &x, Mode::Inference)?;
    let largest = |t: &Tensor| t.data().iter().fold(0.0f32, |a, v| a.max(v.abs()));
    let difference = timed
        .data()
        .iter()
        .zip(im2col.data())
        .fold(0.0f32, |a, (p, q)| a.max((p - q).abs()))
        / largest(&im2col).max(1e-30);
    // And the difference's norm relative to the output's.
    fn norm(values: impl Iterator<Item = f32>) -> f64 {
        values.map(|v| (v as f64).powi(2)).sum::<f64>().sqrt()
    }
    let rms_difference = norm(timed.data().iter().zip(im2col.data()).map(|(p, q)| p - q))
        / norm(im2col.data().iter().copied()).max(1e-30);
    let layer_count = net.layers().len();
    let mut totals = Vec::with_capacity(args.runs);
    let mut per_layer: Vec<Vec<f64>> = vec![Vec::with_capacity(args.runs); layer_count];
    let mut found = 0;
    for run in 0..args.runs.max(1) + 3 {
        let start = Instant::now();
        let mut last = start;
        let mut times = vec![0.0; layer_count];
        net.forward_observed(threads, &x, Mode::Inference, |i, _| {
            let now = Instant::now();
            times[i] = (now - last).as_secs_f64();
            last = now;
        })?;
        found = decode_image(net.output(), &head, 0, 0.5, 0.45).len();
        let total = start.elapsed().as_secs_f64();
        if run >= 3 {
            totals.push(total);
            for (acc, t) in per_layer.iter_mut().zip(times) {
                acc.push(t);
            }
        }
    }
    let min = totals.iter().copied().fold(f64::INFINITY, f64::min);
    let med = median(totals.clone());
    if args.json {
        outln!(
            "{}",
            serde_json::json!({
                "schema": anchordist::schemas::BENCH,
                "kind": "infer",
                "engine": "anchordist",
                "version": env!("CARGO_PKG_VERSION"),
                "width": w,
                "height": h,
                "mult": args.net.mult,
                "k": args.net.k,
                "cpu": kernels::peak::cpu_model(),
                "simd": kernels::simd::level().name(),
                "threads": threads.count(),
                "runs": totals.len(),
                "median_ms": med * 1e3,
                "min_ms": min * 1e3,
                "gflop": gflop,
                "gflops": gflop / med,
                "fast_paths": !args.im2col,
                "half_weights_from_channels": args.half_weights,
                "max_rel_diff_from_im2col": difference,
                "rms_rel_diff_from_im2col": rms_difference,
            })
        );
    } else {
        outln!(
            "darknet19 + head {w}x{h}, mult {}, k {}, {} threads, {}: median {:.2} ms, min {:.2} ms, {:.1} FPS, {gflop:.3} GFLOP, {:.0} GFLOP/s ({found} boxes decoded; output within {difference:.1e} of im2col's largest value, {rms_difference:.1e} of its norm)",
            args.net.mult,
            args.net.k,
            threads.count(),
            match (args.im2col, args.half_weights) {
                (true, _) => "im2col everywhere".to_string(),
                (false, None) => "Winograd where it pays".to_string(),
                (false, Some(c)) => format!(
                    "Winograd where it pays, its streamed weights in f16 over {c}+ channels"
                ),
            },
            med * 1e3,
            min * 1e3,
            1.0 / med,
            gflop / med
        );
    }
    if args.layers {
        let shapes = net.output_shapes(x.shape())?;
        let layer_medians: Vec<f64> = per_layer.into_iter().map(median).collect();
        let sum: f64 = layer_medians.iter().sum();
        outln!("| layer | what | output | median ms | GFLOP/s | share |");
        outln!("|---|---|---|---|---|---|");
        for (i, (layer, t)) in net.layers().iter().zip(&layer_medians).enumerate() {
            let input = if i == 0 { x.shape() } else { shapes[i - 1] };
            let flops = match layer {
                anchordist::network::Layer::Conv(b) => b.conv.forward_flops(input)?,
                _ => 0.0,
            };
            let rate = if flops > 0.0 {
                format!("{:.0}", flops / t / 1e9)
            } else {
                "-".into()
            };
            outln!(
                "| {i} | {} | {:?} | {:.3} | {rate} | {:.1}% |",
                layer.describe(),
                shapes[i],
                t * 1e3,
                100.0 * t / sum
            );
        }
    }
    Ok(())
}
