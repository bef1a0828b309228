//! Depth-completion mode through the stage-1 trainer, on a synthetic drive written in the KITTI
//! depth-completion layout: the samples are the bottom crop with the full projected scan as the
//! LiDAR input and the intrinsics moved with the crop, and training lowers the error against the
//! val selection's ground truth.

mod common;

use std::ops::ControlFlow;
use std::path::PathBuf;

use common::synth;
use fd_geom::{lidar_map_from_sparse, ImageSize, LidarAlignment, SparseDepth};
use fd_kitti::completion::{k_of_projection, CompletionFrame, CompletionSet};
use fd_metrics::CompletionMetrics;
use fd_nn::{FusionModel, LidarInput};
use fd_synth::completion::{write_completion_layout, CompletionLayoutOptions, SynthCompletion};
use fd_synth::SynthDrive;
use fd_train::data::{normalise_k, TrainDataset};
use fd_train::eval::{evaluate_completion_with, predict_disparity, EvalSummary, Protocol};
use fd_train::run::latest_checkpoint;
use fd_train::stage1::CompletionTraining;
use fd_train::{train, RunConfig};
use tch::Device;

const CROP: ImageSize = ImageSize::new(352, 96);

/// A 384×128 drive in the completion layout; the train set also holds the two frames around the
/// split's train block, so every split train frame has both neighbours.
fn layout(root: &std::path::Path, frames: usize) -> (SynthDrive, SynthCompletion) {
    let drive = synth::drive(&root.join("raw"), frames, 384, 128);
    let opts = CompletionLayoutOptions::for_drive(&drive)
        .with_crop(CROP)
        .with_train_neighbours();
    let written = write_completion_layout(&drive, &root.join("completion"), &opts, &|_, _| ())
        .expect("completion layout");
    (drive, written)
}

fn run_config(drive: &SynthDrive, layout: &SynthCompletion, out: PathBuf) -> RunConfig {
    let mut cfg = synth::run_config(drive, &out, [64, 192]);
    cfg.common.train_split = PathBuf::new();
    cfg.completion = Some(CompletionTraining {
        root: layout.root.clone(),
        crop_hw: [CROP.height, CROP.width],
    });
    cfg
}

fn completion(s: &EvalSummary, p: Protocol) -> CompletionMetrics {
    s.completion
        .iter()
        .find(|(q, _)| *q == p)
        .map(|(_, m)| m.mean)
        .expect("completion metrics")
}

#[test]
fn completion_samples_are_the_crop_with_the_full_scan_and_moved_intrinsics() {
    let tmp = tempfile::tempdir().unwrap();
    let (drive, written) = layout(tmp.path(), 12);
    let cfg = run_config(&drive, &written, tmp.path().join("run"));
    let ds =
        TrainDataset::completion(written.dataset(), CROP, None, cfg.common.data.clone()).unwrap();
    // Frames without both neighbours in the train set (the two added ends) are left out.
    let train_frames = written.frames(CompletionSet::Train).len();
    assert_eq!(
        ds.len(),
        train_frames - 4,
        "{train_frames} train camera frames"
    );
    let frame = ds.frames()[0].clone();
    let mut sample = None;
    // Find an unflipped sample (the flip is drawn per sample).
    for seed in 0..64 {
        let s = ds.sample(0, seed, 0).unwrap();
        if !s.flipped {
            sample = Some(s);
            break;
        }
    }
    let sample = sample.expect("an unflipped draw");
    let cds = written.dataset();
    let cf = CompletionFrame::Train(frame.clone());
    let sparse = cds.read_sample(&cf, Some(CROP)).unwrap();
    let expected = lidar_map_from_sparse(
        &SparseDepth::from_depth_map(&sparse.sparse_m),
        ImageSize::new(192, 64),
        LidarAlignment::Pad,
        false,
    )
    .unwrap()
    .to_depth_map_div100();
    assert_eq!(sample.lidar_div100, expected.into_vec());
    let pixels = sample.lidar_div100.iter().filter(|&&v| v > 0.0).count();
    // The full 64-beam scan, not 4 beams: most network pixels of the lower image hold a point.
    assert!(pixels > 192 * 64 / 4, "{pixels} LiDAR pixels");
    // K: the camera's P_rect moved by the crop, normalised by the crop size.
    let calib = cds.raw().unwrap().calibration(frame.drive.date()).unwrap();
    let k = k_of_projection(&calib.camera(frame.camera).unwrap().p_rect);
    let crop_k = sparse.k;
    assert!((crop_k[(0, 2)] - (k[(0, 2)] - written.crop.left as f64)).abs() < 1e-9);
    assert_eq!(sample.k_normalised, normalise_k(&crop_k, CROP));
    // A flipped sample mirrors the principal point.
    let flipped = (0..64)
        .map(|seed| ds.sample(0, seed, 0).unwrap())
        .find(|s| s.flipped)
        .expect("a flipped draw");
    assert!((flipped.k_normalised[2] - (1.0 - sample.k_normalised[2])).abs() < 1e-12);
}

