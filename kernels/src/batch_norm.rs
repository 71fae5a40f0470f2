//! Batch normalisation over NCHW: per channel, statistics over batch and pixels.
//!
//! Training normalises with the batch's biased variance and moves the running statistics by
//! `momentum` (PyTorch's convention: `running = (1 - m) running + m batch`, the running
//! variance unbiased); inference uses the running statistics; [`fold_into_conv`] turns the
//! inference transform into a conv's weights and bias.

use crate::{parallel, Par};
use rayon::prelude::*;

/// The extent of a batch-norm input: `[batch][channels][plane]`, `plane = h * w`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BnShape {
    /// Images.
    pub batch: usize,
    /// Channels, each with its own statistics.
    pub channels: usize,
    /// Pixels per channel plane.
    pub plane: usize,
}

impl BnShape {
    /// Total values.
    pub fn len(&self) -> usize {
        self.batch * self.channels * self.plane
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Values per channel: `batch * plane`.
    pub fn per_channel(&self) -> usize {
        self.batch * self.plane
    }
}

/// Running statistics and learned affine parameters of one batch-norm layer.
pub struct BnParams<'a> {
    /// Scale, per channel.
    pub gamma: &'a [f32],
    /// Shift, per channel.
    pub beta: &'a [f32],
    /// Added to the variance before the square root.
    pub eps: f32,
}

/// Partial sums kept apart in f32 lanes and added in a fixed order: one running sum waits on
/// the adder's latency at every value; these run side by side as two 16-lane vectors.
const LANES: usize = 32;

/// Values whose f32 partial sums are added into the f64 totals at a time: short enough that
/// the f32 partials keep about 1e-6 of relative accuracy, long enough that the f64 adds cost
/// nothing. (f64 lanes throughout took twice the time: the passes over a large activation
/// were bound by the arithmetic, not by memory.)
const BLOCK: usize = 1024;

crate::simd_dispatch! {
/// `sums[0] += Σ (x - center)`, `sums[1] += Σ (x - center)²`.
fn add_moments(x: &[f32], center: f32, sums: &mut [f64; 2]) {
    for block in x.chunks(BLOCK) {
        let (mut first, mut second) = ([0.0f32; LANES], [0.0f32; LANES]);
        let chunks = block.chunks_exact(LANES);
        let rest = chunks.remainder();
        for chunk in chunks {
            for l in 0..LANES {
                let v = chunk[l] - center;
                first[l] += v;
                second[l] += v * v;
            }
        }
        for (l, &v) in rest.iter().enumerate() {
            let v = v - center;
            first[l] += v;
            second[l] += v * v;
        }
        sums[0] += first.iter().sum::<f32>() as f64;
        sums[1] += second.iter().sum::<f32>() as f64;
    }
}
}

crate::simd_dispatch! {
/// `sums[0] += Σ g`, `sums[1] += Σ g x_hat` over one plane of a channel `c`, with `x_hat =
/// x a + b`, and `g = dy` where the forward's output `x_hat gamma + beta` was positive, `slope
/// dy` elsewhere (a slope of 1: `g = dy` throughout). `c = [a, b, gamma, beta]`: the output's
/// sign is recomputed as the forward computed it rather than read.
fn add_gradient_sums(dy: &[f32], x: &[f32], c: [f32; 4], slope: f32, sums: &mut [f64; 2]) {
    let [a, b, gamma, beta] = c;
    for (dy, x) in dy.chunks(BLOCK).zip(x.chunks(BLOCK)) {
        let (mut first, mut second) = ([0.0f32; LANES], [0.0f32; LANES]);
        let chunks = dy.chunks_exact(LANES).zip(x.chunks_exact(LANES));
        let rest = dy.len() / LANES * LANES;
        for (d, x) in chunks {
            for l in 0..LANES {
                let x_hat = x[l] * a + b;
                let g = if x_hat * gamma + beta > 0.0 { d[l] } else { slope * d[l] };
                first[l] += g;
                second[l] += g * x_hat;
            }
        }
        for (l, (&d, &x)) in dy[rest..].iter().zip(&x[rest..]).enumerate() {
            let x_hat = x * a + b;
            let g = if x_hat * gamma + beta > 0.0 { d } else { slope * d };
            first[l] += g;
            second[l] += g * x_hat;
        }
        sums[0] += first.iter().sum::<f32>() as f64;
        sums[1] += second.iter().sum::<f32>() as f64;
    }
}
}

