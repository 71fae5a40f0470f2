//! Our own blocked GEMM for CPUs with AVX-512F: `C = A B`, `C += A B`, or for inference
//! `C = leaky(A B + bias)` in one pass, with A optionally packed once ([`PackedMatrix`]) and
//! B optionally an image's column matrix that is never stored ([`Rhs::Im2col`]).
//! Inference's convolutions take it (weights packed at load), and training's input gradients
//! and the forward of its layers of few filters (see [`crate::conv`]); the general
//! [`crate::gemm::gemm`] stays faer's product, which measured faster for the weight gradient,
//! whose B is a transposed column matrix.
//!
//! The blocking is the usual one (Goto / BLIS): for every block of `NC` columns and, within
//! it, of [`KC`] steps of the inner dimension, B is copied into panels of [`NR`] columns
//! (`[panel][k][NR]`, zero-padded) that stay in L2, A into panels of [`MR`] rows
//! (`[panel][k][MR]`), and an `MR x NR` micro-kernel keeps its tile of C in 24 vector
//! registers for the whole block. The last panel of C takes a 16-column micro-kernel where it
//! has at most 16 + `TAIL_COLS` columns, and its last few columns a kernel with rows in the
//! vectors (`PanelSplit`). A [`PackedMatrix`] holds A in exactly that layout, block
//! after block, so inference reads its weights as one sequential stream and never copies
//! them. Threads take bands of C: one band of rows per thread where each has at least
//! `ROW_BAND_MIN_ROWS` rows or C is taller than wide, else bands of columns, a few per
//! thread and each to the first free thread; every band packs the part of B it reads itself.
//! Each value of C is summed in the same order whatever the thread count or band, so results
//! do not depend on the thread count.

use crate::gemm::{band_count, MatView, SharedC, PARALLEL_FLOPS};
use crate::im2col::ConvGeometry;
use crate::simd::{Level, Portable, Simd};
use crate::Par;
use rayon::prelude::*;
use std::cell::RefCell;
use std::ops::Range;

/// Rows of A (and C) per micro-kernel tile.
pub const MR: usize = 12;
/// Columns of B (and C) per micro-kernel tile: two 16-lane vectors.
pub const NR: usize = 32;
/// Steps of the inner dimension per block: a B panel (`KC x NR`, 16 KiB) stays in L1 with an
/// A panel while the block's A panels pass it.
pub const KC: usize = 128;
/// Columns per packed block of B, a multiple of [`NR`]: `KC x NC` floats (256 KiB) stay in L2
/// with the block's `rows x NC` of C, which takes all of the inner dimension before the next
/// block. Against 2048 columns, 256 x 1152 x 1920 on one thread 115 -> 131 GFLOP/s
/// (interleaved runs of both builds).
const NC: usize = 512;
/// Rows per thread at least for C to be split into bands of rows even where it is wider than
/// tall: 256 x 1152 x 1920 and 256 x 512 x 480 on two threads 2-3% faster in two bands of rows
/// than in bands of columns, each of which reads all of A (interleaved in one process; within
/// the noise between two builds), 128 x 576 x 7680 and 128 x 256 x 1920 15-20% slower.
const ROW_BAND_MIN_ROWS: usize = 128;
/// Rows per packed block of A when A is packed on the fly, a multiple of [`MR`]: `MC x KC`
/// floats (132 KiB).
const MC: usize = 264;
/// FLOPs per band of columns, at least, so that a band's work outweighs handing it to a thread.
const BAND_FLOPS: f64 = 2e6;

/// Whether the engine takes this product at the SIMD level in use ([`crate::simd::level`]):
/// where a vector micro-kernel exists (AVX-512F's in assembly, or the portable one on AVX2).
/// The portable micro-kernel also runs at [`Level::Scalar`], where the engine takes faer's
/// product instead.
pub fn available() -> bool {
    crate::simd::level() >= Level::Avx2
}

/// A matrix (inference weights, typically) packed once in the layout the micro-kernel reads:
/// for each block of [`KC`] columns, its panels of [`MR`] rows one after another, each
/// `[k][MR]` with the rows past the last zero.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PackedMatrix {
    data: Vec<f32>,
    rows: usize,
    cols: usize,
}

impl PackedMatrix {
    /// Packs `a`.
    pub fn pack(a: MatView) -> Self {
        let mut packed = Self::default();
        packed.repack(a);
        packed
    }

    /// [`PackedMatrix::repack`], failing instead of aborting where the memory cannot be had
    /// (for weights whose size comes from a file); left empty then.
    pub fn try_repack(&mut self, a: MatView) -> Result<(), crate::AllocError> {
        self.data.clear();
        if let Err(e) = crate::try_room(&mut self.data, a.rows().next_multiple_of(MR) * a.cols()) {
            *self = Self::default();
            return Err(e);
        }
        self.repack(a);
        Ok(())
    }

    /// Packs `a` into this matrix, reusing its allocation.
    pub fn repack(&mut self, a: MatView) {
        self.rows = a.rows();
        self.cols = a.cols();
        let padded_rows = self.rows.next_multiple_of(MR);
        self.data.clear();
        self.data.resize(padded_rows * self.cols, 0.0);
        for k0 in (0..self.cols).step_by(KC) {
            let kc = KC.min(self.cols - k0);
            let block = &mut self.data[k0 * padded_rows..(k0 + kc) * padded_rows];
            for (panel, out) in block.chunks_exact_mut(kc * MR).enumerate() {
                pack_a_panel(a, panel * MR, k0, kc, out);
            }
        }
    }

    /// Rows of the matrix (before padding).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Columns of the matrix.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The `count` consecutive `kc x MR` panels from rows `row0` on (`row0` a multiple of
    /// [`MR`]) in the block of columns starting at `k0` (a multiple of [`KC`]).
    fn panels(&self, row0: usize, k0: usize, kc: usize, count: usize) -> &[f32] {
        let start = k0 * self.rows.next_multiple_of(MR) + row0 * kc;
        &self.data[start..start + count * kc * MR]
    }
}

/// Copies rows `row0..row0 + MR` of `a`, columns `k0..k0 + kc`, into `out[p * MR + i]`,
/// zero past the last row.
fn pack_a_panel(a: MatView, row0: usize, k0: usize, kc: usize, out: &mut [f32]) {
    let rows = MR.min(a.rows().saturating_sub(row0));
    let out = &mut out[..kc * MR];
    if rows < MR {
        out.fill(0.0);
    }
    if a.transposed {
        // Column p of the seen matrix is stored row k0 + p: MR values side by side.
        for (p, out_p) in out.chunks_exact_mut(MR).enumerate() {
            let start = (k0 + p) * a.ld + row0;
            out_p[..rows].copy_from_slice(&a.data[start..start + rows]);
        }
    } else {
        for i in 0..rows {
            let row = &a.data[(row0 + i) * a.ld + k0..][..kc];
            for (p, &v) in row.iter().enumerate() {
                out[p * MR + i] = v;
            }
        }
    }
}

/// `dst = src` for one panel row of exactly [`NR`] values.
#[inline(always)]
fn copy_row(dst: &mut [f32], src: &[f32]) {
    let dst: &mut [f32; NR] = dst.try_into().expect("a panel row");
    let src: &[f32; NR] = src.try_into().expect("a panel row");
    *dst = *src;
}

/// Copies columns `col0..col0 + NR` of `b`, rows `k0..k0 + kc`, into `out[p * NR + j]`, zero
/// past the last column.
fn pack_b_panel(b: MatView, k0: usize, kc: usize, col0: usize, out: &mut [f32]) {
    let cols = NR.min(b.cols() - col0);
    let out = &mut out[..kc * NR];
    if cols < NR {
        out.fill(0.0);
    }
    if b.transposed {
        for j in 0..cols {
            let column = &b.data[(col0 + j) * b.ld + k0..][..kc];
            for (p, &v) in column.iter().enumerate() {
                out[p * NR + j] = v;
            }
        }
    } else {
        for (p, out_p) in out.chunks_exact_mut(NR).enumerate() {
            let start = (k0 + p) * b.ld + col0;
            if cols == NR {
                copy_row(out_p, &b.data[start..start + NR]);
            } else {
                out_p[..cols].copy_from_slice(&b.data[start..start + cols]);
            }
        }
    }
}

