//! A model as a standard ONNX graph (opset 17), for ONNX Runtime, TensorRT and other engines.
//!
//! The graph takes one static input, `input`, `[1, channels, height, width]` at the model's
//! input size: planar RGB in [0, 1], the image resized as [`crate::data::resize`] does. It
//! gives one output, `pred`: the network's last layer before any decoding, `[1, k (6 + C),
//! height / 32, width / 32]` for a detector, where predictor `p` of grid cell `(i, j)` holds
//! `[tx, ty, tw, th, td, to, class logits...]` in channels `p (6 + C) + t`, followed, for a
//! head with `distance_uncertainty`, by k more channels: predictor `p`'s distance
//! log-variance in channel `k (6 + C) + p` (see [`crate::head::decode`]), and for a head with
//! `box_3d` by `5 k` more: predictor `p`'s dimensions and orientation
//! ([`crate::head::projection`]). The model's
//! configuration and what decoding needs (prior boxes, distance priors, classes, the
//! canonical camera, the log-variance channels) go into the file's metadata
//! (`anchordist.config`, `anchordist.head`).
//!
//! Layers map one to one: batch norm folded into each convolution (`Conv` with bias, as
//! inference runs it), leaky ReLU as `LeakyRelu`, Darknet's max pool as `MaxPool` with its
//! asymmetric padding, route as `Concat`, reorg as `Reshape`, `Transpose`, `Reshape` (both
//! semantics of [`kernels::reorg`]), global average pool and softmax as themselves.

use std::path::Path;

use kernels::batch_norm::fold_into_conv;
use kernels::pool::PoolGeometry;
use kernels::reorg::ReorgKind;
use weights_format::onnx::{Attribute, Graph, Node, Tensor, ValueInfo};

use crate::config::HeadConfig;
use crate::data::kitti::ObjectClass;
use crate::layers::ConvBlock;
use crate::model::Model;
use crate::network::Layer;
use crate::tensor::{Shape, ShapeError};

/// The opset of the default domain the graph uses.
pub const OPSET: i64 = 17;

/// The graph's input.
pub const INPUT: &str = "input";

/// The graph's output.
pub const OUTPUT: &str = "pred";

/// Why a model cannot be exported.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OnnxError {
    /// The network does not run at the model's input size.
    #[error("the model does not run at its input size: {0}")]
    Shape(#[from] ShapeError),
    /// Writing the file failed.
    #[error("writing {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// What failed.
        error: std::io::Error,
    },
}

