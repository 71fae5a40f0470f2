//! A full inference of darknet19 and the head (batch norm folded, decoding included) after
//! warm-up: median and fastest time, FPS, GFLOP/s, each layer's share, and how far the timed
//! paths' output is from im2col's.

use super::{bench_head, check_inference_memory, max_rel_difference, median, percent};
use super::{BenchError, Machine, Report};
use super::{NetworkOptions, Table};
use crate::head::decode::decode_image;
use crate::layers::Mode;
use crate::network::{Layer, Network};
use crate::tensor::{Shape, ShapeError, Tensor};
use crate::Threads;
use std::fmt;
use std::time::Instant;

/// Untimed runs before the timed ones.
pub const WARM_UP_RUNS: usize = 3;

/// What [`run`] times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InferOptions {
    /// The network.
    pub network: NetworkOptions,
    /// Timed runs (at least 1) after [`WARM_UP_RUNS`].
    pub runs: usize,
    /// Winograd and the direct kernel where they pay (`false`: im2col everywhere).
    pub fast_paths: bool,
    /// Half-precision Winograd weights in the layers over at least this many input channels.
    pub half_weights_from_channels: Option<usize>,
}

impl Default for InferOptions {
    fn default() -> Self {
        InferOptions {
            network: NetworkOptions::default(),
            runs: 20,
            fast_paths: true,
            half_weights_from_channels: None,
        }
    }
}

/// One layer's part of an inference.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerTime {
    /// What the layer is, e.g. `conv3x3/1-32 bn leaky`.
    pub what: String,
    /// Its output's shape.
    pub output: Shape,
    /// Its forward's floating-point operations (0 for a layer that is not a convolution).
    pub flops: f64,
    /// Its median time in seconds.
    pub median_s: f64,
}

/// What [`run`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct InferReport {
    /// What was timed.
    pub options: InferOptions,
    /// Where.
    pub machine: Machine,
    /// Timed runs.
    pub runs: usize,
    /// Median time of one run (forward and decoding), in seconds.
    pub median_s: f64,
    /// Fastest run, in seconds.
    pub min_s: f64,
    /// Floating-point operations of one forward, in GFLOP.
    pub gflop: f64,
    /// Boxes the last run decoded.
    pub boxes: usize,
    /// Largest difference of the output from im2col's, over im2col's largest absolute value.
    pub max_rel_diff: f32,
    /// Norm of the difference from im2col's output, over that output's norm.
    pub rms_rel_diff: f64,
    /// Every layer, in order.
    pub layers: Vec<LayerTime>,
}

/// Each layer's forward FLOPs at `input`, `outputs` being the layers' output shapes (0 for a
/// layer that is not a convolution).
pub fn layer_flops(net: &Network, input: Shape, outputs: &[Shape]) -> Result<Vec<f64>, ShapeError> {
    net.layers()
        .iter()
        .enumerate()
        .map(|(i, layer)| match layer {
            Layer::Conv(b) => b
                .conv
                .forward_flops(if i == 0 { input } else { outputs[i - 1] }),
            _ => Ok(0.0),
        })
        .collect()
}