/// The right operand of a product.
#[derive(Debug, Clone, Copy)]
pub enum Rhs<'a> {
    /// A matrix.
    View(MatView<'a>),
    /// The column matrix of one image under a convolution (`col_rows x col_cols`, as
    /// [`crate::im2col::im2col`] would write it), read from the image as B is packed so that
    /// it is never stored.
    Im2col {
        /// One image, `[channels][height][width]`.
        image: &'a [f32],
        /// The convolution.
        geometry: &'a ConvGeometry,
    },
}

impl Rhs<'_> {
    fn rows(&self) -> usize {
        match self {
            Rhs::View(b) => b.rows(),
            Rhs::Im2col { geometry, .. } => geometry.col_rows(),
        }
    }

    fn cols(&self) -> usize {
        match self {
            Rhs::View(b) => b.cols(),
            Rhs::Im2col { geometry, .. } => geometry.col_cols(),
        }
    }

    /// Packs rows `k0..k0 + kc` into as many panels as `out` holds, the first at column
    /// `col0` (a panel per `kc x NR` values of `out`).
    fn pack_panels(&self, k0: usize, kc: usize, col0: usize, out: &mut [f32]) {
        for (q, out) in out.chunks_exact_mut(kc * NR).enumerate() {
            self.pack_panel(k0, kc, col0 + q * NR, out);
        }
    }

    /// Copies rows `k0..k0 + kc`, columns `col0..col0 + NR` into `out[p * NR + j]`, zero
    /// past the last column.
    fn pack_panel(&self, k0: usize, kc: usize, col0: usize, out: &mut [f32]) {
        match *self {
            Rhs::View(b) => pack_b_panel(b, k0, kc, col0, out),
            Rhs::Im2col { image, geometry } => {
                pack_im2col_panel(image, geometry, k0, kc, col0, out)
            }
        }
    }
}

/// A run of a panel's columns that lie on one output row: `len` columns from panel column
/// `j`, at output row `oh` from output column `ow`.
#[derive(Clone, Copy, Default)]
struct Run {
    j: usize,
    oh: usize,
    ow: usize,
    len: usize,
}

/// [`Rhs::pack_panel`] of an image's column matrix: row `(c, ki, kj)`, column `(oh, ow)` is
/// pixel `(oh stride + ki - pad, ow stride + kj - pad)` of channel `c`, zero in the padding.
fn pack_im2col_panel(
    image: &[f32],
    g: &ConvGeometry,
    k0: usize,
    kc: usize,
    col0: usize,
    out: &mut [f32],
) {
    let (out_w, kernel) = (g.out_w(), g.kernel);
    let cols = NR.min(g.col_cols() - col0);
    let out = &mut out[..kc * NR];
    if cols < NR {
        out.fill(0.0);
    }
    // The panel's columns cut into runs along output rows, once for all its rows.
    let mut runs = [Run::default(); NR];
    let mut run_count = 0;
    let (mut j, mut oh, mut ow) = (0, col0 / out_w, col0 % out_w);
    while j < cols {
        let len = (out_w - ow).min(cols - j);
        runs[run_count] = Run { j, oh, ow, len };
        run_count += 1;
        j += len;
        (oh, ow) = (oh + 1, 0);
    }
    let runs = &runs[..run_count];
    let (mut c, mut ki, mut kj) = (k0 / (kernel * kernel), k0 / kernel % kernel, k0 % kernel);
    for out_p in out.chunks_exact_mut(NR) {
        let plane = &image[c * g.height * g.width..(c + 1) * g.height * g.width];
        for run in runs {
            let dst = &mut out_p[run.j..run.j + run.len];
            let ih = (run.oh * g.stride + ki).wrapping_sub(g.pad);
            if ih >= g.height {
                dst.fill(0.0);
                continue;
            }
            let row = &plane[ih * g.width..(ih + 1) * g.width];
            // Input column of output column ow + t: (ow + t) stride + kj - pad.
            let first = (run.ow * g.stride + kj) as isize - g.pad as isize;
            if g.stride == 1 {
                // One contiguous stretch, zero where it hangs over either edge.
                let lead = (-first).clamp(0, run.len as isize) as usize;
                let start = (first + lead as isize) as usize;
                let inside = (run.len - lead).min(g.width.saturating_sub(start));
                if inside == NR {
                    // A whole panel row inside the image (the common case of a wide image): a
                    // copy of known length, which compiles to a few vector moves, not a call.
                    copy_row(dst, &row[start..start + NR]);
                    continue;
                }
                dst[..lead].fill(0.0);
                if inside > 0 {
                    dst[lead..lead + inside].copy_from_slice(&row[start..start + inside]);
                }
                dst[lead + inside..].fill(0.0);
            } else {
                for (t, v) in dst.iter_mut().enumerate() {
                    let iw = first + (t * g.stride) as isize;
                    *v = if (0..g.width as isize).contains(&iw) {
                        row[iw as usize]
                    } else {
                        0.0
                    };
                }
            }
        }
        kj += 1;
        if kj == kernel {
            kj = 0;
            ki += 1;
            if ki == kernel {
                ki = 0;
                c += 1;
            }
        }
    }
}

/// What one product does with C besides adding `A B`.
#[derive(Debug, Clone, Copy)]
pub struct Epilogue<'a> {
    /// Add C's previous values (`C += A B`) instead of overwriting them.
    pub accumulate: bool,
    /// Added to every value of row `i` of C: one per row.
    pub bias: Option<&'a [f32]>,
    /// Leaky ReLU with this slope applied last.
    pub leaky_slope: Option<f32>,
}

impl Epilogue<'_> {
    /// `C = A B`, or `C += A B` when `accumulate`.
    pub fn plain(accumulate: bool) -> Self {
        Self {
            accumulate,
            bias: None,
            leaky_slope: None,
        }
    }
}

/// The left operand of a product.
#[derive(Debug, Clone, Copy)]
pub enum Lhs<'a> {
    /// A matrix, packed as the product goes.
    View(MatView<'a>),
    /// A matrix packed once.
    Packed(&'a PackedMatrix),
}

impl Lhs<'_> {
    fn rows(&self) -> usize {
        match self {
            Lhs::View(a) => a.rows(),
            Lhs::Packed(a) => a.rows,
        }
    }

    fn cols(&self) -> usize {
        match self {
            Lhs::View(a) => a.cols(),
            Lhs::Packed(a) => a.cols,
        }
    }
}

/// `C (m x n, row-major, leading dimension ldc) = A B` with `epilogue`. Panics unless this
/// CPU is [`available`], the shapes agree and `ldc` is under `2^31 / MR`.
pub fn gemm(par: Par, a: MatView, b: MatView, c: &mut [f32], ldc: usize, epilogue: Epilogue) {
    product(par, Lhs::View(a), Rhs::View(b), c, ldc, epilogue);
}

/// As [`gemm`] with A packed beforehand and B a matrix or an image's column matrix.
pub fn gemm_packed(
    par: Par,
    a: &PackedMatrix,
    b: Rhs,
    c: &mut [f32],
    ldc: usize,
    epilogue: Epilogue,
) {
    product(par, Lhs::Packed(a), b, c, ldc, epilogue);
}

