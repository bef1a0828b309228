//! Kill-and-resume: a run stopped right after a checkpoint (nothing more written, as after a
//! crash) resumes from it and reaches the same step count and weights as an uninterrupted run,
//! with every checkpoint present.

mod common;

use std::ops::ControlFlow;
use std::sync::Mutex;

use common::synth;
use fd_nn::Fusion;
use fd_nn::FusionModel;
use fd_train::run::latest_checkpoint;
use fd_train::train;
use tch::Device;

/// libtorch's RNG is global: runs in parallel test threads would perturb each other's init.
static TORCH_RNG: Mutex<()> = Mutex::new(());

#[test]
fn interrupted_training_resumes_to_the_same_step_and_weights() {
    let _rng = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let drive = synth::drive(&tmp.path().join("data"), 12, 128, 64);
    let base = |out: &str| {
        let mut cfg = synth::run_config(&drive, &tmp.path().join(out), [64, 128]);
        cfg.common.optim.batch_size = 2;
        cfg.common.optim.max_steps = Some(5);
        cfg.common.optim.lr = Some(1e-4);
        // The image-only depth net and image-only pose keep the checkpoints small.
        cfg.model.fusion = Fusion::ImageOnly;
        cfg.model.pose_pdr = false;
        cfg.common.checkpoint_every = 2;
        // Every checkpoint stays, so the test can look at each.
        cfg.common.keep_checkpoints = 0;
        cfg
    };
    let full_cfg = base("full");
    let full = train(&full_cfg, &mut |_| ControlFlow::Continue(())).expect("full run");
    assert_eq!(full.steps, 5);

    let cfg = base("killed");
    // Stop ("kill") at step 3, after the step-2 checkpoint and before the next one.
    let first = train(&cfg, &mut |r| {
        if r.step == 3 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
    .expect("interrupted run");
    assert!(first.stopped_by_callback);
    let latest = latest_checkpoint(&cfg.out_dir).expect("a checkpoint before the kill");
    assert!(latest.ends_with("step_00000002"), "{}", latest.display());

    let resumed_cfg = fd_train::RunConfig {
        common: fd_train::RunCommon {
            resume: true,
            ..cfg.common.clone()
        },
        ..cfg.clone()
    };
    let resumed = train(&resumed_cfg, &mut |_| ControlFlow::Continue(())).expect("resumed run");
    assert_eq!(resumed.steps, 5);
    assert_eq!(resumed.steps_this_run, 3);
    for step in [2, 4, 5] {
        let d = cfg.out_dir.join(format!("checkpoints/step_{step:08}"));
        assert!(
            d.join("weights.safetensors").is_file() && d.join("train_state.json").is_file(),
            "{}",
            d.display()
        );
    }
    let (a, _) = FusionModel::from_checkpoint(&full.last_checkpoint.unwrap(), Device::Cpu).unwrap();
    let (b, meta) =
        FusionModel::from_checkpoint(&resumed.last_checkpoint.unwrap(), Device::Cpu).unwrap();
    assert_eq!(meta.step, 5);
    let (va, vb) = (a.vs.variables(), b.vs.variables());
    let mut worst = 0f64;
    let mut worst_key = String::new();
    for (k, t) in &va {
        let d = f64::try_from((t - &vb[k]).abs().max()).unwrap();
        if d > worst {
            worst = d;
            worst_key = k.clone();
        }
    }
    eprintln!("resume: max |w_full − w_resumed| = {worst:e} ({worst_key})");
    assert!(
        worst < 1e-5,
        "resumed weights drift from the uninterrupted run by {worst}"
    );
    let log = std::fs::read_to_string(cfg.out_dir.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 5, "{log}");
}

#[test]
fn non_finite_weights_or_loss_stop_the_run_and_keep_the_last_good_checkpoint() {
    let _rng = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let drive = synth::drive(&tmp.path().join("data"), 10, 128, 64);
    let mut cfg = synth::run_config(&drive, &tmp.path().join("run"), [64, 128]);
    cfg.common.optim.batch_size = 2;
    // Three steps are one epoch of this drive: the run ends with a checkpoint at an epoch end.
    cfg.common.optim.max_steps = Some(3);
    cfg.common.checkpoint_every = 1;
    cfg.model.fusion = Fusion::ImageOnly;
    cfg.model.pose_pdr = false;
    train(&cfg, &mut |_| ControlFlow::Continue(())).expect("three good steps");

    // A NaN learning rate is refused before anything runs.
    let mut nan_lr = cfg.clone();
    nan_lr.common.optim.lr = Some(f64::NAN);
    let msg = train(&nan_lr, &mut |_| ControlFlow::Continue(()))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("optim.lr") && msg.contains("NaN"), "{msg}");

    // A finite learning rate too large for float32 makes the weights infinite at step 4: with
    // a checkpoint due after it, the weight check stops the run before writing it.
    let mut blow_up = cfg.clone();
    blow_up.common.resume = true;
    blow_up.common.optim.max_steps = Some(6);
    blow_up.common.optim.lr = Some(1e39);
    let msg = train(&blow_up, &mut |_| ControlFlow::Continue(()))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("weights are not finite after step 4") && msg.contains("step_00000003"),
        "{msg}"
    );
    let latest = latest_checkpoint(&cfg.out_dir).unwrap();
    assert!(latest.ends_with("step_00000003"), "{}", latest.display());
    assert!(!cfg.out_dir.join("checkpoints/step_00000004").exists());
    let (model, _) = FusionModel::from_checkpoint(&latest, Device::Cpu).unwrap();
    for (k, t) in model.vs.variables() {
        assert!(
            t.isfinite().all().int64_value(&[]) == 1,
            "{k} is not finite in the kept checkpoint"
        );
    }

    // With no checkpoint due after step 4 (the next epoch ends at step 6), the NaN loss of
    // step 5 stops it, naming the same checkpoint.
    blow_up.common.checkpoint_every = 0;
    let msg = train(&blow_up, &mut |_| ControlFlow::Continue(()))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("loss is") && msg.contains("step 5") && msg.contains("step_00000003"),
        "{msg}"
    );
}
