//! What the finite-difference gradient checks of the layers (the library's unit tests) and of
//! whole networks (`tests/network.rs`) share; included by path in both, so it needs only std.

#![allow(dead_code)] // each includer uses the part it needs

/// `sum(y * r)` in f64: the scalar whose gradient the checks compare, summed in f64 so that
/// its finite differences see the f32 computation's rounding only.
pub fn weighted_sum(y: &[f32], r: &[f32]) -> f64 {
    y.iter().zip(r).map(|(&a, &b)| a as f64 * b as f64).sum()
}

#[test]
fn weighted_sum_is_the_f64_dot_product() {
    assert_eq!(weighted_sum(&[1.0, -2.0, 0.5], &[3.0, 0.25, 4.0]), 4.5);
    // f32 would round 1 + 1e-8 to 1.
    assert_eq!(
        weighted_sum(&[1.0, 1e-8], &[1.0, 1.0]),
        1.0 + 1e-8f32 as f64
    );
}
