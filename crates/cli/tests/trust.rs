//! Runs that cannot silently go wrong: one writer per output folder, no NaN settings or NaN
//! checkpoints, and progress lines when stderr is not a terminal.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;

use common::{fusiondepth, s};
use fd_kitti::lock::{FolderLock, LOCK_FILE};

/// A 10-frame 384×128 synthetic drive under `tmp/kitti`; returns the training split.
fn drive(tmp: &Path) -> (PathBuf, PathBuf) {
    let drive = fd_synth::generate_drive(
        &fd_synth::SynthConfig {
            frames: 10,
            seed: 3,
            width: 384,
            height: 128,
            ..fd_synth::SynthConfig::default()
        },
        &tmp.join("kitti"),
        &|_, _| (),
    )
    .expect("synthetic drive");
    let split = drive.split_dir.join("train_files.txt");
    (drive.root, split)
}

/// `train` arguments for a 2-step run at 192×64 into `out`, then `extra`.
fn train_args<'a>(
    data: &'a Path,
    split: &'a Path,
    out: &'a Path,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut v = vec![
        "train",
        "--data",
        s(data),
        "--split",
        s(split),
        "--out",
        s(out),
        "--size",
        "192x64",
        "--batch-size",
        "2",
        "--max-steps",
        "2",
        "--threads",
        "1",
    ];
    v.extend_from_slice(extra);
    v
}

/// Runs the binary with stderr piped (not a terminal), plain progress lines every step and
/// warnings shown.
fn piped(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fusiondepth"))
        .args(args)
        .env("FUSIONDEPTH_LOG", "warn")
        .env("FUSIONDEPTH_PROGRESS_SECS", "0")
        .output()
        .expect("running fusiondepth")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn checkpoint_count(out: &Path) -> usize {
    std::fs::read_dir(out.join("checkpoints")).map_or(0, |rd| {
        rd.filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with("step_"))
            .count()
    })
}

#[test]
fn training_refuses_nan_settings_and_never_checkpoints_nan_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, split) = drive(tmp.path());

    let out = tmp.path().join("nan_lr");
    let r = fusiondepth(&train_args(&data, &split, &out, &["--lr", "nan"]));
    assert_eq!(r.status.code(), Some(2), "{}", stderr(&r));
    let err = stderr(&r);
    assert!(err.contains("optim.lr") && err.contains("NaN"), "{err}");
    assert_eq!(checkpoint_count(&out), 0);

    // A finite learning rate too large for float32: the first update makes the weights
    // infinite. The run stops before the checkpoint of step 1 and writes none.
    let out = tmp.path().join("huge_lr");
    let r = fusiondepth(&train_args(
        &data,
        &split,
        &out,
        &["--lr", "1e39", "--checkpoint-every", "1"],
    ));
    assert_eq!(r.status.code(), Some(2), "{}", stderr(&r));
    let err = stderr(&r);
    assert!(
        err.contains("weights are not finite after step 1") && err.contains("none"),
        "{err}"
    );
    assert_eq!(checkpoint_count(&out), 0);
}

#[test]
fn piped_training_prints_progress_and_fills_the_run_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, split) = drive(tmp.path());
    let out = tmp.path().join("run");
    let r = piped(&train_args(
        &data,
        &split,
        &out,
        &["--checkpoint-every", "2"],
    ));
    let err = stderr(&r);
    assert!(r.status.success(), "{err}");
    for step in ["step 1/2", "step 2/2"] {
        assert!(err.contains(step), "no `{step}` line in:\n{err}");
    }
    assert!(err.contains("loss") && err.contains("ETA"), "{err}");
    assert!(err.contains("checkpoint"), "{err}");
    let config: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join(fd_train::RUN_CONFIG_FILE)).unwrap(),
    )
    .unwrap();
    assert_eq!(config["data"]["input_hw"], serde_json::json!([64, 192]));
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 3, "{log}");
    assert!(!out.join(LOCK_FILE).exists(), "the lock outlived the run");
}

#[test]
fn a_second_writer_into_one_folder_is_refused_and_a_stale_lock_is_taken_over() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, split) = drive(tmp.path());
    let out = tmp.path().join("run");
    let pid = std::process::id().to_string();
    {
        // This test process is the first writer.
        let _held = FolderLock::acquire(&out).unwrap();
        let r = fusiondepth(&train_args(&data, &split, &out, &[]));
        assert_eq!(r.status.code(), Some(2));
        let err = stderr(&r);
        assert!(
            err.contains("being written by another run") && err.contains(&pid),
            "{err}"
        );
        assert_eq!(checkpoint_count(&out), 0);
        let r = fusiondepth(&[
            "gdc",
            "--data",
            s(&data),
            "--split",
            s(&split),
            "--pred",
            s(tmp.path()),
            "--out",
            s(&out),
        ]);
        assert_eq!(r.status.code(), Some(2));
        assert!(stderr(&r).contains(&pid), "{}", stderr(&r));
    }

    // A lock left by a process that has exited is taken over, with a warning.
    let mut child = Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_else(|_| std::env::var("HOSTNAME").unwrap_or_else(|_| "unknown".into()));
    std::fs::write(
        out.join(LOCK_FILE),
        format!("pid: {dead}\nhost: {host}\nstarted_unix_s: 0\ncommand: fusiondepth train\n"),
    )
    .unwrap();
    let r = piped(&train_args(&data, &split, &out, &[]));
    let err = stderr(&r);
    assert!(r.status.success(), "{err}");
    assert!(
        err.contains("took over the lock") && err.contains(&dead.to_string()),
        "{err}"
    );
    assert_eq!(checkpoint_count(&out), 1);
}
