//! The two evaluation protocols of METHOD.md §7: association (every ground-truth object with
//! the best predictor of its cell) and detection (thresholded, NMS, greedy IoU matching), and
//! KITTI's difficulty levels.

use crate::head::ciou::CentreBox;

/// KITTI's difficulty levels; each includes the easier ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub enum Difficulty {
    /// Box height >= 40 px, fully visible, truncation <= 15%.
    Easy,
    /// Box height >= 25 px, partly occluded at most, truncation <= 30%.
    Moderate,
    /// Box height >= 25 px, largely occluded at most, truncation <= 50%.
    Hard,
}

impl Difficulty {
    /// Every level, easiest first.
    pub const ALL: [Difficulty; 3] = [Difficulty::Easy, Difficulty::Moderate, Difficulty::Hard];

    /// The easiest level an object belongs to, from its box height in pixels of the original
    /// image, KITTI occlusion (0..3) and truncation (0..1); `None` if too small, occluded or
    /// truncated for any.
    pub fn of(box_height_px: f64, occluded: i32, truncated: f64) -> Option<Difficulty> {
        let limits = [(40.0, 0, 0.15), (25.0, 1, 0.30), (25.0, 2, 0.50)];
        Self::ALL
            .into_iter()
            .zip(limits)
            .find(|&(_, (h, occ, trunc))| {
                box_height_px >= h && (0..=occ).contains(&occluded) && truncated <= trunc
            })
            .map(|(d, _)| d)
    }

    /// The name KITTI's tables use.
    pub fn name(self) -> &'static str {
        match self {
            Difficulty::Easy => "easy",
            Difficulty::Moderate => "moderate",
            Difficulty::Hard => "hard",
        }
    }
}

/// A ground-truth object as evaluation sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalObject {
    /// 2D box relative to the image.
    pub bbox: CentreBox,
    /// 3D box centre, camera coordinates, metres.
    pub centre: [f64; 3],
    /// Its easiest difficulty level, if any.
    pub difficulty: Option<Difficulty>,
}

/// A decoded predictor with its 3D estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalPrediction {
    /// Grid row, column and predictor index.
    pub cell: [usize; 3],
    /// 2D box relative to the image.
    pub bbox: CentreBox,
    /// Estimated 3D centre.
    pub centre: [f64; 3],
    /// Detection score.
    pub score: f64,
}

fn distance2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum()
}

/// Association protocol: for each object, the predictor of the cell holding its box centre
/// (in a `grid = (rows, columns)` grid) whose 3D centre is nearest the object's. Returns
/// `(object index, prediction index)` pairs; `predictions` holds every predictor of the
/// image, unthresholded.
pub fn associate(
    objects: &[EvalObject],
    predictions: &[EvalPrediction],
    grid: (usize, usize),
) -> Vec<(usize, usize)> {
    let (gh, gw) = grid;
    objects
        .iter()
        .enumerate()
        .filter_map(|(o, object)| {
            let j = ((object.bbox.x * gw as f64).floor().max(0.0) as usize).min(gw - 1);
            let i = ((object.bbox.y * gh as f64).floor().max(0.0) as usize).min(gh - 1);
            predictions
                .iter()
                .enumerate()
                .filter(|(_, p)| p.cell[0] == i && p.cell[1] == j)
                .min_by(|a, b| {
                    distance2(&a.1.centre, &object.centre)
                        .total_cmp(&distance2(&b.1.centre, &object.centre))
                })
                .map(|(p, _)| (o, p))
        })
        .collect()
}

/// The outcome of matching one image's detections for one difficulty level.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Matching {
    /// `(score, true positive)` of every detection that counts (those matched to an object
    /// outside the level, or lying on an ignore region, do not).
    pub scored: Vec<(f64, bool)>,
    /// `(object index, detection index)` of the true positives.
    pub matches: Vec<(usize, usize)>,
    /// Objects of the level.
    pub objects: usize,
}

