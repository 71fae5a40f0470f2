//! The network end to end: gradients by finite differences, darknet19 at full width, a
//! width-1/8 network that learns, shape errors, determinism.

use anchordist::layers::reorg::ReorgKind;
use anchordist::layers::{
    Activation, ConvSpec, GlobalAvgPool, MaxPoolSpec, Mode, ReorgSpec, RouteSpec, Softmax,
};
use anchordist::network::{DetectorShape, LayerSpec, NamedLayer, Network, NetworkSpec};
use anchordist::rng::Rng;
use anchordist::tensor::Tensor;
use anchordist::Threads;

fn random_tensor(shape: [usize; 4], seed: u64) -> Tensor {
    let mut rng = Rng::new(seed);
    let n = shape.iter().product();
    Tensor::from_vec(shape, (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect()).unwrap()
}

fn named(name: &str, spec: LayerSpec) -> NamedLayer {
    NamedLayer {
        name: name.into(),
        spec,
    }
}

fn conv(
    filters: usize,
    size: usize,
    stride: usize,
    batch_norm: bool,
    activation: Activation,
) -> LayerSpec {
    LayerSpec::Conv(ConvSpec {
        stride,
        ..ConvSpec::same(filters, size, batch_norm, activation)
    })
}

/// Every kind of layer the detector uses, small: conv (3x3, strided, 1x1; with and without
/// batch norm), both max pools, both reorgs, a route over two earlier layers.
fn tiny_spec() -> NetworkSpec {
    NetworkSpec {
        input_channels: 3,
        input_multiple: 16,
        layers: vec![
            named("a", conv(4, 3, 1, true, Activation::Leaky)),
            named(
                "pool",
                LayerSpec::MaxPool(MaxPoolSpec { size: 2, stride: 2 }),
            ),
            named("b", conv(6, 1, 1, true, Activation::Leaky)),
            named(
                "same_pool",
                LayerSpec::MaxPool(MaxPoolSpec { size: 2, stride: 1 }),
            ),
            named("c", conv(4, 3, 2, false, Activation::Leaky)),
            named(
                "reorg",
                LayerSpec::Reorg(ReorgSpec {
                    stride: 2,
                    kind: ReorgKind::Darknet,
                }),
            ),
            named(
                "route_back",
                LayerSpec::Route(RouteSpec { layers: vec![-4] }),
            ),
            named(
                "s2d",
                LayerSpec::Reorg(ReorgSpec {
                    stride: 4,
                    kind: ReorgKind::SpaceToDepth,
                }),
            ),
            named(
                "concat",
                LayerSpec::Route(RouteSpec {
                    layers: vec![-1, 5],
                }),
            ),
            named("out", conv(5, 1, 1, false, Activation::Linear)),
        ],
    }
}

#[path = "support/finite_differences.rs"]
mod finite_differences;
use finite_differences::weighted_sum;

#[test]
fn whole_network_gradients_match_finite_differences() {
    let threads = Threads::single();
    let mut net = Network::new(tiny_spec(), 3).unwrap();
    let x = random_tensor([2, 3, 16, 16], 1);
    let out_shape = net.output_shapes(x.shape()).unwrap().pop().unwrap();
    let r = random_tensor(out_shape, 2);
    net.zero_grads();
    net.forward(&threads, &x, Mode::Train).unwrap();
    net.backward(&threads, &r).unwrap();
    let analytic: Vec<(String, Vec<f32>)> = net
        .parameters()
        .into_iter()
        .map(|p| (p.name, p.grad.to_vec()))
        .collect();
    assert_eq!(
        analytic.len(),
        3 + 3 + 2 + 2,
        "a, b: weight, gamma, beta; c, out: weight, bias"
    );
    // Leaky ReLU and max pool have kinks: a step crossing one biases the difference by O(h),
    // f32 rounding by O(eps / h). At 3e-4 both stay under half a percent; a wrong backward
    // term is off by tens of percent.
    let h = 3e-4f32;
    for (t, (name, grad)) in analytic.iter().enumerate() {
        let mut numeric = Vec::with_capacity(grad.len());
        for i in 0..grad.len() {
            let mut at = |delta: f32| {
                net.parameters()[t].values[i] += delta;
                let y = net.forward(&threads, &x, Mode::Train).unwrap();
                let loss = weighted_sum(y.data(), r.data());
                net.parameters()[t].values[i] -= delta;
                loss
            };
            let (up, down) = (at(h), at(-h));
            numeric.push((up - down) / (2.0 * h as f64));
        }
        let diff: f64 = grad
            .iter()
            .zip(&numeric)
            .map(|(&a, n)| (a as f64 - n).powi(2))
            .sum();
        let norm: f64 = numeric.iter().map(|n| n * n).sum();
        let rel = (diff / norm.max(1e-12)).sqrt();
        assert!(norm > 1e-6, "{name}: gradient vanished");
        assert!(
            rel < 2e-2,
            "{name}: relative error {rel} between backward and finite differences"
        );
    }
}

#[test]
fn classifier_layers_have_matching_gradients_and_a_distribution_out() {
    // Global average pool and softmax, through the whole-network backward.
    let spec = NetworkSpec {
        input_channels: 3,
        input_multiple: 2,
        layers: vec![
            named("a", conv(5, 3, 1, true, Activation::Leaky)),
            named(
                "pool",
                LayerSpec::MaxPool(MaxPoolSpec { size: 2, stride: 2 }),
            ),
            named("logits", conv(7, 1, 1, false, Activation::Linear)),
            named("avg", LayerSpec::GlobalAvgPool(GlobalAvgPool)),
            named("softmax", LayerSpec::Softmax(Softmax)),
        ],
    };
    let threads = Threads::single();
    let mut net = Network::new(spec, 5).unwrap();
    let x = random_tensor([3, 3, 6, 6], 1);
    let y = net.forward(&threads, &x, Mode::Train).unwrap().clone();
    assert_eq!(y.shape(), [3, 7, 1, 1]);
    for b in 0..3 {
        let sum: f32 = y.image(b).iter().sum();
        assert!((sum - 1.0).abs() < 1e-5);
    }
    let r = random_tensor(y.shape(), 2);
    net.zero_grads();
    net.backward(&threads, &r).unwrap();
    let grad = net.parameters()[3].grad.to_vec(); // logits.conv.weight
    let h = 3e-4f32;
    let mut worst = 0.0f64;
    for (i, &g) in grad.iter().enumerate() {
        let mut at = |delta: f32| {
            net.parameters()[3].values[i] += delta;
            let y = net.forward(&threads, &x, Mode::Train).unwrap();
            let loss = weighted_sum(y.data(), r.data());
            net.parameters()[3].values[i] -= delta;
            loss
        };
        let numeric = (at(h) - at(-h)) / (2.0 * h as f64);
        worst = worst.max((g as f64 - numeric).abs());
    }
    assert!(worst < 1e-3, "logits gradient off by {worst}");
}

#[test]
fn full_width_detector_runs_at_416x128_and_1280x384() {
    let threads = Threads::new(None).unwrap();
    let shape = DetectorShape::published();
    let mut net = Network::new(NetworkSpec::detector(&shape), 1).unwrap();
    for (w, h, gflop) in [(416, 128, 8.8), (1280, 384, 80.9)] {
        let x = random_tensor([1, 3, h, w], 2)
            .data()
            .iter()
            .map(|v| v.abs())
            .collect();
        let x = Tensor::from_vec([1, 3, h, w], x).unwrap();
        let flops = net.forward_flops(x.shape()).unwrap() / 1e9;
        assert!(
            (flops - gflop).abs() / gflop < 0.03,
            "{w}x{h}: {flops} GFLOP, expected about {gflop}"
        );
        let y = net.forward(&threads, &x, Mode::Inference).unwrap().clone();
        assert_eq!(y.shape(), [1, 5 * 6, h / 32, w / 32]);
        assert!(y.data().iter().all(|v| v.is_finite()));
        assert!(y.data().iter().any(|&v| v != 0.0));
        // Half-precision streamed weights in the layers over 512+ channels: within 1e-3 of
        // the f32 output's largest value (#7's bound for a checked fast path).
        net.use_half_weights(Some(512));
        let half = net.forward(&threads, &x, Mode::Inference).unwrap();
        let largest = y.data().iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let worst = half
            .data()
            .iter()
            .zip(y.data())
            .fold(0.0f32, |a, (p, q)| a.max((p - q).abs()));
        assert!(
            worst <= 1e-3 * largest,
            "{w}x{h}: half weights differ by {}",
            worst / largest
        );
        eprintln!(
            "{w}x{h}: half weights within {:.1e} of the largest output",
            worst / largest
        );
        net.use_half_weights(None);
    }
}

#[test]
fn passthrough_detector_and_classifier_build_with_the_right_shapes() {
    let threads = Threads::single();
    let shape = DetectorShape {
        width_multiplier: 0.125,
        predictors: 3,
        classes: 2,
        passthrough: true,
        distance_uncertainty: false,
        box_3d: false,
    };
    let mut net = Network::new(NetworkSpec::detector(&shape), 1).unwrap();
    let x = random_tensor([2, 3, 64, 96], 3);
    let shapes = net.output_shapes(x.shape()).unwrap();
    // route over the stride-16 map, conv1x1-8, Darknet reorg to stride 32, concat with head.1
    let n = shapes.len();
    assert_eq!(shapes[n - 3], [2, 8 * 4 + 128, 2, 3]);
    assert_eq!(
        net.forward(&threads, &x, Mode::Inference).unwrap().shape(),
        [2, 3 * 8, 2, 3]
    );
    let mut classifier = Network::new(NetworkSpec::darknet19_classifier(10, 0.125), 1).unwrap();
    let y = classifier.forward(&threads, &x, Mode::Inference).unwrap();
    assert_eq!(y.shape(), [2, 10, 1, 1]);
    assert_eq!(
        classifier
            .named_tensors()
            .iter()
            .filter(|t| t.name.ends_with("conv.weight"))
            .count(),
        19
    );
}

#[test]
fn width_one_eighth_detector_learns_a_fixed_batch() {
    let threads = Threads::new(Some(2)).unwrap();
    let shape = DetectorShape {
        width_multiplier: 0.125,
        ..DetectorShape::published()
    };
    let mut net = Network::new(NetworkSpec::detector(&shape), 7).unwrap();
    let x = random_tensor([2, 3, 64, 128], 1);
    let target = random_tensor([2, 30, 2, 4], 2);
    let mut losses = Vec::new();
    let mut velocity: Vec<Vec<f32>> = net
        .parameters()
        .iter()
        .map(|p| vec![0.0; p.values.len()])
        .collect();
    for _ in 0..15 {
        let y = net.forward(&threads, &x, Mode::Train).unwrap();
        let n = y.data().len() as f32;
        let loss: f32 = y
            .data()
            .iter()
            .zip(target.data())
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f32>()
            / n;
        let grad: Vec<f32> = y
            .data()
            .iter()
            .zip(target.data())
            .map(|(a, b)| 2.0 * (a - b) / n)
            .collect();
        let grad = Tensor::from_vec(y.shape(), grad).unwrap();
        losses.push(loss);
        net.zero_grads();
        net.backward(&threads, &grad).unwrap();
        for (p, vel) in net.parameters().into_iter().zip(&mut velocity) {
            for ((v, g), m) in p.values.iter_mut().zip(p.grad).zip(vel.iter_mut()) {
                *m = 0.9 * *m + g;
                *v -= 0.05 * *m;
            }
        }
    }
    let (first, last) = (losses[0], *losses.last().unwrap());
    assert!(losses.iter().all(|l| l.is_finite()));
    assert!(
        last < 0.5 * first,
        "loss went from {first} to {last}: {losses:?}"
    );
}

#[test]
fn bad_shapes_are_errors_that_name_them() {
    let threads = Threads::single();
    let mut net = Network::new(NetworkSpec::detector(&DetectorShape::published()), 1).unwrap();
    let e = net
        .forward(&threads, &Tensor::zeros([1, 3, 100, 64]), Mode::Inference)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("multiples of 32") && e.contains("[1, 3, 100, 64]"),
        "{e}"
    );
    let e = net
        .forward(&threads, &Tensor::zeros([1, 4, 64, 64]), Mode::Inference)
        .unwrap_err()
        .to_string();
    assert!(e.contains("[1, 4, 64, 64]"), "{e}");
    let e = net
        .backward(&threads, &Tensor::zeros([1, 30, 2, 2]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("training forward"), "{e}");

    let mut tiny = Network::new(tiny_spec(), 1).unwrap();
    tiny.forward(&threads, &random_tensor([1, 3, 16, 16], 1), Mode::Train)
        .unwrap();
    let e = tiny
        .backward(&threads, &Tensor::zeros([1, 5, 3, 3]))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("[1, 5, 2, 2]") && e.contains("[1, 5, 3, 3]"),
        "{e}"
    );

    let mut bad = tiny_spec();
    bad.layers[6].spec = LayerSpec::Route(RouteSpec { layers: vec![7] });
    let e = Network::new(bad, 1).unwrap_err().to_string();
    assert!(
        e.contains("layer 6 (route_back)") && e.contains("not an earlier layer"),
        "{e}"
    );
    let mut bad = tiny_spec();
    bad.layers[5].spec = LayerSpec::Reorg(ReorgSpec {
        stride: 3,
        kind: ReorgKind::Darknet,
    });
    let tiny = Network::new(bad, 1).unwrap();
    let e = tiny.output_shapes([1, 3, 16, 16]).unwrap_err().to_string();
    assert!(e.contains("layer 5 (reorg)"), "{e}");
}

