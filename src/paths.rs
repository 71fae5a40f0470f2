//! Path safety for commands that write: an output never equals, contains or lies inside one
//! of the command's inputs, nor lies inside a KITTI dataset's folders or split lists, and an
//! existing dataset or model is replaced only when the caller says so (`--force`).
//!
//! Paths are compared after resolving symbolic links, `.` and `..`: an output that does not
//! exist yet is resolved through its nearest existing ancestor. On Unix two existing paths that
//! name the same file through hard links are the same file too.

use std::fmt;
use std::io;
use std::path::{Component, Path, PathBuf};

/// How an output relates to an input it may not be written over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overlap {
    /// The output is the input (the same path, or the same file through a link).
    Same,
    /// The output lies inside the input folder.
    Inside,
    /// The output is a folder that holds the input.
    Contains,
}

impl fmt::Display for Overlap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Overlap::Same => "is the same as",
            Overlap::Inside => "lies inside",
            Overlap::Contains => "contains",
        })
    }
}

/// Why an output may not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PathError {
    /// The output overlaps an input: writing it could destroy the input.
    #[error(
        "{output_role} {} {overlap} {input_role} {}: writing there could destroy the input; \
         choose another {output_role}",
        output.display(),
        input.display()
    )]
    Aliases {
        /// The output's flag, e.g. `--out`.
        output_role: String,
        /// The output as given.
        output: PathBuf,
        /// How they overlap.
        overlap: Overlap,
        /// The input's flag, e.g. `--weights`, or what the input is.
        input_role: String,
        /// The input as given (or found).
        input: PathBuf,
    },
    /// The output already holds a dataset, model or run.
    #[error(
        "{} already exists ({what}); pass --force to overwrite it, or choose another path",
        path.display()
    )]
    Exists {
        /// The output.
        path: PathBuf,
        /// What is there, e.g. `a model file`.
        what: String,
    },
    /// The output's folder could not be inspected.
    #[error("{}: {error}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// The system's error.
        error: io::Error,
    },
}

/// An output or input of a command: the flag that named it and the path.
pub type Role<'a> = (&'a str, &'a Path);

/// Refuses `output` when it equals, contains or lies inside one of `inputs`; when it equals
/// or contains one of the dataset roots `datasets`, or lies inside their `ImageSets`; or when
/// it lies inside any KITTI split folder (one holding `image_2` and `label_2`), those folders
/// included. Other files beside a dataset's folders (a contact sheet, a run) are allowed.
/// Nothing is created or written.
pub fn check_output(
    output: Role<'_>,
    inputs: &[Role<'_>],
    datasets: &[Role<'_>],
) -> Result<(), PathError> {
    let (output_role, output_path) = output;
    let resolved_output = resolve(output_path)?;
    let aliases = |overlap, input_role: &str, input: &Path| PathError::Aliases {
        output_role: output_role.into(),
        output: output_path.to_path_buf(),
        overlap,
        input_role: input_role.into(),
        input: input.to_path_buf(),
    };
    for &(data_role, data_path) in datasets {
        let root = resolve(data_path)?;
        match overlap(&resolved_output, &root) {
            Some(Overlap::Inside) if !resolved_output.starts_with(root.join("ImageSets")) => {}
            Some(overlap) => return Err(aliases(overlap, data_role, data_path)),
            None => {}
        }
    }
    for &(input_role, input_path) in inputs {
        let resolved_input = resolve(input_path)?;
        if let Some(overlap) = overlap(&resolved_output, &resolved_input) {
            return Err(aliases(overlap, input_role, input_path));
        }
    }
    if let Some(split) = kitti_split_holding(&resolved_output) {
        return Err(aliases(Overlap::Inside, "the KITTI dataset folder", &split));
    }
    Ok(())
}

/// Refuses to replace an existing file or non-empty folder at `path` (`what` it is, e.g. `a
/// model file`) unless `force`.
pub fn check_replace(path: &Path, what: &str, force: bool) -> Result<(), PathError> {
    if force || !holds_something(path)? {
        return Ok(());
    }
    Err(PathError::Exists {
        path: path.to_path_buf(),
        what: what.into(),
    })
}

/// Whether `path` is an existing file, or a folder with at least one entry.
fn holds_something(path: &Path) -> Result<bool, PathError> {
    let io_error = |error| PathError::Io {
        path: path.to_path_buf(),
        error,
    };
    match std::fs::metadata(path) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(io_error(e)),
        Ok(m) if m.is_dir() => Ok(std::fs::read_dir(path).map_err(io_error)?.next().is_some()),
        Ok(_) => Ok(true),
    }
}

/// How the resolved `output` overlaps the resolved `input`, if it does.
fn overlap(output: &Path, input: &Path) -> Option<Overlap> {
    if output == input || same_file(output, input) {
        Some(Overlap::Same)
    } else if output.starts_with(input) {
        Some(Overlap::Inside)
    } else if input.starts_with(output) {
        Some(Overlap::Contains)
    } else {
        None
    }
}

#[cfg(unix)]
fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt as _;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_a: &Path, _b: &Path) -> bool {
    false
}