/// Times `options.runs` inferences of the network at batch 1 on a fixed image.
pub fn run(options: &InferOptions, threads: &Threads) -> Result<InferReport, BenchError> {
    let NetworkOptions { width, height, .. } = options.network;
    let mut net = options.network.network()?;
    // Decoding reads the head's output as a trained model's would.
    let head = bench_head(options.network.k);
    let input = [1, 3, height, width];
    check_inference_memory(&net, input)?;
    net.reserve_inference(input)?;
    let x = Tensor::from_vec(
        input,
        (0..3 * height * width)
            .map(|i| (i % 251) as f32 / 251.0)
            .collect(),
    )?;
    let gflop = net.forward_flops(input)? / 1e9;
    // How far the timed paths' output is from im2col's.
    net.allow_fast_paths(false);
    let im2col = net.forward(threads, &x, Mode::Inference)?.clone();
    net.allow_fast_paths(options.fast_paths);
    net.use_half_weights(options.half_weights_from_channels);
    let timed = net.forward(threads, &x, Mode::Inference)?;
    let (max_rel_diff, rms_rel_diff) = relative_differences(timed.data(), im2col.data());
    let layer_count = net.layers().len();
    let runs = options.runs.max(1);
    let mut totals = Vec::with_capacity(runs);
    let mut per_layer: Vec<Vec<f64>> = vec![Vec::with_capacity(runs); layer_count];
    let mut boxes = 0;
    for run in 0..runs + WARM_UP_RUNS {
        let start = Instant::now();
        let mut last = start;
        let mut times = vec![0.0; layer_count];
        net.forward_observed(threads, &x, Mode::Inference, |i, _| {
            let now = Instant::now();
            times[i] = (now - last).as_secs_f64();
            last = now;
        })?;
        boxes = decode_image(net.output(), &head, 0, 0.5, 0.45).len();
        let total = start.elapsed().as_secs_f64();
        if run >= WARM_UP_RUNS {
            totals.push(total);
            for (acc, t) in per_layer.iter_mut().zip(times) {
                acc.push(t);
            }
        }
    }
    let outputs = net.output_shapes(input)?;
    let flops = layer_flops(&net, input, &outputs)?;
    let layers = net
        .layers()
        .iter()
        .zip(per_layer)
        .enumerate()
        .map(|(i, (layer, times))| LayerTime {
            what: layer.describe(),
            output: outputs[i],
            flops: flops[i],
            median_s: median(times),
        })
        .collect();
    Ok(InferReport {
        options: *options,
        machine: Machine::this(threads.count()),
        runs: totals.len(),
        median_s: median(totals.clone()),
        min_s: totals.iter().copied().fold(f64::INFINITY, f64::min),
        gflop,
        boxes,
        max_rel_diff,
        rms_rel_diff,
        layers,
    })
}

/// The largest difference of `output` from `reference` over `reference`'s largest absolute
/// value, and the difference's norm over `reference`'s.
fn relative_differences(output: &[f32], reference: &[f32]) -> (f32, f64) {
    fn norm(values: impl Iterator<Item = f32>) -> f64 {
        values.map(|v| (v as f64).powi(2)).sum::<f64>().sqrt()
    }
    let rms = norm(output.iter().zip(reference).map(|(p, q)| p - q))
        / norm(reference.iter().copied()).max(1e-30);
    (max_rel_difference(output, reference), rms)
}

impl Report for InferReport {
    /// The `anchordist.bench/1` document of kind `infer` (`docs/schemas/bench-1.json`).
    fn to_json(&self) -> serde_json::Value {
        let o = &self.options;
        serde_json::json!({
            "schema": crate::schemas::BENCH,
            "kind": "infer",
            "engine": "anchordist",
            "version": env!("CARGO_PKG_VERSION"),
            "width": o.network.width,
            "height": o.network.height,
            "mult": o.network.mult,
            "k": o.network.k,
            "cpu": self.machine.cpu,
            "simd": self.machine.simd,
            "threads": self.machine.threads,
            "runs": self.runs,
            "median_ms": self.median_s * 1e3,
            "min_ms": self.min_s * 1e3,
            "gflop": self.gflop,
            "gflops": self.gflop / self.median_s,
            "fast_paths": o.fast_paths,
            "half_weights_from_channels": o.half_weights_from_channels,
            "max_rel_diff_from_im2col": self.max_rel_diff,
            "rms_rel_diff_from_im2col": self.rms_rel_diff,
        })
    }

    /// Each layer's median time, GFLOP/s (`-` for a layer without FLOPs) and share of the sum
    /// of the layers' medians.
    fn layer_table(&self) -> Table {
        let sum: f64 = self.layers.iter().map(|l| l.median_s).sum();
        let mut table = Table::new(&["layer", "what", "output", "median ms", "GFLOP/s", "share"]);
        for (i, l) in self.layers.iter().enumerate() {
            let rate = if l.flops > 0.0 {
                format!("{:.0}", l.flops / l.median_s / 1e9)
            } else {
                "-".into()
            };
            table.push(vec![
                i.to_string(),
                l.what.clone(),
                format!("{:?}", l.output),
                format!("{:.3}", l.median_s * 1e3),
                rate,
                format!("{:.1}%", percent(l.median_s, sum)),
            ]);
        }
        table
    }
}

