//! k-means with k-means++ seeding and restarts, deterministic for a seed: 1-D over distances
//! (in a [`DistanceFormat`](super::DistanceFormat)'s space) and YOLOv2's `1 - IoU` over box
//! sizes.

use crate::rng::Rng;

/// The result of a clustering: centres, each point's cluster, and the objective.
#[derive(Debug, Clone, PartialEq)]
pub struct Clustering<C> {
    /// Cluster centres, sorted ascending (by value, or by box area).
    pub centres: Vec<C>,
    /// The cluster of every input point, indexing `centres`.
    pub assignment: Vec<usize>,
    /// Sum over points of the distance to their centre (squared for 1-D, `1 - IoU` for
    /// boxes): the lowest over the restarts is kept.
    pub cost: f64,
}

const MAX_ITERATIONS: usize = 300;

/// Generic Lloyd's k-means with k-means++ seeding over `restarts` runs.
fn cluster<C: Copy>(
    points: &[C],
    k: usize,
    restarts: usize,
    seed: u64,
    dist: impl Fn(&C, &C) -> f64,
    mean: impl Fn(&[C]) -> C,
    order: impl Fn(&C) -> f64,
) -> Clustering<C> {
    assert!(
        k >= 1 && points.len() >= k,
        "k-means needs at least k = {k} points, got {}",
        points.len()
    );
    let mut rng = Rng::new(seed);
    let mut best: Option<Clustering<C>> = None;
    let mut members: Vec<C> = Vec::with_capacity(points.len());
    for _ in 0..restarts.max(1) {
        // k-means++: each next centre drawn with probability proportional to its distance
        // from the nearest centre chosen so far.
        let mut centres = vec![points[rng.below(points.len())]];
        let mut nearest: Vec<f64> = points.iter().map(|p| dist(p, &centres[0])).collect();
        while centres.len() < k {
            let total: f64 = nearest.iter().sum();
            let next = if total <= 0.0 {
                points[rng.below(points.len())]
            } else {
                let mut target = rng.uniform() * total;
                let mut chosen = points.len() - 1;
                for (i, &d) in nearest.iter().enumerate() {
                    if target < d {
                        chosen = i;
                        break;
                    }
                    target -= d;
                }
                points[chosen]
            };
            for (n, p) in nearest.iter_mut().zip(points) {
                *n = n.min(dist(p, &next));
            }
            centres.push(next);
        }
        let mut assignment = vec![usize::MAX; points.len()];
        for _ in 0..MAX_ITERATIONS {
            let mut changed = false;
            for (a, p) in assignment.iter_mut().zip(points) {
                let c = (0..k)
                    .min_by(|&i, &j| dist(p, &centres[i]).total_cmp(&dist(p, &centres[j])))
                    .expect("k >= 1");
                changed |= *a != c;
                *a = c;
            }
            if !changed {
                break;
            }
            for (c, centre) in centres.iter_mut().enumerate() {
                members.clear();
                members.extend(
                    points
                        .iter()
                        .zip(&assignment)
                        .filter(|(_, &a)| a == c)
                        .map(|(p, _)| *p),
                );
                // An emptied cluster keeps its centre; the next assignment may refill it.
                if !members.is_empty() {
                    *centre = mean(&members);
                }
            }
        }
        let cost: f64 = points
            .iter()
            .zip(&assignment)
            .map(|(p, &a)| dist(p, &centres[a]))
            .sum();
        if best.as_ref().is_none_or(|b| cost < b.cost) {
            best = Some(Clustering {
                centres,
                assignment,
                cost,
            });
        }
    }
    let mut best = best.expect("at least one restart");
    // Sort centres and renumber the assignment to match.
    let mut by_order: Vec<usize> = (0..k).collect();
    by_order.sort_by(|&i, &j| order(&best.centres[i]).total_cmp(&order(&best.centres[j])));
    let mut rank = vec![0; k];
    for (r, &i) in by_order.iter().enumerate() {
        rank[i] = r;
    }
    best.centres = by_order.iter().map(|&i| best.centres[i]).collect();
    best.assignment.iter_mut().for_each(|a| *a = rank[*a]);
    best
}

/// 1-D k-means of `values` into `k` clusters, minimising the within-cluster sum of squares.
pub fn kmeans_1d(values: &[f64], k: usize, restarts: usize, seed: u64) -> Clustering<f64> {
    cluster(
        values,
        k,
        restarts,
        seed,
        |a, b| (a - b) * (a - b),
        |m| m.iter().sum::<f64>() / m.len() as f64,
        |c| *c,
    )
}

/// IoU of two boxes `[w, h]` placed at the same corner (YOLOv2's anchor clustering).
pub fn size_iou(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    let inter = a[0].min(b[0]) * a[1].min(b[1]);
    let union = a[0] * a[1] + b[0] * b[1] - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// YOLOv2's k-means of box sizes `[w, h]` with distance `1 - IoU`; centres are the mean size
/// of their members, sorted by area.
pub fn kmeans_boxes(
    sizes: &[[f64; 2]],
    k: usize,
    restarts: usize,
    seed: u64,
) -> Clustering<[f64; 2]> {
    cluster(
        sizes,
        k,
        restarts,
        seed,
        |a, b| 1.0 - size_iou(a, b),
        |m| {
            let n = m.len() as f64;
            [
                m.iter().map(|s| s[0]).sum::<f64>() / n,
                m.iter().map(|s| s[1]).sum::<f64>() / n,
            ]
        },
        |c| c[0] * c[1],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separated_groups_are_found_and_sorted() {
        let mut rng = Rng::new(1);
        let mut values = Vec::new();
        for centre in [40.0, 5.0, 20.0] {
            values.extend((0..50).map(|_| centre + rng.range(-1.0, 1.0)));
        }
        let c = kmeans_1d(&values, 3, 5, 7);
        for (got, want) in c.centres.iter().zip([5.0, 20.0, 40.0]) {
            assert!((got - want).abs() < 0.3, "{:?}", c.centres);
        }
        assert_eq!(c.assignment[0], 2);
        assert_eq!(c.assignment[60], 0);
        assert_eq!(c.assignment[120], 1);
    }

    #[test]
    fn deterministic_for_a_seed_and_restarts_never_hurt() {
        let mut rng = Rng::new(3);
        let values: Vec<f64> = (0..500).map(|_| rng.normal().abs() * 20.0).collect();
        assert_eq!(kmeans_1d(&values, 5, 4, 9), kmeans_1d(&values, 5, 4, 9));
        let one = kmeans_1d(&values, 5, 1, 9).cost;
        let many = kmeans_1d(&values, 5, 20, 9).cost;
        assert!(many <= one);
        // The cost is what it claims to be.
        let c = kmeans_1d(&values, 5, 4, 9);
        let recomputed: f64 = values
            .iter()
            .zip(&c.assignment)
            .map(|(v, &a)| (v - c.centres[a]).powi(2))
            .sum();
        assert!((recomputed - c.cost).abs() < 1e-9 * c.cost);
    }

    #[test]
    fn box_clusters_separate_shapes_by_iou() {
        let mut sizes = Vec::new();
        for i in 0..40 {
            let j = i as f64 * 0.001;
            sizes.push([0.05 + j, 0.04 + j]);
            sizes.push([0.3 + j, 0.2 + j]);
        }
        let c = kmeans_boxes(&sizes, 2, 3, 1);
        assert!(
            c.centres[0][0] < 0.1 && c.centres[1][0] > 0.25,
            "{:?}",
            c.centres
        );
        assert!((size_iou(&[0.1, 0.1], &[0.05, 0.1]) - 0.5).abs() < 1e-12);
    }
}
