//! The kernels at a network's shapes against the machine's fp32 FMA peak measured in the same
//! run: for every distinct convolution of darknet19 and the head, the GEMM of im2col's path,
//! the forward of each path (im2col, direct, Winograd) and training's backward
//! ([`KernelBench::conv_table`]); the GEMM alone, faer's against ours, at the 640x192
//! network's shapes ([`KernelBench::wide_table`]); and Winograd's narrow products against the
//! packed ones at few columns ([`KernelBench::narrow_table`]).
//!
//! The works compared in a row are timed in turn, round after round, so that a slow spell of
//! a shared machine falls on all of them alike and their ratios hold when their times do not.

use super::{check_inference_memory, max_rel_difference, median_times, percent, BenchError};
use super::{NetworkOptions, Table};
use crate::network::Network;
use crate::tensor::{Shape, ShapeError};
use crate::Threads;
use ::anchordist_kernels::aligned::AlignedVec;
use ::anchordist_kernels::gemm::{self, MatView};
use ::anchordist_kernels::im2col::ConvGeometry;
use ::anchordist_kernels::narrow::{self, NarrowMatrix};
use ::anchordist_kernels::packed::{self, PackedMatrix};
use ::anchordist_kernels::peak::VectorIsa;
use ::anchordist_kernels::simd::Level;
use ::anchordist_kernels::{conv, direct, winograd, Par};
use rayon::prelude::*;
use std::fmt;
use std::time::Duration;

/// The input of [`KernelBench::wide_table`]'s network: the kit's other GEMM table, with more
/// columns at the deep layers.
pub const WIDE_INPUT: Shape = [1, 3, 192, 640];

/// What [`KernelBench::wide_table`] times, printed before it is timed.
pub const WIDE_INTRO: &str = "GEMM alone at the 640x192 network's distinct im2col shapes (M >= 256, K >= 1152 are the large ones): faer's (training's) and ours with the weights packed once (inference's):";

/// The channels (and rows and columns) of [`KernelBench::narrow_table`]'s products.
pub const NARROW_SIDE: usize = 1024;

/// The products of one row of [`KernelBench::narrow_table`], F(2x2)'s 16 for one layer.
pub const NARROW_PRODUCTS: usize = 16;

/// The columns of [`KernelBench::narrow_table`]'s rows.
pub const NARROW_COLUMNS: [usize; 7] = [8, 14, 16, 20, 24, 28, 32];

/// What [`KernelBench`] times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelOptions {
    /// Input width of the network whose layers are timed.
    pub width: usize,
    /// Input height.
    pub height: usize,
    /// Width multiplier of the network.
    pub mult: f32,
    /// Seconds spent timing each work of a row (at least 3 repetitions).
    pub seconds: f64,
}

impl Default for KernelOptions {
    fn default() -> Self {
        KernelOptions {
            width: 416,
            height: 128,
            mult: 1.0,
            seconds: 0.3,
        }
    }
}

/// A convolution of the network, the first of its geometry and filters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DistinctLayer {
    /// Its layer index in the network.
    pub index: usize,
    /// Its geometry for one image.
    pub geometry: ConvGeometry,
    /// Its filters (the GEMM's M).
    pub filters: usize,
}

impl DistinctLayer {
    /// The GEMM of im2col's path: M (filters), K (column rows) and N (column columns).
    pub fn mkn(&self) -> (usize, usize, usize) {
        let g = &self.geometry;
        (self.filters, g.col_rows(), g.col_cols())
    }

    /// Training's backward of one image through this convolution, as the benchmarks time it:
    /// the gradients `dx` and `dw` from the input `x`, the weights `w` and `dy` (no bias
    /// gradient), `workspace` at least [`conv::backward_workspace_len`] for one image.
    pub fn backward_one_image(
        &self,
        par: Par,
        (x, w, dy): (&[f32], &[f32], &[f32]),
        (dx, dw): (&mut [f32], &mut [f32]),
        workspace: &mut [f32],
    ) {
        let (g, m) = (&self.geometry, self.filters);
        conv::backward(par, g, 1, m, x, w, dy, Some(dx), dw, None, workspace)
    }
}