/// Mean and biased variance of channel `c`, in one pass: the moments about one of its values
/// (the first), which for an activation lies a few standard deviations from the mean at
/// most, so that `E[d²] - E[d]²` loses little to cancellation.
fn channel_stats(s: &BnShape, x: &[f32], c: usize) -> (f64, f64) {
    let count = s.per_channel() as f64;
    let center = x[c * s.plane];
    let mut sums = [0.0; 2];
    for b in 0..s.batch {
        add_moments(
            &x[(b * s.channels + c) * s.plane..][..s.plane],
            center,
            &mut sums,
        );
    }
    let shift = sums[0] / count;
    (
        center as f64 + shift,
        (sums[1] / count - shift * shift).max(0.0),
    )
}

crate::simd_dispatch! {
fn scale_shift(out: &mut [f32], x: &[f32], scale: f32, shift: f32) {
    for (o, &v) in out.iter_mut().zip(x) {
        *o = v * scale + shift;
    }
}
}

crate::simd_dispatch! {
/// `out = k (g - mean_g - x_hat mean_g_xhat)` over one plane (`out +=` when `accumulate`),
/// `c`, `slope`, `g` and `x_hat` as in [`add_gradient_sums`].
fn backward_run(out: &mut [f32], dy: &[f32], x: &[f32], c: [f32; 4], slope: f32, k: f32, means: (f32, f32), accumulate: bool) {
    let ([a, b, gamma, beta], (mean_g, mean_g_xhat)) = (c, means);
    let values = out.iter_mut().zip(dy).zip(x);
    if accumulate {
        for ((o, &d), &x) in values {
            let x_hat = x * a + b;
            let g = if x_hat * gamma + beta > 0.0 { d } else { slope * d };
            *o += k * (g - mean_g - x_hat * mean_g_xhat);
        }
    } else {
        for ((o, &d), &x) in values {
            let x_hat = x * a + b;
            let g = if x_hat * gamma + beta > 0.0 { d } else { slope * d };
            *o = k * (g - mean_g - x_hat * mean_g_xhat);
        }
    }
}
}

/// Applies `y = x * scale[c] + shift[c]` plane by plane.
fn affine(par: Par, s: &BnShape, x: &[f32], scale: &[f32], shift: &[f32], y: &mut [f32]) {
    let apply = |(i, out): (usize, &mut [f32])| {
        let c = i % s.channels;
        scale_shift(out, &x[i * s.plane..(i + 1) * s.plane], scale[c], shift[c]);
    };
    crate::for_each_chunk_mut(parallel(par, s.len()), y, s.plane, apply);
}

/// Training forward. Writes `y`, and per channel the normalisation `x_hat = x inv_std + shift`
/// (`inv_std = 1 / sqrt(var + eps)`, `shift = -mean inv_std`) from which backward recomputes
/// the normalised input rather than reading a copy of it, and updates the running
/// statistics. With a
/// `leaky_slope`, `y` is the leaky ReLU of the normalised output, in the same pass (the
/// activation that follows a convolution's batch norm, without a pass of its own over `y`).
#[allow(clippy::too_many_arguments)]
pub fn train_forward(
    par: Par,
    s: &BnShape,
    x: &[f32],
    p: &BnParams,
    momentum: f32,
    running_mean: &mut [f32],
    running_var: &mut [f32],
    inv_std: &mut [f32],
    shift: &mut [f32],
    leaky_slope: Option<f32>,
    y: &mut [f32],
) {
    debug_assert!(x.len() == s.len() && y.len() == s.len());
    debug_assert!(p.gamma.len() == s.channels && inv_std.len() == s.channels);
    debug_assert_eq!(shift.len(), s.channels);
    let stats: Vec<(f64, f64)> = if parallel(par, s.len()) {
        (0..s.channels)
            .into_par_iter()
            .map(|c| channel_stats(s, x, c))
            .collect()
    } else {
        (0..s.channels).map(|c| channel_stats(s, x, c)).collect()
    };
    let count = s.per_channel() as f64;
    let unbias = if count > 1.0 {
        count / (count - 1.0)
    } else {
        1.0
    };
    for (c, &(mean, var)) in stats.iter().enumerate() {
        let is = 1.0 / (var + p.eps as f64).sqrt();
        inv_std[c] = is as f32;
        shift[c] = (-mean * is) as f32;
        let m = momentum as f64;
        running_mean[c] = ((1.0 - m) * running_mean[c] as f64 + m * mean) as f32;
        running_var[c] = ((1.0 - m) * running_var[c] as f64 + m * var * unbias) as f32;
    }
    let (inv_std, shift) = (&*inv_std, &*shift);
    let apply = |(i, y): (usize, &mut [f32])| {
        let c = i % s.channels;
        let x = &x[i * s.plane..(i + 1) * s.plane];
        let (normalise, scale) = ((inv_std[c], shift[c]), (p.gamma[c], p.beta[c]));
        // A slope of 1 leaves every value as it is.
        normalise_run(x, y, normalise, scale, leaky_slope.unwrap_or(1.0));
    };
    let plane = s.plane.max(1);
    crate::for_each_chunk_mut(parallel(par, s.len()), y, plane, apply);
}

