//! `torchrun --no-python --nproc-per-node 2 fusiondepth train ...` as a cluster user launches
//! it: torchrun's own agent hosts the rendezvous store, the two ranks train, rank 0 alone
//! prints and writes.

mod common;

use std::path::PathBuf;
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

#[test]
fn torchrun_launches_two_ranks_of_train() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("kitti");
    let out = fusiondepth(&[
        "synth",
        "--out",
        s(&data),
        "--frames",
        "10",
        "--seed",
        "3",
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
    let run = tmp.path().join("run");
    let port = free_port().to_string();
    let split = data.join("splits/synth/train_files.txt");
    let out = Command::new(torchrun())
        .args([
            "--no-python",
            "--nproc-per-node",
            "2",
            "--master-addr",
            "127.0.0.1",
            "--master-port",
            &port,
            env!("CARGO_BIN_EXE_fusiondepth"),
            "train",
            "--data",
            s(&data),
            "--split",
            s(&split),
            "--out",
            s(&run),
            "--size",
            "192x64",
            "--fusion",
            "image-only",
            "--batch-size",
            "1",
            "--max-steps",
            "2",
            "--threads",
            "1",
            "--workers",
            "1",
        ])
        .env("GLOO_SOCKET_IFNAME", "lo")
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
