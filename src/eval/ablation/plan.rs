//! The variants of the ablation, the network they share and the configuration each trains.

use std::path::Path;

use super::AblationError;
use crate::anchors::{Anchors, DistanceFormat};
use crate::camera::DistanceTo;
use crate::config::ModelConfig;
use crate::head::method::Method;
use crate::head::Box3d;
use crate::network::DetectorShape;

/// One learned variant of §6.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// Predictors per cell.
    pub k: usize,
    /// The method variant.
    pub kind: Method,
    /// The distance format (the clustering's for anchor distance; normal for the others).
    pub format: DistanceFormat,
}

impl Variant {
    /// The row label of the published table.
    pub fn method(&self) -> String {
        match self.kind {
            Method::BoxNoPrior => "2D anchors, no distance prior".into(),
            Method::BoxMean => "2D anchors + average distance".into(),
            Method::AnchorDistance => format!("anchor distance ({})", self.format),
            Method::Projection3d => "3D proj (fitted 3D box)".into(),
        }
    }

    /// The run folder's name.
    pub fn folder(&self) -> String {
        match self.kind {
            Method::AnchorDistance => format!("k{}-anchor-distance-{}", self.k, self.format),
            kind => format!("k{}-{kind}", self.k),
        }
    }

    /// The configuration this variant trains: `network` with the head of this variant made
    /// from `anchors` (the clusters of its k and format), detecting cars, and for 3D proj
    /// the training cars' `mean_dimensions`.
    pub fn config(
        &self,
        network: &BaseNetwork,
        anchors: &Anchors,
        mean_dimensions: &Box3d,
    ) -> Result<ModelConfig, AblationError> {
        let box_3d = (self.kind == Method::Projection3d).then(|| mean_dimensions.clone());
        let head = self
            .kind
            .head(
                anchors,
                vec!["Car".to_string()],
                DistanceTo::BottomCentre,
                box_3d,
            )
            .map_err(|error| AblationError::Head {
                folder: self.folder(),
                error,
            })?;
        let shape = DetectorShape {
            predictors: head.predictors(),
            classes: head.score_channels(),
            box_3d: head.box_3d.is_some(),
            ..network.shape
        };
        ModelConfig::detector(&shape, network.width, network.height, head).map_err(|error| {
            AblationError::VariantConfig {
                folder: self.folder(),
                error: Box::new(error),
            }
        })
    }
}

/// Every variant for `ks` and anchor-distance `formats`, k by k, then the 3D-projection
/// network at the middle k (its 2D anchors are the box clusters of that k; one such network
/// is the published comparison, and the others' order is unchanged before it).
pub fn variants(ks: &[usize], formats: &[DistanceFormat]) -> Vec<Variant> {
    let mut out = Vec::new();
    for &k in ks {
        for kind in [Method::BoxNoPrior, Method::BoxMean] {
            out.push(Variant {
                k,
                kind,
                format: DistanceFormat::Normal,
            });
        }
        for &format in formats {
            out.push(Variant {
                k,
                kind: Method::AnchorDistance,
                format,
            });
        }
    }
    if let Some(&k) = ks.get(ks.len() / 2) {
        out.push(Variant {
            k,
            kind: Method::Projection3d,
            format: DistanceFormat::Normal,
        });
    }
    out
}

/// The network every variant shares: its shape (width multiplier, passthrough; the head's
/// predictors and classes are the variant's) and input size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseNetwork {
    /// The shape.
    pub shape: DetectorShape,
    /// Input width.
    pub width: usize,
    /// Input height.
    pub height: usize,
}

impl Default for BaseNetwork {
    /// Width 1/4 with passthrough at 416x128.
    fn default() -> Self {
        BaseNetwork {
            shape: DetectorShape {
                width_multiplier: 0.25,
                predictors: 5,
                classes: 1,
                passthrough: true,
                distance_uncertainty: false,
                box_3d: false,
            },
            width: 416,
            height: 128,
        }
    }
}

