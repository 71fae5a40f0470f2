//! Max pooling with Darknet's geometry, and global average pooling.
//!
//! Darknet pads a max pool by `pad` in total (default `size - 1`), `pad / 2` of it before:
//! `out = (in + pad - size) / stride + 1`. So size 2 stride 2 halves an even input, and size 2
//! stride 1 keeps the size ("same" pool, used by tiny YOLO); windows over the padding ignore it.

use crate::{parallel, Par};
use rayon::prelude::*;

/// Geometry of a max pool over one `height x width` plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolGeometry {
    /// Input height.
    pub height: usize,
    /// Input width.
    pub width: usize,
    /// Window size (square).
    pub size: usize,
    /// Step between windows.
    pub stride: usize,
    /// Total padding, `pad / 2` of it before the first row and column.
    pub pad: usize,
}

impl PoolGeometry {
    /// Darknet's default padding, `size - 1`.
    pub fn darknet(height: usize, width: usize, size: usize, stride: usize) -> Self {
        Self {
            height,
            width,
            size,
            stride,
            pad: size.saturating_sub(1),
        }
    }

    /// Output height.
    pub fn out_h(&self) -> usize {
        (self.height + self.pad - self.size) / self.stride + 1
    }

    /// Output width.
    pub fn out_w(&self) -> usize {
        (self.width + self.pad - self.size) / self.stride + 1
    }

    /// Whether every window overlaps the input.
    pub fn is_valid(&self) -> bool {
        self.size > 0
            && self.stride > 0
            && self.height + self.pad >= self.size
            && self.width + self.pad >= self.size
            && self.pad / 2 < self.size
    }

    fn in_len(&self) -> usize {
        self.height * self.width
    }

    fn out_len(&self) -> usize {
        self.out_h() * self.out_w()
    }
}

/// The max of one window and its index in the plane; the first maximum wins ties.
#[inline]
fn window_max(g: &PoolGeometry, plane: &[f32], oh: usize, ow: usize) -> (f32, u32) {
    let before = g.pad / 2;
    let (mut best, mut arg) = (f32::MIN, 0u32);
    let mut found = false;
    for ki in 0..g.size {
        let ih = (oh * g.stride + ki).wrapping_sub(before);
        if ih >= g.height {
            continue;
        }
        for kj in 0..g.size {
            let iw = (ow * g.stride + kj).wrapping_sub(before);
            if iw >= g.width {
                continue;
            }
            let i = ih * g.width + iw;
            if !found || plane[i] > best {
                (best, arg, found) = (plane[i], i as u32, true);
            }
        }
    }
    (best, arg)
}

crate::simd_dispatch! {
/// `out[j]` = the max of the 2x2 block at columns `2j, 2j + 1` of rows `r0` and `r1`.
fn max_of_pairs(r0: &[f32], r1: &[f32], out: &mut [f32]) {
    for ((o, a), b) in out.iter_mut().zip(r0.chunks_exact(2)).zip(r1.chunks_exact(2)) {
        *o = a[0].max(a[1]).max(b[0].max(b[1]));
    }
}
}

crate::simd_dispatch! {
/// [`max_of_pairs`] and each max's index in the plane, `first` being that of `r0[0]` and
/// `width` the distance to `r1[0]`; scan order, the first maximum winning ties, as
/// `window_max`. Selects rather than branches, so that it vectorises.
fn argmax_of_pairs(r0: &[f32], r1: &[f32], first: u32, width: u32, out: &mut [f32], args: &mut [u32]) {
    let windows = out.iter_mut().zip(args).zip(r0.chunks_exact(2)).zip(r1.chunks_exact(2));
    for (j, (((o, arg), a), b)) in windows.enumerate() {
        let (mut best, mut at) = (a[0], 0);
        for (v, offset) in [(a[1], 1), (b[0], width), (b[1], width + 1)] {
            if v > best {
                (best, at) = (v, offset);
            }
        }
        (*o, *arg) = (best, first + 2 * j as u32 + at);
    }
}
}

crate::simd_dispatch! {
/// The inverse of [`argmax_of_pairs`] for one row of windows: each `dy[j]` written where its
/// max came from in the rows `top` and `bottom`, zero in the three other places.
fn spread_pairs(dy: &[f32], args: &[u32], first: u32, width: u32, top: &mut [f32], bottom: &mut [f32]) {
    let windows = dy.iter().zip(args).zip(top.chunks_exact_mut(2)).zip(bottom.chunks_exact_mut(2));
    for (j, (((&d, &arg), t), b)) in windows.enumerate() {
        let at = arg - first - 2 * j as u32;
        let pick = |offset: u32| if at == offset { d } else { 0.0 };
        (t[0], t[1], b[0], b[1]) = (pick(0), pick(1), pick(width), pick(width + 1));
    }
}
}

