//! KITTI 3D object labels and calibration (docs/method.md §8): parsing, validation and writing.
//!
//! Writing uses Rust's shortest round-trip float formatting, so that a written file reads back
//! bit-exactly; KITTI's own two-decimal files parse as well.

use std::fmt::Write as _;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use crate::boxes::{BBox, Dimensions, ObjectClass};

/// Label and calibration files larger than this are refused before reading: the largest KITTI
/// label file is a few kilobytes, and a bounded read keeps a wrong path (a video, a device)
/// from exhausting memory.
pub const MAX_TEXT_FILE_BYTES: u64 = 16 << 20;

/// One line of a KITTI `label_2` file: 15 fields, plus a 16th (score) in result files.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Field 1, `type`: `Car`, `Van`, `Truck`, `Pedestrian`, `Person_sitting`, `Cyclist`,
    /// `Tram`, `Misc` or `DontCare`.
    pub class: String,
    /// Field 2: fraction of the object outside the image, 0..1 (-1 for DontCare).
    pub truncated: f32,
    /// Field 3: 0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown (-1 for DontCare).
    pub occluded: i32,
    /// Field 4: observation angle in radians, -pi..pi.
    pub alpha: f32,
    /// Fields 5-8: 2D box in pixels of the left colour image.
    pub bbox: BBox,
    /// Fields 9-11: height, width, length in metres.
    pub dimensions: Dimensions,
    /// Fields 12-14: bottom centre of the 3D box in rectified camera coordinates, metres.
    pub location: [f32; 3],
    /// Field 15: rotation around the camera's y axis, -pi..pi.
    pub rotation_y: f32,
    /// Field 16, only in result files: detection confidence.
    pub score: Option<f32>,
}

impl Object {
    /// The class, parsed from [`Object::class`]; `None` for a name KITTI does not define
    /// (never the case for an object returned by [`parse_label_line`]).
    pub fn object_class(&self) -> Option<ObjectClass> {
        ObjectClass::parse(&self.class)
    }

    /// Whether this line marks an unlabelled region rather than an object.
    pub fn is_dont_care(&self) -> bool {
        self.class == ObjectClass::DontCare.name()
    }
}

/// A KITTI `calib/NNNNNN.txt` file. Matrices are row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// `P0`..`P3`: 3x4 projection matrices of the four cameras after rectification; `P2` is the
    /// left colour camera of `image_2`.
    pub p: [[f64; 12]; 4],
    /// `R0_rect`: 3x3 rectifying rotation of the reference camera.
    pub r0_rect: [f64; 9],
    /// `Tr_velo_to_cam`: 3x4 rigid transform from the Velodyne to the reference camera.
    pub tr_velo_to_cam: [f64; 12],
    /// `Tr_imu_to_velo`: 3x4 rigid transform from the IMU to the Velodyne.
    pub tr_imu_to_velo: [f64; 12],
}

/// Names of the 16 label fields, 1-based in messages as in KITTI's devkit documentation.
const FIELD_NAMES: [&str; 16] = [
    "type",
    "truncated",
    "occluded",
    "alpha",
    "left",
    "top",
    "right",
    "bottom",
    "height",
    "width",
    "length",
    "x",
    "y",
    "z",
    "rotation_y",
    "score",
];