/// `C = A B` with `epilogue`, for any pair of operands; [`gemm`] and [`gemm_packed`] are its
/// common cases.
pub fn product(par: Par, a: Lhs, b: Rhs, c: &mut [f32], ldc: usize, epilogue: Epilogue) {
    // One level for the whole product: the bands' threads do not see this thread's cap.
    let level = crate::simd::level();
    let (m, k, n) = (a.rows(), a.cols(), b.cols());
    if !crate::gemm::check_shapes(m, k, b.rows(), n, c.len(), ldc) {
        return;
    }
    if let Some(bias) = epilogue.bias {
        assert!(bias.len() >= m, "{} bias values for {m} rows", bias.len());
    }
    // The tail kernel addresses its rows of C by 32-bit offsets.
    assert!(
        ldc <= i32::MAX as usize / MR,
        "a leading dimension of {ldc}"
    );
    if k == 0 {
        for (i, row) in c.chunks_mut(ldc).take(m).enumerate() {
            for v in &mut row[..n] {
                let base = if epilogue.accumulate { *v } else { 0.0 };
                *v = finish(base + epilogue.bias.map_or(0.0, |b| b[i]), epilogue);
            }
        }
        return;
    }
    let shared = SharedC(c.as_mut_ptr());
    let flops = crate::gemm::flops(m, n, k);
    let threads = if flops < PARALLEL_FLOPS {
        1
    } else {
        par.degree()
    };
    // SAFETY: `c` holds m x n with leading dimension ldc (checked above), and the bands given
    // to different tasks are disjoint, so each value has one writer.
    // Every band's thread sizes its tail sums for the tallest band of the product, so that
    // whichever band a thread takes, a shape's second product allocates nothing.
    let band = |rows: Range<usize>, cols: Range<usize>, tallest: usize| {
        with_buffers(|buffers| unsafe {
            let buffers = buffers.split(tallest.div_ceil(MR));
            run_band(level, a, b, shared, ldc, rows, cols, epilogue, buffers)
        })
    };
    if threads < 2 {
        band(0..m, 0..n, m);
        return;
    }
    if n >= m && m < threads * ROW_BAND_MIN_ROWS {
        let width = n
            .div_ceil(band_count(threads, flops, BAND_FLOPS))
            .next_multiple_of(NR);
        (0..n.div_ceil(width))
            .into_par_iter()
            .for_each(|t| band(0..m, t * width..((t + 1) * width).min(n), m));
    } else {
        // One band of rows per thread, each packing all of B again: on two threads of a shared
        // 2-core VM, a B packed once for all bands (read back from L3, or from the other core)
        // and 8 bands took 512 x 2304 x 480, 1024 x 9216 x 120 and 1024 x 4608 x 120 at
        // 228-255 GFLOP/s, this at 278-284 (interleaved medians); 4 bands packing their own,
        // or 2 packing panels lazily into one shared B, fell between.
        let height = m.div_ceil(MR).div_ceil(threads) * MR;
        (0..m.div_ceil(height))
            .into_par_iter()
            .for_each(|t| band(t * height..((t + 1) * height).min(m), 0..n, height));
    }
}

fn finish(v: f32, epilogue: Epilogue) -> f32 {
    match epilogue.leaky_slope {
        Some(slope) if v <= 0.0 => v * slope,
        _ => v,
    }
}

/// Computes the band `rows x cols` of C, block by block.
///
/// # Safety
/// `c` must hold the whole `m x n` C with leading dimension `ldc`, and no other thread may
/// touch the band meanwhile. `rows.start` is a multiple of [`MR`] and `cols.start` of [`NR`].
#[allow(clippy::too_many_arguments)]
// Off x86_64 there is no tail kernel to take the tail sums.
#[cfg_attr(not(target_arch = "x86_64"), allow(unused_variables))]
unsafe fn run_band(
    level: Level,
    a: Lhs,
    b: Rhs,
    c: SharedC,
    ldc: usize,
    rows: Range<usize>,
    cols: Range<usize>,
    epilogue: Epilogue,
    (packed_a, packed_b, tail_sums): BandBuffers,
) {
    let k = a.cols();
    for n0 in cols.clone().step_by(NC) {
        let nc = NC.min(cols.end - n0);
        for k0 in (0..k).step_by(KC) {
            let kc = KC.min(k - k0);
            let store = TileStore {
                accumulate: epilogue.accumulate || k0 > 0,
                add_bias: k0 == 0 && epilogue.bias.is_some(),
                leaky_slope: if k0 + kc == k {
                    epilogue.leaky_slope
                } else {
                    None
                },
            };
            let b_block = &mut packed_b[..nc.div_ceil(NR) * kc * NR];
            b.pack_panels(k0, kc, n0, b_block);
            for m0 in rows.clone().step_by(MC) {
                let mc = MC.min(rows.end - m0);
                if let Lhs::View(a) = a {
                    for (r, out) in packed_a[..mc.div_ceil(MR) * kc * MR]
                        .chunks_exact_mut(kc * MR)
                        .enumerate()
                    {
                        pack_a_panel(a, m0 + r * MR, k0, kc, out);
                    }
                }
                let panels = mc.div_ceil(MR);
                // The A panels from `r` on, in this block.
                let a_panels = |r: usize| match a {
                    Lhs::View(_) => &packed_a[r * kc * MR..panels * kc * MR],
                    Lhs::Packed(p) => p.panels(m0 + r * MR, k0, kc, panels - r),
                };
                // Each B panel stays in L1 while the A panels of the block pass it.
                for q in 0..nc.div_ceil(NR) {
                    let col0 = n0 + q * NR;
                    let b_panel = &b_block[q * kc * NR..(q + 1) * kc * NR];
                    let split = PanelSplit::of(level, NR.min(cols.end - col0));
                    for r in (0..panels).filter(|_| split.vectors > 0) {
                        let row0 = m0 + r * MR;
                        let tile = Tile {
                            rows: MR.min(rows.end - row0),
                            cols: split.vector_cols,
                            ldc,
                        };
                        let bias = epilogue.bias.map(|b| &b[row0..row0 + tile.rows]);
                        // SAFETY: the tile lies inside the band (rows and columns clipped).
                        let c_tile = unsafe { c.0.add(row0 * ldc + col0) };
                        let a_panel = &a_panels(r)[..kc * MR];
                        let portable_args = (kc, a_panel, b_panel, c_tile, tile, bias, store);
                        // SAFETY: each kernel runs only at its level, which this CPU has; the
                        // panels hold kc x MR and kc x NR values; the tile is ours to write.
                        unsafe {
                            match (level, split.vectors) {
                                #[cfg(target_arch = "x86_64")]
                                (Level::Avx512, 2) => {
                                    kernel::<2>(kc, a_panel, b_panel, c_tile, tile, bias, store)
                                }
                                #[cfg(target_arch = "x86_64")]
                                (Level::Avx512, _) => {
                                    kernel::<1>(kc, a_panel, b_panel, c_tile, tile, bias, store)
                                }
                                #[cfg(target_arch = "x86_64")]
                                (Level::Avx2, _) => avx2_kernel(portable_args),
                                _ => portable_kernel(Portable, portable_args),
                            }
                        }
                    }
                    // The tail kernel is AVX-512's: off x86_64 no split has tail columns.
                    #[cfg(target_arch = "x86_64")]
                    if split.tail_cols > 0 {
                        let tail_col0 = col0 + split.vector_cols;
                        for r in (0..panels).step_by(TAIL_PANELS) {
                            let row0 = m0 + r * MR;
                            let count = TAIL_PANELS.min(panels - r);
                            let slot = (row0 - rows.start) / MR * TAIL_COLS * LINE;
                            let tail = TailTile {
                                rows: (count * MR).min(rows.end - row0),
                                cols: split.tail_cols,
                                ldc,
                                first_block: k0 == 0,
                                last_block: k0 + kc == k,
                            };
                            // SAFETY: as above; the tile's rows and tail columns lie in the band.
                            unsafe {
                                tail_kernel(
                                    kc,
                                    a_panels(r),
                                    count,
                                    &b_panel[split.vector_cols..],
                                    &mut tail_sums[slot..slot + count * TAIL_COLS * LINE],
                                    c.0.add(row0 * ldc + tail_col0),
                                    tail,
                                    epilogue.bias.map(|b| &b[row0..]),
                                    epilogue,
                                )
                            }
                        }
                    }
                }
            }
        }
    }
}

