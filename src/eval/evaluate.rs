//! Evaluation of a detector's outputs against a batch's targets under both protocols,
//! accumulated image by image.

use std::collections::BTreeMap;

use super::calibration::{
    calibration, score_calibration, CalibrationReport, DistanceSample, ScoreCalibration,
};
use super::geometric::GeometricBaseline;
use super::metrics::{
    binned_errors, depth_metrics, detection_metrics, BinErrors, DepthMetrics, DISTANCE_BIN_EDGES,
};
use super::protocol::{
    associate, cell_of, match_detections, Difficulty, EvalIgnore, EvalObject, EvalPrediction,
};
use super::svr::{self, SvrModel};
use crate::camera::Mount;
use crate::data::loader::ImageTargets;
use crate::head::ciou::CentreBox;
use crate::head::decode::{decode_image, Prediction};
use crate::head::projection::place;
use crate::head::HeadConfig;
use crate::tensor::Tensor;

/// Every baseline's report key and table label, in table order: the geometric ones, then the
/// SVR and the 3D-projection network (each present in a report only when the evaluator had
/// one).
pub fn baselines() -> impl Iterator<Item = (&'static str, &'static str)> {
    GeometricBaseline::ALL
        .iter()
        .map(|b| (b.key(), b.label()))
        .chain([(svr::KEY, svr::LABEL), (PROJECTION_KEY, PROJECTION_LABEL)])
}

/// The report key of the 3D-projection baseline ([`Evaluator::add_projection_image`]).
pub const PROJECTION_KEY: &str = "3d_proj";

/// Its table label: a network of its own, evaluated as the model is (association protocol),
/// not from the true boxes.
pub const PROJECTION_LABEL: &str = "3D proj (network)";

/// Scores above which decoded predictors enter the AP computation.
pub const AP_MIN_SCORE: f64 = 0.01;

/// The detection protocol's matching IoU for precision, recall, the depth metrics of matched
/// detections and the AP figures labelled `iou50` (PASCAL VOC's, and KITTI's for pedestrians
/// and cyclists).
pub const MATCH_IOU: f64 = 0.5;

/// The stricter matching IoU of the AP figures labelled `iou70`: KITTI's for cars.
pub const STRICT_MATCH_IOU: f64 = 0.7;

/// The detection protocol's figures for one KITTI difficulty level, each AP labelled with its
/// definition (all-point or 40 recall points) and matching IoU.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LevelReport {
    /// Objects of the level, found or missed.
    pub objects: usize,
    /// Precision at IoU 0.5 of the detections scoring at least the operating threshold.
    pub precision: f64,
    /// Recall at IoU 0.5 of the detections scoring at least the operating threshold.
    pub recall: f64,
    /// All-point interpolated AP at IoU 0.5 ([`ap_all_points`](super::metrics::DetectionMetrics::ap_all_points)).
    pub ap_all_points_iou50: f64,
    /// AP over 40 recall points at IoU 0.5 ([`ap_r40`](super::metrics::DetectionMetrics::ap_r40)).
    pub ap_r40_iou50: f64,
    /// AP over 40 recall points at IoU 0.7, KITTI's figure for cars.
    pub ap_r40_iou70: f64,
    /// Depth metrics of the detections matched at IoU 0.5 scoring at least the operating
    /// threshold.
    pub depth: DepthMetrics,
}