/// What is wrong with one label line; [`DataError::Label`] adds the file and line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LabelFieldError {
    /// Not 15 or 16 whitespace-separated fields.
    #[error("expected 15 fields (16 with a score), found {found}")]
    FieldCount {
        /// The number of fields on the line.
        found: usize,
    },
    /// Field 1 is not one of KITTI's class names.
    #[error("field 1 (type) is not a KITTI class: {text:?} (expected one of Car, Van, Truck, Pedestrian, Person_sitting, Cyclist, Tram, Misc, DontCare)")]
    UnknownClass {
        /// The text of the field.
        text: String,
    },
    /// A numeric field does not parse.
    #[error("field {field} ({name}) is not a number: {text:?}")]
    NotANumber {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The text of the field.
        text: String,
    },
    /// The occlusion field is not an integer.
    #[error("field {field} ({name}) is not an integer: {text:?}")]
    NotAnInteger {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The text of the field.
        text: String,
    },
    /// A field parses to NaN or an infinity.
    #[error("field {field} ({name}) is not finite: {text:?}")]
    NotFinite {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The text of the field.
        text: String,
    },
    /// A dimension of an object (not DontCare) is negative.
    #[error("field {field} ({name}) is negative: {value}")]
    Negative {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The value.
        value: f32,
    },
    /// A field of an object (not DontCare) is outside its documented range.
    #[error("field {field} ({name}) is {value}, outside {expected}")]
    OutOfRange {
        /// 1-based field number.
        field: usize,
        /// Field name.
        name: &'static str,
        /// The value, as written.
        value: String,
        /// The allowed range, in words.
        expected: &'static str,
    },
    /// `right < left` or `bottom < top`.
    #[error(
        "field {field} ({name}) is {value}, less than field {other_field} ({other_name}) {other}"
    )]
    InvertedBox {
        /// 1-based number of the right or bottom field.
        field: usize,
        /// Its name.
        name: &'static str,
        /// Its value.
        value: f32,
        /// 1-based number of the left or top field.
        other_field: usize,
        /// Its name.
        other_name: &'static str,
        /// Its value.
        other: f32,
    },
}

/// What is wrong with a calibration file; [`DataError::Calib`] adds the file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CalibFieldError {
    /// One of the seven keys is absent.
    #[error("missing key {key}:")]
    MissingKey {
        /// The key, without its colon.
        key: &'static str,
    },
    /// A key appears twice.
    #[error("line {line}: key {key}: appears a second time")]
    DuplicateKey {
        /// 1-based line number.
        line: usize,
        /// The key.
        key: &'static str,
    },
    /// A non-empty line has no `key:` prefix.
    #[error("line {line}: expected `KEY: values`, found {text:?}")]
    NoKey {
        /// 1-based line number.
        line: usize,
        /// The line, shortened.
        text: String,
    },
    /// A matrix has the wrong number of values.
    #[error("line {line}: key {key}: expected {expected} values, found {found}")]
    ValueCount {
        /// 1-based line number.
        line: usize,
        /// The key.
        key: &'static str,
        /// Values required (12 for 3x4, 9 for 3x3).
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// A matrix entry does not parse, or is NaN or infinite.
    #[error("line {line}: key {key}: value {index} is not a finite number: {text:?}")]
    NotANumber {
        /// 1-based line number.
        line: usize,
        /// The key.
        key: &'static str,
        /// 1-based position of the value on the line.
        index: usize,
        /// The text of the value.
        text: String,
    },
    /// The camera's projection has a focal length that is not positive: 0 puts every point at
    /// infinity, a negative one mirrors the image.
    #[error(
        "line {line}: key P2: focal lengths fx {fx} and fy {fy} (values 1 and 6) must be positive"
    )]
    FocalLength {
        /// 1-based line number.
        line: usize,
        /// fx, value 1 of `P2`.
        fx: f64,
        /// fy, value 6 of `P2`.
        fy: f64,
    },
}

