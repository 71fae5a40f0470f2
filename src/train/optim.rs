//! Adam with decoupled weight decay (AdamW), linear warm-up and an optional cosine decay: the
//! published optimiser (Adam, learning rate 1e-4) plus the decay and warm-up of docs/method.md §5.

use crate::layers::Parameter;
use crate::Threads;
use rayon::prelude::*;

/// Adam's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Learning rate after warm-up.
    pub learning_rate: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Added to the root of the second moment.
    pub eps: f32,
    /// Decoupled weight decay per step, times the learning rate; applied to convolution
    /// weights only (not to biases or batch norm), as is usual.
    pub weight_decay: f32,
    /// Steps over which the learning rate rises linearly from 0.
    pub warmup_steps: u64,
    /// When positive, the learning rate follows a half cosine from its full value at the end
    /// of warm-up down to [`COSINE_FLOOR`] of it at this step, and stays there; a short run
    /// then ends on small steps instead of wherever the noise of a large one left it.
    pub cosine_steps: u64,
}

/// The share of the learning rate a cosine decay ends at.
pub const COSINE_FLOOR: f32 = 0.01;

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 5e-4,
            warmup_steps: 100,
            cosine_steps: 0,
        }
    }
}

/// Adam's moments for every parameter, in the order the network lists them.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// Settings.
    pub config: AdamConfig,
    /// Steps taken.
    pub step: u64,
    /// First moments, one per parameter tensor.
    pub first_moments: Vec<Vec<f32>>,
    /// Second moments.
    pub second_moments: Vec<Vec<f32>>,
}

impl Adam {
    /// A fresh optimiser.
    pub fn new(config: AdamConfig) -> Self {
        Self {
            config,
            step: 0,
            first_moments: Vec::new(),
            second_moments: Vec::new(),
        }
    }

    /// The learning rate of the next step.
    pub fn learning_rate(&self) -> f32 {
        let warm = self.config.warmup_steps;
        let ramp = if warm == 0 {
            1.0
        } else {
            ((self.step + 1) as f32 / warm as f32).min(1.0)
        };
        let end = self.config.cosine_steps;
        let decay = if end > warm && self.step >= warm {
            let t = ((self.step - warm) as f32 / (end - warm) as f32).min(1.0);
            COSINE_FLOOR + (1.0 - COSINE_FLOOR) * 0.5 * (1.0 + (std::f32::consts::PI * t).cos())
        } else {
            1.0
        };
        self.config.learning_rate * ramp * decay
    }

    /// One update of every parameter from its gradient, on `threads` (each value's update is
    /// its own, so the result does not depend on them).
    pub fn update(&mut self, threads: &Threads, parameters: Vec<Parameter<'_>>) {
        if self.first_moments.len() != parameters.len() {
            self.first_moments = parameters
                .iter()
                .map(|p| vec![0.0; p.values.len()])
                .collect();
            self.second_moments = self.first_moments.clone();
        }
        let lr = self.learning_rate();
        self.step += 1;
        let c = self.config;
        let correction1 = 1.0 - c.beta1.powi(self.step.min(i32::MAX as u64) as i32);
        let correction2 = 1.0 - c.beta2.powi(self.step.min(i32::MAX as u64) as i32);
        let run = |x: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], decay: f32| {
            for (((x, &g), m), v) in x.iter_mut().zip(g).zip(m).zip(v) {
                *m = c.beta1 * *m + (1.0 - c.beta1) * g;
                *v = c.beta2 * *v + (1.0 - c.beta2) * g * g;
                let m_hat = *m / correction1;
                let v_hat = *v / correction2;
                *x -= lr * m_hat / (v_hat.sqrt() + c.eps) + decay * *x;
            }
        };
        let (first, second) = (&mut self.first_moments, &mut self.second_moments);
        threads.install(|| {
            for ((p, m), v) in parameters.into_iter().zip(first).zip(second) {
                let decay = if p.name.ends_with("conv.weight") {
                    c.weight_decay * lr
                } else {
                    0.0
                };
                // Width 1 has 50 million values: a pass over four arrays of them, which one
                // core's memory bandwidth does not cover.
                if threads.count() > 1 && p.values.len() > UPDATE_CHUNK {
                    p.values
                        .par_chunks_mut(UPDATE_CHUNK)
                        .zip(p.grad.par_chunks(UPDATE_CHUNK))
                        .zip(m.par_chunks_mut(UPDATE_CHUNK))
                        .zip(v.par_chunks_mut(UPDATE_CHUNK))
                        .for_each(|(((x, g), m), v)| run(x, g, m, v, decay));
                } else {
                    run(p.values, p.grad, m, v, decay);
                }
            }
        });
    }
}

