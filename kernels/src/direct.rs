//! Direct 3x3 stride-1 convolution ("same" padding) with output pixels in the vector lanes,
//! and its two gradients: no column matrix.
//!
//! Over few channels a column matrix is 9x its image and each of its values feeds few
//! multiplies (the first layer's has 27 rows for 53248 columns at 416x128), so writing it and
//! reading it back cost more than the product. Here each output row is summed from shifted
//! rows of a zero-padded copy of the input: 8 filters by up to 3 vectors of pixels in 24
//! accumulators, one broadcast weight feeding each vector.
//! The input gradient is the same convolution of the output gradient, with the weights
//! flipped and their filters and channels swapped; the weight gradient sums the output
//! gradient against the same shifted rows.
//!
//! The kernels are written once over [`Simd`] and run at every SIMD level; the engine takes
//! them where [`pays`] says, per level, and im2col elsewhere. Checked against
//! [`crate::conv::reference`] at every level.

use crate::im2col::ConvGeometry;
use crate::packed::Epilogue;
use crate::simd::{Level, Portable, Simd};
use crate::{parallel, Par};
use rayon::prelude::*;

/// Floats a padded row's output part is rounded up to: a whole number of vectors at every
/// level (16 lanes of AVX-512, 8 of AVX2).
const ROW_ALIGN: usize = 16;
/// Most filters one pass sums at once, at any level.
const MAX_FILTER_BLOCK: usize = 8;
/// Most vectors of pixels one pass of the forward sums at once.
const STRIP: usize = 3;
/// Bytes of padded input rows one band of the forward reads, at most (but a strip's three
/// output rows'): a quarter of the 1 MiB L2 of the machines measured.
const BAND_INPUT_BYTES: usize = 256 * 1024;
/// Kernel side: the path is for 3x3 "same" convolutions.
const KERNEL: usize = 3;
/// Taps of one channel.
const TAPS: usize = KERNEL * KERNEL;
/// Fewest tasks the batch is split into for the weight gradient, whatever the threads, so
/// that its sums (one partial gradient per task, added in task order) do not depend on them.
const GRADIENT_TASKS: usize = 8;

/// One of the three computations of a convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    /// The output from the input ([`forward`]).
    Forward,
    /// The weights' gradient ([`weight_gradient`]).
    WeightGradient,
    /// The input's gradient ([`input_gradient`]).
    InputGradient,
}

impl Pass {
    /// Most taps summed per output value (channels x 9, or filters x 9 for the input
    /// gradient) for which this path beats the others at `level`, measured at darknet19's
    /// training shapes (416x128, batch 8) and inference shapes on two threads: the `bench
    /// kernels` rows "fwd / GEMM" and "Winograd fwd / fwd", and the runs of BENCHMARKS.md's
    /// "Thresholds" section. 0 where the engine keeps im2col: on AVX2 the runs so far did not
    /// settle where the direct kernels pay.
    pub fn max_depth(self, level: Level) -> usize {
        match (level, self) {
            (Level::Avx512, Pass::Forward) => 32 * TAPS,
            (Level::Avx512, Pass::WeightGradient) => 16 * TAPS,
            (Level::Avx512, Pass::InputGradient) => 64 * TAPS,
            (Level::Avx2 | Level::Scalar, _) => 0,
        }
    }
}

/// Filters per pass at `S`'s register count: `STRIP` accumulators a filter, beside the strip's
/// input vectors and a broadcast weight (8 on AVX-512's 32 registers, 4 on AVX2's 16).
const fn filter_block<S: Simd>() -> usize {
    if S::REGISTERS >= 32 {
        MAX_FILTER_BLOCK
    } else {
        MAX_FILTER_BLOCK / 2
    }
}

/// Whether `g` is a convolution the direct kernels compute: 3x3, stride 1, padding 1.
pub fn suits(g: &ConvGeometry) -> bool {
    g.is_valid() && g.kernel == KERNEL && g.stride == 1 && g.pad == 1
}

/// Whether `pass` of a convolution of `g` with `filters` filters takes the direct path: it
/// suits `g` and sums at most [`Pass::max_depth`] taps per value at the SIMD level in use.
pub fn pays(pass: Pass, g: &ConvGeometry, filters: usize) -> bool {
    let depth = match pass {
        Pass::InputGradient => filters * TAPS,
        Pass::Forward | Pass::WeightGradient => g.channels * TAPS,
    };
    suits(g) && depth <= pass.max_depth(crate::simd::level())
}

