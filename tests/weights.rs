//! Weights into and out of networks: Darknet's stream lands where it belongs, an exported and
//! re-imported classifier computes the same, backbone copies, and named tensors round-trip
//! through our container and safetensors with clear errors on mismatch.

use std::collections::BTreeMap;

use anchordist::layers::{Activation, ConvSpec, MaxPoolSpec, Mode};
use anchordist::network::{DetectorShape, Layer, LayerSpec, NamedLayer, Network, NetworkSpec};
use anchordist::rng::Rng;
use anchordist::tensor::Tensor;
use anchordist::weights::{
    copy_backbone, load_darknet, load_tensors, to_darknet, to_tensors, WeightsError,
};
use anchordist::Threads;
use anchordist_weights::{safetensors, AdwReader, DarknetHeader, WeightFile};

const HEADER: DarknetHeader = DarknetHeader {
    major: 0,
    minor: 2,
    revision: 0,
    seen: 32013312,
};

fn tiny() -> Network {
    let conv = |filters, size, batch_norm, activation| {
        LayerSpec::Conv(ConvSpec::same(filters, size, batch_norm, activation))
    };
    let spec = NetworkSpec {
        input_channels: 3,
        input_multiple: 2,
        layers: vec![
            NamedLayer {
                name: "a".into(),
                spec: conv(4, 3, true, Activation::Leaky),
            },
            NamedLayer {
                name: "pool".into(),
                spec: LayerSpec::MaxPool(MaxPoolSpec { size: 2, stride: 2 }),
            },
            NamedLayer {
                name: "b".into(),
                spec: conv(2, 1, false, Activation::Linear),
            },
        ],
    };
    Network::new(spec, 1).unwrap()
}

/// Random values everywhere, variances positive.
fn randomise(net: &mut Network, seed: u64) {
    let mut rng = Rng::new(seed);
    for t in net.named_tensors_mut() {
        let positive = t.name.ends_with("running_var");
        for v in t.values.iter_mut() {
            *v = if positive {
                rng.range(0.2, 2.0)
            } else {
                rng.range(-0.5, 0.5)
            } as f32;
        }
    }
    for layer in net.layers_mut() {
        if let Layer::Conv(b) = layer {
            if let Some(bn) = &mut b.batch_norm {
                bn.eps = 1e-6;
            }
        }
    }
}

#[test]
fn darknet_stream_lands_in_darknet_order() {
    let mut net = tiny();
    // a: beta 4, gamma 4, mean 4, var 4, weights 4*3*9 = 108; b: bias 2, weights 2*4 = 8.
    let total = 16 + 108 + 2 + 8;
    let floats: Vec<f32> = (0..total).map(|i| i as f32).collect();
    let bytes = anchordist_weights::darknet::to_bytes(&HEADER, &floats).unwrap();
    let header = load_darknet(&mut net, &bytes).unwrap();
    assert_eq!(header, HEADER);
    let Layer::Conv(a) = &net.layers()[0] else {
        panic!()
    };
    let bn = a.batch_norm.as_ref().unwrap();
    assert_eq!(bn.beta, [0.0, 1.0, 2.0, 3.0]);
    assert_eq!(bn.gamma, [4.0, 5.0, 6.0, 7.0]);
    assert_eq!(bn.running_mean, [8.0, 9.0, 10.0, 11.0]);
    assert_eq!(bn.running_var, [12.0, 13.0, 14.0, 15.0]);
    assert_eq!(a.conv.weights[0], 16.0);
    assert_eq!(a.conv.weights[107], 123.0);
    let Layer::Conv(b) = &net.layers()[2] else {
        panic!()
    };
    assert_eq!(b.conv.bias.as_deref(), Some(&[124.0, 125.0][..]));
    assert_eq!(
        b.conv.weights,
        (126..134).map(|i| i as f32).collect::<Vec<_>>()
    );

    // One float too many, or too few: the .cfg does not match the file.
    let longer =
        anchordist_weights::darknet::to_bytes(&HEADER, &[floats.clone(), vec![0.0]].concat())
            .unwrap();
    let e = load_darknet(&mut tiny(), &longer).unwrap_err().to_string();
    assert!(e.contains("Darknet"), "{e}");
    let shorter = anchordist_weights::darknet::to_bytes(&HEADER, &floats[..total - 1]).unwrap();
    assert!(matches!(
        load_darknet(&mut tiny(), &shorter),
        Err(WeightsError::Darknet(_))
    ));
}

#[test]
fn darknet_round_trip_of_the_classifier_computes_the_same() {
    let spec = NetworkSpec::darknet19_classifier(10, 0.125);
    let mut original = Network::new(spec.clone(), 1).unwrap();
    randomise(&mut original, 5);
    let bytes = to_darknet(&original, &HEADER).unwrap();
    let mut imported = Network::new(spec, 2).unwrap();
    load_darknet(&mut imported, &bytes).unwrap();
    let threads = Threads::single();
    let mut rng = Rng::new(3);
    let x = Tensor::from_vec(
        [1, 3, 64, 64],
        (0..3 * 64 * 64).map(|_| rng.uniform() as f32).collect(),
    )
    .unwrap();
    let want = original
        .forward(&threads, &x, Mode::Inference)
        .unwrap()
        .clone();
    let got = imported.forward(&threads, &x, Mode::Inference).unwrap();
    assert_eq!(got.data(), want.data());
    assert!(
        want.data().iter().any(|&v| (v - 0.1).abs() > 1e-3),
        "softmax output is not uniform"
    );
}

