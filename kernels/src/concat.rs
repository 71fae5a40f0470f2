//! Concatenation along channels (Darknet's route layer): `[n, c_i, h, w]` inputs to
//! `[n, sum c_i, h, w]`.

/// Copies each input's image b after the previous inputs' image b. `inputs[i]` holds
/// `batch * channels[i] * height * width` values.
pub fn forward(inputs: &[&[f32]], batch: usize, y: &mut [f32]) {
    let total: usize = inputs.iter().map(|x| x.len() / batch.max(1)).sum();
    debug_assert_eq!(y.len(), batch * total);
    for b in 0..batch {
        let mut off = b * total;
        for x in inputs {
            let per = x.len() / batch;
            y[off..off + per].copy_from_slice(&x[b * per..(b + 1) * per]);
            off += per;
        }
    }
}

/// Adds each input's share of `dy` into its gradient.
pub fn backward(dy: &[f32], batch: usize, dxs: &mut [&mut [f32]]) {
    let total: usize = dxs.iter().map(|x| x.len() / batch.max(1)).sum();
    debug_assert_eq!(dy.len(), batch * total);
    for b in 0..batch {
        let mut off = b * total;
        for dx in dxs.iter_mut() {
            let per = dx.len() / batch;
            for (d, &g) in dx[b * per..(b + 1) * per]
                .iter_mut()
                .zip(&dy[off..off + per])
            {
                *d += g;
            }
            off += per;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::*;

    #[test]
    fn concat_interleaves_images_and_backward_splits() {
        let (batch, plane) = (2, 3);
        let a = random(batch * 2 * plane, 1);
        let b = random(batch * 5 * plane, 2);
        let mut y = vec![0.0; batch * 7 * plane];
        forward(&[&a, &b], batch, &mut y);
        // image 1, channel 2 (the first of b) is b's image 1, channel 0
        assert_eq!(y[(7 + 2) * plane], b[5 * plane]);
        assert_eq!(&y[..2 * plane], &a[..2 * plane]);
        let dy = random(y.len(), 3);
        let (mut da, mut db) = (vec![1.0; a.len()], vec![1.0; b.len()]);
        backward(&dy, batch, &mut [&mut da, &mut db]);
        // Concatenation is a permutation into y: its adjoint puts each gradient back.
        let mut back = vec![0.0; y.len()];
        let da0: Vec<f32> = da.iter().map(|v| v - 1.0).collect();
        let db0: Vec<f32> = db.iter().map(|v| v - 1.0).collect();
        forward(&[&da0, &db0], batch, &mut back);
        assert!(max_rel_err(&back, &dy) < 1e-6);
    }
}