fn pool_plane(g: &PoolGeometry, x: &[f32], y: &mut [f32], mut argmax: Option<&mut [u32]>) {
    let ow_n = g.out_w();
    let fast = g.size == 2
        && g.stride == 2
        && g.pad / 2 == 0
        && g.height.is_multiple_of(2)
        && g.width.is_multiple_of(2);
    for oh in 0..g.out_h() {
        let out = &mut y[oh * ow_n..(oh + 1) * ow_n];
        if fast {
            let (r0, r1) = (
                &x[2 * oh * g.width..][..g.width],
                &x[(2 * oh + 1) * g.width..][..g.width],
            );
            match argmax.as_deref_mut() {
                None => max_of_pairs(r0, r1, out),
                Some(argmax) => {
                    let args = &mut argmax[oh * ow_n..(oh + 1) * ow_n];
                    let first = (2 * oh * g.width) as u32;
                    argmax_of_pairs(r0, r1, first, g.width as u32, out, args);
                }
            }
        } else {
            for (ow, o) in out.iter_mut().enumerate() {
                let (v, i) = window_max(g, x, oh, ow);
                *o = v;
                if let Some(argmax) = argmax.as_deref_mut() {
                    argmax[oh * ow_n + ow] = i;
                }
            }
        }
    }
}

/// Max pool of `planes` planes (`batch * channels`). With `argmax`, records for backward the
/// index inside its plane of each output's source.
pub fn max_pool_forward(
    par: Par,
    g: &PoolGeometry,
    planes: usize,
    x: &[f32],
    y: &mut [f32],
    argmax: Option<&mut [u32]>,
) {
    debug_assert!(g.is_valid(), "{g:?}");
    debug_assert_eq!(x.len(), planes * g.in_len());
    debug_assert_eq!(y.len(), planes * g.out_len());
    debug_assert!(g.in_len() <= u32::MAX as usize);
    let (il, ol) = (g.in_len(), g.out_len());
    let go = parallel(par, x.len());
    match argmax {
        Some(argmax) => {
            debug_assert_eq!(argmax.len(), y.len());
            let work =
                |((x, y), a): ((&[f32], &mut [f32]), &mut [u32])| pool_plane(g, x, y, Some(a));
            if go {
                x.par_chunks(il)
                    .zip(y.par_chunks_mut(ol))
                    .zip(argmax.par_chunks_mut(ol))
                    .for_each(work);
            } else {
                x.chunks(il)
                    .zip(y.chunks_mut(ol))
                    .zip(argmax.chunks_mut(ol))
                    .for_each(work);
            }
        }
        None => {
            let work = |(x, y): (&[f32], &mut [f32])| pool_plane(g, x, y, None);
            if go {
                x.par_chunks(il).zip(y.par_chunks_mut(ol)).for_each(work);
            } else {
                x.chunks(il).zip(y.chunks_mut(ol)).for_each(work);
            }
        }
    }
}

/// Adds each output gradient onto the input its max came from; without `accumulate`,
/// overwrites `dx` with that (zero where no max came from), so that a gradient with no other
/// contribution needs no clearing first.
pub fn max_pool_backward(
    par: Par,
    g: &PoolGeometry,
    planes: usize,
    argmax: &[u32],
    dy: &[f32],
    dx: &mut [f32],
    accumulate: bool,
) {
    debug_assert_eq!(dx.len(), planes * g.in_len());
    debug_assert!(dy.len() == planes * g.out_len() && argmax.len() == dy.len());
    let (il, ol) = (g.in_len(), g.out_len());
    // Windows that tile the plane: each written whole, the plane in one pass.
    let tiles = g.size == 2
        && g.stride == 2
        && g.pad / 2 == 0
        && g.height.is_multiple_of(2)
        && g.width.is_multiple_of(2);
    let work = |((dx, dy), a): ((&mut [f32], &[f32]), &[u32])| {
        if !accumulate && tiles {
            let (w, ow_n) = (g.width, g.out_w());
            let rows = dx.chunks_exact_mut(2 * w).zip(dy.chunks_exact(ow_n));
            for (oh, (rows, dy)) in rows.enumerate() {
                let (top, bottom) = rows.split_at_mut(w);
                let a = &a[oh * ow_n..][..ow_n];
                spread_pairs(dy, a, (2 * oh * w) as u32, w as u32, top, bottom);
            }
            return;
        }
        if !accumulate {
            dx.fill(0.0);
        }
        for (&d, &i) in dy.iter().zip(a) {
            dx[i as usize] += d;
        }
    };
    if parallel(par, dx.len()) {
        dx.par_chunks_mut(il)
            .zip(dy.par_chunks(ol))
            .zip(argmax.par_chunks(ol))
            .for_each(work);
    } else {
        dx.chunks_mut(il)
            .zip(dy.chunks(ol))
            .zip(argmax.chunks(ol))
            .for_each(work);
    }
}

