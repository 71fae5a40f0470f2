//! im2col and col2im: lay out the receptive fields of a convolution as the columns of a matrix
//! so that the convolution becomes one GEMM (Darknet's `im2col.c`).
//!
//! `col` has `channels * kernel * kernel` rows and `out_h * out_w` columns, row-major; row
//! `(c * kernel + ki) * kernel + kj` holds input channel `c` shifted by `(ki, kj)`, zero where the
//! window hangs over the padding.

use crate::{parallel, Par};

/// The geometry of one image through a square convolution window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Input channels.
    pub channels: usize,
    /// Input height.
    pub height: usize,
    /// Input width.
    pub width: usize,
    /// Window size (square).
    pub kernel: usize,
    /// Step between windows.
    pub stride: usize,
    /// Zero padding on each side.
    pub pad: usize,
}

impl ConvGeometry {
    /// Output height: `(height + 2 pad - kernel) / stride + 1`.
    pub fn out_h(&self) -> usize {
        (self.height + 2 * self.pad - self.kernel) / self.stride + 1
    }

    /// Output width.
    pub fn out_w(&self) -> usize {
        (self.width + 2 * self.pad - self.kernel) / self.stride + 1
    }

    /// Rows of the column matrix: `channels * kernel * kernel`, the GEMM's K.
    pub fn col_rows(&self) -> usize {
        self.channels * self.kernel * self.kernel
    }

    /// Columns of the column matrix: output pixels, the GEMM's N.
    pub fn col_cols(&self) -> usize {
        self.out_h() * self.out_w()
    }

    /// Length of the column matrix.
    pub fn col_len(&self) -> usize {
        self.col_rows() * self.col_cols()
    }

    /// Length of one input image.
    pub fn input_len(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Whether the window fits the padded input at least once and the stride is positive.
    pub fn is_valid(&self) -> bool {
        self.kernel > 0
            && self.stride > 0
            && self.height + 2 * self.pad >= self.kernel
            && self.width + 2 * self.pad >= self.kernel
    }

    /// A 1x1, stride-1, unpadded convolution: the input already is the column matrix.
    pub fn is_pointwise(&self) -> bool {
        self.kernel == 1 && self.stride == 1 && self.pad == 0
    }
}

/// Plain nested-loop definitions.
pub mod reference {
    use super::ConvGeometry;
    use crate::Float;

    /// The input value under window offset `(ki, kj)` of output pixel `(oh, ow)`, or `None` in
    /// the padding.
    fn source(
        g: &ConvGeometry,
        c: usize,
        ki: usize,
        kj: usize,
        oh: usize,
        ow: usize,
    ) -> Option<usize> {
        let ih = (oh * g.stride + ki).checked_sub(g.pad)?;
        let iw = (ow * g.stride + kj).checked_sub(g.pad)?;
        (ih < g.height && iw < g.width).then(|| (c * g.height + ih) * g.width + iw)
    }

    /// Visits every entry of the column matrix, in order: its index in `col` and the index of
    /// the input value it holds, `None` in the padding.
    fn for_each_entry(g: &ConvGeometry, mut f: impl FnMut(usize, Option<usize>)) {
        let (oh_n, ow_n, k) = (g.out_h(), g.out_w(), g.kernel);
        for c in 0..g.channels {
            for ki in 0..k {
                for kj in 0..k {
                    let row = (c * k + ki) * k + kj;
                    for oh in 0..oh_n {
                        for ow in 0..ow_n {
                            f((row * oh_n + oh) * ow_n + ow, source(g, c, ki, kj, oh, ow));
                        }
                    }
                }
            }
        }
    }

    /// Fills `col` (`g.col_len()`) from one image `x` (`g.input_len()`).
    pub fn im2col<T: Float>(x: &[T], g: &ConvGeometry, col: &mut [T]) {
        for_each_entry(g, |entry, source| {
            col[entry] = source.map_or(T::ZERO, |i| x[i]);
        });
    }

