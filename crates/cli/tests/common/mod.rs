//! Running the `fusiondepth` binary from the integration tests.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// Runs the binary with `args` (logging quiet).
pub fn fusiondepth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fusiondepth"))
        .args(args)
        .env("FUSIONDEPTH_LOG", "error")
        .output()
        .expect("running fusiondepth")
}

/// Runs the binary, asserts success (printing its stderr otherwise) and returns its stdout.
pub fn ok(args: &[&str]) -> String {
    let out = fusiondepth(args);
    assert!(
        out.status.success(),
        "fusiondepth {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A temp path as an argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// Owned arguments as `&str`s.
pub fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}