/// An error reading or writing a dataset file; every message names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// A file that the dataset needs does not exist.
    #[error("{}: {what} not found", path.display())]
    Missing {
        /// The path looked for.
        path: PathBuf,
        /// What the file was for, e.g. `calib file`.
        what: &'static str,
    },
    /// Reading or writing failed for another reason.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// A file is larger than the configured limit.
    #[error("{}: {size} bytes, more than the limit of {limit} bytes", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size in bytes.
        size: u64,
        /// The limit.
        limit: u64,
    },
    /// A text file is not UTF-8.
    #[error("{}: not UTF-8 text", path.display())]
    NotText {
        /// The file.
        path: PathBuf,
    },
    /// A malformed label line.
    #[error("{}:{line}: {error}", file.display())]
    Label {
        /// The label file.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        error: LabelFieldError,
    },
    /// A malformed calibration file.
    #[error("{}: {error}", file.display())]
    Calib {
        /// The calibration file.
        file: PathBuf,
        /// What is wrong.
        error: CalibFieldError,
    },
    /// A malformed split file line.
    #[error("{}:{line}: expected a frame id (letters, digits, `_` or `-`), found {text:?}", file.display())]
    SplitLine {
        /// The split file.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The line, shortened.
        text: String,
    },
    /// An image whose header announces more pixels than allowed.
    #[error("{}: image is {width}x{height}, larger than the limit of {max_width}x{max_height}", path.display())]
    ImageTooLarge {
        /// The image file.
        path: PathBuf,
        /// Width from the header.
        width: u32,
        /// Height from the header.
        height: u32,
        /// Largest width allowed.
        max_width: u32,
        /// Largest height allowed.
        max_height: u32,
    },
    /// An image that does not decode (truncated, corrupt, not a PNG).
    #[error("{}: cannot decode image: {error}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        error: image::ImageError,
    },
    /// An image within the limits whose decoded pixels cannot be allocated.
    #[error(
        "{}: cannot allocate {} to decode a {width}x{height} image: not enough memory",
        path.display(), crate::network::memory::format_bytes(*bytes)
    )]
    ImageMemory {
        /// The image file.
        path: PathBuf,
        /// Width from the header.
        width: u32,
        /// Height from the header.
        height: u32,
        /// The bytes decoding it needs.
        bytes: u64,
    },
    /// More frames were bad (and skipped) than allowed, or every frame was.
    #[error(
        "{} of {total} frames are bad, more than the {:.3}% allowed (--max-bad-frames {max_fraction}): {first}",
        skipped, max_fraction * 100.0
    )]
    TooManyBadFrames {
        /// Frames skipped so far.
        skipped: usize,
        /// Frames in the dataset.
        total: usize,
        /// The fraction allowed.
        max_fraction: f64,
        /// The first skipped frames with their reasons.
        first: String,
    },
}

/// Shortens a line quoted in an error, so that a binary file does not flood the terminal.
fn shorten(text: &str) -> String {
    const MAX: usize = 60;
    match text.char_indices().nth(MAX) {
        Some((i, _)) => format!("{}...", &text[..i]),
        None => text.to_string(),
    }
}

fn parse_f32(fields: &[&str], i: usize) -> Result<f32, LabelFieldError> {
    let text = fields[i];
    let (field, name) = (i + 1, FIELD_NAMES[i]);
    let value: f32 = text.parse().map_err(|_| LabelFieldError::NotANumber {
        field,
        name,
        text: shorten(text),
    })?;
    if !value.is_finite() {
        return Err(LabelFieldError::NotFinite {
            field,
            name,
            text: shorten(text),
        });
    }
    Ok(value)
}

