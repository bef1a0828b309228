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

/// A 10-frame 320×96 synthetic drive (`seed`) under `tmp/kitti`, written in the depth-completion
/// layout under `tmp/completion` with a 300×80 crop; `edit` adjusts the layout options.
pub fn completion_layout(
    tmp: &Path,
    seed: u64,
    edit: impl FnOnce(&mut fd_synth::completion::CompletionLayoutOptions),
) -> fd_synth::completion::SynthCompletion {
    let drive = fd_synth::generate_drive(
        &fd_synth::SynthConfig {
            frames: 10,
            seed,
            width: 320,
            height: 96,
            ..fd_synth::SynthConfig::default()
        },
        &tmp.join("kitti"),
        &|_, _| (),
    )
    .expect("synthetic drive");
    let mut opts = fd_synth::completion::CompletionLayoutOptions::for_drive(&drive)
        .with_crop(fd_geom::ImageSize::new(300, 80));
    edit(&mut opts);
    fd_synth::completion::write_completion_layout(
        &drive,
        &tmp.join("completion"),
        &opts,
        &|_, _| (),
    )
    .expect("completion layout")
}