/// The KITTI split folder (one that holds both `image_2` and `label_2`) that `path` lies
/// inside, `path` itself or one of its folders included.
fn kitti_split_holding(path: &Path) -> Option<PathBuf> {
    path.ancestors()
        .find(|a| a.join("image_2").is_dir() && a.join("label_2").is_dir())
        .map(Path::to_path_buf)
}

/// `path` made absolute, with symbolic links, `.` and `..` resolved: the longest existing
/// prefix by the file system, the rest (which cannot hold links) by its names.
pub fn resolve(path: &Path) -> Result<PathBuf, PathError> {
    let absolute = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()
            .map_err(|error| PathError::Io {
                path: path.to_path_buf(),
                error,
            })?
            .join(path)
    };
    let components: Vec<Component<'_>> = absolute.components().collect();
    for existing in (1..=components.len()).rev() {
        let prefix: PathBuf = components[..existing].iter().collect();
        let Ok(mut resolved) = prefix.canonicalize() else {
            continue;
        };
        for component in &components[existing..] {
            match component {
                Component::ParentDir => {
                    resolved.pop();
                }
                Component::Normal(name) => resolved.push(name),
                Component::CurDir | Component::RootDir | Component::Prefix(_) => {}
            }
        }
        return Ok(resolved);
    }
    Ok(absolute)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("anchordist-paths-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.canonicalize().unwrap()
    }

    #[test]
    fn an_output_over_an_input_is_refused_and_a_separate_one_is_not() {
        let dir = scratch("overlap");
        let model = dir.join("m.adw");
        std::fs::write(&model, b"model").unwrap();
        let input = [("--weights", model.as_path())];
        let refused = |out: &Path| check_output(("--out", out), &input, &[]).unwrap_err();
        let e = refused(&model);
        assert!(
            matches!(
                e,
                PathError::Aliases {
                    overlap: Overlap::Same,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("m.adw"), "{e}");
        // The same file through `..` of a folder that does not exist yet, and through a folder.
        assert!(matches!(
            refused(&dir.join("new/../m.adw")),
            PathError::Aliases {
                overlap: Overlap::Same,
                ..
            }
        ));
        assert!(matches!(
            refused(&dir),
            PathError::Aliases {
                overlap: Overlap::Contains,
                ..
            }
        ));
        let frames = dir.join("frames");
        std::fs::create_dir_all(&frames).unwrap();
        let e =
            check_output(("--out", &frames.join("a/b")), &[("--dir", &frames)], &[]).unwrap_err();
        assert!(matches!(
            e,
            PathError::Aliases {
                overlap: Overlap::Inside,
                ..
            }
        ));
        check_output(("--out", &dir.join("other.adw")), &input, &[]).unwrap();
        check_output(
            ("--out", &dir.join("annotated")),
            &[("--dir", &frames)],
            &[],
        )
        .unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn links_to_an_input_are_the_input() {
        let dir = scratch("links");
        let model = dir.join("m.adw");
        std::fs::write(&model, b"model").unwrap();
        std::os::unix::fs::symlink(&model, dir.join("soft.adw")).unwrap();
        std::fs::hard_link(&model, dir.join("hard.adw")).unwrap();
        for link in ["soft.adw", "hard.adw"] {
            let e = check_output(("--out", &dir.join(link)), &[("--weights", &model)], &[]);
            assert!(
                matches!(
                    e,
                    Err(PathError::Aliases {
                        overlap: Overlap::Same,
                        ..
                    })
                ),
                "{link}: {e:?}"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn outputs_inside_a_kitti_dataset_or_over_its_root_are_refused() {
        let dir = scratch("kitti");
        for sub in ["image_2", "label_2", "calib"] {
            std::fs::create_dir_all(dir.join("training").join(sub)).unwrap();
        }
        std::fs::create_dir_all(dir.join("ImageSets")).unwrap();
        let e =
            check_output(("--kitti-results", &dir.join("training/label_2")), &[], &[]).unwrap_err();
        assert!(e.to_string().contains("KITTI dataset"), "{e}");
        check_output(("--out", &dir.join("results")), &[], &[]).unwrap();
        let data = [("--data", dir.as_path())];
        for refused in [
            dir.clone(),
            dir.join("ImageSets/val.txt"),
            dir.join("training"),
        ] {
            assert!(
                check_output(("--out", &refused), &[], &data).is_err(),
                "{}",
                refused.display()
            );
        }
        check_output(("--out", &dir.join("runs/car")), &[], &data).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn existing_outputs_are_replaced_only_when_forced() {
        let dir = scratch("replace");
        check_replace(&dir.join("missing"), "a non-empty folder", false).unwrap();
        check_replace(&dir, "a non-empty folder", false).unwrap();
        std::fs::write(dir.join("x"), b"").unwrap();
        let e = check_replace(&dir, "a non-empty folder", false).unwrap_err();
        assert!(e.to_string().contains("--force"), "{e}");
        check_replace(&dir, "a non-empty folder", true).unwrap();
        assert!(check_replace(&dir.join("x"), "a model file", false).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
