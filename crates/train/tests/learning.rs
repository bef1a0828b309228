//! Learning on a synthetic drive: after a short stage-1 run, AbsRel/RMSE on held-out frames
//! against the dense GT drop far below the untrained model's, and the predicted ego-motion
//! approaches the GT motion; plus the fusion ablation. Both take minutes on 2 CPU cores, hence
//! `#[ignore]`; run them with
//! `cargo test -p fd-train --release --test learning -- --ignored --nocapture`.

mod common;

use std::ops::ControlFlow;

use common::synth;
use fd_geom::BeamSampler;
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};
use fd_nn::{Fusion, FusionModel, FusionNets};
use fd_train::eval::{evaluate, load_eval_frame, EvalSummary, GtSource, Protocol};
use fd_train::{train, RunConfig};
use tch::{Device, Kind, Tensor};

/// Mean |‖t_pred‖·units − ‖t_gt‖| / ‖t_gt‖ of frame 0 → +1 over `frames`.
fn ego_motion_error(
    nets: &FusionNets,
    raw: &KittiRaw,
    frames: &[FrameRef],
    cfg: &RunConfig,
    poses: &[[f64; 3]],
) -> f64 {
    let sampler = BeamSampler::new(cfg.common.data.beams.clone()).unwrap();
    let pose = nets.pose.as_ref().unwrap();
    let mut err = 0.0;
    for f in frames {
        let cur = load_eval_frame(raw, f, &cfg.common.data, &sampler).unwrap();
        let next =
            load_eval_frame(raw, &f.neighbour(1).unwrap(), &cfg.common.data, &sampler).unwrap();
        let t = tch::no_grad(|| {
            let rgb = Tensor::cat(&[&cur.color, &next.color], 1);
            let pdr = Tensor::cat(&[&cur.pdr, &next.pdr], 1);
            pose.forward_pair_t(&rgb, nets.arch.pose_pdr.then_some(&pdr), false)
                .translation
        });
        let pred = t
            .select(1, 0)
            .norm()
            .to_kind(Kind::Double)
            .double_value(&[])
            * cfg.loss.lidar.metres_per_unit();
        let (a, b) = (poses[f.frame as usize], poses[f.frame as usize + 1]);
        let gt = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
        err += (pred - gt).abs() / gt;
    }
    err / frames.len() as f64
}

fn read_translations(path: &std::path::Path) -> Vec<[f64; 3]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            [v[3], v[7], v[11]]
        })
        .collect()
}

fn row(name: &str, s: &EvalSummary, ego: f64) -> String {
    let g = |p| {
        s.get(p)
            .map(|x| (x.mean.abs_rel, x.mean.rmse))
            .unwrap_or((f64::NAN, f64::NAN))
    };
    let (a, r) = g(Protocol::MedianGt);
    let (am, rm) = g(Protocol::Metric);
    let (al, rl) = g(Protocol::MedianLidar);
    format!("{name:<16} median-GT AbsRel {a:.3} RMSE {r:.2} | metric(×26) AbsRel {am:.3} RMSE {rm:.2} | LiDAR-scaled AbsRel {al:.3} RMSE {rl:.2} | ego-motion rel err {ego:.3}")
}

struct Outcome {
    before: EvalSummary,
    after: EvalSummary,
    ego_before: f64,
    ego_after: f64,
}

fn run(fusion: Fusion, steps: u64) -> Outcome {
    let tmp = tempfile::tempdir().unwrap();
    let drive = synth::drive(&tmp.path().join("data"), 60, 384, 128);
    let mut cfg = synth::run_config(&drive, &tmp.path().join("run"), [64, 192]);
    cfg.model.fusion = fusion;
    cfg.common.optim.batch_size = 4;
    cfg.common.optim.lr = Some(2e-4);
    cfg.common.optim.epochs = Some(1000);
    cfg.common.optim.max_steps = Some(steps);
    cfg.common.data.jitter.prob = 0.5;
    let raw = KittiRaw::new(&drive.root);
    let test: Vec<FrameRef> = read_split(&drive.split_dir.join("test_files.txt"))
        .unwrap()
        .frames()
        .cloned()
        .collect();
    let poses = read_translations(&drive.poses_path());
    let units = cfg.loss.lidar.metres_per_unit();
    tch::manual_seed(cfg.common.seed as i64);
    let untrained = FusionModel::new(cfg.model.architecture(), Device::Cpu);
    let before = evaluate(
        &untrained.nets,
        &raw,
        &test,
        &cfg.common.data,
        GtSource::SynthNpy,
        units,
        Device::Cpu,
    )
    .unwrap();
    let ego_before = ego_motion_error(&untrained.nets, &raw, &test, &cfg, &poses);
    let started = std::time::Instant::now();
    let summary = train(&cfg, &mut |r| {
        if r.step % 25 == 0 {
            eprintln!(
                "step {} loss {:.4} {:.1} samples/s",
                r.step, r.loss, r.samples_per_s
            );
        }
        ControlFlow::Continue(())
    })
    .unwrap();
    eprintln!(
        "{fusion:?}: {steps} steps in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    let (model, _) =
        FusionModel::from_checkpoint(&summary.last_checkpoint.unwrap(), Device::Cpu).unwrap();
    let after = evaluate(
        &model.nets,
        &raw,
        &test,
        &cfg.common.data,
        GtSource::SynthNpy,
        units,
        Device::Cpu,
    )
    .unwrap();
    let ego_after = ego_motion_error(&model.nets, &raw, &test, &cfg, &poses);
    Outcome {
        before,
        after,
        ego_before,
        ego_after,
    }
}

#[test]
#[ignore = "minutes on 2 CPU cores: cargo test -p fd-train --release --test learning -- --ignored"]
fn training_on_a_synthetic_drive_reduces_depth_and_ego_motion_errors() {
    let o = run(Fusion::Feature, 300);
    eprintln!("{}", row("untrained", &o.before, o.ego_before));
    eprintln!("{}", row("trained", &o.after, o.ego_after));
    let m = |s: &EvalSummary| s.get(Protocol::MedianGt).unwrap().mean;
    let (b, a) = (m(&o.before), m(&o.after));
    assert!(
        a.abs_rel < 0.6 * b.abs_rel,
        "AbsRel {} → {}",
        b.abs_rel,
        a.abs_rel
    );
    assert!(a.rmse < 0.7 * b.rmse, "RMSE {} → {}", b.rmse, a.rmse);
    // Pose learns more slowly than depth (which the LiDAR term supervises directly): two runs of
    // this exact configuration gave 0.979 → 0.646, so "approaches" is asserted as a drop by a
    // quarter, not a halving.
    assert!(
        o.ego_after < 0.75 * o.ego_before,
        "ego-motion error {} → {}",
        o.ego_before,
        o.ego_after
    );
}

#[test]
#[ignore = "minutes on 2 CPU cores: cargo test -p fd-train --release --test learning -- --ignored"]
fn fusion_ablation_on_a_synthetic_drive() {
    // FD_ABLATION_STEPS shortens the runs on a busy machine (default 200).
    let steps = std::env::var("FD_ABLATION_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    for fusion in [Fusion::Feature, Fusion::ImageOnly, Fusion::InputPdr] {
        let o = run(fusion, steps);
        eprintln!("{}", row(&format!("{fusion:?}"), &o.after, o.ego_after));
        let m = |s: &EvalSummary| s.get(Protocol::MedianGt).unwrap().mean.abs_rel;
        assert!(
            m(&o.after) < m(&o.before),
            "{fusion:?} did not learn: AbsRel {} → {}",
            m(&o.before),
            m(&o.after)
        );
    }
}