/// Most output pixels per image, and most weights, for which [`forward_pays`] takes the
/// direct forward over any number of channels for a batch: over small images im2col's
/// products are a few columns wide per image (52 at 13x4), where the direct forward sums all
/// the batch's rows as tasks; at batch 1 each filter block's weights are copied and read once
/// for the image's few rows, which costs more than it saves. Measured on AVX-512 only
/// (BENCHMARKS.md, "Thresholds").
const SMALL_IMAGE_PIXELS: usize = 256;
const BATCH_MAX_WEIGHTS: usize = 512 * 1024 * TAPS;

/// Whether [`forward`] is the faster forward for `batch` images of `g` and `filters` filters:
/// where it [`pays`], and for a batch of small images whose weights are not too many.
pub fn forward_pays(g: &ConvGeometry, batch: usize, filters: usize) -> bool {
    pays(Pass::Forward, g, filters)
        || (crate::simd::level() >= Level::Avx512
            && suits(g)
            && batch >= 2
            && g.col_cols() <= SMALL_IMAGE_PIXELS
            && filters * g.col_rows() <= BATCH_MAX_WEIGHTS)
}

/// Floats of one padded row: the output row rounded up to whole vectors, and the two taps
/// beyond it, so that every vector load of every tap stays inside the row.
fn padded_row_len(g: &ConvGeometry) -> usize {
    g.out_w().next_multiple_of(ROW_ALIGN) + KERNEL - 1
}

/// Floats of the zero-padded copy of `batch` images.
fn padded_len(g: &ConvGeometry, batch: usize) -> usize {
    batch * g.channels * (g.height + 2) * padded_row_len(g)
}

/// Floats of the forward's weights laid out by blocks of `block` filters.
fn blocked_weights_len(channels: usize, filters: usize, block: usize) -> usize {
    filters.div_ceil(block) * block * channels * TAPS
}

/// Bands of rows each image is split into for [`weight_gradient`], and the rows of a band.
fn gradient_bands(g: &ConvGeometry, batch: usize) -> (usize, usize) {
    let rows = g.out_h();
    let band_rows = rows.div_ceil(GRADIENT_TASKS.div_ceil(batch).min(rows));
    (rows.div_ceil(band_rows), band_rows)
}

/// The input gradient's geometry: a convolution of the output gradient (`filters` channels)
/// back to the input's size.
fn transposed(g: &ConvGeometry, filters: usize) -> ConvGeometry {
    ConvGeometry {
        channels: filters,
        height: g.out_h(),
        width: g.out_w(),
        ..*g
    }
}

/// Floats of workspace that [`forward`], [`weight_gradient`] and [`input_gradient`] need
/// for `batch` images of `g` and `filters` filters (the largest of the three).
pub fn workspace_len(g: &ConvGeometry, batch: usize, filters: usize) -> usize {
    // The widest block needs the most padding of the filters.
    let blocked = |channels, filters| blocked_weights_len(channels, filters, MAX_FILTER_BLOCK);
    let forward = padded_len(g, batch) + blocked(g.channels, filters);
    let tasks = batch * gradient_bands(g, batch).0;
    let weight_gradient = padded_len(g, batch) + tasks * filters * g.col_rows();
    let t = transposed(g, filters);
    let input_gradient =
        filters * g.col_rows() + padded_len(&t, batch) + blocked(filters, g.channels);
    forward.max(weight_gradient).max(input_gradient)
}

/// Copies `batch` images into `padded`, each row with a zero before it and zeros after, and
/// a zero row above and below each channel.
fn pad_images(par: Par, g: &ConvGeometry, x: &[f32], padded: &mut [f32]) {
    let (h, w, row_len) = (g.height, g.width, padded_row_len(g));
    let plane = (h + 2) * row_len;
    let pad_plane = |(dst, src): (&mut [f32], &[f32])| {
        dst[..row_len].fill(0.0);
        dst[(h + 1) * row_len..].fill(0.0);
        for (row, src) in dst[row_len..]
            .chunks_exact_mut(row_len)
            .zip(src.chunks_exact(w))
        {
            row[0] = 0.0;
            row[1..=w].copy_from_slice(src);
            row[w + 1..].fill(0.0);
        }
    };
    if parallel(par, x.len()) {
        let planes = padded.par_chunks_exact_mut(plane);
        planes.zip(x.par_chunks_exact(h * w)).for_each(pad_plane);
    } else {
        let planes = padded.chunks_exact_mut(plane);
        planes.zip(x.chunks_exact(h * w)).for_each(pad_plane);
    }
}

