//! Statistics over a dataset's labels: counts per class, distance and depth distributions,
//! box sizes. What `anchordist dataset stats` prints, and what a generator is compared with.

use std::collections::BTreeMap;

use super::dataset::FrameLabels;
use super::geometry::{depth, object_distance, DistanceTo};
use super::kitti::{Dimensions, ObjectClass};

/// Label statistics of a set of frames.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LabelStats {
    /// Frames counted.
    pub frames: usize,
    /// Objects per class over all lines, whatever the class filter (DontCare included).
    pub class_counts: BTreeMap<ObjectClass, usize>,
    /// Distances in metres of the selected objects, sorted ascending.
    pub distances: Vec<f64>,
    /// Camera depths (z) in metres of the selected objects, sorted ascending.
    pub depths: Vec<f64>,
    /// 2D box widths in pixels of the selected objects, sorted ascending.
    pub box_widths: Vec<f64>,
    /// 2D box heights in pixels of the selected objects, sorted ascending.
    pub box_heights: Vec<f64>,
    /// 3D sizes of the selected objects, in label order (what a generator draws sizes from).
    pub dimensions: Vec<Dimensions>,
}

impl LabelStats {
    /// Gathers statistics; distances are measured to the point `to` names.
    pub fn new<'a>(
        frames: impl IntoIterator<Item = &'a FrameLabels>,
        to: DistanceTo,
    ) -> LabelStats {
        let mut s = LabelStats::default();
        for f in frames {
            s.frames += 1;
            for o in &f.all {
                if let Some(c) = o.object_class() {
                    *s.class_counts.entry(c).or_insert(0) += 1;
                }
            }
            for o in &f.objects {
                let loc = o.location.map(f64::from);
                s.distances
                    .push(object_distance(loc, o.dimensions.height.into(), to));
                s.depths.push(depth(loc));
                s.box_widths.push(o.bbox.width().into());
                s.box_heights.push(o.bbox.height().into());
                s.dimensions.push(o.dimensions);
            }
        }
        for v in [
            &mut s.distances,
            &mut s.depths,
            &mut s.box_widths,
            &mut s.box_heights,
        ] {
            v.sort_by(f64::total_cmp);
        }
        s
    }

    /// Objects counted of `class`.
    pub fn count(&self, class: ObjectClass) -> usize {
        self.class_counts.get(&class).copied().unwrap_or(0)
    }
}

/// Mean and standard deviation (population) of `values`; `None` when empty.
pub fn mean_and_sd(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut n, mut sum, mut sum_sq) = (0usize, 0.0f64, 0.0f64);
    for v in values {
        n += 1;
        sum += v;
        sum_sq += v * v;
    }
    (n > 0).then(|| {
        let mean = sum / n as f64;
        (mean, (sum_sq / n as f64 - mean * mean).max(0.0).sqrt())
    })
}

/// The `p`-th percentile (0..=100) of ascending `sorted` values, interpolating linearly
/// between neighbours; `None` when empty.
pub fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let r = (p.clamp(0.0, 100.0) / 100.0) * (sorted.len() - 1) as f64;
    let (i, t) = (r.floor() as usize, r.fract());
    let j = (i + 1).min(sorted.len() - 1);
    Some(sorted[i] + t * (sorted[j] - sorted[i]))
}

/// Counts of values per bin `edges[i]..edges[i + 1]` (the last bin includes its upper edge),
/// and the numbers below the first and above the last edge.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    /// Bin edges, ascending.
    pub edges: Vec<f64>,
    /// Values per bin.
    pub counts: Vec<usize>,
    /// Values below `edges[0]`.
    pub below: usize,
    /// Values above the last edge (NaN included).
    pub above: usize,
}

impl Histogram {
    /// Bins of width `step` from `lo` to `hi`.
    pub fn uniform(values: &[f64], lo: f64, hi: f64, step: f64) -> Histogram {
        let n = ((hi - lo) / step).round().max(1.0) as usize;
        let edges: Vec<f64> = (0..=n).map(|i| lo + i as f64 * step).collect();
        Histogram::new(values, edges)
    }

    /// Bins with the given ascending edges (at least two).
    pub fn new(values: &[f64], edges: Vec<f64>) -> Histogram {
        let bins = edges.len().saturating_sub(1);
        let mut h = Histogram {
            counts: vec![0; bins],
            edges,
            below: 0,
            above: 0,
        };
        for &v in values {
            if bins == 0 {
                h.above += 1;
            } else if v < h.edges[0] {
                h.below += 1;
            } else if v <= h.edges[bins] {
                let i = h.edges.partition_point(|&e| e <= v).saturating_sub(1);
                h.counts[i.min(bins - 1)] += 1;
            } else {
                h.above += 1;
            }
        }
        h
    }

    /// One line per bin with a bar of `#` scaled to `width` characters.
    pub fn to_text(&self, unit: &str, width: usize) -> String {
        let most = self.counts.iter().copied().max().unwrap_or(0).max(1);
        let mut s = String::new();
        if self.below > 0 {
            s.push_str(&format!(
                "  < {:>6.1} {unit}  {:>7}\n",
                self.edges[0], self.below
            ));
        }
        for (i, &c) in self.counts.iter().enumerate() {
            let bar = "#".repeat((c * width).div_ceil(most));
            s.push_str(&format!(
                "  {:>6.1}-{:<6.1} {unit}  {c:>7} {bar}\n",
                self.edges[i],
                self.edges[i + 1]
            ));
        }
        if self.above > 0 {
            s.push_str(&format!(
                "  > {:>6.1} {unit}  {:>7}\n",
                self.edges[self.edges.len() - 1],
                self.above
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&v, 0.0), Some(1.0));
        assert_eq!(percentile(&v, 50.0), Some(2.5));
        assert_eq!(percentile(&v, 100.0), Some(4.0));
        assert_eq!(percentile(&[], 50.0), None);
        assert_eq!(
            mean_and_sd([2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]),
            Some((5.0, 2.0))
        );
        assert_eq!(mean_and_sd([]), None);
    }

    #[test]
    fn histogram_counts_every_value_once() {
        let h = Histogram::uniform(&[-1.0, 0.0, 4.9, 5.0, 10.0, 10.5, f64::NAN], 0.0, 10.0, 5.0);
        assert_eq!(h.counts, vec![2, 2]);
        assert_eq!((h.below, h.above), (1, 2));
        assert!(h.to_text("m", 10).contains("5.0-10.0"));
    }
}