    /// Adds every column entry back onto the input pixel it came from: the adjoint of im2col.
    pub fn col2im<T: Float>(col: &[T], g: &ConvGeometry, dx: &mut [T]) {
        for_each_entry(g, |entry, source| {
            if let Some(i) = source {
                dx[i] += col[entry];
            }
        });
    }
}

crate::simd_dispatch! {
/// `dst[j * stride] += src[j]`.
fn add_strided(dst: &mut [f32], src: &[f32], stride: usize) {
    if stride == 1 {
        for (d, &v) in dst.iter_mut().zip(src) {
            *d += v;
        }
    } else {
        for (d, &v) in dst.iter_mut().step_by(stride).zip(src) {
            *d += v;
        }
    }
}
}

/// The range of output columns `ow` whose input column `ow * stride + kj - pad` lies inside
/// `0..width`.
fn valid_columns(g: &ConvGeometry, kj: usize) -> (usize, usize) {
    let ow_n = g.out_w();
    // first ow with ow*stride + kj >= pad
    let lo = g.pad.saturating_sub(kj).div_ceil(g.stride).min(ow_n);
    // last ow with ow*stride + kj - pad <= width - 1
    let hi = if g.width + g.pad > kj {
        ((g.width + g.pad - kj - 1) / g.stride + 1).min(ow_n)
    } else {
        0
    };
    (lo, hi.max(lo))
}

/// One row of the column matrix: channel plane `plane` shifted by `(ki, kj)`.
fn im2col_row(plane: &[f32], g: &ConvGeometry, ki: usize, kj: usize, row: &mut [f32]) {
    let (oh_n, ow_n) = (g.out_h(), g.out_w());
    let (lo, hi) = valid_columns(g, kj);
    for oh in 0..oh_n {
        let out = &mut row[oh * ow_n..(oh + 1) * ow_n];
        let ih = (oh * g.stride + ki).wrapping_sub(g.pad);
        if ih >= g.height {
            out.fill(0.0);
            continue;
        }
        out[..lo].fill(0.0);
        out[hi..].fill(0.0);
        let src = &plane[ih * g.width..(ih + 1) * g.width];
        let first = lo * g.stride + kj - g.pad;
        if g.stride == 1 {
            out[lo..hi].copy_from_slice(&src[first..first + (hi - lo)]);
        } else {
            for (o, s) in out[lo..hi]
                .iter_mut()
                .zip(src[first..].iter().step_by(g.stride))
            {
                *o = *s;
            }
        }
    }
}

/// Images that `input_len` input values of `g` hold, checked in debug builds against their
/// column matrices' `col_len` values side by side: the batch of [`im2col`] and [`col2im`].
fn batch_of(g: &ConvGeometry, input_len: usize, col_len: usize) -> usize {
    debug_assert!(g.is_valid());
    let batch = input_len / g.input_len();
    debug_assert_eq!(input_len, batch * g.input_len());
    debug_assert_eq!(col_len, batch * g.col_len());
    batch
}

/// Fast im2col: whole row segments copied at once, rows filled in parallel for `Par::Rayon`.
/// Over several images (`x` holds `batch` of them), their column matrices side by side: `col`
/// is `col_rows x batch col_cols`, image `b`'s columns `b col_cols..(b + 1) col_cols`.
pub fn im2col(par: Par, x: &[f32], g: &ConvGeometry, col: &mut [f32]) {
    let batch = batch_of(g, x.len(), col.len());
    let k = g.kernel;
    let plane_len = g.height * g.width;
    let n = g.col_cols();
    let fill = |(row, out): (usize, &mut [f32])| {
        let c = row / (k * k);
        let (ki, kj) = ((row / k) % k, row % k);
        for (image, out) in x.chunks_exact(g.input_len()).zip(out.chunks_exact_mut(n)) {
            im2col_row(&image[c * plane_len..(c + 1) * plane_len], g, ki, kj, out);
        }
    };
    crate::for_each_chunk_mut(parallel(par, col.len()), col, batch * n, fill);
}

/// Fast col2im, accumulating into `dx`; planes in parallel for `Par::Rayon` (each channel's
/// rows of an image write only its own plane). Over several images (`dx` holds `batch` of
/// them), `col` holds their column matrices side by side, as [`im2col`] writes them.
pub fn col2im(par: Par, col: &[f32], g: &ConvGeometry, dx: &mut [f32]) {
    let batch = batch_of(g, dx.len(), col.len());
    let k = g.kernel;
    let (oh_n, ow_n) = (g.out_h(), g.out_w());
    let plane_len = g.height * g.width;
    let (n, wide) = (g.col_cols(), batch * g.col_cols());
    let scatter = |(p, plane): (usize, &mut [f32])| {
        let (image, c) = (p / g.channels, p % g.channels);
        for ki in 0..k {
            for kj in 0..k {
                let row = &col[((c * k + ki) * k + kj) * wide + image * n..][..n];
                let (lo, hi) = valid_columns(g, kj);
                for oh in 0..oh_n {
                    let ih = (oh * g.stride + ki).wrapping_sub(g.pad);
                    if ih >= g.height || lo == hi {
                        continue;
                    }
                    let dst = &mut plane[ih * g.width..(ih + 1) * g.width];
                    let src = &row[oh * ow_n + lo..oh * ow_n + hi];
                    let first = lo * g.stride + kj - g.pad;
                    add_strided(&mut dst[first..], src, g.stride);
                }
            }
        }
    };
    crate::for_each_chunk_mut(parallel(par, col.len()), dx, plane_len, scatter);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::*;
    use proptest::prelude::*;

    fn geometry() -> impl Strategy<Value = ConvGeometry> {
        geometries(vec![1, 2, 3, 17], 1..12, vec![1, 2, 3])
    }

    /// Image `b` of `batch` side-by-side column matrices, as its own matrix.
    fn image_columns(g: &ConvGeometry, col: &[f32], batch: usize, b: usize) -> Vec<f32> {
        let n = g.col_cols();
        let rows = col.chunks_exact(batch * n);
        rows.flat_map(|row| &row[b * n..(b + 1) * n])
            .copied()
            .collect()
    }

    /// One image, and a batch of 3 side by side.
    fn check_im2col(g: ConvGeometry, seed: u64) {
        for batch in [1, 3] {
            let x = random(batch * g.input_len(), seed);
            for par in pars() {
                let mut fast = vec![f32::NAN; batch * g.col_len()];
                im2col(par, &x, &g, &mut fast);
                for (b, image) in x.chunks_exact(g.input_len()).enumerate() {
                    let mut slow = vec![f32::NAN; g.col_len()];
                    reference::im2col(image, &g, &mut slow);
                    let fast = image_columns(&g, &fast, batch, b);
                    assert_eq!(fast, slow, "{g:?} {par:?} image {b} of {batch}");
                }
            }
        }
    }

    fn check_col2im(g: ConvGeometry, seed: u64) {
        for batch in [1, 3] {
            let col = random(batch * g.col_len(), seed);
            let base = random(batch * g.input_len(), seed + 1);
            let mut slow = base.clone();
            for (b, image) in slow.chunks_exact_mut(g.input_len()).enumerate() {
                reference::col2im(&image_columns(&g, &col, batch, b), &g, image);
            }
            for par in pars() {
                let mut fast = base.clone();
                col2im(par, &col, &g, &mut fast);
                // Same additions, possibly in another order: allow rounding.
                assert!(max_rel_err(&fast, &slow) < 1e-6, "{g:?} {par:?} {batch}");
            }
        }
    }

    proptest! {
        #[test]
        fn im2col_matches_reference(g in geometry(), seed in any::<u64>()) {
            check_im2col(g, seed);
        }

        #[test]
        fn col2im_matches_reference(g in geometry(), seed in any::<u64>()) {
            check_col2im(g, seed);
        }
    }

    #[test]
    fn large_shapes_take_the_parallel_path_and_still_match() {
        let g = ConvGeometry {
            channels: 17,
            height: 33,
            width: 65,
            kernel: 3,
            stride: 1,
            pad: 1,
        };
        assert!(parallel(Par::rayon(2), g.col_len()));
        check_im2col(g, 1);
        check_col2im(g, 2);
        let g = ConvGeometry { stride: 2, ..g };
        check_im2col(g, 3);
        check_col2im(g, 4);
    }

    #[test]
    fn im2col_stride2_pad1_odd_width() {
        let g = ConvGeometry {
            channels: 3,
            height: 5,
            width: 7,
            kernel: 3,
            stride: 2,
            pad: 1,
        };
        check_im2col(g, 9);
        check_col2im(g, 9);
    }

    #[test]
    fn window_wider_than_unpadded_input() {
        // kernel 3 on a 1x1 input with pad 1: one output pixel, only the centre tap is real.
        check_im2col(
            ConvGeometry {
                channels: 2,
                height: 1,
                width: 1,
                kernel: 3,
                stride: 1,
                pad: 1,
            },
            5,
        );
        check_col2im(
            ConvGeometry {
                channels: 2,
                height: 1,
                width: 2,
                kernel: 3,
                stride: 2,
                pad: 1,
            },
            5,
        );
    }

    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        // <im2col(x), c> == <x, col2im(c)> for every x and c: the defining property of backward.
        let g = ConvGeometry {
            channels: 3,
            height: 6,
            width: 5,
            kernel: 3,
            stride: 2,
            pad: 1,
        };
        let x = to_f64(&random(g.input_len(), 1));
        let c = to_f64(&random(g.col_len(), 2));
        let mut col = vec![0.0; g.col_len()];
        reference::im2col(&x, &g, &mut col);
        let mut back = vec![0.0; g.input_len()];
        reference::col2im(&c, &g, &mut back);
        let lhs: f64 = col.iter().zip(&c).map(|(a, b)| a * b).sum();
        let rhs: f64 = x.iter().zip(&back).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-12, "{lhs} vs {rhs}");
    }
}
