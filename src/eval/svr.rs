//! The support-vector regression baseline of the publication (Gokce et al., 2015): an
//! epsilon-SVR with an RBF kernel that estimates an object's distance from its 2D box alone,
//! trained on the true boxes of a training split.
//!
//! **Features.** The box's width, height, aspect and centre, each measured in the camera's
//! normalised image coordinates (pixels divided by the focal length, the centre relative to
//! the principal point): these are the same for an image and any resized copy of it, so a model
//! fitted on full-size labels applies to the network's input, and they carry over between
//! cameras of other focal lengths. Width, height and aspect enter as logarithms. The features
//! are standardised (mean 0, standard deviation 1 over the fitting samples), the
//! standardisation stored with the model.
//!
//! **Target.** The object's camera depth z (the quantity the depth metrics compare and the
//! pinhole baseline estimates; the estimated 3D centre lies on the ray through the box centre
//! at that depth), regressed as `ln(z h / f_y)`: the log of the depth times the box's height
//! in normalised image coordinates, the height in metres that a pinhole camera would give the
//! object ([`TARGET`]). It is nearly constant (a car is about 1.5 m tall whatever its
//! distance), so the kernel expansion models only how the effective height varies with the
//! box's shape and position (truncation, occlusion, aspect) and does not have to bend a `1 / h`
//! curve; a box smaller or larger than any seen in training still gets the pinhole answer of
//! the height learned for its neighbours, where an RBF expansion of z or ln z falls back to a
//! constant depth far from its support vectors (on KITTI's held-out training frames, within
//! the training range, ln z and this target reach the same AbsRel to 0.001); and the
//! logarithm makes the epsilon tube and the linear loss beyond it relative errors, as AbsRel
//! measures them, where fitting z itself would let the far objects, whose errors are metres,
//! dominate the fit of the many near ones.
//!
//! **Solver.** Sequential minimal optimisation of the dual in LIBSVM's form (Chang and Lin),
//! with the second-order working-set selection of Fan, Chen and Lin (2005, WSS2), without
//! shrinking; deterministic. The kernel matrix is held whole, so a fit uses at most
//! [`MAX_FIT_SAMPLES`] samples, drawn by seed (72 MB of kernel at that size), and each fit of
//! the grid at most [`MAX_GRID_SAMPLES`].
//!
//! **Hyper-parameters.** C, gamma and epsilon are chosen on a grid ([`GRID_C`], [`GRID_GAMMA`],
//! [`GRID_EPSILON`]) by the AbsRel of the depth on a held-out fifth of the training split's
//! frames (drawn by seed); the chosen point is then fitted again on all the training split's
//! samples (up to the cap) and stored with its grid in a versioned JSON file.

use std::io::Read as _;
use std::path::{Path, PathBuf};

use crate::boxes::{BBox, ObjectClass};
use crate::camera::Intrinsics;
use crate::data::dataset::{BadFrames, Dataset};
use crate::data::kitti::DataError;
use crate::rng::Rng;
use crate::Threads;
use rayon::prelude::*;

/// Features per box.
pub const FEATURES: usize = 5;

/// The features' names, in order, as the model file lists them.
pub const FEATURE_NAMES: [&str; FEATURES] = [
    "log_width",
    "log_height",
    "log_aspect",
    "centre_x",
    "centre_y",
];

/// The most samples the final fit uses: its kernel matrix holds their square in f64.
pub const MAX_FIT_SAMPLES: usize = 3000;

/// The most samples each fit of the hyper-parameter grid uses.
pub const MAX_GRID_SAMPLES: usize = 1500;

/// The most support vectors a model file may hold.
pub const MAX_SUPPORT_VECTORS: usize = 100_000;

/// The largest model file read, bytes: [`MAX_SUPPORT_VECTORS`] of them take about 11 MB.
pub const MAX_FILE_BYTES: u64 = 16 << 20;

/// The fraction of the training split's frames held out to choose the hyper-parameters.
pub const HELD_OUT_FRACTION: f64 = 0.2;

/// The box constraints C of the grid: larger ones fit KITTI's boxes only a little better for
/// many times SMO's iterations (BENCHMARKS.md, "SVR baseline").
pub const GRID_C: [f64; 3] = [1.0, 3.0, 10.0];

/// The RBF widths gamma of the grid (on standardised features; 1 / FEATURES = 0.2 is
/// LIBSVM's default).
pub const GRID_GAMMA: [f64; 3] = [0.05, 0.2, 1.0];

/// The tube half-widths epsilon of the grid, in the target's log units (about 1% and 5% of
/// the depth).
pub const GRID_EPSILON: [f64; 2] = [0.01, 0.05];

/// The `format` field of a model file.
pub const FILE_FORMAT: &str = "anchordist-svr";

/// The `version` field this build writes and reads.
pub const FILE_VERSION: u32 = 1;

/// The regressed quantity, as the model file names it: `ln(z h / f_y)`, the log of the depth
/// times the box's height in normalised image coordinates (the module's doc).
pub const TARGET: &str = "log_depth_times_height";

/// The regression target of a sample of depth `depth` and features `features`.
fn target(depth: f64, features: &[f64; FEATURES]) -> f64 {
    depth.ln() + features[1]
}

/// The depth of a regressed `value` for a box of features `features` ([`target`]'s inverse).
fn depth_of(value: f64, features: &[f64; FEATURES]) -> f64 {
    (value - features[1]).exp()
}

/// The key of the SVR in evaluation reports.
pub const KEY: &str = "svr";

/// The row label of tables.
pub const LABEL: &str = "SVR (true box)";

