//! The published method variants of docs/method.md §6 and the head each builds from clustered
//! anchors.

use crate::anchors::{Anchors, DistanceFormat};
use crate::camera::DistanceTo;
use crate::head::{Assignment, Box3d, DistancePrior, HeadConfig};

/// A method variant: how predictors are assigned to objects and what prior their distance
/// is multiplied by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// The method: distance anchors, assignment by anchor distance, the anchor's distance as
    /// the prior.
    AnchorDistance,
    /// 2D box anchors assigned by IoU, no distance prior.
    BoxNoPrior,
    /// 2D box anchors assigned by IoU, each with its cluster's mean distance as the prior.
    BoxMean,
    /// The "3D projection" baseline: 2D box anchors assigned by IoU, each predictor also
    /// predicting its object's dimensions and orientation, the distance fitted from them
    /// ([`crate::head::projection`]).
    Projection3d,
}

/// A method name that is none of [`Method::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown variant {0:?}: anchor-distance, box-no-prior, box-mean or 3d-proj")]
pub struct UnknownMethod(pub String);

/// Why [`Method::head`] made no head.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum HeadError {
    /// Anchors whose distance format is not one this build knows.
    #[error("unknown distance format {0:?}")]
    UnknownFormat(String),
    /// Mean dimensions given to a method without 3D boxes, or none to one with them.
    #[error("{0} {needs}", needs = if *.0 == Method::Projection3d {
        "needs the classes' mean dimensions"
    } else {
        "takes no mean dimensions"
    })]
    MeanDimensions(Method),
}

impl Method {
    /// Every variant, the method first.
    pub const ALL: [Method; 4] = [
        Method::AnchorDistance,
        Method::BoxNoPrior,
        Method::BoxMean,
        Method::Projection3d,
    ];

    /// The name in configurations, command lines and run folders.
    pub fn name(self) -> &'static str {
        match self {
            Method::AnchorDistance => "anchor-distance",
            Method::BoxNoPrior => "box-no-prior",
            Method::BoxMean => "box-mean",
            Method::Projection3d => "3d-proj",
        }
    }

    /// The head of this variant from clustered `anchors`, detecting `classes` (one: a single
    /// class) with distances measured to `distance_to`; [`Method::Projection3d`] takes the
    /// classes' mean dimensions `box_3d` (from the training labels:
    /// [`crate::head::projection::mean_dimensions`]), the others none.
    pub fn head(
        self,
        anchors: &Anchors,
        classes: Vec<String>,
        distance_to: DistanceTo,
        box_3d: Option<Box3d>,
    ) -> Result<HeadConfig, HeadError> {
        let format = DistanceFormat::parse(&anchors.format)
            .ok_or_else(|| HeadError::UnknownFormat(anchors.format.clone()))?;
        if box_3d.is_some() != (self == Method::Projection3d) {
            return Err(HeadError::MeanDimensions(self));
        }
        let box_priors = || anchors.box_clusters.iter().map(|c| c.prior_box).collect();
        let (prior_boxes, assignment, distance_prior) = match self {
            Method::AnchorDistance => (
                anchors
                    .distance_clusters
                    .iter()
                    .map(|c| c.prior_box)
                    .collect(),
                Assignment::AnchorDistance,
                DistancePrior::Anchor,
            ),
            // The 3D-projection head's td is untrained and unused: no prior.
            Method::BoxNoPrior | Method::Projection3d => {
                (box_priors(), Assignment::BoxIou, DistancePrior::NoPrior)
            }
            Method::BoxMean => (
                box_priors(),
                Assignment::BoxIou,
                DistancePrior::BoxMean(anchors.box_clusters.iter().map(|c| c.distance).collect()),
            ),
        };
        Ok(HeadConfig {
            format,
            anchor_distances: anchors
                .distance_clusters
                .iter()
                .map(|c| c.distance)
                .collect(),
            prior_boxes,
            classes,
            assignment,
            distance_prior,
            distance_to,
            reference_focal: None,
            distance_uncertainty: false,
            box_3d,
        })
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Method {
    type Err = UnknownMethod;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownMethod(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anchors::Cluster;

    #[test]
    fn names_read_back_and_others_are_refused() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>(), Ok(m));
            assert_eq!(m.to_string(), m.name());
        }
        let err = "box".parse::<Method>().unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown variant \"box\": anchor-distance, box-no-prior, box-mean or 3d-proj"
        );
    }

    fn cluster(distance: f64, w: f64) -> Cluster {
        Cluster {
            distance,
            prior_box: [w, w / 2.0],
            count: 1,
            distance_variance: 0.0,
        }
    }

    #[test]
    fn each_variant_takes_its_clusters_and_prior() {
        let anchors = Anchors {
            format: DistanceFormat::Normal.name().to_string(),
            distance_clusters: vec![cluster(10.0, 0.2), cluster(40.0, 0.05)],
            box_clusters: vec![cluster(30.0, 0.04), cluster(12.0, 0.3)],
            objects: 2,
        };
        let head = |m: Method| {
            m.head(&anchors, vec!["Car".into()], DistanceTo::BottomCentre, None)
                .unwrap()
        };
        let method = head(Method::AnchorDistance);
        assert_eq!(method.prior_boxes, vec![[0.2, 0.1], [0.05, 0.025]]);
        assert_eq!(method.assignment, Assignment::AnchorDistance);
        assert_eq!(method.distance_prior, DistancePrior::Anchor);
        assert_eq!(method.anchor_distances, vec![10.0, 40.0]);
        let no_prior = head(Method::BoxNoPrior);
        assert_eq!(no_prior.prior_boxes, vec![[0.04, 0.02], [0.3, 0.15]]);
        assert_eq!(no_prior.assignment, Assignment::BoxIou);
        assert_eq!(no_prior.distance_prior, DistancePrior::NoPrior);
        let mean = head(Method::BoxMean);
        assert_eq!(mean.prior_boxes, no_prior.prior_boxes);
        assert_eq!(
            mean.distance_prior,
            DistancePrior::BoxMean(vec![30.0, 12.0])
        );
        let unknown = Anchors {
            format: "cubic".into(),
            ..anchors.clone()
        };
        assert_eq!(
            Method::BoxMean
                .head(&unknown, vec!["Car".into()], DistanceTo::BottomCentre, None)
                .unwrap_err(),
            HeadError::UnknownFormat("cubic".into())
        );
        let dims = Box3d {
            mean_dimensions: vec![[1.5, 1.6, 3.9]],
        };
        let proj = Method::Projection3d
            .head(
                &anchors,
                vec!["Car".into()],
                DistanceTo::BottomCentre,
                Some(dims.clone()),
            )
            .unwrap();
        assert_eq!(proj.prior_boxes, no_prior.prior_boxes);
        assert_eq!(proj.assignment, Assignment::BoxIou);
        assert_eq!(proj.distance_prior, DistancePrior::NoPrior);
        assert_eq!(proj.box_3d, Some(dims.clone()));
        for (m, dims) in [(Method::Projection3d, None), (Method::BoxMean, Some(dims))] {
            let err = m
                .head(&anchors, vec!["Car".into()], DistanceTo::BottomCentre, dims)
                .unwrap_err();
            assert_eq!(err, HeadError::MeanDimensions(m));
        }
        assert_eq!(
            HeadError::MeanDimensions(Method::Projection3d).to_string(),
            "3d-proj needs the classes' mean dimensions"
        );
    }
}