/// How the columns of one B panel are computed: the first `vector_cols` by the micro-kernel
/// in `vectors` (0, 1 or 2) vectors a row, and the next `tail_cols` (at most [`TAIL_COLS`]) by
/// [`tail_kernel`], with rows in the vectors. A panel's last columns cost a whole vector a row
/// in the micro-kernel however few they are: the deep layers at 416x128 have 52 columns, 32 +
/// 20, which took 64 lanes, and take 48 and the tail as 32 + 16 + 4: 1024 x 9216 x 52, 1024
/// x 4608 x 52 and 512 x 1024 x 52 9-11% faster on one thread, 6-10% on two; 512 x 2304 x
/// 208 (32 x 6 + 16) 7% (interleaved in one process).
#[derive(Clone, Copy, Debug, PartialEq)]
struct PanelSplit {
    vectors: usize,
    vector_cols: usize,
    tail_cols: usize,
}

impl PanelSplit {
    /// The split at `level`: the tail kernel and the 16-column micro-kernel are AVX-512's;
    /// the portable micro-kernel takes any columns of a panel.
    fn of(level: Level, cols: usize) -> Self {
        if level < Level::Avx512 {
            return Self {
                vectors: 2,
                vector_cols: cols,
                tail_cols: 0,
            };
        }
        let (vectors, vector_cols) = match cols {
            0..=TAIL_COLS => (0, 0),
            c if c <= 16 + TAIL_COLS => (1, c.min(16)),
            c => (2, c),
        };
        Self {
            vectors,
            vector_cols,
            tail_cols: cols - vector_cols,
        }
    }
}

/// Where a micro-kernel's tile of C lies: its size, clipped at C's edges.
#[derive(Clone, Copy)]
struct Tile {
    rows: usize,
    cols: usize,
    ldc: usize,
}

/// How a micro-kernel stores its tile.
#[derive(Clone, Copy)]
struct TileStore {
    accumulate: bool,
    add_bias: bool,
    leaky_slope: Option<f32>,
}

/// `C tile (op)= A panel x B panel` over `kc` steps, on the panel's first `VECTORS` (1 or 2)
/// vectors of 16 columns.
///
/// # Safety
/// The CPU has AVX-512F; `c` points at a tile of `tile.rows x tile.cols` values
/// (`tile.cols <= 16 VECTORS`) with leading dimension `tile.ldc` that nobody else touches;
/// `a` and `b` hold `kc x MR` and `kc x NR`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel<const VECTORS: usize>(
    kc: usize,
    a: &[f32],
    b: &[f32],
    c: *mut f32,
    tile: Tile,
    bias: Option<&[f32]>,
    store: TileStore,
) {
    use std::arch::x86_64::*;
    debug_assert!(a.len() >= kc * MR && b.len() >= kc * NR);
    let (a, b) = (a.as_ptr(), b.as_ptr());
    debug_assert!(tile.cols <= 16 * VECTORS);
    let mut acc = [_mm512_setzero_ps(); 2 * MR];
    // SAFETY: the panels hold kc >= 1 steps (a block is never empty); `acc` holds 2 MR vectors.
    unsafe {
        if VECTORS == 2 {
            accumulate(kc, a, b, acc.as_mut_ptr())
        } else {
            accumulate_half(kc, a, b, acc.as_mut_ptr())
        }
    }
    let lanes = |n: usize| -> __mmask16 { ((1u32 << n.min(16)) - 1) as __mmask16 };
    let (mask0, mask1) = (lanes(tile.cols), lanes(tile.cols.saturating_sub(16)));
    // The constant bound keeps `acc` in registers; rows past the tile are skipped.
    for i in 0..MR {
        if i >= tile.rows {
            break;
        }
        // SAFETY: row i < tile.rows lies in the tile; the masks stop at tile.cols.
        unsafe {
            let row = c.add(i * tile.ldc);
            let (mut v0, mut v1) = (acc[2 * i], acc[2 * i + 1]);
            if store.accumulate {
                v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(mask0, row));
                if VECTORS == 2 {
                    v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(mask1, row.add(16)));
                }
            }
            if let (true, Some(bias)) = (store.add_bias, bias) {
                let bv = _mm512_set1_ps(bias[i]);
                v0 = _mm512_add_ps(v0, bv);
                v1 = _mm512_add_ps(v1, bv);
            }
            if let Some(slope) = store.leaky_slope {
                // max(v, slope v) is v above zero and slope v below, for a slope under 1.
                let s = _mm512_set1_ps(slope);
                v0 = _mm512_max_ps(v0, _mm512_mul_ps(v0, s));
                v1 = _mm512_max_ps(v1, _mm512_mul_ps(v1, s));
            }
            _mm512_mask_storeu_ps(row, mask0, v0);
            if VECTORS == 2 {
                _mm512_mask_storeu_ps(row.add(16), mask1, v1);
            }
        }
    }
}

