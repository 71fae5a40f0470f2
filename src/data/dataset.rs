//! A dataset in KITTI layout: a root with `training/{image_2,label_2,calib}` (or those folders
//! directly under the root), an optional split file, a class filter and a bad-frame policy.

use std::collections::HashSet;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use image::{ImageDecoder as _, RgbImage};

use super::kitti::{io_error, read_calib, read_labels, read_text, Calib, DataError, Object};
use crate::boxes::{BBox, ObjectClass};

/// Images beyond these limits are refused from their header, before any pixel is decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageLimits {
    /// Largest width in pixels.
    pub max_width: u32,
    /// Largest height in pixels.
    pub max_height: u32,
    /// Largest file size in bytes.
    pub max_bytes: u64,
}

impl Default for ImageLimits {
    /// 4096 x 4096 pixels and 64 MiB: three times KITTI's width, far below what would exhaust
    /// memory when a batch of them is decoded at once.
    fn default() -> Self {
        ImageLimits {
            max_width: 4096,
            max_height: 4096,
            max_bytes: 64 << 20,
        }
    }
}

/// How a dataset selects and checks its frames.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetConfig {
    /// The classes that are targets. Default: Car.
    pub classes: Vec<ObjectClass>,
    /// Also treat the class KITTI's evaluation counts as a neighbour of a selected class (Van
    /// for Car, Person_sitting for Pedestrian) as an ignore region rather than background, as
    /// that evaluation does. Default: true.
    pub neighbours_as_ignore: bool,
    /// Fail on the first bad frame instead of skipping it. Default: false.
    pub strict: bool,
    /// Size limits on images.
    pub limits: ImageLimits,
    /// Whether the split file may list a frame more than once. Default: refused.
    pub repeats: Repeats,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            classes: vec![ObjectClass::Car],
            neighbours_as_ignore: true,
            strict: false,
            limits: ImageLimits::default(),
            repeats: Repeats::Refused,
        }
    }
}

/// Whether a split file may list a frame more than once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Repeats {
    /// Each frame once, as evaluation, calibration and statistics count frames: a repeated id
    /// is an error naming the file and both lines (a repeat there would weigh a frame twice).
    Refused,
    /// A training split: each listing is one more showing of the frame per epoch (how a few
    /// frames are oversampled among many, as the few-shot recipes of docs/results/real do).
    Allowed,
}

/// What an ignore region stands for; KITTI's evaluation overlaps a detection with each
/// differently.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IgnoreKind {
    /// A `DontCare` box: a region whose objects are not labelled.
    DontCare,
    /// An object of a class KITTI counts as a neighbour of a selected one (Van for Car,
    /// Person_sitting for Pedestrian).
    Neighbour,
}

/// A region that neither training nor evaluation counts against the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IgnoreRegion {
    /// Its box.
    pub bbox: BBox,
    /// What it stands for.
    pub kind: IgnoreKind,
}

/// The labels of one frame after the class filter.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLabels {
    /// Objects of the selected classes.
    pub objects: Vec<Object>,
    /// Regions to ignore: DontCare boxes, and neighbour classes when configured.
    pub ignore: Vec<IgnoreRegion>,
    /// Every line of the file, unfiltered (for statistics over all classes).
    pub all: Vec<Object>,
}

/// A frame with everything needed to train on it.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The frame id, e.g. `000123`.
    pub id: String,
    /// The decoded `image_2` picture.
    pub image: RgbImage,
    /// Its calibration.
    pub calib: Calib,
    /// Its labels.
    pub labels: FrameLabels,
}

/// The fraction of a dataset's frames that may be bad (skipped) by default before the work
/// that reads them fails: 1%, so that a few unreadable frames of a large dataset do not stop a
/// run while a broken dataset (wrong label format, missing folder) does.
pub const DEFAULT_MAX_BAD_FRAMES: f64 = 0.01;

/// Frames that were skipped, with the reason for each.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BadFrames {
    /// `(frame id, error message)` in the order met (added to by [`BadFrames::record`]).
    pub skipped: Vec<(String, String)>,
    /// The ids in `skipped`, so that recording one is not a search of them all (a split of
    /// millions of missing frames).
    ids: HashSet<String>,
}

impl BadFrames {
    /// Records frame `id` as skipped for `reason`, unless it already is (a loader meets a
    /// frame every epoch; it counts once).
    pub fn record(&mut self, id: &str, reason: String) {
        if self.ids.insert(id.to_string()) {
            self.skipped.push((id.to_string(), reason));
        }
    }

