//! The objects a clustering is given: every target object of a dataset's labels with its
//! distance and its box relative to its frame's image.

use super::AnchorObject;
use crate::camera::{object_distance, DistanceTo};
use crate::data::dataset::{image_size, BadFrames, Dataset, FrameLabels};
use crate::data::kitti::DataError;

/// Every target object of `frames` (the labels of `dataset`'s frames, as
/// [`Dataset::all_labels`] reads them) as the clustering sees it. Box sizes are relative to
/// each frame's image, or to `fallback_size` where a frame has none. With a
/// `reference_focal`, distances are those of the canonical camera
/// (`HeadConfig::distance_scale`), from each frame's calibration where it has one. A frame
/// whose image size or calibration does not read is left out under the dataset's bad-frame
/// policy ([`Dataset::policy`]) and recorded in `bad`.
pub fn labelled_objects(
    dataset: &Dataset,
    frames: &[(String, FrameLabels)],
    distance_to: DistanceTo,
    fallback_size: (u32, u32),
    reference_focal: Option<f64>,
    bad: &mut BadFrames,
) -> Result<Vec<AnchorObject>, DataError> {
    let limits = &dataset.config().limits;
    let mut objects = Vec::new();
    for (id, labels) in frames {
        let image = dataset.image_path(id);
        let size = match image.exists() {
            true => dataset.policy(id, image_size(&image, limits), bad)?,
            false => Some(fallback_size),
        };
        let Some((w, h)) = size else {
            continue;
        };
        let scale = match reference_focal {
            Some(reference) if dataset.calib_path(id).exists() => {
                let Some(calib) = dataset.policy(id, dataset.calib(id), bad)? else {
                    continue;
                };
                reference / (calib.p2()[5] / h as f64)
            }
            _ => 1.0,
        };
        for o in &labels.objects {
            let location = o.location.map(f64::from);
            let distance = object_distance(location, o.dimensions.height as f64, distance_to);
            objects.push(AnchorObject {
                distance: distance * scale,
                size: [
                    o.bbox.width() as f64 / w as f64,
                    o.bbox.height() as f64 / h as f64,
                ],
            });
        }
    }
    Ok(objects)
}
