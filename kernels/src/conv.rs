//! 2D convolution over a batch: im2col + GEMM forward, GEMMs + col2im backward.
//!
//! Weights are `[filters][channels][kernel][kernel]` (Darknet's and PyTorch's order), which
//! read row-major is exactly the `filters x col_rows` GEMM operand.

use crate::direct::{self, Pass};
use crate::gemm::{gemm, MatView};
use crate::im2col::{col2im, im2col, ConvGeometry};
use crate::packed::{self, Epilogue, PackedMatrix, Rhs};
use crate::Par;
use std::sync::{Mutex, PoisonError};

/// Length of the workspace [`forward`] needs for `batch` images and `filters` filters: the
/// direct path's ([`direct::workspace_len`]) where it takes that, else one image's column
/// matrix, or nothing for a pointwise (1x1, stride 1, unpadded) convolution, which multiplies
/// the input directly.
pub fn workspace_len(g: &ConvGeometry, batch: usize, filters: usize) -> usize {
    if direct::forward_pays(g, batch, filters) {
        direct::workspace_len(g, batch, filters)
    } else {
        column_workspace_len(g)
    }
}

/// One image's column matrix, or nothing for a pointwise convolution.
fn column_workspace_len(g: &ConvGeometry) -> usize {
    if g.is_pointwise() {
        0
    } else {
        g.col_len()
    }
}

fn check_lengths(
    g: &ConvGeometry,
    batch: usize,
    filters: usize,
    x: usize,
    w: usize,
    y: usize,
    col: Option<usize>,
) {
    debug_assert!(g.is_valid(), "{g:?}");
    debug_assert_eq!(x, batch * g.input_len(), "input length");
    debug_assert_eq!(w, filters * g.col_rows(), "weights length");
    debug_assert_eq!(y, batch * filters * g.col_cols(), "output length");
    debug_assert!(
        col.is_none_or(|col| col >= workspace_len(g, batch, filters)),
        "workspace length"
    );
}

/// Filters, at most, of a layer for which [`forward`] reads the column matrix from the image
/// as our kernel packs it (the weights packed for it on every call) rather than writing it
/// out for faer's product: with few filters each value of the column matrix is used by few
/// multiplies, and writing and reading it back cost as much as the product. Training at
/// 416x128, batch 8 (compare.py against im2col for every layer): 0.91x the step's time at
/// width 1/4 and 0.97x at width 1 with this bound; with the implicit path wherever an image
/// had 4 columns per filter, 0.94x and 1.15x, the layers of 64 and 128 filters at width 1
/// being faster through faer. A pointwise convolution has no column matrix to save.
const IMPLICIT_MAX_FILTERS: usize = 32;

/// Whether [`forward`] takes our kernel with the column matrix read from the image.
fn implicit_forward_pays(g: &ConvGeometry, filters: usize) -> bool {
    packed::available() && !g.is_pointwise() && filters <= IMPLICIT_MAX_FILTERS
}

/// Weights packed by [`forward`] for its implicit path, kept between calls so that the
/// steady state allocates nothing; one per call running at the time.
static PACKED_WEIGHTS: Mutex<Vec<PackedMatrix>> = Mutex::new(Vec::new());

/// `y = w * x + bias` for `batch` images: the direct path where it pays, else our kernel
/// reading the column matrix from the image for few filters, else im2col and faer's
/// product. `x`: `[batch][g.channels][g.height][g.width]`; `y`:
/// `[batch][filters][out_h][out_w]`; `col`: at least [`workspace_len`].
#[allow(clippy::too_many_arguments)]
pub fn forward(
    par: Par,
    g: &ConvGeometry,
    batch: usize,
    filters: usize,
    x: &[f32],
    weights: &[f32],
    bias: Option<&[f32]>,
    y: &mut [f32],
    col: &mut [f32],
) {
    check_lengths(
        g,
        batch,
        filters,
        x.len(),
        weights.len(),
        y.len(),
        Some(col.len()),
    );
    if direct::forward_pays(g, batch, filters) {
        let epilogue = Epilogue {
            bias,
            ..Epilogue::plain(false)
        };
        direct::forward(par, g, batch, filters, x, weights, epilogue, y, col);
    } else if implicit_forward_pays(g, filters) {
        forward_implicit(par, g, batch, filters, x, weights, bias, y);
    } else {
        forward_im2col(par, g, filters, x, weights, bias, y, col);
    }
}