/// `weights` (`[filters][channels][3][3]`) as blocks of `size` filters, each
/// `[channels][3][3][size]`, zero for the filters past the last.
fn block_weights(weights: &[f32], channels: usize, filters: usize, size: usize, out: &mut [f32]) {
    let depth = channels * TAPS;
    for (block, out) in out.chunks_exact_mut(depth * size).enumerate() {
        for (tap, out) in out.chunks_exact_mut(size).enumerate() {
            for (i, o) in out.iter_mut().enumerate() {
                let f = block * size + i;
                *o = if f < filters {
                    weights[f * depth + tap]
                } else {
                    0.0
                };
            }
        }
    }
}

/// A pointer to an output that tasks write in disjoint parts.
#[derive(Clone, Copy)]
struct Output(*mut f32);
// SAFETY: the tasks sharing one write disjoint parts of it (see `forward`).
unsafe impl Send for Output {}
// SAFETY: as above.
unsafe impl Sync for Output {}

impl Output {
    /// The pointer `offset` floats on (a method, so that closures capture the whole `Output`).
    ///
    /// # Safety
    /// `offset` lies inside the output.
    unsafe fn at(self, offset: usize) -> *mut f32 {
        // SAFETY: as the function's.
        unsafe { self.0.add(offset) }
    }
}

/// `y = act(w * x + bias)`, or `y += w * x` with `epilogue.accumulate`, for `batch` images.
/// `x`: `[batch][g.channels][g.height][g.width]`; `weights`: `[filters][g.channels][3][3]`;
/// `y`: `[batch][filters][height][width]`; `workspace`: at least [`workspace_len`]. Needs
/// [`suits`].
#[allow(clippy::too_many_arguments)]
pub fn forward(
    par: Par,
    g: &ConvGeometry,
    batch: usize,
    filters: usize,
    x: &[f32],
    weights: &[f32],
    epilogue: Epilogue,
    y: &mut [f32],
    workspace: &mut [f32],
) {
    assert!(suits(g), "direct::forward on {g:?}");
    assert_eq!(x.len(), batch * g.input_len(), "input length");
    assert_eq!(weights.len(), filters * g.col_rows(), "weights length");
    assert_eq!(y.len(), batch * filters * g.col_cols(), "output length");
    assert!(
        epilogue.bias.is_none_or(|b| b.len() >= filters),
        "bias length"
    );
    let level = crate::simd::level();
    let size = match level {
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => filter_block::<crate::simd::Avx512>(),
        #[cfg(target_arch = "x86_64")]
        Level::Avx2 => filter_block::<crate::simd::Avx2>(),
        _ => filter_block::<Portable>(),
    };
    let (padded, rest) = workspace.split_at_mut(padded_len(g, batch));
    let blocked = &mut rest[..blocked_weights_len(g.channels, filters, size)];
    pad_images(par, g, x, padded);
    block_weights(weights, g.channels, filters, size, blocked);
    let (padded, blocked) = (&*padded, &*blocked);

    let blocks = filters.div_ceil(size);
    let rows = g.out_h();
    // Enough tasks for the threads to share evenly even at batch 1, and bands no taller than
    // keeps their input rows in L2 while every block of filters passes over them: the tasks
    // of one band are consecutive, block after block, so a thread takes them in turn.
    let bands_for_threads = (4 * par.degree()).div_ceil(batch * blocks).clamp(1, rows);
    let rows_in_cache = (BAND_INPUT_BYTES / (4 * g.channels * padded_row_len(g)))
        .saturating_sub(KERNEL - 1)
        .max(STRIP);
    let band_rows = rows.div_ceil(bands_for_threads).min(rows_in_cache);
    let bands = rows.div_ceil(band_rows);
    let out = Output(y.as_mut_ptr());
    let task = |t: usize| {
        let (image, band, block) = (t / (bands * blocks), t / blocks % bands, t % blocks);
        let task = Task {
            g,
            padded: &padded[image * padded_len(g, 1)..][..padded_len(g, 1)],
            weights: &blocked[block * g.col_rows() * size..][..g.col_rows() * size],
            first_filter: block * size,
            filters: (filters - block * size).min(size),
            rows: band * band_rows..((band + 1) * band_rows).min(rows),
            epilogue,
        };
        // SAFETY: the task writes rows `task.rows` of filters `first_filter..` `+ filters` of
        // image `image`, which no other task writes, inside `y` (lengths asserted above); its
        // weights are in blocks of the level's size; the level's entry runs on this CPU.
        unsafe {
            let y = out.at(image * filters * g.col_cols());
            match level {
                #[cfg(target_arch = "x86_64")]
                Level::Avx512 => task.run_avx512(y),
                #[cfg(target_arch = "x86_64")]
                Level::Avx2 => task.run_avx2(y),
                _ => task.run(Portable, y),
            }
        }
    };
    let tasks = batch * blocks * bands;
    if parallel(par, y.len()) {
        (0..tasks).into_par_iter().for_each(task);
    } else {
        (0..tasks).for_each(task);
    }
}

