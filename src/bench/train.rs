//! Training steps of darknet19 and the head (forward in training mode, the detection loss,
//! backward, Adam) on a fixed random batch with a few objects per image, after warm-up:
//! seconds per step, ms per image, and each layer's forward and backward.

use super::{bench_head, median, percent, BenchError, Machine, NetworkOptions, Report, Table};
use crate::data::augment::InputSize;
use crate::head::ciou::CentreBox;
use crate::head::loss::{GroundTruth, ImageTruth, LossWeights};
use crate::rng::Rng;
use crate::tensor::{Shape, Tensor};
use crate::train::optim::{Adam, AdamConfig};
use crate::train::step::{train_step_timed, StepTimes};
use crate::train::trainer::check_training_memory;
use crate::Threads;
use std::fmt;
use std::time::Instant;

/// Untimed steps before the timed ones.
pub const WARM_UP_STEPS: usize = 2;

/// What [`run`] times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainOptions {
    /// The network.
    pub network: NetworkOptions,
    /// Images per batch.
    pub batch: usize,
    /// Timed steps after [`WARM_UP_STEPS`].
    pub steps: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            network: NetworkOptions::default(),
            batch: 8,
            steps: 5,
        }
    }
}

/// One layer's part of a step: median times over the timed steps.
#[derive(Debug, Clone, PartialEq)]
pub struct StepLayer {
    /// What the layer is, e.g. `conv3x3/1-32 bn leaky`.
    pub what: String,
    /// Its output's shape (the whole batch).
    pub output: Shape,
    /// Its forward, in seconds.
    pub forward_s: f64,
    /// Its backward, in seconds.
    pub backward_s: f64,
}

/// What [`run`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    /// What was timed.
    pub options: TrainOptions,
    /// Where.
    pub machine: Machine,
    /// Timed steps.
    pub steps: usize,
    /// Median time of one step, in seconds.
    pub median_s: f64,
    /// Fastest step, in seconds.
    pub min_s: f64,
    /// Floating-point operations of one step, in GFLOP: three times the forward's (the
    /// backward computes both the input's and the weights' gradients).
    pub gflop: f64,
    /// Every layer, in order.
    pub layers: Vec<StepLayer>,
    /// Median time of the loss and its gradient, in seconds.
    pub loss_s: f64,
    /// Median time of Adam's update, in seconds.
    pub update_s: f64,
}

/// The batch a step trains on: `batch` images of uniform noise, four cars each at 8-60 m,
/// their boxes shrinking with distance as in a street scene.
fn random_batch(
    batch: usize,
    height: usize,
    width: usize,
) -> Result<(Tensor, Vec<ImageTruth>), BenchError> {
    let mut rng = Rng::new(0);
    let x = Tensor::from_vec(
        [batch, 3, height, width],
        (0..batch * 3 * height * width)
            .map(|_| rng.uniform() as f32)
            .collect(),
    )?;
    let truth = (0..batch)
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
    Ok((x, truth))
}