    /// The number of skipped frames.
    pub fn len(&self) -> usize {
        self.skipped.len()
    }

    /// Whether no frame was skipped.
    pub fn is_empty(&self) -> bool {
        self.skipped.is_empty()
    }

    /// Whether these, out of `total` frames, are more than `max_fraction` of them, or all of
    /// them (nothing is left to work on, whatever the fraction allowed).
    pub fn too_many(&self, total: usize, max_fraction: f64) -> bool {
        let n = self.len();
        n > 0 && (n >= total || n as f64 > max_fraction * total as f64)
    }

    /// [`DataError::TooManyBadFrames`] when [`BadFrames::too_many`], naming the first frames
    /// and their reasons.
    pub fn check(&self, total: usize, max_fraction: f64) -> Result<(), DataError> {
        if !self.too_many(total, max_fraction) {
            return Ok(());
        }
        Err(DataError::TooManyBadFrames {
            skipped: self.len(),
            total,
            max_fraction,
            first: self.summary(3),
        })
    }

    /// The first `max` frames with their reasons on one line, and a count of the rest.
    pub fn summary(&self, max: usize) -> String {
        let mut s: Vec<String> = self
            .skipped
            .iter()
            .take(max)
            .map(|(id, e)| format!("frame {id}: {e}"))
            .collect();
        if self.len() > max {
            s.push(format!("and {} more", self.len() - max));
        }
        s.join("; ")
    }

    /// Warning lines for a terminal: the first `max` reasons and a count of the rest.
    pub fn warnings(&self, max: usize) -> Vec<String> {
        let mut out: Vec<String> = self
            .skipped
            .iter()
            .take(max)
            .map(|(id, e)| format!("warning: skipped frame {id}: {e}"))
            .collect();
        if self.skipped.len() > max {
            out.push(format!(
                "warning: ... and {} more skipped frames",
                self.skipped.len() - max
            ));
        }
        out
    }
}

/// A KITTI-layout dataset: where its files are and which frames it has.
#[derive(Debug, Clone)]
pub struct Dataset {
    image_dir: PathBuf,
    label_dir: PathBuf,
    calib_dir: PathBuf,
    frames: Vec<String>,
    config: DatasetConfig,
}

/// Frame ids are file stems; anything else in a split file is a mistake (a path, a typo).
fn is_frame_id(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// Reads a split file: one frame id per line; blank lines are skipped; an id may stand on
/// more than one line only where `repeats` allows it.
pub fn read_split(path: &Path, repeats: Repeats) -> Result<Vec<String>, DataError> {
    let text = read_text(path, "split file")?;
    let mut ids = Vec::new();
    let mut first_lines = std::collections::HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let id = line.trim();
        if id.is_empty() {
            continue;
        }
        if !is_frame_id(id) {
            return Err(DataError::SplitLine {
                file: path.to_path_buf(),
                line: i + 1,
                text: id.chars().take(60).collect(),
            });
        }
        if repeats == Repeats::Refused {
            if let Some(&first_line) = first_lines.get(id) {
                return Err(DataError::RepeatedFrame {
                    file: path.to_path_buf(),
                    line: i + 1,
                    id: id.to_string(),
                    first_line,
                });
            }
            first_lines.insert(id, i + 1);
        }
        ids.push(id.to_string());
    }
    Ok(ids)
}

/// The file extensions of the image formats read, in the order a frame's image is looked for:
/// PNG (KITTI's), then JPEG (what most cameras and other datasets give).
pub const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// Whether `path` names an image by its extension (any case).
pub fn is_image_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// The images of a folder, sorted, and the other files in it (skipped, sorted); sub-folders are
/// neither. A folder without any image is an error naming it.
pub fn list_images(dir: &Path) -> Result<(Vec<PathBuf>, Vec<PathBuf>), DataError> {
    let entries = std::fs::read_dir(dir).map_err(|e| io_error(dir, "folder", e))?;
    let (mut images, mut skipped) = (Vec::new(), Vec::new());
    for entry in entries {
        let path = entry.map_err(|e| io_error(dir, "folder", e))?.path();
        if path.is_dir() {
            continue;
        }
        if is_image_path(&path) {
            images.push(path);
        } else {
            skipped.push(path);
        }
    }
    if images.is_empty() {
        return Err(DataError::Missing {
            path: dir.to_path_buf(),
            what: "image (.png, .jpg or .jpeg) in the folder",
        });
    }
    images.sort();
    skipped.sort();
    Ok((images, skipped))
}

