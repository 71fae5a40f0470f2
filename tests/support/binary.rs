//! Runs the `anchordist` binary for an integration test (included by path in each test binary
//! that needs it).

#![allow(dead_code)] // each test binary uses the part it needs

use std::ffi::OsStr;
use std::process::Command;

/// What one run of the binary gave.
pub struct Run {
    /// Its exit code; `None` when a signal ended it.
    pub code: Option<i32>,
    /// Its standard output.
    pub stdout: String,
    /// Its standard error.
    pub stderr: String,
}

impl Run {
    /// Whether it exited with 0.
    pub fn ok(&self) -> bool {
        self.code == Some(0)
    }

    /// Standard output, then standard error: what a failing assertion shows.
    pub fn text(&self) -> String {
        format!("{}{}", self.stdout, self.stderr)
    }
}

/// Runs the binary with `args`.
pub fn run<S: AsRef<OsStr>>(args: impl IntoIterator<Item = S>) -> Run {
    output(Command::new(env!("CARGO_BIN_EXE_anchordist")).args(args))
}

/// Runs `command` (the binary, or a wrapper of it) to its end.
pub fn output(command: &mut Command) -> Run {
    let out = command.output().expect("the anchordist binary runs");
    Run {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}