/// `y[p] = mean of plane p`, for `planes = batch * channels` planes of `plane` values.
pub fn global_avg_pool_forward(x: &[f32], plane: usize, y: &mut [f32]) {
    for (o, p) in y.iter_mut().zip(x.chunks(plane)) {
        *o = (p.iter().map(|&v| v as f64).sum::<f64>() / plane as f64) as f32;
    }
}

/// Adds `dy[p] / plane` to every value of plane p.
pub fn global_avg_pool_backward(dy: &[f32], plane: usize, dx: &mut [f32]) {
    for (&d, p) in dy.iter().zip(dx.chunks_mut(plane)) {
        let share = d / plane as f32;
        p.iter_mut().for_each(|v| *v += share);
    }
}

/// Definitions.
pub mod reference {
    use super::PoolGeometry;
    use crate::Float;

    /// Max pool: each output is the largest input under its window (padding ignored); also
    /// returns, per output, the flat input index of the first maximum.
    pub fn max_pool_forward<T: Float>(
        g: &PoolGeometry,
        planes: usize,
        x: &[T],
        y: &mut [T],
    ) -> Vec<usize> {
        let before = g.pad / 2;
        let mut argmax = vec![0; y.len()];
        for p in 0..planes {
            for oh in 0..g.out_h() {
                for ow in 0..g.out_w() {
                    let mut best: Option<(T, usize)> = None;
                    for ki in 0..g.size {
                        for kj in 0..g.size {
                            let (ih, iw) = (
                                (oh * g.stride + ki) as isize - before as isize,
                                (ow * g.stride + kj) as isize - before as isize,
                            );
                            if ih < 0 || iw < 0 || ih >= g.height as isize || iw >= g.width as isize
                            {
                                continue;
                            }
                            let i = (p * g.height + ih as usize) * g.width + iw as usize;
                            if best.is_none_or(|(b, _)| x[i] > b) {
                                best = Some((x[i], i));
                            }
                        }
                    }
                    let o = (p * g.out_h() + oh) * g.out_w() + ow;
                    let (v, i) = best.expect("every window overlaps the input");
                    y[o] = v;
                    argmax[o] = i;
                }
            }
        }
        argmax
    }

    /// Adds each output gradient onto the input of its maximum.
    pub fn max_pool_backward<T: Float>(argmax: &[usize], dy: &[T], dx: &mut [T]) {
        for (&i, &d) in argmax.iter().zip(dy) {
            dx[i] += d;
        }
    }

    /// Mean of each plane.
    pub fn global_avg_pool_forward<T: Float>(x: &[T], plane: usize, y: &mut [T]) {
        for (o, p) in y.iter_mut().zip(x.chunks(plane)) {
            let mut s = T::ZERO;
            for &v in p {
                s += v;
            }
            *o = s / T::from_f64(plane as f64);
        }
    }