/// The features of a box in the pixel coordinates of `camera`, unstandardised; `None` for a
/// box without width or height, or a camera without focal length.
pub fn box_features(camera: &Intrinsics, bbox: &BBox) -> Option<[f64; FEATURES]> {
    let width = (bbox.right - bbox.left) as f64 / camera.fx;
    let height = (bbox.bottom - bbox.top) as f64 / camera.fy;
    let u = (bbox.left as f64 + bbox.right as f64) / 2.0;
    let v = (bbox.top as f64 + bbox.bottom as f64) / 2.0;
    let features = [
        width.ln(),
        height.ln(),
        (width / height).ln(),
        (u - camera.cx) / camera.fx,
        (v - camera.cy) / camera.fy,
    ];
    (width > 0.0 && height > 0.0 && features.iter().all(|f| f.is_finite())).then_some(features)
}

/// The hyper-parameters of one fit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SvrParams {
    /// The box constraint: the weight of the tube's hinge loss against the flatness.
    pub c: f64,
    /// The RBF kernel's width: `K(a, b) = exp(-gamma |a - b|^2)`.
    pub gamma: f64,
    /// The tube's half-width: errors up to it cost nothing.
    pub epsilon: f64,
}

/// Stopping tolerance of the solver on the maximal KKT violation (LIBSVM's default).
pub const TOLERANCE: f64 = 1e-3;

/// The RBF kernel matrix of `x` (row-major, `n * n`).
fn kernel_matrix(x: &[[f64; FEATURES]], gamma: f64) -> Vec<f64> {
    let n = x.len();
    let mut k = vec![0.0; n * n];
    for i in 0..n {
        k[i * n + i] = 1.0;
        for j in 0..i {
            let value = rbf(&x[i], &x[j], gamma);
            k[i * n + j] = value;
            k[j * n + i] = value;
        }
    }
    k
}

fn rbf(a: &[f64; FEATURES], b: &[f64; FEATURES], gamma: f64) -> f64 {
    let d2: f64 = a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum();
    (-gamma * d2).exp()
}

/// A solved dual: the expansion `f(x) = sum_i beta_i K(x_i, x) + bias`.
#[derive(Debug, Clone, PartialEq)]
pub struct DualSolution {
    /// `beta_i = alpha_i^+ - alpha_i^-` per sample, in `[-C, C]`.
    pub beta: Vec<f64>,
    /// The bias of the expansion.
    pub bias: f64,
    /// Pair updates taken.
    pub iterations: usize,
    /// Whether the maximal KKT violation fell below the tolerance (else the iteration cap
    /// stopped it).
    pub converged: bool,
}

/// Solves the epsilon-SVR dual over the samples whose kernel matrix is `k` (`n * n`) and
/// targets `y` to the maximal-violation `tolerance`, by SMO with WSS2 (the module's doc).
///
/// The dual, over `2n` variables `alpha = (alpha^+, alpha^-)` with labels `s_t = +1, -1`:
/// minimise `1/2 alpha' Q alpha + p' alpha` subject to `s' alpha = 0`, `0 <= alpha <= C`, with
/// `Q_tu = s_t s_u K(t mod n, u mod n)` and `p = (epsilon - y, epsilon + y)`.
pub fn solve_dual(k: &[f64], y: &[f64], params: SvrParams, tolerance: f64) -> DualSolution {
    /// LIBSVM's floor on the curvature of a pair (for a kernel matrix that is not positive
    /// definite along it).
    const TAU: f64 = 1e-12;
    let n = y.len();
    debug_assert_eq!(k.len(), n * n);
    let l = 2 * n;
    let c = params.c;
    let sign = |t: usize| if t < n { 1.0 } else { -1.0 };
    let kernel = |t: usize, u: usize| k[(t % n) * n + u % n];
    let diagonal: Vec<f64> = (0..n).map(|i| k[i * n + i]).collect();
    let mut alpha = vec![0.0f64; l];
    let mut grad: Vec<f64> = (0..l)
        .map(|t| {
            if t < n {
                params.epsilon - y[t]
            } else {
                params.epsilon + y[t - n]
            }
        })
        .collect();
    let max_iterations = (100 * l).max(10_000_000);
    let mut iterations = 0;
    let mut converged = false;
    while iterations < max_iterations {
        // i: the most violating variable that may move up in s_t alpha_t (alpha^+ below C,
        // alpha^- above 0).
        let (mut g_max, mut i) = (f64::NEG_INFINITY, usize::MAX);
        for t in 0..n {
            if alpha[t] < c && -grad[t] >= g_max {
                g_max = -grad[t];
                i = t;
            }
        }
        for t in n..l {
            if alpha[t] > 0.0 && grad[t] >= g_max {
                g_max = grad[t];
                i = t;
            }
        }
        if i == usize::MAX {
            converged = true;
            break;
        }
        // j: of those that may move down, the one whose pair with i decreases the objective
        // the most to second order: -(grad_diff^2) / (K_ii + K_tt - 2 s_i s_t K_it).
        let (row, s_i, k_ii) = (&k[(i % n) * n..][..n], sign(i), diagonal[i % n]);
        let (mut g_max2, mut j, mut best) = (f64::NEG_INFINITY, usize::MAX, f64::INFINITY);
        let mut consider = |t: usize, value: f64, s_t_k: f64, k_tt: f64| {
            g_max2 = g_max2.max(value);
            let grad_diff = g_max + value;
            if grad_diff > 0.0 {
                let quad = k_ii + k_tt - 2.0 * s_i * s_t_k;
                let decrease = -grad_diff * grad_diff / if quad > 0.0 { quad } else { TAU };
                if decrease <= best {
                    best = decrease;
                    j = t;
                }
            }
        };
        for t in 0..n {
            if alpha[t] > 0.0 {
                consider(t, grad[t], row[t], diagonal[t]);
            }
        }
        for t in n..l {
            if alpha[t] < c {
                consider(t, -grad[t], -row[t - n], diagonal[t - n]);
            }
        }
        if g_max + g_max2 < tolerance || j == usize::MAX {
            converged = true;
            break;
        }
        iterations += 1;
        let (old_i, old_j) = (alpha[i], alpha[j]);
        let q_ij = sign(i) * sign(j) * kernel(i, j);
        let k_sum = diagonal[i % n] + diagonal[j % n];
        if sign(i) != sign(j) {
            let quad = (k_sum + 2.0 * q_ij).max(TAU);
            let delta = (-grad[i] - grad[j]) / quad;
            let diff = alpha[i] - alpha[j];
            alpha[i] += delta;
            alpha[j] += delta;
            if diff > 0.0 {
                if alpha[j] < 0.0 {
                    alpha[j] = 0.0;
                    alpha[i] = diff;
                }
            } else if alpha[i] < 0.0 {
                alpha[i] = 0.0;
                alpha[j] = -diff;
            }
            if diff > 0.0 {
                if alpha[i] > c {
                    alpha[i] = c;
                    alpha[j] = c - diff;
                }
            } else if alpha[j] > c {
                alpha[j] = c;
                alpha[i] = c + diff;
            }
        } else {
            let quad = (k_sum - 2.0 * q_ij).max(TAU);
            let delta = (grad[i] - grad[j]) / quad;
            let sum = alpha[i] + alpha[j];
            alpha[i] -= delta;
            alpha[j] += delta;
            if sum > c {
                if alpha[i] > c {
                    alpha[i] = c;
                    alpha[j] = sum - c;
                }
            } else if alpha[j] < 0.0 {
                alpha[j] = 0.0;
                alpha[i] = sum;
            }
            if sum > c {
                if alpha[j] > c {
                    alpha[j] = c;
                    alpha[i] = sum - c;
                }
            } else if alpha[i] < 0.0 {
                alpha[i] = 0.0;
                alpha[j] = sum;
            }
        }
        let (d_i, d_j) = (alpha[i] - old_i, alpha[j] - old_j);
        let (row_i, row_j) = (&k[(i % n) * n..][..n], &k[(j % n) * n..][..n]);
        let (s_i, s_j) = (sign(i) * d_i, sign(j) * d_j);
        // grad_t += Q_ti d_i + Q_tj d_j, Q_tu = s_t s_u K.
        for t in 0..n {
            let change = row_i[t] * s_i + row_j[t] * s_j;
            grad[t] += change;
            grad[t + n] -= change;
        }
    }
    // The bias: the mean of s_t grad_t over free variables, else the middle of its bounds.
    let (mut upper, mut lower, mut free_sum, mut free) =
        (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0usize);
    for t in 0..l {
        let value = sign(t) * grad[t];
        let at_upper = alpha[t] >= c;
        let at_lower = alpha[t] <= 0.0;
        if (at_upper && t >= n) || (at_lower && t < n) {
            upper = upper.min(value);
        } else if at_upper || at_lower {
            lower = lower.max(value);
        } else {
            free += 1;
            free_sum += value;
        }
    }
    let rho = if free > 0 {
        free_sum / free as f64
    } else {
        (upper + lower) / 2.0
    };
    DualSolution {
        beta: (0..n).map(|i| alpha[i] - alpha[i + n]).collect(),
        bias: -rho,
        iterations,
        converged,
    }
}