/// What an evaluation reports. Written as JSON by [`EvalReport::to_json`], which adds the
/// schema.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct EvalReport {
    /// Images evaluated.
    pub images: usize,
    /// Detections scoring at least this count for precision, recall and the depth metrics of
    /// the detection protocol.
    pub score_threshold: f64,
    /// Association protocol: every ground-truth object with its cell's best predictor.
    pub association: DepthMetrics,
    /// Detection protocol per KITTI difficulty (by [`Difficulty::name`]).
    pub detection: BTreeMap<String, LevelReport>,
    /// The baselines (by the keys of [`baselines`]) on the same ground-truth objects as the
    /// association protocol, from their true 2D boxes.
    pub baselines: BTreeMap<String, DepthMetrics>,
    /// x and z errors in bins of true depth ([`DISTANCE_BIN_EDGES`]): `model` (association
    /// protocol) and each baseline.
    pub bins: BTreeMap<String, Vec<BinErrors>>,
    /// The calibration of the predicted distance sigmas over the detections that score at
    /// least the operating threshold matched at IoU 0.5 to objects of any difficulty level;
    /// `None` for a model without sigmas.
    pub calibration: Option<CalibrationReport>,
    /// How well the detection scores say how likely each detection is true, over every
    /// detection counted for AP (score above 0.01) matched at IoU 0.5 to objects of any level.
    pub score_calibration: Option<ScoreCalibration>,
    /// The `(score, true)` detections [`EvalReport::score_calibration`] is made of.
    #[serde(skip)]
    pub scored_detections: Vec<(f64, bool)>,
    /// The detections [`EvalReport::calibration`] is made of (what
    /// [`super::calibration::log_variance_offsets`] fits).
    #[serde(skip)]
    pub distance_samples: Vec<DistanceSample>,
    /// Every associated object (for figures).
    #[serde(skip)]
    pub association_estimates: Vec<Estimate>,
    /// Every object a baseline had an answer for, by baseline key.
    #[serde(skip)]
    pub baseline_estimates: BTreeMap<String, Vec<Estimate>>,
}

/// A metrics document: the report under the `schema` [`crate::schemas::METRICS`] with the
/// network's frames per second, if measured.
#[derive(serde::Serialize)]
struct MetricsDocument<'a> {
    schema: &'static str,
    fps: Option<f64>,
    #[serde(flatten)]
    report: &'a EvalReport,
}

impl EvalReport {
    /// The report as the metrics document every command writes (`eval --json`,
    /// `metrics.json`, `train`'s last line), with `fps` when the network was timed.
    pub fn to_json(&self, fps: Option<f64>) -> serde_json::Value {
        serde_json::to_value(MetricsDocument {
            schema: crate::schemas::METRICS,
            fps,
            report: self,
        })
        .expect("plain numbers and strings")
    }
}

/// One ground-truth object and an estimate of its 3D centre (camera coordinates, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Which image, counting from 0 in the order added.
    pub image: usize,
    /// The true centre.
    pub truth: [f64; 3],
    /// The estimated centre.
    pub estimate: [f64; 3],
    /// The estimate's predicted distance sigma over its distance, if the method gives one.
    pub relative_sigma: Option<f64>,
}

fn depth_metrics_of(estimates: &[Estimate]) -> DepthMetrics {
    depth_metrics(estimates.iter().map(|e| (e.truth[2], e.estimate[2])))
}

fn bins_of(estimates: &[Estimate]) -> Vec<BinErrors> {
    binned_errors(
        estimates.iter().map(|e| (e.truth, e.estimate)),
        &DISTANCE_BIN_EDGES,
    )
}

/// Accumulates evaluations over images.
#[derive(Debug, Clone)]
pub struct Evaluator {
    /// Detections of at least this score count for precision and recall.
    pub operating_threshold: f64,
    /// Same-class boxes overlapping more than this are suppressed.
    pub nms_iou: f64,
    /// The camera's mount for the inverse-perspective baseline where a frame's calibration
    /// does not say ([`crate::data::kitti::Calib::mount`]): KITTI's by default.
    pub mount: Mount,
    /// The SVR baseline to evaluate beside the geometric ones, on the objects of its classes.
    pub svr: Option<SvrModel>,
    images: usize,
    association: Vec<Estimate>,
    baselines: BTreeMap<GeometricBaseline, Vec<Estimate>>,
    svr_estimates: Vec<Estimate>,
    projection_estimates: Option<Vec<Estimate>>,
    distance_samples: Vec<DistanceSample>,
    levels: BTreeMap<Difficulty, LevelTally>,
}

/// What the detection protocol gathers for one difficulty level.
#[derive(Debug, Clone, Default)]
struct LevelTally {
    /// `(score, true positive)` of every counted detection, matched at [`MATCH_IOU`].
    scored: Vec<(f64, bool)>,
    /// Objects of the level.
    objects: usize,
    /// `(score, true positive)` of every counted detection, matched at [`STRICT_MATCH_IOU`].
    strict_scored: Vec<(f64, bool)>,
    /// `(true, estimated)` depths of matches at the operating threshold.
    depths: Vec<(f64, f64)>,
}

