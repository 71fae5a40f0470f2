//! The two evaluation protocols of docs/method.md §7: association (every ground-truth object with
//! the best predictor of its cell) and detection (thresholded, NMS, greedy IoU matching), and
//! KITTI's difficulty levels, with the ignore rules of KITTI's object devkit
//! (`cpp/evaluate_object.cpp`).

pub use crate::data::dataset::IgnoreKind;
use crate::head::ciou::CentreBox;

/// KITTI's difficulty levels; each includes the easier ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub enum Difficulty {
    /// Box height > 40 px, fully visible, truncation <= 15%.
    Easy,
    /// Box height > 25 px, partly occluded at most, truncation <= 30%.
    Moderate,
    /// Box height > 25 px, largely occluded at most, truncation <= 50%.
    Hard,
}

impl Difficulty {
    /// Every level, easiest first.
    pub const ALL: [Difficulty; 3] = [Difficulty::Easy, Difficulty::Moderate, Difficulty::Hard];

    /// The easiest level an object belongs to, from its box height in pixels of the original
    /// image, KITTI occlusion (0..3) and truncation (0..1); `None` if too small, occluded or
    /// truncated for any. As the devkit, a box exactly at the level's minimum height is too
    /// small for it.
    pub fn of(box_height_px: f64, occluded: i32, truncated: f64) -> Option<Difficulty> {
        Self::ALL.into_iter().find(|&d| {
            let (occ, trunc) = match d {
                Difficulty::Easy => (0, 0.15),
                Difficulty::Moderate => (1, 0.30),
                Difficulty::Hard => (2, 0.50),
            };
            box_height_px > d.min_height_px() && (0..=occ).contains(&occluded) && truncated <= trunc
        })
    }

