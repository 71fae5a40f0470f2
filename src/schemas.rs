//! The versioned JSON documents the commands print and write. Each carries its `schema`
//! name; `docs/schemas.md` and the JSON Schema files in `docs/schemas/` say what every field
//! means, with its type and unit. A change that a reader of version 1 would misread gets a
//! new version.

use crate::detector::Detection;

/// Evaluation metrics: `eval --json`, `metrics.json`, `train`'s last line and each entry of
/// `repro`'s `results.json` ([`crate::eval::evaluate::EvalReport::to_json`]).
pub const METRICS: &str = "anchordist.metrics/2";

/// One image's detections: each line of `detect --json` ([`detections_json`]).
pub const DETECTIONS: &str = "anchordist.detections/2";

/// One speed measurement: `bench infer --json` and `bench train --json`.
pub const BENCH: &str = "anchordist.bench/1";

/// A detection with its class by name.
#[derive(serde::Serialize)]
struct NamedDetection<'a> {
    class: &'a str,
    #[serde(flatten)]
    detection: DetectionFields,
}

/// [`Detection`]'s fields but the class index.
#[derive(serde::Serialize)]
struct DetectionFields {
    score: f64,
    bbox: [f64; 4],
    distance: f64,
    distance_sigma: Option<f64>,
    position: [f64; 3],
}

/// The [`DETECTIONS`] document of `image`: its `detections`, each with its class named by
/// `class_name`.
pub fn detections_json<'a>(
    image: &str,
    detections: &[Detection],
    class_name: impl Fn(usize) -> &'a str,
) -> serde_json::Value {
    let detections: Vec<NamedDetection<'a>> = detections
        .iter()
        .map(|d| NamedDetection {
            class: class_name(d.class),
            detection: DetectionFields {
                score: d.score,
                bbox: d.bbox,
                distance: d.distance,
                distance_sigma: d.distance_sigma,
                position: d.position,
            },
        })
        .collect();
    serde_json::json!({
        "schema": DETECTIONS,
        "image": image,
        "detections": detections,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detections_name_their_class_and_keep_every_other_field() {
        let d = Detection {
            class: 1,
            score: 0.75,
            bbox: [1.0, 2.0, 3.0, 4.0],
            distance: 12.5,
            distance_sigma: Some(0.75),
            position: [0.5, 1.5, 12.0],
        };
        let v = detections_json("a.png", &[d], |c| ["Car", "Pedestrian"][c]);
        assert_eq!(
            v,
            serde_json::json!({"schema": "anchordist.detections/2", "image": "a.png",
                "detections": [{"class": "Pedestrian", "score": 0.75, "bbox": [1.0, 2.0, 3.0, 4.0],
                    "distance": 12.5, "distance_sigma": 0.75, "position": [0.5, 1.5, 12.0]}]})
        );
    }
}
