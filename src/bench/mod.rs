//! Speed measurements of the engine on deterministic data, what `anchordist bench` prints: a
//! full inference ([`infer`]), training steps ([`train`]) and the kernels at a network's
//! shapes against the machine's fp32 FMA peak measured in the same run ([`kernels`]).
//!
//! Each measurement returns a report of its times; the figures derived from them (rates,
//! shares, percentages of the peak) and the tables and JSON lines printed are computed from
//! the report alone, so that they can be checked on given times.
//!
//! ```no_run
//! use anchordist::bench::{infer, Report};
//!
//! let options = infer::InferOptions::default(); // the published network at 416x128
//! let report = infer::run(&options, &anchordist::Threads::single())?;
//! println!("{report}");
//! print!("{}", report.layer_table());
//! # Ok::<(), anchordist::bench::BenchError>(())
//! ```

pub mod infer;
pub mod kernels;
pub mod train;

use crate::anchors::DistanceFormat;
use crate::data::augment::InputSizeError;
use crate::head::HeadConfig;
use crate::network::memory::AllocationError;
use crate::network::{DetectorShape, Network, NetworkSpec, SpecError};
use crate::tensor::{Shape, ShapeError};
use crate::train::step::StepError;
use crate::train::trainer::TrainError;
use std::fmt;
use std::time::{Duration, Instant};