/// [`forward`] by our kernel, the weights packed for this call and the column matrix read
/// from each image.
#[allow(clippy::too_many_arguments)]
fn forward_implicit(
    par: Par,
    g: &ConvGeometry,
    batch: usize,
    filters: usize,
    x: &[f32],
    weights: &[f32],
    bias: Option<&[f32]>,
    y: &mut [f32],
) {
    let pool = || {
        PACKED_WEIGHTS
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    };
    let mut packed = pool().pop().unwrap_or_default();
    packed.repack(MatView::dense(weights, filters, g.col_rows()));
    forward_packed(par, g, batch, &packed, bias, None, x, y);
    pool().push(packed);
}

/// [`forward`] by im2col and faer's product, one image at a time.
#[allow(clippy::too_many_arguments)]
fn forward_im2col(
    par: Par,
    g: &ConvGeometry,
    filters: usize,
    x: &[f32],
    weights: &[f32],
    bias: Option<&[f32]>,
    y: &mut [f32],
    col: &mut [f32],
) {
    let (k, n) = (g.col_rows(), g.col_cols());
    let w = MatView::dense(weights, filters, k);
    for (x_b, y_b) in x.chunks(g.input_len()).zip(y.chunks_mut(filters * n)) {
        if let Some(bias) = bias {
            for (row, &b) in y_b.chunks_mut(n).zip(bias) {
                row.fill(b);
            }
        }
        let cols = if g.is_pointwise() {
            x_b
        } else {
            im2col(par, x_b, g, &mut col[..k * n]);
            &col[..k * n]
        };
        gemm(par, w, MatView::dense(cols, k, n), y_b, n, bias.is_some());
    }
}

/// As [`forward`] with the weights packed once (`weights` is [`PackedMatrix::pack`] of the
/// `filters x col_rows` weight matrix), the column matrix read from the image as the product
/// packs it (no workspace), and the activation fused into the product's store:
/// `y = leaky(w * x + bias)` (or without the leaky ReLU when `leaky_slope` is `None`), in one
/// pass over `y`. Needs [`packed::available`].
#[allow(clippy::too_many_arguments)]
pub fn forward_packed(
    par: Par,
    g: &ConvGeometry,
    batch: usize,
    weights: &PackedMatrix,
    bias: Option<&[f32]>,
    leaky_slope: Option<f32>,
    x: &[f32],
    y: &mut [f32],
) {
    let filters = weights.rows();
    debug_assert_eq!(weights.cols(), g.col_rows(), "packed weights' columns");
    check_lengths(
        g,
        batch,
        filters,
        x.len(),
        filters * g.col_rows(),
        y.len(),
        None,
    );
    let n = g.col_cols();
    let epilogue = Epilogue {
        accumulate: false,
        bias,
        leaky_slope,
    };
    for (x_b, y_b) in x.chunks(g.input_len()).zip(y.chunks_mut(filters * n)) {
        let cols = if g.is_pointwise() {
            Rhs::View(MatView::dense(x_b, g.col_rows(), n))
        } else {
            Rhs::Im2col {
                image: x_b,
                geometry: g,
            }
        };
        packed::gemm_packed(par, weights, cols, y_b, n, epilogue);
    }
}

/// Columns, at least, that backward's products take at once: the column matrices of as many
/// images as reach it side by side. Deep layers of a small image have few columns each (52
/// at 416x128), and one product per image would then pass the whole weight gradient through
/// memory once per image for a short inner dimension.
pub const BACKWARD_COLUMNS: usize = 384;

/// Images that one backward product takes: one where an image has [`BACKWARD_COLUMNS`]
/// columns or more.
fn backward_group(g: &ConvGeometry, batch: usize) -> usize {
    BACKWARD_COLUMNS
        .div_ceil(g.col_cols().max(1))
        .clamp(1, batch.max(1))
}

/// Length of the workspace [`backward`] needs for `batch` images and `filters` filters:
/// [`workspace_len`] when it takes one image at a time, else room for a group's column
/// matrices and output gradients side by side.
pub fn backward_workspace_len(g: &ConvGeometry, batch: usize, filters: usize) -> usize {
    let group = backward_group(g, batch);
    let products = if group == 1 {
        column_workspace_len(g)
    } else {
        (g.col_rows() + filters) * group * g.col_cols()
    };
    let direct_pass = [Pass::WeightGradient, Pass::InputGradient]
        .into_iter()
        .any(|pass| direct::pays(pass, g, filters));
    if direct_pass {
        products.max(direct::workspace_len(g, batch, filters))
    } else {
        products
    }
}