crate::simd_dispatch! {
/// `y = leaky(x_hat g + h)` over one plane, with `x_hat = x a + b`, `(a, b) = normalise`,
/// `(g, h) = scale` and the leaky ReLU's `slope`.
fn normalise_run(x: &[f32], y: &mut [f32], normalise: (f32, f32), scale: (f32, f32), slope: f32) {
    let ((a, b), (g, h)) = (normalise, scale);
    for (&v, y) in x.iter().zip(y.iter_mut()) {
        let out = (v * a + b) * g + h;
        *y = if out > 0.0 { out } else { out * slope };
    }
}
}

/// Backward of [`train_forward`] of `x`, given the `inv_std` and `shift` it wrote: adds into
/// `dgamma`, `dbeta`, and into `dx` when `accumulate` (else overwrites `dx`, so that a
/// gradient with no other contribution needs no clearing first).
/// `dx = gamma inv_std / M (M dy - sum dy - x_hat sum(dy x_hat))`, `M = batch * plane`.
/// With a `leaky_slope`, `dy` is the gradient of the leaky ReLU's output that
/// [`train_forward`] fused in, taken back through it as it is read (no pass of its own; the
/// output's sign recomputed from `x`, not read).
#[allow(clippy::too_many_arguments)]
pub fn backward(
    par: Par,
    s: &BnShape,
    dy: &[f32],
    leaky_slope: Option<f32>,
    x: &[f32],
    (inv_std, shift): (&[f32], &[f32]),
    p: &BnParams,
    (dx, accumulate): (&mut [f32], bool),
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    debug_assert!(dy.len() == s.len() && x.len() == s.len() && dx.len() == s.len());
    // Without an activation, a slope of 1 takes `dy` as it is, whatever the output's sign.
    let slope = leaky_slope.unwrap_or(1.0);
    let channel = |c: usize| [inv_std[c], shift[c], p.gamma[c], p.beta[c]];
    let sums = |c: usize| {
        let mut sums = [0.0f64; 2];
        for b in 0..s.batch {
            let plane = (b * s.channels + c) * s.plane..(b * s.channels + c + 1) * s.plane;
            let (dy, x) = (&dy[plane.clone()], &x[plane]);
            add_gradient_sums(dy, x, channel(c), slope, &mut sums);
        }
        (sums[0], sums[1])
    };
    let sums: Vec<(f64, f64)> = if parallel(par, s.len()) {
        (0..s.channels).into_par_iter().map(sums).collect()
    } else {
        (0..s.channels).map(sums).collect()
    };
    let m = s.per_channel() as f32;
    for (c, &(sd, sdx)) in sums.iter().enumerate() {
        dbeta[c] += sd as f32;
        dgamma[c] += sdx as f32;
    }
    let apply = |(i, out): (usize, &mut [f32])| {
        let c = i % s.channels;
        let means = (sums[c].0 as f32 / m, sums[c].1 as f32 / m);
        let k = p.gamma[c] * inv_std[c];
        let plane = i * s.plane..(i + 1) * s.plane;
        let (dy, x) = (&dy[plane.clone()], &x[plane]);
        backward_run(out, dy, x, channel(c), slope, k, means, accumulate);
    };
    crate::for_each_chunk_mut(parallel(par, s.len()), dx, s.plane, apply);
}