/// `acc[2 i + h] = Σ_p a[p MR + i] b[p NR + 16 h ..][..16]` over `kc` steps: the micro-kernel's
/// loop, in assembly so that each broadcast of A is loaded once into a register and feeds its
/// two FMAs (14 loads for 24 FMAs a step, 24 accumulators of the 32 registers). The 8 x 32 tile
/// before it took 18 loads for 16 FMAs (a broadcast from memory in each FMA): a loop in L1 ran
/// at 72% of one core's FMA peak against this one's 84%, and the large GEMMs of `bench kernels`
/// gained 2-11%. The A panel after this one is prefetched, since packed weights stream from
/// memory.
///
/// # Safety
/// The CPU has AVX-512F; `kc >= 1`; `a` holds `kc x MR` values, `b` `kc x NR`, `acc` 2 MR vectors.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn accumulate(kc: usize, a: *const f32, b: *const f32, acc: *mut std::arch::x86_64::__m512) {
    const {
        assert!(
            MR == 12 && NR == 32,
            "the assembly is written for 12 x 32 tiles"
        )
    };
    debug_assert!(kc >= 1);
    let next_panel = kc * MR * 4;
    // SAFETY: as the caller promises; the loop reads kc steps of each panel and prefetches
    // (which never faults) one panel ahead.
    unsafe {
        std::arch::asm!(
            "vxorps zmm0, zmm0, zmm0", "vxorps zmm1, zmm1, zmm1",
            "vxorps zmm2, zmm2, zmm2", "vxorps zmm3, zmm3, zmm3",
            "vxorps zmm4, zmm4, zmm4", "vxorps zmm5, zmm5, zmm5",
            "vxorps zmm6, zmm6, zmm6", "vxorps zmm7, zmm7, zmm7",
            "vxorps zmm8, zmm8, zmm8", "vxorps zmm9, zmm9, zmm9",
            "vxorps zmm10, zmm10, zmm10", "vxorps zmm11, zmm11, zmm11",
            "vxorps zmm12, zmm12, zmm12", "vxorps zmm13, zmm13, zmm13",
            "vxorps zmm14, zmm14, zmm14", "vxorps zmm15, zmm15, zmm15",
            "vxorps zmm16, zmm16, zmm16", "vxorps zmm17, zmm17, zmm17",
            "vxorps zmm18, zmm18, zmm18", "vxorps zmm19, zmm19, zmm19",
            "vxorps zmm20, zmm20, zmm20", "vxorps zmm21, zmm21, zmm21",
            "vxorps zmm22, zmm22, zmm22", "vxorps zmm23, zmm23, zmm23",
            "2:",
            "prefetcht0 [{a} + {ahead}]",
            "vmovups zmm24, [{b}]",
            "vmovups zmm25, [{b} + 64]",
            "vbroadcastss zmm26, dword ptr [{a} + 0]",
            "vfmadd231ps zmm0, zmm24, zmm26",
            "vfmadd231ps zmm1, zmm25, zmm26",
            "vbroadcastss zmm27, dword ptr [{a} + 4]",
            "vfmadd231ps zmm2, zmm24, zmm27",
            "vfmadd231ps zmm3, zmm25, zmm27",
            "vbroadcastss zmm26, dword ptr [{a} + 8]",
            "vfmadd231ps zmm4, zmm24, zmm26",
            "vfmadd231ps zmm5, zmm25, zmm26",
            "vbroadcastss zmm27, dword ptr [{a} + 12]",
            "vfmadd231ps zmm6, zmm24, zmm27",
            "vfmadd231ps zmm7, zmm25, zmm27",
            "vbroadcastss zmm26, dword ptr [{a} + 16]",
            "vfmadd231ps zmm8, zmm24, zmm26",
            "vfmadd231ps zmm9, zmm25, zmm26",
            "vbroadcastss zmm27, dword ptr [{a} + 20]",
            "vfmadd231ps zmm10, zmm24, zmm27",
            "vfmadd231ps zmm11, zmm25, zmm27",
            "vbroadcastss zmm26, dword ptr [{a} + 24]",
            "vfmadd231ps zmm12, zmm24, zmm26",
            "vfmadd231ps zmm13, zmm25, zmm26",
            "vbroadcastss zmm27, dword ptr [{a} + 28]",
            "vfmadd231ps zmm14, zmm24, zmm27",
            "vfmadd231ps zmm15, zmm25, zmm27",
            "vbroadcastss zmm26, dword ptr [{a} + 32]",
            "vfmadd231ps zmm16, zmm24, zmm26",
            "vfmadd231ps zmm17, zmm25, zmm26",
            "vbroadcastss zmm27, dword ptr [{a} + 36]",
            "vfmadd231ps zmm18, zmm24, zmm27",
            "vfmadd231ps zmm19, zmm25, zmm27",
            "vbroadcastss zmm26, dword ptr [{a} + 40]",
            "vfmadd231ps zmm20, zmm24, zmm26",
            "vfmadd231ps zmm21, zmm25, zmm26",
            "vbroadcastss zmm27, dword ptr [{a} + 44]",
            "vfmadd231ps zmm22, zmm24, zmm27",
            "vfmadd231ps zmm23, zmm25, zmm27",
            "add {a}, 48",
            "add {b}, 128",
            "dec {k}",
            "jnz 2b",
            "vmovups [{acc} + 0], zmm0", "vmovups [{acc} + 64], zmm1",
            "vmovups [{acc} + 128], zmm2", "vmovups [{acc} + 192], zmm3",
            "vmovups [{acc} + 256], zmm4", "vmovups [{acc} + 320], zmm5",
            "vmovups [{acc} + 384], zmm6", "vmovups [{acc} + 448], zmm7",
            "vmovups [{acc} + 512], zmm8", "vmovups [{acc} + 576], zmm9",
            "vmovups [{acc} + 640], zmm10", "vmovups [{acc} + 704], zmm11",
            "vmovups [{acc} + 768], zmm12", "vmovups [{acc} + 832], zmm13",
            "vmovups [{acc} + 896], zmm14", "vmovups [{acc} + 960], zmm15",
            "vmovups [{acc} + 1024], zmm16", "vmovups [{acc} + 1088], zmm17",
            "vmovups [{acc} + 1152], zmm18", "vmovups [{acc} + 1216], zmm19",
            "vmovups [{acc} + 1280], zmm20", "vmovups [{acc} + 1344], zmm21",
            "vmovups [{acc} + 1408], zmm22", "vmovups [{acc} + 1472], zmm23",
            a = inout(reg) a => _,
            b = inout(reg) b => _,
            k = inout(reg) kc => _,
            ahead = in(reg) next_panel,
            acc = in(reg) acc,
            out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _,
            out("zmm4") _, out("zmm5") _, out("zmm6") _, out("zmm7") _,
            out("zmm8") _, out("zmm9") _, out("zmm10") _, out("zmm11") _,
            out("zmm12") _, out("zmm13") _, out("zmm14") _, out("zmm15") _,
            out("zmm16") _, out("zmm17") _, out("zmm18") _, out("zmm19") _,
            out("zmm20") _, out("zmm21") _, out("zmm22") _, out("zmm23") _,
            out("zmm24") _, out("zmm25") _, out("zmm26") _, out("zmm27") _,
            options(nostack),
        );
    }
}

/// [`accumulate`] on the first 16 columns of the B panel into `acc[2 i]`: 12 FMAs a step, each
/// with its broadcast of A from memory, since each feeds one FMA. Its loads bound it (13 for
/// 12 FMAs): in L1 it runs at 71% of one core's peak against [`accumulate`]'s 84%, so a step
/// takes 0.6 of the time of the two vectors a row that a panel's last 5-20 columns took.
///
/// # Safety
/// As [`accumulate`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn accumulate_half(
    kc: usize,
    a: *const f32,
    b: *const f32,
    acc: *mut std::arch::x86_64::__m512,
) {
    debug_assert!(kc >= 1);
    let next_panel = kc * MR * 4;
    // SAFETY: as the caller promises; the loop reads kc steps of each panel and prefetches
    // (which never faults) one panel ahead.
    unsafe {
        std::arch::asm!(
            "vxorps zmm0, zmm0, zmm0",
            "vxorps zmm1, zmm1, zmm1",
            "vxorps zmm2, zmm2, zmm2",
            "vxorps zmm3, zmm3, zmm3",
            "vxorps zmm4, zmm4, zmm4",
            "vxorps zmm5, zmm5, zmm5",
            "vxorps zmm6, zmm6, zmm6",
            "vxorps zmm7, zmm7, zmm7",
            "vxorps zmm8, zmm8, zmm8",
            "vxorps zmm9, zmm9, zmm9",
            "vxorps zmm10, zmm10, zmm10",
            "vxorps zmm11, zmm11, zmm11",
            "2:",
            "prefetcht0 [{a} + {ahead}]",
            "vmovups zmm24, [{b}]",
            "vfmadd231ps zmm0, zmm24, dword ptr [{a} + 0]{{1to16}}",
            "vfmadd231ps zmm1, zmm24, dword ptr [{a} + 4]{{1to16}}",
            "vfmadd231ps zmm2, zmm24, dword ptr [{a} + 8]{{1to16}}",
            "vfmadd231ps zmm3, zmm24, dword ptr [{a} + 12]{{1to16}}",
            "vfmadd231ps zmm4, zmm24, dword ptr [{a} + 16]{{1to16}}",
            "vfmadd231ps zmm5, zmm24, dword ptr [{a} + 20]{{1to16}}",
            "vfmadd231ps zmm6, zmm24, dword ptr [{a} + 24]{{1to16}}",
            "vfmadd231ps zmm7, zmm24, dword ptr [{a} + 28]{{1to16}}",
            "vfmadd231ps zmm8, zmm24, dword ptr [{a} + 32]{{1to16}}",
            "vfmadd231ps zmm9, zmm24, dword ptr [{a} + 36]{{1to16}}",
            "vfmadd231ps zmm10, zmm24, dword ptr [{a} + 40]{{1to16}}",
            "vfmadd231ps zmm11, zmm24, dword ptr [{a} + 44]{{1to16}}",
            "add {a}, 48",
            "add {b}, 128",
            "dec {k}",
            "jnz 2b",
            "vmovups [{acc} + 0], zmm0",
            "vmovups [{acc} + 128], zmm1",
            "vmovups [{acc} + 256], zmm2",
            "vmovups [{acc} + 384], zmm3",
            "vmovups [{acc} + 512], zmm4",
            "vmovups [{acc} + 640], zmm5",
            "vmovups [{acc} + 768], zmm6",
            "vmovups [{acc} + 896], zmm7",
            "vmovups [{acc} + 1024], zmm8",
            "vmovups [{acc} + 1152], zmm9",
            "vmovups [{acc} + 1280], zmm10",
            "vmovups [{acc} + 1408], zmm11",
            a = inout(reg) a => _,
            b = inout(reg) b => _,
            k = inout(reg) kc => _,
            ahead = in(reg) next_panel,
            acc = in(reg) acc,
            out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _,
            out("zmm4") _, out("zmm5") _, out("zmm6") _, out("zmm7") _,
            out("zmm8") _, out("zmm9") _, out("zmm10") _, out("zmm11") _,
            out("zmm24") _,
            options(nostack),
        );
    }
}

