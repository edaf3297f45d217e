//! Helpers shared by the command-line tests: the binary, the shared data beside the
//! repository, and the check that a run succeeded.

// Each test binary uses its own subset of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `geoff3d` binary under test.
pub fn geoff3d() -> Command {
    Command::new(env!("CARGO_BIN_EXE_geoff3d"))
}

/// `../shared` beside the repository (fixtures, real images).
pub fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
}

/// The stdout of a run that must have succeeded; fails the test with stdout and stderr
/// otherwise.
pub fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}