/// A fitted SVR in standardised feature space.
#[derive(Debug, Clone, PartialEq)]
struct Expansion {
    support_vectors: Vec<[f64; FEATURES]>,
    coefficients: Vec<f64>,
    bias: f64,
    gamma: f64,
}

impl Expansion {
    fn of(x: &[[f64; FEATURES]], solution: &DualSolution, gamma: f64) -> Expansion {
        let (support_vectors, coefficients) = x
            .iter()
            .zip(&solution.beta)
            .filter(|(_, b)| **b != 0.0)
            .map(|(x, b)| (*x, *b))
            .unzip();
        Expansion {
            support_vectors,
            coefficients,
            bias: solution.bias,
            gamma,
        }
    }

    fn value(&self, x: &[f64; FEATURES]) -> f64 {
        self.support_vectors
            .iter()
            .zip(&self.coefficients)
            .map(|(v, b)| b * rbf(v, x, self.gamma))
            .sum::<f64>()
            + self.bias
    }
}

/// One training sample: a box's features, its true depth and the frame it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SvrSample {
    /// Unstandardised features ([`box_features`]).
    pub features: [f64; FEATURES],
    /// True camera depth z, metres (positive).
    pub depth: f64,
    /// Index of its frame among the dataset's frames (for the held-out split by frame).
    pub frame: usize,
}

/// One point of the hyper-parameter grid and its held-out error.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridPoint {
    /// The hyper-parameters.
    #[serde(flatten)]
    pub params: SvrParams,
    /// AbsRel of the depth on the held-out samples.
    pub held_out_abs_rel: f64,
}

/// How a model's hyper-parameters were chosen and what it was fitted on.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    /// Seed of the held-out split and the subsampling.
    pub seed: u64,
    /// Samples of the training split (before the cap).
    pub samples: usize,
    /// Of them, the samples of the held-out frames.
    pub held_out_samples: usize,
    /// Samples the final model was fitted on (at most [`MAX_FIT_SAMPLES`]).
    pub fit_samples: usize,
    /// Every grid point, in grid order; the first of the lowest error was chosen.
    pub grid: Vec<GridPoint>,
}

/// A fitted SVR baseline as its model file holds it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SvrModel {
    /// [`FILE_FORMAT`].
    pub format: String,
    /// [`FILE_VERSION`].
    pub version: u32,
    /// The classes it was fitted on and estimates (KITTI names).
    pub classes: Vec<String>,
    /// [`FEATURE_NAMES`].
    pub features: Vec<String>,
    /// Per feature, the mean subtracted before scaling.
    pub feature_mean: Vec<f64>,
    /// Per feature, the standard deviation divided by.
    pub feature_std: Vec<f64>,
    /// The regressed quantity: [`TARGET`].
    pub target: String,
    /// The chosen hyper-parameters.
    pub params: SvrParams,
    /// The expansion's bias (in the target's units).
    pub bias: f64,
    /// Support vectors, standardised features.
    pub support_vectors: Vec<Vec<f64>>,
    /// Their coefficients `alpha^+ - alpha^-`.
    pub coefficients: Vec<f64>,
    /// How it was fitted.
    pub selection: Selection,
}