#[test]
fn results_are_deterministic_for_a_thread_count() {
    let shape = DetectorShape {
        width_multiplier: 0.25,
        ..DetectorShape::published()
    };
    let x = random_tensor([2, 3, 64, 96], 1);
    let run = |threads: &Threads| {
        let mut net = Network::new(NetworkSpec::detector(&shape), 9).unwrap();
        let y = net.forward(threads, &x, Mode::Train).unwrap().clone();
        let r = random_tensor(y.shape(), 3);
        net.zero_grads();
        net.backward(threads, &r).unwrap();
        let grads: Vec<f32> = net
            .parameters()
            .iter()
            .flat_map(|p| p.grad.to_vec())
            .collect();
        let inference = net.forward(threads, &x, Mode::Inference).unwrap().clone();
        (y, grads, inference)
    };
    for count in [1, 2] {
        let threads = Threads::new(Some(count)).unwrap();
        assert!(
            run(&threads) == run(&threads),
            "{count} threads: two runs differ"
        );
    }
    let (one, two) = (
        run(&Threads::single()),
        run(&Threads::new(Some(2)).unwrap()),
    );
    let err = one
        .0
        .data()
        .iter()
        .zip(two.0.data())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(err < 1e-4, "1 and 2 threads differ by {err}");
}

#[test]
fn trainable_tensors_list_the_parameters_in_their_order() {
    // Checkpoints store Adam's moments by these names in this order.
    let shape = DetectorShape {
        width_multiplier: 0.125,
        passthrough: true,
        ..DetectorShape::published()
    };
    let mut net = Network::new(NetworkSpec::detector(&shape), 1).unwrap();
    let trainable: Vec<(String, usize)> = net
        .trainable_tensors()
        .iter()
        .map(|t| (t.name.clone(), t.values.len()))
        .collect();
    let parameters: Vec<(String, usize)> = net
        .parameters()
        .iter()
        .map(|p| (p.name.clone(), p.values.len()))
        .collect();
    assert_eq!(trainable, parameters);
    assert_eq!(
        net.parameter_count(),
        parameters.iter().map(|p| p.1).sum::<usize>()
    );
}
