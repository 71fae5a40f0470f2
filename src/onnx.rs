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
//! Layers map one to one, each kind exporting itself ([`crate::layers::LayerOps::export_onnx`]):
//! batch norm folded into each convolution (`Conv` with bias, as inference runs it), leaky
//! ReLU as `LeakyRelu`, Darknet's max pool as `MaxPool` with its asymmetric padding, route as
//! `Concat`, reorg as `Reshape`, `Transpose`, `Reshape` (both semantics of
//! [`anchordist_kernels::reorg`]), global average pool and softmax as themselves.

use std::path::Path;

use anchordist_weights::onnx::{Graph, ValueInfo};

use crate::boxes::ObjectClass;
use crate::config::HeadConfig;
use crate::layers::{Earlier, OnnxContext};
use crate::model::Model;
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
    /// A layer has no ONNX form.
    #[error("layer {index} ({name}) cannot be exported: {problem}")]
    Layer {
        /// Its position.
        index: usize,
        /// Its name.
        name: String,
        /// Why not.
        problem: String,
    },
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
pub fn to_onnx(model: &Model) -> Result<anchordist_weights::onnx::Model, OnnxError> {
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
    let input_name = INPUT.to_string();
    for (i, layer) in layers.iter().enumerate() {
        let name = &network.spec().layers[i].name;
        let context = OnnxContext {
            graph: &mut graph,
            name,
            values: Earlier::new(&input_name, &names[..i]),
            shapes: Earlier::new(&input, &shapes[..i]),
            output: &names[i],
            output_shape: shapes[i],
        };
        layer
            .export_onnx(context)
            .map_err(|problem| OnnxError::Layer {
                index: i,
                name: name.clone(),
                problem,
            })?;
    }
    let mut onnx = anchordist_weights::onnx::Model::new(graph, OPSET);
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
            crate::camera::DistanceTo::BottomCentre => "bottom",
            crate::camera::DistanceTo::Centre => "centre",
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
            distance_to: crate::camera::DistanceTo::BottomCentre,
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
}