/// What went wrong fitting or reading an SVR model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SvrError {
    /// Too few samples to fit and choose the hyper-parameters.
    #[error(
        "{samples} usable boxes in {frames} frames: the SVR needs at least 10 in at least 2 \
         frames (is the class filter right?)"
    )]
    TooFewSamples {
        /// Samples found.
        samples: usize,
        /// Frames they came from.
        frames: usize,
    },
    /// The model file could not be read.
    #[error("reading {}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        error: std::io::Error,
    },
    /// The file is larger than [`MAX_FILE_BYTES`].
    #[error("{}: {bytes} bytes is more than an SVR model file may be ({MAX_FILE_BYTES})", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size.
        bytes: u64,
    },
    /// The file is not JSON of the model's shape (serde names the field or the line).
    #[error("{}: not an SVR model file: {error}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        error: serde_json::Error,
    },
    /// A field holds a value the model cannot have.
    #[error("{}: field `{field}`: {problem}", path.display())]
    Field {
        /// The file.
        path: PathBuf,
        /// The field, e.g. `support_vectors[3][1]`.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// The model could not be encoded.
    #[error("encoding the SVR model: {0}")]
    Encode(serde_json::Error),
    /// The dataset could not be read.
    #[error(transparent)]
    Data(#[from] DataError),
}

/// Standardisation of the features: `(x - mean) / std`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Standardise {
    mean: [f64; FEATURES],
    std: [f64; FEATURES],
}

impl Standardise {
    /// Of `samples`; a constant feature keeps standard deviation 1.
    fn of(samples: &[SvrSample]) -> Standardise {
        let n = samples.len().max(1) as f64;
        let mean: [f64; FEATURES] =
            std::array::from_fn(|f| samples.iter().map(|s| s.features[f]).sum::<f64>() / n);
        let std = std::array::from_fn(|f| {
            let variance = samples
                .iter()
                .map(|s| (s.features[f] - mean[f]).powi(2))
                .sum::<f64>()
                / n;
            if variance.sqrt() > 1e-12 {
                variance.sqrt()
            } else {
                1.0
            }
        });
        Standardise { mean, std }
    }

    fn apply(&self, x: &[f64; FEATURES]) -> [f64; FEATURES] {
        std::array::from_fn(|f| (x[f] - self.mean[f]) / self.std[f])
    }
}

/// Samples prepared for fitting: standardised features and [`target`]s.
struct Problem {
    x: Vec<[f64; FEATURES]>,
    y: Vec<f64>,
}

impl Problem {
    fn of(samples: &[SvrSample], standardise: &Standardise) -> Problem {
        Problem {
            x: samples
                .iter()
                .map(|s| standardise.apply(&s.features))
                .collect(),
            y: samples
                .iter()
                .map(|s| target(s.depth, &s.features))
                .collect(),
        }
    }

    /// The expansions fitted with each of `params`, all of one `gamma` (one kernel matrix),
    /// in parallel on `threads` (each fit is the same on any thread).
    fn fit(&self, gamma: f64, params: &[SvrParams], threads: &Threads) -> Vec<Expansion> {
        let k = kernel_matrix(&self.x, gamma);
        threads.install(|| {
            params
                .par_iter()
                .map(|p| {
                    debug_assert_eq!(p.gamma, gamma);
                    let solution = solve_dual(&k, &self.y, *p, TOLERANCE);
                    Expansion::of(&self.x, &solution, gamma)
                })
                .collect()
        })
    }
}

/// AbsRel of the depths `expansion` estimates for `samples`.
fn abs_rel(expansion: &Expansion, standardise: &Standardise, samples: &[SvrSample]) -> f64 {
    let sum: f64 = samples
        .iter()
        .map(|s| {
            let value = expansion.value(&standardise.apply(&s.features));
            let estimate = depth_of(value, &s.features);
            (estimate - s.depth).abs() / s.depth
        })
        .sum();
    sum / samples.len().max(1) as f64
}

/// Shuffles `v` in place, deterministically from `rng` (Fisher-Yates).
fn shuffle<T>(v: &mut [T], rng: &mut Rng) {
    for i in (1..v.len()).rev() {
        v.swap(i, rng.below(i + 1));
    }
}

/// At most `max` of `samples`, drawn by `rng`, in their original order.
fn capped(samples: &[SvrSample], max: usize, rng: &mut Rng) -> Vec<SvrSample> {
    if samples.len() <= max {
        return samples.to_vec();
    }
    let mut index: Vec<usize> = (0..samples.len()).collect();
    shuffle(&mut index, rng);
    index.truncate(max);
    index.sort_unstable();
    index.into_iter().map(|i| samples[i]).collect()
}

