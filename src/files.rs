//! Writing result files so that an interrupted run never leaves a half-written one.

use std::path::{Path, PathBuf};

/// A file or folder that could not be read, written or created, naming it.
#[derive(Debug, thiserror::Error)]
#[error("{action} {}", path.display())]
pub struct FileError {
    /// What was being done (`creating`, `reading`, `writing`).
    pub action: &'static str,
    /// The file or folder.
    pub path: PathBuf,
    /// The system's error.
    #[source]
    pub error: std::io::Error,
}

impl FileError {
    /// The error of `action` on `path`, for `map_err`.
    pub fn at(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> FileError {
        let path = path.to_path_buf();
        move |error| FileError {
            action,
            path,
            error,
        }
    }
}

/// [`write_atomic`] with the error naming `path`.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomic(path, bytes).map_err(FileError::at("writing", path))
}

/// [`write_png_atomic`] with the error naming `path`.
pub fn write_png(path: &Path, image: &image::RgbImage) -> Result<(), FileError> {
    write_png_atomic(path, image).map_err(FileError::at("writing", path))
}

/// Creates the folder `path` and its parents, the error naming it.
pub fn create_dir(path: &Path) -> Result<(), FileError> {
    std::fs::create_dir_all(path).map_err(FileError::at("creating", path))
}

/// Writes `bytes` to `path` through a temporary file in the same folder, synced and renamed
/// over the target: readers see the old file or the new one, never a torn one
/// ([`anchordist_weights::write_atomic`], which also removes the temporaries of killed writers).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    anchordist_weights::write_atomic(path, |w| w.write_all(bytes))
}

/// Encodes `image` as a PNG and writes it with [`write_atomic`].
pub fn write_png_atomic(path: &Path, image: &image::RgbImage) -> std::io::Result<()> {
    use image::ImageEncoder as _;
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(std::io::Error::other)?;
    write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("anchordist-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("out.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        assert!(write_atomic(&dir.join("missing/x"), b"").is_err());
        let missing = dir.join("missing/x");
        let e = write_file(&missing, b"").unwrap_err();
        assert_eq!(e.to_string(), format!("writing {}", missing.display()));
        assert_eq!(e.path, missing);
        let e = create_dir(&path.join("under-a-file")).unwrap_err();
        assert_eq!(e.action, "creating");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