/// Gradients of [`forward`]: adds into `dw` (and `db`, and `dx` when given) from `dy`, each
/// gradient by the direct path where it pays, else by products over column matrices.
/// Needs the forward's input `x`; recomputes the column matrices rather than keeping one per
/// image, so that training memory does not grow by `kernel^2` times the activations. `col`:
/// at least [`backward_workspace_len`].
#[allow(clippy::too_many_arguments)]
pub fn backward(
    par: Par,
    g: &ConvGeometry,
    batch: usize,
    filters: usize,
    x: &[f32],
    weights: &[f32],
    dy: &[f32],
    mut dx: Option<&mut [f32]>,
    dw: &mut [f32],
    db: Option<&mut [f32]>,
    col: &mut [f32],
) {
    check_lengths(g, batch, filters, x.len(), weights.len(), dy.len(), None);
    debug_assert!(
        col.len() >= backward_workspace_len(g, batch, filters),
        "workspace length"
    );
    let (k, n) = (g.col_rows(), g.col_cols());
    let w = MatView::dense(weights, filters, k);
    if let Some(db) = db {
        for dy_b in dy.chunks(filters * n) {
            for (d, row) in db.iter_mut().zip(dy_b.chunks(n)) {
                *d += row.iter().sum::<f32>();
            }
        }
    }
    let mut dw = Some(dw);
    if direct::pays(Pass::WeightGradient, g, filters) {
        let dw = dw.take().expect("the weight gradient");
        direct::weight_gradient(par, g, batch, filters, x, dy, dw, col);
    }
    if direct::pays(Pass::InputGradient, g, filters) {
        if let Some(dx) = dx.take() {
            direct::input_gradient(par, g, batch, filters, weights, dy, dx, col);
        }
    }
    if dw.is_none() && dx.is_none() {
        return;
    }
    let group = backward_group(g, batch);
    if group > 1 {
        for first in (0..batch).step_by(group) {
            let images = first..(first + group).min(batch);
            let (dx, dw) = (dx.as_deref_mut(), dw.as_deref_mut());
            backward_group_of_images(par, g, filters, images, x, w, dy, dx, dw, col);
        }
        return;
    }
    for (b, dy_b) in dy.chunks(filters * n).enumerate() {
        let x_b = &x[b * g.input_len()..(b + 1) * g.input_len()];
        let dy_m = MatView::dense(dy_b, filters, n);
        if g.is_pointwise() {
            if let Some(dw) = dw.as_deref_mut() {
                gemm(par, dy_m, MatView::dense(x_b, k, n).t(), dw, k, true);
            }
            if let Some(dx) = dx.as_deref_mut() {
                let dx_b = &mut dx[b * g.input_len()..(b + 1) * g.input_len()];
                input_gradient_product(par, w, dy_m, dx_b, n, true);
            }
            continue;
        }
        let col = &mut col[..k * n];
        im2col(par, x_b, g, col);
        if let Some(dw) = dw.as_deref_mut() {
            gemm(par, dy_m, MatView::dense(col, k, n).t(), dw, k, true);
        }
        if let Some(dx) = dx.as_deref_mut() {
            input_gradient_product(par, w, dy_m, col, n, false);
            col2im(
                par,
                col,
                g,
                &mut dx[b * g.input_len()..(b + 1) * g.input_len()],
            );
        }
    }
}

