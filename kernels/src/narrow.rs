//! `C = A B` for a B of few columns, on CPUs with AVX-512F: C's rows in vectors and B's
//! values broadcast, the transpose of [`crate::packed`]'s arrangement. With B 14 columns wide
//! (the 2x2 tiles of a 13x4 image in Winograd's products) [`crate::packed`] fills 14 of its 32
//! lanes of columns, so more than half of its multiplies are of padding; here every lane holds
//! a row of A, and each value of A, which streams from memory, is read once and used for all
//! of B's columns. Sixteen such 1024 x 1024 x 14 products (Winograd's, for a layer of 1024
//! channels) on two threads took 0.50x the time of [`crate::packed`]'s (3.7 against 7.7 ms,
//! about 18 GB/s of weights: near the machine's memory bandwidth), 0.72-0.85x at 16 to 24
//! columns, and longer from about 28 (see [`MAX_COLUMNS`]).
//!
//! A is packed once ([`NarrowMatrix`]) in panels of [`PANEL_ROWS`] rows, `[k][PANEL_ROWS]`
//! over the whole inner dimension. The micro-kernel keeps a `PANEL_ROWS x w` tile of C in
//! `2 w` registers (`w <= MAX_TILE_COLUMNS`) for all of K, so each value of C is summed in
//! one order, whatever the tiling.

use crate::gemm::MatView;

/// Rows of A (and C) per panel: two 16-lane vectors.
pub const PANEL_ROWS: usize = 32;
/// Columns of C per micro-kernel tile at most: 2 x 14 accumulators and the two vectors of A
/// fill 30 of the 32 registers.
pub const MAX_TILE_COLUMNS: usize = 14;
/// Most columns of B for which this product is faster than [`crate::packed`]'s (measured at
/// 1024 x 1024 on two threads: 0.50x its time at 14 columns, 0.72-0.85x at 16, 20 and 24,
/// 1.06-1.24x at 28 and 30).
pub const MAX_COLUMNS: usize = 24;
/// Steps of A's panel prefetched ahead, into L2 (12 KiB of f32): A streams from memory.
/// Prefetching into L1 at 4 KiB ahead held the loads on L1's fill buffers; against it, at
/// 416x128 (`compare.py`, inference): 0.985 into L2 at 32 steps, 0.952 and 0.891 at 96, 0.978
/// at 160, 1.022 at 256; no prefetch 1.32.
const PREFETCH_STEPS: usize = 96;

/// Whether this product runs at the SIMD level in use: its micro-kernel is AVX-512F's.
pub fn available() -> bool {
    crate::simd::level() >= crate::simd::Level::Avx512
}

/// Whether this product is the faster one for a B of `columns` columns on this CPU.
pub fn pays(columns: usize) -> bool {
    available() && columns <= MAX_COLUMNS
}

/// A matrix packed for [`gemm`]: for each panel of [`PANEL_ROWS`] rows, `[k][PANEL_ROWS]`,
/// the rows past the last zero. Its values are f32, or IEEE half precision after
/// [`NarrowMatrix::halve`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NarrowMatrix {
    data: Vec<f32>,
    /// The values as f16 bits, in `data`'s place, when halved.
    half: Vec<u16>,
    rows: usize,
    cols: usize,
}

/// Largest finite f16.
const HALF_MAX: f32 = 65504.0;

impl NarrowMatrix {
    /// Packs `a`.
    pub fn pack(a: MatView) -> Self {
        let mut packed = Self::default();
        packed.repack(a);
        packed
    }