    /// The level's minimum box height in pixels of the original image: objects must be
    /// taller, detections at least this tall to count.
    pub fn min_height_px(self) -> f64 {
        match self {
            Difficulty::Easy => 40.0,
            Difficulty::Moderate | Difficulty::Hard => 25.0,
        }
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

/// The cell `[row, column]` of a `grid = (rows, columns)` grid holding `bbox`'s centre.
pub fn cell_of(bbox: &CentreBox, (gh, gw): (usize, usize)) -> [usize; 2] {
    let j = ((bbox.x * gw as f64).floor().max(0.0) as usize).min(gw - 1);
    let i = ((bbox.y * gh as f64).floor().max(0.0) as usize).min(gh - 1);
    [i, j]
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
    objects
        .iter()
        .enumerate()
        .filter_map(|(o, object)| {
            let [i, j] = cell_of(&object.bbox, grid);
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

/// A region of an image that evaluation does not count against the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalIgnore {
    /// 2D box relative to the image.
    pub bbox: CentreBox,
    /// What it stands for, which decides how a detection is overlapped with it.
    pub kind: IgnoreKind,
}

/// The outcome of matching one image's detections for one difficulty level.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Matching {
    /// `(score, true positive)` of every detection that counts (see [`match_detections`]
    /// for those that do not).
    pub scored: Vec<(f64, bool)>,
    /// `(object index, detection index)` of the true positives.
    pub matches: Vec<(usize, usize)>,
    /// Objects of the level, found or missed.
    pub objects: usize,
}

/// Detection protocol, with the rules of KITTI's devkit: detections (already thresholded and
/// suppressed) taken by falling score, each matched to the unmatched object or neighbour
/// region of highest 2D IoU above `min_iou`. What counts neither way:
/// - an object outside `level` (or of no level), a neighbour-class region (Van for Car), and
///   the detection matched to either;
/// - a detection not as tall as the level's [`Difficulty::min_height_px`] (in pixels of an
///   original image `image_height_px` high); an object only such a detection finds is missed,
///   as in the devkit's AP;
/// - an unmatched detection lying inside a DontCare region: more than `min_iou` of its area
///   covered by it.
pub fn match_detections(
    objects: &[EvalObject],
    detections: &[EvalPrediction],
    ignore: &[EvalIgnore],
    level: Difficulty,
    min_iou: f64,
    image_height_px: f64,
) -> Matching {
    let in_level = |o: &EvalObject| o.difficulty.is_some_and(|d| d <= level);
    let neighbours: Vec<&CentreBox> = ignore
        .iter()
        .filter(|r| r.kind == IgnoreKind::Neighbour)
        .map(|r| &r.bbox)
        .collect();
    let tall_enough = |d: &EvalPrediction| d.bbox.h * image_height_px >= level.min_height_px();
    let mut order: Vec<usize> = (0..detections.len())
        .filter(|&d| tall_enough(&detections[d]))
        .collect();
    order.sort_by(|&a, &b| detections[b].score.total_cmp(&detections[a].score));
    // Candidates: the objects, then the neighbour regions.
    let mut taken = vec![false; objects.len() + neighbours.len()];
    let candidate = |c: usize| {
        objects
            .get(c)
            .map_or_else(|| neighbours[c - objects.len()], |o| &o.bbox)
    };
    let mut out = Matching {
        objects: objects.iter().filter(|o| in_level(o)).count(),
        ..Matching::default()
    };
    for d in order {
        let det = &detections[d];
        let best = (0..taken.len())
            .filter(|&c| !taken[c])
            .map(|c| (c, candidate(c).iou(&det.bbox)))
            .filter(|&(_, iou)| iou > min_iou)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((c, _)) => {
                taken[c] = true;
                if objects.get(c).is_some_and(in_level) {
                    out.scored.push((det.score, true));
                    out.matches.push((c, d));
                }
            }
            None if ignore.iter().any(|r| {
                r.kind == IgnoreKind::DontCare && det.bbox.covered_by(&r.bbox) > min_iou
            }) => {}
            None => out.scored.push((det.score, false)),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An image height at which the tests' boxes (a tenth of it) are 100 px tall.
    const TALL: f64 = 1000.0;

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
        // The devkit's boundaries: a height of exactly the minimum is too small, a truncation
        // of exactly the maximum is allowed.
        assert_eq!(Difficulty::of(40.0, 0, 0.15), Some(Difficulty::Moderate));
        assert_eq!(Difficulty::of(25.0, 0, 0.0), None);
        assert_eq!(Difficulty::of(25.5, 2, 0.5), Some(Difficulty::Hard));
        assert_eq!(Difficulty::of(45.0, 0, 0.51), None);
    }

    fn object(b: CentreBox, difficulty: Option<Difficulty>) -> EvalObject {
        EvalObject {
            bbox: b,
            centre: [0.0; 3],
            difficulty,
        }
    }

    fn detection(b: CentreBox, score: f64) -> EvalPrediction {
        EvalPrediction {
            cell: [0; 3],
            bbox: b,
            centre: [0.0; 3],
            score,
        }
    }

    #[test]
    fn dont_care_covers_a_detection_by_its_area_a_neighbour_by_iou() {
        // A detection a quarter the size of a region, inside it: IoU 1/4, covered entirely.
        let region = CentreBox {
            x: 0.5,
            y: 0.5,
            w: 0.4,
            h: 0.4,
        };
        let small = CentreBox {
            w: 0.2,
            h: 0.2,
            ..region
        };
        let ignore = |kind| [EvalIgnore { bbox: region, kind }];
        let m = |kind| {
            match_detections(
                &[],
                &[detection(small, 0.9)],
                &ignore(kind),
                Difficulty::Hard,
                0.5,
                TALL,
            )
        };
        assert_eq!(m(IgnoreKind::DontCare).scored, vec![]);
        assert_eq!(m(IgnoreKind::Neighbour).scored, vec![(0.9, false)]);
        // A neighbour (a Van for cars) absorbs the one detection matched to it, as an object
        // would; a second one on it is a false positive.
        let dets = [detection(region, 0.9), detection(region, 0.8)];
        let m = match_detections(
            &[],
            &dets,
            &ignore(IgnoreKind::Neighbour),
            Difficulty::Hard,
            0.5,
            TALL,
        );
        assert_eq!(m.scored, vec![(0.8, false)]);
    }

    #[test]
    fn detections_too_small_for_the_level_count_neither_way() {
        // In a 400 px high image, short boxes are 36 px tall: under easy's 40, over moderate's
        // 25; the others 40 px, enough for a detection at easy.
        let (image, easy) = (400.0, Some(Difficulty::Easy));
        let short = |x| CentreBox {
            x,
            y: 0.5,
            w: 0.1,
            h: 0.09,
        };
        // Unmatched and 36 px tall: no false positive at easy, one at moderate.
        let lone = [detection(short(0.8), 0.9)];
        let easy_m = match_detections(&[], &lone, &[], Difficulty::Easy, 0.5, image);
        let moderate_m = match_detections(&[], &lone, &[], Difficulty::Moderate, 0.5, image);
        assert_eq!(easy_m.scored, vec![]);
        assert_eq!(moderate_m.scored, vec![(0.9, false)]);
        // The only detection of an easy object: at easy, the object is missed.
        let objects = [object(bx(0.3, 0.5), easy)];
        let m = match_detections(
            &objects,
            &[detection(short(0.3), 0.9)],
            &[],
            Difficulty::Easy,
            0.5,
            image,
        );
        assert_eq!((m.objects, m.scored.clone()), (1, vec![]));
        // Beside a lower-scored detection tall enough, which finds it.
        let dets = [detection(short(0.3), 0.9), detection(bx(0.31, 0.5), 0.5)];
        let m = match_detections(&objects, &dets, &[], Difficulty::Easy, 0.5, image);
        assert_eq!(
            (m.objects, m.scored, m.matches),
            (1, vec![(0.5, true)], vec![(0, 1)])
        );
    }

    #[test]
    fn iou_07_and_05_match_differently() {
        // Shifted by a fifth of its width: IoU = 0.8 / 1.2 = 2/3, a match at 0.5, not at 0.7,
        // where the detection is a false positive and the object missed.
        let objects = [object(bx(0.5, 0.5), Some(Difficulty::Easy))];
        let dets = [detection(bx(0.52, 0.5), 0.9)];
        let at = |iou| match_detections(&objects, &dets, &[], Difficulty::Easy, iou, TALL);
        assert!((objects[0].bbox.iou(&dets[0].bbox) - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(
            (at(0.5).scored, at(0.5).matches),
            (vec![(0.9, true)], vec![(0, 0)])
        );
        assert_eq!(
            (at(0.7).scored, at(0.7).matches),
            (vec![(0.9, false)], vec![])
        );
        assert_eq!(at(0.7).objects, 1);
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
        let dont_care = EvalIgnore {
            bbox: bx(0.9, 0.9),
            kind: IgnoreKind::DontCare,
        };
        let m = match_detections(
            &[easy, hard],
            &dets,
            &[dont_care],
            Difficulty::Easy,
            0.5,
            TALL,
        );
        // 0.9 matches easy; 0.8 is a duplicate (false positive); 0.7 matches the hard object,
        // which does not count at the easy level; 0.6 lies on an ignore region.
        assert_eq!(m.objects, 1);
        assert_eq!(m.scored, vec![(0.9, true), (0.8, false)]);
        let m = match_detections(&[easy, hard], &dets, &[], Difficulty::Hard, 0.5, TALL);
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
        let m = match_detections(&objects, &[det(0.2, 0.9)], &[], Difficulty::Hard, 0.5, TALL);
        assert_eq!((m.objects, m.matches.clone()), (2, vec![(0, 0)]));
        assert_eq!(m.scored, vec![(0.9, true)]);
        // Duplicate: the lower-scored of two detections on one object is a false positive.
        let m = match_detections(
            &objects[..1],
            &[det(0.2, 0.6), det(0.205, 0.8)],
            &[],
            Difficulty::Hard,
            0.5,
            TALL,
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
