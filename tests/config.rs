//! Model configuration in cfg text: Darknet's own files build networks of Darknet's output
//! shapes, generated detectors round-trip exactly, every error names its line, section and
//! key, and no input makes the parser panic.

use anchordist::anchors::DistanceFormat;
use anchordist::camera::DistanceTo;
use anchordist::config::cfg::MAX_CFG_BYTES;
use anchordist::config::{
    detector_cfg, Assignment, Box3d, ConfigError, DistancePrior, HeadConfig, ModelConfig,
};
use anchordist::network::{DetectorShape, Network, NetworkSpec};
use proptest::prelude::*;

fn darknet(name: &str) -> String {
    let path = format!("{}/tests/data/darknet/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn head(k: usize, classes: &[&str]) -> HeadConfig {
    HeadConfig::anchor_distance(
        DistanceFormat::Squared,
        (0..k).map(|i| 6.5 + 11.25 * i as f64).collect(),
        (0..k)
            .map(|i| [(k - i) as f64 / 16.0, (k - i) as f64 / 32.0])
            .collect(),
        classes.iter().map(|c| c.to_string()).collect(),
    )
}

fn published_cfg() -> String {
    detector_cfg(&DetectorShape::published(), 1280, 384, &head(5, &["Car"])).unwrap()
}

fn last_shape(config: &ModelConfig, width: usize, height: usize) -> [usize; 4] {
    let net = Network::new(config.network.clone(), 1).unwrap();
    *net.output_shapes([1, config.channels, height, width])
        .unwrap()
        .last()
        .unwrap()
}

fn names(spec: &NetworkSpec) -> Vec<String> {
    spec.layers.iter().map(|l| l.name.clone()).collect()
}

fn assert_round_trips(config: &ModelConfig) {
    let text = config.to_cfg();
    let back = ModelConfig::from_cfg(&text).unwrap();
    assert_eq!(&back, config);
    assert_eq!(back.to_cfg(), text);
}

/// The message of the error of `text`, which must be one.
fn error(text: &str) -> String {
    ModelConfig::from_cfg(text).unwrap_err().to_string()
}

#[test]
fn darknet19_is_the_imagenet_classifier() {
    let config = ModelConfig::from_cfg(&darknet("darknet19.cfg")).unwrap();
    assert_eq!(
        (config.width, config.height, config.channels),
        (256, 256, 3)
    );
    assert!(config.head.is_none() && config.darknet_output.is_empty());
    assert_eq!(config.network.input_multiple, 32);
    assert_eq!(
        names(&config.network),
        names(&NetworkSpec::darknet19_classifier(1000, 1.0))
    );
    assert_eq!(config.network, NetworkSpec::darknet19_classifier(1000, 1.0));
    assert_eq!(last_shape(&config, 224, 224), [1, 1000, 1, 1]);
    assert_eq!(last_shape(&config, 256, 256), [1, 1000, 1, 1]);
    // Training keys kept verbatim, in order: the indented test settings among them.
    let keys: Vec<&str> = config
        .darknet_net_options
        .iter()
        .map(|(k, _)| k.as_str())
        .collect();
    assert_eq!(&keys[..3], ["batch", "subdivisions", "min_crop"]);
    assert!(config
        .darknet_net_options
        .contains(&("hue".to_string(), ".1".to_string())));
    assert_round_trips(&config);
    // Older Darknet classifiers end in a [cost] section: kept, not a layer.
    let with_cost = format!("{}\n[cost]\ntype=sse\n", darknet("darknet19.cfg"));
    let config = ModelConfig::from_cfg(&with_cost).unwrap();
    assert_eq!(config.network.layers.len(), 26);
    assert_eq!(config.darknet_output[0].name, "cost");
    assert_eq!(
        config.darknet_output[0].options,
        [("type".into(), "sse".into())]
    );
    assert_round_trips(&config);
}

#[test]
fn darknet19_448_has_the_same_layers() {
    let config = ModelConfig::from_cfg(&darknet("darknet19_448.cfg")).unwrap();
    assert_eq!((config.width, config.height), (448, 448));
    assert_eq!(config.network, NetworkSpec::darknet19_classifier(1000, 1.0));
    assert_eq!(last_shape(&config, 448, 448), [1, 1000, 1, 1]);
    let net = Network::new(config.network.clone(), 1).unwrap();
    let shapes = net.output_shapes([1, 3, 448, 448]).unwrap();
    assert_eq!(shapes[22], [1, 1024, 14, 14], "the backbone's last output");
    assert_round_trips(&config);
}

#[test]
fn yolov2_voc_is_the_detector_with_passthrough_and_keeps_its_region() {
    let config = ModelConfig::from_cfg(&darknet("yolov2-voc.cfg")).unwrap();
    assert!(config.head.is_none());
    assert_eq!(config.darknet_output.len(), 1);
    let region = &config.darknet_output[0];
    assert_eq!(region.name, "region");
    assert_eq!(region.options[0].0, "anchors");
    assert!(region.options[0].1.starts_with("1.3221, 1.73145"));
    assert_eq!(config.network.layers.len(), 31, "Darknet's layers 0..30");
    let shape = DetectorShape {
        width_multiplier: 1.0,
        predictors: 1,
        classes: 0,
        passthrough: true,
        distance_uncertainty: false,
        box_3d: false,
    };
    assert_eq!(
        names(&config.network),
        names(&NetworkSpec::detector(&shape))
    );
    assert_eq!(config.network.layers[25].name, "passthrough.route");
    assert_eq!(config.detector_shape(), None, "no head");
    assert_eq!(last_shape(&config, 416, 416), [1, 125, 13, 13]);
    let net = Network::new(config.network.clone(), 1).unwrap();
    let shapes = net.output_shapes([1, 3, 416, 416]).unwrap();
    assert_eq!(
        shapes[27],
        [1, 256, 13, 13],
        "reorg of the 64-channel 26x26 map"
    );
    assert_eq!(shapes[28], [1, 1280, 13, 13], "concatenation");
    assert_round_trips(&config);
}

#[test]
fn the_published_detector_round_trips_exactly() {
    let text = published_cfg();
    let config = ModelConfig::from_cfg(&text).unwrap();
    assert_eq!(config.to_cfg(), text);
    let shape = DetectorShape::published();
    assert_eq!(config.network, NetworkSpec::detector(&shape));
    assert_eq!(config.detector_shape(), Some(shape));
    assert_eq!(config.head, Some(head(5, &["Car"])));
    assert_eq!(last_shape(&config, 1280, 384), [1, 30, 12, 40]);
    assert!(text.contains("# layer 0: backbone.0\n[convolutional]\nfilters=32\nsize=3\n"));
    assert!(text.ends_with(
        "[anchor_distance]\nk=5\nformat=squared\nanchor_distances=6.5, 17.75, 29, 40.25, 51.5\n\
         prior_boxes=0.3125,0.15625, 0.25,0.125, 0.1875,0.09375, 0.125,0.0625, 0.0625,0.03125\nclasses=Car\n\
         assignment=anchor_distance\ndistance_prior=anchor\ndistance_to=bottom\n"
    ));
}

#[test]
fn scaled_variants_and_baselines_round_trip() {
    let mut baseline = head(3, &["Car", "Pedestrian", "Cyclist"]);
    baseline.assignment = Assignment::BoxIou;
    baseline.distance_prior = DistancePrior::BoxMean(vec![31.5, 8.25, 17.0]);
    baseline.distance_to = DistanceTo::Centre;
    baseline.format = DistanceFormat::Log;
    let mut no_prior = head(9, &["Car"]);
    no_prior.distance_prior = DistancePrior::NoPrior;
    no_prior.format = DistanceFormat::Normal;
    let cases = [
        (0.5, 5, false, 640, 192, head(5, &["Car"])),
        (0.25, 3, true, 416, 128, baseline),
        (0.125, 9, false, 416, 128, no_prior),
    ];
    for (m, k, passthrough, w, h, head) in cases {
        let shape = DetectorShape {
            width_multiplier: m,
            predictors: k,
            classes: head.score_channels(),
            passthrough,
            distance_uncertainty: false,
            box_3d: false,
        };
        let config = ModelConfig::detector(&shape, w, h, head).unwrap();
        assert_round_trips(&config);
        assert_eq!(config.detector_shape(), Some(shape));
        let out = shape.output_channels();
        assert_eq!(last_shape(&config, w, h), [1, out, h / 32, w / 32]);
    }
}

#[test]
fn other_networks_are_named_by_position() {
    let text =
        "[net]\nwidth=64\nheight=32\nchannels=1\n\n[conv]\nfilters=4\nsize=3\nstride=2\npad=1\n\
                activation=leaky\n\n[max]\nsize=2\nstride=2\n\n[route]\nlayers=-1\n\n\
                [reorg]\nstride=2\nkind=space_to_depth\n\n[avg]\n\n[soft]\n";
    let config = ModelConfig::from_cfg(text).unwrap();
    let expected: Vec<String> = (0..6).map(|i| format!("layers.{i}")).collect();
    assert_eq!(names(&config.network), expected);
    assert_eq!(config.network.input_multiple, 8);
    assert_round_trips(&config);
}

#[test]
fn malformed_syntax_names_the_line() {
    assert_eq!(
        error("[net]\nwidth=416\nheight 416\n"),
        "line 3: expected a [section] header, key=value, a # or ; comment, or a blank line, got \"height 416\""
    );
    assert_eq!(
        error("width=416\n"),
        "line 1: key \"width\" comes before any [section] header; the first section must be [net]"
    );
    assert_eq!(
        error("[net]\nwidth=416\nheight=416\nwidth=32\n"),
        "line 4, [net] key \"width\": given twice (first on line 2); remove one"
    );
    assert!(matches!(
        ModelConfig::from_cfg_bytes(b"[net]\nwidth=\xc3\x28\n"),
        Err(ConfigError::NotUtf8 { line: 2 })
    ));
    let big = format!("[net]\n{}", "#".repeat(MAX_CFG_BYTES));
    assert!(error(&big).contains("more than the 1048576 accepted"));
}

/// The published cfg with the `nth` occurrence (0-based) of `from` replaced by `to`.
fn edit(nth: usize, from: &str, to: &str) -> String {
    let text = published_cfg();
    let (at, _) = text.match_indices(from).nth(nth).expect("present");
    format!("{}{to}{}", &text[..at], &text[at + from.len()..])
}

/// Line number (1-based) of the `nth` line of the published cfg equal to `line`.
fn line_of(nth: usize, line: &str) -> usize {
    published_cfg()
        .lines()
        .enumerate()
        .filter(|(_, l)| *l == line)
        .nth(nth)
        .expect("present")
        .0
        + 1
}

#[test]
fn bad_values_name_line_section_and_key() {
    let l = line_of(1, "size=3");
    assert_eq!(
        error(&edit(1, "size=3", "size=3x")),
        format!(
            "line {l}, [convolutional] key \"size\": expected a positive integer (at most 31), got \"3x\""
        )
    );
    let l = line_of(0, "filters=32");
    assert_eq!(
        error(&edit(0, "filters=32", "filters=100000000")),
        format!("line {l}, [convolutional] key \"filters\": expected a positive integer (at most 32768), got \"100000000\"")
    );
    assert!(error(&edit(0, "filters=32", "filters=0")).contains("expected a positive integer"));
    assert!(error(&edit(0, "filters=32", "filters=32 # wide")).contains("got \"32 # wide\""));
    assert!(error(&edit(0, "activation=leaky", "activation=logistic"))
        .contains("key \"activation\": expected one of leaky, linear, got \"logistic\""));
    assert!(error(&edit(0, "pad=1", "pad=2")).contains("key \"pad\": expected 0 or 1"));
    assert!(error(&edit(0, "pad=1", "pad=1\ngroups=2")).contains(
        "[convolutional] key \"groups\": expected 1 (groups are not supported), got \"2\""
    ));
    assert!(error(&edit(0, "pad=1", "pad=1\npadding=1")).contains(
        "key \"padding\": expected either pad=1 (Darknet's size/2) or padding=N, not both"
    ));
    assert!(error(&edit(0, "stride=2", "stride=200"))
        .contains("[maxpool] key \"stride\": expected a positive integer (at most 32)"));
    assert!(error(&edit(0, "width=1280", "width=-1280"))
        .starts_with("line 2, [net] key \"width\": expected a positive integer (at most 8192)"));
    assert_eq!(
        error(&edit(0, "width=1280", "width=1000")),
        "line 2, [net] key \"width\": expected a multiple of 32 (the network's total stride, at least the detector's 32), got \"1000\""
    );
}

#[test]
fn unknown_and_missing_keys_and_sections_are_errors() {
    let l = line_of(0, "filters=32");
    let msg = error(&edit(0, "filters=32", "fliters=32"));
    assert!(
        msg.starts_with(&format!(
            "line {l}, [convolutional] key \"fliters\": unknown key; expected one of filters, size"
        )),
        "{msg}"
    );
    let l = line_of(0, "[convolutional]");
    assert_eq!(
        error(&edit(0, "activation=leaky\n", "")),
        format!(
            "line {l}, [convolutional]: missing key \"activation\", expected one of leaky, linear"
        )
    );
    assert!(
        error(&edit(0, "width=1280", "widht=1280")).contains("[net] key \"widht\": unknown key")
    );
    let msg = error(&edit(0, "[maxpool]", "[maxpooling]"));
    assert!(
        msg.contains("unknown section [maxpooling]; expected one of [net], [convolutional]"),
        "{msg}"
    );
    assert!(error(&edit(0, "[maxpool]", "[maxpool]\nsize=2\nsize=2")).contains("given twice"));
    assert!(
        error("[net]\nwidth=32\nheight=32\nchannels=3\n\n[avgpool]\nsize=2\n").contains(
            "[avgpool] key \"size\": unknown key; expected none (this section takes no keys)"
        )
    );
}

#[test]
fn head_errors_name_line_and_key() {
    let head_line = line_of(0, "[anchor_distance]");
    let filters = line_of(0, "filters=30");
    assert_eq!(
        error(&edit(0, "filters=30", "filters=31")),
        format!(
            "line {filters}, [convolutional] key \"filters\": expected k (4 + 1 + 1 + C) = 5 x 6 = 30 filters, for k = 5 and C = 0 class scores ([anchor_distance] on line {head_line}), got \"31\""
        )
    );
    assert!(error(&edit(0, "k=5", "k=3"))
        .contains("key \"anchor_distances\": expected k = 3 positive distances"));
    let l = line_of(0, "anchor_distances=6.5, 17.75, 29, 40.25, 51.5");
    assert_eq!(
        error(&edit(0, "6.5, 17.75", "17.75, 6.5")),
        format!("line {l}, [anchor_distance] key \"anchor_distances\": expected distances in strictly ascending order, got \"17.75, 6.5, 29, 40.25, 51.5\"")
    );
    assert!(error(&edit(0, "6.5, 17.75, ", ""))
        .contains("key \"anchor_distances\": expected k = 5 positive distances in metres"));
    assert!(error(&edit(0, "6.5,", "-6.5,")).contains("key \"anchor_distances\""));
    assert!(error(&edit(0, "6.5,", "NaN,")).contains("key \"anchor_distances\""));
    assert!(error(&edit(0, "0.3125,", "1.3125,")).contains(
        "key \"prior_boxes\": expected k = 5 pairs w,h relative to the image, each in (0, 1]"
    ));
    assert!(error(&edit(0, "format=squared", "format=cubed"))
        .contains("key \"format\": expected one of normal, log, squared, got \"cubed\""));
    assert!(error(&edit(0, "classes=Car", "classes=Car,Car"))
        .contains("key \"classes\": expected 1 to 256 distinct comma-separated names"));
    assert!(error(&edit(0, "classes=Car", "classes=Car,Van"))
        .contains("expected k (4 + 1 + 1 + C) = 5 x 8 = 40 filters"));
    assert!(
        error(&edit(0, "distance_prior=anchor", "distance_prior=box_mean"))
            .contains("missing key \"box_mean_distances\", expected k = 5 positive mean distances")
    );
    assert!(error(&edit(
        0,
        "distance_prior=anchor",
        "box_mean_distances=1,2,3,4,5"
    ))
    .contains(
        "key \"box_mean_distances\": expected no box_mean_distances unless distance_prior=box_mean"
    ));
    assert!(error(&edit(0, "distance_to=bottom", "distance_to=top"))
        .contains("key \"distance_to\": expected one of bottom, centre"));
    assert!(error(&edit(0, "k=5", "k=65"))
        .contains("key \"k\": expected a positive integer (at most 64)"));
}

/// The canonical camera of a head: absent in older files (metric distances), written and read
/// back exactly when present, refused outside (0, 100].
#[test]
fn reference_focal_is_optional_round_trips_and_is_checked() {
    let plain = ModelConfig::from_cfg(&published_cfg()).unwrap();
    assert_eq!(plain.head.as_ref().unwrap().reference_focal, None);
    assert!(!published_cfg().contains("reference_focal"));
    let mut head = head(5, &["Car"]);
    head.reference_focal = Some(707.0493 / 375.0);
    let cfg = detector_cfg(&DetectorShape::published(), 1280, 384, &head).unwrap();
    let config = ModelConfig::from_cfg(&cfg).unwrap();
    assert_eq!(
        config.head.as_ref().unwrap().reference_focal,
        head.reference_focal
    );
    assert_round_trips(&config);
    let scaled = config
        .head
        .as_ref()
        .unwrap()
        .distance_scale(2.0 * 707.0493 / 375.0);
    assert!((scaled - 0.5).abs() < 1e-15);
    assert_eq!(plain.head.as_ref().unwrap().distance_scale(3.0), 1.0);
    for bad in ["0", "-1", "NaN", "101", "1,2"] {
        let text = cfg.replace(
            &format!("reference_focal={}", 707.0493 / 375.0),
            &format!("reference_focal={bad}"),
        );
        assert!(
            error(&text)
                .contains("key \"reference_focal\": expected a focal length per image height"),
            "{bad}: {}",
            error(&text)
        );
    }
}

/// A 3D-box head (the "3D projection" baseline), classes `names`.
fn head_3d(names: &[&str]) -> HeadConfig {
    let mut h = head(3, names);
    h.assignment = Assignment::BoxIou;
    h.distance_prior = DistancePrior::NoPrior;
    h.box_3d = Some(Box3d {
        mean_dimensions: (0..names.len())
            .map(|c| [1.52 + c as f64, 1.63, 3.88])
            .collect(),
    });
    h
}

fn shape_of(h: &HeadConfig) -> DetectorShape {
    DetectorShape {
        width_multiplier: 0.125,
        predictors: h.predictors(),
        classes: h.score_channels(),
        passthrough: true,
        distance_uncertainty: h.distance_uncertainty,
        box_3d: h.box_3d.is_some(),
    }
}

/// The 3D-box head: 5 channels per predictor after every block, its mean dimensions written
/// and read back exactly, its keys checked; files without it read as before.
#[test]
fn box_3d_heads_round_trip_and_their_keys_are_checked() {
    assert!(!published_cfg().contains("box_3d"));
    for names in [&["Car"][..], &["Car", "Van"]] {
        let h = head_3d(names);
        let shape = shape_of(&h);
        assert_eq!(shape.output_channels(), 3 * (6 + h.score_channels() + 5));
        let cfg = detector_cfg(&shape, 416, 128, &h).unwrap();
        let config = ModelConfig::from_cfg(&cfg).unwrap();
        assert_eq!(config.head.as_ref(), Some(&h));
        assert_eq!(config.detector_shape(), Some(shape));
        assert_round_trips(&config);
        assert_eq!(last_shape(&config, 416, 128)[1], h.output_channels());
    }
    let cfg = detector_cfg(&shape_of(&head_3d(&["Car"])), 416, 128, &head_3d(&["Car"])).unwrap();
    assert!(
        cfg.contains("box_3d=1\nmean_dimensions=1.52, 1.63, 3.88\n"),
        "{cfg}"
    );
    for (from, to, want) in [
        (
            "mean_dimensions=1.52, 1.63, 3.88",
            "mean_dimensions=1.52, 1.63",
            "key \"mean_dimensions\": expected 1 triple(s) height,width,length",
        ),
        (
            "mean_dimensions=1.52, 1.63, 3.88",
            "mean_dimensions=1.52, -1.63, 3.88",
            "key \"mean_dimensions\": expected 1 triple(s)",
        ),
        (
            "mean_dimensions=1.52, 1.63, 3.88\n",
            "",
            "missing key \"mean_dimensions\"",
        ),
        (
            "box_3d=1",
            "box_3d=0",
            "key \"mean_dimensions\": expected no mean_dimensions unless box_3d=1",
        ),
        ("box_3d=1", "box_3d=yes", "key \"box_3d\": expected 0 or 1"),
        (
            "box_3d=1",
            "distance_uncertainty=1\nbox_3d=1",
            "key \"distance_uncertainty\": expected 0 with box_3d=1",
        ),
        (
            "filters=33\n",
            "filters=18\n",
            "k (4 + 1 + 1 + C + 5) = 3 x 11 = 33 filters",
        ),
    ] {
        assert!(cfg.contains(from), "{from}");
        let text = cfg.replacen(from, to, 1);
        let message = error(&text);
        assert!(message.contains(want), "{from} -> {to}: {message}");
    }
}

#[test]
fn structural_errors_name_the_section() {
    let text = published_cfg();
    let head_line = line_of(0, "[anchor_distance]");
    let after = format!("{text}\n[maxpool]\nsize=2\nstride=2\n");
    assert_eq!(
        error(&after),
        format!(
            "line {}, [maxpool]: [anchor_distance] (line {head_line}) must be the last section; move [maxpool] before it",
            text.lines().count() + 2
        )
    );
    assert!(error(&edit(
        0,
        "[anchor_distance]",
        "[region]\nnum=5\n\n[anchor_distance]"
    ))
    .contains("a model has either Darknet's [region] (line"));
    assert!(error(&edit(0, "activation=linear", "activation=leaky"))
        .contains("the last layer before [anchor_distance] must be a [convolutional] with activation=linear"));
    assert!(error("[convolutional]\nfilters=1\n")
        .starts_with("line 1, [convolutional]: the first section must be [net]"));
    assert!(error("").contains("the text has no sections"));
    assert!(error("[net]\nwidth=32\nheight=32\nchannels=3\n").contains("the network has no layers"));
    assert!(error(&edit(0, "[maxpool]", "[net]\n\n[maxpool]")).contains("[net] is given twice"));
    let voc = darknet("yolov2-voc.cfg");
    assert!(error(&format!("{voc}\n[avgpool]\n")).contains("a layer after Darknet's [region]"));
    let l = voc.lines().position(|l| l == "layers=-9").unwrap() + 1;
    assert_eq!(
        error(&voc.replace("layers=-9", "layers=-30")),
        format!("line {l}, [route] key \"layers\": expected 1 to 8 distinct earlier layers, comma-separated: negative counts back from this layer (25), others are absolute, got \"-30\"")
    );
    assert!(error(&voc.replace("layers=-9", "layers=25")).contains("key \"layers\""));
    assert!(error(&voc.replace("layers=-9", "layers=-1,-1")).contains("key \"layers\""));
    assert!(
        error(&voc.replace("layers=-1,-4", "layers=-1,-2")).contains(
            "expected layers of one resolution; layer 27 has stride 32 and layer 26 stride 16"
        )
    );
    assert!(error(&voc.replace("filters=64", "filters=63")).contains(
        "[reorg]: Darknet's reorg /2 needs input channels that are a multiple of 4, got 63"
    ));
}

#[test]
fn absurd_sizes_are_refused_before_allocating() {
    // Each convolution is within limits, together far beyond any memory.
    let conv = "[convolutional]\nfilters=32768\nsize=31\nactivation=linear\n\n";
    let text = format!(
        "[net]\nwidth=32\nheight=32\nchannels=3\n\n{}",
        conv.repeat(3)
    );
    assert!(error(&text).contains("expected a network of at most 268435456 weights"));
    let reorg = "[reorg]\nstride=32\nkind=space_to_depth\n\n";
    let text = format!(
        "[net]\nwidth=32\nheight=32\nchannels=3\n\n{}",
        reorg.repeat(4)
    );
    assert!(error(&text).contains("output channels, more than the 1048576 allowed"));
    let pool = "[maxpool]\nsize=2\nstride=32\n\n";
    let text = format!(
        "[net]\nwidth=32\nheight=32\nchannels=3\n\n{}",
        pool.repeat(4)
    );
    assert!(error(&text).contains("more than the largest input side (8192) allows"));
}

#[test]
fn configurations_that_cfg_cannot_hold_are_refused() {
    let shape = DetectorShape::published();
    let e = ModelConfig::detector(&shape, 1280, 384, head(3, &["Car"])).unwrap_err();
    assert!(e
        .to_string()
        .contains("expected k (4 + 1 + 1 + C) = 3 x 6 = 18 filters"));
    let mut config = ModelConfig::from_cfg(&published_cfg()).unwrap();
    config.network.layers[3].name = "custom".into();
    let e = config.validate().unwrap_err().to_string();
    assert!(e.starts_with("line 0, [net]: layer 3 is"), "{e}");
    let mut bad_class = head(5, &["Car"]);
    bad_class.classes = vec!["Car\n[net]".into()];
    assert!(ModelConfig::detector(&shape, 1280, 384, bad_class).is_err());
}

/// Lines of valid configurations, for mutation.
fn corpus() -> Vec<String> {
    let mut baseline = head(3, &["Car", "Van"]);
    baseline.distance_prior = DistancePrior::BoxMean(vec![3.0, 2.0, 1.0]);
    let shape = DetectorShape {
        width_multiplier: 0.125,
        predictors: 3,
        classes: 2,
        passthrough: true,
        distance_uncertainty: false,
        box_3d: false,
    };
    vec![
        darknet("darknet19.cfg"),
        darknet("yolov2-voc.cfg"),
        published_cfg(),
        detector_cfg(&shape, 416, 128, &baseline).unwrap(),
        detector_cfg(
            &shape_of(&head_3d(&["Car", "Van"])),
            416,
            128,
            &head_3d(&["Car", "Van"]),
        )
        .unwrap(),
    ]
}

/// A token a mutation may put in a line.
fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        Just(String::new()),
        Just("[".to_string()),
        Just("]".to_string()),
        Just("=".to_string()),
        Just("#".to_string()),
        Just(",".to_string()),
        Just("-".to_string()),
        Just("[anchor_distance]".to_string()),
        Just("[route]\nlayers=-1,-30".to_string()),
        Just("[reorg]\nstride=32".to_string()),
        Just("[net]".to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        any::<u8>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| v.to_string()),
        "[a-z_]{1,12}",
        "\\PC{0,8}",
    ]
}