/// The per-channel `(scale, shift)` of inference: `scale = gamma / sqrt(var + eps)`,
/// `shift = beta - mean * scale`.
pub fn inference_affine(p: &BnParams, mean: &[f32], var: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let scale: Vec<f32> = p
        .gamma
        .iter()
        .zip(var)
        .map(|(&g, &v)| g / (v + p.eps).sqrt())
        .collect();
    let shift = p
        .beta
        .iter()
        .zip(mean)
        .zip(&scale)
        .map(|((&b, &m), &s)| b - m * s)
        .collect();
    (scale, shift)
}

/// Inference forward with the running statistics.
pub fn inference_forward(
    par: Par,
    s: &BnShape,
    x: &[f32],
    p: &BnParams,
    mean: &[f32],
    var: &[f32],
    y: &mut [f32],
) {
    let (scale, shift) = inference_affine(p, mean, var);
    affine(par, s, x, &scale, &shift, y);
}

/// Folds inference batch norm into the conv before it: `weights` (`[filters][k]`) scaled by
/// `scale[f]`, and `bias[f] = (bias[f] - mean[f]) scale[f] + beta[f]` (pass zeros for a conv
/// without bias).
pub fn fold_into_conv(
    weights: &mut [f32],
    bias: &mut [f32],
    p: &BnParams,
    mean: &[f32],
    var: &[f32],
) {
    let filters = bias.len();
    let (scale, shift) = inference_affine(p, mean, var);
    for (f, row) in weights
        .chunks_mut(weights.len() / filters.max(1))
        .enumerate()
    {
        row.iter_mut().for_each(|w| *w *= scale[f]);
        bias[f] = bias[f] * scale[f] + shift[f];
    }
}

/// Batch norm by its definition, in any precision.
pub mod reference {
    use super::BnShape;
    use crate::Float;

    fn index(s: &BnShape, b: usize, c: usize, i: usize) -> usize {
        (b * s.channels + c) * s.plane + i
    }

    /// Per-channel batch mean and biased variance.
    pub fn stats<T: Float>(s: &BnShape, x: &[T]) -> (Vec<T>, Vec<T>) {
        let m = T::from_f64(s.per_channel() as f64);
        let mut mean = vec![T::ZERO; s.channels];
        let mut var = vec![T::ZERO; s.channels];
        for c in 0..s.channels {
            for b in 0..s.batch {
                for i in 0..s.plane {
                    mean[c] += x[index(s, b, c, i)];
                }
            }
            mean[c] = mean[c] / m;
            for b in 0..s.batch {
                for i in 0..s.plane {
                    let d = x[index(s, b, c, i)] - mean[c];
                    var[c] += d * d;
                }
            }
            var[c] = var[c] / m;
        }
        (mean, var)
    }

    /// `y = gamma (x - mean) / sqrt(var + eps) + beta` with the given statistics.
    pub fn normalize<T: Float>(
        s: &BnShape,
        x: &[T],
        gamma: &[T],
        beta: &[T],
        mean: &[T],
        var: &[T],
        eps: T,
        y: &mut [T],
    ) {
        for b in 0..s.batch {
            for c in 0..s.channels {
                for i in 0..s.plane {
                    let j = index(s, b, c, i);
                    y[j] = gamma[c] * (x[j] - mean[c]) / (var[c] + eps).sqrt() + beta[c];
                }
            }
        }
    }

    /// Training forward: normalise with the batch's own statistics.
    pub fn train_forward<T: Float>(
        s: &BnShape,
        x: &[T],
        gamma: &[T],
        beta: &[T],
        eps: T,
        y: &mut [T],
    ) {
        let (mean, var) = stats(s, x);
        normalize(s, x, gamma, beta, &mean, &var, eps, y);
    }

