//! Whether a dataset is whole: every frame of its split has an image, labels and a
//! calibration, each of which reads. For users with the full KITTI (or their own data in its
//! layout), before hours of training find a broken frame.

use super::dataset::{image_size, read_image, Dataset};
use super::kitti::{read_calib, read_labels};

/// The file of a frame that a problem is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum FrameFile {
    /// `image_2/ID.png` (or `.jpg`, `.jpeg`).
    Image,
    /// `label_2/ID.txt`.
    Labels,
    /// `calib/ID.txt`.
    Calibration,
}

impl FrameFile {
    /// The word reports use.
    pub fn name(self) -> &'static str {
        match self {
            FrameFile::Image => "image",
            FrameFile::Labels => "labels",
            FrameFile::Calibration => "calibration",
        }
    }
}

/// One missing or malformed file.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// The frame.
    pub id: String,
    /// Which of its files.
    pub file: FrameFile,
    /// Whether the file is absent (else it is there but does not read).
    pub missing: bool,
    /// What the reader said, naming the file.
    pub message: String,
}

/// What [`check`] found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CheckReport {
    /// Frames checked.
    pub frames: usize,
    /// Objects in the labels that read.
    pub objects: usize,
    /// Every problem, frame by frame in split order.
    pub problems: Vec<Problem>,
}

impl CheckReport {
    /// Whether every frame has all three files and each reads.
    pub fn is_whole(&self) -> bool {
        self.problems.is_empty()
    }

    /// Frames with at least one problem.
    pub fn bad_frames(&self) -> usize {
        let mut ids: Vec<&str> = self.problems.iter().map(|p| p.id.as_str()).collect();
        ids.dedup();
        ids.len()
    }

    /// Problems of one kind: `(file, missing)` and their count.
    pub fn counts(&self) -> Vec<((FrameFile, bool), usize)> {
        let mut counts: Vec<((FrameFile, bool), usize)> = Vec::new();
        for p in &self.problems {
            let key = (p.file, p.missing);
            match counts.iter_mut().find(|(k, _)| *k == key) {
                Some((_, n)) => *n += 1,
                None => counts.push((key, 1)),
            }
        }
        counts.sort();
        counts
    }

    /// Lines for a terminal: a summary, then each kind of problem with the first `max`
    /// messages of that kind.
    pub fn lines(&self, max: usize) -> Vec<String> {
        let mut out = vec![format!(
            "{} frames checked, {} objects in their labels: {}",
            self.frames,
            self.objects,
            if self.is_whole() {
                "every frame has its image, labels and calibration, and each reads".to_string()
            } else {
                format!("{} frames have problems", self.bad_frames())
            }
        )];
        for ((file, missing), count) in self.counts() {
            let state = if missing { "missing" } else { "malformed" };
            out.push(format!("{} {state}: {count} frames", file.name()));
            let of_kind = self
                .problems
                .iter()
                .filter(|p| p.file == file && p.missing == missing);
            for p in of_kind.clone().take(max) {
                out.push(format!("  {}: {}", p.id, p.message));
            }
            if count > max {
                out.push(format!("  ... and {} more", count - max));
            }
        }
        out
    }
}

/// Checks every frame of `dataset`: its labels and calibration parse, and its image exists
/// with a header within the dataset's image limits (decoded as well when `decode`, which
/// takes the time of reading every pixel). `progress` is told after each frame.
pub fn check(dataset: &Dataset, decode: bool, mut progress: impl FnMut(usize)) -> CheckReport {
    let mut report = CheckReport {
        frames: dataset.frames().len(),
        ..CheckReport::default()
    };
    for (done, id) in dataset.frames().iter().enumerate() {
        let mut note = |file: FrameFile, path: &std::path::Path, message: String| {
            report.problems.push(Problem {
                id: id.clone(),
                file,
                missing: !path.exists(),
                message,
            });
        };
        let labels = dataset.label_path(id);
        match read_labels(&labels) {
            Ok(objects) => report.objects += objects.len(),
            Err(e) => note(FrameFile::Labels, &labels, e.to_string()),
        }
        let calib = dataset.calib_path(id);
        if let Err(e) = read_calib(&calib) {
            note(FrameFile::Calibration, &calib, e.to_string());
        }
        let image = dataset.image_path(id);
        let limits = &dataset.config().limits;
        let read = if decode {
            read_image(&image, limits).map(|_| ())
        } else {
            image_size(&image, limits).map(|_| ())
        };
        if let Err(e) = read {
            note(FrameFile::Image, &image, e.to_string());
        }
        progress(done + 1);
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::DatasetConfig;

    const LABEL: &str =
        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n";
    const CALIB: &str = "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 0\n\
        P2: 721.5377 0 609.5593 44.85728 0 721.5377 172.854 0.2163791 0 0 1 0.002745884\n\
        P3: 1 0 0 0 0 1 0 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n\
        Tr_velo_to_cam: 1 0 0 0 0 1 0 0 0 0 1 0\nTr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0\n";

    #[test]
    fn names_every_missing_and_malformed_file() {
        let root = std::env::temp_dir().join(format!("anchordist-check-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        for dir in ["image_2", "label_2", "calib"] {
            std::fs::create_dir_all(root.join(dir)).unwrap();
        }
        let png = |path: std::path::PathBuf| {
            image::RgbImage::new(8, 4).save(path).unwrap();
        };
        // 000000 whole; 000001 without image; 000002 with a broken label and calib; 000003
        // with a file that is no PNG.
        for id in ["000000", "000001", "000002", "000003"] {
            std::fs::write(root.join(format!("label_2/{id}.txt")), LABEL).unwrap();
            std::fs::write(root.join(format!("calib/{id}.txt")), CALIB).unwrap();
        }
        png(root.join("image_2/000000.png"));
        png(root.join("image_2/000002.png"));
        std::fs::write(root.join("image_2/000003.png"), b"not a png").unwrap();
        std::fs::write(root.join("label_2/000002.txt"), "Car 0.0 zero\n").unwrap();
        std::fs::write(root.join("calib/000002.txt"), "P2: 1 2\n").unwrap();
        let dataset = Dataset::open(&root, None, DatasetConfig::default()).unwrap();
        let mut seen = 0;
        let report = check(&dataset, true, |done| seen = done);
        std::fs::remove_dir_all(&root).unwrap();
        assert_eq!((report.frames, seen), (4, 4));
        assert!(!report.is_whole());
        assert_eq!(report.bad_frames(), 3);
        assert_eq!(report.objects, 3, "the labels of 000000, 000001 and 000003");
        let kinds: Vec<_> = report
            .problems
            .iter()
            .map(|p| (p.id.as_str(), p.file, p.missing))
            .collect();
        assert_eq!(
            kinds,
            [
                ("000001", FrameFile::Image, true),
                ("000002", FrameFile::Labels, false),
                ("000002", FrameFile::Calibration, false),
                ("000003", FrameFile::Image, false),
            ]
        );
        for p in &report.problems {
            let file = format!("{}.", p.id);
            assert!(p.message.contains(&file), "names the file: {}", p.message);
        }
        let lines = report.lines(1).join("\n");
        assert!(lines.contains("3 frames have problems"), "{lines}");
        assert!(lines.contains("image missing: 1 frames"), "{lines}");
    }
}