    /// Adds `dy / plane` to each plane's values.
    pub fn global_avg_pool_backward<T: Float>(dy: &[T], plane: usize, dx: &mut [T]) {
        for (&d, p) in dy.iter().zip(dx.chunks_mut(plane)) {
            for v in p {
                *v += d / T::from_f64(plane as f64);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::*;
    use proptest::prelude::*;

    fn check(g: PoolGeometry, planes: usize, seed: u64) {
        // Coarse values make ties common, so the tie rule is exercised too.
        let x: Vec<f32> = random(planes * g.in_len(), seed)
            .iter()
            .map(|v| (v * 4.0).round())
            .collect();
        let dy = random(planes * g.out_len(), seed + 1);
        let mut y_ref = vec![0.0; dy.len()];
        let arg_ref = reference::max_pool_forward(&g, planes, &x, &mut y_ref);
        let mut dx_ref = vec![0.5; x.len()];
        reference::max_pool_backward(&arg_ref, &dy, &mut dx_ref);
        for par in pars() {
            let mut y = vec![0.0; dy.len()];
            let mut arg = vec![0u32; dy.len()];
            max_pool_forward(par, &g, planes, &x, &mut y, Some(&mut arg));
            assert_eq!(y, y_ref, "{g:?}");
            let mut y2 = vec![0.0; dy.len()];
            max_pool_forward(par, &g, planes, &x, &mut y2, None);
            assert_eq!(y2, y_ref, "{g:?} without argmax");
            let mut dx = vec![0.5; x.len()];
            max_pool_backward(par, &g, planes, &arg, &dy, &mut dx, true);
            assert!(max_rel_err(&dx, &dx_ref) < 1e-6, "{g:?}");
            let mut fresh = vec![f32::NAN; x.len()];
            max_pool_backward(par, &g, planes, &arg, &dy, &mut fresh, false);
            let added: Vec<f32> = dx_ref.iter().map(|d| d - 0.5).collect();
            assert!(max_rel_err(&fresh, &added) < 1e-6, "{g:?} overwritten");
        }
    }

    proptest! {
        #[test]
        fn max_pool_matches_reference(
            h in 1usize..14, w in 1usize..14, planes in 1usize..6,
            (size, stride) in prop::sample::select(vec![(2usize, 2usize), (2, 1), (3, 2), (3, 1)]),
            seed in any::<u64>(),
        ) {
            let g = PoolGeometry::darknet(h, w, size, stride);
            prop_assume!(g.is_valid());
            check(g, planes, seed);
        }
    }

    #[test]
    fn darknet_output_sizes() {
        assert_eq!(
            (
                PoolGeometry::darknet(12, 40, 2, 2).out_h(),
                PoolGeometry::darknet(12, 40, 2, 2).out_w()
            ),
            (6, 20)
        );
        assert_eq!(PoolGeometry::darknet(13, 13, 2, 2).out_h(), 7);
        assert_eq!(PoolGeometry::darknet(13, 13, 2, 1).out_h(), 13);
        check(PoolGeometry::darknet(64, 130, 2, 2), 9, 3); // parallel path, fast 2x2
    }

    #[test]
    fn global_avg_pool_matches_reference_and_finite_differences() {
        let (planes, plane) = (6, 13);
        let x = random(planes * plane, 1);
        let mut y = vec![0.0; planes];
        let mut y_ref = vec![0.0; planes];
        global_avg_pool_forward(&x, plane, &mut y);
        reference::global_avg_pool_forward(&x, plane, &mut y_ref);
        assert!(max_rel_err(&y, &y_ref) < 1e-6);
        let r = to_f64(&random(planes, 2));
        let x64 = to_f64(&x);
        let mut dx = vec![0.0; x.len()];
        reference::global_avg_pool_backward(&r, plane, &mut dx);
        let numeric = numeric_gradient(&x64, 1e-6, |x| {
            let mut y = vec![0.0; planes];
            reference::global_avg_pool_forward(x, plane, &mut y);
            y.iter().zip(&r).map(|(a, b)| a * b).sum()
        });
        assert_close_f64("dx", &dx, &numeric, 1e-6);
        let mut dx32 = vec![0.0; x.len()];
        global_avg_pool_backward(&random(planes, 2), plane, &mut dx32);
        let dx_f32: Vec<f32> = dx.iter().map(|&v| v as f32).collect();
        assert!(max_rel_err(&dx32, &dx_f32) < 1e-6);
    }

    #[test]
    fn reference_max_pool_backward_matches_finite_differences() {
        // Distinct values, so the argmax does not flip within the difference step.
        let g = PoolGeometry::darknet(5, 6, 2, 2);
        let planes = 2;
        let x: Vec<f64> = (0..planes * 30)
            .map(|i| ((i * 37) % 61) as f64 * 0.1)
            .collect();
        let r = to_f64(&random(planes * g.out_len(), 3));
        let mut y = vec![0.0; r.len()];
        let arg = reference::max_pool_forward(&g, planes, &x, &mut y);
        let mut dx = vec![0.0; x.len()];
        reference::max_pool_backward(&arg, &r, &mut dx);
        let numeric = numeric_gradient(&x, 1e-4, |x| {
            let mut y = vec![0.0; r.len()];
            reference::max_pool_forward(&g, planes, x, &mut y);
            y.iter().zip(&r).map(|(a, b)| a * b).sum()
        });
        assert_close_f64("dx", &dx, &numeric, 1e-6);
    }
}
