//! A fresh folder under the system's temporary directory for one test, removed when dropped.

use std::path::PathBuf;

/// The folder `anchordist-{name}-{process id}`, emptied first.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        let dir = std::env::temp_dir().join(format!("anchordist-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    /// `sub` under the folder.
    pub fn path(&self, sub: &str) -> PathBuf {
        self.0.join(sub)
    }

    /// `sub` under the folder, as a command-line argument.
    pub fn str(&self, sub: &str) -> String {
        self.path(sub).to_str().unwrap().to_string()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
