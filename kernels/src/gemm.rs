//! GEMM, `C = A B` or `C += A B`, through `faer::linalg::matmul::matmul`.

use crate::Par;
use faer::{linalg::matmul::matmul, Accum, MatMut, MatRef};
use rayon::prelude::*;

/// A read-only f32 matrix over a row-major slice with leading dimension `ld`, possibly seen
/// transposed (which costs nothing: faer takes strides).
#[derive(Debug, Clone, Copy)]
pub struct MatView<'a> {
    pub(crate) data: &'a [f32],
    stored_rows: usize,
    stored_cols: usize,
    pub(crate) ld: usize,
    pub(crate) transposed: bool,
}

impl<'a> MatView<'a> {
    /// `rows x cols`, row `i` starting at `data[i * ld]`. Panics unless `data` holds it.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize, ld: usize) -> Self {
        assert!(
            cols <= ld || rows <= 1,
            "leading dimension {ld} < columns {cols}"
        );
        assert!(
            rows == 0 || cols == 0 || data.len() >= (rows - 1) * ld + cols,
            "a {rows}x{cols} matrix with leading dimension {ld} needs more than {} values",
            data.len()
        );
        Self {
            data,
            stored_rows: rows,
            stored_cols: cols,
            ld,
            transposed: false,
        }
    }

    /// A contiguous row-major `rows x cols` matrix.
    pub fn dense(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::row_major(data, rows, cols, cols)
    }

    /// The transpose of this view.
    pub fn t(self) -> Self {
        Self {
            transposed: !self.transposed,
            ..self
        }
    }

    /// Rows as seen (after any transpose).
    pub fn rows(&self) -> usize {
        if self.transposed {
            self.stored_cols
        } else {
            self.stored_rows
        }
    }

    /// Columns as seen.
    pub fn cols(&self) -> usize {
        if self.transposed {
            self.stored_rows
        } else {
            self.stored_cols
        }
    }

    /// Element `(i, j)` as seen.
    pub fn at(&self, i: usize, j: usize) -> f32 {
        let (r, c) = if self.transposed { (j, i) } else { (i, j) };
        self.data[r * self.ld + c]
    }

    /// Rows `first..first + count` of this view (as seen).
    pub fn row_band(self, first: usize, count: usize) -> Self {
        assert!(
            first + count <= self.rows(),
            "rows {first}..{} of {}",
            first + count,
            self.rows()
        );
        if self.transposed {
            Self {
                data: &self.data[first..],
                stored_cols: count,
                ..self
            }
        } else {
            Self {
                data: &self.data[first * self.ld..],
                stored_rows: count,
                ..self
            }
        }
    }

    fn faer(&self) -> MatRef<'a, f32> {
        let stored = MatRef::from_row_major_slice_with_stride(
            self.data,
            self.stored_rows,
            self.stored_cols,
            self.ld.max(1),
        );
        if self.transposed {
            stored.transpose()
        } else {
            stored
        }
    }
}

/// Products smaller than this many FLOPs run on one thread: splitting them costs more than
/// it saves.
pub(crate) const PARALLEL_FLOPS: f64 = 4e6;
/// Bands of C per thread, at most: the slack that lets a free thread take over a stalled
/// one's work.
const BANDS_PER_THREAD: usize = 8;
/// FLOPs per band of faer's product, at least: each band packs the operand that is not split
/// again, so faer's bands must be larger than those of [`crate::packed`] (training at width
/// 1/4 took 0.87-0.92x the time with 2 bands per thread than with 8 of 2 MFLOP or more).
const FAER_BAND_FLOPS: f64 = 16e6;

/// How many bands a product of `flops` splits into on `threads` threads, each of at least
/// `band_flops`: more than threads, taken as threads come free, since on a shared machine one
/// core can stall for milliseconds and equal halves would make the other wait for it.
pub(crate) fn band_count(threads: usize, flops: f64, band_flops: f64) -> usize {
    (threads * BANDS_PER_THREAD)
        .min((flops / band_flops) as usize)
        .max(threads)
}

/// C's base pointer, shared by the tasks that each write their own band of it.
#[derive(Clone, Copy)]
pub(crate) struct SharedC(pub(crate) *mut f32);
// SAFETY: the bands that tasks write through it are disjoint (each user says why).
unsafe impl Send for SharedC {}
unsafe impl Sync for SharedC {}

impl SharedC {
    /// The value `offset` places past C's start (a method, so that closures capture the
    /// whole `Send` wrapper rather than its raw pointer).
    pub(crate) fn at(self, offset: usize) -> *mut f32 {
        self.0.wrapping_add(offset)
    }
}

