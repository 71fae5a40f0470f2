//! Statistics over a dataset's labels: counts per class, distance and depth distributions,
//! box sizes. What `anchordist dataset stats` prints, and what a generator is compared with.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use image::{Rgb, RgbImage};

use super::dataset::FrameLabels;
use crate::boxes::{Dimensions, ObjectClass};
use crate::camera::{depth, object_distance, DistanceTo};
use crate::picture::plot::{self, Chart};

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

    /// The statistics as text, what `anchordist dataset stats` prints: objects per class, then
    /// of the `selected` classes (their names, comma-separated) the distances (measured `to`)
    /// and depths (deciles and 5 m histograms), the 2D box sizes (percentiles) and the 3D
    /// sizes (mean and standard deviation).
    pub fn summary(&self, selected: &str, to: DistanceTo) -> String {
        let mut s = String::from("objects per class (all label lines):\n");
        for c in ObjectClass::ALL {
            let _ = writeln!(s, "  {:<15} {:>7}", c.name(), self.count(c));
        }
        let total = self.class_counts.values().sum::<usize>();
        let _ = writeln!(s, "  {:<15} {:>7}", "total", total);
        let _ = writeln!(
            s,
            "selected classes {selected}: {} objects",
            self.distances.len()
        );
        let deciles = |v: &[f64]| {
            percentiles(
                v,
                &[
                    0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0,
                ],
            )
            .join(" ")
        };
        let _ = writeln!(
            s,
            "distance (m, {}) min, deciles, max: {}",
            measured(to),
            deciles(&self.distances)
        );
        s += &self.distance_histogram().to_text("m", 40);
        let _ = writeln!(
            s,
            "depth z (m) min, deciles, max: {}",
            deciles(&self.depths)
        );
        s += &self.depth_histogram().to_text("m", 40);
        for (name, v) in [("width", &self.box_widths), ("height", &self.box_heights)] {
            let p = percentiles(v, &[5.0, 25.0, 50.0, 75.0, 95.0]);
            let _ = writeln!(
                s,
                "box {name} (px) p5 {} p25 {} p50 {} p75 {} p95 {}",
                p[0], p[1], p[2], p[3], p[4]
            );
        }
        let dims = &self.dimensions;
        for (name, values) in [
            (
                "height",
                dims.iter().map(|d| d.height).collect::<Vec<f32>>(),
            ),
            ("width", dims.iter().map(|d| d.width).collect()),
            ("length", dims.iter().map(|d| d.length).collect()),
        ] {
            let _ = match mean_and_sd(values.into_iter().map(f64::from)) {
                Some((mean, sd)) => writeln!(s, "3D {name} (m) mean {mean:.3} sd {sd:.3}"),
                None => writeln!(s, "3D {name} (m) -"),
            };
        }
        s
    }

    /// The statistics drawn, what `anchordist dataset stats --png` writes: four panels, the
    /// objects per class and, of the `selected` classes, the histograms of distance (measured
    /// `to`), depth and 2D box height.
    pub fn figure(&self, selected: &str, to: DistanceTo) -> RgbImage {
        let counts: Vec<f64> = ObjectClass::ALL
            .iter()
            .map(|&c| self.count(c) as f64)
            .collect();
        let class_names: Vec<&str> = ObjectClass::ALL.iter().map(|c| c.name()).collect();
        let heights = Histogram::uniform(&self.box_heights, 0.0, 400.0, 20.0);
        let panel = |title: &str, x: &str, h: &Histogram| {
            let counts: Vec<f64> = h.counts.iter().map(|&c| c as f64).collect();
            plot::histogram(&Chart::new(title, x, "objects"), &h.edges, &counts)
        };
        let panels = [
            plot::bars(
                &Chart::new("objects per class", "objects", ""),
                &class_names,
                &counts,
            ),
            panel(
                &format!("{selected} distance ({})", measured(to)),
                "distance (m)",
                &self.distance_histogram(),
            ),
            panel(
                &format!("{selected} depth z"),
                "depth (m)",
                &self.depth_histogram(),
            ),
            panel(
                &format!("{selected} 2D box height"),
                "height (px)",
                &heights,
            ),
        ];
        let (w, h) = panels[0].dimensions();
        let mut img = RgbImage::from_pixel(2 * w, 2 * h, Rgb([255, 255, 255]));
        for (i, p) in panels.iter().enumerate() {
            crate::picture::draw::paste(
                &mut img,
                p,
                (i % 2) as i64 * w as i64,
                (i / 2) as i64 * h as i64,
            );
        }
        img
    }

    /// The distances in 5 m bins from 0 to 100 m.
    fn distance_histogram(&self) -> Histogram {
        Histogram::uniform(&self.distances, 0.0, 100.0, 5.0)
    }

    /// The depths in 5 m bins from 0 to 100 m.
    fn depth_histogram(&self) -> Histogram {
        Histogram::uniform(&self.depths, 0.0, 100.0, 5.0)
    }
}

