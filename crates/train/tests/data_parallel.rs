//! Data-parallel training on two real processes (gloo over 127.0.0.1): the test binary starts
//! copies of itself as ranks, with the variables torchrun sets, and checks
//! - DDP's arithmetic: two ranks × batch b for k steps end at the weights of one process that
//!   runs each step's two half-batches separately and averages their gradients (per-rank
//!   BatchNorm statistics, rank 0's running buffers);
//! - a two-rank checkpoint resumes in one process and continues;
//! - a rank that dies mid-run makes the other exit with an error naming it, within the timeout.

mod common;

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use common::synth;
use fd_kitti::KittiRaw;
use fd_nn::{Fusion, FusionModel};
use fd_testutil::ranks::spawn_test_ranks;
use fd_testutil::spread::MARGIN;
use fd_train::adam::{trainable, Adam};
use fd_train::data::{build_batch, shard_batches, TrainDataset};
use fd_train::run::latest_checkpoint;
use fd_train::{stage1_forward, train, RunConfig};
use tch::{Device, Tensor};

/// Set in a rank process: what it should do (`train`, or `crash-at-N` for rank 1).
const CHILD_MODE: &str = "FD_TRAIN_DP_CHILD";
/// The run config (JSON) a rank process trains.
const CHILD_CONFIG: &str = "FD_TRAIN_DP_CONFIG";
/// Exit code of a rank whose training returned an error.
const TRAIN_FAILED: i32 = 3;

const BATCH: usize = 2;
const STEPS: u64 = 3;

/// Runs `test` of this binary as ranks 0..world of a run of `cfg`.
fn spawn_ranks(test: &str, world: usize, cfg: &RunConfig, mode: &str, dir: &Path) -> Vec<Child> {
    let path = dir.join(format!("{test}.json"));
    std::fs::write(&path, serde_json::to_vec(cfg).expect("config JSON")).expect("write config");
    spawn_test_ranks(
        test,
        world,
        &[
            (CHILD_MODE, std::ffi::OsStr::new(mode)),
            (CHILD_CONFIG, path.as_os_str()),
        ],
    )
}

/// In a rank process: trains as told and exits; returns false in the test process itself.
fn run_as_rank() -> bool {
    let Some(mode) = std::env::var_os(CHILD_MODE) else {
        return false;
    };
    let mode = mode.to_string_lossy().into_owned();
    let path = PathBuf::from(std::env::var_os(CHILD_CONFIG).expect("config path"));
    let cfg: RunConfig =
        serde_json::from_slice(&std::fs::read(&path).expect("read config")).expect("config");
    let rank: usize = std::env::var("RANK").expect("RANK").parse().expect("RANK");
    let crash_at = mode
        .strip_prefix("crash-at-")
        .map(|s| s.parse::<u64>().expect("crash step"));
    let result = train(&cfg, &mut |r| {
        if rank == 1 && crash_at == Some(r.step) {
            // As a crash would: no destructor, no goodbye to the other rank.
            std::process::exit(1);
        }
        ControlFlow::Continue(())
    });
    match result {
        Ok(summary) => {
            eprintln!("rank {rank}: {} steps", summary.steps);
            std::process::exit(0);
        }
        Err(e) => {
            eprintln!("rank {rank} error: {e}");
            std::process::exit(TRAIN_FAILED);
        }
    }
}

fn small_config(drive: &fd_synth::SynthDrive, out: &Path) -> RunConfig {
    let mut cfg = synth::run_config(drive, out, [64, 128]);
    cfg.common.optim.batch_size = BATCH;
    cfg.common.optim.max_steps = Some(STEPS);
    cfg.common.optim.lr = Some(1e-3);
    cfg.model.fusion = Fusion::ImageOnly;
    cfg.model.pose_pdr = false;
    // One libtorch thread and one loader worker per rank: two ranks on a 2-core machine.
    cfg.common.torch_threads = 1;
    cfg.common.data.workers = 1;
    cfg.common.replica_check_every = 1;
    cfg.common.dist_timeout_s = 60;
    cfg
}

fn wait(children: Vec<Child>) -> Vec<(std::process::ExitStatus, String)> {
    children
        .into_iter()
        .map(|c| {
            let out = c.wait_with_output().expect("wait for a rank");
            let text = String::from_utf8_lossy(&out.stderr).into_owned();
            (out.status, text)
        })
        .collect()
}