/// The sorted, distinct stems of the frame files in `dir` that `wanted` accepts.
fn list_stems(dir: &Path, wanted: impl Fn(&Path) -> bool) -> Result<Vec<String>, DataError> {
    let entries = std::fs::read_dir(dir).map_err(|e| io_error(dir, "folder", e))?;
    let mut ids = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| io_error(dir, "folder", e))?.path();
        if wanted(&path) {
            if let Some(stem) = path.file_stem().and_then(|s| s.to_str()) {
                if is_frame_id(stem) {
                    ids.push(stem.to_string());
                }
            }
        }
    }
    ids.sort();
    ids.dedup();
    Ok(ids)
}

impl Dataset {
    /// Opens the dataset at `root`. Its frames are those of `split` when given, else every
    /// `label_2/*.txt` (or every image of `image_2` when there are no labels), sorted; none is
    /// an error. Only the layout is checked here; each frame's files are checked when they
    /// are read.
    pub fn open(
        root: &Path,
        split: Option<&Path>,
        config: DatasetConfig,
    ) -> Result<Dataset, DataError> {
        let base = if root.join("training").is_dir() {
            root.join("training")
        } else {
            root.to_path_buf()
        };
        let (image_dir, label_dir, calib_dir) = (
            base.join("image_2"),
            base.join("label_2"),
            base.join("calib"),
        );
        if !label_dir.is_dir() && !image_dir.is_dir() {
            return Err(DataError::Missing {
                path: label_dir,
                what: "label_2 folder (KITTI layout: ROOT/training/label_2 or ROOT/label_2)",
            });
        }
        let frames = match split {
            Some(split) => read_split(split, config.repeats)?,
            None if label_dir.is_dir() => {
                list_stems(&label_dir, |p| p.extension().is_some_and(|e| e == "txt"))?
            }
            None => list_stems(&image_dir, is_image_path)?,
        };
        if frames.is_empty() {
            return Err(DataError::NoFrames {
                origin: split.unwrap_or(root).to_path_buf(),
            });
        }
        Ok(Dataset {
            image_dir,
            label_dir,
            calib_dir,
            frames,
            config,
        })
    }

    /// The frame ids, in split-file (or sorted) order.
    pub fn frames(&self) -> &[String] {
        &self.frames
    }

    /// The configuration.
    pub fn config(&self) -> &DatasetConfig {
        &self.config
    }

    /// `label_2/ID.txt`.
    pub fn label_path(&self, id: &str) -> PathBuf {
        self.label_dir.join(format!("{id}.txt"))
    }

    /// The image of frame `id`: the first of `image_2/ID.png`, `ID.jpg`, `ID.jpeg` that exists
    /// ([`IMAGE_EXTENSIONS`]), else `image_2/ID.png`, so that the error of reading it names the
    /// file KITTI's layout expects.
    pub fn image_path(&self, id: &str) -> PathBuf {
        IMAGE_EXTENSIONS
            .iter()
            .map(|ext| self.image_dir.join(format!("{id}.{ext}")))
            .find(|path| path.is_file())
            .unwrap_or_else(|| self.image_dir.join(format!("{id}.png")))
    }

    /// `calib/ID.txt`.
    pub fn calib_path(&self, id: &str) -> PathBuf {
        self.calib_dir.join(format!("{id}.txt"))
    }

    /// Splits a frame's objects into targets and ignore regions by the class filter.
    pub fn filter(&self, all: Vec<Object>) -> FrameLabels {
        let neighbour = |c: ObjectClass| match c {
            ObjectClass::Van => Some(ObjectClass::Car),
            ObjectClass::PersonSitting => Some(ObjectClass::Pedestrian),
            _ => None,
        };
        let mut objects = Vec::new();
        let mut ignore = Vec::new();
        for o in &all {
            let Some(class) = o.object_class() else {
                continue;
            };
            let kind = if class == ObjectClass::DontCare {
                Some(IgnoreKind::DontCare)
            } else if self.config.neighbours_as_ignore
                && neighbour(class).is_some_and(|n| self.config.classes.contains(&n))
            {
                Some(IgnoreKind::Neighbour)
            } else {
                None
            };
            if self.config.classes.contains(&class) {
                objects.push(o.clone());
            } else if let Some(kind) = kind {
                ignore.push(IgnoreRegion { bbox: o.bbox, kind });
            }
        }
        FrameLabels {
            objects,
            ignore,
            all,
        }
    }

    /// The labels of frame `id`.
    pub fn labels(&self, id: &str) -> Result<FrameLabels, DataError> {
        Ok(self.filter(read_labels(self.label_path(id))?))
    }

