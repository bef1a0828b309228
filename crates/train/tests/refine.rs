//! Stage 2 on a synthetic drive: a briefly trained stage-1 model, its GDC teacher (which must
//! beat it against the dense GT, on both cameras), RefineNet distillation (which must move the
//! RefineNet towards the teacher and the GT), frozen stage-1 weights and BatchNorm statistics,
//! and kill-and-resume of the stage-2 trainer.
//!
//! Step counts can be raised for a longer look:
//! `FD_REFINE_S1_STEPS=120 FD_REFINE_S2_STEPS=300 cargo test -p fd-train --test refine -- --nocapture`;
//! the ignored test runs 120 + 300 steps and checks that the RefineNet beats stage 1.

mod common;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use common::synth;
use fd_geom::{BeamSampler, DepthMap};
use fd_kitti::split::read_split;
use fd_kitti::{Camera, FrameRef, KittiRaw};
use fd_metrics::{eigen_metrics, EigenConfig, Scaling};
use fd_nn::FusionModel;
use fd_synth::SynthDrive;
use fd_train::eval::{load_eval_frame, read_gt, GtSource};
use fd_train::run::latest_checkpoint;
use fd_train::stage2::teacher::{
    generate_teacher, read_teacher, teacher_frame, Stage1Model, TeacherConfig, TeacherOutcome,
};
use fd_train::stage2::{
    initial_refine_model, predict_refined_disparity, train_refine, RefineRunConfig,
};
use fd_train::{train, RunCommon, RunConfig};
use tch::Device;

/// libtorch's RNG is global: runs in parallel test threads would perturb each other's init.
static TORCH_RNG: Mutex<()> = Mutex::new(());

/// Set in a rank process of the two-rank stage-2 run: the config (JSON) it trains.
const RANK_CONFIG: &str = "FD_REFINE_DP_CONFIG";

/// In a rank process: trains the config of [`RANK_CONFIG`] and exits (0 on success, 3 with the
/// error on stderr); returns false in the test process itself.
fn run_as_rank() -> bool {
    let Some(path) = std::env::var_os(RANK_CONFIG) else {
        return false;
    };
    let cfg: RefineRunConfig =
        serde_json::from_slice(&std::fs::read(path).expect("read config")).expect("config");
    match train_refine(&cfg, &mut |_| ControlFlow::Continue(())) {
        Ok(_) => std::process::exit(0),
        Err(e) => {
            eprintln!("rank error: {e}");
            std::process::exit(3)
        }
    }
}

