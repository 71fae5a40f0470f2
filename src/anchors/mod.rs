//! Anchor distances and prior boxes (docs/method.md §4), and YOLOv2's box anchors for the
//! baselines (§6), with the per-cluster statistics that justify the method.

pub mod format;
pub mod kmeans;
pub mod objects;

pub use format::DistanceFormat;

use kmeans::{kmeans_1d, kmeans_boxes};

/// Restarts of every k-means; the lowest cost is kept.
pub const RESTARTS: usize = 10;

/// One labelled object as the clustering sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnchorObject {
    /// Distance in metres (as `DistanceTo` defines it).
    pub distance: f64,
    /// 2D box width and height relative to the image, in (0, 1].
    pub size: [f64; 2],
}

/// One cluster: its distance, prior box and the spread of distances in it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cluster {
    /// The anchor distance (distance clustering: the centre mapped back to metres) or the mean
    /// distance of the members (box clustering), metres.
    pub distance: f64,
    /// Prior box `[w, h]` relative to the image.
    pub prior_box: [f64; 2],
    /// Members.
    pub count: usize,
    /// Variance of the members' distances, m^2.
    pub distance_variance: f64,
}

/// The clusters of one distance format, and YOLOv2's box clusters for comparison.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Anchors {
    /// The format the distance clustering ran in.
    pub format: String,
    /// Distance clusters, by ascending anchor distance.
    pub distance_clusters: Vec<Cluster>,
    /// IoU box clusters, by ascending box area.
    pub box_clusters: Vec<Cluster>,
    /// Objects clustered.
    pub objects: usize,
}

/// Why anchors could not be computed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AnchorError {
    /// Fewer usable objects than clusters.
    #[error(
        "{k} clusters need at least {k} objects with a positive distance and box, found {found}"
    )]
    TooFewObjects {
        /// Clusters asked for.
        k: usize,
        /// Usable objects.
        found: usize,
    },
    /// k of zero.
    #[error("k must be at least 1")]
    ZeroK,
}

/// The IoU-motivated prior box of a set of boxes (docs/method.md §4):
/// `h^2 = sum(w_j h_j^2) / sum(w_j)`, `w^2 = sum(h_j w_j^2) / sum(h_j)`.
pub fn prior_box(sizes: impl Iterator<Item = [f64; 2]> + Clone) -> [f64; 2] {
    let (mut sw, mut sh, mut swh2, mut shw2) = (0.0, 0.0, 0.0, 0.0);
    for [w, h] in sizes {
        sw += w;
        sh += h;
        swh2 += w * h * h;
        shw2 += h * w * w;
    }
    if sw <= 0.0 || sh <= 0.0 {
        return [0.0, 0.0];
    }
    [(shw2 / sh).sqrt(), (swh2 / sw).sqrt()]
}

fn variance(values: impl Iterator<Item = f64> + Clone) -> (f64, f64, usize) {
    let n = values.clone().count();
    if n == 0 {
        return (0.0, 0.0, 0);
    }
    let mean = values.clone().sum::<f64>() / n as f64;
    let var = values.map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
    (mean, var, n)
}

fn describe(
    objects: &[AnchorObject],
    assignment: &[usize],
    k: usize,
    distance: impl Fn(usize, f64) -> f64,
) -> Vec<Cluster> {
    (0..k)
        .map(|c| {
            let members = || {
                objects
                    .iter()
                    .zip(assignment)
                    .filter(move |(_, &a)| a == c)
                    .map(|(o, _)| o)
            };
            let (mean, var, count) = variance(members().map(|o| o.distance));
            Cluster {
                distance: distance(c, mean),
                prior_box: prior_box(members().map(|o| o.size)),
                count,
                distance_variance: var,
            }
        })
        .collect()
}

/// Distance clustering in `format` and box clustering, each k clusters, deterministic for
/// `seed`. Objects with a non-positive distance or box are left out.
pub fn compute_anchors(
    objects: &[AnchorObject],
    k: usize,
    format: DistanceFormat,
    seed: u64,
) -> Result<Anchors, AnchorError> {
    if k == 0 {
        return Err(AnchorError::ZeroK);
    }
    let usable: Vec<AnchorObject> = objects
        .iter()
        .copied()
        .filter(|o| {
            o.distance > 0.0 && o.size[0] > 0.0 && o.size[1] > 0.0 && o.distance.is_finite()
        })
        .collect();
    if usable.len() < k {
        return Err(AnchorError::TooFewObjects {
            k,
            found: usable.len(),
        });
    }
    let values: Vec<f64> = usable.iter().map(|o| format.apply(o.distance)).collect();
    let by_distance = kmeans_1d(&values, k, RESTARTS, seed);
    let distance_clusters = describe(&usable, &by_distance.assignment, k, |c, _| {
        format.invert(by_distance.centres[c])
    });
    let sizes: Vec<[f64; 2]> = usable.iter().map(|o| o.size).collect();
    let by_box = kmeans_boxes(&sizes, k, RESTARTS, seed);
    let mut box_clusters = describe(&usable, &by_box.assignment, k, |_, mean| mean);
    // YOLOv2's anchor is the cluster's mean size, not the distance clusters' weighted mean.
    for (cluster, centre) in box_clusters.iter_mut().zip(&by_box.centres) {
        cluster.prior_box = *centre;
    }
    Ok(Anchors {
        format: format.name().to_string(),
        distance_clusters,
        box_clusters,
        objects: usable.len(),
    })
}