/// Rows of C per tile of [`portable_kernel`]: with two vectors a row, 12 accumulators of
/// AVX2's 16 registers, 2 loads of B and 6 broadcasts of A for 12 FMAs a step.
const PORTABLE_ROWS: usize = 6;

/// What a micro-kernel takes: the steps, the A and B panels, C's tile and how to store it.
type KernelArgs<'a> = (
    usize,
    &'a [f32],
    &'a [f32],
    *mut f32,
    Tile,
    Option<&'a [f32]>,
    TileStore,
);

/// [`kernel`] over [`Simd`]: `C tile (op)= A panel x B panel` over `kc` steps for a tile of up
/// to `MR x NR`, in tiles of [`PORTABLE_ROWS`] rows by two vectors of columns, each summed over
/// all of `kc` in registers. Rows and columns past the tile are computed from the panels'
/// zero padding and never stored. The next A panel is prefetched, a line a step, as packed
/// weights stream from memory.
///
/// # Safety
/// As [`kernel`], with `S` a proof that the CPU runs its instructions, `tile.cols <= NR`.
#[inline(always)]
unsafe fn portable_kernel<S: Simd>(s: S, (kc, a, b, c, tile, bias, store): KernelArgs) {
    const { assert!(MR.is_multiple_of(PORTABLE_ROWS)) };
    let width = 2 * S::LANES;
    debug_assert!(a.len() >= kc * MR && b.len() >= kc * NR && NR.is_multiple_of(width));
    debug_assert!(tile.rows <= MR && tile.cols <= NR);
    let (a, b) = (a.as_ptr(), b.as_ptr());
    for r0 in (0..tile.rows).step_by(PORTABLE_ROWS) {
        for c0 in (0..tile.cols).step_by(width) {
            let mut acc = [[s.zero(); 2]; PORTABLE_ROWS];
            let prefetch = r0 == 0 && c0 == 0;
            for k in 0..kc {
                // SAFETY: step k < kc of both panels: B's columns c0 + width <= NR, A's rows
                // r0 + PORTABLE_ROWS <= MR. A prefetch never faults (`wrapping_add`).
                unsafe {
                    if prefetch {
                        s.prefetch(a.wrapping_add((kc + k) * MR));
                    }
                    let b_row = b.add(k * NR + c0);
                    let (b0, b1) = (s.load(b_row), s.load(b_row.add(S::LANES)));
                    let a_col = a.add(k * MR + r0);
                    for (i, acc) in acc.iter_mut().enumerate() {
                        let ai = s.splat(*a_col.add(i));
                        acc[0] = s.mul_add(ai, b0, acc[0]);
                        acc[1] = s.mul_add(ai, b1, acc[1]);
                    }
                }
            }
            for (i, acc) in acc.iter().enumerate() {
                if r0 + i >= tile.rows {
                    break;
                }
                let cols = tile.cols - c0;
                for (h, &sum) in acc.iter().enumerate() {
                    let n = cols.saturating_sub(h * S::LANES).min(S::LANES);
                    if n == 0 {
                        break;
                    }
                    // SAFETY: row r0 + i and columns c0 + h LANES .. + n lie in the tile.
                    unsafe {
                        let out = c.add((r0 + i) * tile.ldc + c0 + h * S::LANES);
                        let mut v = sum;
                        if store.accumulate {
                            let old = if n == S::LANES {
                                s.load(out)
                            } else {
                                s.load_first(out, n)
                            };
                            v = s.add(v, old);
                        }
                        if let (true, Some(bias)) = (store.add_bias, bias) {
                            v = s.add(v, s.splat(bias[r0 + i]));
                        }
                        if let Some(slope) = store.leaky_slope {
                            v = s.leaky(v, slope);
                        }
                        s.store_first(out, v, n);
                    }
                }
            }
        }
    }
}

/// [`portable_kernel`] on AVX2 with FMA.
///
/// # Safety
/// As [`portable_kernel`]; the CPU has AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn avx2_kernel(args: KernelArgs) {
    // SAFETY: as the caller promises; the CPU has AVX2 and FMA.
    unsafe { portable_kernel(crate::simd::Avx2::new_unchecked(), args) }
}

/// Panels of A per call of [`tail_kernel`]: 4 A vectors and 4 broadcasts of B feed 16 FMAs a step.
#[cfg(target_arch = "x86_64")]
const TAIL_PANELS: usize = 4;
/// Columns of B, at most, that [`tail_kernel`] takes.
const TAIL_COLS: usize = 4;

/// Where a [`tail_kernel`] tile of C lies, and which block of the inner dimension this is.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct TailTile {
    rows: usize,
    cols: usize,
    ldc: usize,
    first_block: bool,
    last_block: bool,
}

/// `C tile (op)= A panels x B columns` over `kc` steps for up to [`TAIL_COLS`] columns of B,
/// with rows of A in the vectors (each panel's MR rows in 12 of 16 lanes): the columns that
/// would fill a whole vector a row in the micro-kernel and use few of its lanes. The sums of
/// the blocks before the last are kept in `sums` (`[panel][column][16]`), since a block's
/// sums lie across the rows of C and C is written once, from the last block.
///
/// # Safety
/// The CPU has AVX-512F; `a` holds `count <= TAIL_PANELS` panels of `kc x MR`, `b` a panel's
/// `kc` rows of `NR` (read at columns `..TAIL_COLS`); `c` points at a tile of `tile.rows x
/// tile.cols` values with leading dimension `tile.ldc` that nobody else touches; `bias` holds
/// `tile.rows` values where given.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn tail_kernel(
    kc: usize,
    a: &[f32],
    count: usize,
    b: &[f32],
    sums: &mut [f32],
    c: *mut f32,
    tile: TailTile,
    bias: Option<&[f32]>,
    epilogue: Epilogue,
) {
    use std::arch::x86_64::*;
    debug_assert!(a.len() >= count * kc * MR && b.len() >= (kc - 1) * NR + TAIL_COLS);
    debug_assert!(sums.len() >= count * TAIL_COLS * LINE && tile.cols <= TAIL_COLS);
    let mut acc = [_mm512_setzero_ps(); TAIL_PANELS * TAIL_COLS];
    // SAFETY: `a` holds `count` panels of kc steps, `b` kc rows, as the caller promises.
    unsafe {
        match count {
            1 => accumulate_tail::<1>(kc, a.as_ptr(), b.as_ptr(), &mut acc),
            2 => accumulate_tail::<2>(kc, a.as_ptr(), b.as_ptr(), &mut acc),
            3 => accumulate_tail::<3>(kc, a.as_ptr(), b.as_ptr(), &mut acc),
            _ => accumulate_tail::<4>(kc, a.as_ptr(), b.as_ptr(), &mut acc),
        }
    }
    let sums = &mut sums[..count * TAIL_COLS * LINE];
    for (v, running) in acc.iter_mut().zip(sums.chunks_exact_mut(LINE)) {
        // SAFETY: each chunk holds 16 floats.
        unsafe {
            if !tile.first_block {
                *v = _mm512_add_ps(*v, _mm512_loadu_ps(running.as_ptr()));
            }
            if !tile.last_block {
                _mm512_storeu_ps(running.as_mut_ptr(), *v);
            }
        }
    }
    if !tile.last_block {
        return;
    }
    // Column j of panel p goes to rows 12 p.. of C, a row apart.
    let offsets = _mm512_mullo_epi32(
        _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 0, 0, 0, 0),
        _mm512_set1_epi32(tile.ldc as i32),
    );
    for (p, columns) in acc.chunks_exact(TAIL_COLS).take(count).enumerate() {
        let rows = tile.rows.saturating_sub(p * MR).min(MR);
        let mask = ((1u32 << rows) - 1) as __mmask16;
        // SAFETY: the masks keep to the tile's rows, which with its columns are ours; `bias`
        // holds a value for each of them.
        unsafe {
            let bias = bias.map(|b| _mm512_maskz_loadu_ps(mask, b.as_ptr().add(p * MR)));
            for (col, &sum) in columns.iter().enumerate().take(tile.cols) {
                let out = c.add(p * MR * tile.ldc + col);
                let mut v = sum;
                if epilogue.accumulate {
                    let old = _mm512_mask_i32gather_ps::<4>(sum, mask, offsets, out);
                    v = _mm512_add_ps(v, old);
                }
                if let Some(bias) = bias {
                    v = _mm512_add_ps(v, bias);
                }
                if let Some(slope) = epilogue.leaky_slope {
                    v = _mm512_max_ps(v, _mm512_mul_ps(v, _mm512_set1_ps(slope)));
                }
                _mm512_mask_i32scatter_ps::<4>(out, mask, offsets, v);
            }
        }
    }
}