    /// Packs `a` into this matrix, reusing its allocation.
    pub fn repack(&mut self, a: MatView) {
        self.half = Vec::new();
        (self.rows, self.cols) = (a.rows(), a.cols());
        // Every value is written below but the padding rows', which only a short last panel
        // has: clearing all of a repacked matrix first cost as much as the copy.
        self.data
            .resize(self.rows.next_multiple_of(PANEL_ROWS) * self.cols, 0.0);
        if !self.rows.is_multiple_of(PANEL_ROWS) {
            let last = self.rows / PANEL_ROWS * PANEL_ROWS * self.cols;
            self.data[last..].fill(0.0);
        }
        for (panel, out) in self
            .data
            .chunks_exact_mut(PANEL_ROWS * self.cols.max(1))
            .enumerate()
        {
            let (row0, rows) = (
                panel * PANEL_ROWS,
                PANEL_ROWS.min(self.rows - panel * PANEL_ROWS),
            );
            if a.transposed {
                // Column p of the seen matrix is stored row p: the panel's rows side by side.
                for (p, out_p) in out.chunks_exact_mut(PANEL_ROWS).enumerate() {
                    out_p[..rows].copy_from_slice(&a.data[p * a.ld + row0..][..rows]);
                }
                continue;
            }
            // A transpose in blocks of columns, whose part of the panel (8 KiB) stays in L1:
            // writing a whole row's values PANEL_ROWS apart took most of a Winograd layer's
            // weight transform.
            const COLUMNS: usize = 64;
            for p0 in (0..self.cols).step_by(COLUMNS) {
                let width = COLUMNS.min(self.cols - p0);
                let block = &mut out[p0 * PANEL_ROWS..(p0 + width) * PANEL_ROWS];
                for i in 0..rows {
                    let row = &a.data[(row0 + i) * a.ld + p0..][..width];
                    for (out_p, &v) in block.chunks_exact_mut(PANEL_ROWS).zip(row) {
                        out_p[i] = v;
                    }
                }
            }
        }
    }

    /// Stores the values in half precision (IEEE f16, rounded to nearest), which [`gemm`]
    /// widens to f32 as it reads them: half the bytes for a product that streams them from
    /// memory, at a relative rounding of up to 2^-11 per value. Returns whether it did: not
    /// where a value lies beyond f16's range, nor on a CPU without AVX-512F.
    pub fn halve(&mut self) -> bool {
        if !self.half.is_empty() {
            return true;
        }
        if !available() || self.data.iter().any(|v| v.is_nan() || v.abs() > HALF_MAX) {
            return false;
        }
        let mut half = vec![0u16; self.data.len()];
        // SAFETY: AVX-512F (checked above).
        unsafe { to_half(&self.data, &mut half) };
        self.half = half;
        self.data = Vec::new();
        true
    }

    /// Whether the values are stored in half precision.
    pub fn is_half(&self) -> bool {
        !self.half.is_empty()
    }

    /// Rows of the matrix (before padding).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Columns of the matrix.
    pub fn cols(&self) -> usize {
        self.cols
    }
}

/// `C (m x n, row-major, leading dimension ldc) = A B` on the calling thread, with B a
/// row-major view (not a transposed one). Panics unless this CPU has AVX-512F
/// ([`available`]) and the shapes agree.
pub fn gemm(a: &NarrowMatrix, b: MatView, c: &mut [f32], ldc: usize) {
    assert!(available(), "the narrow GEMM needs AVX-512F");
    assert!(!b.transposed, "the narrow GEMM reads B row by row");
    let (m, k, n) = (a.rows, a.cols, b.cols());
    if !crate::gemm::check_shapes(m, k, b.rows(), n, c.len(), ldc) {
        return;
    }
    if k == 0 {
        c.chunks_mut(ldc).take(m).for_each(|row| row[..n].fill(0.0));
        return;
    }
    // Columns in tiles as even as possible, none wider than the registers hold.
    let tiles = n.div_ceil(MAX_TILE_COLUMNS);
    let panels = m.div_ceil(PANEL_ROWS);
    for panel in 0..panels {
        let row0 = panel * PANEL_ROWS;
        let rows = PANEL_ROWS.min(m - row0);
        let mut col0 = 0;
        for t in 0..tiles {
            let width = (n - col0).div_ceil(tiles - t);
            let mut tile = [[0.0f32; PANEL_ROWS]; MAX_TILE_COLUMNS];
            let (ldb, b) = (b.ld, &b.data[col0..]);
            let at = panel * PANEL_ROWS * k;
            // SAFETY: the CPU has AVX-512F (asserted); the panel holds k x PANEL_ROWS values;
            // B's rows hold columns col0..col0 + width (checked by the view) for k rows.
            unsafe {
                if a.is_half() {
                    let a = a.half[at..][..PANEL_ROWS * k].as_ptr();
                    HALF_TILE_KERNELS[width - 1](k, a, b, ldb, &mut tile)
                } else {
                    let a = a.data[at..][..PANEL_ROWS * k].as_ptr();
                    TILE_KERNELS[width - 1](k, a, b, ldb, &mut tile)
                }
            };
            for (i, row) in c[row0 * ldc..].chunks_mut(ldc).take(rows).enumerate() {
                for (j, v) in row[col0..col0 + width].iter_mut().enumerate() {
                    *v = tile[j][i];
                }
            }
            col0 += width;
        }
    }
}