#[test]
fn completion_training_lowers_the_error_on_the_val_selection() {
    let tmp = tempfile::tempdir().unwrap();
    let (drive, written) = layout(tmp.path(), 24);
    let mut cfg = run_config(&drive, &written, tmp.path().join("run"));
    cfg.common.optim.batch_size = 4;
    cfg.common.optim.max_steps = Some(40);
    cfg.common.optim.lr = Some(2e-4);

    tch::manual_seed(cfg.common.seed as i64);
    let untrained = FusionModel::new(cfg.model.architecture(), Device::Cpu);
    let ds = written.dataset();
    let frames = written.frames(CompletionSet::ValSelection).to_vec();
    let mpu = cfg.loss.lidar.metres_per_unit();
    let before = evaluate_completion_with(
        &|f| predict_disparity(&untrained.nets, f, Device::Cpu),
        &ds,
        &frames,
        CROP,
        &cfg.common.data,
        mpu,
    )
    .unwrap();

    let summary = train(&cfg, &mut |_| ControlFlow::Continue(())).expect("completion training");
    assert_eq!(summary.steps, 40);
    let after = summary.last_val.expect("validation on the val selection");
    let ckpt = latest_checkpoint(&cfg.out_dir).expect("checkpoint");
    let (_, meta) = FusionModel::load_any(&ckpt, Device::Cpu).unwrap();
    assert_eq!(meta.preprocessing.lidar_input, LidarInput::FullScan);
    // The RGB filter of the run (the test config's Triangle) is recorded for inference.
    assert_eq!(meta.preprocessing.resize, fd_nn::ResizeFilter::Triangle);
    let log = std::fs::read_to_string(cfg.out_dir.join("val.jsonl")).unwrap();
    assert!(log.contains("rmse_mm"), "{log}");

    for p in [Protocol::Metric, Protocol::MedianGt] {
        let (b, a) = (completion(&before, p), completion(&after, p));
        eprintln!(
            "{p:?}: RMSE {:.0} → {:.0} mm, MAE {:.0} → {:.0} mm, iRMSE {:.1} → {:.1} 1/km",
            b.rmse_mm, a.rmse_mm, b.mae_mm, a.mae_mm, b.irmse_per_km, a.irmse_per_km
        );
    }
    let eigen = |s: &EvalSummary, p| s.get(p).unwrap().mean;
    eprintln!(
        "AbsRel metric {:.3} → {:.3}, median-GT {:.3} → {:.3}",
        eigen(&before, Protocol::Metric).abs_rel,
        eigen(&after, Protocol::Metric).abs_rel,
        eigen(&before, Protocol::MedianGt).abs_rel,
        eigen(&after, Protocol::MedianGt).abs_rel
    );
    // Metric depth (×26, no GT scaling): measured 0.596 → 0.312 AbsRel, MAE 12.5 → 7.9 m,
    // iRMSE 127 → 52 1/km after 40 steps. RMSE is dominated by the few far (up to 100 m) GT
    // pixels and falls least (19.5 → 15.8 m).
    let (b, a) = (
        completion(&before, Protocol::Metric),
        completion(&after, Protocol::Metric),
    );
    let abs_rel = |s: &EvalSummary| eigen(s, Protocol::Metric).abs_rel;
    assert!(abs_rel(&after) < 0.7 * abs_rel(&before));
    assert!(a.mae_mm < 0.8 * b.mae_mm, "{} → {}", b.mae_mm, a.mae_mm);
    assert!(
        a.irmse_per_km < 0.6 * b.irmse_per_km,
        "{} → {}",
        b.irmse_per_km,
        a.irmse_per_km
    );
    assert!(a.rmse_mm < b.rmse_mm, "{} → {}", b.rmse_mm, a.rmse_mm);
}

#[test]
fn full_scan_runs_feed_every_point_of_the_raw_scan() {
    use fd_geom::BeamSampler;
    use fd_kitti::KittiRaw;
    use fd_train::eval::load_eval_frame;
    let tmp = tempfile::tempdir().unwrap();
    let drive = synth::drive(&tmp.path().join("raw"), 8, 384, 128);
    let mut cfg = synth::run_config(&drive, &tmp.path().join("run"), [64, 192]);
    let raw = KittiRaw::new(&drive.root);
    let dataset = |cfg: &RunConfig| {
        TrainDataset::from_split_file(
            raw.clone(),
            &cfg.common.train_split,
            cfg.common.data.clone(),
        )
        .unwrap()
    };
    let pixels = |v: &[f32]| v.iter().filter(|&&d| d > 0.0).count();
    let sampled = dataset(&cfg).sample(0, 3, 0).unwrap();
    cfg.common.data.lidar_input = LidarInput::FullScan;
    let full_ds = dataset(&cfg);
    let full = full_ds.sample(0, 3, 0).unwrap();
    let (n4, n64) = (pixels(&sampled.lidar_div100), pixels(&full.lidar_div100));
    assert!(n64 > 3 * n4, "4 beams {n4} pixels, full scan {n64}");
    // Evaluation preprocesses the same way (no flip there: compare with an unflipped draw).
    let unflipped = (0..64)
        .map(|seed| full_ds.sample(0, seed, 0).unwrap())
        .find(|s| !s.flipped)
        .expect("an unflipped draw");
    let sampler = BeamSampler::new(cfg.common.data.beams.clone()).unwrap();
    let frame = load_eval_frame(&raw, &full_ds.frames()[0], &cfg.common.data, &sampler).unwrap();
    let eval_map: Vec<f32> = Vec::try_from(frame.lidar_div100.flatten(0, -1)).unwrap();
    assert_eq!(eval_map, unflipped.lidar_div100);
}