/// Times `options.steps` training steps of the network, refusing a batch and input size whose
/// training would need more memory than the limit before allocating for it.
pub fn run(options: &TrainOptions, threads: &Threads) -> Result<TrainReport, BenchError> {
    if options.batch == 0 {
        return Err(BenchError::NotPositive { what: "batch" });
    }
    if options.steps == 0 {
        return Err(BenchError::NotPositive { what: "steps" });
    }
    let NetworkOptions { width, height, .. } = options.network;
    let mut net = options.network.network()?;
    let head = bench_head(options.network.k);
    check_training_memory(
        &net,
        InputSize::new(width as u32, height as u32)?,
        options.batch,
    )?;
    let (x, truth) = random_batch(options.batch, height, width)?;
    let gflop = 3.0 * net.forward_flops(x.shape())? / 1e9;
    let mut adam = Adam::new(AdamConfig::default());
    let mut grad = Tensor::default();
    let weights = LossWeights::default();
    let mut times = Vec::with_capacity(options.steps);
    let mut parts = Vec::with_capacity(options.steps);
    let mut step_times = StepTimes::default();
    for step in 0..options.steps + WARM_UP_STEPS {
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
        .map_err(|source| BenchError::Step { step, source })?;
        if step >= WARM_UP_STEPS {
            times.push(start.elapsed().as_secs_f64());
            parts.push(step_times.clone());
        }
    }
    let outputs = net.output_shapes(x.shape())?;
    let per_layer = |pick: fn(&StepTimes) -> &[f64], i: usize| {
        median(parts.iter().map(|s| pick(s)[i]).collect())
    };
    let layers = net
        .layers()
        .iter()
        .enumerate()
        .map(|(i, layer)| StepLayer {
            what: layer.describe(),
            output: outputs[i],
            forward_s: per_layer(|s| &s.forward, i),
            backward_s: per_layer(|s| &s.backward, i),
        })
        .collect();
    Ok(TrainReport {
        options: *options,
        machine: Machine::this(threads.count()),
        steps: times.len(),
        median_s: median(times.clone()),
        min_s: times.iter().copied().fold(f64::INFINITY, f64::min),
        gflop,
        layers,
        loss_s: median(parts.iter().map(|s| s.loss).collect()),
        update_s: median(parts.iter().map(|s| s.update).collect()),
    })
}

impl TrainReport {
    /// The median step's milliseconds per image.
    pub fn ms_per_image(&self) -> f64 {
        self.median_s / self.options.batch as f64 * 1e3
    }
}

impl Report for TrainReport {
    /// The `anchordist.bench/1` document of kind `train` (`docs/schemas/bench-1.json`): the
    /// keys of `../shared/bench/torch_train.py`, and `median_ms` per step for `compare.py`.
    fn to_json(&self) -> serde_json::Value {
        let o = &self.options;
        serde_json::json!({
            "schema": crate::schemas::BENCH,
            "kind": "train",
            "engine": "anchordist",
            "version": env!("CARGO_PKG_VERSION"),
            "width": o.network.width,
            "height": o.network.height,
            "mult": o.network.mult,
            "batch": o.batch,
            "cpu": self.machine.cpu,
            "simd": self.machine.simd,
            "threads": self.machine.threads,
            "steps": self.steps,
            "median_s": self.median_s,
            "min_s": self.min_s,
            "median_ms": self.median_s * 1e3,
            "ms_per_image": self.ms_per_image(),
            "train_gflop": self.gflop,
            "gflops": self.gflop / self.median_s,
        })
    }

    /// Each layer's forward and backward and their share of the sum of the medians, then the
    /// loss's and Adam's update's.
    fn layer_table(&self) -> Table {
        let sum = self
            .layers
            .iter()
            .map(|l| l.forward_s + l.backward_s)
            .sum::<f64>()
            + self.loss_s
            + self.update_s;
        let ms = |s: f64| format!("{:.2}", s * 1e3);
        let share = |s: f64| format!("{:.1}%", percent(s, sum));
        let mut table = Table::new(&[
            "layer",
            "what",
            "output",
            "forward ms",
            "backward ms",
            "share",
        ]);
        for (i, l) in self.layers.iter().enumerate() {
            table.push(vec![
                i.to_string(),
                l.what.clone(),
                format!("{:?}", l.output),
                ms(l.forward_s),
                ms(l.backward_s),
                share(l.forward_s + l.backward_s),
            ]);
        }
        let blank = String::new;
        table.push(vec![
            blank(),
            "loss".into(),
            blank(),
            ms(self.loss_s),
            blank(),
            share(self.loss_s),
        ]);
        table.push(vec![
            blank(),
            "Adam's update".into(),
            blank(),
            blank(),
            ms(self.update_s),
            share(self.update_s),
        ]);
        table
    }
}