/// One task of [`forward`]: a band of rows of a block of filters of one image.
struct Task<'a> {
    g: &'a ConvGeometry,
    /// The image, padded.
    padded: &'a [f32],
    /// The block's weights, `[channels][3][3][block]`, `block` the level's
    /// [`filter_block`].
    weights: &'a [f32],
    first_filter: usize,
    /// Filters of the block that exist (the rest have zero weights and are not stored).
    filters: usize,
    rows: std::ops::Range<usize>,
    epilogue: Epilogue<'a>,
}

impl Task<'_> {
    /// The task's outputs.
    ///
    /// # Safety
    /// `s` proves the CPU runs its instructions; the weights are in blocks of
    /// `filter_block::<S>()` filters; `y` is the image's output, `[filters][out_h][out_w]`,
    /// of which this task alone writes its rows of its filters.
    #[inline(always)]
    unsafe fn run<S: Simd>(&self, s: S, y: *mut f32) {
        let width = self.g.out_w();
        if width <= S::LANES {
            // A row is one vector: a strip takes that of up to 3 rows, the band's rows split
            // evenly among its strips.
            let rows = self.rows.len();
            let strips = rows.div_ceil(STRIP);
            let mut row = self.rows.start;
            for strip in 0..strips {
                let vectors = (rows - (row - self.rows.start)).div_ceil(strips - strip);
                let cells: [(usize, usize); STRIP] = std::array::from_fn(|i| (row + i, 0));
                // SAFETY: as this function's; the strip's rows lie in the band.
                unsafe { self.strip_of(s, vectors, y, cells) };
                row += vectors;
            }
            return;
        }
        for row in self.rows.clone() {
            let mut start = 0;
            while start < width {
                let vectors = (width - start).div_ceil(S::LANES).min(STRIP);
                let cells = std::array::from_fn(|i| (row, start + i * S::LANES));
                // SAFETY: as this function's; the strip lies inside the row.
                unsafe { self.strip_of(s, vectors, y, cells) };
                start += vectors * S::LANES;
            }
        }
    }

    /// [`Task::run`] on AVX-512F.
    ///
    /// # Safety
    /// As [`Task::run`]'s; the CPU has AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn run_avx512(&self, y: *mut f32) {
        // SAFETY: as this function's.
        unsafe { self.run(crate::simd::Avx512::new_unchecked(), y) }
    }

    /// [`Task::run`] on AVX2 with FMA.
    ///
    /// # Safety
    /// As [`Task::run`]'s; the CPU has AVX2, FMA and F16C.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn run_avx2(&self, y: *mut f32) {
        // SAFETY: as this function's.
        unsafe { self.run(crate::simd::Avx2::new_unchecked(), y) }
    }

    /// [`Task::strip`] of the first `vectors` of `cells`, in blocks of the level's filters.
    ///
    /// # Safety
    /// As [`Task::strip`]'s.
    #[inline(always)]
    unsafe fn strip_of<S: Simd>(
        &self,
        s: S,
        vectors: usize,
        y: *mut f32,
        cells: [(usize, usize); STRIP],
    ) {
        const { assert!(STRIP == 3) };
        // SAFETY: as this function's.
        unsafe {
            if filter_block::<S>() == MAX_FILTER_BLOCK {
                match vectors {
                    3 => self.strip::<S, MAX_FILTER_BLOCK, 3>(s, y, cells),
                    2 => self.strip::<S, MAX_FILTER_BLOCK, 2>(s, y, [cells[0], cells[1]]),
                    _ => self.strip::<S, MAX_FILTER_BLOCK, 1>(s, y, [cells[0]]),
                }
            } else {
                const HALF: usize = MAX_FILTER_BLOCK / 2;
                match vectors {
                    3 => self.strip::<S, HALF, 3>(s, y, cells),
                    2 => self.strip::<S, HALF, 2>(s, y, [cells[0], cells[1]]),
                    _ => self.strip::<S, HALF, 1>(s, y, [cells[0]]),
                }
            }
        }
    }

    /// For the block's `F` filters, the output pixels `start..start + S::LANES` (those inside
    /// the row) of row `row` for each `(row, start)` of `cells`: a vector each.
    ///
    /// # Safety
    /// As [`Task::run`]'s, with `F` the block's size; each cell's row is one of the task's
    /// and `start < out_w`.
    #[inline(always)]
    unsafe fn strip<S: Simd, const F: usize, const V: usize>(
        &self,
        s: S,
        y: *mut f32,
        cells: [(usize, usize); V],
    ) {
        let g = self.g;
        let row_len = padded_row_len(g);
        let plane = (g.height + 2) * row_len;
        debug_assert!(self.padded.len() >= g.channels * plane);
        debug_assert!(self.weights.len() >= g.col_rows() * F);
        debug_assert!(cells
            .iter()
            .all(|&(_, start)| start + S::LANES + KERNEL - 1 <= row_len));
        let mut acc = [[s.zero(); V]; F];
        let (x, w) = (self.padded.as_ptr(), self.weights.as_ptr());
        for c in 0..g.channels {
            for ky in 0..KERNEL {
                // SAFETY: row + ky < height + 2 rows of the channel's padded plane.
                let x_rows: [*const f32; V] = std::array::from_fn(|i| unsafe {
                    x.add(c * plane + (cells[i].0 + ky) * row_len + cells[i].1)
                });
                for kx in 0..KERNEL {
                    // SAFETY: start + LANES + 2 <= row_len (padded_row_len).
                    let v: [S::V; V] =
                        std::array::from_fn(|i| unsafe { s.load(x_rows[i].add(kx)) });
                    let tap = (c * KERNEL + ky) * KERNEL + kx;
                    for (f, acc) in acc.iter_mut().enumerate() {
                        // SAFETY: the block holds channels x 9 x F weights.
                        let wf = s.splat(unsafe { *w.add(tap * F + f) });
                        for (a, v) in acc.iter_mut().zip(&v) {
                            *a = s.mul_add(wf, *v, *a);
                        }
                    }
                }
            }
        }
        let width = g.out_w();
        let plane_out = g.out_h() * width;
        let Epilogue {
            accumulate,
            bias,
            leaky_slope,
        } = self.epilogue;
        for (f, acc) in acc.iter().enumerate() {
            if f >= self.filters {
                break;
            }
            let filter = self.first_filter + f;
            for (&a, &(row, start)) in acc.iter().zip(&cells) {
                // SAFETY: the filter's row lies in this task's part of the output.
                let out = unsafe { y.add(filter * plane_out + row * width + start) };
                let valid = width.saturating_sub(start).min(S::LANES);
                let mut v = a;
                // SAFETY: `valid` keeps the load and store inside the row.
                unsafe {
                    if accumulate {
                        v = s.add(v, s.load_first(out, valid));
                    }
                    if let Some(bias) = bias {
                        v = s.add(v, s.splat(bias[filter]));
                    }
                    if let Some(slope) = leaky_slope {
                        v = s.leaky(v, slope);
                    }
                    s.store_first(out, v, valid);
                }
            }
        }
    }
}