/// One process doing DDP's arithmetic by hand: each step, the half-batch of every rank (its
/// shard, its seed) forward and backward on its own, BatchNorm buffers as rank 0 leaves them,
/// then Adam on the mean gradient. Returns every variable after `STEPS` steps.
fn by_hand(cfg: &RunConfig, world: usize, threads: i32) -> BTreeMap<String, Tensor> {
    tch::set_num_threads(threads);
    let dataset = TrainDataset::from_split_file(
        KittiRaw::new(&cfg.common.data_dir),
        &cfg.common.train_split,
        cfg.common.data.clone(),
    )
    .expect("dataset");
    let mut scratch = dataset.scratch().expect("scratch");
    let seed = cfg.common.seed;
    tch::manual_seed(seed as i64);
    let model = FusionModel::new(cfg.model.architecture(), Device::Cpu);
    let schedule = cfg.common.optim.schedule();
    let mut opt = Adam::new(trainable(&model.vs), schedule.lr);
    let params = trainable(&model.vs);
    let buffers: Vec<Tensor> = model
        .vs
        .variables()
        .into_iter()
        .collect::<BTreeMap<_, _>>()
        .into_values()
        .filter(|v| !v.requires_grad())
        .collect();
    let per_epoch = (dataset.len() / world / BATCH) as u64;
    for step in 0..STEPS {
        let (epoch, j) = (step / per_epoch, (step % per_epoch) as usize);
        let mut sums: Vec<Tensor> = Vec::new();
        let mut after_rank0: Vec<Tensor> = Vec::new();
        for rank in 0..world {
            let batches = shard_batches(dataset.len(), BATCH, seed, epoch, rank, world);
            let (batch, _) =
                build_batch(&dataset, &mut scratch, &batches[j], seed, epoch).expect("batch");
            let step_seed = seed ^ (step + 1).wrapping_mul(0x9E37_79B9);
            tch::manual_seed(step_seed.wrapping_add((rank as u64) << 40) as i64);
            let out = stage1_forward(&model.nets, &batch, &cfg.loss, cfg.grid, true).expect("fwd");
            opt.zero_grad();
            out.terms.total.backward();
            let grads: Vec<Tensor> = params.values().map(|p| p.grad().copy()).collect();
            if sums.is_empty() {
                sums = grads;
            } else {
                for (s, g) in sums.iter_mut().zip(&grads) {
                    *s = &*s + g;
                }
            }
            if rank == 0 {
                after_rank0 = buffers.iter().map(Tensor::copy).collect();
            }
        }
        tch::no_grad(|| {
            for (b, saved) in buffers.iter().zip(&after_rank0) {
                b.shallow_clone().copy_(saved);
            }
            for (p, s) in params.values().zip(&sums) {
                p.grad().copy_(&(s / world as f64));
            }
        });
        opt.lr = schedule.lr_at(epoch);
        opt.step();
    }
    model
        .vs
        .variables()
        .into_iter()
        .map(|(k, v)| (k, v.detach().copy()))
        .collect()
}

fn max_abs_diff(a: &BTreeMap<String, Tensor>, b: &BTreeMap<String, Tensor>) -> (f64, String) {
    let mut worst = (0.0, String::new());
    for (k, t) in a {
        let other = b.get(k).unwrap_or_else(|| panic!("{k} missing"));
        let d = f64::try_from((t - other).abs().max()).expect("scalar");
        if d > worst.0 {
            worst = (d, k.clone());
        }
    }
    worst
}