/// [`backward`]'s products for the images `images` at once: their column matrices side by
/// side (`k x images * n`) and their output gradients likewise (`filters x images * n`); the
/// weight gradient only when `dw` is given.
#[allow(clippy::too_many_arguments)]
fn backward_group_of_images(
    par: Par,
    g: &ConvGeometry,
    filters: usize,
    images: std::ops::Range<usize>,
    x: &[f32],
    w: MatView,
    dy: &[f32],
    dx: Option<&mut [f32]>,
    dw: Option<&mut [f32]>,
    workspace: &mut [f32],
) {
    let (k, n, input_len) = (g.col_rows(), g.col_cols(), g.input_len());
    let wide = images.len() * n;
    let (cols, rest) = workspace.split_at_mut(k * wide);
    let dys = &mut rest[..filters * wide];
    // Image j's columns are columns j n .. (j + 1) n of the group's matrices.
    let place_block = |src: &[f32], dst: &mut [f32], j: usize| {
        for (dst, src) in dst.chunks_exact_mut(wide).zip(src.chunks_exact(n)) {
            dst[j * n..(j + 1) * n].copy_from_slice(src);
        }
    };
    let x = &x[images.start * input_len..images.end * input_len];
    for (j, b) in images.clone().enumerate() {
        if g.is_pointwise() {
            place_block(&x[j * input_len..(j + 1) * input_len], cols, j);
        }
        place_block(&dy[b * filters * n..(b + 1) * filters * n], dys, j);
    }
    if !g.is_pointwise() {
        im2col(par, x, g, cols);
    }
    let dys_m = MatView::dense(dys, filters, wide);
    if let Some(dw) = dw {
        gemm(par, dys_m, MatView::dense(cols, k, wide).t(), dw, k, true);
    }
    let Some(dx) = dx else { return };
    // The column matrices are spent: their gradients take their place.
    input_gradient_product(par, w, dys_m, cols, wide, false);
    let dx = &mut dx[images.start * input_len..images.end * input_len];
    if !g.is_pointwise() {
        col2im(par, cols, g, dx);
        return;
    }
    for (j, dx_b) in dx.chunks_exact_mut(input_len).enumerate() {
        for (dst, src) in dx_b.chunks_exact_mut(n).zip(cols.chunks_exact(wide)) {
            for (d, s) in dst.iter_mut().zip(&src[j * n..(j + 1) * n]) {
                *d += s;
            }
        }
    }
}

/// `c = wᵀ dy` (`c += wᵀ dy` when `accumulate`), the input gradient's product: our kernel
/// where the CPU has it, faer's product elsewhere. On training's shapes (two threads) ours
/// had 1.03-1.3x faer's throughput, and 2.0x (133 against 65 GFLOP/s) at the deepest layers'
/// 9216 x 1024 x 416 over a batch of 8; faer stays faster for the weight gradient, whose B is
/// a transposed column matrix (1.4-2.3x ours).
fn input_gradient_product(
    par: Par,
    w: MatView,
    dy: MatView,
    c: &mut [f32],
    ldc: usize,
    accumulate: bool,
) {
    if packed::available() {
        packed::gemm(par, w.t(), dy, c, ldc, Epilogue::plain(accumulate));
    } else {
        gemm(par, w.t(), dy, c, ldc, accumulate);
    }
}

/// FLOPs of one forward over `batch` images (2 per multiply-add, bias not counted).
pub fn forward_flops(g: &ConvGeometry, batch: usize, filters: usize) -> f64 {
    crate::gemm::flops(filters, g.col_cols(), g.col_rows()) * batch as f64
}

/// Direct convolution by definition.
pub mod reference {
    use crate::im2col::ConvGeometry;
    use crate::Float;

