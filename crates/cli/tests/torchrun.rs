//! `torchrun --no-python --nproc-per-node 2 fusiondepth train ...` as a cluster user launches
//! it: torchrun's own agent hosts the rendezvous store, the two ranks train, rank 0 alone
//! prints and writes; Ctrl-C on torchrun ends every rank.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;
use fd_testutil::ranks::free_port;

/// The torchrun of the project's torch venv (or `$TORCHRUN`).
fn torchrun() -> PathBuf {
    if let Some(p) = std::env::var_os("TORCHRUN") {
        return PathBuf::from(p);
    }
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv-torch/bin/torchrun");
    assert!(
        venv.is_file(),
        "{} not found: run scripts/setup-torch.sh (or set TORCHRUN)",
        venv.display()
    );
    venv
}

/// A small synthetic drive under `dir` (10 frames, 384×128).
fn synth_drive(dir: &Path, seed: &str) -> PathBuf {
    let data = dir.join("kitti");
    let out = fusiondepth(&[
        "synth",
        "--out",
        s(&data),
        "--frames",
        "10",
        "--seed",
        seed,
        "--width",
        "384",
        "--height",
        "128",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    data
}

/// `torchrun --no-python --nproc-per-node 2 fusiondepth train` on `data` into `run`: a small
/// image-only network, one sample per rank and step, one thread each, then `extra`.
fn torchrun_train(data: &Path, run: &Path, extra: &[&str]) -> Command {
    let split = data.join("splits/synth/train_files.txt");
    let mut cmd = Command::new(torchrun());
    cmd.args([
        "--no-python",
        "--nproc-per-node",
        "2",
        "--master-addr",
        "127.0.0.1",
    ])
    .args(["--master-port", &free_port().to_string()])
    .arg(env!("CARGO_BIN_EXE_fusiondepth"))
    .args([
        "train",
        "--data",
        s(data),
        "--split",
        s(&split),
        "--out",
        s(run),
    ])
    .args([
        "--size",
        "192x64",
        "--fusion",
        "image-only",
        "--batch-size",
        "1",
    ])
    .args(["--threads", "1", "--workers", "1"])
    .args(extra)
    .env("GLOO_SOCKET_IFNAME", "lo");
    cmd
}

#[test]
fn torchrun_launches_two_ranks_of_train() {
    let tmp = tempfile::tempdir().unwrap();
    let data = synth_drive(tmp.path(), "3");
    let run = tmp.path().join("run");
    let out = torchrun_train(&data, &run, &["--max-steps", "2"])
        .env("FUSIONDEPTH_PROGRESS_SECS", "0")
        .output()
        .expect("run torchrun");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "torchrun failed:\n{stdout}\n{stderr}");
    // Rank 0 alone reports: one summary, one line per step.
    assert_eq!(stdout.matches("trained 2 steps").count(), 1, "{stdout}");
    assert_eq!(stderr.matches("step 1/2").count(), 1, "{stderr}");
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 3, "{log}");
    let header = log.lines().next().unwrap_or_default();
    assert!(header.ends_with(",comm_ms"), "{header}");
    let state =
        std::fs::read_to_string(run.join("checkpoints/step_00000002/train_state.json")).unwrap();
    assert!(state.contains("\"world_size\": 2"), "{state}");
}

/// Processes whose command line mentions `needle` (Linux `/proc`).
fn processes_mentioning(needle: &str) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains(needle))
                .unwrap_or(false)
        })
        .collect()
}

/// Ctrl-C on the launcher ends every rank, and no checkpoint is left half-written.
#[test]
fn ctrl_c_on_torchrun_ends_every_rank() {
    let tmp = tempfile::tempdir().unwrap();
    let data = synth_drive(tmp.path(), "4");
    let run = tmp.path().join("run-ctrl-c");
    let mut launcher = torchrun_train(&data, &run, &["--max-steps", "10000"])
        .args(["--checkpoint-every", "1"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("run torchrun");
    // Wait until the ranks train (rank 0 has written a step to the log).
    let started = std::time::Instant::now();
    let log = run.join("log.csv");
    while std::fs::read_to_string(&log).map_or(true, |t| t.lines().count() < 3) {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(120),
            "the ranks did not start training"
        );
        assert!(
            launcher.try_wait().unwrap().is_none(),
            "torchrun ended early"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let needle = run.to_string_lossy().into_owned();
    let running = processes_mentioning(&needle).len();
    assert!(
        running >= 3,
        "torchrun and two ranks, found {running} processes"
    );
    let sent = Command::new("kill")
        .args(["-INT", &launcher.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let interrupted = std::time::Instant::now();
    let status = loop {
        if let Some(s) = launcher.try_wait().unwrap() {
            break s;
        }
        assert!(
            interrupted.elapsed() < std::time::Duration::from_secs(60),
            "torchrun did not end after Ctrl-C"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(
        !status.success(),
        "an interrupted run must not report success"
    );
    // The ranks are gone too.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while !processes_mentioning(&needle).is_empty() {
        assert!(
            std::time::Instant::now() < deadline,
            "ranks outlived torchrun: {:?}",
            processes_mentioning(&needle)
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    for entry in std::fs::read_dir(run.join("checkpoints")).unwrap() {
        let dir = entry.unwrap().path();
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("step_") {
            assert!(
                dir.join("weights.safetensors").is_file() && dir.join("train_state.json").is_file(),
                "{name} is incomplete"
            );
        }
    }
}