/// One edit of a list of lines.
#[derive(Debug, Clone)]
enum Mutation {
    Delete(usize),
    Duplicate(usize),
    Swap(usize, usize),
    Replace(usize, String),
    /// Keeps the key, replaces the value.
    Value(usize, String),
    Insert(usize, String),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let at = any::<usize>();
    prop_oneof![
        at.prop_map(Mutation::Delete),
        at.prop_map(Mutation::Duplicate),
        (at, any::<usize>()).prop_map(|(a, b)| Mutation::Swap(a, b)),
        (at, token()).prop_map(|(a, t)| Mutation::Replace(a, t)),
        (at, token()).prop_map(|(a, t)| Mutation::Value(a, t)),
        (at, token()).prop_map(|(a, t)| Mutation::Insert(a, t)),
    ]
}

fn mutate(text: &str, mutations: &[Mutation]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for m in mutations {
        let n = lines.len().max(1);
        match m {
            Mutation::Delete(i) if !lines.is_empty() => {
                lines.remove(i % n);
            }
            Mutation::Duplicate(i) if !lines.is_empty() => {
                let l = lines[i % n].clone();
                lines.insert(i % n, l);
            }
            Mutation::Swap(a, b) if !lines.is_empty() => lines.swap(a % n, b % n),
            Mutation::Replace(i, t) if !lines.is_empty() => lines[i % n] = t.clone(),
            Mutation::Value(i, t) if !lines.is_empty() => {
                let l = &mut lines[i % n];
                if let Some((k, _)) = l.split_once('=') {
                    *l = format!("{k}={t}");
                }
            }
            Mutation::Insert(i, t) => lines.insert(i % (lines.len() + 1), t.clone()),
            _ => {}
        }
    }
    lines.join("\n")
}