/// `dw += Σ dy ⋆ x` over `batch` images: the weight gradient of [`forward`]. `dy`:
/// `[batch][filters][height][width]`; `dw`: `[filters][g.channels][3][3]`; `workspace`: at
/// least [`workspace_len`]. Needs [`suits`].
#[allow(clippy::too_many_arguments)]
pub fn weight_gradient(
    par: Par,
    g: &ConvGeometry,
    batch: usize,
    filters: usize,
    x: &[f32],
    dy: &[f32],
    dw: &mut [f32],
    workspace: &mut [f32],
) {
    assert!(suits(g), "direct::weight_gradient on {g:?}");
    let level = crate::simd::level();
    assert_eq!(x.len(), batch * g.input_len(), "input length");
    assert_eq!(
        dy.len(),
        batch * filters * g.col_cols(),
        "output gradient length"
    );
    assert_eq!(dw.len(), filters * g.col_rows(), "weight gradient length");
    let (padded, rest) = workspace.split_at_mut(padded_len(g, batch));
    pad_images(par, g, x, padded);
    let padded = &*padded;
    let rows = g.out_h();
    let (bands, band_rows) = gradient_bands(g, batch);
    let partial_len = filters * g.col_rows();
    let partials = &mut rest[..batch * bands * partial_len];
    let task = |(t, partial): (usize, &mut [f32])| {
        let (image, band) = (t / bands, t % bands);
        let plane = g.col_cols();
        partial.fill(0.0);
        let band = Band {
            g,
            filters,
            padded: &padded[image * padded_len(g, 1)..][..padded_len(g, 1)],
            dy: &dy[image * filters * plane..][..filters * plane],
            rows: band * band_rows..((band + 1) * band_rows).min(rows),
        };
        // SAFETY: the level's entry runs on this CPU.
        unsafe {
            match level {
                #[cfg(target_arch = "x86_64")]
                Level::Avx512 => band.gradient_avx512(partial),
                #[cfg(target_arch = "x86_64")]
                Level::Avx2 => band.gradient_avx2(partial),
                _ => band.gradient(Portable, partial),
            }
        }
    };
    crate::for_each_chunk_mut(parallel(par, dy.len()), partials, partial_len, task);
    for partial in partials.chunks_exact(partial_len) {
        for (d, p) in dw.iter_mut().zip(partial) {
            *d += p;
        }
    }
}