#[test]
fn backbone_copies_from_classifier_to_detector() {
    let mut classifier = Network::new(NetworkSpec::darknet19_classifier(1000, 0.125), 1).unwrap();
    randomise(&mut classifier, 2);
    let mut detector = Network::new(
        NetworkSpec::detector(&DetectorShape {
            width_multiplier: 0.125,
            ..DetectorShape::published()
        }),
        3,
    )
    .unwrap();
    let copied = copy_backbone(&classifier, &mut detector).unwrap();
    assert_eq!(
        copied,
        18 * 5,
        "18 convolutions: weight and 4 batch-norm tensors each"
    );
    let source = classifier.named_tensors();
    for t in detector.named_tensors() {
        let s = source.iter().find(|s| s.name == t.name);
        match s {
            Some(s) if t.name.starts_with("backbone.") => {
                assert_eq!(s.values, t.values, "{}", t.name)
            }
            _ => assert!(!t.name.starts_with("backbone."), "{} not copied", t.name),
        }
    }
    let half = Network::new(
        NetworkSpec::detector(&DetectorShape {
            width_multiplier: 0.5,
            ..DetectorShape::published()
        }),
        3,
    );
    let e = copy_backbone(&classifier, &mut half.unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("backbone.0.conv.weight") && e.contains("shape"),
        "{e}"
    );
}

#[test]
fn named_tensors_round_trip_through_adw_and_safetensors() {
    let mut original = tiny();
    randomise(&mut original, 9);
    let tensors = to_tensors(&original);

    let mut file = WeightFile::new("[net]\n");
    file.tensors = tensors.clone();
    let bytes = file.to_bytes().unwrap();
    let reader = AdwReader::parse(&bytes).unwrap();
    let mut from_adw = tiny();
    load_tensors(&mut from_adw, reader.tensors(), true, |_| false).unwrap();
    assert_eq!(to_tensors(&from_adw), tensors);

    let views: Vec<_> = tensors.iter().map(|t| t.view()).collect();
    let st = safetensors::to_bytes(&views, &BTreeMap::new()).unwrap();
    let reader = safetensors::SafetensorsReader::parse(&st).unwrap();
    let mut from_st = tiny();
    load_tensors(&mut from_st, reader.tensors(), true, |_| false).unwrap();
    assert_eq!(to_tensors(&from_st), tensors);
    assert!(tensors.iter().any(|t| t.name() == "a.bn.running_var"));

    // Missing, misshapen and unexpected tensors are errors that name them.
    let without: Vec<_> = views
        .iter()
        .filter(|v| v.name() != "b.conv.bias")
        .cloned()
        .collect();
    let e = load_tensors(&mut tiny(), without.into_iter(), true, |_| false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("b.conv.bias") && e.contains("missing"), "{e}");
    let other = Network::new(
        NetworkSpec::detector(&DetectorShape {
            width_multiplier: 0.125,
            ..DetectorShape::published()
        }),
        1,
    )
    .unwrap();
    let other_tensors = to_tensors(&other);
    let e = load_tensors(
        &mut tiny(),
        other_tensors.iter().map(|t| t.view()),
        true,
        |_| false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("missing") || e.contains("shape"), "{e}");
    let mut extra = tensors.clone();
    extra.push(anchordist_weights::Tensor::from_f32("z.conv.weight", vec![1], &[0.0]).unwrap());
    let e = load_tensors(&mut tiny(), extra.iter().map(|t| t.view()), true, |_| false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("z.conv.weight"), "{e}");
    load_tensors(&mut tiny(), extra.iter().map(|t| t.view()), false, |_| {
        false
    })
    .unwrap();
}

#[test]
fn darknet_import_refuses_non_finite_weights_and_negative_variances_naming_the_tensor() {
    // a: beta 4, gamma 4, mean 4, var 4, weights 108; b: bias 2, weights 8 (as above).
    let floats: Vec<f32> = (0..134).map(|i| i as f32).collect();
    for (index, value, expected) in [
        (12, -1.0, "tensor `a.bn.running_var`: variance 0 is -1"),
        (20, f32::NAN, "tensor `a.conv.weight`: value 4 is NaN"),
        (125, f32::INFINITY, "tensor `b.conv.bias`: value 1 is inf"),
    ] {
        let mut bad = floats.clone();
        bad[index] = value;
        let bytes = anchordist_weights::darknet::to_bytes(&HEADER, &bad).unwrap();
        let e = load_darknet(&mut tiny(), &bytes).unwrap_err().to_string();
        assert!(e.starts_with(expected), "{e}");
    }
    let mut net = tiny();
    randomise(&mut net, 1);
    anchordist::weights::check_values(&net).unwrap();
}

#[test]
fn storing_as_f16_refuses_what_f16_cannot_hold_naming_the_tensor() {
    let mut net = tiny();
    randomise(&mut net, 2);
    let as_f16 =
        |net: &Network| anchordist::weights::to_tensors_as(net, anchordist_weights::DType::F16);
    as_f16(&net).unwrap();
    for t in net.named_tensors_mut() {
        if t.name == "b.conv.weight" {
            t.values[5] = -65536.0;
        }
    }
    let e = as_f16(&net).unwrap_err().to_string();
    assert!(
        e.starts_with("tensor `b.conv.weight`: value 5 is -65536, beyond the largest F16 (65504)"),
        "{e}"
    );
    anchordist::weights::to_tensors_as(&net, anchordist_weights::DType::BF16).unwrap();
}
