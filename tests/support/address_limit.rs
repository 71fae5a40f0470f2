//! Runs a program under an address-space limit (`ulimit -v`, through `sh`), as a process of its
//! own so that the test harness is not limited: what an allocation failure does to it (an
//! abort is a signal) is then seen in its exit status.

#![allow(dead_code)] // each test binary uses the part it needs

use std::ffi::OsStr;
use std::process::Command;

/// The limit the hostile-input sweeps run under: 6 GiB, in KiB as `ulimit -v` takes it.
pub const LIMIT_KIB: u64 = 6 << 20;

/// `program` to be run under an address-space limit of `kib` KiB, or `None` (with a message on
/// stderr) where `sh` cannot set one.
pub fn limited(program: impl AsRef<OsStr>, kib: u64) -> Option<Command> {
    let script = format!("ulimit -v {kib} && exec \"$@\"");
    let probe = Command::new("sh")
        .args(["-c", &format!("ulimit -v {kib} && ulimit -v")])
        .output();
    let works = probe.is_ok_and(|out| {
        out.status.success() && String::from_utf8_lossy(&out.stdout).trim() == kib.to_string()
    });
    if !works {
        eprintln!("SKIPPED: `sh -c 'ulimit -v {kib}'` cannot limit the address space here");
        return None;
    }
    let mut command = Command::new("sh");
    command.args(["-c", &script, "sh"]).arg(program);
    Some(command)
}