/// Parses one label line (15 fields, or 16 with a score) and validates it.
///
/// Checks on every line: field count, class name, numbers finite, `right >= left`,
/// `bottom >= top`. On objects other than DontCare (whose 3D fields are KITTI's -1 / -1000 /
/// -10 placeholders) also: dimensions >= 0, truncation in 0..=1, occlusion in 0..=3.
pub fn parse_label_line(line: &str) -> Result<Object, LabelFieldError> {
    let fields: Vec<&str> = line.split_ascii_whitespace().take(17).collect();
    if fields.len() != 15 && fields.len() != 16 {
        return Err(LabelFieldError::FieldCount {
            found: line.split_ascii_whitespace().count(),
        });
    }
    let class = ObjectClass::parse(fields[0]).ok_or_else(|| LabelFieldError::UnknownClass {
        text: shorten(fields[0]),
    })?;
    let mut v = [0.0f32; 16];
    for i in (1..fields.len()).filter(|&i| i != 2) {
        v[i] = parse_f32(&fields, i)?;
    }
    let occluded: i32 = fields[2]
        .parse()
        .map_err(|_| LabelFieldError::NotAnInteger {
            field: 3,
            name: FIELD_NAMES[2],
            text: shorten(fields[2]),
        })?;
    for (hi, lo) in [(6, 4), (7, 5)] {
        if v[hi] < v[lo] {
            return Err(LabelFieldError::InvertedBox {
                field: hi + 1,
                name: FIELD_NAMES[hi],
                value: v[hi],
                other_field: lo + 1,
                other_name: FIELD_NAMES[lo],
                other: v[lo],
            });
        }
    }
    if class != ObjectClass::DontCare {
        for i in 8..11 {
            if v[i] < 0.0 {
                return Err(LabelFieldError::Negative {
                    field: i + 1,
                    name: FIELD_NAMES[i],
                    value: v[i],
                });
            }
        }
        if !(0.0..=1.0).contains(&v[1]) {
            return Err(LabelFieldError::OutOfRange {
                field: 2,
                name: FIELD_NAMES[1],
                value: fields[1].to_string(),
                expected: "0..=1",
            });
        }
        if !(0..=3).contains(&occluded) {
            return Err(LabelFieldError::OutOfRange {
                field: 3,
                name: FIELD_NAMES[2],
                value: fields[2].to_string(),
                expected: "0..=3",
            });
        }
    }
    Ok(Object {
        class: class.name().to_string(),
        truncated: v[1],
        occluded,
        alpha: v[3],
        bbox: BBox {
            left: v[4],
            top: v[5],
            right: v[6],
            bottom: v[7],
        },
        dimensions: Dimensions {
            height: v[8],
            width: v[9],
            length: v[10],
        },
        location: [v[11], v[12], v[13]],
        rotation_y: v[14],
        score: (fields.len() == 16).then_some(v[15]),
    })
}

/// Writes one label line without a newline. `{}` of an f32 is its shortest representation that
/// parses back to the same bits, so [`parse_label_line`] returns `object` exactly.
pub fn format_label_line(object: &Object) -> String {
    let o = object;
    let mut s = format!(
        "{} {} {} {} {} {} {} {} {} {} {} {} {} {} {}",
        o.class,
        o.truncated,
        o.occluded,
        o.alpha,
        o.bbox.left,
        o.bbox.top,
        o.bbox.right,
        o.bbox.bottom,
        o.dimensions.height,
        o.dimensions.width,
        o.dimensions.length,
        o.location[0],
        o.location[1],
        o.location[2],
        o.rotation_y
    );
    if let Some(score) = o.score {
        let _ = write!(s, " {score}");
    }
    s
}

/// Reads a whole text file of at most [`MAX_TEXT_FILE_BYTES`], naming `what` if it is missing.
pub(crate) fn read_text(path: &Path, what: &'static str) -> Result<String, DataError> {
    let file = std::fs::File::open(path).map_err(|e| io_error(path, what, e))?;
    let mut bytes = Vec::new();
    // `take` bounds the read even where the metadata lies (pipes, /proc, growing files).
    file.take(MAX_TEXT_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| io_error(path, what, e))?;
    if bytes.len() as u64 > MAX_TEXT_FILE_BYTES {
        let size = std::fs::metadata(path).map_or(bytes.len() as u64, |m| m.len());
        return Err(DataError::TooLarge {
            path: path.to_path_buf(),
            size,
            limit: MAX_TEXT_FILE_BYTES,
        });
    }
    String::from_utf8(bytes).map_err(|_| DataError::NotText {
        path: path.to_path_buf(),
    })
}

/// Maps an I/O error to [`DataError::Missing`] when the file is absent, else [`DataError::Io`].
pub(crate) fn io_error(path: &Path, what: &'static str, e: std::io::Error) -> DataError {
    if e.kind() == std::io::ErrorKind::NotFound {
        DataError::Missing {
            path: path.to_path_buf(),
            what,
        }
    } else {
        DataError::Io {
            path: path.to_path_buf(),
            error: e,
        }
    }
}

/// Parses the text of a label file; `path` is only used in errors. Blank lines are skipped
/// (some tools end files with one); line numbers in errors count them.
pub fn parse_labels(text: &str, path: &Path) -> Result<Vec<Object>, DataError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            parse_label_line(l).map_err(|source| DataError::Label {
                file: path.to_path_buf(),
                line: i + 1,
                error: source,
            })
        })
        .collect()
}