#[test]
fn two_ranks_take_the_steps_of_averaged_half_batches() {
    if run_as_rank() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let drive = synth::drive(&tmp.path().join("data"), 12, 128, 64);
    let cfg = small_config(&drive, &tmp.path().join("ddp"));
    let ranks = spawn_ranks(
        "two_ranks_take_the_steps_of_averaged_half_batches",
        2,
        &cfg,
        "train",
        tmp.path(),
    );
    for (rank, (status, err)) in wait(ranks).into_iter().enumerate() {
        assert!(status.success(), "rank {rank}: {status:?}\n{err}");
    }
    let ckpt = latest_checkpoint(&cfg.out_dir).expect("rank 0 wrote a checkpoint");
    let (ddp, meta) = FusionModel::from_checkpoint(&ckpt, Device::Cpu).expect("checkpoint");
    assert_eq!(meta.step, STEPS);
    let ddp: BTreeMap<String, Tensor> = ddp.vs.variables().into_iter().collect();

    // Float tolerance derived here: the same arithmetic with other kernel splits (1 vs 2
    // threads) spreads by `spread`; the two ranks may differ from it by MARGIN × that.
    let reference = by_hand(&cfg, 2, 1);
    let other_kernels = by_hand(&cfg, 2, 2);
    let (spread, _) = max_abs_diff(&reference, &other_kernels);
    let (worst, key) = max_abs_diff(&reference, &ddp);
    let moved = {
        tch::manual_seed(cfg.common.seed as i64);
        let init = FusionModel::new(cfg.model.architecture(), Device::Cpu);
        max_abs_diff(&reference, &init.vs.variables().into_iter().collect()).0
    };
    eprintln!(
        "DDP vs by hand: max |Δw| = {worst:e} ({key}); kernel spread {spread:e}; the weights moved by up to {moved:e}"
    );
    assert!(moved > 1e-4, "the steps did not move the weights ({moved})");
    let tolerance = MARGIN * spread.max(f32::EPSILON as f64 * moved);
    assert!(
        worst <= tolerance,
        "two ranks differ from averaged half-batches by {worst} at {key} (tolerance {tolerance})"
    );

    // The log is rank 0's alone, one row per step, and the state records two ranks.
    let log = std::fs::read_to_string(cfg.out_dir.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + STEPS as usize, "{log}");
    let state = std::fs::read_to_string(ckpt.join("train_state.json")).unwrap();
    assert!(state.contains("\"world_size\": 2"), "{state}");

    // A two-rank checkpoint resumes in one process and continues.
    let mut resumed = cfg.clone();
    resumed.common.resume = true;
    resumed.common.optim.max_steps = Some(STEPS + 2);
    let summary = train(&resumed, &mut |_| ControlFlow::Continue(())).expect("resume");
    assert_eq!((summary.steps, summary.steps_this_run), (STEPS + 2, 2));
    // Its place in the epoch went on from the samples the two ranks had done.
    let counters = |dir: &Path| {
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("train_state.json")).unwrap()).unwrap();
        let n = |k: &str| v[k].as_u64().unwrap_or_else(|| panic!("{k} in {v}"));
        (n("epoch"), n("batch_in_epoch"), n("world_size"))
    };
    let (epoch2, batch2, world2) = counters(&ckpt);
    assert_eq!(world2, 2);
    let dataset_len = TrainDataset::from_split_file(
        KittiRaw::new(&cfg.common.data_dir),
        &cfg.common.train_split,
        cfg.common.data.clone(),
    )
    .unwrap()
    .len() as u64;
    let per_epoch_one_rank = dataset_len / BATCH as u64;
    let place = epoch2 * per_epoch_one_rank + batch2 * 2 + 2;
    let last = summary.last_checkpoint.expect("resumed checkpoint");
    assert_eq!(
        counters(&last),
        (place / per_epoch_one_rank, place % per_epoch_one_rank, 1),
        "two-rank state (epoch {epoch2}, batch {batch2}) of {dataset_len} samples"
    );
    let log = std::fs::read_to_string(cfg.out_dir.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + STEPS as usize + 2, "{log}");
}

#[test]
fn a_rank_that_dies_stops_the_other_with_its_name() {
    if run_as_rank() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let drive = synth::drive(&tmp.path().join("data"), 12, 128, 64);
    let mut cfg = small_config(&drive, &tmp.path().join("ddp"));
    cfg.common.optim.max_steps = Some(6);
    cfg.common.dist_timeout_s = 30;
    let started = Instant::now();
    let ranks = spawn_ranks(
        "a_rank_that_dies_stops_the_other_with_its_name",
        2,
        &cfg,
        "crash-at-2",
        tmp.path(),
    );
    let results = wait(ranks);
    let elapsed = started.elapsed();
    let (status0, err0) = &results[0];
    assert_eq!(
        status0.code(),
        Some(TRAIN_FAILED),
        "rank 0: {status0:?}\n{err0}"
    );
    assert!(err0.contains("rank 1 stopped or hung"), "{err0}");
    assert_eq!(results[1].0.code(), Some(1), "rank 1: {:?}", results[1]);
    assert!(
        elapsed < Duration::from_secs(cfg.common.dist_timeout_s + 20),
        "took {elapsed:?}"
    );
    // Only whole checkpoints: each one written has its weights and its state.
    if let Some(dir) = latest_checkpoint(&cfg.out_dir) {
        assert!(
            dir.join("weights.safetensors").is_file() && dir.join("train_state.json").is_file()
        );
    }
}