/// The network's distinct convolutions at `input`, in order.
pub fn distinct_layers(net: &Network, input: Shape) -> Result<Vec<DistinctLayer>, ShapeError> {
    let mut layers: Vec<DistinctLayer> = Vec::new();
    for (index, geometry, filters) in net.conv_geometries(input)? {
        if !layers
            .iter()
            .any(|l| l.geometry == geometry && l.filters == filters)
        {
            layers.push(DistinctLayer {
                index,
                geometry,
                filters,
            });
        }
    }
    Ok(layers)
}

/// The benchmark of one network's kernels: the network, its distinct convolutions and the
/// FMA peak measured before any of them is timed. Its [`fmt::Display`] says what the tables
/// time.
pub struct KernelBench<'t> {
    options: KernelOptions,
    threads: &'t Threads,
    net: Network,
    isa: VectorIsa,
    /// The FMA peak before the first table, in GFLOP/s.
    pub peak: f64,
    /// The network's distinct convolutions.
    pub layers: Vec<DistinctLayer>,
}

/// A row of [`ConvTable`]: one layer's median times.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvRow {
    /// The layer.
    pub layer: DistinctLayer,
    /// im2col's GEMM alone.
    pub gemm: Duration,
    /// im2col's forward (the GEMM reading its columns from the image where our kernel runs).
    pub forward: Duration,
    /// The direct convolution, where it applies.
    pub direct: Option<Duration>,
    /// Winograd, where it applies.
    pub winograd: Option<WinogradTime>,
    /// Training's backward (input and weight gradients).
    pub backward: Duration,
}

/// Winograd's forward of a layer, in the variant inference takes at its size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WinogradTime {
    /// Its median time.
    pub time: Duration,
    /// The variant's output tile, rows and columns (e.g. `(4, 4)` for F(4x4)).
    pub tile: (usize, usize),
    /// Its output's largest difference from im2col's over im2col's largest absolute value.
    pub max_rel_error: f32,
}

/// [`KernelBench::conv_table`]'s rows and the peaks around them. Its [`fmt::Display`] writes
/// the peak after, the table (percentages of the larger peak) and the sums of the times.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvTable {
    /// One row per distinct convolution.
    pub rows: Vec<ConvRow>,
    /// The FMA peak measured before the rows, in GFLOP/s.
    pub peak_before: f64,
    /// And after them.
    pub peak_after: f64,
}

/// A row of [`WideTable`]: one GEMM shape's median times.
#[derive(Debug, Clone, PartialEq)]
pub struct WideRow {
    /// The first layer of the shape.
    pub index: usize,
    /// M, K and N.
    pub mkn: (usize, usize, usize),
    /// faer's GEMM (training's).
    pub faer: Duration,
    /// Ours with the weights packed once (inference's), where our kernel runs at this SIMD
    /// level.
    pub ours: Option<Duration>,
}

/// [`KernelBench::wide_table`]'s rows and the peaks around them.
#[derive(Debug, Clone, PartialEq)]
pub struct WideTable {
    /// One row per distinct GEMM shape.
    pub rows: Vec<WideRow>,
    /// The FMA peak measured before the rows, in GFLOP/s.
    pub peak_before: f64,
    /// And after them.
    pub peak_after: f64,
}

/// A row of [`NarrowTable`]: the median times of [`NARROW_PRODUCTS`] products at N columns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NarrowRow {
    /// N.
    pub columns: usize,
    /// The packed products.
    pub packed: Duration,
    /// The narrow products, f32 weights.
    pub narrow_f32: Duration,
    /// The narrow products, f16 weights, where they could be halved.
    pub narrow_f16: Option<Duration>,
}

/// [`KernelBench::narrow_table`]'s rows.
#[derive(Debug, Clone, PartialEq)]
pub struct NarrowTable {
    /// The SIMD level they ran at.
    pub level: Level,
    /// One row per N of [`NARROW_COLUMNS`].
    pub rows: Vec<NarrowRow>,
}

/// Deterministic values in [-1, 1], on a cache line as the engine's tensors are.
fn pseudo_random(len: usize, seed: u32) -> AlignedVec {
    let mut values = AlignedVec::zeros(len);
    for (i, v) in (0u32..).zip(values.iter_mut()) {
        *v = ((i.wrapping_mul(2_654_435_761) ^ seed) % 2001) as f32 / 1000.0 - 1.0;
    }
    values
}

/// GFLOP/s of `flops` done in `t`.
fn gflops(flops: f64, t: Duration) -> f64 {
    flops / t.as_secs_f64() / 1e9
}

