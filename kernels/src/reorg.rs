//! Reorg with stride s, `[n, c, h, w] -> [n, c s^2, h / s, w / s]`, in two semantics.
//!
//! - [`ReorgKind::Darknet`]: Darknet's `reorg_cpu(x, w, h, c, batch, s, forward = 0, out)` as
//!   its reorg layer calls it, which is NOT a space-to-depth: it reads the input as if it were
//!   `[c / s^2, h s, w s]` and writes the output as if it were `[c, h, w]`. Pretrained YOLOv2
//!   weights were trained through this permutation, so importing them needs it.
//! - [`ReorgKind::SpaceToDepth`]: the plain space-to-depth of PyTorch's `pixel_unshuffle`:
//!   output channel `c s^2 + dy s + dx` holds input channel c at offset `(dy, dx)`.
//!
//! Both are permutations; backward scatters the gradient back through the same index map.

/// Which reorg permutation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReorgKind {
    /// Darknet's `reorg_cpu` as used by YOLOv2's reorg layer.
    Darknet,
    /// PyTorch's `pixel_unshuffle`.
    SpaceToDepth,
}

/// The input index of every output element, for one batch of `[batch, c, h, w]` inputs.
/// `h` and `w` must be multiples of `stride`, and for Darknet's semantics `c` of `stride^2`.
pub fn source_indices(
    kind: ReorgKind,
    batch: usize,
    c: usize,
    h: usize,
    w: usize,
    stride: usize,
) -> Vec<usize> {
    let len = batch * c * h * w;
    let mut src = vec![0usize; len];
    let s = stride;
    match kind {
        ReorgKind::Darknet => {
            // Darknet's loop, verbatim in meaning: out[in_index] = x[out_index].
            let out_c = c / (s * s);
            for b in 0..batch {
                for k in 0..c {
                    for j in 0..h {
                        for i in 0..w {
                            let in_index = i + w * (j + h * (k + c * b));
                            let c2 = k % out_c;
                            let offset = k / out_c;
                            let w2 = i * s + offset % s;
                            let h2 = j * s + offset / s;
                            let out_index = w2 + w * s * (h2 + h * s * (c2 + out_c * b));
                            src[in_index] = out_index;
                        }
                    }
                }
            }
        }
        ReorgKind::SpaceToDepth => {
            let (oh, ow) = (h / s, w / s);
            for b in 0..batch {
                for ch in 0..c {
                    for dy in 0..s {
                        for dx in 0..s {
                            let oc = ch * s * s + dy * s + dx;
                            for y in 0..oh {
                                for x in 0..ow {
                                    let o = ((b * c * s * s + oc) * oh + y) * ow + x;
                                    src[o] = ((b * c + ch) * h + y * s + dy) * w + x * s + dx;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    src
}

/// Whether the shape admits the permutation.
pub fn is_valid(kind: ReorgKind, c: usize, h: usize, w: usize, stride: usize) -> bool {
    stride > 0
        && h.is_multiple_of(stride)
        && w.is_multiple_of(stride)
        && (kind == ReorgKind::SpaceToDepth || c.is_multiple_of(stride * stride))
}

/// `y[i] = x[src[i]]` with a precomputed index map (layers compute it once per shape).
pub fn forward(src: &[usize], x: &[f32], y: &mut [f32]) {
    debug_assert!(src.len() == x.len() && x.len() == y.len());
    for (o, &i) in y.iter_mut().zip(src) {
        *o = x[i];
    }
}

/// `dx[src[i]] += dy[i]`.
pub fn backward(src: &[usize], dy: &[f32], dx: &mut [f32]) {
    debug_assert!(src.len() == dy.len() && dy.len() == dx.len());
    for (&d, &i) in dy.iter().zip(src) {
        dx[i] += d;
    }
}

/// Direct definitions, in any precision, without an index map.
pub mod reference {
    use crate::Float;

    /// PyTorch's `pixel_unshuffle`, by its definition.
    pub fn space_to_depth<T: Float>(
        batch: usize,
        c: usize,
        h: usize,
        w: usize,
        s: usize,
        x: &[T],
    ) -> Vec<T> {
        let (oh, ow) = (h / s, w / s);
        let mut y = vec![T::ZERO; x.len()];
        for b in 0..batch {
            for ch in 0..c {
                for yy in 0..h {
                    for xx in 0..w {
                        let oc = ch * s * s + (yy % s) * s + xx % s;
                        y[((b * c * s * s + oc) * oh + yy / s) * ow + xx / s] =
                            x[((b * c + ch) * h + yy) * w + xx];
                    }
                }
            }
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::*;

    #[test]
    fn both_kinds_are_permutations() {
        for kind in [ReorgKind::Darknet, ReorgKind::SpaceToDepth] {
            let mut src = source_indices(kind, 2, 8, 4, 6, 2);
            src.sort_unstable();
            assert_eq!(src, (0..2 * 8 * 4 * 6).collect::<Vec<_>>(), "{kind:?}");
        }
    }

    #[test]
    fn space_to_depth_matches_its_definition() {
        let (b, c, h, w, s) = (2, 3, 4, 6, 2);
        let x = random(b * c * h * w, 1);
        let mut y = vec![0.0; x.len()];
        forward(
            &source_indices(ReorgKind::SpaceToDepth, b, c, h, w, s),
            &x,
            &mut y,
        );
        assert_eq!(y, reference::space_to_depth(b, c, h, w, s, &x));
    }

    #[test]
    fn darknet_reorg_is_not_space_to_depth() {
        let x: Vec<f32> = (0..4 * 2 * 2).map(|i| i as f32).collect();
        let mut dark = vec![0.0; x.len()];
        forward(
            &source_indices(ReorgKind::Darknet, 1, 4, 2, 2, 2),
            &x,
            &mut dark,
        );
        assert_ne!(dark, reference::space_to_depth(1, 4, 2, 2, 2, &x));
        // Pinned by hand from Darknet's loop for c = 4, h = w = 2, s = 2: the input is read as
        // one 4x4 plane, and its 2x2 blocks become the output's four 2x2 planes.
        // x as [1][4][4]: row r = [4r, 4r+1, 4r+2, 4r+3].
        assert_eq!(
            dark,
            vec![
                0.0, 2.0, 8.0, 10.0, 1.0, 3.0, 9.0, 11.0, 4.0, 6.0, 12.0, 14.0, 5.0, 7.0, 13.0,
                15.0
            ]
        );
    }

    #[test]
    fn backward_is_the_adjoint_and_matches_finite_differences() {
        for kind in [ReorgKind::Darknet, ReorgKind::SpaceToDepth] {
            let (b, c, h, w) = (2, 4, 4, 2);
            let src = source_indices(kind, b, c, h, w, 2);
            let x = random(b * c * h * w, 1);
            let r = random(x.len(), 2);
            let mut dx = vec![0.0; x.len()];
            backward(&src, &r, &mut dx);
            let x64 = to_f64(&x);
            let r64 = to_f64(&r);
            let numeric = numeric_gradient(&x64, 1e-6, |x| {
                src.iter().zip(&r64).map(|(&i, rr)| x[i] * rr).sum()
            });
            assert_close_f64("dx", &to_f64(&dx), &numeric, 1e-6);
        }
    }
}