/// `C (m x n, row-major, leading dimension ldc) = A B`, or `+= A B` when `accumulate`,
/// through faer's product (inference's convolutions take [`crate::packed`] instead, with
/// their weights packed once).
///
/// With a parallel setting, C is split into bands of rows (or of columns, when C is wider
/// than tall), a few per thread, each computed by a sequential faer product inside the
/// caller's rayon pool by whichever thread is free. Every value of C is then summed in one
/// order whatever the schedule (deterministic for a thread count), and, unlike faer's own
/// parallel product, nothing is allocated per call.
pub fn gemm(par: Par, a: MatView, b: MatView, c: &mut [f32], ldc: usize, accumulate: bool) {
    let (m, k, n) = (a.rows(), a.cols(), b.cols());
    if !check_shapes(m, k, b.rows(), n, c.len(), ldc) {
        return;
    }
    let (threads, flops) = (par.degree(), flops(m, n, k));
    let c = SharedC(c.as_mut_ptr());
    if threads < 2 || flops < PARALLEL_FLOPS {
        // SAFETY: C holds m x n with leading dimension ldc (checked above).
        unsafe { gemm_sequential(a, b, c.0, ldc, accumulate) };
        return;
    }
    let bands = band_count(threads, flops, FAER_BAND_FLOPS);
    // Bands of a multiple of 4 rows or 16 columns keep faer's micro-kernel tiles whole.
    // SAFETY (both): each band is a part of C (checked above) that no other band touches.
    if m >= n {
        let height = m.div_ceil(bands).next_multiple_of(4);
        (0..m.div_ceil(height)).into_par_iter().for_each(|t| {
            let (first, rows) = (t * height, height.min(m - t * height));
            let a = a.row_band(first, rows);
            unsafe { gemm_sequential(a, b, c.at(first * ldc), ldc, accumulate) };
        });
    } else {
        let width = n.div_ceil(bands).next_multiple_of(16);
        (0..n.div_ceil(width)).into_par_iter().for_each(|t| {
            let (first, cols) = (t * width, width.min(n - t * width));
            let b = b.t().row_band(first, cols).t();
            unsafe { gemm_sequential(a, b, c.at(first), ldc, accumulate) };
        });
    }
}

/// Panics unless an `m x k` by `b_rows x n` product fits a C of `c_len` values with leading
/// dimension `ldc`; returns whether there is anything to compute.
pub(crate) fn check_shapes(
    m: usize,
    k: usize,
    b_rows: usize,
    n: usize,
    c_len: usize,
    ldc: usize,
) -> bool {
    assert_eq!(
        b_rows, k,
        "GEMM inner dimensions differ: A is {m}x{k}, B is {b_rows}x{n}"
    );
    if m == 0 || n == 0 {
        return false;
    }
    assert!(
        c_len >= (m - 1) * ldc + n && ldc >= n,
        "C too small for {m}x{n} with ldc {ldc}"
    );
    true
}

/// Runs one small product on the calling thread. faer's x86 kernels keep a packing buffer per
/// thread (sized by the L3 cache), made on the thread's first product; a pool that calls this
/// on each of its workers at start leaves no allocation to the steady state, whichever worker
/// happens to run a band first. Makes our kernels' per-thread buffers likewise (packing, and
/// Winograd's transform scratch).
pub fn warm_up_thread() {
    crate::packed::warm_up_thread();
    crate::winograd::warm_up_thread();
    const SIDE: usize = 96;
    let a = vec![0.0f32; SIDE * SIDE];
    let mut c = vec![0.0f32; SIDE * SIDE];
    let view = MatView::dense(&a, SIDE, SIDE);
    // SAFETY: c holds SIDE x SIDE.
    unsafe { gemm_sequential(view, view, c.as_mut_ptr(), SIDE, false) };
}

/// One faer product on the calling thread.
///
/// # Safety
/// `c` points at an `m x n` C with leading dimension `ldc` that nobody else touches meanwhile.
unsafe fn gemm_sequential(a: MatView, b: MatView, c: *mut f32, ldc: usize, accumulate: bool) {
    let (m, k, n) = (a.rows(), a.cols(), b.cols());
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                // SAFETY: row i of C, as the caller promises.
                unsafe { std::slice::from_raw_parts_mut(c.add(i * ldc), n) }.fill(0.0);
            }
        }
        return;
    }
    // faer 0.24.4 computes wrong values (and can write out of bounds) when the destination is
    // row-major, e.g. for 1x5x1 or 47x49x63 products; with a column-major destination it is
    // right on every shape we tried. So compute C^T = B^T A^T, whose column-major layout is
    // exactly C's row-major one.
    // SAFETY: n x m column-major with column stride ldc is C's row-major m x n, ours alone.
    let c_transposed = unsafe { MatMut::from_raw_parts_mut(c, n, m, 1, ldc as isize) };
    let beta = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    matmul(
        c_transposed,
        beta,
        b.faer().transpose(),
        a.faer().transpose(),
        1.0f32,
        Par::Seq,
    );
}