impl<'t> KernelBench<'t> {
    /// Builds the network and finds its distinct convolutions, refusing an input at which one
    /// inference would need more memory than a model may use, then measures the FMA peak.
    pub fn new(options: &KernelOptions, threads: &'t Threads) -> Result<Self, BenchError> {
        let net = NetworkOptions {
            width: options.width,
            height: options.height,
            mult: options.mult,
            ..NetworkOptions::default()
        }
        .network()?;
        let input = [1, 3, options.height, options.width];
        check_inference_memory(&net, input)?;
        let layers = distinct_layers(&net, input)?;
        let (isa, peak) = ::anchordist_kernels::peak::fma_peak_gflops(threads.count());
        Ok(KernelBench {
            options: *options,
            threads,
            net,
            isa,
            peak,
            layers,
        })
    }

    fn median_times(&self, works: &mut [&mut (dyn FnMut() + Send)]) -> Vec<Duration> {
        self.threads
            .install(|| median_times(self.options.seconds, works))
    }

    /// Times every distinct convolution's GEMM, forward paths and backward, then measures the
    /// peak again.
    pub fn conv_table(&self) -> Result<ConvTable, BenchError> {
        let rows = self
            .layers
            .iter()
            .map(|layer| self.conv_row(layer))
            .collect::<Result<_, _>>()?;
        let (_, peak_after) = ::anchordist_kernels::peak::fma_peak_gflops(self.threads.count());
        Ok(ConvTable {
            rows,
            peak_before: self.peak,
            peak_after,
        })
    }

    fn conv_row(&self, layer: &DistinctLayer) -> Result<ConvRow, BenchError> {
        let par = self.threads.par();
        let g = &layer.geometry;
        let (m, k, n) = layer.mkn();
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
        // Inference's product and forward: weights packed once where our kernel runs.
        let packed_w = packed::available().then(|| PackedMatrix::pack(MatView::dense(&w, m, k)));
        let winograd_u = winograd::applies(g)
            .then(|| winograd::TransformedWeights::new(&w, m, g.channels, g.height, g.width))
            .transpose()
            .map_err(|source| BenchError::Winograd {
                layer: format!("L{}", layer.index),
                source,
            })?;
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
        let mut backward =
            || layer.backward_one_image(par, (&x, &w, &dy), (&mut dx, &mut dw), &mut bwd_workspace);
        // The forward's works in turn, with nothing between their products but their
        // outputs written, as in inference. The backward, which writes an input and a weight
        // gradient, is timed after them: in turn with them, its write-backs take the bandwidth
        // the GEMM streams its weights with.
        let times = self.median_times(&mut [
            &mut gemm_alone,
            &mut forward,
            &mut direct_forward,
            &mut winograd_forward,
        ]);
        let [gemm, forward, direct, winograd] = times[..] else {
            unreachable!("four works timed")
        };
        let backward = self.median_times(&mut [&mut backward])[0];
        let winograd = winograd_u.is_some().then(|| WinogradTime {
            time: winograd,
            tile: variant.output_tile(),
            max_rel_error: max_rel_difference(&y_winograd, &y_fwd),
        });
        Ok(ConvRow {
            layer: *layer,
            gemm,
            forward,
            direct: direct_suits.then_some(direct),
            winograd,
            backward,
        })
    }

    /// Times the GEMM alone, faer's and ours, at the distinct shapes of the network at
    /// [`WIDE_INPUT`], then measures the peak again; `peak_before` is the peak measured last.
    pub fn wide_table(&self, peak_before: f64) -> Result<WideTable, BenchError> {
        let par = self.threads.par();
        let mut rows = Vec::new();
        for layer in distinct_layers(&self.net, WIDE_INPUT)? {
            let (m, k, n) = layer.mkn();
            if rows.iter().any(|r: &WideRow| r.mkn == (m, k, n)) {
                continue;
            }
            let (w, col, mut y) = (
                pseudo_random(m * k, 2),
                pseudo_random(k * n, 3),
                AlignedVec::zeros(m * n),
            );
            let b = MatView::dense(&col, k, n);
            let mut y_ours = y.clone();
            let packed_w =
                packed::available().then(|| PackedMatrix::pack(MatView::dense(&w, m, k)));
            let mut faer_gemm = || gemm::gemm(par, MatView::dense(&w, m, k), b, &mut y, n, false);
            let mut our_gemm = || {
                if let Some(pw) = &packed_w {
                    let epilogue = packed::Epilogue::plain(false);
                    packed::gemm_packed(par, pw, packed::Rhs::View(b), &mut y_ours, n, epilogue)
                }
            };
            let times = self.median_times(&mut [&mut faer_gemm, &mut our_gemm]);
            rows.push(WideRow {
                index: layer.index,
                mkn: (m, k, n),
                faer: times[0],
                ours: packed_w.is_some().then_some(times[1]),
            });
        }
        let (_, peak_after) = ::anchordist_kernels::peak::fma_peak_gflops(self.threads.count());
        Ok(WideTable {
            rows,
            peak_before,
            peak_after,
        })
    }