impl Default for Evaluator {
    fn default() -> Self {
        Self {
            operating_threshold: 0.5,
            nms_iou: 0.45,
            mount: Mount::KITTI,
            svr: None,
            images: 0,
            association: Vec::new(),
            baselines: BTreeMap::new(),
            svr_estimates: Vec::new(),
            projection_estimates: None,
            distance_samples: Vec::new(),
            levels: BTreeMap::new(),
        }
    }
}

impl Evaluator {
    /// `pred` for the protocols, placed with the input's camera; `None` when it cannot be
    /// placed ([`place`]).
    fn to_eval(
        pred: &Prediction,
        head: &HeadConfig,
        targets: &ImageTargets,
        input: (usize, usize),
    ) -> Option<EvalPrediction> {
        let size = (input.0 as f64, input.1 as f64);
        let placed = place(pred, head, &targets.intrinsics, size)?;
        Some(EvalPrediction {
            cell: pred.cell,
            bbox: pred.bbox,
            centre: placed.centre,
            score: pred.score,
        })
    }

    /// The ground-truth objects of `targets` as the protocols take them.
    fn objects_of(targets: &ImageTargets, input: (usize, usize)) -> Vec<EvalObject> {
        let scale_to_original = targets.original_size.1 as f64 / input.1 as f64;
        targets
            .objects
            .iter()
            .map(|t| {
                let height_px = (t.bbox.bottom - t.bbox.top) as f64 * scale_to_original;
                let location = t.location.map(f64::from);
                EvalObject {
                    bbox: CentreBox::from_edges(&t.bbox_normalised),
                    centre: [
                        location[0],
                        location[1] - t.dimensions.height as f64 / 2.0,
                        location[2],
                    ],
                    difficulty: Difficulty::of(height_px, t.occluded, t.truncated as f64),
                }
            })
            .collect()
    }

    /// The association protocol's estimate of each of `objects` from image `b` of `y`, as
    /// image number `image`: every predictor of the cells holding an object (the only ones it
    /// looks at), unthresholded, those that can be placed.
    fn associated(
        y: &Tensor,
        b: usize,
        head: &HeadConfig,
        targets: &ImageTargets,
        input: (usize, usize),
        objects: &[EvalObject],
        image: usize,
    ) -> Vec<Estimate> {
        let grid = (y.h(), y.w());
        let mut cells: Vec<[usize; 2]> = objects.iter().map(|o| cell_of(&o.bbox, grid)).collect();
        cells.sort_unstable();
        cells.dedup();
        let (raw, all): (Vec<Prediction>, Vec<EvalPrediction>) = cells
            .iter()
            .flat_map(|&[i, j]| {
                (0..head.predictors())
                    .map(move |p| crate::head::decode::decode_one(y, head, b, i, j, p))
            })
            .filter_map(|pred| Some((pred, Self::to_eval(&pred, head, targets, input)?)))
            .unzip();
        associate(objects, &all, grid)
            .into_iter()
            .map(|(o, p)| Estimate {
                image,
                truth: objects[o].centre,
                estimate: all[p].centre,
                relative_sigma: raw[p].distance_sigma.map(|s| s / raw[p].distance),
            })
            .collect()
    }

    /// Adds the 3D-projection baseline's output for the image [`Evaluator::add_image`] added
    /// last: image `b` of `y`, the output of a network whose `head` has 3D boxes, on the same
    /// input. Its estimates are the association protocol's, as the model's are.
    pub fn add_projection_image(
        &mut self,
        y: &Tensor,
        b: usize,
        head: &HeadConfig,
        targets: &ImageTargets,
        input: (usize, usize),
    ) {
        let image = self.images.saturating_sub(1);
        let objects = Self::objects_of(targets, input);
        let associated = Self::associated(y, b, head, targets, input, &objects, image);
        self.projection_estimates
            .get_or_insert_with(Vec::new)
            .extend(associated);
    }

