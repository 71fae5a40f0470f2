//! Leaky ReLU, `y = x` for `x > 0`, `slope * x` elsewhere (Darknet's `leaky`: slope 0.1).

use crate::{parallel, Par};
use rayon::prelude::*;

/// Darknet's leaky slope.
pub const LEAKY_SLOPE: f32 = 0.1;

const CHUNK: usize = 1 << 14;

crate::simd_dispatch! {
fn forward_run(o: &mut [f32], i: &[f32], slope: f32) {
    for (o, &v) in o.iter_mut().zip(i) {
        *o = if v > 0.0 { v } else { v * slope };
    }
}
}

crate::simd_dispatch! {
fn in_place_run(o: &mut [f32], slope: f32) {
    for v in o {
        *v = if *v > 0.0 { *v } else { *v * slope };
    }
}
}

crate::simd_dispatch! {
fn backward_run(d: &mut [f32], g: &[f32], i: &[f32], slope: f32) {
    for ((d, &g), &v) in d.iter_mut().zip(g).zip(i) {
        *d += if v > 0.0 { g } else { g * slope };
    }
}
}

/// `y = leaky(x)`; `x` and `y` may be the same length only.
pub fn leaky_forward(par: Par, x: &[f32], y: &mut [f32], slope: f32) {
    debug_assert_eq!(x.len(), y.len());
    let apply = |(o, i): (&mut [f32], &[f32])| forward_run(o, i, slope);
    if parallel(par, x.len()) {
        y.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK))
            .for_each(apply);
    } else {
        apply((y, x));
    }
}

/// In place: `x = leaky(x)`, for the fused inference path.
pub fn leaky_in_place(par: Par, x: &mut [f32], slope: f32) {
    let apply = |o: &mut [f32]| in_place_run(o, slope);
    if parallel(par, x.len()) {
        x.par_chunks_mut(CHUNK).for_each(apply);
    } else {
        apply(x);
    }
}

/// Adds `dy` where `x > 0` and `slope * dy` elsewhere into `dx`; `x` is the forward's input.
pub fn leaky_backward(par: Par, x: &[f32], dy: &[f32], dx: &mut [f32], slope: f32) {
    debug_assert!(x.len() == dy.len() && dy.len() == dx.len());
    let apply = |((d, g), i): ((&mut [f32], &[f32]), &[f32])| backward_run(d, g, i, slope);
    if parallel(par, x.len()) {
        dx.par_chunks_mut(CHUNK)
            .zip(dy.par_chunks(CHUNK))
            .zip(x.par_chunks(CHUNK))
            .for_each(apply);
    } else {
        apply(((dx, dy), x));
    }
}

/// Definitions.
pub mod reference {
    use crate::Float;

    /// `y = leaky(x)`.
    pub fn leaky_forward<T: Float>(x: &[T], y: &mut [T], slope: T) {
        for (o, &v) in y.iter_mut().zip(x) {
            *o = if v > T::ZERO { v } else { slope * v };
        }
    }

    /// Adds the gradient of [`leaky_forward`] into `dx`.
    pub fn leaky_backward<T: Float>(x: &[T], dy: &[T], dx: &mut [T], slope: T) {
        for ((d, &g), &v) in dx.iter_mut().zip(dy).zip(x) {
            *d += if v > T::ZERO { g } else { slope * g };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn leaky_matches_reference(len in 0usize..100_000, seed in any::<u64>()) {
            let x = random(len, seed);
            let dy = random(len, seed + 1);
            let mut y_ref = vec![0.0; len];
            reference::leaky_forward(&x, &mut y_ref, LEAKY_SLOPE);
            let mut dx_ref = vec![1.0; len];
            reference::leaky_backward(&x, &dy, &mut dx_ref, LEAKY_SLOPE);
            for par in pars() {
                let mut y = vec![0.0; len];
                leaky_forward(par, &x, &mut y, LEAKY_SLOPE);
                prop_assert_eq!(&y, &y_ref);
                let mut z = x.clone();
                leaky_in_place(par, &mut z, LEAKY_SLOPE);
                prop_assert_eq!(&z, &y_ref);
                let mut dx = vec![1.0; len];
                leaky_backward(par, &x, &dy, &mut dx, LEAKY_SLOPE);
                prop_assert_eq!(&dx, &dx_ref);
            }
        }
    }

    #[test]
    fn reference_backward_matches_finite_differences() {
        // Keep values away from the kink at 0, where the derivative is undefined.
        let x: Vec<f64> = to_f64(&random(50, 1))
            .iter()
            .map(|v| if v.abs() < 0.05 { v + 0.2 } else { *v })
            .collect();
        let r = to_f64(&random(50, 2));
        let mut dx = vec![0.0; 50];
        reference::leaky_backward(&x, &r, &mut dx, 0.1);
        let numeric = numeric_gradient(&x, 1e-6, |x| {
            let mut y = vec![0.0; 50];
            reference::leaky_forward(x, &mut y, 0.1);
            y.iter().zip(&r).map(|(a, b)| a * b).sum()
        });
        assert_close_f64("dx", &dx, &numeric, 1e-6);
    }
}