    /// Winograd's products of a layer over [`NARROW_SIDE`] channels at the few-column widths
    /// of small deep images: the narrow product (f32 and half weights) against the packed one,
    /// each product a task of one thread as in [`winograd::forward`]. `narrow::max_columns` is
    /// set from it. `None` where our kernels' vector paths are off (the scalar level).
    pub fn narrow_table(&self) -> Option<NarrowTable> {
        if !packed::available() {
            return None;
        }
        let weights: Vec<AlignedVec> = (0..NARROW_PRODUCTS)
            .map(|i| pseudo_random(NARROW_SIDE * NARROW_SIDE, 10 + i as u32))
            .collect();
        let view = |w| MatView::dense(w, NARROW_SIDE, NARROW_SIDE);
        let packed_w: Vec<PackedMatrix> = weights
            .iter()
            .map(|w| PackedMatrix::pack(view(w)))
            .collect();
        let narrow_w: Vec<NarrowMatrix> = weights
            .iter()
            .map(|w| NarrowMatrix::pack(view(w)))
            .collect();
        let mut half_w = narrow_w.clone();
        let halved = half_w.iter_mut().all(NarrowMatrix::halve);
        drop(weights);
        let rows = NARROW_COLUMNS
            .iter()
            .map(|&n| {
                let b = pseudo_random(NARROW_SIDE * n, 3);
                let b = MatView::dense(&b, NARROW_SIDE, n);
                let mut c = vec![AlignedVec::zeros(NARROW_SIDE * n); NARROW_PRODUCTS];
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
                let times = self.median_times(&mut [
                    &mut packed_products,
                    &mut || narrow_products(&mut c_f32, &narrow_w),
                    &mut || narrow_products(&mut c_f16, &half_w),
                ]);
                NarrowRow {
                    columns: n,
                    packed: times[0],
                    narrow_f32: times[1],
                    narrow_f16: halved.then_some(times[2]),
                }
            })
            .collect();
        Some(NarrowTable {
            level: ::anchordist_kernels::simd::level(),
            rows,
        })
    }
}

impl fmt::Display for KernelBench<'_> {
    /// The peak, the network and what the columns of the first table time.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let threads = self.threads.count();
        let o = &self.options;
        writeln!(
            f,
            "fp32 FMA peak ({}, {threads} thread{}): {:.0} GFLOP/s, measured now",
            self.isa.name(),
            if threads == 1 { "" } else { "s" },
            self.peak
        )?;
        writeln!(
            f,
            "darknet19 + head at {}x{}, mult {}, batch 1: {} distinct conv layers",
            o.width,
            o.height,
            o.mult,
            self.layers.len()
        )?;
        write!(
            f,
            "{}",
            columns_line(::anchordist_kernels::simd::level(), packed::available())
        )
    }
}

/// What the columns of [`KernelBench::conv_table`] time at a SIMD level, `packed` saying
/// whether our packed kernel runs at it.
fn columns_line(level: Level, packed: bool) -> String {
    format!(
        "GEMM and fwd: im2col's path ({}); direct: the direct convolution (3x3 stride 1; inference takes it at this SIMD level over at most {} channels); Winograd: with its weights packed likewise; bwd: training's (faer's GEMM, im2col, col2im, the direct kernels where they pay); each row's GEMM, fwd, direct and Winograd timed in turn, round after round, so that their ratios hold on a shared machine, and its bwd after them (its gradients' write-backs would slow the products beside it)",
        if packed {
            "our kernel with the weights packed once, fwd reading the column matrix from the image"
        } else {
            "faer's GEMM and im2col: our kernels' vector paths are off at the scalar SIMD level"
        },
        direct::Pass::Forward.max_depth(level) / 9,
    )
}