/// `acc[TAIL_COLS p + j]` lane i `= Σ_k a[p kc MR + k MR + i] b[k NR + j]` for the `P` panels.
///
/// # Safety
/// The CPU has AVX-512F; `a` holds `P` panels of `kc x MR`, `b` `kc` rows of `NR`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn accumulate_tail<const P: usize>(
    kc: usize,
    a: *const f32,
    b: *const f32,
    acc: &mut [std::arch::x86_64::__m512; TAIL_PANELS * TAIL_COLS],
) {
    use std::arch::x86_64::*;
    const ROWS: __mmask16 = (1 << MR) - 1;
    let mut sums = [_mm512_setzero_ps(); TAIL_PANELS * TAIL_COLS];
    for k in 0..kc {
        // SAFETY: k < kc steps of each panel and row of B.
        unsafe {
            let b_row = b.add(k * NR);
            let bj: [__m512; TAIL_COLS] = std::array::from_fn(|j| _mm512_set1_ps(*b_row.add(j)));
            for p in 0..P {
                let av = _mm512_maskz_loadu_ps(ROWS, a.add((p * kc + k) * MR));
                for j in 0..TAIL_COLS {
                    sums[p * TAIL_COLS + j] = _mm512_fmadd_ps(av, bj[j], sums[p * TAIL_COLS + j]);
                }
            }
        }
    }
    *acc = sums;
}

/// One thread's packing buffers, at their full size from first use so that the steady state
/// allocates nothing.
struct Buffers {
    storage: Vec<f32>,
    /// [`tail_kernel`]'s running sums for a band: for [`TAIL_RESERVED_ROWS`] from first use,
    /// grown for a product whose bands are taller.
    tail_sums: Vec<f32>,
}

/// The buffers of one band: for packing A and B, and the tail sums.
type BandBuffers<'a> = (&'a mut [f32], &'a mut [f32], &'a mut [f32]);

/// Rows of C per band for which every thread makes its tail sums with its buffers (86 KiB),
/// so that a thread needs no allocation when it first takes a band of a product whose bands
/// are no taller: every product of inference (at most 1024 filters).
const TAIL_RESERVED_ROWS: usize = 4096;

/// Floats in one 64-byte cache line: the buffers start on one.
const LINE: usize = 16;

impl Buffers {
    const A_LEN: usize = MC * KC;
    const B_LEN: usize = NC * KC;

    fn new() -> Self {
        Self {
            storage: vec![0.0; Self::A_LEN + Self::B_LEN + LINE],
            tail_sums: vec![0.0; TAIL_RESERVED_ROWS.div_ceil(MR) * TAIL_COLS * LINE],
        }
    }

    /// The buffers for packing A and B, and the tail sums of a band of `panels` panels.
    fn split(&mut self, panels: usize) -> BandBuffers<'_> {
        let skip = self.storage.as_ptr().align_offset(LINE * 4).min(LINE);
        let (a, b) = self.storage[skip..].split_at_mut(Self::A_LEN);
        let tail_len = panels * TAIL_COLS * LINE;
        if self.tail_sums.len() < tail_len {
            self.tail_sums.resize(tail_len, 0.0);
        }
        (a, &mut b[..Self::B_LEN], &mut self.tail_sums[..tail_len])
    }
}

thread_local! {
    static BUFFERS: RefCell<Option<Buffers>> = const { RefCell::new(None) };
}

fn with_buffers<R>(f: impl FnOnce(&mut Buffers) -> R) -> R {
    BUFFERS.with(|cell| {
        let mut slot = cell.borrow_mut();
        f(slot.get_or_insert_with(Buffers::new))
    })
}

