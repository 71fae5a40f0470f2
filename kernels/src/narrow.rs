//! `C = A B` for a B of few columns: C's rows in vectors and B's values broadcast, the
//! transpose of [`crate::packed`]'s arrangement. With B 14 columns wide (the 2x2 tiles of a
//! 13x4 image in Winograd's products) [`crate::packed`] fills 14 of its 32 lanes of columns,
//! so more than half of its multiplies are of padding; here every lane holds a row of A, and
//! each value of A, which streams from memory, is read once from memory for all of B's
//! columns. How few columns pay depends on the vector width ([`max_columns`]).
//!
//! A is packed once ([`NarrowMatrix`]) in panels of [`PANEL_ROWS`] rows, `[k][PANEL_ROWS]`
//! over the whole inner dimension, the same layout at every SIMD level. The micro-kernel,
//! written once over [`Simd`], keeps a tile of two vectors of rows by `w` columns of C in
//! `2 w` registers for all of K (`w` as many as the level's registers hold beside A's two
//! vectors and a broadcast), so each value of C is summed in one order, whatever the
//! tiling; a panel takes one such group of rows on AVX-512, two on AVX2.

use crate::gemm::MatView;
use crate::simd::{Level, Portable, Simd};

/// Rows of A (and C) per panel: two 16-lane vectors of AVX-512, four of AVX2.
pub const PANEL_ROWS: usize = 32;
/// Columns of C per micro-kernel tile at most, at any level: AVX-512's 2 x 14 accumulators
/// and the two vectors of A fill 30 of its 32 registers.
pub const MAX_TILE_COLUMNS: usize = 14;
/// Steps of A's panel prefetched ahead, into L2: A streams from memory. Chosen by inference
/// time at 416x128 with half weights (BENCHMARKS.md, session 12).
const PREFETCH_STEPS: usize = 96;

/// Columns of C per tile at `S`'s register count: `2 w` accumulators, A's two vectors and a
/// broadcast of B.
const fn tile_columns<S: Simd>() -> usize {
    let w = (S::REGISTERS - 3) / 2;
    if w < MAX_TILE_COLUMNS {
        w
    } else {
        MAX_TILE_COLUMNS
    }
}

/// Most columns of B for which this product beats [`crate::packed`]'s at `level`: the `bench
/// kernels` table "narrow against packed" measures it, 1024 x 1024 products (a Winograd
/// layer's over 1024 channels) on two threads. 0 where the engine does not take it: on AVX2
/// the runs so far (BENCHMARKS.md, "Thresholds") did not show it faster in f32.
pub fn max_columns(level: Level) -> usize {
    match level {
        Level::Avx512 => 24,
        Level::Avx2 | Level::Scalar => 0,
    }
}