impl Anchors {
    /// The anchor distances, ascending, metres.
    pub fn anchor_distances(&self) -> Vec<f64> {
        self.distance_clusters.iter().map(|c| c.distance).collect()
    }

    /// One markdown table: per cluster, distance clustering beside box clustering, prior
    /// boxes in pixels of an `image_width x image_height` image.
    pub fn table(&self, image_width: f64, image_height: f64) -> String {
        let mut out = format!(
            "{} objects; distance clustering in the {} format beside YOLOv2's IoU box clustering\n\n",
            self.objects, self.format
        );
        out += "| cluster | anchor distance (m) | prior box (px) | objects | distance variance (m^2) | box mean distance (m) | box anchor (px) | objects | distance variance (m^2) |\n";
        out += "|---|---|---|---|---|---|---|---|---|\n";
        for (i, (d, b)) in self
            .distance_clusters
            .iter()
            .zip(&self.box_clusters)
            .enumerate()
        {
            out += &format!(
                "| {i} | {:.2} | {:.1} x {:.1} | {} | {:.2} | {:.2} | {:.1} x {:.1} | {} | {:.2} |\n",
                d.distance,
                d.prior_box[0] * image_width,
                d.prior_box[1] * image_height,
                d.count,
                d.distance_variance,
                b.distance,
                b.prior_box[0] * image_width,
                b.prior_box[1] * image_height,
                b.count,
                b.distance_variance,
            );
        }
        let mean_var = |c: &[Cluster]| {
            c.iter()
                .map(|c| c.distance_variance * c.count as f64)
                .sum::<f64>()
                / self.objects as f64
        };
        out += &format!(
            "\nmean within-cluster distance variance: {:.2} m^2 (distance clustering) vs {:.2} m^2 (box clustering)\n",
            mean_var(&self.distance_clusters),
            mean_var(&self.box_clusters)
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Objects whose box shrinks with distance like a pinhole camera's, with a spread of
    /// physical sizes.
    fn pinhole_objects(n: usize, seed: u64) -> Vec<AnchorObject> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|_| {
                let d = rng.range(4.0, 70.0);
                let scale = rng.range(0.8, 1.25);
                AnchorObject {
                    distance: d,
                    size: [1.3 * scale / d, 0.6 * scale / d],
                }
            })
            .collect()
    }

    #[test]
    fn prior_box_is_the_weighted_mean() {
        let sizes = [[0.1, 0.2], [0.3, 0.1]];
        let [w, h] = prior_box(sizes.iter().copied());
        let want_h = ((0.1 * 0.04 + 0.3 * 0.01) / 0.4f64).sqrt();
        let want_w = ((0.2 * 0.01 + 0.1 * 0.09) / 0.3f64).sqrt();
        assert!((w - want_w).abs() < 1e-12 && (h - want_h).abs() < 1e-12);
        assert_eq!(prior_box([[0.2, 0.4]].into_iter()), [0.2, 0.4]);
    }

    #[test]
    fn distance_clusters_are_tighter_in_distance_than_box_clusters() {
        let objects = pinhole_objects(3000, 1);
        for format in DistanceFormat::ALL {
            let a = compute_anchors(&objects, 5, format, 3).unwrap();
            let d = a.anchor_distances();
            assert!(d.windows(2).all(|w| w[0] < w[1]), "{format}: {d:?}");
            assert_eq!(
                a.distance_clusters.iter().map(|c| c.count).sum::<usize>(),
                3000
            );
            let far_d = a.distance_clusters.last().unwrap().distance_variance;
            let far_b = a.box_clusters[0].distance_variance; // smallest boxes: far objects
            assert!(
                far_d < far_b,
                "{format}: far cluster variance {far_d} vs box {far_b}"
            );
        }
        // log puts resolution near, squared far: both ends of the anchors move accordingly
        let log = compute_anchors(&objects, 5, DistanceFormat::Log, 3)
            .unwrap()
            .anchor_distances();
        let squared = compute_anchors(&objects, 5, DistanceFormat::Squared, 3)
            .unwrap()
            .anchor_distances();
        assert!(
            log[0] < squared[0] && log[4] < squared[4],
            "log {log:?} squared {squared:?}"
        );
    }

    #[test]
    fn too_few_objects_and_zero_k_are_errors() {
        let objects = pinhole_objects(3, 1);
        assert_eq!(
            compute_anchors(&objects, 5, DistanceFormat::Normal, 1),
            Err(AnchorError::TooFewObjects { k: 5, found: 3 })
        );
        assert_eq!(
            compute_anchors(&objects, 0, DistanceFormat::Normal, 1),
            Err(AnchorError::ZeroK)
        );
    }
}