impl BaseNetwork {
    /// The network of the detector cfg at `path` (one `anchordist config` writes).
    pub fn from_cfg(path: &Path) -> Result<Self, AblationError> {
        let text = std::fs::read(path).map_err(|error| AblationError::Io {
            action: "reading",
            path: path.to_path_buf(),
            error,
        })?;
        let config = ModelConfig::from_cfg_bytes(&text).map_err(|error| AblationError::Config {
            path: path.to_path_buf(),
            error: Box::new(error),
        })?;
        let shape = config
            .detector_shape()
            .ok_or_else(|| AblationError::NotADetector(path.to_path_buf()))?;
        Ok(BaseNetwork {
            shape,
            width: config.width,
            height: config.height,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anchors::compute_anchors;
    use crate::anchors::AnchorObject;

    #[test]
    fn every_k_gets_each_variant_and_3d_proj_comes_last_at_the_middle_k() {
        use DistanceFormat::*;
        let all = variants(&[1, 2, 4], &[Log, Squared]);
        let folders: Vec<String> = all.iter().map(Variant::folder).collect();
        let mut wanted = Vec::new();
        for k in [1, 2, 4] {
            wanted.extend([
                format!("k{k}-box-no-prior"),
                format!("k{k}-box-mean"),
                format!("k{k}-anchor-distance-log"),
                format!("k{k}-anchor-distance-squared"),
            ]);
        }
        wanted.push("k2-3d-proj".into());
        assert_eq!(folders, wanted);
        assert_eq!(all[2].method(), "anchor distance (log)");
        assert_eq!(all[12].method(), "3D proj (fitted 3D box)");
        // Two ks: the middle one is the second.
        assert_eq!(variants(&[3, 5], &[]).last().unwrap().k, 5);
        assert!(variants(&[], &[Normal]).is_empty());
    }

    #[test]
    fn a_variant_configuration_has_its_k_and_only_3d_proj_has_3d_boxes() {
        let objects: Vec<AnchorObject> = (0..40)
            .map(|i| AnchorObject {
                distance: 5.0 + i as f64,
                size: [0.5 / (1.0 + i as f64), 0.4 / (1.0 + i as f64)],
            })
            .collect();
        let anchors = compute_anchors(&objects, 3, DistanceFormat::Squared, 0).unwrap();
        let dims = Box3d {
            mean_dimensions: vec![[1.5, 1.6, 3.9]],
        };
        for v in variants(&[3], &[DistanceFormat::Squared]) {
            let config = v.config(&BaseNetwork::default(), &anchors, &dims).unwrap();
            let head = config.head.as_ref().unwrap();
            assert_eq!(head.predictors(), 3, "{}", v.folder());
            assert_eq!(
                head.box_3d.is_some(),
                v.kind == Method::Projection3d,
                "{}",
                v.folder()
            );
            assert_eq!((config.width, config.height), (416, 128));
        }
    }

    #[test]
    fn a_base_network_file_that_is_no_detector_is_named() {
        let dir = std::env::temp_dir().join(format!("anchordist-plan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = dir.join("plain.cfg");
        std::fs::write(
            &cfg,
            "[net]\nwidth=32\nheight=32\nchannels=3\n\n[convolutional]\nfilters=8\nsize=3\n\
             pad=1\nactivation=leaky\n",
        )
        .unwrap();
        let err = BaseNetwork::from_cfg(&cfg).unwrap_err();
        assert!(matches!(err, AblationError::NotADetector(_)), "{err}");
        assert!(err.to_string().contains("plain.cfg"), "{err}");
        let missing = BaseNetwork::from_cfg(&dir.join("none.cfg")).unwrap_err();
        assert!(missing.to_string().contains("none.cfg"), "{missing}");
        let committed =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/anchordist-mult0.125-416x128.cfg");
        let base = BaseNetwork::from_cfg(&committed).unwrap();
        assert_eq!(base.shape.width_multiplier, 0.125);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