impl fmt::Display for InferReport {
    /// One line: the network, the paths taken, the times and rates, and the output's
    /// difference from im2col's.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = &self.options;
        let paths = match (o.fast_paths, o.half_weights_from_channels) {
            (false, _) => "im2col everywhere".to_string(),
            (true, None) => "Winograd where it pays".to_string(),
            (true, Some(c)) => {
                format!("Winograd where it pays, its streamed weights in f16 over {c}+ channels")
            }
        };
        write!(
            f,
            "darknet19 + head {}x{}, mult {}, k {}, {} threads, {paths}: median {:.2} ms, min {:.2} ms, {:.1} FPS, {:.3} GFLOP, {:.0} GFLOP/s ({} boxes decoded; output within {:.1e} of im2col's largest value, {:.1e} of its norm)",
            o.network.width,
            o.network.height,
            o.network.mult,
            o.network.k,
            self.machine.threads,
            self.median_s * 1e3,
            self.min_s * 1e3,
            1.0 / self.median_s,
            self.gflop,
            self.gflop / self.median_s,
            self.boxes,
            self.max_rel_diff,
            self.rms_rel_diff,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(layers: Vec<LayerTime>) -> InferReport {
        InferReport {
            options: InferOptions {
                network: NetworkOptions {
                    width: 96,
                    height: 64,
                    mult: 0.125,
                    k: 5,
                },
                runs: 2,
                fast_paths: true,
                half_weights_from_channels: Some(64),
            },
            machine: Machine {
                cpu: "a CPU".into(),
                simd: "avx2",
                threads: 2,
            },
            runs: 2,
            median_s: 0.004,
            min_s: 0.003,
            gflop: 0.02,
            boxes: 7,
            max_rel_diff: 2.5e-4,
            rms_rel_diff: 1e-4,
            layers,
        }
    }

    #[test]
    fn the_layers_flops_are_each_convolutions_and_add_up_to_the_forwards() {
        let net = crate::bench::tests::tiny().network().unwrap();
        let input = [1, 3, 32, 64];
        let outputs = net.output_shapes(input).unwrap();
        let flops = layer_flops(&net, input, &outputs).unwrap();
        assert_eq!(flops.len(), net.layers().len());
        // The first layer: 3x3 over 3 channels into 4 filters at every one of 32x64 pixels,
        // two FLOPs per multiply-add; the second is a max-pool.
        assert_eq!(flops[0], 2.0 * 9.0 * 3.0 * 4.0 * 32.0 * 64.0);
        assert_eq!(flops[1], 0.0);
        let total: f64 = flops.iter().sum();
        assert_eq!(total, net.forward_flops(input).unwrap());
    }

    #[test]
    fn the_layer_table_gives_rates_and_shares_from_the_times() {
        let layers = vec![
            LayerTime {
                what: "conv3x3/1-4 bn leaky".into(),
                output: [1, 4, 64, 96],
                flops: 3e7,
                median_s: 0.003,
            },
            LayerTime {
                what: "maxpool 2x2/2".into(),
                output: [1, 4, 32, 48],
                flops: 0.0,
                median_s: 0.001,
            },
        ];
        assert_eq!(
            report(layers).layer_table().to_string(),
            "| layer | what | output | median ms | GFLOP/s | share |\n\
             |---|---|---|---|---|---|\n\
             | 0 | conv3x3/1-4 bn leaky | [1, 4, 64, 96] | 3.000 | 10 | 75.0% |\n\
             | 1 | maxpool 2x2/2 | [1, 4, 32, 48] | 1.000 | - | 25.0% |\n"
        );
    }

    #[test]
    fn the_summary_line_and_the_json_document() {
        let r = report(Vec::new());
        assert_eq!(
            r.to_string(),
            "darknet19 + head 96x64, mult 0.125, k 5, 2 threads, Winograd where it pays, its \
             streamed weights in f16 over 64+ channels: median 4.00 ms, min 3.00 ms, 250.0 FPS, \
             0.020 GFLOP, 5 GFLOP/s (7 boxes decoded; output within 2.5e-4 of im2col's largest \
             value, 1.0e-4 of its norm)"
        );
        let v = r.to_json();
        assert_eq!(v["kind"], "infer");
        assert_eq!(v["median_ms"], 4.0);
        assert_eq!(v["gflops"], 0.02 / 0.004);
        assert_eq!(v["half_weights_from_channels"], 64);
        crate::bench::tests::assert_schema_keys(&v, "infer");
    }

    #[test]
    fn the_differences_are_relative_to_the_references_largest_value_and_norm() {
        assert_eq!(relative_differences(&[1.0, 2.0], &[1.0, 0.0]), (2.0, 2.0));
    }

    #[test]
    fn an_im2col_run_says_so() {
        let mut r = report(Vec::new());
        r.options.fast_paths = false;
        assert!(r
            .to_string()
            .contains(", 2 threads, im2col everywhere: median"));
    }
}