    /// Adds image `b` of the network output `y` with its targets.
    pub fn add_image(
        &mut self,
        y: &Tensor,
        b: usize,
        head: &HeadConfig,
        targets: &ImageTargets,
        input: (usize, usize),
    ) {
        let image = self.images;
        self.images += 1;
        let objects = Self::objects_of(targets, input);
        let associated = Self::associated(y, b, head, targets, input, &objects, image);
        self.association.extend(associated);
        for baseline in GeometricBaseline::ALL {
            let estimates = self.baselines.entry(baseline).or_default();
            for (t, object) in targets.objects.iter().zip(&objects) {
                let class_height = t.class.mean_height();
                if let Some(estimate) = baseline.centre(
                    &targets.intrinsics,
                    &t.bbox,
                    &targets.mount.unwrap_or(self.mount),
                    class_height,
                ) {
                    estimates.push(Estimate {
                        image,
                        truth: object.centre,
                        estimate,
                        relative_sigma: None,
                    });
                }
            }
        }
        if let Some(svr) = &self.svr {
            for (t, object) in targets.objects.iter().zip(&objects) {
                if !svr.estimates(t.class) {
                    continue;
                }
                if let Some(estimate) = svr.centre(&targets.intrinsics, &t.bbox) {
                    self.svr_estimates.push(Estimate {
                        image,
                        truth: object.centre,
                        estimate,
                        relative_sigma: None,
                    });
                }
            }
        }
        // Detection: thresholded for AP, suppressed, matched per level.
        let (decoded, detections): (Vec<Prediction>, Vec<EvalPrediction>) =
            decode_image(y, head, b, AP_MIN_SCORE, self.nms_iou)
                .into_iter()
                .filter_map(|p| Some((p, Self::to_eval(&p, head, targets, input)?)))
                .unzip();
        let scale = head.distance_scale(targets.intrinsics.fy / input.1 as f64);
        let ignore: Vec<EvalIgnore> = targets
            .ignore_normalised
            .iter()
            .map(|r| EvalIgnore {
                bbox: CentreBox::from_edges(&r.bbox),
                kind: r.kind,
            })
            .collect();
        let image_height_px = targets.original_size.1 as f64;
        for level in Difficulty::ALL {
            let matching =
                |iou| match_detections(&objects, &detections, &ignore, level, iou, image_height_px);
            let strict = matching(STRICT_MATCH_IOU);
            let m = matching(MATCH_IOU);
            let tally = self.levels.entry(level).or_default();
            tally.strict_scored.extend(strict.scored);
            tally.scored.extend(m.scored);
            tally.objects += m.objects;
            for (o, d) in m.matches {
                if detections[d].score < self.operating_threshold {
                    continue;
                }
                tally
                    .depths
                    .push((objects[o].centre[2], detections[d].centre[2]));
                // Calibration over what a robot gets: the detections it would act on,
                // matched to the objects of every level.
                if let (Difficulty::Hard, Some(sigma)) = (level, decoded[d].distance_sigma) {
                    self.distance_samples.push(DistanceSample {
                        predictor: decoded[d].cell[2],
                        truth: targets.objects[o].distance as f64,
                        predicted: decoded[d].distance / scale,
                        sigma: sigma / scale,
                    });
                }
            }
        }
    }