impl fmt::Display for TrainReport {
    /// One line: the network and batch, the step's times and rate.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = &self.options;
        write!(
            f,
            "training darknet19 + head {}x{}, mult {}, k {}, batch {}, {} threads: median {:.3} s/step ({:.1} ms/image, {:.1} images/s), min {:.3} s, {:.1} GFLOP/step, {:.0} GFLOP/s",
            o.network.width,
            o.network.height,
            o.network.mult,
            o.network.k,
            o.batch,
            self.machine.threads,
            self.median_s,
            self.ms_per_image(),
            o.batch as f64 / self.median_s,
            self.min_s,
            self.gflop,
            self.gflop / self.median_s
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report() -> TrainReport {
        TrainReport {
            options: TrainOptions {
                network: NetworkOptions {
                    width: 96,
                    height: 64,
                    mult: 0.125,
                    k: 5,
                },
                batch: 2,
                steps: 3,
            },
            machine: Machine {
                cpu: "a CPU".into(),
                simd: "scalar",
                threads: 1,
            },
            steps: 3,
            median_s: 0.5,
            min_s: 0.25,
            gflop: 3.0,
            layers: vec![StepLayer {
                what: "conv3x3/1-4 bn leaky".into(),
                output: [2, 4, 64, 96],
                forward_s: 0.1,
                backward_s: 0.2,
            }],
            loss_s: 0.05,
            update_s: 0.15,
        }
    }

    #[test]
    fn the_layer_table_ends_with_the_loss_and_the_update_and_the_shares_add_to_100() {
        assert_eq!(
            report().layer_table().to_string(),
            "| layer | what | output | forward ms | backward ms | share |\n\
             |---|---|---|---|---|---|\n\
             | 0 | conv3x3/1-4 bn leaky | [2, 4, 64, 96] | 100.00 | 200.00 | 60.0% |\n\
             | | loss | | 50.00 | | 10.0% |\n\
             | | Adam's update | | | 150.00 | 30.0% |\n"
        );
    }

    #[test]
    fn the_summary_line_and_the_json_document() {
        let r = report();
        assert_eq!(
            r.to_string(),
            "training darknet19 + head 96x64, mult 0.125, k 5, batch 2, 1 threads: median 0.500 \
             s/step (250.0 ms/image, 4.0 images/s), min 0.250 s, 3.0 GFLOP/step, 6 GFLOP/s"
        );
        let v = r.to_json();
        assert_eq!(v["kind"], "train");
        assert_eq!(v["median_ms"], 500.0);
        assert_eq!(v["ms_per_image"], 250.0);
        assert_eq!(v["gflops"], 6.0);
        crate::bench::tests::assert_schema_keys(&v, "train");
    }

    #[test]
    fn no_batch_no_steps_and_an_oversized_input_are_refused_before_any_step() {
        let threads = Threads::single();
        let tiny = crate::bench::tests::tiny();
        for (batch, steps, what) in [(0, 1, "batch"), (1, 0, "steps")] {
            let options = TrainOptions {
                network: tiny,
                batch,
                steps,
            };
            let e = run(&options, &threads).unwrap_err();
            assert!(
                matches!(e, BenchError::NotPositive { what: w } if w == what),
                "{e:?}"
            );
        }
        let huge = TrainOptions {
            network: NetworkOptions {
                width: 8192,
                height: 8192,
                ..tiny
            },
            batch: 8,
            steps: 1,
        };
        let e = run(&huge, &threads).unwrap_err();
        assert!(matches!(e, BenchError::TrainingMemory(_)), "{e:?}");
        assert!(e.to_string().contains("more than the limit"), "{e}");
    }

    #[test]
    fn the_batch_is_the_same_for_the_same_size() {
        let (x, truth) = random_batch(2, 32, 64).unwrap();
        let (y, again) = random_batch(2, 32, 64).unwrap();
        assert_eq!(x.shape(), [2, 3, 32, 64]);
        assert_eq!(x.data(), y.data());
        assert_eq!(truth.len(), 2);
        assert!(truth.iter().all(|t| t.objects.len() == 4));
        assert_eq!(truth[1].objects[3].distance, again[1].objects[3].distance);
    }
}