/// A micro-kernel for one width of tile, over A's values of type `E`.
type TileKernel<E> =
    unsafe fn(usize, *const E, &[f32], usize, &mut [[f32; PANEL_ROWS]; MAX_TILE_COLUMNS]);

/// A type of A's values: f32, or f16 bits (`u16`) widened as they are read.
trait Element: Copy {
    /// The 16 values at `at` as f32.
    ///
    /// # Safety
    /// The CPU has AVX-512F; 16 values lie at `at`.
    #[cfg(target_arch = "x86_64")]
    unsafe fn load(at: *const Self) -> std::arch::x86_64::__m512;
}

impl Element for f32 {
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn load(at: *const Self) -> std::arch::x86_64::__m512 {
        // SAFETY: as the trait's.
        unsafe { std::arch::x86_64::_mm512_loadu_ps(at) }
    }
}

impl Element for u16 {
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn load(at: *const Self) -> std::arch::x86_64::__m512 {
        use std::arch::x86_64::*;
        // SAFETY: as the trait's.
        unsafe { _mm512_cvtph_ps(_mm256_loadu_si256(at.cast())) }
    }
}

/// `KERNELS[w - 1]` computes tiles `w` columns wide, over A's values of type `$e`.
macro_rules! tile_kernels {
    ($e:ty) => {
        [
            tile_kernel::<1, $e>,
            tile_kernel::<2, $e>,
            tile_kernel::<3, $e>,
            tile_kernel::<4, $e>,
            tile_kernel::<5, $e>,
            tile_kernel::<6, $e>,
            tile_kernel::<7, $e>,
            tile_kernel::<8, $e>,
            tile_kernel::<9, $e>,
            tile_kernel::<10, $e>,
            tile_kernel::<11, $e>,
            tile_kernel::<12, $e>,
            tile_kernel::<13, $e>,
            tile_kernel::<14, $e>,
        ]
    };
}

#[cfg(target_arch = "x86_64")]
const TILE_KERNELS: [TileKernel<f32>; MAX_TILE_COLUMNS] = tile_kernels!(f32);
#[cfg(target_arch = "x86_64")]
const HALF_TILE_KERNELS: [TileKernel<u16>; MAX_TILE_COLUMNS] = tile_kernels!(u16);

/// `tile[j][i] = Σ_p a[p PANEL_ROWS + i] b[p ldb + j]` over `k` steps, for `j < W`.
///
/// # Safety
/// The CPU has AVX-512F; `a` points at `k x PANEL_ROWS` values; `b` holds `k` rows of at least
/// `W` values, `ldb` apart.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tile_kernel<const W: usize, E: Element>(
    k: usize,
    a: *const E,
    b: &[f32],
    ldb: usize,
    tile: &mut [[f32; PANEL_ROWS]; MAX_TILE_COLUMNS],
) {
    use std::arch::x86_64::*;
    debug_assert!(W <= MAX_TILE_COLUMNS && b.len() >= (k - 1) * ldb + W);
    let mut acc = [[_mm512_setzero_ps(); 2]; W];
    // Cache lines per step of the panel: 2 for f32, 1 for f16.
    let line_step = (PANEL_ROWS * std::mem::size_of::<E>()).div_ceil(64);
    for p in 0..k {
        // SAFETY: step p < k of the panel; the prefetch never faults, and its address is
        // formed with wrapping arithmetic since it may lie past the panel.
        unsafe {
            let a_p = a.add(p * PANEL_ROWS);
            let ahead = a_p.wrapping_add(PREFETCH_STEPS * PANEL_ROWS).cast::<i8>();
            for line in 0..line_step {
                _mm_prefetch::<_MM_HINT_T1>(ahead.wrapping_add(64 * line));
            }
            let (a0, a1) = (E::load(a_p), E::load(a_p.add(16)));
            let b_p = b.as_ptr().add(p * ldb);
            for (j, acc_j) in acc.iter_mut().enumerate() {
                let x = _mm512_set1_ps(*b_p.add(j));
                acc_j[0] = _mm512_fmadd_ps(a0, x, acc_j[0]);
                acc_j[1] = _mm512_fmadd_ps(a1, x, acc_j[1]);
            }
        }
    }
    for (out, acc_j) in tile.iter_mut().zip(&acc) {
        // SAFETY: each row of the tile holds PANEL_ROWS = 32 values.
        unsafe {
            _mm512_storeu_ps(out.as_mut_ptr(), acc_j[0]);
            _mm512_storeu_ps(out.as_mut_ptr().add(16), acc_j[1]);
        }
    }
}