fn env_steps(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn frames(split: &Path) -> Vec<FrameRef> {
    read_split(split).unwrap().frames().cloned().collect()
}

struct Setup {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    drive: SynthDrive,
    stage1_cfg: RunConfig,
    stage1_dir: PathBuf,
}

/// A 12-frame 128×384 drive and a stage-1 model trained for `steps` steps at 64×192.
fn setup(steps: u64) -> Setup {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_owned();
    let drive = synth::drive(&root.join("data"), 12, 384, 128);
    let mut cfg = synth::run_config(&drive, &root.join("stage1"), [64, 192]);
    cfg.common.torch_threads = 1;
    cfg.common.data.workers = 1;
    cfg.common.optim.batch_size = 2;
    cfg.common.optim.lr = Some(2e-4);
    cfg.common.optim.epochs = Some(1000);
    cfg.common.optim.max_steps = Some(steps);
    let t = Instant::now();
    // Every 5-step epoch writes a checkpoint with all networks and Adam moments: keep the newest.
    let mut previous: Option<PathBuf> = None;
    let summary = train(&cfg, &mut |r| {
        if let Some(dir) = &r.checkpoint {
            if let Some(old) = previous.replace(dir.clone()) {
                let _ = std::fs::remove_dir_all(old);
            }
        }
        ControlFlow::Continue(())
    })
    .expect("stage 1");
    eprintln!(
        "stage 1: {steps} steps in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    Setup {
        _tmp: tmp,
        root,
        drive,
        stage1_dir: summary.last_checkpoint.expect("stage-1 checkpoint"),
        stage1_cfg: cfg,
    }
}

fn refine_config(s: &Setup, teacher_dir: &Path, out: &str, steps: u64) -> RefineRunConfig {
    let mut cfg = RefineRunConfig {
        common: RunCommon {
            data_dir: s.drive.root.clone(),
            train_split: s.drive.split_dir.join("train_files.txt"),
            data: s.stage1_cfg.common.data.clone(),
            seed: 1,
            checkpoint_every: 0,
            val_every: 0,
            val_gt: GtSource::SynthNpy,
            torch_threads: 1,
            ..RunCommon::default()
        },
        stage1_checkpoint: s.stage1_dir.clone(),
        teacher_dir: teacher_dir.to_owned(),
        out_dir: s.root.join(out),
        ..RefineRunConfig::default()
    };
    cfg.common.optim.batch_size = 2;
    cfg.common.optim.lr = Some(2e-4);
    cfg.common.optim.epochs = Some(1000);
    cfg.common.optim.max_steps = Some(steps);
    cfg
}

/// Mean (AbsRel, RMSE) of `pred` against `gt` over the Garg crop, no scaling.
#[derive(Default)]
struct Mean {
    abs_rel: f64,
    rmse: f64,
    n: usize,
}

impl Mean {
    fn push(&mut self, pred: &DepthMap, gt: &DepthMap) {
        let cfg = EigenConfig {
            scaling: Scaling::None,
            ..EigenConfig::default()
        };
        let m = eigen_metrics(pred, gt, None, &cfg).unwrap().metrics;
        self.abs_rel += m.abs_rel;
        self.rmse += m.rmse;
        self.n += 1;
    }

    fn get(&self) -> (f64, f64) {
        let n = self.n.max(1) as f64;
        (self.abs_rel / n, self.rmse / n)
    }
}

fn inverse_resized(disp: &DepthMap, like: &DepthMap) -> DepthMap {
    fd_metrics::depth_from_disparity(disp, like.size(), 1.0).unwrap()
}

/// RefineNet depth of `model` vs GT and vs the teacher over `frames`, and the forward time.
fn refine_errors(
    model: &FusionModel,
    s: &Setup,
    frames: &[FrameRef],
    teacher_dir: &Path,
) -> (Mean, Mean, f64) {
    let raw = KittiRaw::new(&s.drive.root);
    let stage1 = Stage1Model::load(&s.stage1_dir, Device::Cpu).unwrap();
    let data = stage1.data_config(&s.stage1_cfg.common.data);
    let sampler = BeamSampler::new(data.beams.clone()).unwrap();
    let (mut vs_gt, mut vs_teacher) = (Mean::default(), Mean::default());
    let mut secs = 0.0;
    for f in frames {
        let input = load_eval_frame(&raw, f, &data, &sampler).unwrap();
        let t = Instant::now();
        let disp = predict_refined_disparity(&model.nets, &input, &data, Device::Cpu).unwrap();
        secs += t.elapsed().as_secs_f64();
        let gt = read_gt(&raw, f, GtSource::SynthNpy, input.native_size).unwrap();
        let depth = inverse_resized(&disp, &gt);
        vs_gt.push(&depth, &gt);
        vs_teacher.push(&depth, &read_teacher(teacher_dir, f).unwrap());
    }
    (vs_gt, vs_teacher, secs / frames.len() as f64)
}

/// What [`scenario`] measured: mean (AbsRel, RMSE) against the GT over the training frames.
struct Figures {
    stage1: (f64, f64),
    gdc: (f64, f64),
    refine: (f64, f64),
}

/// Stage 1 for `s1_steps`, the teacher, stage 2 for `s2_steps`; asserts the properties every
/// length must show and returns the figures.
fn scenario(s1_steps: u64, s2_steps: u64) -> Figures {
    let s = setup(s1_steps);
    let raw = KittiRaw::new(&s.drive.root);
    let train_frames = frames(&s.drive.split_dir.join("train_files.txt"));
    assert!(train_frames.iter().any(|f| f.camera == Camera::Right));
    let stage1 = Stage1Model::load(&s.stage1_dir, Device::Cpu).unwrap();
    let teacher_cfg = TeacherConfig {
        ..TeacherConfig::default()
    };

    // Teacher generation: every frame cached, a bad frame reported by name without stopping
    // the batch, and a second call finds everything cached.
    let cache = s.root.join("teacher");
    let mut job = train_frames.clone();
    let bogus = FrameRef::new(train_frames[0].drive.clone(), 999, Camera::Left);
    job.insert(1, bogus);
    let mut seen = 0;
    let first = generate_teacher(&stage1, &raw, &job, &cache, &teacher_cfg, &mut |p| {
        seen = p.done;
        if let TeacherOutcome::Generated { anchors, .. } = p.outcome {
            assert!(*anchors > 0, "{:?}: no GDC anchor", p.frame);
        }
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(seen, job.len());
    assert_eq!(first.generated, train_frames.len());
    assert_eq!(first.failed.len(), 1, "{:?}", first.failed);
    assert!(first.failed[0].contains(" 999 "), "{}", first.failed[0]);
    let again = generate_teacher(&stage1, &raw, &job, &cache, &teacher_cfg, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!((again.generated, again.cached), (0, train_frames.len()));

    // The teacher beats the (LiDAR median-scaled, metric) stage-1 depth against the GT, on
    // both cameras.
    let data = stage1.data_config(&s.stage1_cfg.common.data);
    let sampler = BeamSampler::new(data.beams.clone()).unwrap();
    let (mut s1, mut gdc, mut s1_right, mut gdc_right) = Default::default();
    let (mut gdc_s, mut s1_s) = (0.0, 0.0);
    for f in &train_frames {
        let t = teacher_frame(&stage1, &raw, f, &data, &sampler, &teacher_cfg).unwrap();
        let cached = read_teacher(&cache, f).unwrap();
        assert_eq!(cached.as_slice(), t.enhanced_m.as_slice(), "{f:?}");
        if f == &train_frames[0] {
            // The same teacher with GDC on libtorch tensors (CPU here).
            let on_tensors = TeacherConfig {
                gdc_device: Some(Device::Cpu),
                ..teacher_cfg.clone()
            };
            let d = teacher_frame(&stage1, &raw, f, &data, &sampler, &on_tensors).unwrap();
            assert_eq!(d.status, t.status);
            let diffs: Vec<f32> = (d.enhanced_m.as_slice().iter())
                .zip(t.enhanced_m.as_slice())
                .map(|(a, b)| (a - b).abs())
                .collect();
            let max = diffs.iter().fold(0.0f32, |m, &v| m.max(v));
            let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
            assert!(max <= 0.15 && mean <= 1e-3, "{f:?}: max {max} mean {mean}");
        }
        let gt = read_gt(&raw, f, GtSource::SynthNpy, t.enhanced_m.size()).unwrap();
        let (a, b): (&mut Mean, &mut Mean) = if f.camera == Camera::Right {
            (&mut s1_right, &mut gdc_right)
        } else {
            (&mut s1, &mut gdc)
        };
        a.push(&t.prediction_m, &gt);
        b.push(&t.enhanced_m, &gt);
        gdc_s += t.gdc_s;
        s1_s += t.net_s;
    }
    let n = train_frames.len() as f64;
    for (name, a, b) in [("left", &s1, &gdc), ("right", &s1_right, &gdc_right)] {
        let ((a_rel, a_rmse), (b_rel, b_rmse)) = (a.get(), b.get());
        eprintln!(
            "{name}: stage-1 AbsRel {a_rel:.4} RMSE {a_rmse:.3} m → GDC AbsRel {b_rel:.4} RMSE {b_rmse:.3} m"
        );
        assert!(
            b_rel < a_rel,
            "{name}: GDC AbsRel {b_rel} vs stage 1 {a_rel}"
        );
    }
    eprintln!(
        "per frame: stage-1 read + forward {:.3} s, GDC {:.3} s",
        s1_s / n,
        gdc_s / n
    );

    // Stage 2: the RefineNet, initialised as the trainer does, against the trained one.
    let steps = s2_steps;
    let mut cfg = refine_config(&s, &cache, "stage2", steps);
    // The fresh RefineNet predicts ≈ 0.2 m everywhere, so the official 2 m gate would leave the
    // distillation empty; without the gate the term pulls it towards the teacher at once.
    cfg.loss.distill_gate_warmup_steps = env_steps("FD_REFINE_WARMUP", steps);
    cfg.common.optim.lr = Some(env_steps("FD_REFINE_LR_E6", 100) as f64 * 1e-6);
    let init = env_steps("FD_REFINE_INIT_M", 10);
    cfg.loss.init_depth_m = (init > 0).then_some(init as f64);
    let initial = initial_refine_model(&stage1, &cfg.loss, cfg.common.seed).unwrap();
    let t = Instant::now();
    let summary = train_refine(&cfg, &mut |r| {
        if r.step % 4 == 0 {
            let d = r
                .terms
                .iter()
                .find(|(k, _)| k == "distill_valid")
                .unwrap()
                .1;
            eprintln!(
                "stage 2 step {} loss {:.4} distill pixels {d}",
                r.step, r.loss
            );
        }
        ControlFlow::Continue(())
    })
    .unwrap();
    eprintln!(
        "stage 2: {steps} steps in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let dir = summary.last_checkpoint.unwrap();
    let (trained, meta) = FusionModel::from_checkpoint(&dir, Device::Cpu).unwrap();
    assert_eq!(meta.stage, fd_nn::checkpoint::Stage::Stage2);
    assert_eq!(meta.preprocessing, stage1.meta.preprocessing);
    assert!(meta.architecture.refine && meta.architecture.pose);

    // The frozen networks (weights and BatchNorm running statistics) are bit-identical.
    let before = stage1.model.vs.variables();
    let after = trained.vs.variables();
    assert!(before.keys().any(|k| k.ends_with("running_var")));
    for (k, v) in &before {
        assert!(v.equal(&after[k]), "{k} changed during stage 2");
    }

    let (init_gt, init_teacher, _) = refine_errors(&initial, &s, &train_frames, &cache);
    let (ref_gt, ref_teacher, refine_s) = refine_errors(&trained, &s, &train_frames, &cache);
    let mut s1_all = Mean::default();
    let mut gdc_all = Mean::default();
    for (a, b) in [(&s1, &gdc), (&s1_right, &gdc_right)] {
        s1_all.abs_rel += a.abs_rel;
        s1_all.rmse += a.rmse;
        s1_all.n += a.n;
        gdc_all.abs_rel += b.abs_rel;
        gdc_all.rmse += b.rmse;
        gdc_all.n += b.n;
    }
    let row = |name: &str, m: &Mean| {
        let (a, r) = m.get();
        eprintln!("{name:<28} AbsRel {a:.4} RMSE {r:.3} m");
    };
    row("stage 1 (×units, LiDAR-med)", &s1_all);
    row("GDC teacher", &gdc_all);
    row("RefineNet init vs GT", &init_gt);
    row("RefineNet trained vs GT", &ref_gt);
    row("RefineNet init vs teacher", &init_teacher);
    row("RefineNet trained vs teacher", &ref_teacher);
    eprintln!("RefineNet forward (incl. frozen stage 1) {refine_s:.3} s/frame");
    let (i_rel, _) = init_teacher.get();
    let (t_rel, _) = ref_teacher.get();
    assert!(t_rel < 0.5 * i_rel, "vs teacher: {i_rel} → {t_rel}");
    // The student reaches its teacher's quality against the GT.
    let (tg, _) = ref_gt.get();
    let (gg, _) = gdc_all.get();
    assert!(tg < 1.25 * gg, "RefineNet AbsRel {tg} vs teacher's {gg}");
    Figures {
        stage1: s1_all.get(),
        gdc: gdc_all.get(),
        refine: ref_gt.get(),
    }
}

#[test]
fn gdc_teacher_and_refinenet_distillation_on_a_synthetic_drive() {
    let _rng = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    scenario(
        env_steps("FD_REFINE_S1_STEPS", 4),
        env_steps("FD_REFINE_S2_STEPS", 16),
    );
}

#[test]
#[ignore = "about 10 minutes on 2 CPU cores: cargo test -p fd-train --test refine -- --ignored"]
fn longer_stage2_beats_stage1_on_a_synthetic_drive() {
    let _rng = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let f = scenario(120, 300);
    eprintln!(
        "stage 1 {:.4} / {:.3} m → GDC {:.4} / {:.3} m → RefineNet {:.4} / {:.3} m (AbsRel / RMSE)",
        f.stage1.0, f.stage1.1, f.gdc.0, f.gdc.1, f.refine.0, f.refine.1
    );
    assert!(f.gdc.0 < f.stage1.0 && f.gdc.1 < f.stage1.1);
    // Measured: AbsRel 0.2609 → 0.2567, RMSE 6.66 → 6.29 m (the AbsRel margin is small).
    assert!(
        f.refine.0 < f.stage1.0 && f.refine.1 < f.stage1.1,
        "RefineNet {:?} vs stage 1 {:?}",
        f.refine,
        f.stage1
    );
}

#[test]
fn interrupted_stage2_resumes_to_the_same_weights() {
    if run_as_rank() {
        return;
    }
    let _rng = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let s = setup(2);
    let raw = KittiRaw::new(&s.drive.root);
    let stage1 = Stage1Model::load(&s.stage1_dir, Device::Cpu).unwrap();
    let cache = s.root.join("teacher");
    let train_frames = frames(&s.drive.split_dir.join("train_files.txt"));
    let cfg = TeacherConfig {
        ..TeacherConfig::default()
    };
    let t = generate_teacher(&stage1, &raw, &train_frames, &cache, &cfg, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert!(t.failed.is_empty(), "{:?}", t.failed);

    // The same teacher in two parts into another folder: every frame once, the same bytes.
    let parts = s.root.join("teacher_parts");
    let mut done = 0;
    for k in [1, 0] {
        let part_cfg = TeacherConfig {
            shard: fd_kitti::Shard::new(k, 2).unwrap(),
            ..cfg.clone()
        };
        let p = generate_teacher(&stage1, &raw, &train_frames, &parts, &part_cfg, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!(p.cached, 0, "part {k} found another part's frames");
        done += p.generated;
    }
    assert_eq!(done, t.generated);
    for f in &train_frames {
        assert_eq!(
            std::fs::read(fd_train::stage2::teacher::teacher_path(&parts, f)).unwrap(),
            std::fs::read(fd_train::stage2::teacher::teacher_path(&cache, f)).unwrap(),
            "{f:?}"
        );
    }

    let base = |out: &str| {
        let mut cfg = refine_config(&s, &cache, out, 5);
        cfg.common.checkpoint_every = 2;
        cfg.common.keep_checkpoints = 2;
        cfg
    };
    let full = train_refine(&base("full"), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(full.steps, 5);

    // Two data-parallel ranks of stage 2 (the RefineNet's variables averaged and compared
    // every step; the frozen stage-1 networks untouched).
    let mut ddp = base("ddp");
    ddp.common.optim.batch_size = 1;
    ddp.common.optim.max_steps = Some(2);
    ddp.common.replica_check_every = 1;
    ddp.common.dist_timeout_s = 60;
    let config = s.root.join("ddp.json");
    std::fs::write(&config, serde_json::to_vec(&ddp).unwrap()).unwrap();
    fd_testutil::ranks::expect_all_succeed(fd_testutil::ranks::spawn_test_ranks(
        "interrupted_stage2_resumes_to_the_same_weights",
        2,
        &[(RANK_CONFIG, config.as_os_str())],
    ));
    let ckpt = latest_checkpoint(&ddp.out_dir).expect("rank 0's stage-2 checkpoint");
    let state = std::fs::read_to_string(ckpt.join("train_state.json")).unwrap();
    assert!(
        state.contains("\"world_size\": 2") && state.contains("\"step\": 2"),
        "{state}"
    );
    let (two_ranks, _) = FusionModel::from_checkpoint(&ckpt, Device::Cpu).unwrap();
    let (stage1_model, _) = FusionModel::from_checkpoint(&s.stage1_dir, Device::Cpu).unwrap();
    let frozen = stage1_model.vs.variables();
    let mut checked = 0;
    for (k, v) in two_ranks.vs.variables() {
        if let Some(s1) = frozen.get(&k) {
            assert!(v.equal(s1), "stage-1 variable {k} changed in stage 2");
            checked += 1;
        }
    }
    assert!(checked > 0);
    let kept: Vec<String> = std::fs::read_dir(s.root.join("full/checkpoints"))
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("step_"))
        .collect();
    assert_eq!(kept.len(), 2, "{kept:?}");
    let cfg = base("killed");
    let first = train_refine(&cfg, &mut |r| {
        if r.step == 3 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
    .unwrap();
    assert!(first.stopped_by_callback);
    assert!(latest_checkpoint(&cfg.out_dir)
        .unwrap()
        .ends_with("step_00000002"));
    let resumed = train_refine(
        &RefineRunConfig {
            common: RunCommon {
                resume: true,
                ..cfg.common.clone()
            },
            ..cfg.clone()
        },
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    assert_eq!((resumed.steps, resumed.steps_this_run), (5, 3));
    let (a, _) = FusionModel::from_checkpoint(&full.last_checkpoint.unwrap(), Device::Cpu).unwrap();
    let (b, meta) =
        FusionModel::from_checkpoint(&resumed.last_checkpoint.unwrap(), Device::Cpu).unwrap();
    assert_eq!(meta.step, 5);
    let (va, vb) = (a.vs.variables(), b.vs.variables());
    let worst = va
        .iter()
        .map(|(k, t)| f64::try_from((t - &vb[k]).abs().max()).unwrap())
        .fold(0.0, f64::max);
    eprintln!("stage-2 resume: max |w_full − w_resumed| = {worst:e}");
    assert!(worst < 1e-5, "resumed weights drift by {worst}");
    let log = std::fs::read_to_string(cfg.out_dir.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 5, "{log}");
    assert!(log.starts_with("step,epoch,lr,total,distill,distill_valid,"));

    // A missing teacher is an error naming the frame, unless allowed.
    std::fs::remove_file(fd_train::stage2::teacher::teacher_path(
        &cache,
        &train_frames[0],
    ))
    .unwrap();
    let err = train_refine(&base("missing"), &mut |_| ControlFlow::Continue(())).unwrap_err();
    assert!(err.to_string().contains("no teacher"), "{err}");
}