/// Makes this thread's packing buffers now (see [`crate::gemm::warm_up_thread`]).
pub fn warm_up_thread() {
    with_buffers(|_| ());
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gemm::reference;
    use crate::testing::*;
    use proptest::prelude::*;

    /// Runs `check` at every SIMD level this CPU runs, reporting the others as not run.
    fn at_each_level(what: &str, check: impl FnMut(Level)) {
        crate::simd::for_each_runnable_level(&format!("packed GEMM: {what}"), check);
    }

    fn view(store: &[f32], rows: usize, cols: usize, transposed: bool) -> MatView<'_> {
        if transposed {
            MatView::dense(&store[..rows * cols], cols, rows).t()
        } else {
            MatView::dense(&store[..rows * cols], rows, cols)
        }
    }

    fn dense(v: MatView) -> Vec<f32> {
        (0..v.rows())
            .flat_map(|i| (0..v.cols()).map(move |j| v.at(i, j)))
            .collect()
    }

    #[allow(clippy::too_many_arguments)]
    fn check(
        m: usize,
        n: usize,
        k: usize,
        ta: bool,
        tb: bool,
        accumulate: bool,
        with_bias: bool,
        leaky: bool,
        seed: u64,
    ) {
        let a_store = random(m * k, seed);
        let b_store = random(k * n, seed + 1);
        let bias = random(m, seed + 2);
        let (a, b) = (view(&a_store, m, k, ta), view(&b_store, k, n, tb));
        let ldc = n + 3;
        let base = random(m * ldc, seed + 3);
        let mut want: Vec<f32> = (0..m * n).map(|i| base[i / n * ldc + i % n]).collect();
        reference::gemm(m, n, k, &dense(a), &dense(b), &mut want, accumulate);
        for (i, v) in want.iter_mut().enumerate() {
            if with_bias {
                *v += bias[i / n];
            }
            if leaky && *v < 0.0 {
                *v *= 0.1;
            }
        }
        let epilogue = Epilogue {
            accumulate,
            bias: with_bias.then_some(bias.as_slice()),
            leaky_slope: leaky.then_some(0.1),
        };
        let packed = PackedMatrix::pack(a);
        let tol = 1e-5 * (k as f32).sqrt().max(1.0);
        for par in pars() {
            for prepacked in [false, true] {
                let mut got = base.clone();
                if prepacked {
                    gemm_packed(par, &packed, Rhs::View(b), &mut got, ldc, epilogue);
                } else {
                    gemm(par, a, b, &mut got, ldc, epilogue);
                }
                let seen: Vec<f32> = (0..m * n).map(|i| got[i / n * ldc + i % n]).collect();
                let what = format!(
                    "m{m} n{n} k{k} ta{ta} tb{tb} acc{accumulate} bias{with_bias} \
                     leaky{leaky} prepacked{prepacked} {par:?}"
                );
                assert!(max_rel_err(&seen, &want) < tol, "{what}");
                // The gap between rows (ldc > n) is never written.
                for i in 0..m {
                    assert_eq!(
                        &got[i * ldc + n..(i + 1) * ldc],
                        &base[i * ldc + n..(i + 1) * ldc]
                    );
                }
            }
        }
    }

    proptest! {
        #[test]
        fn packed_gemm_matches_reference(
            m in 1usize..40, n in 1usize..80, k in 0usize..40,
            ta: bool, tb: bool, accumulate: bool, with_bias: bool, leaky: bool,
            seed in any::<u64>(),
        ) {
            at_every_level(|| check(m, n, k, ta, tb, accumulate, with_bias, leaky, seed));
        }
    }

    #[test]
    fn blocks_one_off_their_sizes() {
        at_each_level("blocks one off their sizes", |_| {
            // Straddle MR, NR, KC, MC and NC, and the thread bands, in every dimension.
            for &(m, n, k) in &[
                (MR + 1, NR - 1, KC + 1),
                (MC + MR + 3, NR + 1, KC - 1),
                (3, NC + NR + 5, 2 * KC + 7),
                (MC * 2 + 1, 2 * NC + 1, 5),
                (1, 1, KC * 3),
                // Taller than wide and large enough for threads: a band of rows per thread.
                (2 * MC + MR + 3, 2 * NR + 5, 2 * KC + 7),
                // Wider than tall with enough rows for a band of rows per thread on two threads,
                // and more than NC columns.
                (2 * ROW_BAND_MIN_ROWS + MR + 1, NC + 2 * NR + 3, KC + 5),
                // A last panel of 16 + TAIL_COLS columns (the tail kernel beside the half-width
                // micro-kernel) over several blocks of K and of rows, with a group of fewer than
                // TAIL_PANELS panels at the end of each block of rows.
                (MC + 5 * MR + 1, NR + 16 + TAIL_COLS, 2 * KC + 3),
                // Columns for the tail kernel alone, one whole panel before them.
                (3 * MR, NR + TAIL_COLS, KC),
            ] {
                check(m, n, k, false, false, false, true, true, 5);
                check(m, n, k, true, true, true, false, false, 6);
            }
        });
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        at_each_level("thread count", |_| {
            // Wider than tall (bands of columns; of rows on two threads for the third) and taller
            // than wide (bands of rows), the last two with columns for the tail kernel.
            for (m, n, k) in [
                (200, 300, 600),
                (600, 70, 300),
                (300, 700, 200),
                (600, 52, 300),
                (600, 36, 300),
            ] {
                let a = random(m * k, 1);
                let b = random(k * n, 2);
                let mut outputs = Vec::new();
                for par in [Par::Seq, Par::rayon(2), Par::rayon(3)] {
                    let mut c = vec![0.0; m * n];
                    gemm(
                        par,
                        MatView::dense(&a, m, k),
                        MatView::dense(&b, k, n),
                        &mut c,
                        n,
                        Epilogue::plain(false),
                    );
                    outputs.push(c);
                }
                assert!(outputs.windows(2).all(|w| w[0] == w[1]), "m{m} n{n} k{k}");
            }
        });
    }

    #[test]
    fn threaded_im2col_operand_matches_the_reference() {
        at_each_level("threaded im2col operand", |_| {
            // A deep layer on a small image (a band of rows per thread) and a shallow one on a
            // wide image (bands of columns), both over the thread threshold, with a column count
            // that is no multiple of NR.
            for (channels, height, width, filters) in [(300, 5, 7, 600), (16, 23, 97, 24)] {
                let g = same_3x3(channels, height, width);
                let (k, n) = (g.col_rows(), g.col_cols());
                let image = random(g.input_len(), 7);
                let mut col = vec![0.0; k * n];
                crate::im2col::reference::im2col(&image, &g, &mut col);
                let a = random(filters * k, 8);
                let mut want = vec![0.0; filters * n];
                reference::gemm(filters, n, k, &a, &col, &mut want, false);
                let packed = PackedMatrix::pack(MatView::dense(&a, filters, k));
                let mut outputs = Vec::new();
                for par in [Par::Seq, Par::rayon(2), Par::rayon(3)] {
                    let mut got = vec![f32::NAN; filters * n];
                    let b = Rhs::Im2col {
                        image: &image,
                        geometry: &g,
                    };
                    gemm_packed(par, &packed, b, &mut got, n, Epilogue::plain(false));
                    let tol = 1e-5 * (k as f32).sqrt();
                    assert!(max_rel_err(&got, &want) < tol, "{g:?} {par:?}");
                    outputs.push(got);
                }
                assert!(outputs.windows(2).all(|w| w[0] == w[1]), "{g:?}");
            }
        });
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn im2col_operand_equals_the_stored_column_matrix(
            channels in 1usize..20, height in 1usize..40, width in 1usize..40,
            kernel in prop::sample::select(vec![1usize, 3]), stride in 1usize..3,
            pad in 0usize..2, filters in 1usize..20, seed in any::<u64>(),
        ) {
            let g = ConvGeometry { channels, height, width, kernel, stride, pad };
            prop_assume!(g.is_valid());
            at_every_level(|| im2col_operand_case(&g, filters, seed));
        }
    }

    fn im2col_operand_case(g: &ConvGeometry, filters: usize, seed: u64) {
        let (k, n) = (g.col_rows(), g.col_cols());
        let image = random(g.input_len(), seed);
        let mut col = vec![0.0; k * n];
        crate::im2col::reference::im2col(&image, g, &mut col);
        let a = random(filters * k, seed + 1);
        let packed = PackedMatrix::pack(MatView::dense(&a, filters, k));
        let (mut want, mut got) = (vec![0.0; filters * n], vec![f32::NAN; filters * n]);
        let plain = Epilogue::plain(false);
        let (a, col) = (MatView::dense(&a, filters, k), MatView::dense(&col, k, n));
        gemm(Par::Seq, a, col, &mut want, n, plain);
        for par in pars() {
            let b = Rhs::Im2col {
                image: &image,
                geometry: g,
            };
            gemm_packed(par, &packed, b, &mut got, n, plain);
            assert_eq!(got, want, "{g:?} {par:?} at {}", crate::simd::level());
        }
    }

    #[test]
    fn regression_padded_pointwise_column() {
        // Shrunk from the property above: a 1x1 kernel with padding over a one-pixel-wide
        // image, where every run hangs over both edges.
        let g = ConvGeometry {
            channels: 1,
            height: 7,
            width: 1,
            kernel: 1,
            stride: 1,
            pad: 1,
        };
        let image = random(g.input_len(), 0);
        let mut col = vec![0.0; g.col_len()];
        crate::im2col::reference::im2col(&image, &g, &mut col);
        let mut packed = vec![f32::NAN; NR];
        let b = Rhs::Im2col {
            image: &image,
            geometry: &g,
        };
        b.pack_panel(0, 1, 0, &mut packed);
        assert_eq!(&packed[..col.len()], &col[..]);
        assert!(packed[col.len()..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn regression_tail_column_with_bias() {
        // Shrunk from `packed_gemm_matches_reference` while the tail kernel was written: one
        // column past a half-width tile, with a bias.
        at_each_level("tail column with bias", |_| {
            check(1, 17, 1, false, false, false, true, false, 0)
        });
    }

    #[test]
    fn panel_columns_split_between_the_kernels() {
        let split = |cols| {
            let s = PanelSplit::of(Level::Avx512, cols);
            (s.vectors, s.vector_cols, s.tail_cols)
        };
        for level in [Level::Scalar, Level::Avx2] {
            for cols in 1..=NR {
                let s = PanelSplit::of(level, cols);
                assert_eq!((s.vectors, s.vector_cols, s.tail_cols), (2, cols, 0));
            }
        }
        assert_eq!(split(1), (0, 0, 1));
        assert_eq!(split(TAIL_COLS), (0, 0, TAIL_COLS));
        assert_eq!(split(TAIL_COLS + 1), (1, TAIL_COLS + 1, 0));
        assert_eq!(split(16), (1, 16, 0));
        assert_eq!(split(17), (1, 16, 1));
        assert_eq!(split(16 + TAIL_COLS), (1, 16, TAIL_COLS));
        assert_eq!(split(16 + TAIL_COLS + 1), (2, 16 + TAIL_COLS + 1, 0));
        assert_eq!(split(NR), (2, NR, 0));
    }

    #[test]
    fn repacking_reuses_and_matches_a_fresh_pack() {
        let a = random(21 * 300, 3);
        let view = MatView::dense(&a, 21, 300);
        let mut packed = PackedMatrix::pack(MatView::dense(&a[..5 * 7], 5, 7));
        packed.repack(view);
        assert_eq!(packed, PackedMatrix::pack(view));
        assert_eq!((packed.rows(), packed.cols()), (21, 300));
    }
}