/// The ONNX graph of `model` at its configured input size, with its metadata.
pub fn to_onnx(model: &Model) -> Result<weights_format::onnx::Model, OnnxError> {
    let config = &model.config;
    let input: Shape = [1, config.channels, config.height, config.width];
    let network = &model.network;
    let shapes = network.output_shapes(input)?;
    let layers = network.layers();
    let names: Vec<String> = (0..layers.len())
        .map(|i| {
            if i + 1 == layers.len() {
                OUTPUT.to_string()
            } else {
                format!("{}.out", network.spec().layers[i].name)
            }
        })
        .collect();
    let mut graph = Graph {
        name: "anchordist".into(),
        inputs: vec![ValueInfo::float(INPUT, &dims(input))],
        outputs: vec![ValueInfo::float(OUTPUT, &dims(shapes[shapes.len() - 1]))],
        ..Graph::default()
    };
    for (i, layer) in layers.iter().enumerate() {
        let name = &network.spec().layers[i].name;
        let (x, x_shape) = match i {
            0 => (INPUT, input),
            _ => (names[i - 1].as_str(), shapes[i - 1]),
        };
        let y = names[i].as_str();
        match layer {
            Layer::Conv(block) => conv(&mut graph, name, block, x, y),
            Layer::MaxPool(p) => {
                let g = PoolGeometry::darknet(x_shape[2], x_shape[3], p.size, p.stride);
                let (before, after) = ((g.pad / 2) as i64, (g.pad - g.pad / 2) as i64);
                graph.nodes.push(
                    Node::new("MaxPool", name, &[x], &[y])
                        .with(Attribute::ints("kernel_shape", &[p.size as i64; 2]))
                        .with(Attribute::ints("strides", &[p.stride as i64; 2]))
                        .with(Attribute::ints("pads", &[before, before, after, after])),
                );
            }
            Layer::Reorg(r) => {
                let [_, c, h, w] = x_shape;
                let (split, perm) = reorg_as_transpose(r.kind, c, h, w, r.stride);
                let (split_name, joined_name) = (format!("{name}.split"), format!("{name}.joined"));
                let (split_y, permuted) = (format!("{name}.blocks"), format!("{name}.permuted"));
                graph.initializers.push(Tensor::int64s(&split_name, &split));
                graph
                    .initializers
                    .push(Tensor::int64s(&joined_name, &dims(shapes[i])));
                graph.nodes.push(Node::new(
                    "Reshape",
                    &split_y,
                    &[x, &split_name],
                    &[&split_y],
                ));
                graph.nodes.push(
                    Node::new("Transpose", &permuted, &[&split_y], &[&permuted])
                        .with(Attribute::ints("perm", &perm)),
                );
                graph
                    .nodes
                    .push(Node::new("Reshape", name, &[&permuted, &joined_name], &[y]));
            }
            Layer::Route(r) => {
                let sources: Vec<&str> = r.sources.iter().map(|&s| names[s].as_str()).collect();
                let node = match sources.len() {
                    1 => Node::new("Identity", name, &sources, &[y]),
                    _ => Node::new("Concat", name, &sources, &[y]).with(Attribute::int("axis", 1)),
                };
                graph.nodes.push(node);
            }
            Layer::GlobalAvgPool(_) => {
                graph
                    .nodes
                    .push(Node::new("GlobalAveragePool", name, &[x], &[y]))
            }
            Layer::Softmax(_) => graph
                .nodes
                .push(Node::new("Softmax", name, &[x], &[y]).with(Attribute::int("axis", 1))),
        }
    }
    let mut onnx = weights_format::onnx::Model::new(graph, OPSET);
    onnx.producer_name = "anchordist".into();
    onnx.producer_version = env!("CARGO_PKG_VERSION").into();
    onnx.doc_string = format!(
        "input: [1, {}, {}, {}] planar RGB in [0, 1]; pred: the network's raw output{}",
        config.channels,
        config.height,
        config.width,
        if config.head.is_some() {
            ", channel p (6 + C) + t of predictor p holding [tx, ty, tw, th, td, to, class \
             logits...][t], then with distance uncertainty channel k (6 + C) + p its distance \
             log-variance"
        } else {
            ""
        }
    );
    onnx.metadata
        .push(("anchordist.config".into(), config.to_cfg()));
    if let Some(head) = &config.head {
        onnx.metadata
            .push(("anchordist.head".into(), head_json(head).to_string()));
    }
    Ok(onnx)
}

/// [`to_onnx`], written to `path` atomically.
pub fn export(model: &Model, path: &Path) -> Result<(), OnnxError> {
    to_onnx(model)?.save(path).map_err(|error| OnnxError::Io {
        path: path.display().to_string(),
        error,
    })
}

fn dims(shape: Shape) -> [i64; 4] {
    shape.map(|d| d as i64)
}

