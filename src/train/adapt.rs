//! Batch-norm statistics adapted to another domain without labels (AdaBN: Li et al., "Revisiting
//! batch normalization for practical domain adaptation", 2016). A detector trained on synthetic
//! frames normalises each layer with the statistics of synthetic activations; on real frames
//! those activations have other means and spreads, and every layer after the first sees
//! inputs off the distribution it learned. Replacing the running statistics with those of
//! unlabelled frames of the new domain, layer by layer (each layer normalised by its new
//! statistics before the next is measured), changes no learned weight.

use crate::layers::Mode;
use crate::network::{ForwardError, Layer, Network};
use crate::tensor::Tensor;
use crate::Threads;

/// What [`BatchNormAdapter::finish`] changed.
#[derive(Debug, Clone, PartialEq)]
pub struct Adaptation {
    /// Images measured.
    pub images: usize,
    /// Batch-norm layers whose statistics were replaced.
    pub layers: usize,
    /// Per layer, the mean over channels of |new mean - old mean| / old standard deviation:
    /// how far the new domain's activations sat from the old statistics.
    pub mean_shift: Vec<f64>,
}

/// Measures batch-norm statistics over images of the new domain, then replaces the running
/// mean and variance of every batch-norm layer of the network with them: the mean of the
/// batches' means, and the variance of all their values together (within-batch variance plus
/// the spread of the batch means). Images stream in one batch at a time.
#[derive(Debug, Default)]
pub struct BatchNormAdapter {
    /// Per batch-norm layer, per channel: Σ n mean and Σ n (var + mean²) over the batches,
    /// `n` the batch's images.
    sums: Vec<(Vec<f64>, Vec<f64>)>,
    images: usize,
}

impl BatchNormAdapter {
    /// An adapter that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Measures every batch-norm layer of `net` on `x` (`[n, channels, h, w]` at the
    /// network's input) in a training-mode forward.
    pub fn observe(
        &mut self,
        net: &mut Network,
        threads: &Threads,
        x: &Tensor,
    ) -> Result<(), ForwardError> {
        net.forward(threads, x, Mode::Train)?;
        let n = x.shape()[0];
        self.images += n;
        let blocks = net.layers().iter().filter_map(|l| match l {
            Layer::Conv(block) => block.batch_norm.as_ref(),
            _ => None,
        });
        for (i, bn) in blocks.enumerate() {
            let (mean, var) = bn
                .batch_statistics()
                .expect("a training forward just ran through every layer");
            if self.sums.len() <= i {
                self.sums
                    .push((vec![0.0; mean.len()], vec![0.0; mean.len()]));
            }
            let (m, sq) = &mut self.sums[i];
            for (c, (&mu, &v)) in mean.iter().zip(&var).enumerate() {
                m[c] += n as f64 * mu as f64;
                sq[c] += n as f64 * (v as f64 + (mu as f64).powi(2));
            }
        }
        Ok(())
    }

    /// Images observed so far.
    pub fn images(&self) -> usize {
        self.images
    }

    /// Writes the measured statistics into `net` (the network observed), which is left in
    /// inference state, its folded weights remade at the next forward. Without any image
    /// observed, nothing changes.
    pub fn finish(self, net: &mut Network) -> Adaptation {
        let mut mean_shift = Vec::new();
        let weight = self.images as f64;
        let with_bn = net.layers_mut().iter_mut().filter_map(|l| match l {
            Layer::Conv(block) if block.batch_norm.is_some() => Some(block),
            _ => None,
        });
        for (block, (m, sq)) in with_bn.zip(&self.sums) {
            let bn = block.batch_norm.as_mut().expect("filtered on batch norm");
            let mut shift = 0.0;
            for c in 0..m.len() {
                let mean = m[c] / weight;
                let var = (sq[c] / weight - mean * mean).max(0.0);
                let old_sd = (bn.running_var[c] as f64 + bn.eps as f64).sqrt();
                shift += (mean - bn.running_mean[c] as f64).abs() / old_sd;
                bn.running_mean[c] = mean as f32;
                bn.running_var[c] = var as f32;
            }
            mean_shift.push(shift / m.len().max(1) as f64);
            block.parameters_changed();
        }
        Adaptation {
            images: self.images,
            layers: self.sums.len(),
            mean_shift,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::{DetectorShape, NetworkSpec};

    fn adapt_batch_norm(net: &mut Network, threads: &Threads, images: &[Tensor]) -> Adaptation {
        let mut adapter = BatchNormAdapter::new();
        for x in images {
            adapter.observe(net, threads, x).unwrap();
        }
        adapter.finish(net)
    }

    fn tiny() -> Network {
        let shape = DetectorShape {
            width_multiplier: 0.125,
            predictors: 2,
            ..DetectorShape::published()
        };
        Network::new(NetworkSpec::detector(&shape), 1).unwrap()
    }

    fn image(seed: u64, offset: f32, scale: f32) -> Tensor {
        let mut rng = crate::rng::Rng::new(seed);
        let data = (0..3 * 64 * 64)
            .map(|_| offset + scale * rng.uniform() as f32)
            .collect();
        Tensor::from_vec([1, 3, 64, 64], data).unwrap()
    }

    #[test]
    fn first_layer_statistics_become_the_new_domains() {
        let mut net = tiny();
        let threads = Threads::single();
        let images: Vec<Tensor> = (0..4).map(|s| image(s, 0.3, 0.5)).collect();
        let report = adapt_batch_norm(&mut net, &threads, &images);
        assert_eq!(report.images, 4);
        assert!(report.layers > 5 && report.mean_shift.len() == report.layers);
        // The first layer's statistics are those of its convolution's output over all four
        // images together, which a forward of the four as one batch measures directly.
        let batch = Tensor::from_vec(
            [4, 3, 64, 64],
            images.iter().flat_map(|t| t.data().to_vec()).collect(),
        )
        .unwrap();
        let mut reference = tiny();
        reference.forward(&threads, &batch, Mode::Train).unwrap();
        let first = |n: &Network| match &n.layers()[0] {
            Layer::Conv(b) => b.batch_norm.clone().unwrap(),
            _ => unreachable!("darknet19 starts with a convolution"),
        };
        let (want_mean, want_var) = first(&reference).batch_statistics().unwrap();
        let got = first(&net);
        for c in 0..want_mean.len() {
            assert!((got.running_mean[c] - want_mean[c]).abs() < 1e-4 * (1.0 + want_mean[c].abs()));
            assert!((got.running_var[c] - want_var[c]).abs() < 1e-3 * (1.0 + want_var[c]));
        }
    }

    #[test]
    fn a_shifted_domain_moves_the_statistics_and_the_same_one_does_not() {
        let threads = Threads::single();
        let source: Vec<Tensor> = (0..3).map(|s| image(s, 0.2, 0.5)).collect();
        let mut net = tiny();
        adapt_batch_norm(&mut net, &threads, &source);
        let again = adapt_batch_norm(&mut net, &threads, &source);
        let shifted: Vec<Tensor> = (0..3).map(|s| image(s, 0.6, 0.2)).collect();
        let moved = adapt_batch_norm(&mut net, &threads, &shifted);
        assert!(again.mean_shift[0] < 1e-3, "{:?}", again.mean_shift);
        assert!(moved.mean_shift[0] > 0.1, "{:?}", moved.mean_shift);
        assert_eq!(adapt_batch_norm(&mut net, &threads, &[]).layers, 0);
    }
}