/// Detection protocol: detections (already thresholded and suppressed) matched greedily by
/// score to the unmatched object of highest 2D IoU, if at least `min_iou`. Objects outside
/// `level` neither count as missed nor turn a detection into a false positive; nor do
/// unmatched detections over an `ignore` region (IoU >= `min_iou`).
pub fn match_detections(
    objects: &[EvalObject],
    detections: &[EvalPrediction],
    ignore: &[CentreBox],
    level: Difficulty,
    min_iou: f64,
) -> Matching {
    let in_level = |o: &EvalObject| o.difficulty.is_some_and(|d| d <= level);
    let mut order: Vec<usize> = (0..detections.len()).collect();
    order.sort_by(|&a, &b| detections[b].score.total_cmp(&detections[a].score));
    let mut taken = vec![false; objects.len()];
    let mut out = Matching {
        objects: objects.iter().filter(|o| in_level(o)).count(),
        ..Matching::default()
    };
    for d in order {
        let det = &detections[d];
        let best = objects
            .iter()
            .enumerate()
            .filter(|(o, _)| !taken[*o])
            .map(|(o, obj)| (o, obj.bbox.iou(&det.bbox)))
            .filter(|&(_, iou)| iou >= min_iou)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((o, _)) => {
                taken[o] = true;
                if in_level(&objects[o]) {
                    out.scored.push((det.score, true));
                    out.matches.push((o, d));
                }
            }
            None if ignore.iter().any(|r| r.iou(&det.bbox) >= min_iou) => {}
            None => out.scored.push((det.score, false)),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(x: f64, y: f64) -> CentreBox {
        CentreBox {
            x,
            y,
            w: 0.1,
            h: 0.1,
        }
    }

    #[test]
    fn difficulty_levels_follow_kitti() {
        assert_eq!(Difficulty::of(45.0, 0, 0.1), Some(Difficulty::Easy));
        assert_eq!(Difficulty::of(30.0, 0, 0.1), Some(Difficulty::Moderate));
        assert_eq!(Difficulty::of(45.0, 2, 0.1), Some(Difficulty::Hard));
        assert_eq!(Difficulty::of(20.0, 0, 0.0), None);
        assert_eq!(Difficulty::of(50.0, 3, 0.0), None);
    }

    #[test]
    fn association_takes_the_nearest_predictor_of_the_cell() {
        let object = EvalObject {
            bbox: bx(0.3, 0.6),
            centre: [1.0, 1.0, 20.0],
            difficulty: Some(Difficulty::Easy),
        };
        let pred = |cell: [usize; 3], z| EvalPrediction {
            cell,
            bbox: bx(0.3, 0.6),
            centre: [1.0, 1.0, z],
            score: 0.1,
        };
        let preds = [
            pred([1, 1, 0], 30.0),
            pred([1, 1, 1], 21.0),
            pred([0, 1, 0], 20.0),
        ];
        assert_eq!(associate(&[object], &preds, (2, 4)), vec![(0, 1)]);
    }

    #[test]
    fn matching_is_greedy_by_score_and_respects_levels_and_ignore_regions() {
        let easy = EvalObject {
            bbox: bx(0.2, 0.2),
            centre: [0.0; 3],
            difficulty: Some(Difficulty::Easy),
        };
        let hard = EvalObject {
            bbox: bx(0.6, 0.6),
            centre: [0.0; 3],
            difficulty: Some(Difficulty::Hard),
        };
        let det = |b: CentreBox, score| EvalPrediction {
            cell: [0; 3],
            bbox: b,
            centre: [0.0; 3],
            score,
        };
        let dets = [
            det(bx(0.21, 0.2), 0.9),
            det(bx(0.2, 0.21), 0.8),
            det(bx(0.6, 0.6), 0.7),
            det(bx(0.9, 0.9), 0.6),
        ];
        let m = match_detections(&[easy, hard], &dets, &[bx(0.9, 0.9)], Difficulty::Easy, 0.5);
        // 0.9 matches easy; 0.8 is a duplicate (false positive); 0.7 matches the hard object,
        // which does not count at the easy level; 0.6 lies on an ignore region.
        assert_eq!(m.objects, 1);
        assert_eq!(m.scored, vec![(0.9, true), (0.8, false)]);
        let m = match_detections(&[easy, hard], &dets, &[], Difficulty::Hard, 0.5);
        assert_eq!((m.objects, m.matches.len(), m.scored.len()), (2, 2, 4));
    }

    #[test]
    fn constructed_cases_missed_duplicate_and_no_predictor_in_the_cell() {
        let object = |x, z| EvalObject {
            bbox: bx(x, 0.5),
            centre: [0.0, 1.0, z],
            difficulty: Some(Difficulty::Easy),
        };
        let det = |x, score| EvalPrediction {
            cell: [0; 3],
            bbox: bx(x, 0.5),
            centre: [0.0, 1.0, 10.0],
            score,
        };
        let objects = [object(0.2, 10.0), object(0.7, 30.0)];
        // Missed: one detection on the first object, none near the second.
        let m = match_detections(&objects, &[det(0.2, 0.9)], &[], Difficulty::Hard, 0.5);
        assert_eq!((m.objects, m.matches.clone()), (2, vec![(0, 0)]));
        assert_eq!(m.scored, vec![(0.9, true)]);
        // Duplicate: the lower-scored of two detections on one object is a false positive.
        let m = match_detections(
            &objects[..1],
            &[det(0.2, 0.6), det(0.205, 0.8)],
            &[],
            Difficulty::Hard,
            0.5,
        );
        assert_eq!(m.matches, vec![(0, 1)]);
        assert_eq!(m.scored, vec![(0.8, true), (0.6, false)]);
        // No predictor in its cell: the object is left out of the association rather than
        // paired with a predictor of another cell; the other object is associated.
        let pred = |cell: [usize; 3], z| EvalPrediction {
            cell,
            bbox: bx(0.2, 0.5),
            centre: [0.0, 1.0, z],
            score: 0.5,
        };
        let grid = (2, 4); // object 0 in cell (1, 0), object 1 in cell (1, 2)
        let preds = [pred([1, 0, 0], 11.0), pred([1, 1, 0], 30.0)];
        assert_eq!(associate(&objects, &preds, grid), vec![(0, 0)]);
    }
}