    /// The calibration of frame `id`.
    pub fn calib(&self, id: &str) -> Result<Calib, DataError> {
        read_calib(self.calib_path(id))
    }

    /// Labels, calibration and decoded image of frame `id`; labels and calibration are checked
    /// first, so that a broken text file costs no decoding.
    pub fn load(&self, id: &str) -> Result<Frame, DataError> {
        let labels = self.labels(id)?;
        let calib = self.calib(id)?;
        let image = read_image(&self.image_path(id), &self.config.limits)?;
        Ok(Frame {
            id: id.to_string(),
            image,
            calib,
            labels,
        })
    }

    /// Applies the bad-frame policy to the result of reading frame `id`: in strict mode the
    /// error is returned; otherwise it is recorded in `bad` (once per frame, so that a loader
    /// meeting the frame every epoch counts it once) and `Ok(None)` is returned.
    pub fn policy<T>(
        &self,
        id: &str,
        result: Result<T, DataError>,
        bad: &mut BadFrames,
    ) -> Result<Option<T>, DataError> {
        match result {
            Ok(v) => Ok(Some(v)),
            Err(e) if self.config.strict => Err(e),
            Err(e) => {
                bad.record(id, e.to_string());
                Ok(None)
            }
        }
    }

    /// The labels of every frame, under the bad-frame policy.
    pub fn all_labels(&self) -> Result<(Vec<(String, FrameLabels)>, BadFrames), DataError> {
        let mut bad = BadFrames::default();
        let mut out = Vec::with_capacity(self.frames.len());
        for id in &self.frames {
            if let Some(l) = self.policy(id, self.labels(id), &mut bad)? {
                out.push((id.clone(), l));
            }
        }
        Ok((out, bad))
    }

    /// The first `n` frames of the split that load (fewer when fewer do), under the bad-frame
    /// policy, with the frames passed over before them.
    pub fn first_frames(&self, n: usize) -> Result<(Vec<Frame>, BadFrames), DataError> {
        let mut bad = BadFrames::default();
        let mut frames = Vec::with_capacity(n.min(self.frames.len()));
        for id in &self.frames {
            if frames.len() == n {
                break;
            }
            if let Some(f) = self.policy(id, self.load(id), &mut bad)? {
                frames.push(f);
            }
        }
        Ok((frames, bad))
    }
}

/// The first bytes of every PNG file.
const PNG_SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";

/// Width and height from a PNG's IHDR chunk, which the format puts first: the signature, the
/// chunk's length and type, then width and height big-endian. Reading these 24 bytes ourselves
/// keeps the size check independent of how much a decoder reads ahead. `None` when the file
/// does not start like a PNG; the decoder then says what it is.
fn png_header_size(path: &Path) -> Result<Option<(u32, u32)>, DataError> {
    let mut head = [0u8; 24];
    let mut file = std::fs::File::open(path).map_err(|e| io_error(path, "image", e))?;
    match file.read_exact(&mut head) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(io_error(path, "image", e)),
    }
    if &head[..8] != PNG_SIGNATURE || &head[12..16] != b"IHDR" {
        return Ok(None);
    }
    let word = |i: usize| u32::from_be_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
    Ok(Some((word(16), word(20))))
}

/// Width and height of an image (PNG or JPEG, told by its content), checked against `limits`
/// (file size, then the dimensions in its header) without decoding any pixel.
pub fn image_size(path: &Path, limits: &ImageLimits) -> Result<(u32, u32), DataError> {
    let meta = std::fs::metadata(path).map_err(|e| io_error(path, "image", e))?;
    if meta.len() > limits.max_bytes {
        return Err(DataError::TooLarge {
            path: path.to_path_buf(),
            size: meta.len(),
            limit: limits.max_bytes,
        });
    }
    let (width, height) = match png_header_size(path)? {
        Some(size) => size,
        None => image::ImageReader::open(path)
            .map_err(|e| io_error(path, "image", e))?
            .with_guessed_format()
            .map_err(|e| io_error(path, "image", e))?
            .into_dimensions()
            .map_err(|source| DataError::Image {
                path: path.to_path_buf(),
                error: source,
            })?,
    };
    if width > limits.max_width || height > limits.max_height {
        return Err(DataError::ImageTooLarge {
            path: path.to_path_buf(),
            width,
            height,
            max_width: limits.max_width,
            max_height: limits.max_height,
        });
    }
    Ok((width, height))
}

