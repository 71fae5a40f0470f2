//! Softmax over each row of `[rows][n]` (the darknet19 classifier's output).

/// `y = exp(x - max) / sum exp(x - max)` per row of `n` values.
pub fn forward(x: &[f32], n: usize, y: &mut [f32]) {
    for (xr, yr) in x.chunks(n).zip(y.chunks_mut(n)) {
        let max = xr.iter().copied().fold(f32::MIN, f32::max);
        let mut sum = 0.0f64;
        for (o, &v) in yr.iter_mut().zip(xr) {
            *o = (v - max).exp();
            sum += *o as f64;
        }
        let inv = (1.0 / sum) as f32;
        yr.iter_mut().for_each(|v| *v *= inv);
    }
}

/// Adds `y (dy - sum(dy y))` per row into `dx`; `y` is the forward's output.
pub fn backward(y: &[f32], dy: &[f32], n: usize, dx: &mut [f32]) {
    for ((yr, dyr), dxr) in y.chunks(n).zip(dy.chunks(n)).zip(dx.chunks_mut(n)) {
        let dot: f32 = yr.iter().zip(dyr).map(|(a, b)| a * b).sum();
        for ((d, &yv), &g) in dxr.iter_mut().zip(yr).zip(dyr) {
            *d += yv * (g - dot);
        }
    }
}

/// Definitions.
pub mod reference {
    use crate::Float;

    /// Softmax per row, directly.
    pub fn forward<T: Float>(x: &[T], n: usize, y: &mut [T]) {
        for (xr, yr) in x.chunks(n).zip(y.chunks_mut(n)) {
            let mut sum = T::ZERO;
            for &v in xr {
                sum += v.exp();
            }
            for (o, &v) in yr.iter_mut().zip(xr) {
                *o = v.exp() / sum;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::*;

    #[test]
    fn softmax_matches_reference_and_finite_differences() {
        let (rows, n) = (3, 7);
        let x = random(rows * n, 1);
        let mut y = vec![0.0; x.len()];
        forward(&x, n, &mut y);
        let mut y_ref = vec![0.0; x.len()];
        reference::forward(&to_f64(&x), n, &mut y_ref);
        let y_ref32: Vec<f32> = y_ref.iter().map(|&v| v as f32).collect();
        assert!(max_rel_err(&y, &y_ref32) < 1e-6);
        let r = random(x.len(), 2);
        let mut dx = vec![0.0; x.len()];
        backward(&y, &r, n, &mut dx);
        let r64 = to_f64(&r);
        let numeric = numeric_gradient(&to_f64(&x), 1e-6, |x| {
            let mut y = vec![0.0; x.len()];
            reference::forward(x, n, &mut y);
            y.iter().zip(&r64).map(|(a, b)| a * b).sum()
        });
        assert_close_f64("dx", &to_f64(&dx), &numeric, 1e-4);
    }

    #[test]
    fn large_logits_do_not_overflow() {
        let mut y = vec![0.0; 3];
        forward(&[1000.0, 1000.0, -1000.0], 3, &mut y);
        assert_eq!(y, vec![0.5, 0.5, 0.0]);
    }
}
