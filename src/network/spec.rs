//! What a network is made of: a list of layer specifications, and the builders of darknet19
//! with the anchor-distance head (docs/method.md §2) and of the darknet19 ImageNet classifier.

use crate::layers::reorg::ReorgKind;
use crate::layers::{
    Activation, ConvSpec, GlobalAvgPool, MaxPoolSpec, ReorgSpec, RouteSpec, Softmax,
};

pub use crate::layers::route::MAX_ROUTE_SOURCES;
pub use crate::layers::LayerSpec;

/// A layer specification and the name its parameters go by (`backbone.3`, `head.0`).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedLayer {
    /// Prefix of the layer's tensor names.
    pub name: String,
    /// What the layer is.
    pub spec: LayerSpec,
}

/// A whole network: its input channels, the multiple its input sides must be, and its
/// layers in order.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkSpec {
    /// Channels of the input image (3 for RGB).
    pub input_channels: usize,
    /// Input width and height must be multiples of this (32 for darknet19).
    pub input_multiple: usize,
    /// The layers.
    pub layers: Vec<NamedLayer>,
}

/// The detector's shape: width multiplier, predictors per cell, classes, passthrough.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorShape {
    /// Every layer's width is scaled by this (1, 1/2, 1/4 or 1/8).
    pub width_multiplier: f32,
    /// k, the predictors per grid cell.
    pub predictors: usize,
    /// C, the classes (0 for a single class).
    pub classes: usize,
    /// YOLOv2's passthrough: the stride-16 features, reorganised, concatenated before the
    /// third head convolution.
    pub passthrough: bool,
    /// Whether each predictor also outputs its distance's log-variance.
    pub distance_uncertainty: bool,
    /// Whether each predictor also outputs its object's 3D dimensions and orientation (the
    /// "3D projection" baseline, [`crate::head::projection`]).
    pub box_3d: bool,
}

/// Values per predictor before the class scores: 4 box terms, distance, objectness.
pub const BOX_DISTANCE_OBJECTNESS: usize = 6;

/// Values per predictor of a head with `box_3d`: three dimension offsets and the observation
/// angle's sine and cosine ([`crate::head::projection`]).
pub const BOX_3D_CHANNELS: usize = 5;

/// Channels of the detector head's output for k `predictors` of `classes` class scores:
/// `k (6 + C)` predictor values, then k distance log-variances with `distance_uncertainty`,
/// then `5 k` 3D-box values with `box_3d` ([`BOX_3D_CHANNELS`] per predictor). Each addition
/// comes after everything before it, so that a decoder of the shorter layout reads a longer
/// one unchanged.
pub fn head_output_channels(
    predictors: usize,
    classes: usize,
    distance_uncertainty: bool,
    box_3d: bool,
) -> usize {
    predictors
        * (BOX_DISTANCE_OBJECTNESS
            + classes
            + usize::from(distance_uncertainty)
            + BOX_3D_CHANNELS * usize::from(box_3d))
}

impl DetectorShape {
    /// The published network's shape: full width, k = 5, one class, no passthrough.
    pub fn published() -> Self {
        Self {
            width_multiplier: 1.0,
            predictors: 5,
            classes: 0,
            passthrough: false,
            distance_uncertainty: false,
            box_3d: false,
        }
    }

    /// Channels of the head's output ([`head_output_channels`]).
    pub fn output_channels(&self) -> usize {
        head_output_channels(
            self.predictors,
            self.classes,
            self.distance_uncertainty,
            self.box_3d,
        )
    }
}

/// `filters * multiplier`, rounded, at least 1.
pub fn scaled_width(filters: usize, multiplier: f32) -> usize {
    ((filters as f32 * multiplier).round() as usize).max(1)
}

/// darknet19's 18 convolutions and 5 max pools (its ImageNet classifier minus the last conv).
const DARKNET19: &[(usize, usize)] = &[
    // (filters, size); filters 0 marks a 2x2/2 max pool.
    (32, 3),
    (0, 2),
    (64, 3),
    (0, 2),
    (128, 3),
    (64, 1),
    (128, 3),
    (0, 2),
    (256, 3),
    (128, 1),
    (256, 3),
    (0, 2),
    (512, 3),
    (256, 1),
    (512, 3),
    (256, 1),
    (512, 3),
    (0, 2),
    (1024, 3),
    (512, 1),
    (1024, 3),
    (512, 1),
    (1024, 3),
];