/// Decodes an image as 8-bit RGB after [`image_size`] has accepted its header. The decoder is
/// also given the limits, so that a header that lies cannot make it allocate more.
pub fn read_image(path: &Path, limits: &ImageLimits) -> Result<RgbImage, DataError> {
    let (width, height) = image_size(path, limits)?;
    let image_err = |source| DataError::Image {
        path: path.to_path_buf(),
        error: source,
    };
    let mut reader = image::ImageReader::open(path)
        .map_err(|e| io_error(path, "image", e))?
        .with_guessed_format()
        .map_err(|e| io_error(path, "image", e))?;
    let mut decoder_limits = image::Limits::default();
    decoder_limits.max_image_width = Some(limits.max_width);
    decoder_limits.max_image_height = Some(limits.max_height);
    // 16-bit RGBA is the widest PNG (a JPEG decodes to at most 4 bytes a pixel); allow its
    // buffer and the RGB copy made from it.
    decoder_limits.max_alloc = Some(width as u64 * height as u64 * 8 * 2 + (1 << 20));
    reader.limits(decoder_limits);
    // The decoder and the conversion to RGB allocate their buffers infallibly: the memory
    // they need is reserved here first, fallibly, so that an image too large for the process
    // is an error naming it instead of an abort.
    let decoder = reader.into_decoder().map_err(image_err)?;
    let bytes = decoder
        .total_bytes()
        .saturating_add(width as u64 * height as u64 * 3);
    let mut probe: Vec<u8> = Vec::new();
    probe
        .try_reserve_exact(usize::try_from(bytes).unwrap_or(usize::MAX))
        .map_err(|_| DataError::ImageMemory {
            path: path.to_path_buf(),
            width,
            height,
            bytes,
        })?;
    drop(probe);
    Ok(image::DynamicImage::from_decoder(decoder)
        .map_err(image_err)?
        .into_rgb8())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::{write_dataset, DatasetSpec};
    use crate::Threads;

    #[test]
    fn a_bad_frame_is_recorded_once_with_its_first_reason() {
        let mut bad = BadFrames::default();
        for i in 0..1000 {
            bad.record(&format!("{:06}", i % 10), format!("reason {i}"));
        }
        assert_eq!(bad.len(), 10);
        assert_eq!(
            bad.skipped[3],
            ("000003".to_string(), "reason 3".to_string())
        );
    }

    #[test]
    fn a_split_repeats_a_frame_only_where_repeats_are_allowed() {
        let dir = std::env::temp_dir().join(format!("anchordist-repeats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("train.txt");
        std::fs::write(&path, "000001\n000002\n\n000001\n000003\n").unwrap();
        assert_eq!(
            read_split(&path, Repeats::Allowed).unwrap(),
            ["000001", "000002", "000001", "000003"]
        );
        let e = read_split(&path, Repeats::Refused).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "{}:4: frame 000001 is listed again (first on line 1): this use of the split \
                 counts each frame once (only training may repeat a frame, to show it more often)",
                path.display()
            )
        );
        std::fs::write(&path, "000001\n000002\n").unwrap();
        assert_eq!(
            read_split(&path, Repeats::Refused).unwrap(),
            ["000001", "000002"]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn first_frames_pass_over_bad_ones_unless_strict() {
        let dir =
            std::env::temp_dir().join(format!("anchordist-first-frames-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        write_dataset(
            &dir,
            &DatasetSpec::clean(4, 96, 64),
            &Threads::single(),
            &|| {},
        )
        .unwrap();
        let open = |strict| {
            let config = DatasetConfig {
                strict,
                ..DatasetConfig::default()
            };
            Dataset::open(&dir, None, config).unwrap()
        };
        let dataset = open(false);
        let ids = dataset.frames().to_vec();
        let (frames, bad) = dataset.first_frames(2).unwrap();
        let loaded: Vec<&str> = frames.iter().map(|f| f.id.as_str()).collect();
        assert_eq!(loaded, [ids[0].as_str(), ids[1].as_str()]);
        assert!(bad.is_empty());
        std::fs::remove_file(dataset.image_path(&ids[1])).unwrap();
        let (frames, bad) = dataset.first_frames(2).unwrap();
        let loaded: Vec<&str> = frames.iter().map(|f| f.id.as_str()).collect();
        assert_eq!(loaded, [ids[0].as_str(), ids[2].as_str()]);
        assert_eq!(bad.len(), 1);
        let (frames, bad) = dataset.first_frames(10).unwrap();
        assert_eq!((frames.len(), bad.len()), (ids.len() - 1, 1));
        assert!(open(true).first_frames(2).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