/// Reads a `label_2` file (an empty file is a frame without objects).
pub fn read_labels(path: impl AsRef<Path>) -> Result<Vec<Object>, DataError> {
    let path = path.as_ref();
    parse_labels(&read_text(path, "label file")?, path)
}

/// Writes a `label_2` file, one line per object, each ending in a newline.
pub fn write_labels(path: impl AsRef<Path>, objects: &[Object]) -> Result<(), DataError> {
    let path = path.as_ref();
    let mut text = String::new();
    for o in objects {
        text.push_str(&format_label_line(o));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| io_error(path, "label file", e))
}

/// The keys of a calib file in KITTI's order, with the matrix size of each.
const CALIB_KEYS: [(&str, usize); 7] = [
    ("P0", 12),
    ("P1", 12),
    ("P2", 12),
    ("P3", 12),
    ("R0_rect", 9),
    ("Tr_velo_to_cam", 12),
    ("Tr_imu_to_velo", 12),
];

/// Names under which KITTI's tracking and raw calib files write the same matrices.
const CALIB_ALIASES: [(&str, &str); 3] = [
    ("R_rect", "R0_rect"),
    ("Tr_velo_cam", "Tr_velo_to_cam"),
    ("Tr_imu_velo", "Tr_imu_to_velo"),
];

impl Calib {
    /// Parses the text of a calib file; `path` is only used in errors. Unknown keys are
    /// ignored (derived datasets add their own); each of the seven keys must appear once.
    /// The aliases of KITTI's tracking files (`R_rect`, `Tr_velo_cam`, `Tr_imu_velo`) are read.
    pub fn parse(text: &str, path: &Path) -> Result<Calib, DataError> {
        let err = |source| DataError::Calib {
            file: path.to_path_buf(),
            error: source,
        };
        let mut values: [Option<Vec<f64>>; 7] = Default::default();
        let mut p2_line = 0;
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            if line.trim().is_empty() {
                continue;
            }
            let Some((key, rest)) = line.split_once(':') else {
                return Err(err(CalibFieldError::NoKey {
                    line: line_no,
                    text: shorten(line),
                }));
            };
            let key = key.trim();
            let key = CALIB_ALIASES
                .iter()
                .find(|(alias, _)| *alias == key)
                .map_or(key, |(_, k)| k);
            let Some(k) = CALIB_KEYS.iter().position(|(name, _)| *name == key) else {
                continue;
            };
            let (name, expected) = CALIB_KEYS[k];
            if values[k].is_some() {
                return Err(err(CalibFieldError::DuplicateKey {
                    line: line_no,
                    key: name,
                }));
            }
            let tokens: Vec<&str> = rest.split_ascii_whitespace().take(expected + 1).collect();
            if tokens.len() != expected {
                return Err(err(CalibFieldError::ValueCount {
                    line: line_no,
                    key: name,
                    expected,
                    found: rest.split_ascii_whitespace().count(),
                }));
            }
            let mut row = Vec::with_capacity(expected);
            for (j, t) in tokens.iter().enumerate() {
                match t.parse::<f64>() {
                    Ok(x) if x.is_finite() => row.push(x),
                    _ => {
                        return Err(err(CalibFieldError::NotANumber {
                            line: line_no,
                            key: name,
                            index: j + 1,
                            text: shorten(t),
                        }))
                    }
                }
            }
            if name == "P2" {
                p2_line = line_no;
            }
            values[k] = Some(row);
        }
        if let Some(p2) = &values[2] {
            let (fx, fy) = (p2[0], p2[5]);
            if fx <= 0.0 || fy <= 0.0 {
                return Err(err(CalibFieldError::FocalLength {
                    line: p2_line,
                    fx,
                    fy,
                }));
            }
        }
        let mut take = |k: usize| {
            values[k].take().ok_or_else(|| {
                err(CalibFieldError::MissingKey {
                    key: CALIB_KEYS[k].0,
                })
            })
        };
        let p12 = |v: Vec<f64>| -> [f64; 12] { v.try_into().expect("length checked above") };
        Ok(Calib {
            p: [p12(take(0)?), p12(take(1)?), p12(take(2)?), p12(take(3)?)],
            r0_rect: take(4)?.try_into().expect("length checked above"),
            tr_velo_to_cam: p12(take(5)?),
            tr_imu_to_velo: p12(take(6)?),
        })
    }

    /// The text of a calib file in KITTI's key order, each value in its shortest round-trip
    /// form, so that [`Calib::parse`] returns this calibration exactly.
    pub fn to_text(&self) -> String {
        let rows: [&[f64]; 7] = [
            &self.p[0],
            &self.p[1],
            &self.p[2],
            &self.p[3],
            &self.r0_rect,
            &self.tr_velo_to_cam,
            &self.tr_imu_to_velo,
        ];
        let mut s = String::new();
        for ((key, _), row) in CALIB_KEYS.iter().zip(rows) {
            s.push_str(key);
            s.push(':');
            for x in row {
                let _ = write!(s, " {x}");
            }
            s.push('\n');
        }
        s
    }

    /// `P2`, the projection of the left colour camera (`image_2`).
    pub fn p2(&self) -> &[f64; 12] {
        &self.p[2]
    }
}