/// `half[i] = f16(data[i])`, rounded to nearest even.
///
/// # Safety
/// The CPU has AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn to_half(data: &[f32], half: &mut [u16]) {
    use std::arch::x86_64::*;
    debug_assert_eq!(data.len(), half.len());
    for (src, dst) in data.chunks(16).zip(half.chunks_mut(16)) {
        let mask = ((1u32 << src.len()) - 1) as __mmask16;
        let mut bits = [0u16; 16];
        // SAFETY: the mask keeps the load inside the chunk; `bits` holds 16 values.
        unsafe {
            let v = _mm512_maskz_loadu_ps(mask, src.as_ptr());
            let h = _mm512_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(v);
            _mm256_storeu_si256(bits.as_mut_ptr().cast(), h);
        }
        dst.copy_from_slice(&bits[..dst.len()]);
    }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn to_half(_data: &[f32], _half: &mut [u16]) {
    unreachable!("`halve` checks AVX-512F, which is absent off x86_64")
}

#[cfg(not(target_arch = "x86_64"))]
const TILE_KERNELS: [TileKernel<f32>; MAX_TILE_COLUMNS] = [unavailable; MAX_TILE_COLUMNS];
#[cfg(not(target_arch = "x86_64"))]
const HALF_TILE_KERNELS: [TileKernel<u16>; MAX_TILE_COLUMNS] = [unavailable; MAX_TILE_COLUMNS];