impl ConvRow {
    /// This row's cells, its rates as percentages of `peak`.
    fn cells(&self, peak: f64) -> Vec<String> {
        let l = &self.layer;
        let g = &l.geometry;
        let (m, k, n) = l.mkn();
        let flops = gemm::flops(m, n, k);
        let (gemm_rate, bwd_rate) = (gflops(flops, self.gemm), gflops(2.0 * flops, self.backward));
        let ratio = |a: Duration, b: Duration| a.as_secs_f64() / b.as_secs_f64();
        let (winograd, error) = match &self.winograd {
            Some(w) => (
                format!(
                    "{:.2} F({}x{})",
                    ratio(w.time, self.forward),
                    w.tile.0,
                    w.tile.1
                ),
                format!("{:.1e}", w.max_rel_error),
            ),
            None => ("-".into(), "-".into()),
        };
        vec![
            format!("L{}", l.index),
            format!(
                "{0}x{0}/{1} {2}->{m} @{3}x{4}",
                g.kernel, g.stride, g.channels, g.width, g.height
            ),
            m.to_string(),
            k.to_string(),
            n.to_string(),
            format!("{gemm_rate:.0}"),
            format!("{:.0}%", percent(gemm_rate, peak)),
            format!("{:.0}", gflops(flops, self.forward)),
            format!("{:.2}", ratio(self.forward, self.gemm)),
            self.direct
                .map_or("-".into(), |t| format!("{:.2}", ratio(t, self.forward))),
            winograd,
            error,
            format!("{bwd_rate:.0}"),
            format!("{:.0}%", percent(bwd_rate, peak)),
        ]
    }
}

impl ConvTable {
    /// The larger of the two peaks, which the percentages are of.
    pub fn reference_peak(&self) -> f64 {
        self.peak_before.max(self.peak_after)
    }

    /// The table of the rows.
    pub fn table(&self) -> Table {
        let mut table = Table::new(&[
            "layer",
            "conv",
            "M",
            "K",
            "N",
            "GEMM GFLOP/s",
            "% peak",
            "fwd GFLOP/s",
            "fwd / GEMM",
            "direct / fwd",
            "Winograd fwd / fwd",
            "Winograd error",
            "bwd GFLOP/s",
            "% peak",
        ]);
        for row in &self.rows {
            table.push(row.cells(self.reference_peak()));
        }
        table
    }
}

impl fmt::Display for ConvTable {
    /// The peak after, a blank line, the table, a blank line and the sums of the rows' times.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "fp32 FMA peak measured again after the table: {:.0} GFLOP/s; % peak is of the larger of the two, {:.0}",
            self.peak_after,
            self.reference_peak()
        )?;
        writeln!(f)?;
        write!(f, "{}", self.table())?;
        writeln!(f)?;
        let sum = |pick: fn(&ConvRow) -> Duration| {
            self.rows.iter().map(|r| pick(r).as_secs_f64()).sum::<f64>()
        };
        let (gemm, forward, backward) = (sum(|r| r.gemm), sum(|r| r.forward), sum(|r| r.backward));
        writeln!(
            f,
            "sum over distinct layers: GEMM {:.1} ms, conv forward {:.1} ms ({:.2}x), conv backward {:.1} ms",
            gemm * 1e3,
            forward * 1e3,
            forward / gemm,
            backward * 1e3
        )
    }
}

impl WideTable {
    /// The larger of the two peaks, which the percentages are of.
    pub fn reference_peak(&self) -> f64 {
        self.peak_before.max(self.peak_after)
    }

    /// The table of the rows.
    pub fn table(&self) -> Table {
        let peak = self.reference_peak();
        let mut table = Table::new(&[
            "layer",
            "M",
            "K",
            "N",
            "faer GFLOP/s",
            "% peak",
            "ours, packed weights",
            "% peak",
            "ours / faer",
        ]);
        for row in &self.rows {
            let (m, k, n) = row.mkn;
            let flops = gemm::flops(m, n, k);
            let faer = gflops(flops, row.faer);
            let mut cells = vec![
                format!("L{}", row.index),
                m.to_string(),
                k.to_string(),
                n.to_string(),
                format!("{faer:.0}"),
                format!("{:.0}%", percent(faer, peak)),
            ];
            match row.ours {
                Some(t) => {
                    let ours = gflops(flops, t);
                    cells.push(format!("{ours:.0}"));
                    cells.push(format!("{:.0}%", percent(ours, peak)));
                    cells.push(format!("{:.2}", ours / faer));
                }
                None => cells.extend(["-", "-", "-"].map(String::from)),
            }
            table.push(cells);
        }
        table
    }
}