/// Values per parallel task of [`Adam::update`].
const UPDATE_CHUNK: usize = 1 << 15;

#[cfg(test)]
mod tests {
    use super::*;

    fn param<'a>(name: &str, values: &'a mut [f32], grad: &'a [f32]) -> Parameter<'a> {
        Parameter {
            name: name.into(),
            values,
            grad,
        }
    }

    #[test]
    fn threads_split_the_update_without_changing_it() {
        let len = 3 * UPDATE_CHUNK + 17;
        let grad: Vec<f32> = (0..len)
            .map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0)
            .collect();
        let mut results = Vec::new();
        for count in [1, 2] {
            let threads = Threads::new(Some(count)).unwrap();
            let mut adam = Adam::new(AdamConfig::default());
            let mut x = vec![0.5f32; len];
            for _ in 0..3 {
                adam.update(&threads, vec![param("a.conv.weight", &mut x, &grad)]);
            }
            results.push(x);
        }
        assert!(results[0] != vec![0.5f32; len], "the update moved nothing");
        assert_eq!(results[0], results[1]);
    }

    #[test]
    fn first_step_moves_each_value_by_the_learning_rate_against_its_gradient() {
        let mut adam = Adam::new(AdamConfig {
            learning_rate: 0.01,
            warmup_steps: 0,
            weight_decay: 0.0,
            ..AdamConfig::default()
        });
        let mut x = [1.0f32, -2.0, 3.0];
        adam.update(
            &Threads::single(),
            vec![param("a.conv.weight", &mut x, &[0.5, -3.0, 1e-3])],
        );
        for (got, want) in x.iter().zip([0.99, -1.99, 2.99]) {
            assert!((got - want).abs() < 1e-5, "{x:?}");
        }
    }

    #[test]
    fn warm_up_ramps_and_decay_spares_biases() {
        let mut adam = Adam::new(AdamConfig {
            learning_rate: 0.1,
            warmup_steps: 4,
            weight_decay: 0.5,
            ..AdamConfig::default()
        });
        assert!((adam.learning_rate() - 0.025).abs() < 1e-7);
        let (mut w, mut b) = ([1.0f32], [1.0f32]);
        adam.update(
            &Threads::single(),
            vec![
                param("a.conv.weight", &mut w, &[0.0]),
                param("a.conv.bias", &mut b, &[0.0]),
            ],
        );
        assert!(
            (w[0] - (1.0 - 0.5 * 0.025)).abs() < 1e-6 && b[0] == 1.0,
            "{w:?} {b:?}"
        );
        for _ in 0..10 {
            adam.update(
                &Threads::single(),
                vec![
                    param("a.conv.weight", &mut w, &[0.0]),
                    param("a.conv.bias", &mut b, &[0.0]),
                ],
            );
        }
        assert!((adam.learning_rate() - 0.1).abs() < 1e-7);
    }

    #[test]
    fn cosine_decay_falls_from_the_end_of_warm_up_to_the_floor() {
        let mut adam = Adam::new(AdamConfig {
            learning_rate: 0.1,
            warmup_steps: 10,
            cosine_steps: 110,
            ..AdamConfig::default()
        });
        let at = |adam: &mut Adam, step: u64| {
            adam.step = step;
            adam.learning_rate()
        };
        assert!(
            (at(&mut adam, 4) - 0.05).abs() < 1e-7,
            "warm-up is unchanged"
        );
        assert!((at(&mut adam, 10) - 0.1).abs() < 1e-7);
        let half = 0.1 * (COSINE_FLOOR + (1.0 - COSINE_FLOOR) * 0.5);
        assert!((at(&mut adam, 60) - half).abs() < 1e-6);
        assert!((at(&mut adam, 110) - 0.1 * COSINE_FLOOR).abs() < 1e-7);
        assert!((at(&mut adam, 500) - 0.1 * COSINE_FLOOR).abs() < 1e-7);
        let mut falling = (10..=110).map(|s| at(&mut adam, s));
        let first = falling.next().unwrap();
        assert!(falling
            .try_fold(first, |prev, lr| (lr <= prev).then_some(lr))
            .is_some());
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::new(AdamConfig {
            learning_rate: 0.05,
            warmup_steps: 10,
            weight_decay: 0.0,
            ..AdamConfig::default()
        });
        let mut x = [3.0f32, -4.0];
        for _ in 0..600 {
            let grad = [2.0 * (x[0] - 1.0), 2.0 * (x[1] + 0.5)];
            adam.update(
                &Threads::single(),
                vec![param("p.bn.weight", &mut x, &grad)],
            );
        }
        assert!(
            (x[0] - 1.0).abs() < 1e-2 && (x[1] + 0.5).abs() < 1e-2,
            "{x:?}"
        );
    }
}
