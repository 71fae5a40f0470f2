//! The `[anchor_distance]` section: what the detector head's outputs mean ([`HeadConfig`]),
//! read from and written to its cfg section.

use super::cfg::Section;
use super::error::ConfigError;
use super::values::{bad, check_keys, choice, flag, format_numbers, integer, missing, numbers};
use crate::anchors::DistanceFormat;
use crate::camera::DistanceTo;
use crate::network::spec::{head_output_channels, BOX_3D_CHANNELS, BOX_DISTANCE_OBJECTNESS};

/// Most predictors per cell, k.
pub const MAX_PREDICTORS: usize = 64;
/// Most class names.
pub const MAX_CLASSES: usize = 256;
/// Longest class name.
pub const MAX_CLASS_NAME: usize = 64;

/// How ground-truth objects are given to predictors in training (docs/method.md §5, §6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Assignment {
    /// To the predictor whose anchor distance is nearest in the distance format (the method).
    AnchorDistance,
    /// To the predictor whose prior box has the best IoU with the object's box (YOLOv2; the
    /// baselines of §6).
    BoxIou,
}

impl Assignment {
    /// Every assignment.
    pub const ALL: [Assignment; 2] = [Assignment::AnchorDistance, Assignment::BoxIou];

    /// The name used in `.cfg` files.
    pub fn name(self) -> &'static str {
        match self {
            Assignment::AnchorDistance => "anchor_distance",
            Assignment::BoxIou => "box_iou",
        }
    }

    /// Parses [`Assignment::name`].
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }
}

/// The distance each predictor's output `td` scales (docs/method.md §3, §6).
#[derive(Debug, Clone, PartialEq)]
pub enum DistancePrior {
    /// `d = a_p exp(td)`, `a_p` the anchor distance (the method).
    Anchor,
    /// `d = exp(td)` (baseline 1).
    NoPrior,
    /// `d = mean_p exp(td)`, `mean_p` the mean distance of box cluster p, one per predictor
    /// (baseline 2; `box_mean_distances` in the cfg).
    BoxMean(Vec<f64>),
}

impl DistancePrior {
    /// The name used in `.cfg` files.
    pub fn name(&self) -> &'static str {
        match self {
            DistancePrior::Anchor => "anchor",
            DistancePrior::NoPrior => "none",
            DistancePrior::BoxMean(_) => "box_mean",
        }
    }
}

/// The `[anchor_distance]` section: what the head's outputs mean.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadConfig {
    /// The distance format of clustering, assignment and loss.
    pub format: DistanceFormat,
    /// k anchor distances in metres, positive and strictly ascending.
    pub anchor_distances: Vec<f64>,
    /// k prior boxes `[w, h]`, relative to the image, each in (0, 1].
    pub prior_boxes: Vec<[f64; 2]>,
    /// Class names; one name means a single class and no class-score channels (C = 0).
    pub classes: Vec<String>,
    /// How objects are assigned to predictors.
    pub assignment: Assignment,
    /// What each predictor's distance is relative to.
    pub distance_prior: DistancePrior,
    /// The point of an object its distance is measured to.
    pub distance_to: DistanceTo,
    /// The focal length per image height (`fy / height`) of the canonical camera whose
    /// distances the network learns and predicts ([`HeadConfig::distance_scale`]); `None`
    /// (files written before it existed): distances are metric whatever the camera.
    pub reference_focal: Option<f64>,
    /// Whether each predictor also outputs the log-variance of its distance error
    /// ([`head_output_channels`] has the layout); off in files written before it
    /// existed and in the published configuration.
    pub distance_uncertainty: bool,
    /// Whether each predictor also outputs its object's 3D dimensions and observation angle,
    /// from which the distance is fitted instead of read from `td` (the "3D projection"
    /// baseline, [`crate::head::projection`]); `None` in every other head.
    pub box_3d: Option<Box3d>,
}

/// What a head with 3D boxes ([`HeadConfig::box_3d`]) needs besides its layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Box3d {
    /// Each class's mean dimensions `[height, width, length]` in metres (KITTI's order), in
    /// the order of [`HeadConfig::classes`]: the predicted dimensions are offsets from these
    /// (`mean_dimensions` in the cfg, three values per class).
    pub mean_dimensions: Vec<[f64; 3]>,
}

/// The largest mean dimension read, metres: longer than any road vehicle.
pub const MAX_MEAN_DIMENSION: f64 = 100.0;

/// The largest `reference_focal` read: a focal length of 100 image heights, a field of view of
/// a third of a degree.
pub const MAX_REFERENCE_FOCAL: f64 = 100.0;

impl HeadConfig {
    /// The factor from metric distances to the network's, for a camera of focal length per
    /// image height `focal` (its `fy` over the image's height, which resizing keeps): the
    /// reference focal over `focal`, or 1 without a reference.
    ///
    /// An object of height H at distance Z is `fy H / Z` pixels tall: what the network sees
    /// depends on `Z / (fy / height)` alone. Learning `Z * reference / focal` (the distance at
    /// which the reference camera would see the object as large) makes the network's task the
    /// same for every camera, and dividing its output by this factor gives metres for the
    /// camera at hand: canonical camera space, as in monocular metric depth (Metric3D, Yin et
    /// al. 2023). It does not undo a different camera height or pitch, which move where
    /// objects stand in the image, nor lens distortion.
    pub fn distance_scale(&self, focal: f64) -> f64 {
        match self.reference_focal {
            Some(reference) if focal > 0.0 && focal.is_finite() => reference / focal,
            _ => 1.0,
        }
    }