impl fmt::Display for WideTable {
    /// The peaks, a blank line and the table.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "fp32 FMA peak before this table {:.0} GFLOP/s, after it {:.0}; % peak is of the larger",
            self.peak_before, self.peak_after
        )?;
        writeln!(f)?;
        write!(f, "{}", self.table())
    }
}

impl NarrowTable {
    /// The table of the rows, in milliseconds.
    pub fn table(&self) -> Table {
        let mut table = Table::new(&[
            "N",
            "packed ms",
            "narrow f32 ms",
            "narrow / packed",
            "narrow f16 ms",
            "f16 / packed",
        ]);
        let ms = |t: Duration| t.as_secs_f64() * 1e3;
        for row in &self.rows {
            let (packed, f32) = (ms(row.packed), ms(row.narrow_f32));
            let (f16, f16_ratio) = match row.narrow_f16 {
                Some(t) => (format!("{:.2}", ms(t)), format!("{:.2}", ms(t) / packed)),
                None => ("-".into(), "-".into()),
            };
            table.push(vec![
                row.columns.to_string(),
                format!("{packed:.2}"),
                format!("{f32:.2}"),
                format!("{:.2}", f32 / packed),
                f16,
                f16_ratio,
            ]);
        }
        table
    }
}

impl fmt::Display for NarrowTable {
    /// A blank line, what is timed, a blank line and the table.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f)?;
        writeln!(
            f,
            "Narrow against packed ({}): {NARROW_PRODUCTS} products {NARROW_SIDE} x {NARROW_SIDE} x N (F(2x2)'s for a layer of {NARROW_SIDE} channels), one a task; the engine takes the narrow one up to N = {}",
            self.level,
            narrow::max_columns(self.level)
        )?;
        writeln!(f)?;
        write!(f, "{}", self.table())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(x: f64) -> Duration {
        Duration::from_secs_f64(x / 1e3)
    }

    /// A 3x3 layer of 16 channels into 32 filters at 8x4: M 32, K 144, N 32, 294912 FLOPs.
    fn layer() -> DistinctLayer {
        DistinctLayer {
            index: 8,
            geometry: ConvGeometry {
                channels: 16,
                height: 4,
                width: 8,
                kernel: 3,
                stride: 1,
                pad: 1,
            },
            filters: 32,
        }
    }

    #[test]
    fn the_distinct_layers_are_the_first_of_each_geometry_and_filters() {
        let net = crate::bench::tests::tiny().network().unwrap();
        let layers = distinct_layers(&net, [1, 3, 32, 64]).unwrap();
        let all = net.conv_geometries([1, 3, 32, 64]).unwrap();
        assert!(layers.len() < all.len());
        for (i, g, f) in all {
            let first = layers.iter().find(|l| l.geometry == g && l.filters == f);
            assert!(first.is_some_and(|l| l.index <= i), "layer {i}");
        }
        assert_eq!(layers[0].mkn(), (4, 27, 64 * 32));
    }