/// Whether this product is the faster one for a B of `columns` columns at the SIMD level in
/// use. [`gemm`] runs at every level (the scalar one is the reference of the others).
pub fn pays(columns: usize) -> bool {
    columns <= max_columns(crate::simd::level())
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

    /// [`NarrowMatrix::repack`], failing instead of aborting where the memory cannot be had
    /// (for weights whose size comes from a file); left empty then.
    pub fn try_repack(&mut self, a: MatView) -> Result<(), crate::AllocError> {
        let len = a.rows().next_multiple_of(PANEL_ROWS) * a.cols();
        if let Err(e) = crate::try_room(&mut self.data, len) {
            *self = Self::default();
            return Err(e);
        }
        self.repack(a);
        Ok(())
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
    /// where a value lies beyond f16's range, nor where the half copy's memory cannot be had
    /// (the values stay in f32 then).
    pub fn halve(&mut self) -> bool {
        if !self.half.is_empty() {
            return true;
        }
        if self.data.iter().any(|v| v.is_nan() || v.abs() > HALF_MAX) {
            return false;
        }
        let mut half = Vec::new();
        if crate::try_room(&mut half, self.data.len()).is_err() {
            return false;
        }
        half.resize(self.data.len(), 0u16);
        match crate::simd::level() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the level proves the instructions.
            Level::Avx512 => unsafe { avx512_to_half(&self.data, &mut half) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Level::Avx2 => unsafe { avx2_to_half(&self.data, &mut half) },
            _ => to_half(Portable, &self.data, &mut half),
        }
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

/// `C (m x n, row-major, leading dimension ldc) = A B` on the calling thread at the SIMD level
/// in use, with B a row-major view (not a transposed one). Panics unless the shapes agree.
pub fn gemm(a: &NarrowMatrix, b: MatView, c: &mut [f32], ldc: usize) {
    assert!(!b.transposed, "the narrow GEMM reads B row by row");
    let (m, k, n) = (a.rows, a.cols, b.cols());
    if !crate::gemm::check_shapes(m, k, b.rows(), n, c.len(), ldc) {
        return;
    }
    if k == 0 {
        c.chunks_mut(ldc).take(m).for_each(|row| row[..n].fill(0.0));
        return;
    }
    let kernels = Kernels::at(crate::simd::level());
    // Columns in tiles as even as possible, none wider than the registers hold.
    let tiles = n.div_ceil(kernels.columns);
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
            // SAFETY: the kernels are the level's, which this CPU runs; the panel holds
            // k x PANEL_ROWS values; B's rows hold columns col0..col0 + width (checked by the
            // view) for k rows; width <= the level's tile columns.
            unsafe {
                if a.is_half() {
                    let a = a.half[at..][..PANEL_ROWS * k].as_ptr();
                    (kernels.half[width - 1])(k, a, b, ldb, &mut tile)
                } else {
                    let a = a.data[at..][..PANEL_ROWS * k].as_ptr();
                    (kernels.full[width - 1])(k, a, b, ldb, &mut tile)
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

/// One level's micro-kernels: `full[w - 1]` and `half[w - 1]` compute tiles `w` columns wide
/// over f32 and f16 values of A, for `w` up to `columns`.
struct Kernels {
    full: [TileKernel<f32>; MAX_TILE_COLUMNS],
    half: [TileKernel<u16>; MAX_TILE_COLUMNS],
    columns: usize,
}

/// `[$entry::<1, $e>, ..., $entry::<14, $e>]`.
macro_rules! widths {
    ($entry:ident, $e:ty) => {
        [
            $entry::<1, $e>,
            $entry::<2, $e>,
            $entry::<3, $e>,
            $entry::<4, $e>,
            $entry::<5, $e>,
            $entry::<6, $e>,
            $entry::<7, $e>,
            $entry::<8, $e>,
            $entry::<9, $e>,
            $entry::<10, $e>,
            $entry::<11, $e>,
            $entry::<12, $e>,
            $entry::<13, $e>,
            $entry::<14, $e>,
        ]
    };
}

impl Kernels {
    /// The micro-kernels of `level`.
    fn at(level: Level) -> Self {
        match level {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => Kernels {
                full: widths!(avx512_tile, f32),
                half: widths!(avx512_tile, u16),
                columns: tile_columns::<crate::simd::Avx512>(),
            },
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => Kernels {
                full: widths!(avx2_tile, f32),
                half: widths!(avx2_tile, u16),
                columns: tile_columns::<crate::simd::Avx2>(),
            },
            _ => Kernels {
                full: widths!(portable_tile, f32),
                half: widths!(portable_tile, u16),
                columns: tile_columns::<Portable>(),
            },
        }
    }
}

/// A type of A's values: f32, or f16 bits (`u16`) widened as they are read.
trait Element: Copy {
    /// `S::LANES` values at `at` as f32.
    ///
    /// # Safety
    /// `S::LANES` values lie at `at`.
    unsafe fn load<S: Simd>(s: S, at: *const Self) -> S::V;
}

impl Element for f32 {
    #[inline(always)]
    unsafe fn load<S: Simd>(s: S, at: *const Self) -> S::V {
        // SAFETY: as the trait's.
        unsafe { s.load(at) }
    }
}

impl Element for u16 {
    #[inline(always)]
    unsafe fn load<S: Simd>(s: S, at: *const Self) -> S::V {
        // SAFETY: as the trait's.
        unsafe { s.load_half(at) }
    }
}

/// `tile[j][i] = Σ_p a[p PANEL_ROWS + i] b[p ldb + j]` over `k` steps, for `j < W`, in groups
/// of `2 S::LANES` rows, each summed over all of `k` in registers. The first group prefetches
/// the panel's steps ahead, since A streams from memory; the others find it in cache.
///
/// # Safety
/// `s` proves the CPU runs its instructions; `a` points at `k x PANEL_ROWS` values; `b` holds
/// `k` rows of at least `W` values, `ldb` apart.
#[inline(always)]
unsafe fn tile_kernel<S: Simd, const W: usize, E: Element>(
    s: S,
    k: usize,
    a: *const E,
    b: &[f32],
    ldb: usize,
    tile: &mut [[f32; PANEL_ROWS]; MAX_TILE_COLUMNS],
) {
    debug_assert!(W <= MAX_TILE_COLUMNS && b.len() >= (k - 1) * ldb + W);
    let group = 2 * S::LANES;
    const { assert!(PANEL_ROWS.is_multiple_of(16)) };
    // Cache lines per step of the panel: 2 for f32, 1 for f16.
    let line_step = (PANEL_ROWS * std::mem::size_of::<E>()).div_ceil(64);
    for g0 in (0..PANEL_ROWS).step_by(group) {
        let mut acc = [[s.zero(); 2]; W];
        for p in 0..k {
            // SAFETY: step p < k of the panel, rows g0..g0 + group < PANEL_ROWS; a prefetch
            // never faults, and its address is formed with wrapping arithmetic since it may
            // lie past the panel.
            unsafe {
                let a_p = a.add(p * PANEL_ROWS);
                if g0 == 0 {
                    let ahead = a_p.wrapping_add(PREFETCH_STEPS * PANEL_ROWS).cast::<u8>();
                    for line in 0..line_step {
                        s.prefetch_l2(ahead.wrapping_add(64 * line).cast());
                    }
                }
                let a_g = a_p.add(g0);
                let (a0, a1) = (E::load(s, a_g), E::load(s, a_g.add(S::LANES)));
                let b_p = b.as_ptr().add(p * ldb);
                for (j, acc_j) in acc.iter_mut().enumerate() {
                    let x = s.splat(*b_p.add(j));
                    acc_j[0] = s.mul_add(a0, x, acc_j[0]);
                    acc_j[1] = s.mul_add(a1, x, acc_j[1]);
                }
            }
        }
        for (out, acc_j) in tile.iter_mut().zip(&acc) {
            // SAFETY: each row of the tile holds PANEL_ROWS >= g0 + group values.
            unsafe {
                s.store_first(out.as_mut_ptr().add(g0), acc_j[0], S::LANES);
                s.store_first(out.as_mut_ptr().add(g0 + S::LANES), acc_j[1], S::LANES);
            }
        }
    }
}

/// Defines `$name`, [`tile_kernel`] with the token `$token` as an entry point of
/// [`TileKernel`]'s type, under the attributes given (the level's `#[target_feature]`): a
/// macro, since a function's target features cannot follow a generic parameter.
macro_rules! tile_entry {
    ($(#[$meta:meta])* $name:ident, $token:expr) => {
        $(#[$meta])*
        unsafe fn $name<const W: usize, E: Element>(
            k: usize,
            a: *const E,
            b: &[f32],
            ldb: usize,
            tile: &mut [[f32; PANEL_ROWS]; MAX_TILE_COLUMNS],
        ) {
            // SAFETY: as the caller promises, which includes the level's instructions.
            unsafe { tile_kernel::<_, W, E>($token, k, a, b, ldb, tile) }
        }
    };
}

tile_entry!(
    /// [`tile_kernel`] on AVX-512F.
    ///
    /// # Safety
    /// As [`tile_kernel`]; the CPU has AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    avx512_tile,
    crate::simd::Avx512::new_unchecked()
);

tile_entry!(
    /// [`tile_kernel`] on AVX2 with FMA and F16C.
    ///
    /// # Safety
    /// As [`tile_kernel`]; the CPU has AVX2, FMA and F16C.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,f16c")]
    avx2_tile,
    crate::simd::Avx2::new_unchecked()
);

tile_entry!(
    /// [`tile_kernel`] in portable code.
    ///
    /// # Safety
    /// As [`tile_kernel`].
    portable_tile,
    Portable
);

/// `half[i] = f16(data[i])`, rounded to nearest even, `S::LANES` values at a time.
#[inline(always)]
fn to_half<S: Simd>(s: S, data: &[f32], half: &mut [u16]) {
    debug_assert_eq!(data.len(), half.len());
    let whole = data.len() / S::LANES * S::LANES;
    for (src, dst) in data[..whole]
        .chunks_exact(S::LANES)
        .zip(half[..whole].chunks_exact_mut(S::LANES))
    {
        // SAFETY: both chunks hold LANES values.
        unsafe { s.store_half(dst.as_mut_ptr(), s.load(src.as_ptr())) };
    }
    for (src, dst) in data[whole..].iter().zip(&mut half[whole..]) {
        *dst = crate::simd::f32_to_f16(*src);
    }
}

/// [`to_half`] on AVX-512F.
///
/// # Safety
/// The CPU has AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn avx512_to_half(data: &[f32], half: &mut [u16]) {
    // SAFETY: as the caller promises.
    to_half(unsafe { crate::simd::Avx512::new_unchecked() }, data, half)
}

/// [`to_half`] on AVX2 with F16C.
///
/// # Safety
/// The CPU has AVX2, FMA and F16C.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn avx2_to_half(data: &[f32], half: &mut [u16]) {
    // SAFETY: as the caller promises.
    to_half(unsafe { crate::simd::Avx2::new_unchecked() }, data, half)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gemm::reference;
    use crate::testing::*;
    use proptest::prelude::*;

    /// Runs `check` at every SIMD level this CPU runs, reporting the others as not run.
    fn at_each_level(what: &str, check: impl FnMut(Level)) {
        crate::simd::for_each_runnable_level(&format!("narrow GEMM: {what}"), check);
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
            at_every_level(|| {
                check(m, n, k, seed);
                if k > 0 {
                    check_half(m, n, k, seed);
                }
            });
        }
    }

    #[test]
    fn tiles_one_off_their_sizes() {
        at_each_level("tiles one off their sizes", |level| {
            let columns = Kernels::at(level).columns;
            for &(m, n, k) in &[
                (PANEL_ROWS - 1, columns, 1),
                (PANEL_ROWS + 1, columns + 1, 33),
                (3 * PANEL_ROWS, 2 * columns - 1, 2 * PREFETCH_STEPS + 1),
                (1, 1, 1000),
                (PANEL_ROWS, 2 * MAX_TILE_COLUMNS + 1, 7),
            ] {
                check(m, n, k, 4);
                check_half(m, n, k, 5);
            }
        });
    }

    #[test]
    fn halving_is_the_same_at_every_level() {
        let a = random(70 * 33, 6);
        let mut want = None;
        at_each_level("halving", |level| {
            let mut packed = NarrowMatrix::pack(MatView::dense(&a, 70, 33));
            assert!(packed.halve());
            let want = want.get_or_insert_with(|| packed.clone());
            assert_eq!(&packed, want, "{level}");
        });
    }

    #[test]
    fn tile_columns_fit_each_levels_registers() {
        assert_eq!(tile_columns::<Portable>(), 6);
        #[cfg(target_arch = "x86_64")]
        {
            assert_eq!(tile_columns::<crate::simd::Avx2>(), 6);
            assert_eq!(tile_columns::<crate::simd::Avx512>(), MAX_TILE_COLUMNS);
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