    /// The published method's head (anchor-distance assignment and priors, distances to the
    /// bottom centre, no canonical camera, log-variances or 3D boxes) of these anchors, prior
    /// boxes (as fractions of the input) and classes; other heads change fields of it.
    pub fn anchor_distance(
        format: DistanceFormat,
        anchor_distances: Vec<f64>,
        prior_boxes: Vec<[f64; 2]>,
        classes: Vec<String>,
    ) -> Self {
        Self {
            format,
            anchor_distances,
            prior_boxes,
            classes,
            assignment: Assignment::AnchorDistance,
            distance_prior: DistancePrior::Anchor,
            distance_to: DistanceTo::BottomCentre,
            reference_focal: None,
            distance_uncertainty: false,
            box_3d: None,
        }
    }

    /// k, the predictors per cell.
    pub fn predictors(&self) -> usize {
        self.anchor_distances.len()
    }

    /// C, the class-score channels per predictor: 0 for a single class.
    pub fn score_channels(&self) -> usize {
        if self.classes.len() > 1 {
            self.classes.len()
        } else {
            0
        }
    }

    /// Channels the head's last convolution must have ([`head_output_channels`]).
    pub fn output_channels(&self) -> usize {
        head_output_channels(
            self.predictors(),
            self.score_channels(),
            self.distance_uncertainty,
            self.box_3d.is_some(),
        )
    }

    /// Channels per predictor's block: box, distance, objectness, then the class scores.
    pub fn values_per_predictor(&self) -> usize {
        BOX_DISTANCE_OBJECTNESS + self.score_channels()
    }

    /// The channel of predictor p's distance log-variance, if the head has them.
    pub fn log_variance_channel(&self, p: usize) -> Option<usize> {
        self.distance_uncertainty
            .then(|| self.predictors() * self.values_per_predictor() + p)
    }

    /// The first of predictor p's [`BOX_3D_CHANNELS`] 3D-box channels, if the head has them: after every predictor's block and the
    /// log-variances.
    pub fn box_3d_channel(&self, p: usize) -> Option<usize> {
        self.box_3d.as_ref().map(|_| {
            let k = self.predictors();
            k * (self.values_per_predictor() + usize::from(self.distance_uncertainty))
                + BOX_3D_CHANNELS * p
        })
    }

    /// The distance `exp(td)` is multiplied by for predictor p.
    pub fn distance_prior_of(&self, p: usize) -> f64 {
        match &self.distance_prior {
            DistancePrior::Anchor => self.anchor_distances[p],
            DistancePrior::NoPrior => 1.0,
            DistancePrior::BoxMean(means) => means[p],
        }
    }
}

pub(super) const HEAD_SECTION: &str = "anchor_distance";

const HEAD_KEYS: &[&str] = &[
    "k",
    "format",
    "anchor_distances",
    "prior_boxes",
    "classes",
    "assignment",
    "distance_prior",
    "box_mean_distances",
    "distance_to",
    "reference_focal",
    "distance_uncertainty",
    "box_3d",
    "mean_dimensions",
];