    #[test]
    fn a_conv_row_gives_rates_ratios_and_percentages_of_the_larger_peak() {
        assert_eq!(gemm::flops(32, 32, 144), 294_912.0);
        let table = ConvTable {
            rows: vec![
                ConvRow {
                    layer: layer(),
                    // 294912 FLOPs in 2.949 us: 100 GFLOP/s.
                    gemm: Duration::from_nanos(2949),
                    forward: ms(0.005),
                    direct: Some(ms(0.0025)),
                    winograd: Some(WinogradTime {
                        time: ms(0.004),
                        tile: (1, 2),
                        max_rel_error: 3.5e-7,
                    }),
                    backward: ms(0.01),
                },
                ConvRow {
                    layer: DistinctLayer {
                        geometry: ConvGeometry {
                            kernel: 1,
                            pad: 0,
                            ..layer().geometry
                        },
                        index: 9,
                        filters: 16,
                    },
                    gemm: ms(0.002),
                    forward: ms(0.002),
                    direct: None,
                    winograd: None,
                    backward: ms(0.004),
                },
            ],
            peak_before: 190.0,
            peak_after: 200.0,
        };
        assert_eq!(table.reference_peak(), 200.0);
        let cells = table.table().rows;
        assert_eq!(
            cells[0].join(" | "),
            "L8 | 3x3/1 16->32 @8x4 | 32 | 144 | 32 | 100 | 50% | 59 | 1.70 | 0.50 | 0.80 F(1x2) \
             | 3.5e-7 | 59 | 29%"
        );
        assert_eq!(
            cells[1].join(" | "),
            "L9 | 1x1/1 16->16 @8x4 | 16 | 16 | 32 | 8 | 4% | 8 | 1.00 | - | - | - | 8 | 4%"
        );
        let text = table.to_string();
        assert!(text.starts_with(
            "fp32 FMA peak measured again after the table: 200 GFLOP/s; % peak is of the larger \
             of the two, 200\n\n| layer | conv |"
        ));
        assert!(text.ends_with(
            "|\n\nsum over distinct layers: GEMM 0.0 ms, conv forward 0.0 ms (1.41x), conv \
             backward 0.0 ms\n"
        ));
    }

    #[test]
    fn a_wide_row_without_our_kernel_has_dashes() {
        let table = WideTable {
            rows: vec![
                WideRow {
                    index: 0,
                    mkn: (1000, 1000, 500),
                    faer: ms(10.0),
                    ours: Some(ms(5.0)),
                },
                WideRow {
                    index: 2,
                    mkn: (1000, 1000, 500),
                    faer: ms(10.0),
                    ours: None,
                },
            ],
            peak_before: 400.0,
            peak_after: 300.0,
        };
        assert_eq!(
            table.to_string(),
            "fp32 FMA peak before this table 400 GFLOP/s, after it 300; % peak is of the larger\n\
             \n\
             | layer | M | K | N | faer GFLOP/s | % peak | ours, packed weights | % peak | ours / faer |\n\
             |---|---|---|---|---|---|---|---|---|\n\
             | L0 | 1000 | 1000 | 500 | 100 | 25% | 200 | 50% | 2.00 |\n\
             | L2 | 1000 | 1000 | 500 | 100 | 25% | - | - | - |\n"
        );
    }

    #[test]
    fn a_narrow_row_gives_its_times_over_the_packed_ones() {
        let table = NarrowTable {
            level: Level::Scalar,
            rows: vec![
                NarrowRow {
                    columns: 8,
                    packed: ms(2.0),
                    narrow_f32: ms(1.0),
                    narrow_f16: Some(ms(0.5)),
                },
                NarrowRow {
                    columns: 14,
                    packed: ms(2.0),
                    narrow_f32: ms(3.0),
                    narrow_f16: None,
                },
            ],
        };
        let text = table.table().to_string();
        assert!(text.ends_with(
            "| 8 | 2.00 | 1.00 | 0.50 | 0.50 | 0.25 |\n| 14 | 2.00 | 3.00 | 1.50 | - | - |\n"
        ));
    }

    #[test]
    fn the_columns_line_names_the_gemm_path_and_the_direct_kernels_depth() {
        let line = columns_line(Level::Avx512, true);
        assert!(
            line.starts_with(
                "GEMM and fwd: im2col's path (our kernel with the weights packed once"
            ),
            "{line}"
        );
        assert!(line.contains("over at most 32 channels);"), "{line}");
        let line = columns_line(Level::Scalar, false);
        assert!(
            line.starts_with("GEMM and fwd: im2col's path (faer's GEMM and im2col"),
            "{line}"
        );
        assert!(line.contains("over at most 0 channels);"), "{line}");
    }

    #[test]
    fn the_pseudo_random_values_are_deterministic_and_within_one() {
        let (a, b) = (pseudo_random(1000, 3), pseudo_random(1000, 3));
        assert_eq!(&a[..], &b[..]);
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
        assert_ne!(&a[..], &pseudo_random(1000, 4)[..]);
    }

    #[test]
    fn a_network_too_large_for_one_inference_is_refused_before_any_timing() {
        let threads = Threads::single();
        let options = KernelOptions {
            width: 8192,
            height: 8192,
            mult: 0.125,
            seconds: 0.0,
        };
        let e = KernelBench::new(&options, &threads).err().unwrap();
        assert!(matches!(e, BenchError::InferenceMemory { .. }), "{e:?}");
    }
}