#[cfg(not(target_arch = "x86_64"))]
unsafe fn unavailable<E>(
    _k: usize,
    _a: *const E,
    _b: &[f32],
    _ldb: usize,
    _tile: &mut [[f32; PANEL_ROWS]; MAX_TILE_COLUMNS],
) {
    unreachable!("`gemm` asserts AVX-512F, which is absent off x86_64")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gemm::reference;
    use crate::testing::*;
    use proptest::prelude::*;

    fn skip() -> bool {
        if !available() {
            eprintln!("skipped: this CPU has no AVX-512F, so the narrow GEMM is not used here");
        }
        !available()
    }

    fn check(m: usize, n: usize, k: usize, seed: u64) {
        let a = random(m * k, seed);
        let ldb = n + 2;
        let b = random(k * ldb, seed + 1);
        let ldc = n + 3;
        let base = random(m * ldc, seed + 2);
        let b_dense: Vec<f32> = (0..k * n).map(|i| b[i / n * ldb + i % n]).collect();
        let mut want = vec![0.0; m * n];
        reference::gemm(m, n, k, &a, &b_dense, &mut want, false);
        let packed = NarrowMatrix::pack(MatView::dense(&a, m, k));
        let mut got = base.clone();
        gemm(&packed, MatView::row_major(&b, k, n, ldb), &mut got, ldc);
        let seen: Vec<f32> = (0..m * n).map(|i| got[i / n * ldc + i % n]).collect();
        let tol = 1e-5 * (k as f32).sqrt().max(1.0);
        assert!(max_rel_err(&seen, &want) < tol, "m{m} n{n} k{k}");
        // The gap between rows (ldc > n) is never written.
        for i in 0..m {
            let gap = i * ldc + n..(i + 1) * ldc;
            assert_eq!(&got[gap.clone()], &base[gap], "m{m} n{n} k{k} row {i}");
        }
    }

    /// The product of a halved matrix: A's values rounded to f16 (2^-11 relative), and a
    /// sum in f32 as before.
    fn check_half(m: usize, n: usize, k: usize, seed: u64) {
        let a = random(m * k, seed);
        let b = random(k * n, seed + 1);
        let mut packed = NarrowMatrix::pack(MatView::dense(&a, m, k));
        assert!(packed.halve() && packed.is_half());
        // Against the product of A rounded as f16 holds it, read back exactly as its product
        // with the identity (one nonzero term per sum).
        let identity: Vec<f32> = (0..k * k)
            .map(|i| if i / k == i % k { 1.0 } else { 0.0 })
            .collect();
        let mut rounded = vec![f32::NAN; m * k];
        gemm(&packed, MatView::dense(&identity, k, k), &mut rounded, k);
        for (&r, &v) in rounded.iter().zip(&a) {
            assert!(
                (r - v).abs() <= v.abs() * 2f32.powi(-11),
                "{v} rounded to {r}"
            );
        }
        let mut want = vec![0.0; m * n];
        reference::gemm(m, n, k, &rounded, &b, &mut want, false);
        let mut got = vec![f32::NAN; m * n];
        gemm(&packed, MatView::dense(&b, k, n), &mut got, n);
        let tol = 1e-5 * (k as f32).sqrt().max(1.0);
        assert!(max_rel_err(&got, &want) < tol, "half m{m} n{n} k{k}");
    }

    #[test]
    fn values_beyond_half_range_stay_f32() {
        if skip() {
            return;
        }
        let mut packed = NarrowMatrix::pack(MatView::dense(&[1.0, 7e4, 2.0], 1, 3));
        assert!(!packed.halve() && !packed.is_half());
        let mut nan = NarrowMatrix::pack(MatView::dense(&[f32::NAN], 1, 1));
        assert!(!nan.halve());
    }

    proptest! {
        #[test]
        fn narrow_gemm_and_its_halved_form_match_reference(
            m in 1usize..100, n in 1usize..50, k in 0usize..300, seed in any::<u64>(),
        ) {
            if !skip() {
                check(m, n, k, seed);
                if k > 0 {
                    check_half(m, n, k, seed);
                }
            }
        }
    }

    #[test]
    fn tiles_one_off_their_sizes() {
        if skip() {
            return;
        }
        for &(m, n, k) in &[
            (PANEL_ROWS - 1, MAX_TILE_COLUMNS, 1),
            (PANEL_ROWS + 1, MAX_TILE_COLUMNS + 1, 33),
            (
                3 * PANEL_ROWS,
                2 * MAX_TILE_COLUMNS - 1,
                2 * PREFETCH_STEPS + 1,
            ),
            (1, 1, 1000),
        ] {
            check(m, n, k, 4);
        }
    }

    #[test]
    fn repacking_reuses_and_matches_a_fresh_pack() {
        let a = random(37 * 50, 3);
        let view = MatView::dense(&a, 37, 50);
        let mut packed = NarrowMatrix::pack(MatView::dense(&a[..5 * 7], 5, 7));
        packed.repack(view);
        assert_eq!(packed, NarrowMatrix::pack(view));
        // And back to a smaller one, over the larger one's values: no stale value stays.
        let small = MatView::dense(&a[..5 * 7], 5, 7);
        let mut again = packed.clone();
        again.repack(small);
        assert_eq!(again, NarrowMatrix::pack(small));
        assert_eq!((packed.rows(), packed.cols()), (37, 50));
        // Rows past the last are zero: the padded panel contributes nothing.
        let second_panel = &packed.data[PANEL_ROWS * 50..][..PANEL_ROWS];
        assert!(second_panel[37 - PANEL_ROWS..].iter().all(|&v| v == 0.0));
    }
}