pub(super) fn read_head(s: &Section) -> Result<HeadConfig, ConfigError> {
    check_keys(s, HEAD_KEYS)?;
    let k = integer(s, "k", 1, MAX_PREDICTORS, None)?;
    let format_names: Vec<(&str, DistanceFormat)> =
        DistanceFormat::ALL.iter().map(|&f| (f.name(), f)).collect();
    let format = choice(s, "format", &format_names, None)?;
    let anchor_distances = numbers(
        s,
        "anchor_distances",
        k,
        &format!("k = {k} positive distances in metres, strictly ascending, comma-separated"),
        |v| v > 0.0,
    )?;
    if anchor_distances.windows(2).any(|w| w[0] >= w[1]) {
        let e = s.get("anchor_distances").expect("read above");
        return Err(bad(s, e, "distances in strictly ascending order"));
    }
    let flat = numbers(
        s,
        "prior_boxes",
        2 * k,
        &format!("k = {k} pairs w,h relative to the image, each in (0, 1], comma-separated"),
        |v| v > 0.0 && v <= 1.0,
    )?;
    let prior_boxes = flat.chunks(2).map(|p| [p[0], p[1]]).collect();
    let classes = read_classes(s)?;
    let assignments: Vec<(&str, Assignment)> =
        Assignment::ALL.iter().map(|&a| (a.name(), a)).collect();
    let assignment = choice(
        s,
        "assignment",
        &assignments,
        Some(Assignment::AnchorDistance),
    )?;
    let priors = [("anchor", 0), ("none", 1), ("box_mean", 2)];
    let distance_prior = match choice(s, "distance_prior", &priors, Some(0))? {
        0 => DistancePrior::Anchor,
        1 => DistancePrior::NoPrior,
        _ => DistancePrior::BoxMean(numbers(
            s,
            "box_mean_distances",
            k,
            &format!("k = {k} positive mean distances in metres of the box clusters"),
            |v| v > 0.0,
        )?),
    };
    if let (Some(e), false) = (
        s.get("box_mean_distances"),
        matches!(distance_prior, DistancePrior::BoxMean(_)),
    ) {
        return Err(bad(
            s,
            e,
            "no box_mean_distances unless distance_prior=box_mean",
        ));
    }
    let targets = [
        ("bottom", DistanceTo::BottomCentre),
        ("centre", DistanceTo::Centre),
    ];
    let distance_to = choice(s, "distance_to", &targets, Some(DistanceTo::BottomCentre))?;
    let reference_focal = match s.get("reference_focal") {
        None => None,
        Some(_) => Some(
            numbers(
                s,
                "reference_focal",
                1,
                &format!(
                    "a focal length per image height (fy / height), in (0, {MAX_REFERENCE_FOCAL}]"
                ),
                |v| v > 0.0 && v <= MAX_REFERENCE_FOCAL,
            )?[0],
        ),
    };
    let distance_uncertainty = flag(s, "distance_uncertainty")?;
    let box_3d = read_box_3d(s, classes.len())?;
    if let (Some(_), true) = (&box_3d, distance_uncertainty) {
        let e = s.get("distance_uncertainty").expect("set to 1");
        return Err(bad(
            s,
            e,
            "0 with box_3d=1 (a fitted distance has no predicted log-variance)",
        ));
    }
    Ok(HeadConfig {
        format,
        anchor_distances,
        prior_boxes,
        classes,
        assignment,
        distance_prior,
        distance_to,
        reference_focal,
        distance_uncertainty,
        box_3d,
    })
}

/// `box_3d` and, with it, `mean_dimensions` (three positive metres per class).
fn read_box_3d(s: &Section, classes: usize) -> Result<Option<Box3d>, ConfigError> {
    if !flag(s, "box_3d")? {
        if let Some(e) = s.get("mean_dimensions") {
            return Err(bad(s, e, "no mean_dimensions unless box_3d=1"));
        }
        return Ok(None);
    }
    let flat = numbers(
        s,
        "mean_dimensions",
        3 * classes,
        &format!(
            "{classes} triple(s) height,width,length in metres, one per class, each in \
             (0, {MAX_MEAN_DIMENSION}], comma-separated"
        ),
        |v| v > 0.0 && v <= MAX_MEAN_DIMENSION,
    )?;
    Ok(Some(Box3d {
        mean_dimensions: flat.chunks(3).map(|d| [d[0], d[1], d[2]]).collect(),
    }))
}

fn read_classes(s: &Section) -> Result<Vec<String>, ConfigError> {
    let expected = format!(
        "1 to {MAX_CLASSES} distinct comma-separated names of letters, digits, '_' and '-' \
         (at most {MAX_CLASS_NAME} characters each)"
    );
    let e = s
        .get("classes")
        .ok_or_else(|| missing(s, "classes", &expected))?;
    if e.value.split(',').count() > MAX_CLASSES {
        return Err(bad(s, e, expected));
    }
    let mut names: Vec<String> = Vec::new();
    for t in e.value.split(',').map(str::trim) {
        let valid = !t.is_empty()
            && t.len() <= MAX_CLASS_NAME
            && t.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid || names.iter().any(|n| n == t) {
            return Err(bad(s, e, expected));
        }
        names.push(t.to_string());
    }
    Ok(names)
}

pub(super) fn head_section(h: &HeadConfig) -> Section {
    let mut s = Section::new(HEAD_SECTION);
    s.push("k", h.predictors());
    s.push("format", h.format.name());
    s.push(
        "anchor_distances",
        format_numbers(h.anchor_distances.iter().copied()),
    );
    let boxes: Vec<String> = h
        .prior_boxes
        .iter()
        .map(|[w, b]| format!("{w},{b}"))
        .collect();
    s.push("prior_boxes", boxes.join(", "));
    s.push("classes", h.classes.join(","));
    s.push("assignment", h.assignment.name());
    s.push("distance_prior", h.distance_prior.name());
    if let DistancePrior::BoxMean(means) = &h.distance_prior {
        s.push("box_mean_distances", format_numbers(means.iter().copied()));
    }
    s.push(
        "distance_to",
        match h.distance_to {
            DistanceTo::BottomCentre => "bottom",
            DistanceTo::Centre => "centre",
        },
    );
    if let Some(focal) = h.reference_focal {
        s.push("reference_focal", focal);
    }
    if h.distance_uncertainty {
        s.push("distance_uncertainty", 1);
    }
    if let Some(b) = &h.box_3d {
        s.push("box_3d", 1);
        let triples: Vec<String> = b
            .mean_dimensions
            .iter()
            .map(|d| format_numbers(d.iter().copied()))
            .collect();
        s.push("mean_dimensions", triples.join(", "));
    }
    s
}