/// FLOPs of one `m x k` by `k x n` product, counting a multiply-add as two.
pub fn flops(m: usize, n: usize, k: usize) -> f64 {
    2.0 * m as f64 * n as f64 * k as f64
}

/// Plain triple loop.
pub mod reference {
    use crate::Float;

    /// `c[i * n + j] (+)= sum_p a[i * k + p] b[p * n + j]` for dense row-major operands.
    pub fn gemm<T: Float>(
        m: usize,
        n: usize,
        k: usize,
        a: &[T],
        b: &[T],
        c: &mut [T],
        accumulate: bool,
    ) {
        for i in 0..m {
            for j in 0..n {
                let mut sum = T::ZERO;
                for p in 0..k {
                    sum += a[i * k + p] * b[p * n + j];
                }
                c[i * n + j] = if accumulate { c[i * n + j] + sum } else { sum };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::*;
    use proptest::prelude::*;

    fn dense_copy(v: MatView) -> Vec<f32> {
        let mut out = Vec::with_capacity(v.rows() * v.cols());
        for i in 0..v.rows() {
            for j in 0..v.cols() {
                out.push(v.at(i, j));
            }
        }
        out
    }

    fn check(m: usize, n: usize, k: usize, ta: bool, tb: bool, accumulate: bool, seed: u64) {
        let a_store = random(m * k + 3, seed);
        let b_store = random(k * n + 5, seed + 1);
        let a = if ta {
            MatView::dense(&a_store[..m * k], k, m).t()
        } else {
            MatView::dense(&a_store[..m * k], m, k)
        };
        let b = if tb {
            MatView::dense(&b_store[..k * n], n, k).t()
        } else {
            MatView::dense(&b_store[..k * n], k, n)
        };
        let base = random(m * n, seed + 2);
        let mut want = base.clone();
        reference::gemm(
            m,
            n,
            k,
            &dense_copy(a),
            &dense_copy(b),
            &mut want,
            accumulate,
        );
        for par in pars() {
            let mut got = base.clone();
            gemm(par, a, b, &mut got, n, accumulate);
            let tol = 1e-5 * (k as f32).sqrt().max(1.0);
            assert!(
                max_rel_err(&got, &want) < tol,
                "m{m} n{n} k{k} ta{ta} tb{tb} acc{accumulate} {par:?}"
            );
        }
    }

    proptest! {
        #[test]
        fn gemm_matches_reference(
            m in 1usize..70, n in 1usize..70, k in 0usize..70,
            ta: bool, tb: bool, accumulate: bool, seed in any::<u64>(),
        ) {
            check(m, n, k, ta, tb, accumulate, seed);
        }
    }

    #[test]
    fn sizes_one_off_the_tile_sizes() {
        // faer's AVX-512 micro-kernels are 48x4 / 16x8-ish; straddle them in every dimension.
        for &(m, n, k) in &[
            (15, 17, 33),
            (47, 49, 63),
            (49, 31, 65),
            (97, 129, 257),
            (1, 1000, 3),
            // Over the thread threshold: bands of rows, and of columns (no multiple of 16).
            (301, 67, 211),
            (37, 1001, 129),
        ] {
            check(m, n, k, false, false, false, 7);
            check(m, n, k, true, true, true, 8);
        }
    }

    #[test]
    fn shapes_that_break_faers_row_major_destination() {
        for &(m, n, k) in &[(1, 5, 1), (47, 49, 63), (5, 1, 1), (130, 3, 64)] {
            check(m, n, k, false, false, false, 11);
            check(m, n, k, false, true, true, 12);
        }
    }

    #[test]
    fn leading_dimension_leaves_the_gap_untouched() {
        let a = random(2 * 3, 1);
        let b = random(3 * 2, 2);
        let mut c = vec![9.0f32; 2 * 5];
        gemm(
            Par::Seq,
            MatView::dense(&a, 2, 3),
            MatView::dense(&b, 3, 2),
            &mut c,
            5,
            false,
        );
        assert_eq!(&c[2..5], &[9.0; 3]);
        assert_eq!(&c[7..10], &[9.0; 3]);
        let mut want = vec![0.0; 4];
        reference::gemm(2, 2, 3, &a, &b, &mut want, false);
        assert!(max_rel_err(&[c[0], c[1], c[5], c[6]], &want) < 1e-6);
    }
}