/// A convolution block as `Conv` (batch norm folded into its weights and bias) and, for the
/// leaky ReLU, `LeakyRelu`.
fn conv(graph: &mut Graph, name: &str, block: &ConvBlock, x: &str, y: &str) {
    let c = &block.conv;
    let mut weights = c.weights.clone();
    let mut bias = c.bias.clone().unwrap_or_else(|| vec![0.0; c.filters]);
    if let Some(bn) = &block.batch_norm {
        fold_into_conv(
            &mut weights,
            &mut bias,
            &bn.params(),
            &bn.running_mean,
            &bn.running_var,
        );
    }
    let (w_name, b_name) = (format!("{name}.weight"), format!("{name}.bias"));
    let w_dims = [c.filters, c.channels, c.size, c.size].map(|d| d as i64);
    graph
        .initializers
        .push(Tensor::float(&w_name, &w_dims, weights));
    graph
        .initializers
        .push(Tensor::float(&b_name, &[c.filters as i64], bias));
    let slope = block.activation.leaky_slope();
    let conv_y = match slope {
        Some(_) => format!("{name}.conv"),
        None => y.to_string(),
    };
    let pad = c.pad as i64;
    graph.nodes.push(
        Node::new(
            "Conv",
            &format!("{name}.conv"),
            &[x, &w_name, &b_name],
            &[&conv_y],
        )
        .with(Attribute::ints("kernel_shape", &[c.size as i64; 2]))
        .with(Attribute::ints("strides", &[c.stride as i64; 2]))
        .with(Attribute::ints("pads", &[pad; 4])),
    );
    if let Some(alpha) = slope {
        graph.nodes.push(
            Node::new("LeakyRelu", &format!("{name}.leaky"), &[&conv_y], &[y])
                .with(Attribute::float("alpha", alpha)),
        );
    }
}

/// The reorg of a `[1, c, h, w]` input as a reshape to the returned shape and a transpose by
/// the returned permutation (a reshape to the output shape follows).
///
/// Darknet's `reorg_cpu` reads the input's memory as `[c / s^2, h s, w s]`, that is
/// `[c2, j, dy, i, dx]` with `h2 = j s + dy` and `w2 = i s + dx`, and writes output element
/// `[k, j, i]` of a `[c, h, w]` view with `k = (dy s + dx) (c / s^2) + c2`: the transpose
/// `[dy, dx, c2, j, i]`. Space-to-depth splits `[c, h / s, dy, w / s, dx]` and gathers
/// channel `c s^2 + dy s + dx`: the transpose `[c, dy, dx, y, x]`.
fn reorg_as_transpose(
    kind: ReorgKind,
    c: usize,
    h: usize,
    w: usize,
    s: usize,
) -> ([i64; 6], [i64; 6]) {
    let [c, h, w, s] = [c, h, w, s].map(|v| v as i64);
    match kind {
        ReorgKind::Darknet => ([1, c / (s * s), h, s, w, s], [0, 3, 5, 1, 2, 4]),
        ReorgKind::SpaceToDepth => ([1, c, h / s, s, w / s, s], [0, 1, 3, 5, 2, 4]),
    }
}