/// One task of [`weight_gradient`]: a band of rows of one image.
struct Band<'a> {
    g: &'a ConvGeometry,
    filters: usize,
    /// The image, padded.
    padded: &'a [f32],
    /// The image's output gradient.
    dy: &'a [f32],
    rows: std::ops::Range<usize>,
}

impl Band<'_> {
    /// The weight gradient of the band's rows into `dw` (`[filters][channels][3][3]`): for
    /// each block of filters and each row of taps of a channel, the block's filters x 3 taps
    /// accumulated in the lanes over the band, then summed across them.
    ///
    /// # Safety
    /// `s` proves the CPU runs its instructions.
    #[inline(always)]
    unsafe fn gradient<S: Simd>(&self, s: S, dw: &mut [f32]) {
        const BLOCK: usize = MAX_FILTER_BLOCK / 2;
        if filter_block::<S>() == MAX_FILTER_BLOCK {
            // SAFETY: as this function's.
            unsafe { self.gradient_blocks::<S, MAX_FILTER_BLOCK>(s, dw) }
        } else {
            // SAFETY: as this function's.
            unsafe { self.gradient_blocks::<S, BLOCK>(s, dw) }
        }
    }

    /// [`Band::gradient`] in blocks of `F` filters.
    ///
    /// # Safety
    /// As [`Band::gradient`]'s.
    #[inline(always)]
    unsafe fn gradient_blocks<S: Simd, const F: usize>(&self, s: S, dw: &mut [f32]) {
        let (g, filters) = (self.g, self.filters);
        let (width, row_len) = (g.out_w(), padded_row_len(g));
        let (plane, plane_out) = ((g.height + 2) * row_len, g.out_h() * width);
        debug_assert!(
            self.padded.len() >= g.channels * plane && self.dy.len() >= filters * plane_out
        );
        let (x, dy) = (self.padded.as_ptr(), self.dy.as_ptr());
        for first in (0..filters).step_by(F) {
            let block = (filters - first).min(F);
            for c in 0..g.channels {
                for ky in 0..KERNEL {
                    let mut acc = [[s.zero(); KERNEL]; F];
                    for row in self.rows.clone() {
                        // SAFETY: row + ky < height + 2 rows of the padded plane.
                        let x_row = unsafe { x.add(c * plane + (row + ky) * row_len) };
                        for start in (0..width).step_by(S::LANES) {
                            let valid = (width - start).min(S::LANES);
                            // SAFETY: start + LANES + 2 <= row_len.
                            let v: [S::V; KERNEL] =
                                std::array::from_fn(|kx| unsafe { s.load(x_row.add(start + kx)) });
                            for (f, acc) in acc.iter_mut().enumerate().take(block) {
                                // SAFETY: `valid` keeps the load inside the filter's row;
                                // lanes past it are zero, so the padding beyond adds nothing.
                                let d = unsafe {
                                    s.load_first(
                                        dy.add((first + f) * plane_out + row * width + start),
                                        valid,
                                    )
                                };
                                for (a, v) in acc.iter_mut().zip(&v) {
                                    *a = s.mul_add(d, *v, *a);
                                }
                            }
                        }
                    }
                    for (f, acc) in acc.iter().enumerate().take(block) {
                        let at = ((first + f) * g.channels + c) * TAPS + ky * KERNEL;
                        for (d, a) in dw[at..at + KERNEL].iter_mut().zip(acc) {
                            *d += s.sum(*a);
                        }
                    }
                }
            }
        }
    }

    /// [`Band::gradient`] on AVX-512F.
    ///
    /// # Safety
    /// The CPU has AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn gradient_avx512(&self, dw: &mut [f32]) {
        // SAFETY: as this function's.
        unsafe { self.gradient(crate::simd::Avx512::new_unchecked(), dw) }
    }

    /// [`Band::gradient`] on AVX2 with FMA.
    ///
    /// # Safety
    /// The CPU has AVX2, FMA and F16C.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn gradient_avx2(&self, dw: &mut [f32]) {
        // SAFETY: as this function's.
        unsafe { self.gradient(crate::simd::Avx2::new_unchecked(), dw) }
    }
}