/// What a distance measured `to` a point is measured to, in words.
fn measured(to: DistanceTo) -> &'static str {
    match to {
        DistanceTo::BottomCentre => "to the bottom centre",
        DistanceTo::Centre => "to the 3D centre",
    }
}

/// The `ps` percentiles of `sorted`, each with one decimal (`-` for no values).
fn percentiles(sorted: &[f64], ps: &[f64]) -> Vec<String> {
    ps.iter()
        .map(|&p| percentile(sorted, p).map_or("-".to_string(), |x| format!("{x:.1}")))
        .collect()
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

    fn two_cars_and_a_van() -> LabelStats {
        let line = |l: &str| crate::data::kitti::parse_label_line(l).unwrap();
        let car = line(
            "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.50 1.80 4.00 -1.00 1.50 20.00 1.57",
        );
        let far =
            line("Car 0.00 0 1.85 400.00 180.00 420.00 190.00 1.70 1.60 3.80 2.00 1.70 50.00 1.57");
        let van =
            line("Van 0.00 0 1.85 100.00 150.00 200.00 250.00 2.20 1.90 5.00 4.00 2.20 10.00 1.57");
        let frame = FrameLabels {
            objects: vec![car.clone(), far.clone()],
            ignore: Vec::new(),
            all: vec![car, far, van],
        };
        LabelStats::new([&frame], DistanceTo::BottomCentre)
    }

    #[test]
    fn the_summary_counts_every_class_and_describes_the_selected_ones() {
        let s = two_cars_and_a_van();
        let text = s.summary("Car", DistanceTo::BottomCentre);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "objects per class (all label lines):");
        assert!(lines.contains(&"  Car                   2"), "{text}");
        assert!(lines.contains(&"  Van                   1"), "{text}");
        assert!(lines.contains(&"  total                 3"), "{text}");
        assert!(lines.contains(&"selected classes Car: 2 objects"), "{text}");
        let deciles = lines
            .iter()
            .find(|l| l.starts_with("distance (m, to the bottom centre) min, deciles, max: "))
            .unwrap();
        let values: Vec<&str> = deciles.rsplit(": ").next().unwrap().split(' ').collect();
        assert_eq!(values.len(), 11);
        assert_eq!(values[0], format!("{:.1}", s.distances[0]));
        assert_eq!(values[10], format!("{:.1}", s.distances[1]));
        assert!(
            lines.contains(&"3D height (m) mean 1.600 sd 0.100"),
            "{text}"
        );
        assert!(
            lines.contains(&"3D length (m) mean 3.900 sd 0.100"),
            "{text}"
        );
        assert!(text.contains("box height (px) p5 "), "{text}");
        assert!(s
            .summary("Car", DistanceTo::Centre)
            .contains("distance (m, to the 3D centre)"));

        // Without objects every figure is a dash.
        let empty = LabelStats::default().summary("Car", DistanceTo::BottomCentre);
        assert!(empty.contains("selected classes Car: 0 objects"), "{empty}");
        assert!(
            empty.contains("depth z (m) min, deciles, max: - - - - - - - - - - -"),
            "{empty}"
        );
        assert!(
            empty.contains("box width (px) p5 - p25 - p50 - p75 - p95 -"),
            "{empty}"
        );
        assert!(empty.contains("3D width (m) -"), "{empty}");
    }

    #[test]
    fn the_figure_has_four_panels_of_what_was_counted() {
        let s = two_cars_and_a_van();
        let figure = s.figure("Car", DistanceTo::BottomCentre);
        let empty = LabelStats::default().figure("Car", DistanceTo::BottomCentre);
        assert_eq!(figure.dimensions(), empty.dimensions());
        assert_ne!(figure, empty);
        let panel = plot::bars(&Chart::new("", "", ""), &["a"], &[1.0]);
        assert_eq!(figure.dimensions(), (2 * panel.width(), 2 * panel.height()));
    }
}