/// What decoding `pred` needs, for a consumer of the ONNX file (`examples/onnx/decode.py`).
fn head_json(head: &HeadConfig) -> serde_json::Value {
    let predictors = head.predictors();
    let mut json = serde_json::json!({
        "layout": "pred[0, p * values_per_predictor + t, i, j] for predictor p of grid cell \
                   (row i, column j); t: 0 tx, 1 ty, 2 tw, 3 th, 4 td, 5 to, 6.. class logits; \
                   pred[0, log_variance_channels[p], i, j]: its distance log-variance",
        "predictors": predictors,
        "values_per_predictor": head.values_per_predictor(),
        "log_variance_channels": (0..predictors)
            .filter_map(|p| head.log_variance_channel(p))
            .collect::<Vec<_>>(),
        "classes": head.classes,
        "class_heights": head.classes.iter().map(|c| {
            ObjectClass::parse(c).unwrap_or(ObjectClass::Car).mean_height()
        }).collect::<Vec<_>>(),
        "prior_boxes": head.prior_boxes,
        "distance_priors": (0..predictors).map(|p| head.distance_prior_of(p)).collect::<Vec<_>>(),
        "reference_focal": head.reference_focal,
        "distance_to": match head.distance_to {
            crate::data::geometry::DistanceTo::BottomCentre => "bottom",
            crate::data::geometry::DistanceTo::Centre => "centre",
        },
    });
    // Only a 3D-box head's metadata has these keys, so that every other head's is unchanged.
    if let Some(box_3d) = &head.box_3d {
        json["box_3d_layout"] = "pred[0, box_3d_channels[p] + m, i, j]: m 0..3 ln(height, \
                                width, length / the class's mean_dimensions), 3 sin(alpha), 4 \
                                cos(alpha), alpha the yaw seen along the ray through the box \
                                centre; the distance is fitted from them, td is unused"
            .into();
        json["box_3d_channels"] = (0..predictors)
            .filter_map(|p| head.box_3d_channel(p))
            .collect::<Vec<_>>()
            .into();
        json["mean_dimensions"] = serde_json::json!(box_3d.mean_dimensions);
    }
    json
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reshape (row-major, so only the index arithmetic changes) and transpose of a flat
    /// `[1, c, h, w]` buffer, as an ONNX runtime runs them.
    fn reshape_transpose(x: &[f32], split: [i64; 6], perm: [i64; 6]) -> Vec<f32> {
        let split = split.map(|d| d as usize);
        let perm = perm.map(|p| p as usize);
        let out_dims = perm.map(|p| split[p]);
        let mut strides = [1usize; 6];
        for a in (0..5).rev() {
            strides[a] = strides[a + 1] * split[a + 1];
        }
        let mut y = Vec::with_capacity(x.len());
        let mut index = [0usize; 6];
        for _ in 0..x.len() {
            let source: usize = (0..6).map(|a| index[a] * strides[perm[a]]).sum();
            y.push(x[source]);
            for a in (0..6).rev() {
                index[a] += 1;
                if index[a] < out_dims[a] {
                    break;
                }
                index[a] = 0;
            }
        }
        y
    }

    /// The metadata of a head without 3D boxes has none of their keys; one with them names
    /// each predictor's first 3D-box channel and the mean dimensions.
    #[test]
    fn head_metadata_names_the_3d_box_channels_only_when_there_are_some() {
        let head = HeadConfig {
            format: crate::anchors::DistanceFormat::Normal,
            anchor_distances: vec![10.0, 30.0],
            prior_boxes: vec![[0.3, 0.4], [0.1, 0.15]],
            classes: vec!["Car".into(), "Van".into()],
            assignment: crate::config::Assignment::BoxIou,
            distance_prior: crate::config::DistancePrior::NoPrior,
            distance_to: crate::data::geometry::DistanceTo::BottomCentre,
            reference_focal: None,
            distance_uncertainty: false,
            box_3d: None,
        };
        let plain = head_json(&head);
        for key in ["box_3d_layout", "box_3d_channels", "mean_dimensions"] {
            assert!(plain.get(key).is_none(), "{key}");
        }
        let with = HeadConfig {
            box_3d: Some(crate::config::Box3d {
                mean_dimensions: vec![[1.5, 1.6, 3.9], [2.0, 1.9, 5.0]],
            }),
            ..head
        };
        let json = head_json(&with);
        // Two blocks of 6 + 2 values, then 5 per predictor.
        assert_eq!(json["box_3d_channels"], serde_json::json!([16, 21]));
        assert_eq!(json["mean_dimensions"][1][2], 5.0);
        assert_eq!(
            serde_json::Value::Object(
                json.as_object()
                    .unwrap()
                    .iter()
                    .filter(|(k, _)| !k.contains("3d") && *k != "mean_dimensions")
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect()
            ),
            plain
        );
    }

    #[test]
    fn reorg_as_reshape_and_transpose_is_the_kernels_permutation() {
        for kind in [ReorgKind::Darknet, ReorgKind::SpaceToDepth] {
            for (c, h, w, s) in [(4, 2, 2, 2), (8, 4, 6, 2), (18, 6, 3, 3), (64, 26, 8, 2)] {
                let x: Vec<f32> = (0..c * h * w).map(|v| v as f32).collect();
                let mut want = vec![0.0; x.len()];
                let src = kernels::reorg::source_indices(kind, 1, c, h, w, s);
                kernels::reorg::forward(&src, &x, &mut want);
                let (split, perm) = reorg_as_transpose(kind, c, h, w, s);
                assert_eq!(
                    reshape_transpose(&x, split, perm),
                    want,
                    "{kind:?} c {c} h {h} w {w} s {s}"
                );
            }
        }
    }
}