impl SvrModel {
    /// Fits the SVR to `samples` of `classes`: chooses C, gamma and epsilon on the grid by the
    /// held-out AbsRel (a [`HELD_OUT_FRACTION`] of the frames, drawn by `seed`, at least one;
    /// each grid point fitted on up to [`MAX_GRID_SAMPLES`] of the others), then fits the
    /// chosen point on every sample (up to [`MAX_FIT_SAMPLES`], drawn by `seed`). The grid's
    /// fits run in parallel on `threads`; the model is the same for any thread count.
    pub fn fit(
        samples: &[SvrSample],
        classes: &[ObjectClass],
        seed: u64,
        threads: &Threads,
    ) -> Result<SvrModel, SvrError> {
        let mut frames: Vec<usize> = samples.iter().map(|s| s.frame).collect();
        frames.sort_unstable();
        frames.dedup();
        if samples.len() < 10 || frames.len() < 2 {
            return Err(SvrError::TooFewSamples {
                samples: samples.len(),
                frames: frames.len(),
            });
        }
        let mut rng = Rng::new(seed);
        shuffle(&mut frames, &mut rng);
        let held_frames =
            ((frames.len() as f64 * HELD_OUT_FRACTION).round() as usize).clamp(1, frames.len() - 1);
        let mut held = frames[..held_frames].to_vec();
        held.sort_unstable();
        let (held_out, fitting): (Vec<SvrSample>, Vec<SvrSample>) = samples
            .iter()
            .partition(|s| held.binary_search(&s.frame).is_ok());
        let fitting = capped(&fitting, MAX_GRID_SAMPLES, &mut rng);
        let standardise = Standardise::of(&fitting);
        let problem = Problem::of(&fitting, &standardise);
        let mut grid = Vec::new();
        for gamma in GRID_GAMMA {
            let points: Vec<SvrParams> = GRID_C
                .iter()
                .flat_map(|&c| {
                    GRID_EPSILON
                        .iter()
                        .map(move |&epsilon| SvrParams { c, gamma, epsilon })
                })
                .collect();
            for (params, expansion) in points.iter().zip(problem.fit(gamma, &points, threads)) {
                grid.push(GridPoint {
                    params: *params,
                    held_out_abs_rel: abs_rel(&expansion, &standardise, &held_out),
                });
            }
        }
        let best = *grid
            .iter()
            .min_by(|a, b| a.held_out_abs_rel.total_cmp(&b.held_out_abs_rel))
            .expect("a non-empty grid");
        let all = capped(samples, MAX_FIT_SAMPLES, &mut rng);
        let standardise = Standardise::of(&all);
        let expansion = Problem::of(&all, &standardise)
            .fit(best.params.gamma, &[best.params], threads)
            .pop()
            .expect("one fit");
        Ok(SvrModel {
            format: FILE_FORMAT.into(),
            version: FILE_VERSION,
            classes: classes.iter().map(|c| c.name().to_string()).collect(),
            features: FEATURE_NAMES.iter().map(|s| s.to_string()).collect(),
            feature_mean: standardise.mean.to_vec(),
            feature_std: standardise.std.to_vec(),
            target: TARGET.into(),
            params: best.params,
            bias: expansion.bias,
            support_vectors: expansion
                .support_vectors
                .iter()
                .map(|v| v.to_vec())
                .collect(),
            coefficients: expansion.coefficients,
            selection: Selection {
                seed,
                samples: samples.len(),
                held_out_samples: held_out.len(),
                fit_samples: all.len(),
                grid,
            },
        })
    }

    fn standardise(&self) -> Standardise {
        Standardise {
            mean: std::array::from_fn(|f| self.feature_mean[f]),
            std: std::array::from_fn(|f| self.feature_std[f]),
        }
    }

    /// The estimated depth of an object whose box, in the pixel coordinates of `camera`, is
    /// `bbox`; `None` for a box without width or height.
    pub fn depth(&self, camera: &Intrinsics, bbox: &BBox) -> Option<f64> {
        let features = box_features(camera, bbox)?;
        let x = self.standardise().apply(&features);
        let value: f64 = self
            .support_vectors
            .iter()
            .zip(&self.coefficients)
            .map(|(v, b)| {
                let d2: f64 = v.iter().zip(&x).map(|(p, q)| (p - q) * (p - q)).sum();
                b * (-self.params.gamma * d2).exp()
            })
            .sum::<f64>()
            + self.bias;
        Some(depth_of(value, &features)).filter(|d| d.is_finite() && *d > 0.0)
    }

    /// The estimated 3D centre (camera coordinates, y down): on the ray through the box
    /// centre at the estimated depth.
    pub fn centre(&self, camera: &Intrinsics, bbox: &BBox) -> Option<[f64; 3]> {
        let depth = self.depth(camera, bbox)?;
        let u = (bbox.left as f64 + bbox.right as f64) / 2.0;
        let v = (bbox.top as f64 + bbox.bottom as f64) / 2.0;
        Some([
            (u - camera.cx) * depth / camera.fx,
            (v - camera.cy) * depth / camera.fy,
            depth,
        ])
    }

    /// Whether the model estimates objects of `class`.
    pub fn estimates(&self, class: ObjectClass) -> bool {
        self.classes.iter().any(|c| c == class.name())
    }

    /// The model as its JSON file holds it.
    pub fn to_json(&self) -> Result<String, SvrError> {
        Ok(serde_json::to_string_pretty(self).map_err(SvrError::Encode)? + "\n")
    }

    /// Parses and checks a model file's bytes; errors name `path` and the field.
    pub fn from_json(bytes: &[u8], path: &Path) -> Result<SvrModel, SvrError> {
        let model: SvrModel = serde_json::from_slice(bytes).map_err(|error| SvrError::Json {
            path: path.to_path_buf(),
            error,
        })?;
        model.check().map_err(|(field, problem)| SvrError::Field {
            path: path.to_path_buf(),
            field,
            problem,
        })?;
        Ok(model)
    }