/// Reads a `calib` file.
pub fn read_calib(path: impl AsRef<Path>) -> Result<Calib, DataError> {
    let path = path.as_ref();
    Calib::parse(&read_text(path, "calib file")?, path)
}

/// Writes a `calib` file.
pub fn write_calib(path: impl AsRef<Path>, calib: &Calib) -> Result<(), DataError> {
    let path = path.as_ref();
    std::fs::write(path, calib.to_text()).map_err(|e| io_error(path, "calib file", e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const CAR: &str =
        "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57";

    fn err(line: &str) -> String {
        parse_label_line(line).unwrap_err().to_string()
    }

    /// Replaces field `i` (1-based) of `CAR`.
    fn with_field(i: usize, text: &str) -> String {
        let mut f: Vec<&str> = CAR.split(' ').collect();
        f[i - 1] = text;
        f.join(" ")
    }

    #[test]
    fn parses_kitti_two_decimal_lines_and_dont_care() {
        let o = parse_label_line(CAR).unwrap();
        assert_eq!(o.object_class(), Some(ObjectClass::Car));
        assert_eq!(o.bbox.right, 423.81);
        assert_eq!(o.dimensions.length, 3.69);
        assert_eq!(o.location, [-16.53, 2.39, 58.49]);
        assert_eq!(o.score, None);
        let d = parse_label_line(
            "DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10",
        )
        .unwrap();
        assert!(d.is_dont_care());
        assert_eq!(d.occluded, -1);
        let scored = parse_label_line(&format!("{CAR} 0.93\r")).unwrap();
        assert_eq!(scored.score, Some(0.93));
    }

    #[test]
    fn each_malformed_field_is_named() {
        assert_eq!(
            err("Car 0 0 1"),
            "expected 15 fields (16 with a score), found 4"
        );
        assert!(err(&format!("{CAR} 1 2")).contains("found 17"));
        assert!(
            err(&with_field(1, "Cra")).starts_with("field 1 (type) is not a KITTI class: \"Cra\"")
        );
        assert_eq!(
            err(&with_field(5, "3x")),
            "field 5 (left) is not a number: \"3x\""
        );
        assert_eq!(
            err(&with_field(13, "NaN")),
            "field 13 (y) is not finite: \"NaN\""
        );
        assert_eq!(
            err(&with_field(4, "inf")),
            "field 4 (alpha) is not finite: \"inf\""
        );
        assert_eq!(
            err(&with_field(9, "-1.5")),
            "field 9 (height) is negative: -1.5"
        );
        assert_eq!(
            err(&with_field(11, "-0.1")),
            "field 11 (length) is negative: -0.1"
        );
        assert_eq!(
            err(&with_field(7, "300")),
            "field 7 (right) is 300, less than field 5 (left) 387.63"
        );
        assert_eq!(
            err(&with_field(8, "100")),
            "field 8 (bottom) is 100, less than field 6 (top) 181.54"
        );
        assert_eq!(
            err(&with_field(3, "0.5")),
            "field 3 (occluded) is not an integer: \"0.5\""
        );
        assert_eq!(
            err(&with_field(3, "4")),
            "field 3 (occluded) is 4, outside 0..=3"
        );
        assert_eq!(
            err(&with_field(2, "1.2")),
            "field 2 (truncated) is 1.2, outside 0..=1"
        );
        assert_eq!(
            err(&format!("{CAR} x")),
            "field 16 (score) is not a number: \"x\""
        );
    }

    #[test]
    fn file_errors_name_file_line_and_field() {
        let text = format!("{CAR}\n\n{}\n", with_field(9, "-1.5"));
        let e = parse_labels(&text, Path::new("label_2/000123.txt")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "label_2/000123.txt:3: field 9 (height) is negative: -1.5"
        );
        let e = read_labels("/nonexistent/label_2/000007.txt").unwrap_err();
        assert_eq!(
            e.to_string(),
            "/nonexistent/label_2/000007.txt: label file not found"
        );
    }

    #[test]
    fn garbage_never_panics() {
        for line in [
            "",
            " ",
            "\u{0}\u{1}",
            "Car",
            "ÄÖÜ 1 2 3 4 5 6 7 8 9 10 11 12 13 14",
        ] {
            assert!(parse_label_line(line).is_err());
        }
        let long = "1 ".repeat(100_000);
        assert!(err(&long).contains("found 100000"));
    }

    fn calib_text() -> String {
        let mut s = String::new();
        for (k, n) in CALIB_KEYS {
            s.push_str(k);
            s.push(':');
            for i in 0..n {
                // A positive focal length first, as every projection has.
                if i == 0 {
                    s.push_str(" 7.215000000000e+02");
                } else {
                    let _ = write!(s, " {}.000000000000e+00", i);
                }
            }
            s.push('\n');
        }
        s
    }

    #[test]
    fn calib_errors_name_file_and_key() {
        let p = Path::new("calib/000001.txt");
        let c = Calib::parse(&calib_text(), p).unwrap();
        assert_eq!(c.p2()[3], 3.0);
        let missing = calib_text().replace("Tr_imu_to_velo", "Other");
        assert_eq!(
            Calib::parse(&missing, p).unwrap_err().to_string(),
            "calib/000001.txt: missing key Tr_imu_to_velo:"
        );
        let short = calib_text().replace(" 11.000000000000e+00\nP3", "\nP3");
        assert_eq!(
            Calib::parse(&short, p).unwrap_err().to_string(),
            "calib/000001.txt: line 3: key P2: expected 12 values, found 11"
        );
        let nan = calib_text().replacen("5.000000000000e+00", "nan", 1);
        assert_eq!(
            Calib::parse(&nan, p).unwrap_err().to_string(),
            "calib/000001.txt: line 1: key P0: value 6 is not a finite number: \"nan\""
        );
        let dup = format!("{}P0: 1 2 3 4 5 6 7 8 9 10 11 12\n", calib_text());
        assert!(Calib::parse(&dup, p)
            .unwrap_err()
            .to_string()
            .contains("line 8: key P0: appears a second time"));
        assert!(Calib::parse("garbage\n", p)
            .unwrap_err()
            .to_string()
            .contains("line 1: expected `KEY: values`"));
        let aliased = calib_text().replace("R0_rect", "R_rect");
        assert_eq!(Calib::parse(&aliased, p).unwrap(), c);
        for (from, to) in [
            ("P2: 7.215000000000e+02", "P2: 0"),
            ("P2: 7.215000000000e+02", "P2: -721.5"),
            (
                "P2: 7.215000000000e+02 1.000000000000e+00 2.000000000000e+00 3.000000000000e+00 4.000000000000e+00 5.000000000000e+00",
                "P2: 721.5 1 2 3 4 -0",
            ),
        ] {
            let text = calib_text().replacen(from, to, 1);
            assert_ne!(text, calib_text());
            let e = Calib::parse(&text, p).unwrap_err().to_string();
            assert!(
                e.starts_with("calib/000001.txt: line 3: key P2: focal lengths fx"),
                "{e}"
            );
        }
    }

    fn finite() -> impl Strategy<Value = f32> {
        prop_oneof![
            any::<f32>().prop_filter("finite", |x| x.is_finite()),
            (-20000i32..20000).prop_map(|x| x as f32 / 100.0),
        ]
    }

    fn any_object() -> impl Strategy<Value = Object> {
        let class = prop::sample::select(ObjectClass::ALL.to_vec());
        (
            class,
            0.0f32..=1.0,
            0..=3i32,
            finite(),
            (finite(), finite(), 0.0f32..2000.0, 0.0f32..2000.0),
            (0.0f32..50.0, 0.0f32..50.0, 0.0f32..50.0),
            [finite(), finite(), finite()],
            finite(),
            proptest::option::of(finite()),
        )
            .prop_map(
                |(c, truncated, occluded, alpha, b, d, location, ry, score)| Object {
                    class: c.name().to_string(),
                    truncated,
                    occluded,
                    alpha,
                    // right and bottom are left and top plus a non-negative size; an infinite sum
                    // would not be a valid label, so clamp it.
                    bbox: BBox {
                        left: b.0,
                        top: b.1,
                        right: (b.0 + b.2).min(f32::MAX).max(b.0),
                        bottom: (b.1 + b.3).min(f32::MAX).max(b.1),
                    },
                    dimensions: Dimensions {
                        height: d.0,
                        width: d.1,
                        length: d.2,
                    },
                    location,
                    rotation_y: ry,
                    score,
                },
            )
    }

    fn same_bits(a: &Object, b: &Object) -> bool {
        let bits = |o: &Object| {
            [
                o.truncated,
                o.alpha,
                o.bbox.left,
                o.bbox.top,
                o.bbox.right,
                o.bbox.bottom,
                o.dimensions.height,
                o.dimensions.width,
                o.dimensions.length,
                o.location[0],
                o.location[1],
                o.location[2],
                o.rotation_y,
                o.score.unwrap_or(f32::NAN),
            ]
            .map(f32::to_bits)
        };
        a.class == b.class
            && a.occluded == b.occluded
            && a.score.is_some() == b.score.is_some()
            && bits(a) == bits(b)
    }

    proptest! {
        #[test]
        fn label_write_then_read_is_bit_exact(objects in prop::collection::vec(any_object(), 0..8)) {
            let text: String = objects.iter().map(|o| format_label_line(o) + "\n").collect();
            let back = parse_labels(&text, Path::new("x.txt")).unwrap();
            prop_assert_eq!(back.len(), objects.len());
            for (a, b) in objects.iter().zip(&back) {
                prop_assert!(same_bits(a, b), "{:?} != {:?}", a, b);
            }
        }

        #[test]
        fn calib_write_then_read_is_bit_exact(v in prop::collection::vec(
            any::<f64>().prop_filter("finite", |x| x.is_finite()), 81)) {
            let p12 = |o: usize| -> [f64; 12] { v[o..o + 12].try_into().unwrap() };
            // The camera's focal lengths positive, as parsing requires.
            let positive = |x: f64| if x == 0.0 { 1.0 } else { x.abs() };
            let mut p2 = p12(24);
            p2[0] = positive(p2[0]);
            p2[5] = positive(p2[5]);
            let c = Calib {
                p: [p12(0), p12(12), p2, p12(36)],
                r0_rect: v[48..57].try_into().unwrap(),
                tr_velo_to_cam: p12(57),
                tr_imu_to_velo: p12(69),
            };
            let back = Calib::parse(&c.to_text(), Path::new("c.txt")).unwrap();
            let bits = |c: &Calib| c.to_text(); // Display is injective on f64 bits, -0 included
            prop_assert_eq!(bits(&back), bits(&c));
            prop_assert_eq!(back, c);
        }

        #[test]
        fn arbitrary_lines_never_panic(line in ".{0,200}") {
            let _ = parse_label_line(&line);
            let _ = Calib::parse(&line, Path::new("c.txt"));
        }
    }
}
