//! Running the `undique` binary from a test: the exit code and both outputs.

use std::path::Path;
use std::process::Command;

/// Runs `undique args` in `dir`: (exit code, stdout, stderr).
pub fn undique(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_undique")).current_dir(dir).args(args).output().expect("run undique");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

/// Runs `undique args` in `dir`, which must succeed; its stdout.
pub fn ok(dir: &Path, args: &[&str]) -> String {
    let (code, stdout, stderr) = undique(dir, args);
    assert_eq!(code, 0, "undique {args:?}\nstdout: {stdout}\nstderr: {stderr}");
    stdout
}