/// Index in [`DARKNET19`] of the last stride-16 layer (the passthrough's source).
const STRIDE16_FEATURES: usize = 16;

fn conv(filters: usize, size: usize, batch_norm: bool, activation: Activation) -> LayerSpec {
    LayerSpec::Conv(ConvSpec::same(filters, size, batch_norm, activation))
}

fn leaky_bn_conv(filters: usize, size: usize) -> LayerSpec {
    conv(filters, size, true, Activation::Leaky)
}

/// The backbone's layers, named `backbone.{i}` by their conv index.
fn backbone(multiplier: f32) -> Vec<NamedLayer> {
    let mut convs = 0;
    DARKNET19
        .iter()
        .enumerate()
        .map(|(i, &(filters, size))| {
            if filters == 0 {
                NamedLayer {
                    name: format!("backbone.pool{i}"),
                    spec: LayerSpec::MaxPool(MaxPoolSpec { size, stride: 2 }),
                }
            } else {
                convs += 1;
                NamedLayer {
                    name: format!("backbone.{}", convs - 1),
                    spec: leaky_bn_conv(scaled_width(filters, multiplier), size),
                }
            }
        })
        .collect()
}

impl NetworkSpec {
    /// darknet19 and the anchor-distance head of docs/method.md §2: three conv3x3-1024 (batch norm,
    /// leaky) and a conv1x1 with bias and no activation giving [`head_output_channels`] channels;
    /// with `passthrough`, YOLOv2's route, conv1x1-64 and reorg of the stride-16 features,
    /// concatenated before the third head conv (Darknet's reorg, as in `yolov2-voc.cfg`).
    pub fn detector(shape: &DetectorShape) -> Self {
        let m = shape.width_multiplier;
        let mut layers = backbone(m);
        let head = |i: usize, spec| NamedLayer {
            name: format!("head.{i}"),
            spec,
        };
        layers.push(head(0, leaky_bn_conv(scaled_width(1024, m), 3)));
        layers.push(head(1, leaky_bn_conv(scaled_width(1024, m), 3)));
        if shape.passthrough {
            layers.push(NamedLayer {
                name: "passthrough.route".into(),
                spec: LayerSpec::Route(RouteSpec {
                    layers: vec![STRIDE16_FEATURES as isize],
                }),
            });
            layers.push(NamedLayer {
                name: "passthrough.conv".into(),
                spec: leaky_bn_conv(scaled_width(64, m), 1),
            });
            layers.push(NamedLayer {
                name: "passthrough.reorg".into(),
                spec: LayerSpec::Reorg(ReorgSpec {
                    stride: 2,
                    kind: ReorgKind::Darknet,
                }),
            });
            layers.push(NamedLayer {
                name: "passthrough.concat".into(),
                spec: LayerSpec::Route(RouteSpec {
                    layers: vec![-1, -4],
                }),
            });
        }
        layers.push(head(2, leaky_bn_conv(scaled_width(1024, m), 3)));
        layers.push(head(
            3,
            conv(shape.output_channels(), 1, false, Activation::Linear),
        ));
        Self {
            input_channels: 3,
            input_multiple: 32,
            layers,
        }
    }

    /// darknet19's ImageNet classifier (`darknet19.cfg`): the backbone, a conv1x1 with bias
    /// to `classes` channels, global average pool, softmax.
    pub fn darknet19_classifier(classes: usize, width_multiplier: f32) -> Self {
        let mut layers = backbone(width_multiplier);
        layers.push(NamedLayer {
            name: "classifier".into(),
            spec: conv(classes, 1, false, Activation::Linear),
        });
        layers.push(NamedLayer {
            name: "classifier.avgpool".into(),
            spec: LayerSpec::GlobalAvgPool(GlobalAvgPool),
        });
        layers.push(NamedLayer {
            name: "classifier.softmax".into(),
            spec: LayerSpec::Softmax(Softmax),
        });
        Self {
            input_channels: 3,
            input_multiple: 32,
            layers,
        }
    }
}