/// Why a benchmark did not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BenchError {
    /// A count the benchmark needs positive is zero.
    #[error("{what} must be positive")]
    NotPositive {
        /// Which count (`batch`, `steps`).
        what: &'static str,
    },
    /// The network cannot be built with these options.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The network does not take this input.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// A forward pass failed: the input does not fit, or its buffers cannot be had.
    #[error(transparent)]
    Forward(#[from] crate::network::ForwardError),
    /// The input size is not one the engine trains at.
    #[error(transparent)]
    InputSize(#[from] InputSizeError),
    /// One inference at this input needs more memory than a model may use.
    #[error("input {width}x{height}: {excess}")]
    InferenceMemory {
        /// Input width.
        width: usize,
        /// Input height.
        height: usize,
        /// What it needs, against the limit.
        excess: String,
    },
    /// Training at this input and batch needs more memory than the limit.
    #[error(transparent)]
    TrainingMemory(#[from] TrainError),
    /// A buffer of the network could not be allocated.
    #[error(transparent)]
    Allocation(#[from] AllocationError),
    /// A training step failed.
    #[error("training step {step}: {source}")]
    Step {
        /// The step, counting the warm-up steps from 0.
        step: usize,
        /// Why.
        source: StepError,
    },
    /// Winograd's transformed weights of a layer could not be allocated.
    #[error("layer {layer}: Winograd's transformed weights: {source}")]
    Winograd {
        /// The layer, e.g. `L12`.
        layer: String,
        /// The bytes they needed.
        source: ::anchordist_kernels::AllocError,
    },
}

/// The network a benchmark runs: darknet19 and the detection head, at an input size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkOptions {
    /// Input width (a multiple of 32).
    pub width: usize,
    /// Input height (a multiple of 32).
    pub height: usize,
    /// Width multiplier of every layer's filters.
    pub mult: f32,
    /// Predictors per grid cell.
    pub k: usize,
}

impl Default for NetworkOptions {
    /// The published network at 416x128.
    fn default() -> Self {
        NetworkOptions {
            width: 416,
            height: 128,
            mult: 1.0,
            k: 5,
        }
    }
}

impl NetworkOptions {
    /// The network, its weights drawn from seed 0.
    pub fn network(&self) -> Result<Network, SpecError> {
        let shape = DetectorShape {
            width_multiplier: self.mult,
            predictors: self.k,
            ..DetectorShape::published()
        };
        Network::new(NetworkSpec::detector(&shape), 0)
    }
}

/// The machine a measurement ran on, as the JSON lines name it.
#[derive(Debug, Clone, PartialEq)]
pub struct Machine {
    /// The CPU's model name.
    pub cpu: String,
    /// The SIMD path the kernels take (`scalar`, `avx2`, `avx512`).
    pub simd: &'static str,
    /// Threads used.
    pub threads: usize,
}

impl Machine {
    /// This machine, with `threads` threads.
    pub fn this(threads: usize) -> Self {
        Machine {
            cpu: ::anchordist_kernels::peak::cpu_model(),
            simd: ::anchordist_kernels::simd::level().name(),
            threads,
        }
    }
}

/// What [`infer::run`] and [`train::run`] return: a line of text (its [`fmt::Display`]), the
/// `anchordist.bench/1` document (`docs/schemas/bench-1.json`) and a table of the layers.
pub trait Report: fmt::Display {
    /// The `anchordist.bench/1` document.
    fn to_json(&self) -> serde_json::Value;

    /// Each layer's times and share.
    fn layer_table(&self) -> Table;
}

/// A Markdown table: a header and rows of cells, one line each. An empty cell is written as
/// `| |`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Table {
    /// The columns' names.
    pub header: Vec<String>,
    /// The rows, each as many cells as the header.
    pub rows: Vec<Vec<String>>,
}

impl Table {
    /// A table of these columns and no rows.
    pub fn new(header: &[&str]) -> Self {
        Table {
            header: header.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    /// Adds a row.
    pub fn push(&mut self, row: Vec<String>) {
        self.rows.push(row);
    }
}

impl fmt::Display for Table {
    /// The header, its `|---|` line and every row, each line ending in a newline.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let line = |f: &mut fmt::Formatter<'_>, cells: &[String]| {
            write!(f, "|")?;
            for cell in cells {
                if cell.is_empty() {
                    write!(f, " |")?;
                } else {
                    write!(f, " {cell} |")?;
                }
            }
            writeln!(f)
        };
        line(f, &self.header)?;
        writeln!(f, "|{}", "---|".repeat(self.header.len()))?;
        for row in &self.rows {
            line(f, row)?;
        }
        Ok(())
    }
}

/// `part` as a percentage of `whole`: a share of a sum, or a rate against a peak.
pub fn percent(part: f64, whole: f64) -> f64 {
    100.0 * part / whole
}

/// The median of `values` (the upper one of an even count). Panics on no values: every
/// benchmark times at least one run.
fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// The head `bench` decodes and trains with: k anchors 10 m apart; the priors only set scales.
pub fn bench_head(k: usize) -> HeadConfig {
    HeadConfig::anchor_distance(
        DistanceFormat::Squared,
        (1..=k).map(|i| 10.0 * i as f64).collect(),
        (1..=k).map(|i| [0.3 / i as f64, 0.4 / i as f64]).collect(),
        vec!["Car".into()],
    )
}

/// Refuses an input at which one inference of `net` needs more than a model may use (the
/// limit every model is held to), before anything in proportion to it is allocated.
pub fn check_inference_memory(net: &Network, input: Shape) -> Result<(), BenchError> {
    let memory = net.spec().inference_memory(input)?;
    match memory.excess() {
        Some(excess) => Err(BenchError::InferenceMemory {
            width: input[3],
            height: input[2],
            excess,
        }),
        None => Ok(()),
    }
}

/// The largest difference of `output` from `reference` over `reference`'s largest absolute
/// value: how far a fast path's output is from im2col's.
fn max_rel_difference(output: &[f32], reference: &[f32]) -> f32 {
    let scale = reference
        .iter()
        .fold(0.0f32, |a, v| a.max(v.abs()))
        .max(1e-30);
    output
        .iter()
        .zip(reference)
        .fold(0.0f32, |a, (p, q)| a.max((p - q).abs()))
        / scale
}

/// Median times of `works`, after one warm-up call each, called in turn (one of each per
/// round) for at least 3 rounds and `seconds` per work: on a shared machine a slow spell then
/// falls on all of them alike, so that their ratios hold even when their times do not.
fn median_times(seconds: f64, works: &mut [&mut (dyn FnMut() + Send)]) -> Vec<Duration> {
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// darknet19 and the head at 1/8 width and 64x32: small enough to build in every test.
    pub(crate) fn tiny() -> NetworkOptions {
        NetworkOptions {
            width: 64,
            height: 32,
            mult: 0.125,
            k: 5,
        }
    }

    /// Asserts that `document` has exactly the keys that `docs/schemas/bench-1.json` requires
    /// of a document of this `kind`.
    pub(crate) fn assert_schema_keys(document: &serde_json::Value, kind: &str) {
        let schema: serde_json::Value =
            serde_json::from_str(include_str!("../../docs/schemas/bench-1.json")).unwrap();
        let mut required: Vec<&str> = schema["$defs"][kind]["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| k.as_str().unwrap())
            .collect();
        let mut keys: Vec<&str> = document
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        required.sort_unstable();
        keys.sort_unstable();
        assert_eq!(keys, required);
    }

    #[test]
    fn a_table_writes_its_header_separator_and_rows_with_empty_cells_bare() {
        let mut table = Table::new(&["layer", "what", "ms"]);
        table.push(vec!["0".into(), "conv".into(), "1.50".into()]);
        table.push(vec!["".into(), "loss".into(), "".into()]);
        assert_eq!(
            table.to_string(),
            "| layer | what | ms |\n|---|---|---|\n| 0 | conv | 1.50 |\n| | loss | |\n"
        );
    }

    #[test]
    fn medians_and_percentages() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 3.0);
        assert_eq!(median(vec![7.0]), 7.0);
        assert_eq!(percent(25.0, 200.0), 12.5);
    }

    #[test]
    fn the_bench_head_has_k_anchors_10_m_apart() {
        let head = bench_head(3);
        assert_eq!(head.anchor_distances, [10.0, 20.0, 30.0]);
        assert_eq!(head.prior_boxes.len(), 3);
    }

    #[test]
    fn an_input_over_the_inference_limit_is_refused_naming_its_size() {
        let options = NetworkOptions {
            mult: 0.125,
            ..NetworkOptions::default()
        };
        let net = options.network().unwrap();
        check_inference_memory(&net, [1, 3, 128, 416]).unwrap();
        let e = check_inference_memory(&net, [1, 3, 8192, 8192]).unwrap_err();
        assert!(
            matches!(
                e,
                BenchError::InferenceMemory {
                    width: 8192,
                    height: 8192,
                    ..
                }
            ),
            "{e:?}"
        );
        let message = e.to_string();
        assert!(
            message.starts_with("input 8192x8192: one inference needs"),
            "{message}"
        );
    }

    #[test]
    fn the_relative_difference_is_of_the_references_largest_value() {
        assert_eq!(
            max_rel_difference(&[1.0, -2.0, 3.5], &[1.0, -4.0, 3.0]),
            0.5
        );
        assert_eq!(max_rel_difference(&[0.0], &[0.0]), 0.0);
    }

    #[test]
    fn median_times_runs_each_work_at_least_four_times_in_turn() {
        let (mut a, mut b) = (0, 0);
        let times = median_times(0.0, &mut [&mut || a += 1, &mut || b += 1]);
        assert_eq!(times.len(), 2);
        assert_eq!((a, b), (4, 4));
    }
}