    /// The report over every image added.
    pub fn report(&self) -> EvalReport {
        let mut baseline_estimates: BTreeMap<String, Vec<Estimate>> = self
            .baselines
            .iter()
            .map(|(b, e)| (b.key().to_string(), e.clone()))
            .collect();
        if self.svr.is_some() {
            baseline_estimates.insert(svr::KEY.into(), self.svr_estimates.clone());
        }
        if let Some(estimates) = &self.projection_estimates {
            baseline_estimates.insert(PROJECTION_KEY.into(), estimates.clone());
        }
        let mut bins: BTreeMap<String, Vec<BinErrors>> = baseline_estimates
            .iter()
            .map(|(k, e)| (k.clone(), bins_of(e)))
            .collect();
        bins.insert("model".into(), bins_of(&self.association));
        EvalReport {
            images: self.images,
            score_threshold: self.operating_threshold,
            association: depth_metrics_of(&self.association),
            baselines: baseline_estimates
                .iter()
                .map(|(k, e)| (k.clone(), depth_metrics_of(e)))
                .collect(),
            bins,
            detection: self
                .levels
                .iter()
                .map(|(level, t)| {
                    let loose =
                        detection_metrics(t.scored.clone(), t.objects, self.operating_threshold);
                    let strict = detection_metrics(
                        t.strict_scored.clone(),
                        t.objects,
                        self.operating_threshold,
                    );
                    let report = LevelReport {
                        objects: loose.objects,
                        precision: loose.precision,
                        recall: loose.recall,
                        ap_all_points_iou50: loose.ap_all_points,
                        ap_r40_iou50: loose.ap_r40,
                        ap_r40_iou70: strict.ap_r40,
                        depth: depth_metrics(t.depths.iter().copied()),
                    };
                    (level.name().to_string(), report)
                })
                .collect(),
            calibration: calibration(&self.distance_samples),
            score_calibration: self
                .levels
                .get(&Difficulty::Hard)
                .and_then(|t| score_calibration(&t.scored)),
            scored_detections: self
                .levels
                .get(&Difficulty::Hard)
                .map(|t| t.scored.clone())
                .unwrap_or_default(),
            distance_samples: self.distance_samples.clone(),
            association_estimates: self.association.clone(),
            baseline_estimates,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anchors::DistanceFormat;
    use crate::boxes::{BBox, Dimensions, ObjectClass};
    use crate::camera::{object_distance, DistanceTo, Intrinsics};
    use crate::config::{Assignment, DistancePrior};
    use crate::data::loader::Target;
    use crate::head::loss::assign;
    use crate::head::loss::GroundTruth;

    fn logit(p: f64) -> f32 {
        (p / (1.0 - p)).ln() as f32
    }

    /// Two cars 12 m and 28 m away, and a network output whose assigned predictor decodes
    /// exactly to each (every other predictor to background); with the objectness logit index
    /// of each assigned predictor in the output.
    fn perfect_output() -> (HeadConfig, ImageTargets, Tensor, Vec<usize>) {
        let head = HeadConfig::anchor_distance(
            DistanceFormat::Squared,
            vec![10.0, 30.0],
            vec![[0.3, 0.4], [0.1, 0.15]],
            vec!["Car".into()],
        );
        let (w, h) = (416usize, 128usize);
        let camera = Intrinsics {
            fx: 240.0,
            fy: 240.0,
            cx: 207.5,
            cy: 63.5,
        };
        let dims = Dimensions {
            height: 1.5,
            width: 1.6,
            length: 3.9,
        };
        let mut objects = Vec::new();
        for location in [[-4.0f32, 1.65, 12.0], [3.0, 1.65, 28.0]] {
            let c = [
                location[0] as f64,
                location[1] as f64 - 0.75,
                location[2] as f64,
            ];
            let [u, v] = camera.project(c).unwrap();
            let (bw, bh) = (60.0 / c[2] * 15.0, 40.0 / c[2] * 15.0);
            let norm = BBox {
                left: ((u + 0.5 - bw / 2.0) / w as f64) as f32,
                top: ((v + 0.5 - bh / 2.0) / h as f64) as f32,
                right: ((u + 0.5 + bw / 2.0) / w as f64) as f32,
                bottom: ((v + 0.5 + bh / 2.0) / h as f64) as f32,
            };
            let px = BBox {
                left: norm.left * w as f32,
                top: norm.top * h as f32,
                right: norm.right * w as f32,
                bottom: norm.bottom * h as f32,
            };
            objects.push(Target {
                class: ObjectClass::Car,
                bbox: px,
                bbox_normalised: norm,
                distance: object_distance(location.map(f64::from), 1.5, DistanceTo::BottomCentre)
                    as f32,
                depth: location[2],
                location,
                dimensions: dims,
                rotation_y: 0.0,
                truncated: 0.0,
                occluded: 0,
            });
        }
        let targets = ImageTargets {
            frame: "0".into(),
            objects,
            ignore: vec![],
            ignore_normalised: vec![],
            intrinsics: camera,
            projection: [0.0; 12],
            original_size: (w as u32 * 3, h as u32 * 3),
            mount: None,
            augmentation: Default::default(),
        };
        let (gh, gw) = (h / 32, w / 32);
        let per = head.values_per_predictor();
        let mut y = background(&head, gh, gw);
        let mut objectness = Vec::new();
        for t in &targets.objects {
            let (p, cell) = place_exact_box(&head, &mut y, t);
            let at = |c: usize| (p * per + c) * gh * gw + cell;
            y.data_mut()[at(4)] = (t.distance as f64 / head.anchor_distances[p]).ln() as f32;
            objectness.push(at(5));
        }
        (head, targets, y, objectness)
    }

    /// The output of `head` on a `gh` x `gw` grid with every predictor background
    /// (objectness logit -10).
    fn background(head: &HeadConfig, gh: usize, gw: usize) -> Tensor {
        let per = head.values_per_predictor();
        let mut y = Tensor::zeros([1, head.output_channels(), gh, gw]);
        for p in 0..head.anchor_distances.len() {
            y.data_mut()[(p * per + 5) * gh * gw..(p * per + 6) * gh * gw].fill(-10.0);
        }
        y
    }

    /// Sets in `y`, an output of `head`, the exact box of `t` and objectness logit 10 at the
    /// predictor that `assign` gives it. Returns that predictor `p` and its cell's offset in
    /// a channel plane: value `c` of the predictor is at `(p * per + c) * plane + cell`.
    fn place_exact_box(head: &HeadConfig, y: &mut Tensor, t: &Target) -> (usize, usize) {
        let (gh, gw) = (y.h(), y.w());
        let per = head.values_per_predictor();
        let b = CentreBox::from_edges(&t.bbox_normalised);
        let gt = GroundTruth {
            bbox: b,
            distance: t.distance as f64,
            class: 0,
            box_3d: None,
        };
        let [i, j, p] = assign(head, gh, gw, &gt);
        let cell = i * gw + j;
        let at = |c: usize| (p * per + c) * gh * gw + cell;
        let d = y.data_mut();
        d[at(0)] = logit(b.x * gw as f64 - j as f64);
        d[at(1)] = logit(b.y * gh as f64 - i as f64);
        d[at(2)] = (b.w / head.prior_boxes[p][0]).ln() as f32;
        d[at(3)] = (b.h / head.prior_boxes[p][1]).ln() as f32;
        d[at(5)] = 10.0;
        (p, cell)
    }

    /// [`perfect_output`]'s cars, turned, with their boxes the tight boxes of their 3D boxes,
    /// and a 3D-box head's output that decodes exactly to each box, dimensions and observation
    /// angle.
    fn perfect_output_3d() -> (HeadConfig, ImageTargets, Tensor) {
        use crate::camera::box_corners;
        use crate::head::projection::{observation_angle, Box3dValues};
        let (mut head, mut targets, _, _) = perfect_output();
        head.assignment = Assignment::BoxIou;
        head.distance_prior = DistancePrior::NoPrior;
        let mean = [1.6, 1.7, 4.0];
        head.box_3d = Some(crate::head::Box3d {
            mean_dimensions: vec![mean],
        });
        let (w, h) = (416.0, 128.0);
        let camera = targets.intrinsics;
        let (gh, gw) = (4, 13);
        let mut y = background(&head, gh, gw);
        for (t, yaw) in targets.objects.iter_mut().zip([0.4f32, -1.2]) {
            t.rotation_y = yaw;
            let location = t.location.map(f64::from);
            let corners = box_corners(&t.dimensions, location, yaw as f64);
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for c in corners {
                let [u, v] = camera.project(c).unwrap();
                lo = [lo[0].min(u), lo[1].min(v)];
                hi = [hi[0].max(u), hi[1].max(v)];
            }
            t.bbox = BBox {
                left: lo[0] as f32,
                top: lo[1] as f32,
                right: hi[0] as f32,
                bottom: hi[1] as f32,
            };
            t.bbox_normalised = BBox {
                left: ((lo[0] + 0.5) / w) as f32,
                top: ((lo[1] + 0.5) / h) as f32,
                right: ((hi[0] + 0.5) / w) as f32,
                bottom: ((hi[1] + 0.5) / h) as f32,
            };
            let (p, cell) = place_exact_box(&head, &mut y, t);
            let values = Box3dValues {
                dimensions: [1.5, 1.6, 3.9],
                alpha: observation_angle(yaw as f64, (lo[0] + hi[0]) / 2.0, &camera),
            };
            let first = head.box_3d_channel(p).unwrap();
            for (m, v) in values.encode(&mean).into_iter().enumerate() {
                y.data_mut()[(first + m) * gh * gw + cell] = v as f32;
            }
        }
        (head, targets, y)
    }

    /// The evaluation of the one 416x128 image of `targets` on which `head` output `y`.
    fn report_of(y: &Tensor, head: &HeadConfig, targets: &ImageTargets) -> EvalReport {
        let mut eval = Evaluator::default();
        eval.add_image(y, 0, head, targets, (416, 128));
        eval.report()
    }

    /// A 3D-box head's detections are placed by the fit, under both protocols.
    #[test]
    fn a_perfect_3d_box_output_scores_perfectly() {
        let (head, targets, y) = perfect_output_3d();
        let r = report_of(&y, &head, &targets);
        assert_eq!(r.association.count, 2);
        // The boxes in the output are f32: a few millimetres at 28 m.
        assert!(r.association.abs_rel < 1e-3, "{:?}", r.association);
        let det = &r.detection["hard"];
        assert_eq!((det.precision, det.recall, det.objects), (1.0, 1.0, 2));
        assert!(det.depth.count == 2 && det.depth.abs_rel < 1e-3, "{det:?}");
    }

    #[test]
    fn a_perfect_output_scores_perfectly() {
        let (head, targets, y, _) = perfect_output();
        let r = report_of(&y, &head, &targets);
        assert_eq!(r.association.count, 2);
        assert!(
            r.association.abs_rel < 1e-4 && r.association.delta1 == 1.0,
            "{:?}",
            r.association
        );
        let det = &r.detection["hard"];
        assert_eq!((det.precision, det.recall, det.objects), (1.0, 1.0, 2));
        assert_eq!(
            (det.ap_all_points_iou50, det.ap_r40_iou50, det.ap_r40_iou70),
            (1.0, 1.0, 1.0)
        );
        assert!(det.depth.count == 2 && det.depth.abs_rel < 1e-4, "{det:?}");
    }

    /// One detection half again as wide as its object (IoU 2/3) and less sure than the other,
    /// exact one: a true positive at IoU 0.5, a false positive at 0.7.
    #[test]
    fn a_loose_box_counts_at_iou_05_not_at_07() {
        let (head, targets, mut y, objectness) = perfect_output();
        let plane = y.h() * y.w();
        y.data_mut()[objectness[1] - 3 * plane] += 1.5f32.ln();
        y.data_mut()[objectness[1]] = 5.0;
        let det = report_of(&y, &head, &targets).detection["hard"];
        assert_eq!((det.precision, det.recall), (1.0, 1.0));
        assert_eq!((det.ap_all_points_iou50, det.ap_r40_iou50), (1.0, 1.0));
        // At 0.7: PR points (1/2, 1), (1/2, 1/2); recall 1/40 .. 20/40 at precision 1.
        assert!((det.ap_r40_iou70 - 0.5).abs() < 1e-12, "{det:?}");
    }

    /// An object whose cell has no detection (its predictor says background): the association
    /// protocol still evaluates it with that predictor's estimate, the detection protocol
    /// counts it missed, and the geometric baselines see both objects.
    #[test]
    fn an_object_without_a_detection_in_its_cell() {
        let (head, targets, mut y, objectness) = perfect_output();
        y.data_mut()[objectness[1]] = -10.0;
        let r = report_of(&y, &head, &targets);
        assert_eq!(r.association.count, 2);
        assert!(r.association.abs_rel < 1e-4, "{:?}", r.association);
        let det = &r.detection["hard"];
        assert_eq!((det.precision, det.recall, det.objects), (1.0, 0.5, 2));
        assert_eq!(det.depth.count, 1);
        for key in ["ipm", "pinhole"] {
            assert_eq!(r.baselines[key].count, 2, "{key}");
            assert_eq!(r.bins[key].iter().map(|b| b.count).sum::<usize>(), 2);
        }
        assert_eq!(r.bins["model"][1].count + r.bins["model"][2].count, 2);
    }
}