    /// Visits every (output, weight, input) index triple that contributes a product.
    fn for_each_tap(
        g: &ConvGeometry,
        batch: usize,
        filters: usize,
        mut f: impl FnMut(usize, usize, usize),
    ) {
        let (oh_n, ow_n, k) = (g.out_h(), g.out_w(), g.kernel);
        for b in 0..batch {
            for o in 0..filters {
                for oh in 0..oh_n {
                    for ow in 0..ow_n {
                        let yi = ((b * filters + o) * oh_n + oh) * ow_n + ow;
                        for c in 0..g.channels {
                            for ki in 0..k {
                                for kj in 0..k {
                                    let ih = (oh * g.stride + ki).wrapping_sub(g.pad);
                                    let iw = (ow * g.stride + kj).wrapping_sub(g.pad);
                                    if ih < g.height && iw < g.width {
                                        let xi =
                                            ((b * g.channels + c) * g.height + ih) * g.width + iw;
                                        let wi = ((o * g.channels + c) * k + ki) * k + kj;
                                        f(yi, wi, xi);
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// `y = w * x + bias`, same layouts as the fast kernel.
    pub fn forward<T: Float>(
        g: &ConvGeometry,
        batch: usize,
        filters: usize,
        x: &[T],
        weights: &[T],
        bias: Option<&[T]>,
        y: &mut [T],
    ) {
        let plane = g.out_h() * g.out_w();
        for (i, v) in y.iter_mut().enumerate() {
            *v = bias.map_or(T::ZERO, |b| b[(i / plane) % filters]);
        }
        for_each_tap(g, batch, filters, |yi, wi, xi| y[yi] += weights[wi] * x[xi]);
    }

    /// Adds the gradients of [`forward`] into `dx`, `dw` and `db`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward<T: Float>(
        g: &ConvGeometry,
        batch: usize,
        filters: usize,
        x: &[T],
        weights: &[T],
        dy: &[T],
        dx: &mut [T],
        dw: &mut [T],
        db: &mut [T],
    ) {
        let plane = g.out_h() * g.out_w();
        for (i, &d) in dy.iter().enumerate() {
            db[(i / plane) % filters] += d;
        }
        for_each_tap(g, batch, filters, |yi, wi, xi| {
            dw[wi] += dy[yi] * x[xi];
            dx[xi] += dy[yi] * weights[wi];
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::*;
    use proptest::prelude::*;

    fn geometry() -> impl Strategy<Value = (ConvGeometry, usize, usize)> {
        (
            geometries(vec![1, 3, 17], 1..10, vec![1, 3]),
            1usize..3,
            prop::sample::select(vec![1usize, 2, 5, 16]),
        )
    }

    fn check(g: ConvGeometry, batch: usize, filters: usize, seed: u64) {
        let x = random(batch * g.input_len(), seed);
        let w = random(filters * g.col_rows(), seed + 1);
        let bias = random(filters, seed + 2);
        let dy = random(batch * filters * g.col_cols(), seed + 3);
        let mut y_ref = vec![0.0; dy.len()];
        reference::forward(&g, batch, filters, &x, &w, Some(&bias), &mut y_ref);
        let (mut dx_ref, mut dw_ref, mut db_ref) =
            (vec![0.5; x.len()], vec![0.25; w.len()], vec![1.0; filters]);
        reference::backward(
            &g,
            batch,
            filters,
            &x,
            &w,
            &dy,
            &mut dx_ref,
            &mut dw_ref,
            &mut db_ref,
        );
        let tol = 2e-5
            * ((g.col_rows() * g.col_cols() * batch) as f32)
                .sqrt()
                .max(1.0);
        for par in pars() {
            // Room for the im2col path too, which the direct path's shapes do not take.
            let col_len = workspace_len(&g, batch, filters).max(column_workspace_len(&g));
            let mut col = vec![f32::NAN; col_len];
            let mut bwd_col = vec![f32::NAN; backward_workspace_len(&g, batch, filters)];
            let forward_into = |bias: Option<&[f32]>, y: &mut [f32], col: &mut [f32]| {
                forward(par, &g, batch, filters, &x, &w, bias, y, col)
            };
            let mut y = vec![f32::NAN; dy.len()];
            forward_into(Some(&bias), &mut y, &mut col);
            assert!(
                max_rel_err(&y, &y_ref) < tol,
                "forward {g:?} b{batch} f{filters} {par:?}"
            );
            // Both of forward's paths, whichever this shape takes.
            let mut y_path = vec![f32::NAN; dy.len()];
            forward_im2col(par, &g, filters, &x, &w, Some(&bias), &mut y_path, &mut col);
            assert!(max_rel_err(&y_path, &y_ref) < tol, "im2col {g:?} {par:?}");
            if packed::available() {
                y_path.fill(f32::NAN);
                forward_implicit(par, &g, batch, filters, &x, &w, Some(&bias), &mut y_path);
                assert!(max_rel_err(&y_path, &y_ref) < tol, "implicit {g:?} {par:?}");
            }
            let mut y_nobias = vec![f32::NAN; dy.len()];
            forward_into(None, &mut y_nobias, &mut col);
            let shifted: Vec<f32> = y_nobias
                .iter()
                .enumerate()
                .map(|(i, v)| v + bias[(i / g.col_cols()) % filters])
                .collect();
            assert!(max_rel_err(&shifted, &y_ref) < tol, "forward without bias");
            if packed::available() {
                let packed = PackedMatrix::pack(MatView::dense(&w, filters, g.col_rows()));
                for leaky in [None, Some(0.1)] {
                    let mut y_packed = vec![f32::NAN; dy.len()];
                    forward_packed(
                        par,
                        &g,
                        batch,
                        &packed,
                        Some(&bias),
                        leaky,
                        &x,
                        &mut y_packed,
                    );
                    let want: Vec<f32> = y_ref
                        .iter()
                        .map(|&v| {
                            if leaky.is_some() && v < 0.0 {
                                0.1 * v
                            } else {
                                v
                            }
                        })
                        .collect();
                    assert!(
                        max_rel_err(&y_packed, &want) < tol,
                        "packed forward {g:?} b{batch} f{filters} leaky {leaky:?} {par:?}"
                    );
                }
            }
            let (mut dx, mut dw, mut db) =
                (vec![0.5; x.len()], vec![0.25; w.len()], vec![1.0; filters]);
            backward(
                par,
                &g,
                batch,
                filters,
                &x,
                &w,
                &dy,
                Some(&mut dx),
                &mut dw,
                Some(&mut db),
                &mut bwd_col,
            );
            assert!(
                max_rel_err(&dx, &dx_ref) < tol,
                "dx {g:?} b{batch} f{filters} {par:?}"
            );
            assert!(
                max_rel_err(&dw, &dw_ref) < tol,
                "dw {g:?} b{batch} f{filters} {par:?}"
            );
            assert!(max_rel_err(&db, &db_ref) < tol, "db {g:?} {par:?}");
        }
    }

    proptest! {
        #[test]
        fn conv_matches_reference((g, batch, filters) in geometry(), seed in any::<u64>()) {
            check(g, batch, filters, seed);
        }
    }

    #[test]
    fn backward_groups_small_images_and_takes_large_ones_alone() {
        // 100 columns: groups of 4 images and a last group of 1 out of 5, for 3x3 and 1x1;
        // 480 columns: one image per product even in a batch.
        for (height, width, batch, kernel) in [(10, 10, 5, 3), (10, 10, 5, 1), (20, 24, 2, 3)] {
            let g = ConvGeometry {
                channels: 3,
                height,
                width,
                kernel,
                stride: 1,
                pad: kernel / 2,
            };
            let expected_group = if g.col_cols() == 100 { 4 } else { 1 };
            assert_eq!(backward_group(&g, batch), expected_group, "{g:?}");
            check(g, batch, 5, 11);
        }
    }

    #[test]
    fn pointwise_and_darknet_like_shapes() {
        let g = ConvGeometry {
            channels: 64,
            height: 8,
            width: 13,
            kernel: 1,
            stride: 1,
            pad: 0,
        };
        check(g, 2, 33, 1);
        let g = same_3x3(17, 16, 26);
        check(g, 3, 65, 2);
    }

    /// Shrunk by proptest: a 1x1 image padded to 3x3 made faer's row-major-destination GEMM
    /// write wrong values (see `gemm::gemm`).
    #[test]
    fn regression_single_pixel_padded_pointwise() {
        let g = ConvGeometry {
            channels: 1,
            height: 1,
            width: 1,
            kernel: 1,
            stride: 1,
            pad: 1,
        };
        check(g, 1, 1, 0);
    }

    #[test]
    fn reference_backward_matches_finite_differences() {
        let g = ConvGeometry {
            channels: 2,
            height: 5,
            width: 4,
            kernel: 3,
            stride: 2,
            pad: 1,
        };
        let (batch, filters) = (2, 3);
        let x = to_f64(&random(batch * g.input_len(), 1));
        let w = to_f64(&random(filters * g.col_rows(), 2));
        let bias = to_f64(&random(filters, 3));
        let r = to_f64(&random(batch * filters * g.col_cols(), 4));
        let loss = |x: &[f64], w: &[f64], bias: &[f64]| {
            let mut y = vec![0.0; r.len()];
            reference::forward(&g, batch, filters, x, w, Some(bias), &mut y);
            y.iter().zip(&r).map(|(a, b)| a * b).sum::<f64>()
        };
        let (mut dx, mut dw, mut db) = (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; filters]);
        reference::backward(&g, batch, filters, &x, &w, &r, &mut dx, &mut dw, &mut db);
        assert_gradient("dx", &dx, &x, 1e-6, |x| loss(x, &w, &bias));
        assert_gradient("dw", &dw, &w, 1e-6, |w| loss(&x, w, &bias));
        assert_gradient("db", &db, &bias, 1e-6, |b| loss(&x, &w, b));
    }
}