/// Whatever is read is a configuration whose text reads back to it.
fn check_total(text: &str) -> Result<(), TestCaseError> {
    if let Ok(config) = ModelConfig::from_cfg(text) {
        let written = config.to_cfg();
        let back = ModelConfig::from_cfg(&written);
        prop_assert_eq!(back.as_ref(), Ok(&config));
        prop_assert_eq!(back.unwrap().to_cfg(), written);
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let _ = ModelConfig::from_cfg_bytes(&bytes);
    }

    #[test]
    fn arbitrary_cfg_like_text_never_panics(
        parts in proptest::collection::vec(token(), 0..64),
        seps in proptest::collection::vec(prop_oneof![Just("\n"), Just("="), Just(" "), Just("\r\n")], 64),
    ) {
        let text: String = parts.iter().zip(&seps).flat_map(|(p, s)| [p.as_str(), s]).collect();
        let _ = ModelConfig::from_cfg(&text);
        check_total(&format!("[net]\nwidth=32\nheight=32\nchannels=3\n{text}"))?;
    }

    #[test]
    fn mutated_valid_configs_never_panic_and_read_back(
        which in 0..4usize,
        mutations in proptest::collection::vec(mutation(), 1..6),
    ) {
        let text = mutate(&corpus()[which], &mutations);
        check_total(&text)?;
    }
}

/// The fuzzer's seed of a generated detector is what the generator writes today; with
/// `ANCHORDIST_WRITE_SEEDS=1` the test rewrites it.
#[test]
fn fuzz_seed_of_the_detector_is_current() {
    let path = format!(
        "{}/fuzz/seeds/cfg_parser/detector_1280x384_k5.cfg",
        env!("CARGO_MANIFEST_DIR")
    );
    if std::env::var_os("ANCHORDIST_WRITE_SEEDS").is_some() {
        std::fs::write(&path, published_cfg()).unwrap();
    }
    let seed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        seed == published_cfg(),
        "{path} is stale: rerun with ANCHORDIST_WRITE_SEEDS=1"
    );
}