    /// Adds the gradients of [`train_forward`] (the statistics depend on x) into `dx`,
    /// `dgamma`, `dbeta`, by the chain rule written out term by term.
    #[allow(clippy::too_many_arguments)]
    pub fn backward<T: Float>(
        s: &BnShape,
        x: &[T],
        gamma: &[T],
        eps: T,
        dy: &[T],
        dx: &mut [T],
        dgamma: &mut [T],
        dbeta: &mut [T],
    ) {
        let (mean, var) = stats(s, x);
        let m = T::from_f64(s.per_channel() as f64);
        for c in 0..s.channels {
            let is = T::ONE / (var[c] + eps).sqrt();
            let (mut dvar, mut dmean) = (T::ZERO, T::ZERO);
            for b in 0..s.batch {
                for i in 0..s.plane {
                    let j = index(s, b, c, i);
                    let xh = (x[j] - mean[c]) * is;
                    dgamma[c] += dy[j] * xh;
                    dbeta[c] += dy[j];
                    let dxh = dy[j] * gamma[c];
                    dvar += dxh * (x[j] - mean[c]) * T::from_f64(-0.5) * is * is * is;
                    dmean += -dxh * is;
                }
            }
            for b in 0..s.batch {
                for i in 0..s.plane {
                    let j = index(s, b, c, i);
                    let dxh = dy[j] * gamma[c];
                    dx[j] += dxh * is + dvar * T::from_f64(2.0) * (x[j] - mean[c]) / m + dmean / m;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv;
    use crate::testing::*;
    use proptest::prelude::*;

    fn setup(s: &BnShape, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let x: Vec<f32> = random(s.len(), seed)
            .iter()
            .map(|v| 3.0 * v + 0.5)
            .collect();
        let gamma: Vec<f32> = random(s.channels, seed + 1)
            .iter()
            .map(|v| 1.0 + 0.5 * v)
            .collect();
        (x, gamma, random(s.channels, seed + 2))
    }

    fn check(s: BnShape, seed: u64) {
        let (x, gamma, beta) = setup(&s, seed);
        let p = BnParams {
            gamma: &gamma,
            beta: &beta,
            eps: 1e-5,
        };
        let dy = random(s.len(), seed + 3);
        let mut y_ref = vec![0.0; s.len()];
        reference::train_forward(&s, &x, &gamma, &beta, 1e-5, &mut y_ref);
        let (mut dx_ref, mut dg_ref, mut db_ref) = (
            vec![0.1; s.len()],
            vec![0.2; s.channels],
            vec![0.3; s.channels],
        );
        reference::backward(
            &s,
            &x,
            &gamma,
            1e-5,
            &dy,
            &mut dx_ref,
            &mut dg_ref,
            &mut db_ref,
        );
        // f32 rounds x - mean to about |x| 2^-24, which normalising divides by the channel's
        // deviation: a channel of few, close values (two values 1e-3 apart) amplifies it by
        // thousands, so the tolerances against the f64 reference grow with that ratio.
        let conditioning = {
            let (_, var) = reference::stats(&s, &to_f64(&x));
            let largest = x.iter().fold(0.0f64, |m, &v| m.max(v.abs() as f64));
            let ratio = var
                .iter()
                .map(|v| largest / (v + 1e-5).sqrt())
                .fold(0.0, f64::max);
            (ratio / 100.0).max(1.0) as f32
        };
        for par in pars() {
            // The forward without and with the fused leaky ReLU, from fresh running statistics.
            let forward = |leaky_slope: Option<f32>| {
                let (mut rm, mut rv) = (vec![0.0; s.channels], vec![1.0; s.channels]);
                let (mut inv_std, mut shift) = (vec![0.0; s.channels], vec![0.0; s.channels]);
                let mut y = vec![0.0; s.len()];
                let (rm_, rv_, inv_std_, shift_) = (&mut rm, &mut rv, &mut inv_std, &mut shift);
                train_forward(
                    par,
                    &s,
                    &x,
                    &p,
                    0.1,
                    rm_,
                    rv_,
                    inv_std_,
                    shift_,
                    leaky_slope,
                    &mut y,
                );
                (rm, rv, inv_std, shift, y)
            };
            let (rm, rv, inv_std, shift, y) = forward(None);
            let norm = (inv_std.as_slice(), shift.as_slice());
            assert!(
                max_rel_err(&y, &y_ref) < 1e-4 * conditioning,
                "forward {s:?} {par:?}"
            );
            let y_leaky = forward(Some(0.1)).4;
            let want: Vec<f32> = y_ref
                .iter()
                .map(|&v| if v > 0.0 { v } else { 0.1 * v })
                .collect();
            assert!(
                max_rel_err(&y_leaky, &want) < 1e-4 * conditioning,
                "forward with leaky {s:?} {par:?}"
            );
            let (mean, var) = reference::stats(&s, &to_f64(&x));
            let count = s.per_channel() as f64;
            for c in 0..s.channels {
                assert!((rm[c] as f64 - 0.1 * mean[c]).abs() < 1e-5);
                let unbiased = if count > 1.0 {
                    var[c] * count / (count - 1.0)
                } else {
                    var[c]
                };
                assert!((rv[c] as f64 - (0.9 + 0.1 * unbiased)).abs() < 1e-4 * (1.0 + unbiased));
            }
            let (mut dx, mut dg, mut db) = (
                vec![0.1; s.len()],
                vec![0.2; s.channels],
                vec![0.3; s.channels],
            );
            backward(
                par,
                &s,
                &dy,
                None,
                &x,
                norm,
                &p,
                (&mut dx, true),
                &mut dg,
                &mut db,
            );
            // A channel of one value has zero variance: dx is then dominated by rounding.
            let tol = conditioning * if s.per_channel() > 1 { 2e-3 } else { 1e-1 };
            assert!(
                max_rel_err(&dx, &dx_ref) < tol,
                "dx {s:?} {par:?} {}",
                max_rel_err(&dx, &dx_ref)
            );
            assert!(
                max_rel_err(&dg, &dg_ref) < 1e-4 * conditioning,
                "dgamma {s:?}"
            );
            assert!(max_rel_err(&db, &db_ref) < 1e-5, "dbeta {s:?}");
            // Overwriting: what accumulating added to dx's 0.1.
            let mut fresh = vec![f32::NAN; s.len()];
            let (mut dg2, mut db2) = (vec![0.0; s.channels], vec![0.0; s.channels]);
            let out = (fresh.as_mut_slice(), false);
            backward(par, &s, &dy, None, &x, norm, &p, out, &mut dg2, &mut db2);
            let added: Vec<f32> = dx.iter().map(|d| d - 0.1).collect();
            assert!(max_rel_err(&fresh, &added) < 1e-5, "overwritten dx {s:?}");
            // Through a fused leaky ReLU: the same as batch norm's backward of the gradient
            // taken back through the activation first (whose output has the input's sign).
            let leaky_dy: Vec<f32> = dy
                .iter()
                .zip(&y)
                .map(|(&d, &v)| if v > 0.0 { d } else { 0.1 * d })
                .collect();
            let (mut want_dx, mut want_dg, mut want_db) = (dx.clone(), dg.clone(), db.clone());
            let (wdx, wdg, wdb) = (&mut want_dx, &mut want_dg, &mut want_db);
            backward(
                par,
                &s,
                &leaky_dy,
                None,
                &x,
                norm,
                &p,
                (wdx, true),
                wdg,
                wdb,
            );
            let out = (dx.as_mut_slice(), true);
            backward(par, &s, &dy, Some(0.1), &x, norm, &p, out, &mut dg, &mut db);
            assert!(max_rel_err(&dx, &want_dx) < 1e-5, "leaky dx {s:?} {par:?}");
            assert!(max_rel_err(&dg, &want_dg) < 1e-5, "leaky dgamma {s:?}");
            assert!(max_rel_err(&db, &want_db) < 1e-5, "leaky dbeta {s:?}");
        }
    }

    proptest! {
        #[test]
        fn batch_norm_matches_reference(
            batch in 1usize..4, channels in prop::sample::select(vec![1usize, 3, 17, 64]),
            plane in 1usize..40, seed in any::<u64>(),
        ) {
            prop_assume!(batch * plane > 1);
            check(BnShape { batch, channels, plane }, seed);
        }
    }

    #[test]
    fn large_batch_norm_takes_the_parallel_path() {
        let s = BnShape {
            batch: 3,
            channels: 17,
            plane: 33 * 21,
        };
        assert!(parallel(Par::rayon(2), s.len()));
        check(s, 5);
    }

    #[test]
    fn statistics_hold_over_several_blocks_and_a_distant_mean() {
        // Planes of several summing blocks, and a mean 400 standard deviations from zero,
        // where sums about zero would cancel away the variance in f32.
        let s = BnShape {
            batch: 2,
            channels: 3,
            plane: 2 * BLOCK + LANES + 5,
        };
        let x: Vec<f32> = random(s.len(), 4).iter().map(|v| 200.0 + 0.5 * v).collect();
        let (mean, var) = reference::stats(&s, &to_f64(&x));
        let count = s.per_channel() as f64;
        let (gamma, beta) = (vec![1.0; 3], vec![0.0; 3]);
        let p = BnParams {
            gamma: &gamma,
            beta: &beta,
            eps: 0.0,
        };
        for par in pars() {
            let (mut rm, mut rv, mut inv_std) = (vec![0.0; 3], vec![0.0; 3], vec![0.0; 3]);
            let (mut shift, mut y) = (vec![0.0; 3], vec![0.0; s.len()]);
            // Momentum 1: the running statistics are the batch's.
            let (running_mean, running_var) = (&mut rm, &mut rv);
            train_forward(
                par,
                &s,
                &x,
                &p,
                1.0,
                running_mean,
                running_var,
                &mut inv_std,
                &mut shift,
                None,
                &mut y,
            );
            for c in 0..3 {
                let unbiased = var[c] * count / (count - 1.0);
                assert!(
                    (rm[c] as f64 - mean[c]).abs() < 1e-6 * mean[c],
                    "mean {c} {par:?}"
                );
                let err = (rv[c] as f64 - unbiased).abs() / unbiased;
                assert!(err < 1e-4, "variance {c} {par:?}: relative error {err}");
            }
        }
    }

    #[test]
    fn reference_backward_matches_finite_differences() {
        let s = BnShape {
            batch: 2,
            channels: 3,
            plane: 5,
        };
        let x: Vec<f64> = to_f64(&random(s.len(), 1))
            .iter()
            .map(|v| 2.0 * v)
            .collect();
        let gamma = to_f64(&random(3, 2));
        let beta = to_f64(&random(3, 3));
        let r = to_f64(&random(s.len(), 4));
        let loss = |x: &[f64], g: &[f64], b: &[f64]| {
            let mut y = vec![0.0; s.len()];
            reference::train_forward(&s, x, g, b, 1e-5, &mut y);
            y.iter().zip(&r).map(|(a, b)| a * b).sum::<f64>()
        };
        let (mut dx, mut dg, mut db) = (vec![0.0; s.len()], vec![0.0; 3], vec![0.0; 3]);
        reference::backward(&s, &x, &gamma, 1e-5, &r, &mut dx, &mut dg, &mut db);
        assert_gradient("dx", &dx, &x, 1e-5, |x| loss(x, &gamma, &beta));
        assert_gradient("dgamma", &dg, &gamma, 1e-6, |g| loss(&x, g, &beta));
        assert_gradient("dbeta", &db, &beta, 1e-6, |b| loss(&x, &gamma, b));
    }

    #[test]
    fn inference_matches_reference_and_folding_equals_conv_then_bn() {
        let g = same_3x3(3, 6, 7);
        let (batch, filters) = (2, 5);
        let s = BnShape {
            batch,
            channels: filters,
            plane: g.col_cols(),
        };
        let x = random(batch * g.input_len(), 1);
        let mut w = random(filters * g.col_rows(), 2);
        let conv_bias = random(filters, 3);
        let (_, gamma, beta) = setup(&s, 4);
        let mean = random(filters, 5);
        let var: Vec<f32> = random(filters, 6).iter().map(|v| 1.0 + v.abs()).collect();
        let p = BnParams {
            gamma: &gamma,
            beta: &beta,
            eps: 1e-5,
        };
        let mut col = vec![0.0; conv::workspace_len(&g, batch, filters)];
        let mut conv_forward = |w: &[f32], bias: &[f32], z: &mut [f32]| {
            conv::forward(Par::Seq, &g, batch, filters, &x, w, Some(bias), z, &mut col)
        };
        let mut z = vec![0.0; s.len()];
        conv_forward(&w, &conv_bias, &mut z);
        let mut y_ref = vec![0.0; s.len()];
        reference::normalize(&s, &z, &gamma, &beta, &mean, &var, 1e-5, &mut y_ref);
        let mut y = vec![0.0; s.len()];
        inference_forward(Par::Seq, &s, &z, &p, &mean, &var, &mut y);
        assert!(max_rel_err(&y, &y_ref) < 1e-5);
        let mut bias = conv_bias.clone();
        fold_into_conv(&mut w, &mut bias, &p, &mean, &var);
        let mut folded = vec![0.0; s.len()];
        conv_forward(&w, &bias, &mut folded);
        assert!(max_rel_err(&folded, &y_ref) < 1e-5);
    }
}