/// `dx += wᵀ ⋆ dy`: the input gradient of [`forward`], as the forward of the output
/// gradient through the weights flipped, filters and channels swapped. `dx`:
/// `[batch][g.channels][g.height][g.width]`; `workspace`: at least [`workspace_len`].
/// Needs [`suits`].
#[allow(clippy::too_many_arguments)]
pub fn input_gradient(
    par: Par,
    g: &ConvGeometry,
    batch: usize,
    filters: usize,
    weights: &[f32],
    dy: &[f32],
    dx: &mut [f32],
    workspace: &mut [f32],
) {
    assert_eq!(weights.len(), filters * g.col_rows(), "weights length");
    let (flipped, rest) = workspace.split_at_mut(weights.len());
    for (f, filter) in weights.chunks_exact(g.col_rows()).enumerate() {
        for (c, taps) in filter.chunks_exact(TAPS).enumerate() {
            let out = &mut flipped[(c * filters + f) * TAPS..][..TAPS];
            for (o, &w) in out.iter_mut().zip(taps.iter().rev()) {
                *o = w;
            }
        }
    }
    let t = transposed(g, filters);
    let epilogue = Epilogue::plain(true);
    forward(par, &t, batch, g.channels, dy, flipped, epilogue, dx, rest);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::reference;
    use crate::testing::{at_every_level, max_rel_err, pars, random, same_3x3};
    use proptest::prelude::*;

    /// Forward (with each epilogue), both gradients, against the references.
    fn check(g: ConvGeometry, batch: usize, filters: usize, seed: u64) {
        at_every_level(|| check_at_level(g, batch, filters, seed));
    }

    fn check_at_level(g: ConvGeometry, batch: usize, filters: usize, seed: u64) {
        let x = random(batch * g.input_len(), seed);
        let w = random(filters * g.col_rows(), seed + 1);
        let bias = random(filters, seed + 2);
        let dy = random(batch * filters * g.col_cols(), seed + 3);
        let mut workspace = vec![f32::NAN; workspace_len(&g, batch, filters)];
        let mut want = vec![0.0; dy.len()];
        reference::forward(&g, batch, filters, &x, &w, Some(&bias), &mut want);
        let (mut want_dx, mut want_dw) = (vec![0.5; x.len()], vec![0.25; w.len()]);
        let mut want_db = vec![0.0; filters];
        let (dx0, dw0) = (&mut want_dx, &mut want_dw);
        reference::backward(&g, batch, filters, &x, &w, &dy, dx0, dw0, &mut want_db);
        for par in pars() {
            let mut forward_with = |epilogue: Epilogue, y: &mut [f32]| {
                forward(par, &g, batch, filters, &x, &w, epilogue, y, &mut workspace)
            };
            let mut y = vec![f32::NAN; dy.len()];
            let epilogue = Epilogue {
                accumulate: false,
                bias: Some(&bias),
                leaky_slope: None,
            };
            forward_with(epilogue, &mut y);
            assert!(max_rel_err(&y, &want) < 1e-5, "forward {g:?} {filters}");

            let leaky = Epilogue {
                leaky_slope: Some(0.1),
                ..epilogue
            };
            forward_with(leaky, &mut y);
            let want_leaky: Vec<f32> = want
                .iter()
                .map(|&v| if v < 0.0 { 0.1 * v } else { v })
                .collect();
            assert!(max_rel_err(&y, &want_leaky) < 1e-5, "leaky {g:?}");

            let mut sum = dy.clone();
            let add = Epilogue::plain(true);
            forward_with(add, &mut sum);
            let plane = g.col_cols();
            for (i, (s, d)) in sum.iter().zip(&dy).enumerate() {
                let expected = want[i] - bias[i / plane % filters] + d;
                assert!(
                    (s - expected).abs() <= 1e-5 * expected.abs().max(1.0),
                    "accumulate"
                );
            }

            let mut dw = vec![0.25; w.len()];
            weight_gradient(par, &g, batch, filters, &x, &dy, &mut dw, &mut workspace);
            assert!(max_rel_err(&dw, &want_dw) < 1e-4, "weight gradient {g:?}");

            let mut dx = vec![0.5; x.len()];
            input_gradient(par, &g, batch, filters, &w, &dy, &mut dx, &mut workspace);
            assert!(max_rel_err(&dx, &want_dx) < 1e-5, "input gradient {g:?}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        #[test]
        fn direct_matches_reference(
            channels in prop::sample::select(vec![1usize, 3, 8, 17]),
            height in 1usize..12,
            width in 1usize..70,
            batch in 1usize..4,
            filters in 1usize..20,
            seed in any::<u64>(),
        ) {
            check(same_3x3(channels, height, width), batch, filters, seed);
        }
    }

    #[test]
    fn first_layer_shapes() {
        // Widths one either side of a vector and of a three-vector strip, and 416's 26.
        for width in [15, 16, 17, 47, 48, 49, 104] {
            check(same_3x3(3, 5, width), 2, 32, 7);
        }
        check(same_3x3(16, 9, 26), 3, 8, 8);
    }

    /// Shrunk by proptest: more images than weight-gradient tasks (3 bands each) outgrew the
    /// partial gradients' room.
    #[test]
    fn regression_three_images_of_three_bands() {
        check(same_3x3(8, 3, 1), 3, 1, 0);
    }

    #[test]
    fn batches_of_small_images_take_the_forward_over_any_channels() {
        if crate::simd::level() < Level::Avx512 {
            eprintln!(
                "not run: the direct path's choice for batches of small images, AVX-512's (this is {})",
                crate::simd::level()
            );
            return;
        }
        let small = same_3x3(256, 4, 13);
        assert!(forward_pays(&small, 8, 256) && !forward_pays(&small, 1, 256));
        assert!(!pays(Pass::Forward, &small, 256));
        // Too many weights, or too large an image.
        assert!(!forward_pays(&same_3x3(1024, 4, 13), 8, 1024));
        assert!(!forward_pays(&same_3x3(256, 16, 52), 8, 256));
        // Few channels: whatever the batch.
        assert!(forward_pays(&same_3x3(3, 128, 416), 1, 32));
    }

    #[test]
    fn suits_only_same_3x3_stride_1() {
        assert!(suits(&same_3x3(3, 4, 4)));
        for (kernel, stride, pad) in [(1, 1, 0), (3, 2, 1), (3, 1, 0), (5, 1, 2)] {
            let g = ConvGeometry {
                kernel,
                stride,
                pad,
                ..same_3x3(3, 8, 8)
            };
            assert!(!suits(&g), "{g:?}");
        }
    }
}