    /// Reads and checks a model file (at most [`MAX_FILE_BYTES`]).
    pub fn read(path: &Path) -> Result<SvrModel, SvrError> {
        let io = |error| SvrError::Io {
            path: path.to_path_buf(),
            error,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        let mut bytes = Vec::new();
        file.take(MAX_FILE_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(io)?;
        if bytes.len() as u64 > MAX_FILE_BYTES {
            return Err(SvrError::TooLarge {
                path: path.to_path_buf(),
                bytes: bytes.len() as u64,
            });
        }
        SvrModel::from_json(&bytes, path)
    }

    /// The first field that a usable model cannot hold, and why.
    fn check(&self) -> Result<(), (String, String)> {
        let fail = |field: &str, problem: String| Err((field.to_string(), problem));
        if self.format != FILE_FORMAT {
            return fail("format", format!("{:?}, not {FILE_FORMAT:?}", self.format));
        }
        if self.version != FILE_VERSION {
            return fail(
                "version",
                format!(
                    "{} is not a version this build reads ({FILE_VERSION})",
                    self.version
                ),
            );
        }
        if self.target != TARGET {
            return fail("target", format!("{:?}, not {TARGET:?}", self.target));
        }
        if self.features != FEATURE_NAMES {
            return fail(
                "features",
                format!("{:?}, not {FEATURE_NAMES:?}", self.features),
            );
        }
        if self.classes.is_empty() || self.classes.len() > 16 {
            return fail("classes", "give 1 to 16 class names".into());
        }
        for (i, c) in self.classes.iter().enumerate() {
            match ObjectClass::parse(c) {
                Some(class) if class != ObjectClass::DontCare && class.name() == c => {}
                _ => return fail(&format!("classes[{i}]"), format!("{c:?} is not a class")),
            }
        }
        for (name, values) in [
            ("feature_mean", &self.feature_mean),
            ("feature_std", &self.feature_std),
        ] {
            if values.len() != FEATURES {
                return fail(name, format!("{} values, not {FEATURES}", values.len()));
            }
            for (i, v) in values.iter().enumerate() {
                if !v.is_finite() || (name == "feature_std" && *v <= 0.0) {
                    return fail(&format!("{name}[{i}]"), format!("{v} is not usable"));
                }
            }
        }
        let p = &self.params;
        for (name, value, positive) in [
            ("params.c", p.c, true),
            ("params.gamma", p.gamma, true),
            ("params.epsilon", p.epsilon, false),
        ] {
            if !value.is_finite() || value < 0.0 || (positive && value == 0.0) {
                return fail(name, format!("{value} is not a usable value"));
            }
        }
        if !self.bias.is_finite() {
            return fail("bias", format!("{} is not finite", self.bias));
        }
        let n = self.support_vectors.len();
        if n > MAX_SUPPORT_VECTORS {
            return fail(
                "support_vectors",
                format!("{n} is more than the {MAX_SUPPORT_VECTORS} a model may hold"),
            );
        }
        if self.coefficients.len() != n {
            return fail(
                "coefficients",
                format!("{} values for {n} support vectors", self.coefficients.len()),
            );
        }
        for (i, v) in self.support_vectors.iter().enumerate() {
            if v.len() != FEATURES {
                return fail(
                    &format!("support_vectors[{i}]"),
                    format!("{} values, not {FEATURES}", v.len()),
                );
            }
            if let Some(f) = v.iter().position(|x| !x.is_finite()) {
                return fail(&format!("support_vectors[{i}][{f}]"), "not finite".into());
            }
        }
        for (i, b) in self.coefficients.iter().enumerate() {
            if !b.is_finite() || b.abs() > p.c * (1.0 + 1e-9) {
                return fail(
                    &format!("coefficients[{i}]"),
                    format!("{b} is not within [-C, C] (C = {})", p.c),
                );
            }
        }
        Ok(())
    }
}

/// The SVR fitted to the true boxes of `dataset`'s target classes with `seed`
/// ([`training_samples`], [`SvrModel::fit`]), and the frames skipped as bad; fails when more
/// than the fraction `max_bad_frames` of the frames are.
pub fn fit_dataset(
    dataset: &Dataset,
    seed: u64,
    max_bad_frames: f64,
    threads: &Threads,
) -> Result<(SvrModel, BadFrames), SvrError> {
    let (samples, bad) = training_samples(dataset)?;
    bad.check(dataset.frames().len(), max_bad_frames)?;
    let model = SvrModel::fit(&samples, &dataset.config().classes, seed, threads)?;
    Ok((model, bad))
}

/// Every usable object of `dataset`'s target classes as an SVR sample: its true box in the
/// pixels of its frame's camera (P2) and its depth; objects without a box or in front of the
/// camera's plane are left out. Frames whose labels or calibration do not read are skipped
/// under the dataset's bad-frame policy and returned.
pub fn training_samples(dataset: &Dataset) -> Result<(Vec<SvrSample>, BadFrames), SvrError> {
    let mut bad = BadFrames::default();
    let mut samples = Vec::new();
    for (frame, id) in dataset.frames().iter().enumerate() {
        let Some(labels) = dataset.policy(id, dataset.labels(id), &mut bad)? else {
            continue;
        };
        if labels.objects.is_empty() {
            continue;
        }
        let Some(calib) = dataset.policy(id, dataset.calib(id), &mut bad)? else {
            continue;
        };
        let camera = Intrinsics::from_projection(calib.p2());
        for o in &labels.objects {
            let depth = o.location[2] as f64;
            if let (Some(features), true) = (box_features(&camera, &o.bbox), depth > 0.0) {
                samples.push(SvrSample {
                    features,
                    depth,
                    frame,
                });
            }
        }
    }
    Ok((samples, bad))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact boxes of cars 1.5 m tall and 1.6-1.8 m wide at depths 5-60 m, laterally spread,
    /// standing on the ground 1.65 m below a KITTI-like camera, one per frame.
    fn pinhole_samples(n: usize, seed: u64) -> (Intrinsics, Vec<(BBox, f64)>) {
        let camera = Intrinsics {
            fx: 721.5,
            fy: 721.5,
            cx: 609.6,
            cy: 172.9,
        };
        let mut rng = Rng::new(seed);
        let boxes = (0..n)
            .map(|_| {
                let z = rng.range(5.0, 60.0);
                let x = rng.range(-8.0, 8.0);
                let width = rng.range(1.6, 1.8);
                let u = |x: f64| (camera.fx * x / z + camera.cx) as f32;
                let v = |y: f64| (camera.fy * y / z + camera.cy) as f32;
                let bbox = BBox {
                    left: u(x - width / 2.0),
                    right: u(x + width / 2.0),
                    top: v(1.65 - 1.5),
                    bottom: v(1.65),
                };
                (bbox, z)
            })
            .collect();
        (camera, boxes)
    }

    fn samples_of(camera: &Intrinsics, boxes: &[(BBox, f64)]) -> Vec<SvrSample> {
        boxes
            .iter()
            .enumerate()
            .map(|(frame, (b, z))| SvrSample {
                features: box_features(camera, b).unwrap(),
                depth: *z,
                frame,
            })
            .collect()
    }

    /// A depth that departs from the pinhole depth `z` of a box's height smoothly, by up to 20%.
    fn wavy(z: f64) -> f64 {
        z * (1.0 + 0.2 * (2.0 * z.ln()).sin())
    }

    /// Fits the SVR to the boxes of `pinhole_samples` with true depths `truth(z)` and returns
    /// its AbsRel on other boxes of the same kind.
    fn held_out_abs_rel(truth: impl Fn(f64) -> f64) -> (f64, SvrModel) {
        let (camera, train) = pinhole_samples(400, 1);
        let train: Vec<(BBox, f64)> = train.into_iter().map(|(b, z)| (b, truth(z))).collect();
        let model = SvrModel::fit(
            &samples_of(&camera, &train),
            &[ObjectClass::Car],
            0,
            &Threads::single(),
        )
        .unwrap();
        let (_, test) = pinhole_samples(300, 2);
        let abs_rel = test
            .iter()
            .map(|(b, z)| (model.depth(&camera, b).unwrap() - truth(*z)).abs() / truth(*z))
            .sum::<f64>()
            / test.len() as f64;
        (abs_rel, model)
    }

    #[test]
    fn recovers_smooth_functions_of_box_height_on_held_out_boxes() {
        // The pinhole depth of the box height, and one that departs from it smoothly.
        let functions: [(&str, &dyn Fn(f64) -> f64); 2] = [("pinhole", &|z| z), ("wavy", &wavy)];
        for (name, truth) in functions {
            let (abs_rel, model) = held_out_abs_rel(truth);
            assert!(
                abs_rel < 0.02,
                "{name}: AbsRel {abs_rel}: {:?}",
                model.params
            );
            assert_eq!(model.selection.grid.len(), 18);
            assert!(model.support_vectors.len() <= 400);
        }
    }

    /// The features of a box and of the same box in an image resized by 1/3 horizontally and
    /// 1/2 vertically are the same.
    #[test]
    fn features_ignore_resizing() {
        let (camera, boxes) = pinhole_samples(5, 3);
        let (sx, sy) = (1.0 / 3.0, 0.5);
        let scaled = camera.scaled(sx, sy);
        let s = |u: f32, k: f64| crate::camera::scale_coordinate(u as f64, k) as f32;
        for (b, _) in boxes {
            let resized = BBox {
                left: s(b.left, sx),
                right: s(b.right, sx),
                top: s(b.top, sy),
                bottom: s(b.bottom, sy),
            };
            let (a, r) = (
                box_features(&camera, &b).unwrap(),
                box_features(&scaled, &resized).unwrap(),
            );
            for f in 0..FEATURES {
                assert!((a[f] - r[f]).abs() < 1e-5, "{a:?} {r:?}");
            }
        }
        let flat = BBox {
            left: 0.0,
            right: 10.0,
            top: 5.0,
            bottom: 5.0,
        };
        assert_eq!(box_features(&camera, &flat), None);
    }

    /// A small problem with noisy targets: the solver's answer meets the KKT conditions of
    /// epsilon-SVR (in regression terms, within the tolerance) and its duality gap is nearly 0.
    #[test]
    fn the_dual_solution_meets_the_kkt_conditions_and_closes_the_duality_gap() {
        let mut rng = Rng::new(7);
        let n = 60;
        let x: Vec<[f64; FEATURES]> = (0..n)
            .map(|_| std::array::from_fn(|_| rng.range(-2.0, 2.0)))
            .collect();
        let y: Vec<f64> = x
            .iter()
            .map(|x| (x[0] * 1.3).sin() + 0.5 * x[1] + 0.2 * rng.normal())
            .collect();
        for params in [
            SvrParams {
                c: 1.0,
                gamma: 0.3,
                epsilon: 0.1,
            },
            SvrParams {
                c: 50.0,
                gamma: 1.0,
                epsilon: 0.02,
            },
        ] {
            let tolerance = 1e-6;
            let k = kernel_matrix(&x, params.gamma);
            let s = solve_dual(&k, &y, params, tolerance);
            assert!(s.converged, "{params:?}");
            let f: Vec<f64> = (0..n)
                .map(|i| (0..n).map(|j| s.beta[j] * k[i * n + j]).sum::<f64>() + s.bias)
                .collect();
            let (c, eps, tol) = (params.c, params.epsilon, 2.0 * tolerance);
            let mut bounded = 0;
            for i in 0..n {
                let (b, r) = (s.beta[i], f[i] - y[i]);
                assert!(b.abs() <= c + 1e-12, "{b}");
                if b == 0.0 {
                    assert!(r.abs() <= eps + tol, "sample {i}: beta 0, residual {r}");
                } else if b > 0.0 && b < c {
                    assert!((r + eps).abs() <= tol, "sample {i}: beta {b}, residual {r}");
                } else if b < 0.0 && b > -c {
                    assert!((r - eps).abs() <= tol, "sample {i}: beta {b}, residual {r}");
                } else if b >= c {
                    bounded += 1;
                    assert!(r <= -eps + tol, "sample {i}: beta C, residual {r}");
                } else {
                    bounded += 1;
                    assert!(r >= eps - tol, "sample {i}: beta -C, residual {r}");
                }
            }
            assert!(s.beta.iter().sum::<f64>().abs() < 1e-9);
            // Primal 1/2 |w|^2 + C sum of tube losses against the dual's maximum.
            let w2: f64 = (0..n)
                .map(|i| {
                    (0..n)
                        .map(|j| s.beta[i] * s.beta[j] * k[i * n + j])
                        .sum::<f64>()
                })
                .sum();
            let primal = 0.5 * w2
                + c * (0..n)
                    .map(|i| ((f[i] - y[i]).abs() - eps).max(0.0))
                    .sum::<f64>();
            let dual = -0.5 * w2 - eps * s.beta.iter().map(|b| b.abs()).sum::<f64>()
                + s.beta.iter().zip(&y).map(|(b, y)| b * y).sum::<f64>();
            assert!(
                primal - dual >= -1e-9 && primal - dual < 1e-4 * primal.abs().max(1.0),
                "{params:?}: primal {primal} dual {dual} ({bounded} at the bound)"
            );
        }
    }

    /// A problem of two samples whose optimum is known in closed form: targets 0 and 2 at
    /// orthogonal points (K = I) with a large C. The flattest expansion within the tube has
    /// beta = (-0.75, 0.75) and bias 1 for epsilon 0.25, putting both on the tube's edges:
    /// f = (0.25, 1.75).
    #[test]
    fn two_samples_sit_on_the_tube_edges() {
        let k = vec![1.0, 0.0, 0.0, 1.0];
        let y = [0.0, 2.0];
        let params = SvrParams {
            c: 100.0,
            gamma: 1.0,
            epsilon: 0.25,
        };
        let s = solve_dual(&k, &y, params, 1e-9);
        let f = [s.beta[0] + s.bias, s.beta[1] + s.bias];
        assert!(
            (f[0] - 0.25).abs() < 1e-6 && (f[1] - 1.75).abs() < 1e-6,
            "{s:?}"
        );
        assert!((s.beta[0] + 0.75).abs() < 1e-6 && (s.beta[1] - 0.75).abs() < 1e-6);
    }

    fn small_model() -> SvrModel {
        let (camera, train) = pinhole_samples(60, 4);
        let train: Vec<(BBox, f64)> = train.into_iter().map(|(b, z)| (b, wavy(z))).collect();
        SvrModel::fit(
            &samples_of(&camera, &train),
            &[ObjectClass::Car],
            5,
            &Threads::single(),
        )
        .unwrap()
    }

    #[test]
    fn the_fit_is_the_same_on_any_thread_count() {
        let (camera, train) = pinhole_samples(60, 4);
        let train: Vec<(BBox, f64)> = train.into_iter().map(|(b, z)| (b, wavy(z))).collect();
        let threads = Threads::new(Some(3)).unwrap();
        let model = SvrModel::fit(
            &samples_of(&camera, &train),
            &[ObjectClass::Car],
            5,
            &threads,
        );
        assert_eq!(model.unwrap(), small_model());
    }

    #[test]
    fn the_model_file_round_trips() {
        let model = small_model();
        let text = model.to_json().unwrap();
        let back = SvrModel::from_json(text.as_bytes(), Path::new("svr.json")).unwrap();
        assert_eq!(back, model);
    }

    #[test]
    fn broken_model_files_are_refused_naming_the_field() {
        let model = small_model();
        let good: serde_json::Value = serde_json::from_str(&model.to_json().unwrap()).unwrap();
        type Break = Box<dyn Fn(&mut serde_json::Value)>;
        let cases: Vec<(&str, Break)> = vec![
            ("format", Box::new(|v| v["format"] = "other".into())),
            ("version", Box::new(|v| v["version"] = 2.into())),
            ("classes[0]", Box::new(|v| v["classes"][0] = "Boat".into())),
            (
                "feature_std[2]",
                Box::new(|v| v["feature_std"][2] = 0.0.into()),
            ),
            (
                "feature_mean",
                Box::new(|v| v["feature_mean"] = serde_json::json!([1.0])),
            ),
            (
                "params.gamma",
                Box::new(|v| v["params"]["gamma"] = (-1.0).into()),
            ),
            (
                "support_vectors[0]",
                Box::new(|v| v["support_vectors"][0] = serde_json::json!([1.0, 2.0])),
            ),
            (
                "coefficients",
                Box::new(|v| {
                    v["coefficients"].as_array_mut().unwrap().pop();
                }),
            ),
            (
                "coefficients[0]",
                Box::new(|v| v["coefficients"][0] = 1e9.into()),
            ),
            (
                "gamma",
                Box::new(|v| {
                    v["params"].as_object_mut().unwrap().remove("gamma");
                }),
            ),
            ("surprise", Box::new(|v| v["surprise"] = 1.into())),
        ];
        for (field, break_it) in cases {
            let mut v = good.clone();
            break_it(&mut v);
            let e = SvrModel::from_json(v.to_string().as_bytes(), Path::new("m/svr.json"))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("m/svr.json") && e.contains(field),
                "{field}: {e}"
            );
        }
        for bytes in [
            &b""[..],
            b"{",
            b"[1, 2]",
            b"\xff\xfe",
            b"{\"format\": 1e999}",
        ] {
            let e = SvrModel::from_json(bytes, Path::new("svr.json")).unwrap_err();
            assert!(e.to_string().contains("svr.json"), "{e}");
        }
    }

    #[test]
    fn missing_and_oversized_files_are_refused_naming_them() {
        let dir = std::env::temp_dir().join(format!("anchordist-svr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.json");
        let e = SvrModel::read(&missing).unwrap_err().to_string();
        assert!(e.contains("missing.json"), "{e}");
        let big = dir.join("big.json");
        let file = std::fs::File::create(&big).unwrap();
        file.set_len(MAX_FILE_BYTES + 1).unwrap();
        let e = SvrModel::read(&big).unwrap_err();
        assert!(
            matches!(e, SvrError::TooLarge { .. }) && e.to_string().contains("big.json"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn too_few_samples_are_refused() {
        let (camera, boxes) = pinhole_samples(5, 6);
        let e = SvrModel::fit(
            &samples_of(&camera, &boxes),
            &[ObjectClass::Car],
            0,
            &Threads::single(),
        )
        .unwrap_err();
        assert!(
            matches!(e, SvrError::TooFewSamples { samples: 5, .. }),
            "{e}"
        );
    }
}
